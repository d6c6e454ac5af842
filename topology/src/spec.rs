//! The topology file: stages, their outputs (typed), their inputs (edges with queue
//! sizes, feedback edges marked by a delay) and the restart policy, validated at start.
//!
//! ```toml
//! [[stage]]
//! name = "mechanization"
//! kind = "mechanization"          # which logic the stage binary runs (default: name)
//! restart = { max_restarts = 2, backoff_ms = 100 }
//! outputs = [{ name = "nav", type = "nav_state_batch" }]
//! inputs = [
//!   { from = "ingest.imu", queue = 16 },
//!   { from = "filter.correction", queue = 16, feedback_delay_epochs = 4 },
//! ]
//! ```
//!
//! An input marked `latency = false` (a recording tap, e.g. the writer's copy of the raw
//! sensor streams) counts in its stage's service time but not in its age and hop
//! histograms: its messages wait in the merge for the stage's main stream, and that wait
//! says nothing of the pipeline's latency.

use crate::messages::MsgType;
use serde::Deserialize;
use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::Path;

/// The pignav topology shipped with the crate (ingest, mechanization, detector, filter,
/// smoother, writer).
pub const DEFAULT_TOPOLOGY: &str = include_str!("../pignav.toml");

/// At most this many consumers per output (iceoryx2 event ids are 0..=255).
pub const MAX_CONSUMERS: usize = 64;

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SpecError {
    #[error("{file}: {message}")]
    Parse { file: String, message: String },
    #[error("{file}: no stage declared")]
    Empty { file: String },
    #[error("{file}: stage '{stage}' is declared twice")]
    DuplicateStage { file: String, stage: String },
    #[error("{file}: stage '{stage}': invalid name '{name}' (use [A-Za-z0-9_-], 1-32 chars)")]
    BadName {
        file: String,
        stage: String,
        name: String,
    },
    #[error("{file}: stage '{stage}': output '{output}' is declared twice")]
    DuplicateOutput {
        file: String,
        stage: String,
        output: String,
    },
    #[error("{file}: stage '{stage}': output '{output}': unknown type '{ty}' (known: {known})")]
    UnknownType {
        file: String,
        stage: String,
        output: String,
        ty: String,
        known: String,
    },
    #[error("{file}: stage '{stage}': input '{from}': expected '<stage>.<output>'")]
    BadFrom {
        file: String,
        stage: String,
        from: String,
    },
    #[error("{file}: stage '{stage}': input '{from}': unknown stage '{producer}'")]
    UnknownStage {
        file: String,
        stage: String,
        from: String,
        producer: String,
    },
    #[error("{file}: stage '{stage}': input '{from}': stage '{producer}' has no output '{output}'")]
    NoProducer {
        file: String,
        stage: String,
        from: String,
        producer: String,
        output: String,
    },
    #[error("{file}: stage '{stage}': input '{from}': field 'queue': must be at least 1")]
    QueueZero {
        file: String,
        stage: String,
        from: String,
    },
    #[error("{file}: stage '{stage}': input '{from}': field 'feedback_delay_epochs': must be at least 1")]
    FeedbackDelayZero {
        file: String,
        stage: String,
        from: String,
    },
    #[error(
        "{file}: stage '{stage}': input '{from}': field 'queue': {queue} cannot hold the {delay} corrections \
         in flight (feedback_delay_epochs = {delay}); at least {} are needed, or producer and consumer \
         block each other",
        delay + 1
    )]
    FeedbackQueueShort {
        file: String,
        stage: String,
        from: String,
        queue: usize,
        delay: u64,
    },
    #[error("{file}: stage '{stage}': output '{output}' has {n} consumers, at most {MAX_CONSUMERS}")]
    TooManyConsumers {
        file: String,
        stage: String,
        output: String,
        n: usize,
    },
    #[error(
        "{file}: cycle through stages {stages:?} without a feedback edge (mark one input with feedback_delay_epochs)"
    )]
    Cycle { file: String, stages: Vec<String> },
}

/// What a restart restarts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum RestartScope {
    /// Every stage is stopped and the whole run starts again from its input: the output
    /// stays complete and byte-identical (replay is deterministic). Default.
    #[default]
    Run,
    /// Only the dead stage is started again. Messages in flight to/from it are lost
    /// (counted as gaps/resets downstream), and a merge downstream can stall if the lost
    /// window exceeds its queues: for stateless leaf stages only.
    Stage,
}

/// Restart policy of one stage process.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RestartPolicy {
    /// Restarts allowed before the run is aborted (0 = a crash aborts the run).
    pub max_restarts: u32,
    /// Wait before each restart (ms).
    pub backoff_ms: u64,
    pub scope: RestartScope,
}
impl Default for RestartPolicy {
    fn default() -> Self {
        RestartPolicy {
            max_restarts: 0,
            backoff_ms: 200,
            scope: RestartScope::Run,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawOutput {
    name: String,
    #[serde(rename = "type")]
    ty: String,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawInput {
    from: String,
    #[serde(default = "default_queue")]
    queue: usize,
    #[serde(default)]
    feedback_delay_epochs: Option<u64>,
    #[serde(default = "default_latency")]
    latency: bool,
}
fn default_queue() -> usize {
    16
}
fn default_latency() -> bool {
    true
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawStage {
    name: String,
    kind: Option<String>,
    command: Option<Vec<String>>,
    #[serde(default)]
    restart: RestartPolicy,
    #[serde(default)]
    inputs: Vec<RawInput>,
    #[serde(default)]
    outputs: Vec<RawOutput>,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTopology {
    #[serde(default, rename = "stage")]
    stages: Vec<RawStage>,
}

/// One typed output port.
#[derive(Debug, Clone, PartialEq)]
pub struct OutputSpec {
    pub name: String,
    pub ty: MsgType,
    /// Some consumer takes this output as a feedback input: the stage loop sends it no
    /// epoch closes (feedback epochs strictly increase and are gated on their own).
    pub feeds_feedback: bool,
}

/// One input edge.
#[derive(Debug, Clone, PartialEq)]
pub struct InputSpec {
    pub from_stage: String,
    pub from_output: String,
    pub ty: MsgType,
    /// Queue depth (messages) of this consumer.
    pub queue: usize,
    /// `Some(D)`: a feedback edge; a message of epoch k is applied before epoch k + D.
    pub feedback_delay_epochs: Option<u64>,
    /// The input's messages count in the stage's age and hop histograms (`latency`,
    /// default true; see the module docs).
    pub latency: bool,
}

#[derive(Debug, Clone, PartialEq)]
pub struct StageSpec {
    pub name: String,
    /// Logic to run (defaults to the name).
    pub kind: String,
    /// Optional command overriding the supervisor's default (placeholders as there).
    pub command: Option<Vec<String>>,
    pub restart: RestartPolicy,
    pub inputs: Vec<InputSpec>,
    pub outputs: Vec<OutputSpec>,
}

/// A validated topology.
#[derive(Debug, Clone, PartialEq)]
pub struct Topology {
    pub stages: Vec<StageSpec>,
}

/// A consumer of an output: (stage name, input index in that stage).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Consumer {
    pub stage: String,
    pub input: usize,
    pub queue: usize,
}

fn valid_name(s: &str) -> bool {
    !s.is_empty()
        && s.len() <= 32
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
}

impl Topology {
    /// The shipped pignav topology.
    pub fn default_pignav() -> Topology {
        Topology::parse(DEFAULT_TOPOLOGY, "pignav.toml (embedded)").expect("embedded pignav.toml is valid")
    }

    pub fn load(path: &Path) -> anyhow::Result<Topology> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| anyhow::anyhow!("{}: cannot read topology: {e}", path.display()))?;
        Ok(Topology::parse(&text, &path.display().to_string())?)
    }

    /// Parses and validates; `file` names the source in errors.
    pub fn parse(text: &str, file: &str) -> Result<Topology, SpecError> {
        let f = || file.to_string();
        let raw: RawTopology = toml::from_str(text).map_err(|e| SpecError::Parse {
            file: f(),
            message: e.to_string(),
        })?;
        if raw.stages.is_empty() {
            return Err(SpecError::Empty { file: f() });
        }
        let mut outputs: HashMap<&str, BTreeMap<&str, MsgType>> = HashMap::new();
        for s in &raw.stages {
            if !valid_name(&s.name) {
                return Err(SpecError::BadName {
                    file: f(),
                    stage: s.name.clone(),
                    name: s.name.clone(),
                });
            }
            if outputs.contains_key(s.name.as_str()) {
                return Err(SpecError::DuplicateStage {
                    file: f(),
                    stage: s.name.clone(),
                });
            }
            let mut outs = BTreeMap::new();
            for o in &s.outputs {
                if !valid_name(&o.name) {
                    return Err(SpecError::BadName {
                        file: f(),
                        stage: s.name.clone(),
                        name: o.name.clone(),
                    });
                }
                let ty = MsgType::from_name(&o.ty).ok_or_else(|| SpecError::UnknownType {
                    file: f(),
                    stage: s.name.clone(),
                    output: o.name.clone(),
                    ty: o.ty.clone(),
                    known: MsgType::ALL
                        .iter()
                        .map(|t| t.name())
                        .collect::<Vec<_>>()
                        .join(", "),
                })?;
                if outs.insert(o.name.as_str(), ty).is_some() {
                    return Err(SpecError::DuplicateOutput {
                        file: f(),
                        stage: s.name.clone(),
                        output: o.name.clone(),
                    });
                }
            }
            outputs.insert(s.name.as_str(), outs);
        }
        let mut stages = Vec::with_capacity(raw.stages.len());
        for s in &raw.stages {
            let mut inputs = Vec::new();
            for i in &s.inputs {
                let bad = || SpecError::BadFrom {
                    file: f(),
                    stage: s.name.clone(),
                    from: i.from.clone(),
                };
                let (ps, po) = i.from.split_once('.').ok_or_else(bad)?;
                if ps.is_empty() || po.is_empty() {
                    return Err(bad());
                }
                let outs = outputs.get(ps).ok_or_else(|| SpecError::UnknownStage {
                    file: f(),
                    stage: s.name.clone(),
                    from: i.from.clone(),
                    producer: ps.to_string(),
                })?;
                let ty = *outs.get(po).ok_or_else(|| SpecError::NoProducer {
                    file: f(),
                    stage: s.name.clone(),
                    from: i.from.clone(),
                    producer: ps.to_string(),
                    output: po.to_string(),
                })?;
                if i.queue == 0 {
                    return Err(SpecError::QueueZero {
                        file: f(),
                        stage: s.name.clone(),
                        from: i.from.clone(),
                    });
                }
                if i.feedback_delay_epochs == Some(0) {
                    return Err(SpecError::FeedbackDelayZero {
                        file: f(),
                        stage: s.name.clone(),
                        from: i.from.clone(),
                    });
                }
                // The consumer takes a feedback message only D epochs after it was sent
                // while the producer runs on, so up to D are queued (plus the EOS): a
                // shorter queue blocks the producer, which starves the consumer.
                if let Some(delay) = i.feedback_delay_epochs.filter(|&d| (i.queue as u64) < d + 1) {
                    return Err(SpecError::FeedbackQueueShort {
                        file: f(),
                        stage: s.name.clone(),
                        from: i.from.clone(),
                        queue: i.queue,
                        delay,
                    });
                }
                inputs.push(InputSpec {
                    from_stage: ps.to_string(),
                    from_output: po.to_string(),
                    ty,
                    queue: i.queue,
                    feedback_delay_epochs: i.feedback_delay_epochs,
                    latency: i.latency,
                });
            }
            stages.push(StageSpec {
                name: s.name.clone(),
                kind: s.kind.clone().unwrap_or_else(|| s.name.clone()),
                command: s.command.clone(),
                restart: s.restart,
                inputs,
                outputs: s
                    .outputs
                    .iter()
                    .map(|o| OutputSpec {
                        name: o.name.clone(),
                        ty: outputs[s.name.as_str()][o.name.as_str()],
                        feeds_feedback: false,
                    })
                    .collect(),
            });
        }
        let mut t = Topology { stages };
        let feedback_edges: HashSet<(String, String)> = t
            .stages
            .iter()
            .flat_map(|s| s.inputs.iter())
            .filter(|i| i.feedback_delay_epochs.is_some())
            .map(|i| (i.from_stage.clone(), i.from_output.clone()))
            .collect();
        for s in &mut t.stages {
            for o in &mut s.outputs {
                o.feeds_feedback = feedback_edges.contains(&(s.name.clone(), o.name.clone()));
            }
        }
        for s in &t.stages {
            for o in &s.outputs {
                let n = t.consumers(&s.name, &o.name).len();
                if n > MAX_CONSUMERS {
                    return Err(SpecError::TooManyConsumers {
                        file: f(),
                        stage: s.name.clone(),
                        output: o.name.clone(),
                        n,
                    });
                }
            }
        }
        t.check_acyclic(file)?;
        Ok(t)
    }

    /// Kahn's algorithm over the forward (non-feedback) edges.
    fn check_acyclic(&self, file: &str) -> Result<(), SpecError> {
        let idx: HashMap<&str, usize> = self
            .stages
            .iter()
            .enumerate()
            .map(|(i, s)| (s.name.as_str(), i))
            .collect();
        let n = self.stages.len();
        let mut indeg = vec![0usize; n];
        let mut succ: Vec<HashSet<usize>> = vec![HashSet::new(); n];
        for (c, s) in self.stages.iter().enumerate() {
            for i in s.inputs.iter().filter(|i| i.feedback_delay_epochs.is_none()) {
                let p = idx[i.from_stage.as_str()];
                if succ[p].insert(c) {
                    indeg[c] += 1;
                }
            }
        }
        let mut ready: Vec<usize> = (0..n).filter(|&i| indeg[i] == 0).collect();
        let mut done = 0;
        while let Some(p) = ready.pop() {
            done += 1;
            for &c in &succ[p] {
                indeg[c] -= 1;
                if indeg[c] == 0 {
                    ready.push(c);
                }
            }
        }
        if done == n {
            return Ok(());
        }
        let stages = (0..n)
            .filter(|&i| indeg[i] > 0)
            .map(|i| self.stages[i].name.clone())
            .collect();
        Err(SpecError::Cycle {
            file: file.to_string(),
            stages,
        })
    }

    pub fn stage(&self, name: &str) -> Option<&StageSpec> {
        self.stages.iter().find(|s| s.name == name)
    }

    /// Consumers of `stage.output`, in topology order; the position is the consumer's
    /// id in the start-up handshake.
    pub fn consumers(&self, stage: &str, output: &str) -> Vec<Consumer> {
        let mut v = Vec::new();
        for s in &self.stages {
            for (k, i) in s.inputs.iter().enumerate() {
                if i.from_stage == stage && i.from_output == output {
                    v.push(Consumer {
                        stage: s.name.clone(),
                        input: k,
                        queue: i.queue,
                    });
                }
            }
        }
        v
    }

    /// Largest queue any consumer of the output asks for (the service's buffer limit).
    pub fn max_queue(&self, stage: &str, output: &str) -> usize {
        self.consumer_queues(stage, output).max().unwrap_or(1)
    }

    /// Smallest queue any consumer of the output asks for.
    pub fn min_queue(&self, stage: &str, output: &str) -> usize {
        self.consumer_queues(stage, output).min().unwrap_or(1)
    }

    fn consumer_queues(&self, stage: &str, output: &str) -> impl Iterator<Item = usize> {
        self.consumers(stage, output).into_iter().map(|c| c.queue)
    }

    /// Stages without outputs (their `age` is the end-to-end age).
    pub fn sinks(&self) -> Vec<&str> {
        self.stages
            .iter()
            .filter(|s| s.outputs.is_empty())
            .map(|s| s.name.as_str())
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const OK: &str = r#"
[[stage]]
name = "a"
outputs = [{ name = "x", type = "imu_batch" }]
inputs = [{ from = "c.fb", queue = 4, feedback_delay_epochs = 2 }]
[[stage]]
name = "b"
inputs = [{ from = "a.x" }]
outputs = [{ name = "y", type = "nav_state_batch" }]
[[stage]]
name = "c"
restart = { max_restarts = 3, backoff_ms = 50 }
inputs = [{ from = "b.y", queue = 8 }, { from = "a.x", queue = 2 }]
outputs = [{ name = "fb", type = "correction" }]
"#;

    fn err(text: &str) -> String {
        Topology::parse(text, "t.toml").unwrap_err().to_string()
    }

    #[test]
    fn valid_topology_parses_with_consumers_and_defaults() {
        let t = Topology::parse(OK, "t.toml").unwrap();
        assert_eq!(t.stages.len(), 3);
        let c = t.stage("c").unwrap();
        assert_eq!(
            c.restart,
            RestartPolicy {
                max_restarts: 3,
                backoff_ms: 50,
                scope: RestartScope::Run
            }
        );
        assert_eq!(c.inputs[1].ty, MsgType::Imu);
        assert_eq!(t.stage("b").unwrap().inputs[0].queue, 16, "default queue");
        assert!(t.stage("b").unwrap().inputs[0].latency, "timed unless marked");
        let tap = Topology::parse(
            &OK.replace("queue = 2 }", "queue = 2, latency = false }"),
            "t.toml",
        )
        .unwrap();
        assert!(!tap.stage("c").unwrap().inputs[1].latency);
        let cons = t.consumers("a", "x");
        assert_eq!(
            cons.iter()
                .map(|c| (c.stage.as_str(), c.input))
                .collect::<Vec<_>>(),
            vec![("b", 0), ("c", 1)]
        );
        assert_eq!(t.max_queue("a", "x"), 16);
        assert_eq!(t.stage("a").unwrap().inputs[0].feedback_delay_epochs, Some(2));
        assert_eq!(t.sinks(), Vec::<&str>::new());
    }

    #[test]
    fn default_pignav_topology_has_the_six_stages() {
        let t = Topology::default_pignav();
        let names: Vec<&str> = t.stages.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "ingest",
                "mechanization",
                "detector",
                "filter",
                "smoother",
                "writer"
            ]
        );
        let fb: Vec<_> = t
            .stage("mechanization")
            .unwrap()
            .inputs
            .iter()
            .filter(|i| i.feedback_delay_epochs.is_some())
            .collect();
        assert_eq!(fb.len(), 1);
        assert_eq!(fb[0].from_stage, "filter");
        assert_eq!(t.sinks(), ["writer"]);
    }

    #[test]
    fn validation_errors_name_the_culprit() {
        assert_eq!(
            err(&OK.replace("name = \"b\"", "name = \"a\"")),
            "t.toml: stage 'a' is declared twice"
        );
        assert_eq!(
            err(&OK.replace("from = \"a.x\" }", "from = \"q.x\" }")),
            "t.toml: stage 'b': input 'q.x': unknown stage 'q'"
        );
        assert_eq!(
            err(&OK.replace("from = \"a.x\" }", "from = \"a.z\" }")),
            "t.toml: stage 'b': input 'a.z': stage 'a' has no output 'z'"
        );
        assert_eq!(
            err(&OK.replace("queue = 8", "queue = 0")),
            "t.toml: stage 'c': input 'b.y': field 'queue': must be at least 1"
        );
        assert_eq!(
            err(&OK.replace("from = \"a.x\" }", "from = \"ax\" }")),
            "t.toml: stage 'b': input 'ax': expected '<stage>.<output>'"
        );
        assert!(err(&OK.replace("\"correction\"", "\"bogus\""))
            .starts_with("t.toml: stage 'c': output 'fb': unknown type 'bogus' (known: imu_batch,"));
        assert_eq!(
            err(&OK.replace("feedback_delay_epochs = 2", "feedback_delay_epochs = 0")),
            "t.toml: stage 'a': input 'c.fb': field 'feedback_delay_epochs': must be at least 1"
        );
        assert_eq!(
            err(&OK.replace("feedback_delay_epochs = 2", "feedback_delay_epochs = 4")),
            "t.toml: stage 'a': input 'c.fb': field 'queue': 4 cannot hold the 4 corrections in flight \
             (feedback_delay_epochs = 4); at least 5 are needed, or producer and consumer block each other"
        );
        assert!(err("[[stage]]\nname = \"a\"\nbogus = 1\n").contains("unknown field `bogus`"));
        assert_eq!(err(""), "t.toml: no stage declared");
    }

    #[test]
    fn cycle_without_feedback_mark_is_rejected() {
        let e = err(&OK.replace(", feedback_delay_epochs = 2", ""));
        assert_eq!(
            e,
            "t.toml: cycle through stages [\"a\", \"b\", \"c\"] without a feedback edge (mark one input with feedback_delay_epochs)"
        );
    }
}
