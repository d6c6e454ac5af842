//! Closed-loop error-state EKF of pignav (issue 3).
//!
//! Consumes the nominal navigation state and the bias-compensated IMU increments of the
//! strapdown mechanization, odometer wheel distances, AGM passages, the launcher and
//! receiver positions (run.toml) and junction spans; emits, per epoch, the
//! [`pignav_mechanization::NavCorrection`] to feed back, an [`EpochRecord`] for the RTS
//! smoother, and a [`pignav_core::runfolder::TrajectoryRow`].
//!
//! Error state ([`state`]): δr NED (m), δv NED, ψ (NED), residual gyro and accelerometer
//! biases (first-order Gauss–Markov, τ and σ from run.toml), one odometer scale error per
//! wheel (up to [`state::MAX_FILTER_WHEELS`]), and two clone states (the held axis of the
//! current straight segment, [`held_axis`]) for the `clone` junction model. See [`ekf`] for the protocol.

pub mod bend_guard;
pub mod chi2;
pub mod config;
pub mod ekf;
pub mod held_axis;
pub mod junction;
pub mod model;
pub mod odometer;
pub mod offline;
pub mod online;
pub mod record;
pub mod snapshot;
pub mod state;
pub mod synthetic;
pub mod wheel_offsets;

pub use config::{FilterConfig, JunctionModel};
pub use ekf::{Ekf, FilterStats, Hold, Standstill, UpdateCount, UpdateReport};
pub use junction::{junctions_from_truth, JunctionKind, JunctionSpan, Phase, SegmentTracker};
pub use offline::{run_offline, run_offline_streaming, EpochOutput, OfflineResult, OfflineSummary};
pub use online::{FilterOutput, OnlineFilter, RunTiming};
pub use record::{remove_error, trajectory_row, EpochRecord, HiddenTurn, NavSnapshot};

/// Errors of the filter stage.
#[derive(Debug, thiserror::Error)]
pub enum FilterError {
    #[error("{0}")]
    Config(String),
    #[error(transparent)]
    Input(#[from] pignav_core::InputError),
    #[error(transparent)]
    Io(#[from] std::io::Error),
    #[error("snapshot: {0}")]
    Snapshot(String),
}

#[cfg(test)]
mod tests;
