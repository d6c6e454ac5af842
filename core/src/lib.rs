//! Shared domain of pignav.
//!
//! - [`earth`]: WGS84 ellipsoid, normal gravity, Earth and transport rates, local grids.
//! - [`attitude`]: direction-cosine algebra in the NED/FRD conventions of FORMATS.md.
//! - [`runfolder`]: the file contract with the outside world (`../shared/FORMATS.md`):
//!   `run.toml`, the sensor CSVs, truth files and result files, read strictly and written
//!   so that they round-trip exactly.
//! - [`error`]: input errors that name the file, the line and the field.

pub mod attitude;
pub mod earth;
pub mod error;
pub mod imu;
pub mod runfolder;
pub mod toml_lines;

pub use error::InputError;
