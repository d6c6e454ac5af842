//! Junction spans and the straight-segment logic of the pitch/heading holds.
//!
//! A straight pipe segment lies between two consecutive *direction-changing* junctions
//! (bends, or anything not known to be straight). Welds and floor bumps are junctions
//! too, but a weld joins two pipes on one axis: it does NOT end a segment. Inside a
//! weld/bump span the holds are suspended (the PIG jolts, a bump pitches it), and they
//! resume with the same hold values after it.

use pignav_core::runfolder::JunctionTruth;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum JunctionKind {
    /// Changes direction: ends the straight segment.
    Bend,
    /// Girth weld or flange: straight across, suspends holds only.
    Weld,
    /// A bump (corridor floor protrusion): suspends holds only.
    Bump,
}

impl JunctionKind {
    pub fn breaks_segment(self) -> bool {
        matches!(self, JunctionKind::Bend)
    }
}

/// One junction, by time on the acquisition clock.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct JunctionSpan {
    pub t_start_s: f64,
    pub t_end_s: f64,
    pub kind: JunctionKind,
}

/// Spans from `junctions_truth.csv`; unknown kinds are treated as bends (safe: a segment
/// break only costs hold information, a missed break corrupts the heading).
pub fn junctions_from_truth(rows: &[JunctionTruth]) -> Vec<JunctionSpan> {
    let mut v: Vec<JunctionSpan> = rows
        .iter()
        .map(|r| JunctionSpan {
            t_start_s: r.t_start,
            t_end_s: r.t_end,
            kind: match r.kind.as_str() {
                "weld" => JunctionKind::Weld,
                "bump" => JunctionKind::Bump,
                _ => JunctionKind::Bend,
            },
        })
        .collect();
    v.sort_by(|a, b| a.t_start_s.total_cmp(&b.t_start_s));
    v
}

/// Where the PIG is with respect to the junctions at a time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Inside (or within the margin of) a junction: no hold.
    Junction,
    /// In straight segment number `segment` (0 = from the launcher).
    Straight { segment: u64 },
}

/// Classifies times against a sorted list of spans; queries must be non-decreasing.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SegmentTracker {
    spans: Vec<JunctionSpan>,
    margin_s: f64,
    /// Next span not yet fully passed.
    next: usize,
    /// Bends fully passed.
    bends_passed: u64,
}

impl SegmentTracker {
    pub fn new(mut spans: Vec<JunctionSpan>, margin_s: f64) -> Self {
        spans.sort_by(|a, b| a.t_start_s.total_cmp(&b.t_start_s));
        Self {
            spans,
            margin_s,
            next: 0,
            bends_passed: 0,
        }
    }

    /// Adds a span found online (the detector finalises junctions in time order).
    pub fn push_span(&mut self, span: JunctionSpan) {
        let at = self.spans[self.next..].partition_point(|s| s.t_start_s <= span.t_start_s) + self.next;
        self.spans.insert(at, span);
        // Passed spans are no longer needed: keeps the memory fixed over a long run.
        if self.next > 64 {
            self.spans.drain(..self.next);
            self.next = 0;
        }
    }

    pub fn phase(&mut self, t_s: f64) -> Phase {
        while let Some(s) = self.spans.get(self.next) {
            if t_s > s.t_end_s + self.margin_s {
                if s.kind.breaks_segment() {
                    self.bends_passed += 1;
                }
                self.next += 1;
            } else {
                break;
            }
        }
        // Spans may overlap or nest; any span whose widened interval contains t blocks holds.
        let inside = self.spans[self.next..]
            .iter()
            .take_while(|s| s.t_start_s - self.margin_s <= t_s)
            .any(|s| t_s <= s.t_end_s + self.margin_s);
        if inside {
            Phase::Junction
        } else {
            Phase::Straight {
                segment: self.bends_passed,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn span(a: f64, b: f64, kind: JunctionKind) -> JunctionSpan {
        JunctionSpan {
            t_start_s: a,
            t_end_s: b,
            kind,
        }
    }

    #[test]
    fn welds_suspend_holds_but_keep_the_segment() {
        let mut tr = SegmentTracker::new(
            vec![
                span(10.0, 12.0, JunctionKind::Bend),
                span(20.0, 20.2, JunctionKind::Weld),
                span(30.0, 31.0, JunctionKind::Bend),
            ],
            0.5,
        );
        assert_eq!(tr.phase(5.0), Phase::Straight { segment: 0 });
        assert_eq!(tr.phase(9.6), Phase::Junction);
        assert_eq!(tr.phase(12.4), Phase::Junction);
        assert_eq!(tr.phase(12.6), Phase::Straight { segment: 1 });
        assert_eq!(tr.phase(20.1), Phase::Junction);
        assert_eq!(tr.phase(20.8), Phase::Straight { segment: 1 });
        assert_eq!(tr.phase(31.6), Phase::Straight { segment: 2 });
    }

    #[test]
    fn truth_kinds_map_and_unknown_is_a_bend() {
        let row = |k: &str, t: f64| JunctionTruth {
            t_start: t,
            t_end: t + 1.0,
            distance_start: 0.0,
            distance_end: 1.0,
            kind: k.to_owned(),
            heading_change: 0.0,
            pitch_change: 0.0,
        };
        let s = junctions_from_truth(&[row("weld", 5.0), row("bend", 1.0), row("valve", 9.0)]);
        assert_eq!(
            s.iter().map(|s| s.kind).collect::<Vec<_>>(),
            vec![JunctionKind::Bend, JunctionKind::Weld, JunctionKind::Bend]
        );
    }
}
