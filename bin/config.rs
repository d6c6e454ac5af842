//! `pignav.toml`: the tunings of every stage in one file, each table owned by its stage's
//! config type. Every key is optional; an unknown key is an error naming the file.

use anyhow::{Context, Result};
use serde::Deserialize;
use std::path::Path;

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PignavConfig {
    pub engine: EngineConfig,
    pub mechanization: pignav_mechanization::StrapdownConfig,
    pub detector: pignav_detector::DetectorConfig,
    pub filter: pignav_filter::FilterConfig,
    pub smoother: pignav_smoother::SmootherConfig,
}

/// How the stages cut the stream into epochs and start up.
#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EngineConfig {
    /// Navigation epoch (s): one output row and one feedback decision per epoch (FORMATS.md
    /// asks for at least 10 Hz).
    pub epoch_s: f64,
    /// Share of the launcher's static period ([start] static_s) used for levelling; the
    /// rest is zero-velocity updates that make the filter observe the biases.
    pub align_fraction: f64,
}

impl Default for EngineConfig {
    fn default() -> Self {
        Self {
            epoch_s: 0.1,
            align_fraction: 0.5,
        }
    }
}

impl PignavConfig {
    pub fn load(path: Option<&Path>) -> Result<Self> {
        let Some(path) = path else {
            return Ok(Self::default());
        };
        let text =
            std::fs::read_to_string(path).with_context(|| format!("{}: cannot read", path.display()))?;
        let cfg: Self = toml::from_str(&text).map_err(|e| {
            let line = e
                .span()
                .map(|s| pignav_core::toml_lines::line_of_offset(&text, s.start));
            anyhow::anyhow!(
                "{}:{}: {}",
                path.display(),
                line.map(|l| l.to_string()).unwrap_or_default(),
                e.message().replace('\n', " ")
            )
        })?;
        if !(cfg.engine.epoch_s > 0.0 && cfg.engine.epoch_s <= 0.1) {
            anyhow::bail!(
                "{}: field 'engine.epoch_s': must be in (0, 0.1] s (10 Hz or faster)",
                path.display()
            );
        }
        if !(0.05..=0.95).contains(&cfg.engine.align_fraction) {
            anyhow::bail!(
                "{}: field 'engine.align_fraction': must be in [0.05, 0.95]",
                path.display()
            );
        }
        Ok(cfg)
    }
}
