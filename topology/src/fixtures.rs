//! Fixture stages that exercise the dataflow layer without the real algorithms (used by
//! the tests and by `topo-fixture`). Kinds (the `kind` of a stage in the topology):
//!
//! * `source`: emits `messages` IMU batches (epoch k = batch index, pseudo-random
//!   increments from a seeded ChaCha stream) and, with a second output, one odometer
//!   batch per epoch. Optional pacing `rate_hz`.
//! * `integrator`: the toy mechanization. Input 0 IMU, input 1 feedback correction.
//!   x += Σ(1000·dθ + dv) per batch, then publishes x as a nav state; a correction c
//!   does x −= c.position_error (applied by the gate exactly before epoch k + D).
//! * `detector`: inputs IMU, odometer, nav; one epoch of look-ahead: on nav epoch e it
//!   decides about epoch e − 1 (a junction when the state crosses a threshold band,
//!   otherwise a watermark).
//! * `controller`: the toy filter. Input 0 nav, input 1 junctions; per nav epoch k sends
//!   a correction (epoch k, applies at k + D) that pulls x towards a target, non-linearly,
//!   so any scheduling dependence would show in the output; output 1 forwards the nav.
//! * `pass`: forwards input 0 to output 0.
//! * `sink`: writes one text line per message (every float as its bit pattern) to
//!   `<out_dir>/<stage>.txt`.
//!
//! Every kind sleeps a random 0..`jitter_us` µs per message when asked: the output must
//! not change.

use crate::messages::*;
use crate::spec::{StageSpec, Topology};
use crate::stage::{Outputs, StageLogic};
use anyhow::{bail, Context};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Knobs of the fixture stages.
#[derive(Debug, Clone)]
pub struct FixtureParams {
    pub messages: u64,
    /// Source pacing (messages/s); 0 = as fast as possible.
    pub rate_hz: f64,
    /// Random sleep per message, 0..jitter_us µs (0 = none).
    pub jitter_us: u64,
    pub out_dir: Option<PathBuf>,
    pub seed: u64,
    /// IMU samples per batch (1..=IMU_BATCH).
    pub samples_per_batch: usize,
}

impl Default for FixtureParams {
    fn default() -> Self {
        FixtureParams {
            messages: 1000,
            rate_hz: 0.0,
            jitter_us: 0,
            out_dir: None,
            seed: 7,
            samples_per_batch: 4,
        }
    }
}

/// Sample period of the fixture IMU (s).
pub const FIXTURE_DT_S: f64 = 0.01;

/// Builds the fixture logic for `spec.kind`.
pub fn make_logic(
    topo: &Topology,
    spec: &StageSpec,
    p: &FixtureParams,
) -> anyhow::Result<Box<dyn StageLogic + Send>> {
    let inner: Box<dyn StageLogic + Send> = match spec.kind.as_str() {
        "source" => Box::new(Source::new(p, spec.outputs.len())),
        "integrator" => Box::new(Integrator {
            x: [0.0; 3],
            applied: 0,
        }),
        "detector" => Box::new(Detector {
            last_nav: None,
            odo_sum: 0.0,
            imu_sum: 0.0,
        }),
        "controller" => {
            let d = feedback_delay_of(topo, &spec.name, "correction").with_context(|| {
                format!(
                    "stage '{}': no feedback consumer of output 'correction'",
                    spec.name
                )
            })?;
            Box::new(Controller {
                delay: d,
                junctions: 0,
            })
        }
        "pass" => Box::new(Pass),
        "sink" => {
            let dir = p.out_dir.clone().context("sink needs an out_dir")?;
            std::fs::create_dir_all(&dir)?;
            let path = dir.join(format!("{}.txt", spec.name));
            let f =
                std::fs::File::create(&path).with_context(|| format!("{}: cannot create", path.display()))?;
            Box::new(Sink {
                w: std::io::BufWriter::new(f),
            })
        }
        k => bail!("stage '{}': unknown fixture kind '{k}'", spec.name),
    };
    if p.jitter_us == 0 {
        return Ok(inner);
    }
    let seed = u64::from(std::process::id()) ^ (mono_now_ns() << 8) ^ spec.name.len() as u64;
    Ok(Box::new(Jitter {
        inner,
        max_us: p.jitter_us,
        rng: ChaCha8Rng::seed_from_u64(seed),
    }))
}

/// D of the feedback edge fed by `stage.output`.
pub fn feedback_delay_of(topo: &Topology, stage: &str, output: &str) -> Option<u64> {
    topo.consumers(stage, output)
        .iter()
        .find_map(|c| topo.stage(&c.stage)?.inputs[c.input].feedback_delay_epochs)
}

struct Jitter {
    inner: Box<dyn StageLogic + Send>,
    max_us: u64,
    rng: ChaCha8Rng,
}
impl Jitter {
    fn nap(&mut self) {
        let us = self.rng.gen_range(0..=self.max_us);
        std::thread::sleep(Duration::from_micros(us));
    }
}
impl StageLogic for Jitter {
    fn on_message(&mut self, input: usize, msg: &Message, out: &mut Outputs<'_>) -> anyhow::Result<()> {
        self.nap();
        self.inner.on_message(input, msg, out)
    }
    fn on_end(&mut self, out: &mut Outputs<'_>) -> anyhow::Result<()> {
        self.inner.on_end(out)
    }
    fn produce(&mut self, out: &mut Outputs<'_>) -> anyhow::Result<bool> {
        self.nap();
        self.inner.produce(out)
    }
}

struct Source {
    rng: ChaCha8Rng,
    k: u64,
    n: u64,
    per_batch: usize,
    with_odometer: bool,
    period: Option<Duration>,
    start: Instant,
}
impl Source {
    fn new(p: &FixtureParams, outputs: usize) -> Self {
        Source {
            rng: ChaCha8Rng::seed_from_u64(p.seed),
            k: 0,
            n: p.messages,
            per_batch: p.samples_per_batch.clamp(1, IMU_BATCH),
            with_odometer: outputs >= 2,
            period: (p.rate_hz > 0.0).then(|| Duration::from_secs_f64(1.0 / p.rate_hz)),
            start: Instant::now(),
        }
    }
}
impl StageLogic for Source {
    fn on_message(&mut self, _: usize, _: &Message, _: &mut Outputs<'_>) -> anyhow::Result<()> {
        bail!("a source has no inputs")
    }
    fn produce(&mut self, out: &mut Outputs<'_>) -> anyhow::Result<bool> {
        if self.k >= self.n {
            return Ok(false);
        }
        if let Some(p) = self.period {
            let due = self.start + p * (self.k as u32);
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            }
        }
        out.mark_arrival();
        let t_end = (self.k + 1) as f64 * self.per_batch as f64 * FIXTURE_DT_S;
        let mut h = Header::new(self.k, t_end, mono_now_ns());
        let mut b = ImuBatch::empty(h);
        for s in 0..self.per_batch {
            let t = (self.k as f64 * self.per_batch as f64 + s as f64 + 1.0) * FIXTURE_DT_S;
            let r: [f64; 6] = std::array::from_fn(|_| self.rng.gen_range(-1e-3..1e-3));
            let inc = pignav_core::imu::ImuIncrement {
                t_s: t,
                dt_s: FIXTURE_DT_S,
                dtheta_rad: nalgebra::Vector3::new(r[0], r[1], r[2]),
                dv_mps: nalgebra::Vector3::new(r[3], r[4], r[5]),
            };
            b.push(&inc);
        }
        out.send(0, b)?;
        if self.with_odometer {
            h.kind = 1;
            let mut o = OdometerBatch::empty(h, 2);
            let mut d = [0.0; pignav_core::runfolder::MAX_WHEELS];
            d[0] = t_end * 1.5;
            d[1] = t_end * 1.5 + self.rng.gen_range(0.0..0.01);
            o.push(&pignav_core::runfolder::OdometerRecord {
                t: t_end,
                wheels: 2,
                d,
            });
            out.send(1, o)?;
        }
        self.k += 1;
        Ok(true)
    }
}

struct Integrator {
    x: [f64; 3],
    applied: u64,
}
impl StageLogic for Integrator {
    fn on_message(&mut self, input: usize, msg: &Message, out: &mut Outputs<'_>) -> anyhow::Result<()> {
        match (input, msg) {
            (0, Message::Imu(b)) => {
                for inc in b.increments() {
                    for a in 0..3 {
                        self.x[a] += 1000.0 * inc.dtheta_rad[a] + inc.dv_mps[a];
                    }
                }
                let s = NavStateWire {
                    t_s: b.header.origin_t_s,
                    lat_rad: self.x[0],
                    lon_rad: self.x[1],
                    h_m: self.x[2],
                    ..Default::default()
                };
                let mut nb = NavStateBatch::empty(b.header);
                nb.header.kind = self.applied as u32;
                nb.push(s);
                out.send(0, nb)
            }
            (1, Message::Correction(c)) => {
                for a in 0..3 {
                    self.x[a] -= c.position_error_ned_m[a];
                }
                self.applied += 1;
                Ok(())
            }
            (i, m) => bail!("integrator: unexpected {:?} on input {i}", m.msg_type()),
        }
    }
}

struct Detector {
    last_nav: Option<(Header, NavStateWire)>,
    odo_sum: f64,
    imu_sum: f64,
}
impl StageLogic for Detector {
    fn on_message(&mut self, input: usize, msg: &Message, out: &mut Outputs<'_>) -> anyhow::Result<()> {
        match msg {
            Message::Imu(b) => self.imu_sum += b.increments().map(|i| i.dtheta_rad[2]).sum::<f64>(),
            Message::Odometer(o) => self.odo_sum += o.records().map(|r| r.d[1] - r.d[0]).sum::<f64>(),
            Message::NavState(n) => {
                let s = *n.states().first().context("empty nav batch")?;
                // decide about the previous epoch now that one epoch of look-ahead is in
                if let Some((h, prev)) = self.last_nav.replace((n.header, s)) {
                    self.emit(h, &prev, &s, out)?;
                }
            }
            m => bail!("detector: unexpected {:?} on input {input}", m.msg_type()),
        }
        Ok(())
    }
    fn on_end(&mut self, out: &mut Outputs<'_>) -> anyhow::Result<()> {
        if let Some((mut h, _)) = self.last_nav.take() {
            h.flags = FLAG_WATERMARK;
            out.send(
                0,
                JunctionWire {
                    header: h,
                    ..Default::default()
                },
            )?;
        }
        Ok(())
    }
}
impl Detector {
    fn emit(
        &mut self,
        h: Header,
        prev: &NavStateWire,
        next: &NavStateWire,
        out: &mut Outputs<'_>,
    ) -> anyhow::Result<()> {
        let band = |x: f64| (x * 2.0).floor();
        let mut j = JunctionWire {
            header: h,
            ..Default::default()
        };
        if band(prev.lat_rad) != band(next.lat_rad) {
            j.t_start_s = prev.t_s;
            j.t_end_s = next.t_s;
            j.heading_change_rad = next.lat_rad - prev.lat_rad + self.imu_sum * 1e-3;
            j.distance_start_m = self.odo_sum;
            j.junction_kind = 1;
        } else {
            j.header.flags = FLAG_WATERMARK;
        }
        out.send(0, j)
    }
}

struct Controller {
    delay: u64,
    junctions: u64,
}
impl StageLogic for Controller {
    fn on_message(&mut self, input: usize, msg: &Message, out: &mut Outputs<'_>) -> anyhow::Result<()> {
        match (input, msg) {
            (0, Message::NavState(n)) => {
                let s = *n.states().first().context("empty nav batch")?;
                let e = n.header.epoch;
                // non-linear pull towards a target that moves with the junction count
                let target = 0.05 * self.junctions as f64;
                let err = [s.lat_rad - target, s.lon_rad, s.h_m];
                let mut c = CorrectionWire {
                    header: n.header,
                    apply_epoch: e + self.delay,
                    ..Default::default()
                };
                for (c, e) in c.position_error_ned_m.iter_mut().zip(err) {
                    *c = 0.3 * e + 0.05 * e.sin() * e.abs();
                }
                out.send(0, c)?;
                if out.len() > 1 {
                    out.send(1, n.clone())?;
                }
                Ok(())
            }
            (1, Message::Junction(_)) => {
                self.junctions += 1;
                Ok(())
            }
            (i, m) => bail!("controller: unexpected {:?} on input {i}", m.msg_type()),
        }
    }
}

struct Pass;
impl StageLogic for Pass {
    fn on_message(&mut self, input: usize, msg: &Message, out: &mut Outputs<'_>) -> anyhow::Result<()> {
        if input == 0 {
            out.send(0, msg.clone())?;
        }
        Ok(())
    }
}

struct Sink {
    w: std::io::BufWriter<std::fs::File>,
}
impl StageLogic for Sink {
    fn on_message(&mut self, input: usize, msg: &Message, _: &mut Outputs<'_>) -> anyhow::Result<()> {
        let h = msg.header();
        write!(
            self.w,
            "{input} {} {} {:016x} {}",
            h.seq,
            h.epoch,
            h.origin_t_s.to_bits(),
            h.kind
        )?;
        match msg {
            Message::NavState(n) => {
                for s in n.states() {
                    write!(
                        self.w,
                        " {:016x} {:016x} {:016x}",
                        s.lat_rad.to_bits(),
                        s.lon_rad.to_bits(),
                        s.h_m.to_bits()
                    )?;
                }
            }
            Message::Junction(j) => {
                write!(
                    self.w,
                    " J {:016x} {:016x} {}",
                    j.heading_change_rad.to_bits(),
                    j.distance_start_m.to_bits(),
                    j.junction_kind
                )?;
            }
            Message::Imu(b) => {
                for i in b.increments() {
                    write!(self.w, " {:016x}", i.dv_mps[0].to_bits())?;
                }
            }
            m => write!(self.w, " {:?}", m.msg_type())?,
        }
        writeln!(self.w)?;
        Ok(())
    }
    fn on_end(&mut self, _: &mut Outputs<'_>) -> anyhow::Result<()> {
        self.w.flush()?;
        Ok(())
    }
}
