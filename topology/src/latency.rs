//! Per-stage latency: service time (start of handling a message → its outputs
//! published), age (now − `ingest_mono_ns` of the newest sample handled) and hop (start
//! of handling − when the upstream stage published the message: its wait in the queue,
//! the wake-up and the merge, the figure the bare iceoryx2 chain reports per hop),
//! recorded with hdrhistogram in ns, reported in µs.
//!
//! Files: `<stage>.hgrm` (service time), `<stage>.age.hgrm` and `<stage>.hop.hgrm` in HdrHistogram's
//! percentile-distribution text format, `<stage>.summary.csv` (one stage), and
//! `summary.csv` = all stages plus `end_to_end,age` (the sink's age).

use hdrhistogram::Histogram;
use std::fmt::Write as _;
use std::path::Path;

/// Header of `summary.csv`.
pub const SUMMARY_HEADER: &str = "stage,metric,count,p50,p90,p99,p99.9,max";

/// Header of `counters.csv` and `<stage>.counters.csv`.
pub const COUNTERS_HEADER: &str = "stage,counter,value";

/// Highest trackable value: 60 s in ns (larger values are clamped).
const MAX_NS: u64 = 60_000_000_000;

#[derive(Debug, Clone)]
pub struct StageLatency {
    pub stage: String,
    pub service_ns: Histogram<u64>,
    pub age_ns: Histogram<u64>,
    /// Upstream publish → start of handling, per data message (not feedback).
    pub hop_ns: Histogram<u64>,
    /// Age of the end-of-run flush ([`crate::messages::FLAG_FINAL`]).
    pub final_age_ns: Histogram<u64>,
    /// Metrics a stage records on a thread of its own (the writer's disk side), by name.
    pub extra: Vec<(String, Histogram<u64>)>,
}

fn new_hist() -> Histogram<u64> {
    Histogram::<u64>::new_with_bounds(1, MAX_NS, 3).expect("static histogram bounds are valid")
}

/// A histogram (ns) with the bounds of every stage metric, for a stage's own metrics
/// ([`StageLatency::add_extra`]).
pub fn histogram() -> Histogram<u64> {
    new_hist()
}

/// Records `ns` into a histogram made by [`histogram`] (clamped into its bounds).
pub fn record(h: &mut Histogram<u64>, ns: u64) {
    h.saturating_record(ns.clamp(1, MAX_NS));
}

impl StageLatency {
    pub fn new(stage: &str) -> Self {
        StageLatency {
            stage: stage.to_string(),
            service_ns: new_hist(),
            age_ns: new_hist(),
            hop_ns: new_hist(),
            final_age_ns: new_hist(),
            extra: Vec::new(),
        }
    }
    pub fn record_service(&mut self, ns: u64) {
        self.service_ns.saturating_record(ns.clamp(1, MAX_NS));
    }
    pub fn record_age(&mut self, ns: u64) {
        self.age_ns.saturating_record(ns.clamp(1, MAX_NS));
    }
    pub fn record_hop(&mut self, ns: u64) {
        self.hop_ns.saturating_record(ns.clamp(1, MAX_NS));
    }
    pub fn record_final_age(&mut self, ns: u64) {
        self.final_age_ns.saturating_record(ns.clamp(1, MAX_NS));
    }
    /// Adds `h` to the stage's metric `metric` (created on first use).
    pub fn add_extra(&mut self, metric: &str, h: &Histogram<u64>) {
        match self.extra.iter_mut().find(|(m, _)| m == metric) {
            Some((_, mine)) => {
                if mine.add(h).is_err() {
                    // Other bounds than [`histogram`]'s: value by value, clamped.
                    for v in h.iter_recorded() {
                        mine.saturating_record_n(v.value_iterated_to().clamp(1, MAX_NS), v.count_at_value());
                    }
                }
            }
            None => self.extra.push((metric.to_string(), h.clone())),
        }
    }
    pub fn rows(&self) -> Vec<SummaryRow> {
        let mut rows = vec![
            SummaryRow::of(&self.stage, "service", &self.service_ns),
            SummaryRow::of(&self.stage, "age", &self.age_ns),
            SummaryRow::of(&self.stage, "hop", &self.hop_ns),
            SummaryRow::of(&self.stage, "final_age", &self.final_age_ns),
        ];
        rows.extend(self.extra.iter().map(|(m, h)| SummaryRow::of(&self.stage, m, h)));
        rows
    }
    /// Writes `<stage>.hgrm`, `<stage>.age.hgrm`, `<stage>.hop.hgrm`, `<stage>.summary.csv` into `dir`.
    pub fn write(&self, dir: &Path) -> std::io::Result<()> {
        std::fs::create_dir_all(dir)?;
        std::fs::write(
            dir.join(format!("{}.hgrm", self.stage)),
            percentile_distribution(&self.service_ns),
        )?;
        std::fs::write(
            dir.join(format!("{}.age.hgrm", self.stage)),
            percentile_distribution(&self.age_ns),
        )?;
        std::fs::write(
            dir.join(format!("{}.hop.hgrm", self.stage)),
            percentile_distribution(&self.hop_ns),
        )?;
        for (metric, h) in &self.extra {
            std::fs::write(
                dir.join(format!("{}.{metric}.hgrm", self.stage)),
                percentile_distribution(h),
            )?;
        }
        std::fs::write(
            dir.join(format!("{}.summary.csv", self.stage)),
            summary_csv(&self.rows()),
        )
    }
}

/// One row of `summary.csv` (µs).
#[derive(Debug, Clone, PartialEq)]
pub struct SummaryRow {
    pub stage: String,
    pub metric: String,
    pub count: u64,
    pub p50_us: f64,
    pub p90_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
}

impl SummaryRow {
    pub fn of(stage: &str, metric: &str, h: &Histogram<u64>) -> Self {
        let q = |p: f64| {
            if h.is_empty() {
                0.0
            } else {
                h.value_at_quantile(p) as f64 / 1e3
            }
        };
        SummaryRow {
            stage: stage.into(),
            metric: metric.into(),
            count: h.len(),
            p50_us: q(0.5),
            p90_us: q(0.9),
            p99_us: q(0.99),
            p999_us: q(0.999),
            max_us: if h.is_empty() { 0.0 } else { h.max() as f64 / 1e3 },
        }
    }
    fn csv(&self) -> String {
        format!(
            "{},{},{},{:.3},{:.3},{:.3},{:.3},{:.3}",
            self.stage,
            self.metric,
            self.count,
            self.p50_us,
            self.p90_us,
            self.p99_us,
            self.p999_us,
            self.max_us
        )
    }
    fn parse(line: &str, file: &str, lineno: usize) -> Result<Self, String> {
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != 8 {
            return Err(format!("{file}:{lineno}: expected 8 fields, got {}", f.len()));
        }
        let num = |i: usize, name: &str| -> Result<f64, String> {
            f[i].parse::<f64>()
                .map_err(|e| format!("{file}:{lineno}: field '{name}': {e}"))
        };
        Ok(SummaryRow {
            stage: f[0].into(),
            metric: f[1].into(),
            count: f[2]
                .parse()
                .map_err(|e| format!("{file}:{lineno}: field 'count': {e}"))?,
            p50_us: num(3, "p50")?,
            p90_us: num(4, "p90")?,
            p99_us: num(5, "p99")?,
            p999_us: num(6, "p99.9")?,
            max_us: num(7, "max")?,
        })
    }
}

pub fn summary_csv(rows: &[SummaryRow]) -> String {
    let mut s = String::from(SUMMARY_HEADER);
    s.push('\n');
    for r in rows {
        s.push_str(&r.csv());
        s.push('\n');
    }
    s
}

/// HdrHistogram's `outputPercentileDistribution` text (values in µs, 5 ticks per half
/// distance), readable by the HdrHistogram plotter.
pub fn percentile_distribution(h: &Histogram<u64>) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:>12} {:>14} {:>10} {:>14}\n",
        "Value", "Percentile", "TotalCount", "1/(1-Percentile)"
    );
    let mut total = 0u64;
    if !h.is_empty() {
        for v in h.iter_quantiles(5) {
            total += v.count_since_last_iteration();
            let q = v.quantile_iterated_to();
            let v_us = v.value_iterated_to() as f64 / 1e3;
            if q < 1.0 {
                let _ = writeln!(s, "{v_us:12.3} {q:2.12} {total:10} {:14.2}", 1.0 / (1.0 - q));
            } else {
                let _ = writeln!(s, "{v_us:12.3} {q:2.12} {total:10}");
            }
        }
    }
    let (mean, sd) = if h.is_empty() {
        (0.0, 0.0)
    } else {
        (h.mean() / 1e3, h.stdev() / 1e3)
    };
    let _ = writeln!(s, "#[Mean    = {mean:12.3}, StdDeviation   = {sd:12.3}]");
    let _ = writeln!(
        s,
        "#[Max     = {:12.3}, Total count    = {:12}]",
        h.max() as f64 / 1e3,
        h.len()
    );
    let _ = writeln!(
        s,
        "#[Buckets = {:12}, SubBuckets     = {:12}]",
        h.buckets(),
        h.distinct_values()
    );
    s
}

/// Reads every `<stage>.summary.csv` in `dir` (topology order) and writes `summary.csv`
/// with an `end_to_end,age` row copied from the first sink's age, and `counters.csv`
/// (see [`write_counters`]). Returns the latency rows.
pub fn write_summary(dir: &Path, stages: &[&str], sinks: &[&str]) -> Result<Vec<SummaryRow>, String> {
    let mut rows = Vec::new();
    for st in stages {
        let p = dir.join(format!("{st}.summary.csv"));
        let file = p.display().to_string();
        let text = std::fs::read_to_string(&p).map_err(|e| format!("{file}: {e}"))?;
        for (k, line) in text.lines().enumerate().skip(1) {
            if !line.trim().is_empty() {
                rows.push(SummaryRow::parse(line, &file, k + 1)?);
            }
        }
    }
    if let Some(sink) = sinks.first() {
        if let Some(r) = rows
            .iter()
            .find(|r| r.stage == *sink && r.metric == "age")
            .cloned()
        {
            rows.push(SummaryRow {
                stage: "end_to_end".into(),
                ..r
            });
        }
    }
    let out = dir.join("summary.csv");
    std::fs::write(&out, summary_csv(&rows)).map_err(|e| format!("{}: {e}", out.display()))?;
    write_counters(dir, stages)?;
    Ok(rows)
}

/// Writes `<stage>.counters.csv` (header [`COUNTERS_HEADER`], one row per counter) into `dir`.
pub fn write_stage_counters(dir: &Path, stage: &str, counters: &[(String, u64)]) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    let mut s = String::from(COUNTERS_HEADER);
    s.push('\n');
    for (name, value) in counters {
        let _ = writeln!(s, "{stage},{name},{value}");
    }
    std::fs::write(dir.join(format!("{stage}.counters.csv")), s)
}

/// Concatenates every `<stage>.counters.csv` present in `dir` (topology order) into
/// `counters.csv`. Returns `(stage, counter, value)` rows.
pub fn write_counters(dir: &Path, stages: &[&str]) -> Result<Vec<(String, String, u64)>, String> {
    let mut rows = Vec::new();
    for st in stages {
        let p = dir.join(format!("{st}.counters.csv"));
        let file = p.display().to_string();
        let Ok(text) = std::fs::read_to_string(&p) else {
            continue;
        };
        for (k, line) in text.lines().enumerate().skip(1) {
            let f: Vec<&str> = line.split(',').collect();
            let [stage, name, value] = f[..] else {
                return Err(format!("{file}:{}: expected 3 fields, got {}", k + 1, f.len()));
            };
            let value = value
                .parse::<u64>()
                .map_err(|e| format!("{file}:{}: field 'value': {e}", k + 1))?;
            rows.push((stage.to_string(), name.to_string(), value));
        }
    }
    let mut s = String::from(COUNTERS_HEADER);
    s.push('\n');
    for (stage, name, value) in &rows {
        let _ = writeln!(s, "{stage},{name},{value}");
    }
    let out = dir.join("counters.csv");
    std::fs::write(&out, s).map_err(|e| format!("{}: {e}", out.display()))?;
    Ok(rows)
}

/// Printable table; headroom = sample period ÷ p99.9 service time (how many times
/// faster than real time the stage keeps up at its worst 0.1 %).
pub fn table(rows: &[SummaryRow], message_period_us: f64) -> String {
    let mut s = format!(
        "{:<16} {:<8} {:>9} {:>10} {:>10} {:>10} {:>10} {:>10} {:>9}\n",
        "stage", "metric", "count", "p50_us", "p90_us", "p99_us", "p99.9_us", "max_us", "headroom"
    );
    for r in rows {
        let head = if r.metric == "service" && r.p999_us > 0.0 {
            format!("{:.1}", message_period_us / r.p999_us)
        } else {
            "-".to_string()
        };
        let _ = writeln!(
            s,
            "{:<16} {:<8} {:>9} {:>10.1} {:>10.1} {:>10.1} {:>10.1} {:>10.1} {:>9}",
            r.stage, r.metric, r.count, r.p50_us, r.p90_us, r.p99_us, r.p999_us, r.max_us, head
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_files_and_summary_agree() {
        let dir = tempfile::tempdir().unwrap();
        let mut a = StageLatency::new("a");
        for us in 1..=1000u64 {
            a.record_service(us * 1000);
            a.record_age(2 * us * 1000);
        }
        a.write(dir.path()).unwrap();
        let mut b = StageLatency::new("b");
        b.record_age(5_000_000);
        b.record_final_age(30_000_000);
        b.write(dir.path()).unwrap();
        let rows = write_summary(dir.path(), &["a", "b"], &["b"]).unwrap();
        let svc = &rows[0];
        // 3 significant digits: p50 of 1..1000 µs is 500 µs within 0.1 %
        assert!((svc.p50_us - 500.0).abs() <= 0.5, "{svc:?}");
        assert!((svc.p999_us - 999.0).abs() <= 1.0, "{svc:?}");
        assert_eq!(svc.count, 1000);
        let e2e = rows.last().unwrap();
        assert_eq!(e2e.stage, "end_to_end");
        assert!(
            (e2e.p50_us - 5000.0).abs() <= 5.0,
            "steady-state age only: {e2e:?}"
        );
        let fin = rows
            .iter()
            .find(|r| r.stage == "b" && r.metric == "final_age")
            .unwrap();
        assert!((fin.p50_us - 30_000.0).abs() <= 30.0, "{fin:?}");
        let text = std::fs::read_to_string(dir.path().join("summary.csv")).unwrap();
        assert!(text.starts_with("stage,metric,count,p50,p90,p99,p99.9,max\na,service,1000,"));
        // Per stage: service, age, hop, final_age; then end_to_end.
        assert_eq!(text.lines().count(), 1 + 2 * 4 + 1);
        let hgrm = std::fs::read_to_string(dir.path().join("a.hgrm")).unwrap();
        assert!(hgrm.contains("Total count    =         1000"), "{hgrm}");
        let last_data = hgrm
            .lines()
            .rfind(|l| !l.starts_with('#') && !l.trim().is_empty())
            .unwrap();
        assert!(last_data.contains("1.000000000000"), "{last_data}");
        let t = table(&rows, 10_000.0);
        assert!(t.lines().nth(1).unwrap().ends_with("10.0"), "{t}");
    }

    #[test]
    fn a_stages_own_metrics_add_up_and_reach_the_summary() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = StageLatency::new("w");
        let mut h = histogram();
        for us in 1..=100u64 {
            record(&mut h, us * 1000);
        }
        w.add_extra("disk_age", &h);
        w.add_extra("disk_age", &h);
        // Other bounds than `histogram()`'s still add, value by value.
        let mut coarse = Histogram::<u64>::new_with_bounds(1, 1_000_000, 2).unwrap();
        coarse.record(200_000).unwrap();
        w.add_extra("disk_age", &coarse);
        w.write(dir.path()).unwrap();
        let rows = write_summary(dir.path(), &["w"], &["w"]).unwrap();
        let disk = rows
            .iter()
            .find(|r| r.stage == "w" && r.metric == "disk_age")
            .unwrap();
        assert_eq!(disk.count, 201);
        // 1..=100 µs twice and 200 µs: the 101st of 201 is 51 µs.
        assert!((disk.p50_us - 51.0).abs() <= 0.1, "{disk:?}");
        // 200 µs through a 2-digit histogram: within its 1 % buckets.
        assert!((disk.max_us - 200.0).abs() <= 2.0, "{disk:?}");
        let hgrm = std::fs::read_to_string(dir.path().join("w.disk_age.hgrm")).unwrap();
        assert!(hgrm.contains("Total count    =          201"), "{hgrm}");
    }

    #[test]
    fn malformed_summary_line_names_file_line_and_field() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("x.summary.csv"), "h\nx,service,3,1.0,zz,1,1,1\n").unwrap();
        let e = write_summary(dir.path(), &["x"], &[]).unwrap_err();
        assert!(
            e.ends_with("x.summary.csv:2: field 'p90': invalid float literal"),
            "{e}"
        );
    }
}
