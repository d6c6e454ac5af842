//! `simulate`: writes a run folder by streaming every sensor file (a 10-hour 400 Hz run
//! never sits in memory) through pignav-core's CSV writer and record types.

use crate::plan::Plan;
use crate::scenario::{Kind, Scenario};
use crate::sensors::{gauss, imu_spec, noise_rng, stream, ImuErrorModel, OdometerModel, OdometerSamples};
use crate::trajectory::Trajectory;
use crate::SimError;
use pignav_core::attitude::{wrap_deg_360, wrap_pi};
use pignav_core::earth;
use pignav_core::imu::ImuIncrement;
use pignav_core::runfolder::{
    names, write_csv, AgmRecord, AgmSpec, CsvWriter, EndConfig, FeatureRecord, FeatureTruth, ImuForm,
    JunctionTruth, Landmark, OdometerSpec, PipeSpec, RunConfig, StartConfig, TruthRow,
};
use std::fmt::Write as _;
use std::path::Path;

/// What a simulation wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct SimSummary {
    pub imu_samples: u64,
    pub odometer_samples: u64,
    pub truth_rows: u64,
    /// True path length travelled (m).
    pub length_m: f64,
    pub duration_s: f64,
    /// Pipe joints (girth welds + 1) for a pipeline; 0 otherwise.
    pub joints: usize,
    pub welds: usize,
    pub bumps: usize,
    pub bends: usize,
    pub agms: usize,
    pub findings: usize,
    pub landmarks: usize,
}

impl std::fmt::Display for SimSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} IMU samples, {} odometer samples, {:.1} m in {:.1} s, {} joints ({} welds), {} bumps, \
             {} bends, {} AGMs, {} findings, {} landmarks",
            self.imu_samples,
            self.odometer_samples,
            self.length_m,
            self.duration_s,
            self.joints,
            self.welds,
            self.bumps,
            self.bends,
            self.agms,
            self.findings,
            self.landmarks
        )
    }
}

/// Simulates scenario `s` with noise seed `seed` into the run folder `out` (created if
/// needed; existing files of the contract are overwritten).
pub fn simulate(s: &Scenario, seed: u64, out: &Path) -> Result<SimSummary, SimError> {
    std::fs::create_dir_all(out).map_err(SimError::io(out))?;
    let traj = Trajectory::new(s);
    let plan = traj.plan();
    let imu_samples = write_imu(&traj, s, seed, &out.join(names::IMU))?;
    let odo = OdometerModel::new(&s.odometer, &plan.surges(), seed, s.errors);
    let heading0 = s.start.heading.to_radians();
    let odometer_samples = write_odometer(&traj, &odo, s.rates.odometer_hz, heading0, out)?;
    let truth_rows = write_truth(&traj, s.rates.truth_hz, out)?;
    let junctions: Vec<JunctionTruth> = plan
        .junctions
        .iter()
        .map(|j| JunctionTruth {
            t_start: j.t_start_s,
            t_end: j.t_end_s,
            distance_start: j.s_start_m,
            distance_end: j.s_end_m,
            kind: j.kind.to_owned(),
            heading_change: j.heading_change_deg,
            pitch_change: j.pitch_change_deg,
        })
        .collect();
    let p = out.join(names::JUNCTIONS_TRUTH);
    write_csv(&p, &junctions).map_err(SimError::io(&p))?;
    if s.kind == Kind::Pipeline {
        write_findings(&traj, &odo, heading0, out)?;
        write_agms(&traj, s, seed, out)?;
    }
    if s.kind == Kind::Corridor {
        let rows: Vec<Landmark> = plan
            .landmarks
            .iter()
            .map(|l| {
                let st = traj.state_at(l.t_s);
                Landmark {
                    t: l.t_s,
                    id: l.id.clone(),
                    lat: st.lat_rad.to_degrees(),
                    lon: st.lon_rad.to_degrees(),
                    h: st.h_m,
                }
            })
            .collect();
        let p = out.join(names::LANDMARKS);
        write_csv(&p, &rows).map_err(SimError::io(&p))?;
    }
    run_config(&traj, s, seed)
        .write(&out.join(names::RUN_TOML))
        .map_err(SimError::io(&out.join(names::RUN_TOML)))?;
    Ok(summary(plan, s, imu_samples, odometer_samples, truth_rows))
}

fn summary(plan: &Plan, s: &Scenario, imu: u64, odo: u64, truth: u64) -> SimSummary {
    let count = |k: &str| plan.junctions.iter().filter(|j| j.kind == k).count();
    let welds = count("weld");
    SimSummary {
        imu_samples: imu,
        odometer_samples: odo,
        truth_rows: truth,
        length_m: plan.length_m(),
        duration_s: plan.t_end_s,
        joints: if s.kind == Kind::Pipeline { welds + 1 } else { 0 },
        welds,
        bumps: count("bump"),
        bends: count("bend"),
        agms: plan.agms.len(),
        findings: plan.findings.len(),
        landmarks: plan.landmarks.len(),
    }
}

fn push_row(line: &mut String, vals: &[f64]) {
    line.clear();
    for (i, v) in vals.iter().enumerate() {
        if i > 0 {
            line.push(',');
        }
        // Same shortest round-trip form as pignav-core's writers.
        let _ = write!(line, "{v}");
    }
}

fn write_imu(traj: &Trajectory, s: &Scenario, seed: u64, path: &Path) -> Result<u64, SimError> {
    let io = SimError::io(path);
    let form = s.imu_file_form();
    let write_all = || -> std::io::Result<u64> {
        let mut w = CsvWriter::create(path, form.header())?;
        let mut line = String::new();
        let mut errors = s.errors.then(|| ImuErrorModel::new(&s.imu, seed));
        let mut rows = 1;
        match form {
            ImuForm::Increments => {
                push_row(&mut line, &[0.0; 7]);
                w.write_raw(&line)?;
                for inc in traj.increments() {
                    let inc: ImuIncrement = match errors.as_mut() {
                        Some(e) => e.corrupt_increment(&inc),
                        None => inc,
                    };
                    let (g, a) = (inc.dtheta_rad, inc.dv_mps);
                    push_row(&mut line, &[inc.t_s, g.x, g.y, g.z, a.x, a.y, a.z]);
                    w.write_raw(&line)?;
                    rows += 1;
                }
            }
            ImuForm::Rates => {
                let dt = traj.imu_dt_s();
                let mut cur = traj.cursor();
                for k in 0..=traj.imu_intervals() {
                    let t = k as f64 * dt;
                    let st = cur.state_at(t);
                    let (g, a) = match errors.as_mut() {
                        Some(e) => e.corrupt_rates(&st.omega_ib_b, &st.f_ib_b, dt),
                        None => (st.omega_ib_b, st.f_ib_b),
                    };
                    push_row(&mut line, &[t, g.x, g.y, g.z, a.x, a.y, a.z]);
                    w.write_raw(&line)?;
                }
                rows = traj.imu_intervals() as u64 + 1;
            }
        }
        w.finish()?;
        Ok(rows)
    };
    write_all().map_err(io)
}

fn sample_times(t_end_s: f64, hz: f64) -> impl Iterator<Item = f64> {
    let n = (t_end_s * hz + 1e-9).floor() as u64;
    (0..=n).map(move |k| k as f64 / hz)
}

fn write_odometer(
    traj: &Trajectory,
    odo: &OdometerModel,
    hz: f64,
    heading0: f64,
    out: &Path,
) -> Result<u64, SimError> {
    let path = out.join(names::ODOMETER);
    let write_all = || -> std::io::Result<u64> {
        let wheels = odo.wheels();
        let header: Vec<String> = std::iter::once("t".to_owned())
            .chain((1..=wheels).map(|i| format!("d{i}")))
            .collect();
        let header: Vec<&str> = header.iter().map(String::as_str).collect();
        let mut w = CsvWriter::create(&path, &header)?;
        let mut line = String::new();
        let mut vals = Vec::with_capacity(wheels + 1);
        let mut rows = 0;
        for r in OdometerSamples::new(traj, odo.clone(), hz, heading0) {
            vals.clear();
            vals.push(r.t);
            vals.extend_from_slice(r.distances());
            push_row(&mut line, &vals);
            w.write_raw(&line)?;
            rows += 1;
        }
        w.finish()?;
        Ok(rows)
    };
    write_all().map_err(SimError::io(&path))
}

/// truth.csv: roll wrapped to (−180, 180], heading to [0, 360).
pub(crate) fn truth_row(st: &crate::TrueState) -> TruthRow {
    TruthRow {
        t: st.t_s,
        lat: st.lat_rad.to_degrees(),
        lon: st.lon_rad.to_degrees(),
        h: st.h_m,
        vn: st.v_ned.x,
        ve: st.v_ned.y,
        vd: st.v_ned.z,
        roll: wrap_pi(st.roll_rad).to_degrees(),
        pitch: st.pitch_rad.to_degrees(),
        heading: wrap_deg_360(st.heading_rad.to_degrees()),
    }
}

fn write_truth(traj: &Trajectory, hz: f64, out: &Path) -> Result<u64, SimError> {
    let path = out.join(names::TRUTH);
    let write_all = || -> std::io::Result<u64> {
        let mut w = CsvWriter::create(&path, <TruthRow as pignav_core::runfolder::CsvRecord>::HEADER)?;
        let mut cur = traj.cursor();
        let mut rows = 0;
        for t in sample_times(traj.duration_s(), hz) {
            w.write(&truth_row(&cur.state_at(t)))?;
            rows += 1;
        }
        w.finish()?;
        Ok(rows)
    };
    write_all().map_err(SimError::io(&path))
}

fn write_findings(traj: &Trajectory, odo: &OdometerModel, heading0: f64, out: &Path) -> Result<(), SimError> {
    let mut log = Vec::new();
    let mut truth = Vec::new();
    for f in &traj.plan().findings {
        let st = traj.state_at(f.t_s);
        let distance = odo.reading_m(0, f.t_s, st.s_m, st.heading_rad - heading0);
        log.push(FeatureRecord {
            distance,
            id: f.id.clone(),
            kind: f.kind.to_owned(),
            clock: f.clock.clone(),
        });
        truth.push(FeatureTruth {
            id: f.id.clone(),
            kind: f.kind.to_owned(),
            clock: f.clock.clone(),
            distance,
            s_true: st.s_m,
            t: f.t_s,
            lat: st.lat_rad.to_degrees(),
            lon: st.lon_rad.to_degrees(),
            h: st.h_m,
        });
    }
    let p = out.join(names::FEATURES);
    write_csv(&p, &log).map_err(SimError::io(&p))?;
    let p = out.join(names::FEATURES_TRUTH);
    write_csv(&p, &truth).map_err(SimError::io(&p))
}

fn write_agms(traj: &Trajectory, s: &Scenario, seed: u64, out: &Path) -> Result<(), SimError> {
    let sigma = s.agm.as_ref().map_or(0.0, |a| a.position_std);
    let mut rng = noise_rng(seed, stream::AGM);
    let rows: Vec<AgmRecord> = traj
        .plan()
        .agms
        .iter()
        .map(|a| {
            let st = traj.state_at(a.t_s);
            let (mut lat, mut lon, mut h) = (st.lat_rad, st.lon_rad, st.h_m);
            if s.errors {
                // Survey noise in metres N, E, D turned into geodetic offsets.
                let (n, e, d) = (gauss(&mut rng), gauss(&mut rng), gauss(&mut rng));
                lat += sigma * n / (earth::meridian_radius_m(lat) + h);
                lon += sigma * e / ((earth::transverse_radius_m(lat) + h) * lat.cos());
                h -= sigma * d;
            }
            AgmRecord {
                t: a.t_s,
                id: a.id.clone(),
                lat: lat.to_degrees(),
                lon: lon.to_degrees(),
                h,
            }
        })
        .collect();
    let p = out.join(names::AGM);
    write_csv(&p, &rows).map_err(SimError::io(&p))
}

fn run_config(traj: &Trajectory, s: &Scenario, seed: u64) -> RunConfig {
    let mut heading = s.start.heading;
    if s.errors {
        heading += s.start.heading_std * gauss(&mut noise_rng(seed, stream::HEADING));
    }
    let end = (s.kind != Kind::Static).then(|| {
        let t = traj.plan().t_motion_end_s;
        let st = traj.state_at(t);
        EndConfig {
            lat: st.lat_rad.to_degrees(),
            lon: st.lon_rad.to_degrees(),
            h: st.h_m,
            t: Some(t),
        }
    });
    RunConfig {
        // FORMATS.md format_version of this contract.
        format_version: 1,
        start: StartConfig {
            lat: s.start.lat,
            lon: s.start.lon,
            h: s.start.h,
            heading: wrap_deg_360(heading),
            heading_std: s.start.heading_std,
            static_s: s.start.static_s,
        },
        end,
        imu: imu_spec(&s.imu),
        odometer: OdometerSpec {
            scale_std: s.odometer.scale_std,
            noise_std: s.odometer.noise_std,
        },
        agm: (s.kind == Kind::Pipeline)
            .then(|| {
                s.agm.as_ref().map(|a| AgmSpec {
                    position_std: a.position_std,
                })
            })
            .flatten(),
        pipe: s
            .pipe
            .as_ref()
            .filter(|_| s.kind == Kind::Pipeline)
            .map(|p| PipeSpec {
                outer_diameter_m: Some(p.outer_diameter_m),
                joint_length_m: Some(p.joint_length_m),
            }),
    }
}
