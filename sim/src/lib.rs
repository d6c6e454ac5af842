//! # pignav-sim: the scenario simulator
//!
//! Consumes a scenario (a built-in name or a TOML file); emits a complete run folder per
//! `shared/FORMATS.md` (`run.toml`, `imu.csv`, `odometer.csv`, `truth.csv`,
//! `junctions_truth.csv`, and by scenario `agm.csv`, `features.csv`, `features_truth.csv`,
//! `landmarks.csv`), streamed to disk, and an in-memory API ([`Trajectory`],
//! [`ImuErrorModel`], [`OdometerModel`]) for other stages' tests.
//!
//! The kinematics are exact by construction: path length s(t) is a C2 speed profile
//! (quintic smoothstep phases, C4 dips at welds), heading ψ(s) and pitch θ(s) have
//! smoothstep curvature easements at both ends of every bend, roll φ(s) is analytic, and
//! welds / floor bumps are C4 vertical translations of ~1 mm. ω_ib^b and f_ib^b are
//! analytic (Groves 2013 eqs. 5.40, 5.54 with the same gravity model as the
//! mechanization); increments are their Gauss–Legendre integrals split at every analytic
//! breakpoint; position is RK4 of the geodetic rates on a half-IMU-period grid.
//!
//! ```no_run
//! let sc = pignav_sim::load_scenario("corridor")?;
//! let summary = pignav_sim::simulate(&sc, 7, std::path::Path::new("/tmp/run"))?;
//! println!("{summary}");
//! # Ok::<(), pignav_sim::SimError>(())
//! ```
//!
//! ## Scenario TOML
//!
//! Built-ins: `corridor`, `pipeline` (10 km), `pipeline-short` (10 minutes of motion),
//! `static` (files in `scenarios/`, which list every key with its unit). A user file
//! names its base with `kind = "pipeline"|"corridor"|"static"` or `base = "<built-in>"`
//! and overrides any keys of it; a key the base lacks, a wrong type or an out-of-range
//! value is an error naming the file, the line and the key.
//!
//! Top level: `kind`, `base` (optional), `geometry_seed` (path, speed plan, welds, bends,
//! findings; independent of `--seed`, which drives only sensor noise), `errors` (false:
//! error-free sensors: no noise, bias, scale, slip, quantisation, survey noise),
//! `imu_form` (`"increments"`: dθ, dv over (t−dt, t], first row at t = 0 all zero;
//! `"rates"`: instantaneous ω, f sampled at t).
//!
//! - `[start]` `lat`, `lon` (deg), `h` (m), `heading` (deg, true), `heading_std` (deg;
//!   run.toml gets heading + N(0, heading_std) when errors are on), `static_s` (rest at
//!   launch), `end_static_s` (rest at the end).
//! - `[rates]` `imu_hz`, `odometer_hz`, `truth_hz`.
//! - `[imu]` `gyro_arw` (deg/√h), `gyro_bias_instability` (deg/h), `gyro_bias_tau` (s),
//!   `accel_vrw` (m/s/√h), `accel_bias_instability` (µg), `accel_bias_tau` (s): written to
//!   run.toml and generated exactly so (white noise σ = N·√dt per increment; GM bias with
//!   σ = bias instability, started from its stationary distribution); `gyro_turn_on`
//!   (deg/h), `accel_turn_on` (µg), `gyro_scale_ppm`, `accel_scale_ppm`: extra errors
//!   run.toml cannot express (0 in the built-ins).
//! - `[odometer]` `wheels`, `scale_std` (relative, per wheel), `noise_std` (m per sample),
//!   `pulse_m` (quantisation), `slip_std_m` (slip per wheel per surge out of a stall),
//!   `lateral_offset_m` (per wheel, m right of the axis: the wheel runs s − o·Δψ).
//! - `[agm]` (pipeline) `position_std` (m per axis), `spacing_m`.
//! - `[motion]` (pipeline) `length_m`, `duration_s` (> 0: stop after that much motion),
//!   `speed_min_mps`, `speed_max_mps`, `accel_mps2`, `cruise_min_s`, `cruise_max_s`,
//!   `stalls_per_km`, `stall_min_s`, `stall_max_s`, `surge_speed_mps`,
//!   `surge_accel_mps2`, `roll_deg_per_m`, `roll_amplitude_deg_per_m`,
//!   `roll_wavelength_m` (roll rate = speed × (mean + amplitude·sin(2πs/λ))).
//! - `[pipe]` (pipeline) `outer_diameter_m`, `joint_length_m`, `joint_jitter_m`,
//!   `weld_bump_m`, `weld_length_m`, `weld_dip_fraction`, `field_bends_per_km`,
//!   `field_bend_max_deg`, `field_bend_min_length_m`, `field_bend_max_length_m`,
//!   `factory_bends_per_km`, `factory_bend_radius_d`, `vertical_fraction`,
//!   `max_pitch_deg`, `easement_fraction`, `findings_per_km`.
//! - `[corridor]` `length_m`, `width_m`, `turn_radius_m`, `easement_fraction`, `turn`
//!   (`"right"`/`"left"`), `speed_mps`, `accel_mps2`, `bump_spacing_min_m`,
//!   `bump_spacing_max_m`, `bump_height_m`, `bump_length_m`, `bump_dip_fraction`,
//!   `landmarks`.
//!
//! `junctions_truth.csv` distances are true path lengths (m); `features_truth.csv`
//! carries both the log distance (wheel d1 with scale, slip and pulses) and `s_true`.

pub mod path;
pub mod plan;
pub mod scenario;
pub mod sensors;
pub mod shape;
pub mod trajectory;
mod write;

pub use plan::{Finding, JunctionSpan, Passage, Plan};
pub use scenario::{load_scenario, Kind, Scenario};
pub use sensors::{ImuErrorModel, OdometerModel, OdometerSamples};
pub use trajectory::{Cursor, Increments, Trajectory, TrueState};
pub use write::{simulate, SimSummary};

use std::path::PathBuf;

/// Everything that can go wrong loading a scenario or writing a run.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A bad scenario: file, line, key and message.
    #[error(transparent)]
    Input(#[from] pignav_core::InputError),
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
}

impl SimError {
    pub(crate) fn io(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> SimError + '_ {
        move |source| SimError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}
