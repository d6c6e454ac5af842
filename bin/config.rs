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
    /// `[writer]`, `[writer.tally]`, `[writer.mcap]`: result files and recording.
    pub writer: pignav_writer::WriterConfig,
    /// How this run talks to its operator (progress, status line, live view): set from
    /// the command line by `pignav run`, never from the file.
    #[serde(skip)]
    pub operator: crate::operator::OperatorOptions,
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
    /// Most IMU samples per message (1 ..= the wire capacity, the default). Results do not
    /// depend on it (a test cuts the stream into 7-sample messages); fewer samples per
    /// message only cost wake-ups.
    pub imu_batch_samples: usize,
    /// CPUs every stage runs on (empty: the scheduler's choice). At real time the six
    /// stages need a few % of one core; on one CPU a message moves from stage to stage
    /// without waking another CPU (BENCHMARKS.md §2). At `--speed max` they need two.
    pub cpus: Vec<usize>,
    /// How often (ms) a stage of a paced or live run wakes while it waits for input. On
    /// this VM a vCPU left idle for the 0.1 s between epochs takes milliseconds to come
    /// back when the next message arrives; the tick keeps it awake (BENCHMARKS.md §2,
    /// sessions 9 and 19). Until session 19 the wait rounded the tick up to the kernel's
    /// (each stage woke ~128 times a second); now 1 ms is 1 ms: ~910 wake-ups a second
    /// per stage, the six stages 15 % of one core instead of 6 %, the end-to-end median
    /// 3–15 % lower. At `--speed max` the stages are busy and the tick is 100 ms.
    pub paced_idle_tick_ms: f64,
}

impl Default for EngineConfig {
    fn default() -> Self {
        Self {
            epoch_s: 0.1,
            align_fraction: 0.5,
            imu_batch_samples: pignav_topology::messages::IMU_BATCH,
            cpus: Vec::new(),
            paced_idle_tick_ms: 1.0,
        }
    }
}

impl EngineConfig {
    /// The stage loop's idle tick for a run at `--speed max` or paced / live.
    pub fn idle_tick(&self, paced_or_live: bool) -> std::time::Duration {
        if paced_or_live {
            std::time::Duration::from_secs_f64(self.paced_idle_tick_ms / 1000.0)
        } else {
            IDLE_TICK_AT_MAX_SPEED
        }
    }
}

/// Idle tick at `--speed max`: only stop checks and readiness re-announcements.
const IDLE_TICK_AT_MAX_SPEED: std::time::Duration = std::time::Duration::from_millis(100);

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
        let tick = cfg.engine.paced_idle_tick_ms;
        if !(0.1..=1000.0).contains(&tick) {
            anyhow::bail!(
                "{}: field 'engine.paced_idle_tick_ms': must be in [0.1, 1000] ms, got {tick}",
                path.display()
            );
        }
        let cap = pignav_topology::messages::IMU_BATCH;
        if !(1..=cap).contains(&cfg.engine.imu_batch_samples) {
            anyhow::bail!(
                "{}: field 'engine.imu_batch_samples': must be in [1, {cap}]",
                path.display()
            );
        }
        // Below 2 intervals every jittered sample would be a gap (NaN fails the test too).
        let gap_periods = cfg.mechanization.imu_gap_periods;
        if gap_periods.is_nan() || gap_periods < 2.0 {
            anyhow::bail!(
                "{}: field 'mechanization.imu_gap_periods': must be at least 2 nominal IMU intervals \
                 (inf: never coast), got {}",
                path.display(),
                cfg.mechanization.imu_gap_periods
            );
        }
        if let Err((field, message)) = cfg.writer.check() {
            anyhow::bail!("{}: field 'writer.{field}': {message}", path.display());
        }
        Ok(cfg)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn load(text: &str) -> Result<PignavConfig> {
        let dir = tempfile::tempdir()?;
        let path = dir.path().join("pignav.toml");
        std::fs::write(&path, text)?;
        PignavConfig::load(Some(&path))
    }

    #[test]
    fn writer_tables_set_the_tally_the_recording_and_the_centreline() {
        let c = load(
            "[writer]\ncentreline_spacing_m = 5.0\n[writer.tally]\nbend_threshold_per_km = 50.0\n\
             [writer.mcap]\ncompression = \"lz4\"\nflush_every_s = 2.5\n",
        )
        .unwrap();
        assert_eq!(c.writer.centreline_spacing_m, 5.0);
        assert_eq!(c.writer.tally.bend_threshold_per_km, 50.0);
        // Keys not given keep their defaults.
        assert_eq!(
            c.writer.tally.weld_max_span_m,
            pignav_writer::TallyConfig::default().weld_max_span_m
        );
        assert_eq!(c.writer.mcap.compression, "lz4");
        assert_eq!(c.writer.mcap.flush_every_s, 2.5);
        assert_eq!(load("").unwrap().writer, pignav_writer::WriterConfig::default());
    }

    #[test]
    fn engine_cpus_default_to_none_and_read_as_a_list() {
        assert!(load("").unwrap().engine.cpus.is_empty());
        assert_eq!(load("[engine]\ncpus = [1]\n").unwrap().engine.cpus, vec![1]);
        let e = load("[engine]\ncpus = 1\n").unwrap_err().to_string();
        assert!(e.contains("pignav.toml:2:") && e.contains("sequence"), "{e}");
    }

    #[test]
    fn a_paced_run_idles_at_the_engine_tick_and_a_replay_at_100_ms() {
        use std::time::Duration;
        let e = load("").unwrap().engine;
        assert_eq!(e.idle_tick(true), Duration::from_millis(1));
        assert_eq!(e.idle_tick(false), Duration::from_millis(100));
        let e = load("[engine]\npaced_idle_tick_ms = 20\n").unwrap().engine;
        assert_eq!(e.idle_tick(true), Duration::from_millis(20));
        let e = load("[engine]\npaced_idle_tick_ms = 0.0\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.ends_with("field 'engine.paced_idle_tick_ms': must be in [0.1, 1000] ms, got 0"),
            "{e}"
        );
    }

    #[test]
    fn bad_writer_values_name_the_file_line_and_field() {
        let e = load("[writer.tally]\nbend_threshold_per_km = -1.0\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.ends_with("field 'writer.tally.bend_threshold_per_km': must be a positive number, got -1"),
            "{e}"
        );
        let e = load("[writer]\n\nspacing = 1.0\n").unwrap_err().to_string();
        assert!(e.contains("pignav.toml:3:") && e.contains("spacing"), "{e}");
        // The operator options come from the command line only.
        let e = load("[operator]\nprogress = true\n").unwrap_err().to_string();
        assert!(e.contains("operator"), "{e}");
    }
}
