//! Generic dataflow layer of pignav.
//!
//! * [`messages`]: every wire type and service name.
//! * [`transport`]: publisher/subscriber back-ends (iceoryx2 shared memory, crossbeam).
//! * [`stage`]: the stage loop, identical in both modes, with the deterministic input
//!   merge and the closed-loop feedback gate.
//! * [`spec`]: the topology file and its validation; [`DEFAULT_TOPOLOGY`].
//! * [`runner`]: run a topology as threads, or one stage as a process.
//! * [`supervisor`]: launches and watches stage processes.
//! * [`latency`]: hdrhistogram service time / age, `.hgrm`, `summary.csv`.
//! * [`fixtures`]: no-op / pass-through / toy-feedback stages for tests (`topo-fixture`).

pub mod fixtures;
pub mod latency;
pub mod messages;
pub mod runner;
pub mod spec;
pub mod stage;
pub mod supervisor;
pub mod transport;

pub use messages::{Header, Message, MsgType};
pub use runner::{exit_code, run_stage_process, run_threads, RunOptions};
pub use spec::{StageSpec, Topology, DEFAULT_TOPOLOGY};
pub use stage::{Outputs, StageError, StageLogic, StageReport};
pub use supervisor::{supervise, StageCommand, SupervisorConfig, SupervisorReport};
