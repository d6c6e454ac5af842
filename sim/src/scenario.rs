//! Scenario TOML: loading, inheritance from the built-in scenarios, and validation.
//!
//! A scenario file names a built-in base (`base = "…"`, or its `kind`) and overrides
//! keys of it; a key the base does not have is an unknown key. Errors name the file,
//! the line and the key (`my.toml:12: field 'motion.speed_max_mps': …`).

use crate::SimError;
use pignav_core::runfolder::ImuForm;
use pignav_core::toml_lines::{line_of_key, line_of_offset};
use pignav_core::InputError;
use serde::Deserialize;
use std::path::Path;

/// The built-in scenarios: (name, TOML text).
pub const BUILTINS: [(&str, &str); 4] = [
    ("corridor", include_str!("../../scenarios/corridor.toml")),
    ("pipeline", include_str!("../../scenarios/pipeline.toml")),
    (
        "pipeline-short",
        include_str!("../../scenarios/pipeline-short.toml"),
    ),
    ("static", include_str!("../../scenarios/static.toml")),
];

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Kind {
    Pipeline,
    Corridor,
    Static,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ImuFormKey {
    Increments,
    Rates,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TurnDirection {
    Right,
    Left,
}

/// A complete, validated scenario. Fields are public so tests can tweak a loaded one.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Where it came from (built-in name or file path); not a TOML key.
    #[serde(skip)]
    pub source: String,
    pub kind: Kind,
    pub geometry_seed: u64,
    pub errors: bool,
    pub imu_form: ImuFormKey,
    pub start: StartSpec,
    pub rates: RatesSpec,
    pub imu: ImuModelSpec,
    pub odometer: OdometerModelSpec,
    pub agm: Option<AgmModelSpec>,
    pub motion: Option<MotionSpec>,
    pub pipe: Option<PipeModelSpec>,
    pub corridor: Option<CorridorSpec>,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StartSpec {
    pub lat: f64,
    pub lon: f64,
    pub h: f64,
    pub heading: f64,
    pub heading_std: f64,
    pub static_s: f64,
    pub end_static_s: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RatesSpec {
    pub imu_hz: f64,
    pub odometer_hz: f64,
    pub truth_hz: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuModelSpec {
    pub gyro_arw: f64,
    pub gyro_bias_instability: f64,
    pub gyro_bias_tau: f64,
    pub accel_vrw: f64,
    pub accel_bias_instability: f64,
    pub accel_bias_tau: f64,
    pub gyro_turn_on: f64,
    pub accel_turn_on: f64,
    pub gyro_scale_ppm: f64,
    pub accel_scale_ppm: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OdometerModelSpec {
    pub wheels: usize,
    pub scale_std: f64,
    pub noise_std: f64,
    pub pulse_m: f64,
    pub slip_std_m: f64,
    pub lateral_offset_m: Vec<f64>,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgmModelSpec {
    pub position_std: f64,
    pub spacing_m: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotionSpec {
    pub length_m: f64,
    pub duration_s: f64,
    pub speed_min_mps: f64,
    pub speed_max_mps: f64,
    pub accel_mps2: f64,
    pub cruise_min_s: f64,
    pub cruise_max_s: f64,
    pub stalls_per_km: f64,
    pub stall_min_s: f64,
    pub stall_max_s: f64,
    pub surge_speed_mps: f64,
    pub surge_accel_mps2: f64,
    pub roll_deg_per_m: f64,
    pub roll_amplitude_deg_per_m: f64,
    pub roll_wavelength_m: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PipeModelSpec {
    pub outer_diameter_m: f64,
    pub joint_length_m: f64,
    pub joint_jitter_m: f64,
    pub weld_bump_m: f64,
    pub weld_length_m: f64,
    pub weld_dip_fraction: f64,
    pub field_bends_per_km: f64,
    pub field_bend_max_deg: f64,
    pub field_bend_min_length_m: f64,
    pub field_bend_max_length_m: f64,
    pub factory_bends_per_km: f64,
    pub factory_bend_radius_d: f64,
    pub vertical_fraction: f64,
    pub max_pitch_deg: f64,
    pub easement_fraction: f64,
    pub findings_per_km: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CorridorSpec {
    pub length_m: f64,
    pub width_m: f64,
    pub turn_radius_m: f64,
    pub easement_fraction: f64,
    pub turn: TurnDirection,
    pub speed_mps: f64,
    pub accel_mps2: f64,
    pub bump_spacing_min_m: f64,
    pub bump_spacing_max_m: f64,
    pub bump_height_m: f64,
    pub bump_length_m: f64,
    pub bump_dip_fraction: f64,
    pub landmarks: usize,
}

impl Scenario {
    /// The IMU file form.
    pub fn imu_file_form(&self) -> ImuForm {
        match self.imu_form {
            ImuFormKey::Increments => ImuForm::Increments,
            ImuFormKey::Rates => ImuForm::Rates,
        }
    }

    /// Parses scenario text; `source` names it in errors (a path or a built-in name).
    pub fn from_toml_str(text: &str, source: &str) -> Result<Self, SimError> {
        let src = Path::new(source);
        let user: toml::Table = text.parse().map_err(|e: toml::de::Error| {
            let line = e.span().map(|s| line_of_offset(text, s.start));
            InputError::new(src, line, None, e.message().replace('\n', " "))
        })?;
        let base_key = if user.contains_key("base") { "base" } else { "kind" };
        let base_name = match user.get(base_key) {
            Some(toml::Value::String(s)) => s.clone(),
            Some(_) => return Err(key_error(src, text, base_key, "expected a string".into())),
            None => {
                return Err(InputError::new(
                    src,
                    None,
                    Some("kind"),
                    "missing: name a built-in base with `kind` or `base`",
                )
                .into())
            }
        };
        let base_text = builtin(&base_name).ok_or_else(|| {
            key_error(
                src,
                text,
                base_key,
                format!("unknown scenario '{base_name}' (built-in: {})", builtin_names()),
            )
        })?;
        let base_src = format!("{base_name} (built-in)");
        let mut merged: toml::Table = base_text
            .parse()
            .map_err(|e: toml::de::Error| InputError::new(Path::new(&base_src), None, None, e.message()))?;
        let mut user = user;
        user.remove("base");
        merge_checked(&mut merged, &user, "", src, text)?;
        let mut scenario: Scenario = toml::Value::Table(merged)
            .try_into()
            .map_err(|e: toml::de::Error| InputError::new(src, None, None, e.message().replace('\n', " ")))?;
        scenario.source = source.to_owned();
        scenario.validate(&Validator {
            src,
            text,
            base_src: &base_src,
        })?;
        Ok(scenario)
    }

    fn validate(&self, v: &Validator<'_>) -> Result<(), SimError> {
        let s = &self.start;
        v.range("start.lat", s.lat, -89.0, 89.0)?;
        v.range("start.lon", s.lon, -180.0, 180.0)?;
        v.range("start.h", s.h, -11_000.0, 9_000.0)?;
        v.range("start.heading", s.heading, -360.0, 360.0)?;
        v.range("start.heading_std", s.heading_std, 1e-6, 180.0)?;
        // pignav aligns in the launcher: a run without time at rest is not one it can take.
        v.range("start.static_s", s.static_s, 1.0, 86_400.0)?;
        v.range("start.end_static_s", s.end_static_s, 0.0, 86_400.0)?;
        let r = &self.rates;
        v.range("rates.imu_hz", r.imu_hz, 1.0, 10_000.0)?;
        v.range("rates.odometer_hz", r.odometer_hz, 0.1, 10_000.0)?;
        v.range("rates.truth_hz", r.truth_hz, 0.01, 10_000.0)?;
        let i = &self.imu;
        // Same bounds as run.toml's reader, so every scenario writes a readable run.toml.
        v.range("imu.gyro_arw", i.gyro_arw, 1e-9, 10.0)?;
        v.range("imu.gyro_bias_instability", i.gyro_bias_instability, 1e-9, 3600.0)?;
        v.range("imu.gyro_bias_tau", i.gyro_bias_tau, 1e-3, 1e6)?;
        v.range("imu.accel_vrw", i.accel_vrw, 1e-9, 10.0)?;
        v.range("imu.accel_bias_instability", i.accel_bias_instability, 1e-9, 1e5)?;
        v.range("imu.accel_bias_tau", i.accel_bias_tau, 1e-3, 1e6)?;
        v.range("imu.gyro_turn_on", i.gyro_turn_on, 0.0, 3600.0)?;
        v.range("imu.accel_turn_on", i.accel_turn_on, 0.0, 1e5)?;
        v.range("imu.gyro_scale_ppm", i.gyro_scale_ppm, 0.0, 1e5)?;
        v.range("imu.accel_scale_ppm", i.accel_scale_ppm, 0.0, 1e5)?;
        let o = &self.odometer;
        v.range(
            "odometer.wheels",
            o.wheels as f64,
            1.0,
            pignav_core::runfolder::MAX_WHEELS as f64,
        )?;
        v.range("odometer.scale_std", o.scale_std, 1e-9, 0.5)?;
        v.range("odometer.noise_std", o.noise_std, 1e-9, 10.0)?;
        v.range("odometer.pulse_m", o.pulse_m, 0.0, 1.0)?;
        v.range("odometer.slip_std_m", o.slip_std_m, 0.0, 100.0)?;
        if o.lateral_offset_m.len() != o.wheels {
            return Err(v.err(
                "odometer.lateral_offset_m",
                format!("{} offsets for {} wheels", o.lateral_offset_m.len(), o.wheels),
            ));
        }
        for &off in &o.lateral_offset_m {
            v.range("odometer.lateral_offset_m", off, -10.0, 10.0)?;
        }
        if let Some(a) = &self.agm {
            v.range("agm.position_std", a.position_std, 1e-9, 100.0)?;
            v.range("agm.spacing_m", a.spacing_m, 1.0, 1e7)?;
        }
        match self.kind {
            Kind::Pipeline => self.validate_pipeline(v),
            Kind::Corridor => self.validate_corridor(v),
            Kind::Static => Ok(()),
        }
    }

    fn validate_pipeline(&self, v: &Validator<'_>) -> Result<(), SimError> {
        let (Some(m), Some(p)) = (&self.motion, &self.pipe) else {
            return Err(v.err("kind", "a pipeline needs [motion] and [pipe]".into()));
        };
        v.range("motion.length_m", m.length_m, 10.0, 1e7)?;
        v.range("motion.duration_s", m.duration_s, 0.0, 1e6)?;
        v.range("motion.speed_min_mps", m.speed_min_mps, 0.05, 20.0)?;
        v.range("motion.speed_max_mps", m.speed_max_mps, m.speed_min_mps, 20.0)?;
        v.range("motion.accel_mps2", m.accel_mps2, 0.01, 20.0)?;
        v.range("motion.cruise_min_s", m.cruise_min_s, 0.1, 1e5)?;
        v.range("motion.cruise_max_s", m.cruise_max_s, m.cruise_min_s, 1e5)?;
        v.range("motion.stalls_per_km", m.stalls_per_km, 0.0, 100.0)?;
        v.range("motion.stall_min_s", m.stall_min_s, 0.0, 1e5)?;
        v.range("motion.stall_max_s", m.stall_max_s, m.stall_min_s, 1e5)?;
        v.range("motion.surge_speed_mps", m.surge_speed_mps, 0.05, 20.0)?;
        v.range("motion.surge_accel_mps2", m.surge_accel_mps2, 0.01, 50.0)?;
        v.range("motion.roll_deg_per_m", m.roll_deg_per_m, -360.0, 360.0)?;
        v.range(
            "motion.roll_amplitude_deg_per_m",
            m.roll_amplitude_deg_per_m,
            0.0,
            360.0,
        )?;
        v.range("motion.roll_wavelength_m", m.roll_wavelength_m, 1.0, 1e6)?;
        v.range("pipe.outer_diameter_m", p.outer_diameter_m, 0.01, 5.0)?;
        v.range("pipe.joint_length_m", p.joint_length_m, 1.0, 100.0)?;
        v.range(
            "pipe.joint_jitter_m",
            p.joint_jitter_m,
            0.0,
            0.4 * p.joint_length_m,
        )?;
        v.range("pipe.weld_bump_m", p.weld_bump_m, 0.0, 0.05)?;
        v.range("pipe.weld_length_m", p.weld_length_m, 0.01, 1.0)?;
        v.range("pipe.weld_dip_fraction", p.weld_dip_fraction, 0.0, 0.5)?;
        v.range("pipe.field_bends_per_km", p.field_bends_per_km, 0.0, 50.0)?;
        v.range("pipe.field_bend_max_deg", p.field_bend_max_deg, 0.1, 30.0)?;
        v.range(
            "pipe.field_bend_min_length_m",
            p.field_bend_min_length_m,
            0.5,
            500.0,
        )?;
        v.range(
            "pipe.field_bend_max_length_m",
            p.field_bend_max_length_m,
            p.field_bend_min_length_m,
            500.0,
        )?;
        v.range("pipe.factory_bends_per_km", p.factory_bends_per_km, 0.0, 50.0)?;
        v.range("pipe.factory_bend_radius_d", p.factory_bend_radius_d, 1.0, 100.0)?;
        v.range("pipe.vertical_fraction", p.vertical_fraction, 0.0, 1.0)?;
        v.range("pipe.max_pitch_deg", p.max_pitch_deg, 0.0, 60.0)?;
        v.range("pipe.easement_fraction", p.easement_fraction, 0.01, 0.5)?;
        v.range("pipe.findings_per_km", p.findings_per_km, 0.0, 1000.0)?;
        if self.agm.is_none() {
            return Err(v.err("kind", "a pipeline needs [agm]".into()));
        }
        Ok(())
    }

    fn validate_corridor(&self, v: &Validator<'_>) -> Result<(), SimError> {
        let Some(c) = &self.corridor else {
            return Err(v.err("kind", "a corridor needs [corridor]".into()));
        };
        let turn_len = std::f64::consts::FRAC_PI_2 * c.turn_radius_m / (1.0 - c.easement_fraction);
        v.range("corridor.turn_radius_m", c.turn_radius_m, 0.05, 100.0)?;
        v.range("corridor.easement_fraction", c.easement_fraction, 0.01, 0.5)?;
        v.range("corridor.length_m", c.length_m, turn_len + 1.0, 1e5)?;
        v.range("corridor.width_m", c.width_m, turn_len + 1.0, 1e5)?;
        v.range("corridor.speed_mps", c.speed_mps, 0.05, 20.0)?;
        v.range("corridor.accel_mps2", c.accel_mps2, 0.01, 20.0)?;
        v.range("corridor.bump_spacing_min_m", c.bump_spacing_min_m, 0.5, 1e5)?;
        v.range(
            "corridor.bump_spacing_max_m",
            c.bump_spacing_max_m,
            c.bump_spacing_min_m,
            1e5,
        )?;
        v.range("corridor.bump_height_m", c.bump_height_m, 0.0, 0.1)?;
        v.range(
            "corridor.bump_length_m",
            c.bump_length_m,
            0.01,
            0.4 * c.bump_spacing_min_m,
        )?;
        v.range("corridor.bump_dip_fraction", c.bump_dip_fraction, 0.0, 0.5)?;
        v.range("corridor.landmarks", c.landmarks as f64, 0.0, 1000.0)?;
        Ok(())
    }
}

/// Loads a built-in scenario by name, or a scenario TOML file by path.
pub fn load_scenario(name_or_path: &str) -> Result<Scenario, SimError> {
    if let Some(text) = builtin(name_or_path) {
        return Scenario::from_toml_str(text, name_or_path);
    }
    let path = Path::new(name_or_path);
    let text = std::fs::read_to_string(path).map_err(|e| {
        InputError::file(
            path,
            format!("cannot read scenario: {e} (built-in names: {})", builtin_names()),
        )
    })?;
    Scenario::from_toml_str(&text, name_or_path)
}

fn builtin(name: &str) -> Option<&'static str> {
    BUILTINS.iter().find(|(n, _)| *n == name).map(|(_, t)| *t)
}

fn builtin_names() -> String {
    BUILTINS.map(|(n, _)| n).join(", ")
}

/// Overlays `user` on `base`, refusing keys the base lacks and values of another type.
fn merge_checked(
    base: &mut toml::Table,
    user: &toml::Table,
    prefix: &str,
    src: &Path,
    text: &str,
) -> Result<(), SimError> {
    for (key, uv) in user {
        let full = if prefix.is_empty() {
            key.clone()
        } else {
            format!("{prefix}.{key}")
        };
        let Some(bv) = base.get_mut(key) else {
            return Err(key_error(src, text, &full, "unknown key".into()));
        };
        match (bv, uv) {
            (toml::Value::Table(bt), toml::Value::Table(ut)) => merge_checked(bt, ut, &full, src, text)?,
            (bv @ toml::Value::Float(_), toml::Value::Integer(i)) => *bv = toml::Value::Float(*i as f64),
            (bv, uv) if bv.same_type(uv) => *bv = uv.clone(),
            (bv, uv) => {
                return Err(key_error(
                    src,
                    text,
                    &full,
                    format!("expected {}, got {}", bv.type_str(), uv.type_str()),
                ))
            }
        }
    }
    Ok(())
}

fn key_error(src: &Path, text: &str, full_key: &str, msg: String) -> SimError {
    InputError::new(src, line_of_key(text, full_key), Some(full_key), msg).into()
}

/// Reports value errors against the user's file when it sets the key, else the base.
struct Validator<'a> {
    src: &'a Path,
    text: &'a str,
    base_src: &'a str,
}

impl Validator<'_> {
    fn err(&self, key: &str, msg: String) -> SimError {
        match line_of_key(self.text, key) {
            Some(line) => InputError::new(self.src, Some(line), Some(key), msg).into(),
            None if key == "kind" => InputError::new(self.src, None, Some(key), msg).into(),
            None => InputError::new(
                self.src,
                None,
                Some(key),
                format!("{msg} (value inherited from {})", self.base_src),
            )
            .into(),
        }
    }

    fn range(&self, key: &str, v: f64, lo: f64, hi: f64) -> Result<(), SimError> {
        if !v.is_finite() {
            Err(self.err(key, format!("not a finite number: {v}")))
        } else if v < lo || v > hi {
            Err(self.err(key, format!("{v} is outside [{lo}, {hi}]")))
        } else {
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtins_load() {
        for (name, _) in BUILTINS {
            let s = load_scenario(name).unwrap();
            assert_eq!(s.source, name);
        }
        assert_eq!(load_scenario("corridor").unwrap().kind, Kind::Corridor);
        assert_eq!(
            load_scenario("pipeline-short")
                .unwrap()
                .motion
                .unwrap()
                .duration_s,
            600.0
        );
    }

    #[test]
    fn user_file_overrides_base() {
        let s =
            Scenario::from_toml_str("kind = \"pipeline\"\n[motion]\nlength_m = 500\n", "my.toml").unwrap();
        assert_eq!(s.motion.as_ref().unwrap().length_m, 500.0);
        assert_eq!(s.pipe.as_ref().unwrap().joint_length_m, 12.2);
    }

    #[test]
    fn unknown_key_names_file_line_and_key() {
        let e =
            Scenario::from_toml_str("kind = \"pipeline\"\n[motion]\nspeed = 2.0\n", "my.toml").unwrap_err();
        assert_eq!(e.to_string(), "my.toml:3: field 'motion.speed': unknown key");
        let e = Scenario::from_toml_str("kind = \"corridor\"\n[pipe]\njoint_length_m = 2.0\n", "c.toml")
            .unwrap_err();
        assert_eq!(e.to_string(), "c.toml:2: field 'pipe': unknown key");
    }

    #[test]
    fn bad_value_names_file_line_and_key() {
        let e = Scenario::from_toml_str("kind = \"pipeline\"\n\n[rates]\nimu_hz = -400\n", "my.toml")
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "my.toml:4: field 'rates.imu_hz': -400 is outside [1, 10000]"
        );
        let e = Scenario::from_toml_str("kind = \"pipeline\"\n[rates]\nimu_hz = \"fast\"\n", "my.toml")
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "my.toml:3: field 'rates.imu_hz': expected float, got string"
        );
        let e = Scenario::from_toml_str("kind = \"tunnel\"\n", "my.toml").unwrap_err();
        assert!(
            e.to_string()
                .starts_with("my.toml:1: field 'kind': unknown scenario 'tunnel'"),
            "{e}"
        );
        let e =
            Scenario::from_toml_str("kind = \"corridor\"\n[odometer]\nwheels = 3\n", "w.toml").unwrap_err();
        assert_eq!(
            e.to_string(),
            "w.toml: field 'odometer.lateral_offset_m': 2 offsets for 3 wheels (value inherited from corridor (built-in))"
        );
    }

    #[test]
    fn missing_file_is_reported() {
        let e = load_scenario("/nonexistent/x.toml").unwrap_err();
        assert!(
            e.to_string()
                .starts_with("/nonexistent/x.toml: cannot read scenario"),
            "{e}"
        );
    }
}
