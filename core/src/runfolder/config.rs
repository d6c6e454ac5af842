//! `run.toml`: metadata and sensor specs (FORMATS.md). Angles in degrees, SI otherwise.

use crate::toml_lines::{line_of_key, line_of_offset};
use crate::InputError;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The `run.toml` example of FORMATS.md, verbatim: the reference for tests and tools.
pub const FORMATS_EXAMPLE: &str = r#"format_version = 1
[start]
lat = 45.0
lon = -75.0
h = 80.0
heading = 90.0
heading_std = 0.5
static_s = 60.0
[end]
lat = 45.001
lon = -74.99
h = 79.0
t = 1234.5
[imu]
gyro_arw = 0.3
gyro_bias_instability = 5
gyro_bias_tau = 300
accel_vrw = 0.05
accel_bias_instability = 50
accel_bias_tau = 300
[odometer]
scale_std = 0.01
noise_std = 0.02
[agm]
position_std = 0.1
[pipe]
outer_diameter_m = 0.1683
joint_length_m = 12.2
"#;

/// The only format version this build reads and writes.
pub const FORMAT_VERSION: u32 = 1;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunConfig {
    pub format_version: u32,
    pub start: StartConfig,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub end: Option<EndConfig>,
    pub imu: ImuSpec,
    pub odometer: OdometerSpec,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub agm: Option<AgmSpec>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pipe: Option<PipeSpec>,
}

/// Launcher: position and the surveyed direction of the first pipe segment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StartConfig {
    pub lat: f64,
    pub lon: f64,
    pub h: f64,
    /// Degrees from north.
    pub heading: f64,
    /// Degrees, 1 sigma.
    pub heading_std: f64,
    /// Seconds the PIG sits still in the launcher before moving.
    pub static_s: f64,
}

/// Receiver position, a final coordinate update.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EndConfig {
    pub lat: f64,
    pub lon: f64,
    pub h: f64,
    /// Arrival time (s); `None`: the last odometer sample.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub t: Option<f64>,
}

/// IMU 1-sigma specs as a datasheet gives them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImuSpec {
    /// deg/sqrt(h)
    pub gyro_arw: f64,
    /// deg/h
    pub gyro_bias_instability: f64,
    /// s
    pub gyro_bias_tau: f64,
    /// m/s/sqrt(h)
    pub accel_vrw: f64,
    /// micro-g
    pub accel_bias_instability: f64,
    /// s
    pub accel_bias_tau: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OdometerSpec {
    /// relative, 1 sigma
    pub scale_std: f64,
    /// m per sample, 1 sigma
    pub noise_std: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AgmSpec {
    /// m, 1 sigma, DGPS survey of the markers
    pub position_std: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PipeSpec {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub outer_diameter_m: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joint_length_m: Option<f64>,
}

/// The known key (from [`FORMATS_EXAMPLE`], which has every key) of the same table that
/// `key` is a typo of: at most 2 edits (a transposition counts 1) for names of 6 or more
/// characters, 1 for shorter ones, so `joint_length` and `heading_sd` are caught while a
/// recorder's `model` or `lat_std` is not.
fn misspelt_key(key: &str) -> Option<String> {
    let (table, leaf) = key.rsplit_once('.').unwrap_or(("", key));
    let example: toml::Table = toml::from_str(FORMATS_EXAMPLE).ok()?;
    let known: Vec<&String> = if table.is_empty() {
        example.keys().collect()
    } else {
        example.get(table)?.as_table()?.keys().collect()
    };
    let max_edits = if leaf.len() >= 6 { 2 } else { 1 };
    known
        .into_iter()
        .filter(|k| strsim::osa_distance(k, leaf) <= max_edits)
        .min_by_key(|k| strsim::osa_distance(k, leaf))
        .map(|k| {
            if table.is_empty() {
                k.clone()
            } else {
                format!("{table}.{k}")
            }
        })
}

/// `table.key` of an ignored key as run.toml spells it (serde_ignored marks the optional
/// tables with a `?` step that TOML does not have).
fn dotted_key(path: &serde_ignored::Path<'_>) -> String {
    use serde_ignored::Path;
    let join = |parent: &Path<'_>, step: String| match dotted_key(parent) {
        p if p.is_empty() => step,
        p => format!("{p}.{step}"),
    };
    match path {
        Path::Root => String::new(),
        Path::Map { parent, key } => join(parent, key.clone()),
        Path::Seq { parent, index } => join(parent, index.to_string()),
        Path::Some { parent } | Path::NewtypeStruct { parent } | Path::NewtypeVariant { parent } => {
            dotted_key(parent)
        }
    }
}

impl ImuSpec {
    /// Angle random walk as white-noise rate density (rad/s/√Hz).
    pub fn gyro_arw_rad_per_sqrt_s(&self) -> f64 {
        self.gyro_arw.to_radians() / 60.0
    }
    /// Gyro bias instability (rad/s).
    pub fn gyro_bias_rad_s(&self) -> f64 {
        self.gyro_bias_instability.to_radians() / 3600.0
    }
    /// Velocity random walk as white-noise density (m/s²/√Hz).
    pub fn accel_vrw_m_per_s_sqrt_s(&self) -> f64 {
        self.accel_vrw / 60.0
    }
    /// Accelerometer bias instability (m/s²), with 1 g = 9.80665 m/s².
    pub fn accel_bias_m_s2(&self) -> f64 {
        self.accel_bias_instability * 1e-6 * 9.806_65
    }
}

impl RunConfig {
    /// Reads and validates `run.toml`.
    pub fn read(path: &Path) -> Result<Self, InputError> {
        Self::read_with_unknown_keys(path).map(|(cfg, _)| cfg)
    }

    /// [`RunConfig::read`] with the keys it ignored ([`RunConfig::parse_with_unknown_keys`]).
    pub fn read_with_unknown_keys(path: &Path) -> Result<(Self, Vec<InputError>), InputError> {
        let text =
            std::fs::read_to_string(path).map_err(|e| InputError::file(path, format!("cannot read: {e}")))?;
        Self::parse_with_unknown_keys(path, &text)
    }

    /// Parses and validates `run.toml` text; `path` is used in errors.
    pub fn parse(path: &Path, text: &str) -> Result<Self, InputError> {
        Self::parse_with_unknown_keys(path, text).map(|(cfg, _)| cfg)
    }

    /// [`RunConfig::parse`], plus the keys this format version does not know, each as a
    /// note naming its line. A recorder's own metadata (an operator, a line name, a
    /// `[daq]` table) must not stop a run: the caller logs the notes. A key within a
    /// typo of a known one ([`misspelt_key`]) is an error naming the key it resembles,
    /// since ignoring it would drop what the file meant to say; a misspelt required key is
    /// an error anyway (missing).
    pub fn parse_with_unknown_keys(path: &Path, text: &str) -> Result<(Self, Vec<InputError>), InputError> {
        let mut unknown = Vec::new();
        let de = toml::Deserializer::new(text);
        let cfg: RunConfig =
            serde_ignored::deserialize(de, |key| unknown.push(dotted_key(&key))).map_err(|e| {
                let line = e.span().map(|s| line_of_offset(text, s.start));
                InputError::new(path, line, None, e.message().replace('\n', " "))
            })?;
        cfg.validate(path, text)?;
        for key in &unknown {
            if let Some(known) = misspelt_key(key) {
                let msg =
                    format!("not a key of run.toml format_version {FORMAT_VERSION}; did you mean '{known}'?");
                return Err(InputError::new(path, line_of_key(text, key), Some(key), msg));
            }
        }
        let notes = unknown
            .iter()
            .map(|key| {
                let msg = format!("not a key of run.toml format_version {FORMAT_VERSION}; ignored");
                InputError::new(path, line_of_key(text, key), Some(key), msg)
            })
            .collect();
        Ok((cfg, notes))
    }

    /// Writes `run.toml`.
    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        let text = toml::to_string(self).map_err(std::io::Error::other)?;
        std::fs::write(path, text)
    }

    fn validate(&self, path: &Path, text: &str) -> Result<(), InputError> {
        let err = |table: &str, key: &str, msg: String| {
            InputError::new(
                path,
                line_of_key(text, &qualified(table, key)),
                Some(&qualified(table, key)),
                msg,
            )
        };
        if self.format_version != FORMAT_VERSION {
            return Err(err(
                "",
                "format_version",
                format!(
                    "unsupported format_version {} (this build reads {FORMAT_VERSION})",
                    self.format_version
                ),
            ));
        }
        let s = &self.start;
        check_range(s.lat, -90.0, 90.0).map_err(|m| err("start", "lat", m))?;
        check_range(s.lon, -180.0, 180.0).map_err(|m| err("start", "lon", m))?;
        check_range(s.h, -11_000.0, 9_000.0).map_err(|m| err("start", "h", m))?;
        check_range(s.heading, -360.0, 360.0).map_err(|m| err("start", "heading", m))?;
        check_range(s.heading_std, 0.0, 180.0).map_err(|m| err("start", "heading_std", m))?;
        check_range(s.static_s, 0.0, 86_400.0).map_err(|m| err("start", "static_s", m))?;
        if s.static_s <= 0.0 {
            let msg = "0 s at rest: the launcher alignment levels the IMU and observes its biases while the PIG sits still, so it needs that time";
            return Err(err("start", "static_s", msg.into()));
        }
        if let Some(e) = &self.end {
            check_range(e.lat, -90.0, 90.0).map_err(|m| err("end", "lat", m))?;
            check_range(e.lon, -180.0, 180.0).map_err(|m| err("end", "lon", m))?;
            check_range(e.h, -11_000.0, 9_000.0).map_err(|m| err("end", "h", m))?;
            if let Some(t) = e.t {
                check_range(t, f64::MIN, f64::MAX).map_err(|m| err("end", "t", m))?;
            }
        }
        let i = &self.imu;
        // Bounds: from a navigation-grade IMU (0.001 deg/√h) to the worst consumer MEMS.
        check_positive(i.gyro_arw, 10.0).map_err(|m| err("imu", "gyro_arw", m))?;
        check_positive(i.gyro_bias_instability, 3600.0)
            .map_err(|m| err("imu", "gyro_bias_instability", m))?;
        check_positive(i.gyro_bias_tau, 1e6).map_err(|m| err("imu", "gyro_bias_tau", m))?;
        check_positive(i.accel_vrw, 10.0).map_err(|m| err("imu", "accel_vrw", m))?;
        check_positive(i.accel_bias_instability, 1e5).map_err(|m| err("imu", "accel_bias_instability", m))?;
        check_positive(i.accel_bias_tau, 1e6).map_err(|m| err("imu", "accel_bias_tau", m))?;
        let o = &self.odometer;
        check_positive(o.scale_std, 0.5).map_err(|m| err("odometer", "scale_std", m))?;
        check_positive(o.noise_std, 10.0).map_err(|m| err("odometer", "noise_std", m))?;
        if let Some(a) = &self.agm {
            check_positive(a.position_std, 100.0).map_err(|m| err("agm", "position_std", m))?;
        }
        if let Some(p) = &self.pipe {
            if let Some(d) = p.outer_diameter_m {
                check_positive(d, 5.0).map_err(|m| err("pipe", "outer_diameter_m", m))?;
            }
            if let Some(l) = p.joint_length_m {
                check_positive(l, 100.0).map_err(|m| err("pipe", "joint_length_m", m))?;
            }
        }
        Ok(())
    }
}

fn qualified(table: &str, key: &str) -> String {
    if table.is_empty() {
        key.to_owned()
    } else {
        format!("{table}.{key}")
    }
}

fn check_range(v: f64, lo: f64, hi: f64) -> Result<(), String> {
    if !v.is_finite() {
        Err(format!("not a finite number: {v}"))
    } else if v < lo || v > hi {
        Err(format!("{v} is outside [{lo}, {hi}]"))
    } else {
        Ok(())
    }
}

/// Specs must be positive and below an absurdity bound (a zero spec would make the
/// filter trust a sensor infinitely).
fn check_positive(v: f64, max: f64) -> Result<(), String> {
    if !v.is_finite() {
        Err(format!("not a finite number: {v}"))
    } else if v <= 0.0 {
        Err(format!("must be positive, got {v}"))
    } else if v > max {
        Err(format!("absurd value {v} (above {max})"))
    } else {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = FORMATS_EXAMPLE;

    #[test]
    fn reads_the_formats_example_and_round_trips() {
        let p = Path::new("run.toml");
        let cfg = RunConfig::parse(p, GOOD).unwrap();
        assert_eq!(cfg.end.as_ref().unwrap().t, Some(1234.5));
        assert_eq!(cfg.imu.gyro_bias_instability, 5.0);
        let text = toml::to_string(&cfg).unwrap();
        assert_eq!(RunConfig::parse(p, &text).unwrap(), cfg);
    }

    #[test]
    fn absurd_spec_names_line_and_field() {
        let bad = GOOD.replace("gyro_arw = 0.3", "gyro_arw = -0.3");
        let e = RunConfig::parse(Path::new("run.toml"), &bad).unwrap_err();
        assert_eq!(
            e.to_string(),
            "run.toml:15: field 'imu.gyro_arw': must be positive, got -0.3"
        );
    }

    #[test]
    fn unknown_keys_are_ignored_and_named_with_their_line() {
        let p = Path::new("run.toml");
        let extra = GOOD
            .replace("format_version = 1\n", "format_version = 1\nline_name = \"L7\"\n")
            .replace("[pipe]\n", "[pipe]\nmaterial = \"X52\"\n")
            .replace("t = 1234.5\n", "t = 1234.5\ntime_zone = \"UTC\"\n")
            + "[daq]\nbox = \"D9\"\nchannels = [1, 2]\n";
        let (cfg, notes) = RunConfig::parse_with_unknown_keys(p, &extra).unwrap();
        assert_eq!(
            cfg,
            RunConfig::parse(p, GOOD).unwrap(),
            "the known keys read the same"
        );
        let shown: Vec<String> = notes.iter().map(|n| n.to_string()).collect();
        let note = |line: u32, key: &str| {
            format!("run.toml:{line}: field '{key}': not a key of run.toml format_version 1; ignored")
        };
        assert_eq!(
            shown,
            [
                note(2, "line_name"),
                note(15, "end.time_zone"),
                note(29, "pipe.material"),
                note(32, "daq")
            ]
        );
        // A misspelt required key is not ignored into a default: it is missing.
        let e = RunConfig::parse(p, &GOOD.replace("heading_std", "heading_sd")).unwrap_err();
        assert_eq!(e.to_string(), "run.toml:2: missing field `heading_std`");
        // Nor is a misspelt optional one: it resembles a known key of its table.
        let e = RunConfig::parse(p, &GOOD.replace("joint_length_m", "joint_lenght_m")).unwrap_err();
        assert_eq!(
            e.to_string(),
            "run.toml:28: field 'pipe.joint_lenght_m': not a key of run.toml format_version 1; \
             did you mean 'pipe.joint_length_m'?"
        );
        let e = RunConfig::parse(p, &GOOD.replace("[end]\n", "[end]\nx = 1\n")).unwrap_err();
        assert!(e.to_string().ends_with("did you mean 'end.h'?"), "{e}");
    }

    #[test]
    fn missing_spec_is_reported() {
        let bad = GOOD.replace("accel_vrw = 0.05\n", "");
        let e = RunConfig::parse(Path::new("run.toml"), &bad).unwrap_err();
        assert_eq!(e.to_string(), "run.toml:14: missing field `accel_vrw`");
    }

    #[test]
    fn wrong_version_is_refused() {
        let bad = GOOD.replace("format_version = 1", "format_version = 2");
        let e = RunConfig::parse(Path::new("run.toml"), &bad).unwrap_err();
        assert_eq!(
            e.to_string(),
            "run.toml:1: field 'format_version': unsupported format_version 2 (this build reads 1)"
        );
    }
}
