//! The online junction detector and its batch twin.
//!
//! Consumes IMU increments (body FRD), odometer distance and, optionally, the
//! mechanization's heading/pitch; emits [`JunctionEvent`]s and a watermark
//! ([`JunctionDetector::classified_up_to_s`]): every sample at or before it is final,
//! inside an emitted event, inside the open junction ([`JunctionDetector::open_junction_start_s`])
//! or straight pipe. Events come in time order of their start; the welds found inside a
//! bend (fused) follow that bend's event and lie within its span.

use crate::config::{DetectorConfig, Method};
use crate::fos::{CandidateSet, FosStop, FosWorkspace};
use crate::wavelet::Db8Bank;
use pignav_core::attitude::{wrap_pi, VERTICAL_PITCH_RAD};
use pignav_core::earth::OMEGA_IE;
use pignav_core::imu::ImuIncrement;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use thiserror::Error;

/// Normal-consistent scale of the MAD.
const MAD_TO_SIGMA: f64 = 1.4826;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JunctionKind {
    Bend,
    Weld,
    Fitting,
}

/// One detected junction. Times on the acquisition clock, distances on the odometer.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct JunctionEvent {
    pub t_start_s: f64,
    pub t_end_s: f64,
    pub distance_start_m: f64,
    pub distance_end_m: f64,
    /// Peak denoised along-axis specific-force amplitude (m/s²).
    pub peak_amplitude: f64,
    /// Peak smoothed turn rate about body y/z, Earth rate removed (rad/s).
    pub peak_turn_rate_rad_s: f64,
    /// ∫ turn rate over the junction: the roll-invariant deflection (rad).
    pub deflection_rad: f64,
    pub kind: JunctionKind,
    /// From `push_attitude` (0 if none was given), wrapped to (−π, π].
    pub heading_change_rad: f64,
    pub pitch_change_rad: f64,
}

#[derive(Debug, Error, PartialEq)]
pub enum DetectorError {
    #[error("detector config: field '{field}': {message}")]
    Config { field: &'static str, message: String },
    #[error("detector input: {stream} sample at t={t_s}: field '{field}': {message}")]
    Input {
        stream: &'static str,
        t_s: f64,
        field: &'static str,
        message: String,
    },
    #[error("detector: input after finish()")]
    Finished,
    #[error("detector snapshot: {0}")]
    Snapshot(String),
}

/// Fixed-capacity time series `[t, a, b]` with interpolation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct TimeRing {
    buf: Vec<[f64; 3]>,
    head: usize,
    len: usize,
}

impl TimeRing {
    fn new(cap: usize) -> Self {
        Self {
            buf: vec![[0.0; 3]; cap.max(2)],
            head: 0,
            len: 0,
        }
    }
    fn get(&self, i: usize) -> [f64; 3] {
        let cap = self.buf.len();
        self.buf[(self.head + cap - self.len + i) % cap]
    }
    fn last(&self) -> Option<[f64; 3]> {
        (self.len > 0).then(|| self.get(self.len - 1))
    }
    fn push(&mut self, v: [f64; 3]) {
        let cap = self.buf.len();
        self.buf[self.head] = v;
        self.head = (self.head + 1) % cap;
        self.len = (self.len + 1).min(cap);
    }
    /// Linear interpolation at t, held at the ends; `wrap_a` interpolates `a` as an angle.
    fn at(&self, t: f64, wrap_a: bool) -> Option<(f64, f64)> {
        if self.len == 0 {
            return None;
        }
        let first = self.get(0);
        let last = self.get(self.len - 1);
        if t <= first[0] {
            return Some((first[1], first[2]));
        }
        if t >= last[0] {
            return Some((last[1], last[2]));
        }
        let (mut lo, mut hi) = (0, self.len - 1);
        while hi - lo > 1 {
            let mid = (lo + hi) / 2;
            if self.get(mid)[0] <= t {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let (p, q) = (self.get(lo), self.get(hi));
        let f = (t - p[0]) / (q[0] - p[0]);
        let da = if wrap_a { wrap_pi(q[1] - p[1]) } else { q[1] - p[1] };
        Some((p[1] + f * da, p[2] + f * (q[2] - p[2])))
    }
}

/// Robust running location/scale of a statistic: median and MAD over a fixed window.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct NoiseFloor {
    buf: Vec<f64>,
    head: usize,
    len: usize,
    since_update: usize,
    median: f64,
    mad: f64,
    ready: bool,
}

impl NoiseFloor {
    fn new(cap: usize) -> Self {
        Self {
            buf: vec![0.0; cap.max(1)],
            head: 0,
            len: 0,
            since_update: 0,
            median: 0.0,
            mad: 0.0,
            ready: false,
        }
    }
    fn push(&mut self, v: f64, min_len: usize, update_every: usize, scratch: &mut Vec<f64>) {
        let cap = self.buf.len();
        self.buf[self.head] = v;
        self.head = (self.head + 1) % cap;
        self.len = (self.len + 1).min(cap);
        self.since_update += 1;
        let first = !self.ready && self.len >= min_len;
        if first || (self.ready && self.since_update >= update_every) {
            self.refresh(scratch);
        }
    }
    fn refresh(&mut self, scratch: &mut Vec<f64>) {
        scratch.clear();
        scratch.extend_from_slice(&self.buf[..self.len]);
        self.median = median_in_place(scratch);
        scratch.iter_mut().for_each(|x| *x = (*x - self.median).abs());
        self.mad = median_in_place(scratch);
        self.since_update = 0;
        self.ready = true;
    }
    /// median + k·σ̂, σ̂ = 1.4826·MAD.
    fn upper(&self, k: f64) -> Option<f64> {
        self.ready.then_some(self.median + k * MAD_TO_SIGMA * self.mad)
    }
}

fn median_in_place(v: &mut [f64]) -> f64 {
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, f64::total_cmp);
    *m
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct OpenJunction {
    t_start_s: f64,
    /// Sample index of `t_start_s`.
    #[serde(default)]
    start_index: u64,
    distance_start_m: f64,
    attitude_start: Option<(f64, f64)>,
    last_active: u64,
    t_last_active_s: f64,
    gyro_seen: bool,
    run_peak_amp: f64,
    run_peak_rate: f64,
    run_deflection: f64,
    /// ∫ ω_yz dt rotated into the roll-free frame, to the current sample and to the
    /// last active one (rad).
    #[serde(default)]
    run_turn: [f64; 2],
    #[serde(default)]
    turn: [f64; 2],
    peak_amp: f64,
    peak_rate: f64,
    deflection: f64,
}

/// Fused: a run of accel exceedances tracked on its own, so that a weld inside a bend
/// can be reported besides the bend.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct Burst {
    t_start_s: f64,
    start_index: u64,
    last_active: u64,
    t_last_active_s: f64,
    run_peak_amp: f64,
    peak_amp: f64,
}

/// (Σω_y, Σω_z) over the samples `lo..=hi`, slid one sample at a time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct GyroSum {
    lo: u64,
    hi: u64,
    sum: [f64; 2],
    /// Slides since the last direct summation.
    slides: u32,
}

/// The running gyro sum is recomputed directly after this many slides. Each slide adds
/// two roundings of at most ε·Σ|ω| (ε = 2⁻⁵³), so the sum drifts by at most
/// 2·1024·ε·W·max|ω| over a window of W samples: 1.1e-11 rad/s for W = 101 at 1 rad/s,
/// a mean error of 1e-13 rad/s against turn-rate thresholds of ~1e-3 rad/s.
const GYRO_RESUM_EVERY: u32 = 1024;

/// Most welds kept for one open bend (a 100 m bend holds 8 joints).
const MAX_NESTED_WELDS: usize = 64;

/// Everything that changes while running (what freeze/thaw carries).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct State {
    n_pushed: u64,
    last_t_s: Option<f64>,
    t_s: Vec<f64>,
    fx: Vec<f64>,
    wy: Vec<f64>,
    wz: Vec<f64>,
    #[serde(default)]
    wx: Vec<f64>,
    /// ∫ ω_x dt up to the last classified sample (rad): the roll that the coherent turn
    /// integral removes.
    #[serde(default)]
    roll_rad: f64,
    amp: Vec<f64>,
    rate: Vec<f64>,
    acc_ready: u64,
    gyro_ready: u64,
    next_class: u64,
    last_classified_t_s: Option<f64>,
    acc_floor: NoiseFloor,
    sigma_floor: NoiseFloor,
    /// Short-memory twins of the accel floors: they follow a rise in vibration (speed-up
    /// after a stall or the launch) within `floor_fast_s`.
    acc_fast: NoiseFloor,
    sigma_fast: NoiseFloor,
    gyro_floor: NoiseFloor,
    gyro_hop_max: f64,
    /// Running window sum of the gyro moving average; `None` (e.g. an older snapshot):
    /// rebuilt directly at the next sample.
    #[serde(default)]
    gyro_sum: Option<GyroSum>,
    open: Option<OpenJunction>,
    #[serde(default)]
    burst: Option<Burst>,
    /// Weld events found inside the open junction, emitted after it if it is a bend.
    #[serde(default)]
    nested: Vec<JunctionEvent>,
    odo: TimeRing,
    att: TimeRing,
    /// Heading (rad) the pipe had when it last turned vertical: a junction that starts in
    /// a vertical run takes its heading change from there.
    #[serde(default)]
    heading_into_vertical_rad: Option<f64>,
    last_weld_distance_m: Option<f64>,
    events: VecDeque<JunctionEvent>,
    rejected: u64,
    finished: bool,
}

/// Serde snapshot of a running detector (checkpoint / resume / replay).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectorSnapshot {
    pub imu_rate_hz: f64,
    pub config: DetectorConfig,
    state: State,
}

/// Window denoiser: what turns a window of along-axis specific force into amplitudes.
#[derive(Debug, Clone)]
enum Denoiser {
    Fos {
        cands: CandidateSet,
        ws: Box<FosWorkspace>,
        stop: FosStop,
    },
    Wavelet {
        bank: Db8Bank,
        scale: f64,
    },
}

/// Derived sizes, all in samples.
#[derive(Debug, Clone, Copy)]
struct Sizes {
    window: usize,
    hop: usize,
    gyro_half: usize,
    gap: usize,
    ring: usize,
    floor_len: usize,
    floor_min: usize,
    floor_update: usize,
    floor_fast: usize,
    latency: usize,
}

/// The online detector. Construct with [`JunctionDetector::new`], feed samples in time
/// order (odometer and attitude samples before the IMU samples they precede), drain
/// events with [`JunctionDetector::pop_event`].
#[derive(Debug, Clone)]
pub struct JunctionDetector {
    config: DetectorConfig,
    imu_rate_hz: f64,
    sizes: Sizes,
    denoiser: Denoiser,
    y: Vec<f64>,
    out: Vec<f64>,
    scratch: Vec<f64>,
    state: State,
}

fn cfg_err(field: &'static str, message: impl Into<String>) -> DetectorError {
    DetectorError::Config {
        field,
        message: message.into(),
    }
}

fn positive(field: &'static str, v: f64) -> Result<f64, DetectorError> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(cfg_err(field, format!("must be finite and > 0, got {v}")))
    }
}

fn non_negative(field: &'static str, v: f64) -> Result<f64, DetectorError> {
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        Err(cfg_err(field, format!("must be finite and >= 0, got {v}")))
    }
}

impl JunctionDetector {
    pub fn new(config: DetectorConfig, imu_rate_hz: f64) -> Result<Self, DetectorError> {
        let fs = positive("imu_rate_hz", imu_rate_hz)?;
        let (sizes, denoiser) = Self::build(&config, fs)?;
        let c = &config;
        let state = State {
            n_pushed: 0,
            last_t_s: None,
            t_s: vec![0.0; sizes.ring],
            fx: vec![0.0; sizes.ring],
            wy: vec![0.0; sizes.ring],
            wz: vec![0.0; sizes.ring],
            wx: vec![0.0; sizes.ring],
            roll_rad: 0.0,
            amp: vec![0.0; sizes.ring],
            rate: vec![0.0; sizes.ring],
            acc_ready: 0,
            gyro_ready: 0,
            next_class: 0,
            last_classified_t_s: None,
            acc_floor: NoiseFloor::new(sizes.floor_len),
            sigma_floor: NoiseFloor::new(sizes.floor_len),
            acc_fast: NoiseFloor::new(sizes.floor_fast),
            sigma_fast: NoiseFloor::new(sizes.floor_fast),
            gyro_floor: NoiseFloor::new(sizes.floor_len),
            gyro_hop_max: 0.0,
            gyro_sum: None,
            open: None,
            burst: None,
            nested: Vec::new(),
            odo: TimeRing::new(c.odo_buffer_len),
            att: TimeRing::new(c.attitude_buffer_len),
            heading_into_vertical_rad: None,
            last_weld_distance_m: None,
            events: VecDeque::new(),
            rejected: 0,
            finished: false,
        };
        Ok(Self {
            y: vec![0.0; sizes.window],
            out: vec![0.0; sizes.window],
            scratch: Vec::with_capacity(sizes.floor_len),
            config,
            imu_rate_hz: fs,
            sizes,
            denoiser,
            state,
        })
    }

    /// Validates the config and precomputes what depends only on window and frequencies.
    fn build(c: &DetectorConfig, fs: f64) -> Result<(Sizes, Denoiser), DetectorError> {
        let samples = |s: f64| (s * fs).round() as usize;
        let hop = samples(positive("hop_s", c.hop_s)?).max(1);
        let window = match c.method {
            Method::Wavelet => {
                let block = 1usize << c.wavelet_levels.min(10);
                let n = (positive("wavelet_window_s", c.wavelet_window_s)? * fs).ceil() as usize;
                n.div_ceil(block) * block
            }
            _ => samples(positive("window_s", c.window_s)?),
        };
        if window < 8 || hop > window {
            return Err(cfg_err(
                "window_s",
                format!("window of {window} samples must be >= 8 and >= the hop ({hop})"),
            ));
        }
        let denoiser = match c.method {
            Method::Wavelet => {
                let bank = Db8Bank::new(window, c.wavelet_levels)
                    .ok_or_else(|| cfg_err("wavelet_levels", format!("{} not usable", c.wavelet_levels)))?;
                Denoiser::Wavelet {
                    bank,
                    scale: non_negative("wavelet_threshold_scale", c.wavelet_threshold_scale)?,
                }
            }
            _ => {
                let omegas = fos_omegas(c, fs, window)?;
                let cands = CandidateSet::sinusoids(window, &omegas, true)
                    .map_err(|e| cfg_err("fos_min_freq_hz", e.to_string()))?;
                let ws = Box::new(FosWorkspace::new(&cands, c.fos_max_terms));
                let stop = FosStop {
                    max_terms: c.fos_max_terms,
                    mse_ratio: non_negative("fos_mse_ratio", c.fos_mse_ratio)?,
                    wgn_test: c.fos_wgn_stop,
                };
                Denoiser::Fos { cands, ws, stop }
            }
        };
        let gyro_half = samples(non_negative("gyro_smooth_s", c.gyro_smooth_s)?) / 2;
        let gap = samples(non_negative("merge_gap_s", c.merge_gap_s)?);
        let hops = |s: f64| ((s * fs) / hop as f64).round().max(1.0) as usize;
        let floor_len = hops(positive("floor_window_s", c.floor_window_s)?);
        let floor_min = hops(positive("floor_min_s", c.floor_min_s)?).min(floor_len);
        let floor_update = hops(positive("floor_update_s", c.floor_update_s)?);
        let floor_fast = hops(positive("floor_fast_s", c.floor_fast_s)?).min(floor_len);
        let lead = (window - hop) / 2 + hop - 1;
        let latency = lead.max(gyro_half) + gap;
        let max_latency = positive("max_latency_s", c.max_latency_s)?;
        if latency as f64 / fs > max_latency {
            return Err(cfg_err(
                "max_latency_s",
                format!(
                    "window/hop/merge gap give a worst-case lag of {:.3} s > {max_latency} s",
                    latency as f64 / fs
                ),
            ));
        }
        for (f, v) in [
            ("accel_k_mad", c.accel_k_mad),
            ("accel_z_sigma", c.accel_z_sigma),
            ("gyro_k_mad", c.gyro_k_mad),
            ("accel_min_threshold_mps2", c.accel_min_threshold_mps2),
            ("bend_min_rate_rad_s", c.bend_min_rate_rad_s),
            ("weld_max_duration_s", c.weld_max_duration_s),
            ("weld_span_peak_fraction", c.weld_span_peak_fraction),
            ("bend_min_coherent_angle_rad", c.bend_min_coherent_angle_rad),
            ("bend_min_coherence", c.bend_min_coherence),
            ("bend_min_angle_rad", c.bend_min_angle_rad),
            ("min_speed_mps", c.min_speed_mps),
            ("joint_length_m", c.joint_length_m),
            ("weld_prior_tolerance_m", c.weld_prior_tolerance_m),
        ] {
            non_negative(f, v)?;
        }
        positive("speed_window_s", c.speed_window_s)?;
        positive("weld_prior_in_factor", c.weld_prior_in_factor)?;
        positive("weld_prior_out_factor", c.weld_prior_out_factor)?;
        // A power of two, so a ring index is a mask rather than a 64-bit division.
        let ring = (2 * (window + 2 * gyro_half + gap) + 16).next_power_of_two();
        Ok((
            Sizes {
                window,
                hop,
                gyro_half,
                gap,
                ring,
                floor_len,
                floor_min,
                floor_update,
                floor_fast,
                latency,
            },
            denoiser,
        ))
    }

    pub fn config(&self) -> &DetectorConfig {
        &self.config
    }
    pub fn imu_rate_hz(&self) -> f64 {
        self.imu_rate_hz
    }
    /// Worst-case lag of the watermark behind the newest IMU sample, once the first
    /// window has filled (samples).
    pub fn latency_samples(&self) -> usize {
        self.sizes.latency
    }
    /// [`Self::latency_samples`] at the nominal rate (s); ≤ `config.max_latency_s`.
    pub fn latency_s(&self) -> f64 {
        self.sizes.latency as f64 / self.imu_rate_hz
    }
    /// Window length actually used (samples).
    pub fn window_samples(&self) -> usize {
        self.sizes.window
    }
    /// Time up to which every sample is classified; `None` before the first window.
    pub fn classified_up_to_s(&self) -> Option<f64> {
        match &self.state.open {
            Some(o) => Some(o.t_last_active_s),
            None => self.state.last_classified_t_s,
        }
    }
    /// Start of the junction in progress, if any: samples from it to the watermark are junction.
    pub fn open_junction_start_s(&self) -> Option<f64> {
        self.state.open.map(|o| o.t_start_s)
    }
    /// Current thresholds (accel m/s², turn rate rad/s), once the noise floor has warmed up.
    pub fn thresholds(&self) -> (Option<f64>, Option<f64>) {
        (self.accel_threshold(), self.gyro_threshold())
    }
    /// Samples rejected as invalid so far.
    pub fn rejected_samples(&self) -> u64 {
        self.state.rejected
    }
    pub fn pop_event(&mut self) -> Option<JunctionEvent> {
        self.state.events.pop_front()
    }
    pub fn drain_events(&mut self) -> Vec<JunctionEvent> {
        self.state.events.drain(..).collect()
    }

    pub fn push_odometer(&mut self, t_s: f64, distance_m: f64) -> Result<(), DetectorError> {
        let last = self.state.odo.last().map(|v| v[0]);
        self.check_time("odometer", t_s, last)?;
        if !distance_m.is_finite() {
            return self.reject("odometer", t_s, "distance_m", "not finite");
        }
        self.state.odo.push([t_s, distance_m, 0.0]);
        Ok(())
    }

    pub fn push_attitude(&mut self, t_s: f64, heading_rad: f64, pitch_rad: f64) -> Result<(), DetectorError> {
        let last = self.state.att.last().map(|v| v[0]);
        self.check_time("attitude", t_s, last)?;
        if !(heading_rad.is_finite() && pitch_rad.is_finite()) {
            return self.reject("attitude", t_s, "heading_rad/pitch_rad", "not finite");
        }
        self.state.att.push([t_s, heading_rad, pitch_rad]);
        Ok(())
    }

    pub fn push_imu(&mut self, inc: &ImuIncrement) -> Result<(), DetectorError> {
        self.check_time("imu", inc.t_s, self.state.last_t_s)?;
        if !(inc.dt_s.is_finite() && inc.dt_s > 0.0) {
            return self.reject("imu", inc.t_s, "dt_s", "must be finite and > 0");
        }
        let ok = |v: &nalgebra::Vector3<f64>| v.iter().all(|x| x.is_finite());
        if !ok(&inc.dtheta_rad) || !ok(&inc.dv_mps) {
            return self.reject("imu", inc.t_s, "dtheta_rad/dv_mps", "not finite");
        }
        let s = &mut self.state;
        let i = s.n_pushed;
        let k = self.idx(i);
        let s = &mut self.state;
        s.t_s[k] = inc.t_s;
        s.fx[k] = inc.dv_mps.x / inc.dt_s;
        s.wy[k] = inc.dtheta_rad.y / inc.dt_s;
        s.wz[k] = inc.dtheta_rad.z / inc.dt_s;
        s.wx[k] = inc.dtheta_rad.x / inc.dt_s;
        s.last_t_s = Some(inc.t_s);
        s.n_pushed += 1;
        let n = self.state.n_pushed;
        let h = self.sizes.gyro_half as u64;
        if n > h {
            self.smooth_gyro(n - 1 - h);
        }
        let (w, hop) = (self.sizes.window as u64, self.sizes.hop as u64);
        if n >= w && (n - w).is_multiple_of(hop) {
            self.run_window(n - w, false);
        }
        self.classify();
        Ok(())
    }

    /// End of data: classifies the tail with truncated windows and closes any open junction.
    pub fn finish(&mut self) {
        if self.state.finished {
            return;
        }
        let n = self.state.n_pushed;
        for j in self.state.gyro_ready..n {
            self.smooth_gyro(j);
        }
        let w = self.sizes.window as u64;
        if n >= w {
            if self.state.acc_ready < n {
                self.run_window(n - w, true);
            }
        } else {
            self.state.acc_ready = n;
        }
        self.classify();
        if let Some(b) = self.state.burst.take() {
            self.close_burst(b);
        }
        if let Some(o) = self.state.open.take() {
            self.close(o);
        }
        self.state.finished = true;
    }

    pub fn freeze(&self) -> DetectorSnapshot {
        DetectorSnapshot {
            imu_rate_hz: self.imu_rate_hz,
            config: self.config.clone(),
            state: self.state.clone(),
        }
    }

    pub fn thaw(snapshot: DetectorSnapshot) -> Result<Self, DetectorError> {
        let mut d = Self::new(snapshot.config, snapshot.imu_rate_hz)?;
        let s = &snapshot.state;
        let ring = d.sizes.ring;
        let sizes_ok = [&s.t_s, &s.fx, &s.wy, &s.wz, &s.wx, &s.amp, &s.rate]
            .iter()
            .all(|v| v.len() == ring)
            && s.acc_floor.buf.len() == d.sizes.floor_len
            && s.acc_fast.buf.len() == d.sizes.floor_fast
            && s.odo.buf.len() == d.state.odo.buf.len()
            && s.att.buf.len() == d.state.att.buf.len();
        if !sizes_ok {
            return Err(DetectorError::Snapshot(
                "buffer sizes do not match the config".into(),
            ));
        }
        d.state = snapshot.state;
        Ok(d)
    }

    fn check_time(&mut self, stream: &'static str, t_s: f64, last: Option<f64>) -> Result<(), DetectorError> {
        if self.state.finished {
            return Err(DetectorError::Finished);
        }
        if !t_s.is_finite() {
            return self.reject(stream, t_s, "t_s", "not finite");
        }
        if let Some(l) = last {
            if t_s <= l {
                return self.reject(stream, t_s, "t_s", format!("not after the previous {l}"));
            }
        }
        Ok(())
    }

    fn reject(
        &mut self,
        stream: &'static str,
        t_s: f64,
        field: &'static str,
        message: impl Into<String>,
    ) -> Result<(), DetectorError> {
        self.state.rejected += 1;
        Err(DetectorError::Input {
            stream,
            t_s,
            field,
            message: message.into(),
        })
    }

    fn idx(&self, i: u64) -> usize {
        (i & (self.sizes.ring as u64 - 1)) as usize
    }

    /// Turn rate of sample j: |centred mean of (ω_y, ω_z)| − Ω_ie, roll-invariant.
    /// Called for j = 0, 1, 2, … in order, so the window sum slides by a sample at a time
    /// (O(1) per sample instead of O(window); see [`GYRO_RESUM_EVERY`] for its drift bound).
    fn smooth_gyro(&mut self, j: u64) {
        let h = self.sizes.gyro_half as u64;
        let lo = j.saturating_sub(h);
        let hi = (j + h).min(self.state.n_pushed - 1);
        let [sy, sz] = self.gyro_window_sum(lo, hi);
        let inv = 1.0 / (hi - lo + 1) as f64;
        let rate = ((sy * inv).hypot(sz * inv) - OMEGA_IE).max(0.0);
        let k = self.idx(j);
        self.state.rate[k] = rate;
        self.state.gyro_hop_max = self.state.gyro_hop_max.max(rate);
        self.state.gyro_ready = j + 1;
    }

    /// (Σω_y, Σω_z) over `lo..=hi`: the running sum slid forward, or summed directly
    /// when it is due a resummation or does not lead up to this window.
    fn gyro_window_sum(&mut self, lo: u64, hi: u64) -> [f64; 2] {
        let g = match self.state.gyro_sum {
            Some(g) if g.slides < GYRO_RESUM_EVERY && g.lo <= lo && g.hi <= hi && lo <= g.hi + 1 => {
                let mut sum = g.sum;
                for i in g.lo..lo {
                    let k = self.idx(i);
                    sum[0] -= self.state.wy[k];
                    sum[1] -= self.state.wz[k];
                }
                for i in g.hi + 1..=hi {
                    let k = self.idx(i);
                    sum[0] += self.state.wy[k];
                    sum[1] += self.state.wz[k];
                }
                GyroSum {
                    lo,
                    hi,
                    sum,
                    slides: g.slides + 1,
                }
            }
            _ => GyroSum {
                lo,
                hi,
                sum: self.gyro_window_sum_direct(lo, hi),
                slides: 0,
            },
        };
        self.state.gyro_sum = Some(g);
        g.sum
    }

    /// (Σω_y, Σω_z) over `lo..=hi`, summed in order.
    fn gyro_window_sum_direct(&self, lo: u64, hi: u64) -> [f64; 2] {
        let (mut sy, mut sz) = (0.0, 0.0);
        for i in lo..=hi {
            let k = self.idx(i);
            sy += self.state.wy[k];
            sz += self.state.wz[k];
        }
        [sy, sz]
    }

    /// Denoises the window starting at sample `s` and assigns amplitudes to its central hop
    /// (or, for the first window, everything before it too; at the end, the whole tail).
    fn run_window(&mut self, s: u64, tail: bool) {
        let (w, hop) = (self.sizes.window, self.sizes.hop);
        for n in 0..w {
            self.y[n] = self.state.fx[self.idx(s + n as u64)];
        }
        let mean = self.y.iter().sum::<f64>() / w as f64;
        let sigma = (self.y.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / w as f64).sqrt();
        let end = if tail {
            s + w as u64
        } else {
            s + ((w - hop) / 2 + hop) as u64
        };
        let (lo, hi) = ((self.state.acc_ready - s) as usize, (end - s) as usize);
        match &mut self.denoiser {
            Denoiser::Fos { cands, ws, stop } => {
                // Finite by construction (push_imu rejects non-finite samples).
                if ws.fit(cands, &self.y, stop).is_ok() {
                    for n in lo..hi {
                        self.out[n] = ws.output_at(cands, n, false);
                    }
                } else {
                    self.out.iter_mut().for_each(|v| *v = 0.0);
                }
            }
            Denoiser::Wavelet { bank, scale } => {
                bank.denoise_details(&self.y, *scale, &mut self.out);
            }
        }
        let mut stat = 0.0f64;
        for j in self.state.acc_ready..end {
            let a = self.out[(j - s) as usize].abs();
            let k = self.idx(j);
            self.state.amp[k] = a;
            stat = stat.max(a);
        }
        self.state.acc_ready = end;
        let center_t = self.state.t_s[self.idx(s + (w / 2) as u64)];
        self.update_floors(stat, sigma, center_t);
    }

    fn update_floors(&mut self, amp_stat: f64, sigma: f64, t_s: f64) {
        let (min, every) = (self.sizes.floor_min, self.sizes.floor_update);
        let moving = self.config.method != Method::Fused
            || self.speed_at(t_s).is_none_or(|v| v >= self.config.min_speed_mps);
        let s = &mut self.state;
        // Fused learns the accel floor only while moving: vibration scales with speed, so
        // a floor learned in the launcher would arm the detector far too low.
        if moving {
            s.acc_floor.push(amp_stat, min, every, &mut self.scratch);
            s.sigma_floor.push(sigma, min, every, &mut self.scratch);
            let fast = self.sizes.floor_fast;
            s.acc_fast.push(amp_stat, fast, 1, &mut self.scratch);
            s.sigma_fast.push(sigma, fast, 1, &mut self.scratch);
        }
        // Likewise the gyro floor: a launcher-quiet floor would call vibration a bend;
        // and not inside a bend, whose turn rate is not noise (a long field bend would
        // lift the floor over itself).
        let in_bend = s.open.is_some_and(|o| o.gyro_seen);
        if moving && !in_bend {
            s.gyro_floor.push(s.gyro_hop_max, min, every, &mut self.scratch);
        }
        s.gyro_hop_max = 0.0;
    }

    fn accel_threshold(&self) -> Option<f64> {
        let s = &self.state;
        let k = self.config.accel_k_mad;
        let a = s.acc_floor.upper(k)?;
        let a_fast = s.acc_fast.upper(k).unwrap_or(0.0);
        let sigma = s.sigma_floor.median.max(s.sigma_fast.median);
        Some(
            a.max(a_fast)
                .max(sigma * self.config.accel_z_sigma)
                .max(self.config.accel_min_threshold_mps2),
        )
    }

    fn gyro_threshold(&self) -> Option<f64> {
        let g = self.state.gyro_floor.upper(self.config.gyro_k_mad)?;
        Some(g.max(self.config.bend_min_rate_rad_s))
    }

    /// The turn rate an open bend stays open above: a fraction of the threshold, but not
    /// into the straight pipe's own noise (vibration kept a bend open past its end).
    fn gyro_hold_level(&self) -> Option<f64> {
        let noise = self.state.gyro_floor.upper(self.config.bend_hold_k_mad)?;
        Some((self.gyro_threshold()? * self.config.bend_hold_fraction).max(noise))
    }

    /// Odometer speed over the speed window ending at t (m/s).
    fn speed_at(&self, t_s: f64) -> Option<f64> {
        let w = self.config.speed_window_s;
        let (d1, _) = self.state.odo.at(t_s, false)?;
        let (d0, _) = self.state.odo.at(t_s - w, false)?;
        Some((d1 - d0).abs() / w)
    }

    /// Fused weld prior: welds recur every joint length after the last detected one.
    fn weld_prior_factor(&self, distance_m: Option<f64>) -> f64 {
        let c = &self.config;
        let (Some(d), Some(last)) = (distance_m, self.state.last_weld_distance_m) else {
            return 1.0;
        };
        if c.method != Method::Fused || c.joint_length_m <= 0.0 {
            return 1.0;
        }
        if weld_prior(d - last, c.joint_length_m, c.weld_prior_tolerance_m) {
            c.weld_prior_in_factor
        } else {
            c.weld_prior_out_factor
        }
    }

    fn min_prior_factor(&self) -> f64 {
        if self.config.method == Method::Fused && self.config.joint_length_m > 0.0 {
            self.config
                .weld_prior_in_factor
                .min(self.config.weld_prior_out_factor)
                .min(1.0)
        } else {
            1.0
        }
    }

    fn classify(&mut self) {
        let upto = self.state.acc_ready.min(self.state.gyro_ready);
        let thr_acc = self.accel_threshold();
        let thr_gyro = self.gyro_threshold();
        let hold_gyro = self.gyro_hold_level();
        let dt = 1.0 / self.imu_rate_hz;
        let fused = self.config.method == Method::Fused;
        while self.state.next_class < upto {
            let j = self.state.next_class;
            let k = self.idx(j);
            let (t, amp, rate) = (self.state.t_s[k], self.state.amp[k], self.state.rate[k]);
            self.state.roll_rad += self.state.wx[k] * dt;
            // Cheap test first: the odometer look-ups run only for samples that could pass.
            let mut acc_on = thr_acc.is_some_and(|thr| {
                amp > thr * self.min_prior_factor() && {
                    let d = self.state.odo.at(t, false).map(|v| v.0);
                    amp > thr * self.weld_prior_factor(d)
                }
            });
            if fused && acc_on {
                acc_on = self.speed_at(t).is_none_or(|v| v >= self.config.min_speed_mps);
            }
            let level = match self.state.open {
                Some(o) if o.gyro_seen => hold_gyro,
                _ => thr_gyro,
            };
            let gyro_on = fused && level.is_some_and(|l| rate > l);
            if fused && self.config.welds_inside_bends {
                self.track_burst(j, t, amp, acc_on);
            }
            if (acc_on || gyro_on) && self.state.open.is_none() {
                self.open_at(t);
            }
            if let Some(o) = self.state.open.as_mut() {
                // Body y/z rate rotated by the integrated roll into a frame that does not
                // roll; only an open junction integrates it, so straight pipe skips the trig.
                let (sin_r, cos_r) = self.state.roll_rad.sin_cos();
                let (wy, wz) = (self.state.wy[k], self.state.wz[k]);
                let (turn_y, turn_z) = (wy * cos_r - wz * sin_r, wy * sin_r + wz * cos_r);
                o.run_peak_amp = o.run_peak_amp.max(amp);
                o.run_peak_rate = o.run_peak_rate.max(rate);
                o.run_deflection += rate * dt;
                o.run_turn[0] += turn_y * dt;
                o.run_turn[1] += turn_z * dt;
                if acc_on || gyro_on {
                    o.last_active = j;
                    o.t_last_active_s = t;
                    o.gyro_seen |= gyro_on;
                    o.peak_amp = o.run_peak_amp;
                    o.peak_rate = o.run_peak_rate;
                    o.deflection = o.run_deflection;
                    o.turn = o.run_turn;
                } else if j - o.last_active > self.sizes.gap as u64 {
                    let o = self.state.open.take().expect("open checked above");
                    self.close(o);
                }
            }
            self.state.last_classified_t_s = Some(t);
            self.state.next_class += 1;
        }
    }

    fn open_at(&mut self, t_s: f64) {
        let d = self.state.odo.at(t_s, false).map_or(0.0, |v| v.0);
        self.state.open = Some(OpenJunction {
            t_start_s: t_s,
            start_index: self.state.next_class,
            distance_start_m: d,
            attitude_start: self.state.att.at(t_s, true),
            last_active: self.state.next_class,
            t_last_active_s: t_s,
            gyro_seen: false,
            run_peak_amp: 0.0,
            run_peak_rate: 0.0,
            run_deflection: 0.0,
            run_turn: [0.0; 2],
            turn: [0.0; 2],
            peak_amp: 0.0,
            peak_rate: 0.0,
            deflection: 0.0,
        });
    }

    /// Fused, accel-only: the first and last samples of the junction whose amplitude
    /// reaches `weld_span_peak_fraction` of its peak, while they are still in the ring.
    fn trimmed_span(&self, start_index: u64, last_active: u64, peak_amp: f64) -> Option<(f64, f64)> {
        let frac = self.config.weld_span_peak_fraction;
        let in_ring = self.state.n_pushed - start_index <= self.sizes.ring as u64;
        if self.config.method != Method::Fused || frac <= 0.0 || !in_ring {
            return None;
        }
        let level = frac * peak_amp;
        let last = last_active.max(start_index);
        let loud = |j: &u64| self.state.amp[self.idx(*j)] >= level;
        let first = (start_index..=last).find(loud)?;
        let end = (first..=last).rev().find(loud)?;
        Some((self.state.t_s[self.idx(first)], self.state.t_s[self.idx(end)]))
    }

    /// Follows runs of accel exceedances on their own (see [`Self::close_burst`]).
    fn track_burst(&mut self, j: u64, t_s: f64, amp: f64, acc_on: bool) {
        let gap = self.sizes.gap as u64;
        match self.state.burst.as_mut() {
            None if acc_on => {
                self.state.burst = Some(Burst {
                    t_start_s: t_s,
                    start_index: j,
                    last_active: j,
                    t_last_active_s: t_s,
                    run_peak_amp: amp,
                    peak_amp: amp,
                });
            }
            None => {}
            Some(b) => {
                b.run_peak_amp = b.run_peak_amp.max(amp);
                if acc_on {
                    b.last_active = j;
                    b.t_last_active_s = t_s;
                    b.peak_amp = b.run_peak_amp;
                } else if j - b.last_active > gap {
                    let b = self.state.burst.take().expect("burst checked above");
                    self.close_burst(b);
                }
            }
        }
    }

    /// A finished burst inside the open junction is kept as a weld event, emitted if
    /// the junction turns out a bend (or a rejected, incoherent gyro junction); an
    /// accel-only junction reports the weld itself.
    fn close_burst(&mut self, b: Burst) {
        let inside = self.state.open.is_some_and(|o| b.t_start_s >= o.t_start_s);
        let short = b.t_last_active_s - b.t_start_s <= self.config.weld_max_duration_s;
        if !inside || !short || self.state.nested.len() >= MAX_NESTED_WELDS {
            return;
        }
        let (t0, t1) = self
            .trimmed_span(b.start_index, b.last_active, b.peak_amp)
            .unwrap_or((b.t_start_s, b.t_last_active_s));
        let d = |t: f64| self.state.odo.at(t, false).map_or(0.0, |v| v.0);
        let (dh, dp) = self.attitude_change(self.state.att.at(t0, true), self.state.att.at(t1, true));
        let (d0, d1) = (d(t0), d(t1));
        self.state.nested.push(JunctionEvent {
            t_start_s: t0,
            t_end_s: t1,
            distance_start_m: d0,
            distance_end_m: d1,
            peak_amplitude: b.peak_amp,
            peak_turn_rate_rad_s: 0.0,
            deflection_rad: 0.0,
            kind: JunctionKind::Weld,
            heading_change_rad: dh,
            pitch_change_rad: dp,
        });
    }

    fn close(&mut self, mut o: OpenJunction) {
        let trim = if o.gyro_seen {
            None
        } else {
            self.trimmed_span(o.start_index, o.last_active, o.peak_amp)
        };
        if let Some((t0, t1)) = trim {
            o.t_start_s = t0;
            o.t_last_active_s = t1;
            o.distance_start_m = self.state.odo.at(t0, false).map_or(0.0, |v| v.0);
            o.attitude_start = self.state.att.at(t0, true);
        }
        let nested = std::mem::take(&mut self.state.nested);
        if o.gyro_seen && !self.coherent_turn(&o) {
            self.emit_nested(nested);
            return;
        }
        let t_end = o.t_last_active_s;
        let d_end = self.state.odo.at(t_end, false).map_or(0.0, |v| v.0);
        let end = self.state.att.at(t_end, true);
        let (dh, dp) = self.attitude_change(o.attitude_start, end);
        self.note_vertical(o.attitude_start, end);
        let c = &self.config;
        let kind = if o.gyro_seen || o.deflection >= c.bend_min_angle_rad {
            JunctionKind::Bend
        } else if t_end - o.t_start_s <= c.weld_max_duration_s {
            JunctionKind::Weld
        } else {
            JunctionKind::Fitting
        };
        if kind == JunctionKind::Weld {
            self.state.last_weld_distance_m = Some(0.5 * (o.distance_start_m + d_end));
        }
        self.state.events.push_back(JunctionEvent {
            t_start_s: o.t_start_s,
            t_end_s: t_end,
            distance_start_m: o.distance_start_m,
            distance_end_m: d_end,
            peak_amplitude: o.peak_amp,
            peak_turn_rate_rad_s: o.peak_rate,
            deflection_rad: o.deflection,
            kind,
            heading_change_rad: dh,
            pitch_change_rad: dp,
        });
        // Welds inside a bend follow it (time order of starts); a junction that is not
        // a bend reported its own weld already.
        if kind == JunctionKind::Bend {
            self.emit_nested(nested);
        }
    }

    /// Heading and pitch change (rad) between two (heading, pitch) samples. A vertical end
    /// has no heading of its own: an end in a vertical run keeps the start's heading, a
    /// start in one the heading the pipe had when it turned vertical. So an elbow into a
    /// riser reports no heading change, and the elbow out of it the whole turn made in
    /// between, instead of two differences of atan2 noise.
    fn attitude_change(&self, start: Option<(f64, f64)>, end: Option<(f64, f64)>) -> (f64, f64) {
        let (Some((h0, p0)), Some((h1, p1))) = (start, end) else {
            return (0.0, 0.0);
        };
        let h0 = match self.state.heading_into_vertical_rad {
            Some(h) if p0.abs() > VERTICAL_PITCH_RAD => h,
            _ => h0,
        };
        let h1 = if p1.abs() > VERTICAL_PITCH_RAD { h0 } else { h1 };
        (wrap_pi(h1 - h0), p1 - p0)
    }

    /// Remembers the heading a junction carried the pipe into a vertical run with.
    fn note_vertical(&mut self, start: Option<(f64, f64)>, end: Option<(f64, f64)>) {
        let (Some((h0, p0)), Some((_, p1))) = (start, end) else {
            return;
        };
        if p1.abs() > VERTICAL_PITCH_RAD && p0.abs() <= VERTICAL_PITCH_RAD {
            self.state.heading_into_vertical_rad = Some(h0);
        }
    }

    fn emit_nested(&mut self, nested: Vec<JunctionEvent>) {
        if let Some(w) = nested.last() {
            self.state.last_weld_distance_m = Some(0.5 * (w.distance_start_m + w.distance_end_m));
        }
        self.state.events.extend(nested);
    }

    /// Whether a gyro junction turned about one axis (see `bend_min_coherence`).
    fn coherent_turn(&self, o: &OpenJunction) -> bool {
        let c = &self.config;
        let turn = o.turn[0].hypot(o.turn[1]);
        turn >= c.bend_min_coherent_angle_rad && turn >= c.bend_min_coherence * o.deflection
    }
}

/// Whether `since_last_m` after a weld is within `tol_m` of a whole number (≥ 1) of joints.
pub fn weld_prior(since_last_m: f64, joint_length_m: f64, tol_m: f64) -> bool {
    let k = (since_last_m / joint_length_m).round();
    k >= 1.0 && (since_last_m - k * joint_length_m).abs() <= tol_m
}

/// Candidate digital frequencies (rad/sample) of the FOS band, below 0.95 Nyquist.
fn fos_omegas(c: &DetectorConfig, fs: f64, window: usize) -> Result<Vec<f64>, DetectorError> {
    let f0 = positive("fos_min_freq_hz", c.fos_min_freq_hz)?;
    let f1 = positive("fos_max_freq_hz", c.fos_max_freq_hz)?;
    let step = if c.fos_freq_step_hz > 0.0 {
        c.fos_freq_step_hz
    } else {
        fs / window as f64
    };
    let nyq = 0.95 * fs / 2.0;
    let mut out = Vec::new();
    let mut f = f0;
    while f <= f1 + 1e-9 && f < nyq {
        out.push(2.0 * std::f64::consts::PI * f / fs);
        f += step;
    }
    if out.is_empty() {
        return Err(cfg_err(
            "fos_min_freq_hz",
            format!("no candidate frequency in [{f0}, {f1}] Hz below 0.95 Nyquist {nyq} Hz"),
        ));
    }
    Ok(out)
}

/// Offline path: the same events as feeding [`JunctionDetector`] sample by sample, with
/// each odometer sample pushed before the first IMU sample that is not earlier than it.
pub fn detect_batch(
    config: &DetectorConfig,
    imu_rate_hz: f64,
    imu: &[ImuIncrement],
    odo: &[(f64, f64)],
) -> Result<Vec<JunctionEvent>, DetectorError> {
    let mut d = JunctionDetector::new(config.clone(), imu_rate_hz)?;
    let mut events = Vec::new();
    let mut o = 0;
    for inc in imu {
        while o < odo.len() && odo[o].0 <= inc.t_s {
            // A rejected sample is counted and skipped, as online.
            let _ = d.push_odometer(odo[o].0, odo[o].1);
            o += 1;
        }
        let _ = d.push_imu(inc);
        events.extend(d.drain_events());
    }
    for &(t, dist) in &odo[o..] {
        let _ = d.push_odometer(t, dist);
    }
    d.finish();
    events.extend(d.drain_events());
    Ok(events)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    /// Rate of sample j from the direct in-order window sum (the pre-running-sum code).
    fn direct_rate(d: &JunctionDetector, j: u64) -> f64 {
        let h = d.sizes.gyro_half as u64;
        let (lo, hi) = (j.saturating_sub(h), (j + h).min(d.state.n_pushed - 1));
        let [sy, sz] = d.gyro_window_sum_direct(lo, hi);
        let inv = 1.0 / (hi - lo + 1) as f64;
        ((sy * inv).hypot(sz * inv) - OMEGA_IE).max(0.0)
    }

    #[test]
    fn running_gyro_sum_stays_within_its_rounding_bound_of_the_direct_sum() {
        let fs = 1000.0;
        let mut d = JunctionDetector::new(DetectorConfig::default(), fs).unwrap();
        let w = (2 * d.sizes.gyro_half + 1) as f64;
        // Large offsets with small wiggles: the cancellation a running sum is worst at.
        let mut seed = 12345u64;
        let mut noise = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let n = 5 * GYRO_RESUM_EVERY as u64 + 300;
        let mut max_w = 0.0f64;
        let (mut max_err, mut resums) = (0.0f64, 0);
        let check = |d: &JunctionDetector, j: u64, max_w: f64| {
            // Per component: the direct sum's (W−1)ε·Σ|ω| plus two roundings per slide,
            // all ≤ W·max|ω|, over at most GYRO_RESUM_EVERY slides; the mean divides by W,
            // the norm of a 2-vector multiplies by at most √2; hypot and the scale by 1/W
            // add a few ε of the rate.
            let per_component = (w + 2.0 * f64::from(GYRO_RESUM_EVERY)) * f64::EPSILON * max_w;
            let bound = std::f64::consts::SQRT_2 * per_component + 4.0 * f64::EPSILON * 3.0 * max_w;
            let err = (d.state.rate[d.idx(j)] - direct_rate(d, j)).abs();
            assert!(
                err <= bound,
                "sample {j}: |running − direct| = {err:e} > {bound:e}"
            );
            err
        };
        for i in 0..n {
            let t = i as f64 / fs;
            let rate = Vector3::new(
                0.01 * noise(),
                2.0 + 0.3 * (7.0 * t).sin() + 1e-3 * noise(),
                -1.5 + 0.2 * (3.0 * t).cos() + 1e-3 * noise(),
            );
            max_w = max_w.max(rate.amax());
            let inc = ImuIncrement {
                t_s: (i + 1) as f64 / fs,
                dt_s: 1.0 / fs,
                dtheta_rad: rate / fs,
                dv_mps: Vector3::new(0.2 * noise(), 0.0, -9.8) / fs,
            };
            d.push_imu(&inc).unwrap();
            if d.state.gyro_ready > 0 {
                max_err = max_err.max(check(&d, d.state.gyro_ready - 1, max_w));
                resums += usize::from(d.state.gyro_sum.is_some_and(|g| g.slides == 0));
            }
        }
        let ready = d.state.gyro_ready;
        d.finish();
        // The tail: the window shrinks at the end of data, the sum slides off its old end.
        for j in ready..n {
            max_err = max_err.max(check(&d, j, max_w));
        }
        assert!(resums >= 5, "the running sum was resummed {resums} times");
        assert!(
            max_err > 0.0,
            "running and direct sums never differed: the test is vacuous"
        );
    }

    #[test]
    fn a_snapshot_without_the_running_sum_resumes_from_a_direct_sum() {
        let fs = 1000.0;
        let mut d = JunctionDetector::new(DetectorConfig::default(), fs).unwrap();
        let inc = |i: u64| ImuIncrement {
            t_s: (i + 1) as f64 / fs,
            dt_s: 1.0 / fs,
            dtheta_rad: Vector3::new(0.0, 0.3 + 1e-4 * (i % 7) as f64, -0.1) / fs,
            dv_mps: Vector3::new(0.0, 0.0, -9.8) / fs,
        };
        for i in 0..500 {
            d.push_imu(&inc(i)).unwrap();
        }
        let mut snap = d.freeze();
        snap.state.gyro_sum = None;
        let mut e = JunctionDetector::thaw(snap).unwrap();
        e.push_imu(&inc(500)).unwrap();
        let j = e.state.gyro_ready - 1;
        assert_eq!(e.state.rate[e.idx(j)], direct_rate(&e, j));
        assert_eq!(e.state.gyro_sum.map(|g| g.slides), Some(0));
    }
}
