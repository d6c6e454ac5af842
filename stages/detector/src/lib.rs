//! Pipeline-junction detector (PAPER.md "Junction detection").
//!
//! Junctions (bends, girth welds, flanges) split the line into straight pipe segments, in
//! which the filter holds azimuth and pitch. This stage consumes IMU increments (body
//! FRD), odometer distance and optionally the mechanization's heading/pitch, and emits
//! [`JunctionEvent`]s plus a watermark saying up to when every sample is final.
//!
//! - [`fos`]: fast orthogonal search (Korenberg 1989; the chapter eq. 5–16) as a library.
//! - [`wavelet`]: the db8 filter bank and soft-threshold denoising (the chapter's baseline).
//! - [`JunctionDetector`]: online, fixed memory, self-tuning thresholds from a robust
//!   noise floor; methods `fos_accel`, `wavelet`, `fused` ([`Method`]). `fused` also
//!   finds field bends of a fraction of a degree (a low turn-rate floor, checked by the
//!   turn integrated in a roll-free frame), reports welds inside bends as events of
//!   their own, and trims a weld's span to its jolt. Scored on simulated run folders by
//!   `examples/junction_report.rs` (docs/JUNCTIONS.md).
//! - [`detect_batch`]: the same events from whole arrays.

pub mod config;
pub mod detector;
pub mod fos;
pub mod wavelet;
pub mod wheels;

pub use config::{DetectorConfig, Method};
pub use detector::{
    detect_batch, weld_prior, DetectorError, DetectorSnapshot, JunctionDetector, JunctionEvent, JunctionKind,
};
pub use wheels::WheelTravel;
