//! The stage loop: identical in threads and processes mode, so a run's output depends
//! only on the stage algorithms and the message order, never on timing.
//!
//! # Determinism rule
//!
//! Every message carries `(epoch, origin_t_s)`; each stream is non-decreasing in that key.
//!
//! * **Forward inputs** are merged: the loop hands the logic the held message with the
//!   smallest key `(epoch, origin_t_s, input index, seq)` once no other forward input can
//!   still deliver a smaller one — it holds a later message, it ended, or the last key it
//!   sent is already larger (streams never go back). Because of that proof the order is a
//!   function of the data alone, whatever arrives when. Watermarks
//!   ([`crate::messages::FLAG_WATERMARK`]) only advance the merge; the logic never sees
//!   them. Sparse streams must therefore send a watermark at least once per epoch.
//! * **Epoch closes** ([`Header::epoch_close`], a watermark at origin time +∞): "nothing
//!   more of epoch k follows". A source sends them with [`Outputs::close_epoch`]; every
//!   other stage forwards a close of epoch k on its outputs as soon as all its forward
//!   inputs closed k (the logic keys what it sends by the message it handles, so it can
//!   send nothing of epoch k after that). Without them a merge would hold the last
//!   message of an epoch until the next epoch's traffic shows up: one epoch of latency.
//!   [`Outputs`] holds each forward output's last message until the next send, a close
//!   or the loop's next wait, so a close usually rides on the epoch's last message
//!   ([`crate::messages::FLAG_CLOSES_EPOCH`]) instead of costing a message of its own
//!   (one per forward output and epoch).
//! * **Feedback inputs** (`feedback_delay_epochs = D`): a feedback message of epoch k is
//!   applied right before the first forward message of epoch ≥ k + D. Before handling a
//!   forward message of epoch e ≥ D the loop *blocks* until the feedback stream has
//!   reached epoch e − D, so the stage never runs more than D epochs ahead of the last
//!   correction it has (a zero correction — or a watermark — is a valid decision). Feedback
//!   epochs must strictly increase. Messages of epochs < D need no feedback.
//! * **End**: an input ends with an end-of-stream marker ([`crate::messages::FLAG_EOS`]). When every forward
//!   input ended, the logic's `on_end` runs, EOS goes out on every output, and remaining
//!   feedback is drained to its EOS (counted as `unapplied_feedback`), so the producer of
//!   the feedback never blocks on a gone consumer.
//!
//! A stage without inputs is a source: `produce` is called until it returns false.

use crate::latency::StageLatency;
use crate::messages::{mono_now_ns, Header, Message, MsgType, FLAG_CLOSES_EPOCH, FLAG_EOS, FLAG_FINAL};
use crate::spec::StageSpec;
use crate::transport::{Publisher, StopFlag, Subscriber, TransportError};
use std::cmp::Ordering;
use std::time::Duration;

/// Logic of one stage: plain Rust, no IPC.
pub trait StageLogic {
    /// One data message from input `input` (topology order), in the deterministic order.
    fn on_message(&mut self, input: usize, msg: &Message, out: &mut Outputs<'_>) -> anyhow::Result<()>;
    /// Every forward input ended; emit what is left. EOS is sent by the loop afterwards.
    fn on_end(&mut self, _out: &mut Outputs<'_>) -> anyhow::Result<()> {
        Ok(())
    }
    /// Sources only (no inputs): emit the next messages; `Ok(false)` when exhausted.
    fn produce(&mut self, _out: &mut Outputs<'_>) -> anyhow::Result<bool> {
        Ok(false)
    }
    /// Recoveries from bad input (samples skipped, updates gated out, gaps bridged) as
    /// `(name, count)`, asked once after the stage ended. The runner writes them with
    /// the loss counters to `<stage>.counters.csv` and logs each nonzero one, so a
    /// recovery is never silent.
    fn counters(&self) -> Vec<(String, u64)> {
        Vec::new()
    }
    /// Counts of what the stage saw that is no fault of the input (epochs at a
    /// standstill, ...), asked with [`StageLogic::counters`]: written to the same file
    /// but not logged, so a clean run prints no warning.
    fn tallies(&self) -> Vec<(String, u64)> {
        Vec::new()
    }
}

/// Outputs of a stage as the logic sees them.
pub struct Outputs<'a> {
    ports: Vec<Box<dyn Publisher<Message> + 'a>>,
    names: Vec<String>,
    types: Vec<MsgType>,
    /// Ports read as feedback get no epoch closes.
    feeds_feedback: Vec<bool>,
    next_seq: Vec<u64>,
    /// Epoch of the last message sent per port.
    last_epoch: Vec<Option<u64>>,
    /// Last epoch closed per port.
    closed: Vec<Option<u64>>,
    /// The last message sent on each forward port, not yet published.
    held: Vec<Option<Message>>,
    latency: StageLatency,
    record_age_on_send: bool,
    arrival_ns: u64,
    /// [`FLAG_FINAL`] while the run is being finished: set on everything sent.
    final_flag: u32,
}

impl Outputs<'_> {
    /// Publishes on output `port`; the loop assigns `header.seq`. Blocks while a
    /// consumer's queue is full. On a forward output the message is held until the
    /// next send on that port, an epoch close, or the loop's next wait, whichever comes
    /// first, so a close can ride on the epoch's last message instead of following it.
    pub fn send(&mut self, port: usize, msg: impl Into<Message>) -> anyhow::Result<()> {
        let mut m: Message = msg.into();
        let n = self.ports.len();
        if port >= n {
            anyhow::bail!("output index {port} out of range (stage has {n})");
        }
        let h = m.header_mut();
        if let Some(c) = self.closed[port].filter(|&c| self.final_flag != 0 && h.epoch <= c) {
            // What a stage sends while the run ends follows everything it passed on,
            // including the closes of epochs it had no data in (its inputs went on
            // without it, e.g. the IMU ended before the odometer): it belongs to the
            // epoch after the last one closed.
            h.epoch = c + 1;
        }
        if self.closed[port].is_some_and(|c| h.epoch <= c) && !h.is_epoch_close() {
            anyhow::bail!(
                "output '{}': message of epoch {} after epoch {} was closed",
                self.names[port],
                h.epoch,
                self.closed[port].unwrap_or_default()
            );
        }
        self.last_epoch[port] = Some(h.epoch);
        h.flags |= self.final_flag;
        h.flags &= !(FLAG_EOS | FLAG_CLOSES_EPOCH);
        self.flush_port(port)?;
        if self.feeds_feedback[port] {
            // The consumer may be blocked on exactly this message (its feedback gate).
            self.publish(port, m)?;
            self.ports[port].wake_consumers()?;
            Ok(())
        } else {
            self.held[port] = Some(m);
            Ok(())
        }
    }
    /// Closes `epoch` on every forward output: promises that nothing more of that epoch
    /// is sent. A port whose held message is of that epoch carries the close on it
    /// ([`FLAG_CLOSES_EPOCH`]); others get an [`Header::epoch_close`] of their own. A
    /// port already past the epoch needs no close.
    pub fn close_epoch(&mut self, epoch: u64) -> anyhow::Result<()> {
        for p in 0..self.ports.len() {
            let passed = self.last_epoch[p].is_some_and(|e| e > epoch);
            if self.feeds_feedback[p] || passed || self.closed[p].is_some_and(|c| c >= epoch) {
                continue;
            }
            match self.held[p].take() {
                Some(mut m) if m.header().epoch == epoch => {
                    m.header_mut().flags |= FLAG_CLOSES_EPOCH;
                    self.publish(p, m)?;
                }
                held => {
                    if let Some(m) = held {
                        self.publish(p, m)?;
                    }
                    self.publish(p, Message::marker(self.types[p], Header::epoch_close(epoch)))?;
                }
            }
            self.closed[p] = Some(epoch);
        }
        Ok(())
    }
    /// Publishes every held message: before the loop waits, and at the end.
    fn flush(&mut self) -> anyhow::Result<()> {
        for p in 0..self.ports.len() {
            self.flush_port(p)?;
        }
        Ok(())
    }
    /// Adds a metric the stage recorded itself (on a thread of its own) to its latency
    /// files, as row `<stage>,<metric>` of `summary.csv`.
    pub fn add_latency(&mut self, metric: &str, h: &hdrhistogram::Histogram<u64>) {
        self.latency.add_extra(metric, h);
    }
    /// Publishes every held message and wakes its consumers now. A stage calls it before
    /// a long computation whose results come later, so what is ready does not wait for it.
    pub fn publish_now(&mut self) -> anyhow::Result<()> {
        self.flush_and_wake()
    }
    /// Publishes every held message and wakes the consumers of everything sent: before
    /// the loop blocks, and at the end.
    fn flush_and_wake(&mut self) -> anyhow::Result<()> {
        self.flush()?;
        for p in self.ports.iter_mut() {
            p.wake_consumers()?;
        }
        Ok(())
    }
    fn flush_port(&mut self, port: usize) -> anyhow::Result<()> {
        match self.held[port].take() {
            Some(m) => self.publish(port, m),
            None => Ok(()),
        }
    }
    fn publish(&mut self, port: usize, mut m: Message) -> anyhow::Result<()> {
        let h = m.header_mut();
        h.seq = self.next_seq[port];
        self.next_seq[port] += 1;
        let ingest = h.ingest_mono_ns;
        h.sent_mono_ns = mono_now_ns();
        self.ports[port].publish(&m)?;
        if self.record_age_on_send && ingest != 0 {
            self.latency.record_age(mono_now_ns().saturating_sub(ingest));
        }
        Ok(())
    }
    /// Sources: the sample just became available (call after a replay-pacing sleep or a
    /// blocking read), so the service time excludes the wait.
    pub fn mark_arrival(&mut self) {
        self.arrival_ns = mono_now_ns();
    }
    /// Index of the output called `name`.
    pub fn port(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }
    pub fn len(&self) -> usize {
        self.ports.len()
    }
    pub fn is_empty(&self) -> bool {
        self.ports.is_empty()
    }
}

/// One input as the loop holds it.
pub struct Input<'a> {
    pub name: String,
    pub sub: Box<dyn Subscriber<Message> + 'a>,
    /// `Some(D)` for a feedback input.
    pub feedback_delay_epochs: Option<u64>,
    /// Its messages count in the age and hop histograms (spec `latency`).
    pub latency: bool,
}

/// Counters of one finished stage.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StageReport {
    pub stage: String,
    /// Data messages handed to the logic, per input.
    pub handled: Vec<u64>,
    /// Messages missing at the receiver (sequence gaps), per input.
    pub gaps: Vec<u64>,
    /// Times a producer's sequence numbering restarted (a restarted stage), per input.
    pub resets: Vec<u64>,
    /// Deliveries that did not reach a declared consumer, per output.
    pub lost: Vec<u64>,
    /// Messages published per output (EOS included).
    pub sent: Vec<u64>,
    /// Feedback messages that arrived after the last forward epoch.
    pub unapplied_feedback: u64,
}

impl StageReport {
    pub fn total_loss(&self) -> u64 {
        self.gaps.iter().sum::<u64>() + self.lost.iter().sum::<u64>() + self.resets.iter().sum::<u64>()
    }
    /// The transport counters as `(name, count)`: `dropped` (= [`Self::total_loss`]),
    /// `gaps`, `resets`, `lost`, `unapplied_feedback`.
    pub fn loss_counters(&self) -> Vec<(String, u64)> {
        let sum = |v: &[u64]| v.iter().sum::<u64>();
        vec![
            ("dropped".into(), self.total_loss()),
            ("gaps".into(), sum(&self.gaps)),
            ("resets".into(), sum(&self.resets)),
            ("lost".into(), sum(&self.lost)),
            ("unapplied_feedback".into(), self.unapplied_feedback),
        ]
    }
}

#[derive(Debug, thiserror::Error)]
pub enum StageError {
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error("stage '{stage}': {source:#}")]
    Logic { stage: String, source: anyhow::Error },
    #[error("stage '{stage}': input '{input}': {message}")]
    Contract {
        stage: String,
        input: String,
        message: String,
    },
}

impl StageError {
    pub fn is_shutdown(&self) -> bool {
        matches!(self, StageError::Transport(TransportError::Shutdown))
            || matches!(self, StageError::Logic { source, .. } if matches!(source.downcast_ref::<TransportError>(), Some(TransportError::Shutdown)))
    }
}

/// Loop settings.
#[derive(Debug, Clone)]
pub struct LoopConfig {
    /// Wake-up period while waiting (for stop checks and re-announcing readiness).
    pub idle_tick: Duration,
    pub stop: StopFlag,
}
impl Default for LoopConfig {
    fn default() -> Self {
        LoopConfig {
            idle_tick: Duration::from_millis(100),
            stop: StopFlag::new(),
        }
    }
}

struct InState<'a> {
    input: Input<'a>,
    head: Option<Message>,
    ended: bool,
    next_seq: u64,
    gaps: u64,
    resets: u64,
    handled: u64,
    /// Last (epoch, origin_t_s) seen, for the ordering contract.
    last_key: Option<(u64, f64)>,
    /// Last epoch the producer closed.
    closed_epoch: Option<u64>,
}

fn key_cmp(a: &Message, ia: usize, b: &Message, ib: usize) -> Ordering {
    let (ha, hb) = (a.header(), b.header());
    ha.epoch
        .cmp(&hb.epoch)
        .then(ha.origin_t_s.total_cmp(&hb.origin_t_s))
        .then(ia.cmp(&ib))
        .then(ha.seq.cmp(&hb.seq))
}

struct Loop<'a, 'l> {
    stage: String,
    ins: Vec<InState<'a>>,
    cfg: &'l LoopConfig,
}

impl<'a> Loop<'a, '_> {
    fn contract(&self, i: usize, message: String) -> StageError {
        StageError::Contract {
            stage: self.stage.clone(),
            input: self.ins[i].input.name.clone(),
            message,
        }
    }

    /// Takes the next message of input `i` into its head slot, or its EOS; when none is
    /// queued, flushes and wakes `out`'s consumers, then waits (sleeping). Wake-ups wait
    /// for this point so that at `--speed max` a stage wakes each consumer once per burst
    /// of messages rather than once per message.
    fn fetch(&mut self, i: usize, out: &mut Outputs<'_>) -> Result<(), StageError> {
        if let Some(m) = self.ins[i].input.sub.try_recv()? {
            return self.accept(i, m);
        }
        out.flush_and_wake().map_err(|e| StageError::Logic {
            stage: self.stage.clone(),
            source: e,
        })?;
        loop {
            if self.cfg.stop.is_stopped() {
                return Err(TransportError::Shutdown.into());
            }
            let tick = self.cfg.idle_tick;
            match self.ins[i].input.sub.recv_timeout(tick)? {
                Some(m) => return self.accept(i, m),
                None => {
                    for s in self.ins.iter_mut() {
                        s.input.sub.on_idle();
                    }
                }
            }
        }
    }

    fn accept(&mut self, i: usize, m: Message) -> Result<(), StageError> {
        let h = *m.header();
        let st = &mut self.ins[i];
        if h.seq > st.next_seq {
            st.gaps += h.seq - st.next_seq;
        } else if h.seq < st.next_seq {
            // the producer was restarted (its numbering starts again): an unknown loss
            st.resets += 1;
            st.last_key = None;
            st.closed_epoch = None;
        }
        st.next_seq = h.seq + 1;
        if h.is_eos() {
            st.ended = true;
            return Ok(());
        }
        let key = (h.epoch, h.origin_t_s);
        if let Some(last) = st.last_key {
            let feedback = st.input.feedback_delay_epochs.is_some();
            if feedback && key.0 <= last.0 {
                return Err(self.contract(
                    i,
                    format!(
                        "feedback epoch {} after {} (must strictly increase)",
                        key.0, last.0
                    ),
                ));
            }
            if key.0 < last.0 || (key.0 == last.0 && key.1.total_cmp(&last.1) == Ordering::Less) {
                return Err(self.contract(
                    i,
                    format!(
                        "message (epoch {}, t {}) after (epoch {}, t {}): stream must not go back",
                        key.0, key.1, last.0, last.1
                    ),
                ));
            }
        }
        st.last_key = Some(key);
        let forward_watermark = h.is_watermark() && st.input.feedback_delay_epochs.is_none();
        if h.closes_epoch() {
            // nothing more of this epoch follows on this input
            st.last_key = Some((h.epoch, f64::INFINITY));
            // A data message closes its epoch once handled (see `run_stage`): this
            // stage may still send in that epoch while handling it.
            if forward_watermark {
                st.closed_epoch = Some(h.epoch);
            }
        }
        // A forward watermark's whole news is its key, now in `last_key`.
        if !forward_watermark {
            st.head = Some(m);
        }
        Ok(())
    }

    /// A forward input that may still deliver something that sorts before `cand` (the
    /// input holding the smallest message), so it must be waited for: the one furthest
    /// behind, because it also holds back the epoch close this stage forwards.
    fn undecided_input(&self, cand: Option<usize>) -> Option<usize> {
        let cand = cand.and_then(|b| Some((b, *self.ins[b].head.as_ref()?.header())));
        let undecided = |(i, s): &(usize, &InState<'_>)| {
            if s.input.feedback_delay_epochs.is_some() || s.ended || s.head.is_some() {
                return false;
            }
            let (Some((b, h)), Some(last)) = (cand, s.last_key) else {
                return true;
            };
            // i's next key is >= `last`; ties go by input index.
            let order = h.epoch.cmp(&last.0).then(h.origin_t_s.total_cmp(&last.1));
            !(order == Ordering::Less || (order == Ordering::Equal && b < *i))
        };
        let behind = |a: &(usize, &InState<'_>), b: &(usize, &InState<'_>)| {
            match (a.1.last_key, b.1.last_key) {
                (None, None) => Ordering::Equal,
                (None, Some(_)) => Ordering::Less,
                (Some(_), None) => Ordering::Greater,
                (Some(x), Some(y)) => x.0.cmp(&y.0).then(x.1.total_cmp(&y.1)),
            }
            .then(a.0.cmp(&b.0))
        };
        self.ins
            .iter()
            .enumerate()
            .filter(undecided)
            .min_by(behind)
            .map(|(i, _)| i)
    }

    /// The epoch every forward input closed (none while one has not, or all ended).
    fn closed_epoch(&self) -> Option<u64> {
        let mut open = self
            .ins
            .iter()
            .filter(|s| s.input.feedback_delay_epochs.is_none() && !s.ended)
            .peekable();
        open.peek()?;
        open.map(|s| s.closed_epoch).min().flatten()
    }

    fn forward_min(&self) -> Option<usize> {
        let mut best: Option<usize> = None;
        for (i, s) in self.ins.iter().enumerate() {
            if s.input.feedback_delay_epochs.is_some() {
                continue;
            }
            if let Some(m) = &s.head {
                best = match best {
                    Some(b)
                        if key_cmp(self.ins[b].head.as_ref().unwrap_or(m), b, m, i) != Ordering::Greater =>
                    {
                        Some(b)
                    }
                    _ => Some(i),
                };
            }
        }
        best
    }
}

/// Runs one stage to completion. `inputs` and `outputs` are in topology order.
pub fn run_stage<'a>(
    spec: &StageSpec,
    logic: &mut dyn StageLogic,
    inputs: Vec<Box<dyn Subscriber<Message> + 'a>>,
    outputs: Vec<Box<dyn Publisher<Message> + 'a>>,
    latency: &mut StageLatency,
    cfg: &LoopConfig,
) -> Result<StageReport, StageError> {
    let spec_name = spec.name.as_str();
    if inputs.len() != spec.inputs.len() || outputs.len() != spec.outputs.len() {
        return Err(StageError::Contract {
            stage: spec.name.clone(),
            input: String::new(),
            message: format!(
                "{} inputs / {} outputs given, topology declares {} / {}",
                inputs.len(),
                outputs.len(),
                spec.inputs.len(),
                spec.outputs.len()
            ),
        });
    }
    let output_names: Vec<String> = spec.outputs.iter().map(|o| o.name.clone()).collect();
    let inputs: Vec<Input<'a>> = inputs
        .into_iter()
        .zip(&spec.inputs)
        .map(|(sub, i)| Input {
            name: format!("{}.{}", i.from_stage, i.from_output),
            sub,
            feedback_delay_epochs: i.feedback_delay_epochs,
            latency: i.latency,
        })
        .collect();
    let n_out = outputs.len();
    let is_source = inputs.is_empty();
    let mut lp = Loop {
        stage: spec_name.to_string(),
        ins: inputs
            .into_iter()
            .map(|input| InState {
                input,
                head: None,
                ended: false,
                next_seq: 0,
                gaps: 0,
                resets: 0,
                handled: 0,
                last_key: None,
                closed_epoch: None,
            })
            .collect(),
        cfg,
    };
    let mut out = Outputs {
        ports: outputs,
        names: output_names,
        types: spec.outputs.iter().map(|o| o.ty).collect(),
        feeds_feedback: spec.outputs.iter().map(|o| o.feeds_feedback).collect(),
        next_seq: vec![0; n_out],
        last_epoch: vec![None; n_out],
        closed: vec![None; n_out],
        held: (0..n_out).map(|_| None).collect(),
        latency: std::mem::replace(latency, StageLatency::new(spec_name)),
        record_age_on_send: is_source,
        arrival_ns: 0,
        final_flag: 0,
    };
    let logic_err = |e: anyhow::Error| StageError::Logic {
        stage: spec_name.to_string(),
        source: e,
    };
    let mut unapplied = 0;
    if is_source {
        loop {
            if cfg.stop.is_stopped() {
                return Err(TransportError::Shutdown.into());
            }
            out.arrival_ns = mono_now_ns();
            let more = logic.produce(&mut out).map_err(logic_err)?;
            out.flush_and_wake().map_err(logic_err)?;
            let t0 = out.arrival_ns;
            out.latency.record_service(mono_now_ns().saturating_sub(t0));
            if !more {
                break;
            }
        }
    } else {
        loop {
            if let Some(c) = lp.closed_epoch() {
                out.close_epoch(c).map_err(logic_err)?;
            }
            let cand = lp.forward_min();
            if let Some(i) = lp.undecided_input(cand) {
                lp.fetch(i, &mut out)?;
                continue;
            }
            let Some(b) = cand else { break };
            let epoch = lp.ins[b].head.as_ref().map(|m| m.header().epoch).unwrap_or(0);
            gate_feedback(&mut lp, epoch, logic, &mut out).map_err(|e| match e {
                GateError::Stage(s) => s,
                GateError::Logic(e) => logic_err(e),
            })?;
            let Some(m) = lp.ins[b].head.take() else { break };
            deliver(&mut lp, b, &m, logic, &mut out).map_err(logic_err)?;
            if m.header().closes_epoch() {
                lp.ins[b].closed_epoch = Some(epoch);
            }
        }
        out.final_flag = FLAG_FINAL;
        logic.on_end(&mut out).map_err(logic_err)?;
        out.flush_and_wake().map_err(logic_err)?;
    }
    for p in 0..n_out {
        let mut eos = Message::marker(spec.outputs[p].ty, Default::default());
        eos.header_mut().seq = out.next_seq[p];
        eos.header_mut().flags = FLAG_EOS;
        out.next_seq[p] += 1;
        out.ports[p].publish(&eos)?;
        out.ports[p].wake_consumers()?;
    }
    // Drain feedback to its EOS so its producer never blocks on a gone consumer.
    for i in 0..lp.ins.len() {
        if lp.ins[i].input.feedback_delay_epochs.is_some() {
            loop {
                if lp.ins[i].head.take().is_some_and(|m| !m.header().is_watermark()) {
                    unapplied += 1;
                }
                if lp.ins[i].ended {
                    break;
                }
                lp.fetch(i, &mut out)?;
            }
        }
    }
    let lost = out.ports.iter().map(|p| p.lost()).collect();
    *latency = std::mem::replace(&mut out.latency, StageLatency::new(spec_name));
    Ok(StageReport {
        stage: spec_name.to_string(),
        handled: lp.ins.iter().map(|s| s.handled).collect(),
        gaps: lp.ins.iter().map(|s| s.gaps).collect(),
        resets: lp.ins.iter().map(|s| s.resets).collect(),
        lost,
        sent: out.next_seq.clone(),
        unapplied_feedback: unapplied,
    })
}

enum GateError {
    Stage(StageError),
    Logic(anyhow::Error),
}
impl From<StageError> for GateError {
    fn from(e: StageError) -> Self {
        GateError::Stage(e)
    }
}

/// Applies every feedback message due at or before `epoch`, blocking until each
/// feedback stream reached `epoch − D`.
fn gate_feedback(
    lp: &mut Loop<'_, '_>,
    epoch: u64,
    logic: &mut dyn StageLogic,
    out: &mut Outputs<'_>,
) -> Result<(), GateError> {
    for j in 0..lp.ins.len() {
        let Some(d) = lp.ins[j].input.feedback_delay_epochs else {
            continue;
        };
        loop {
            while let Some(h) = lp.ins[j].head.as_ref().map(|m| *m.header()) {
                if h.epoch + d > epoch {
                    break;
                }
                let m = lp.ins[j]
                    .head
                    .take()
                    .unwrap_or_else(|| Message::marker(crate::messages::MsgType::Watermark, h));
                if !h.is_watermark() {
                    deliver(lp, j, &m, logic, out).map_err(GateError::Logic)?;
                }
            }
            let reached = lp.ins[j].last_key.map(|k| k.0 + d >= epoch).unwrap_or(false);
            if epoch < d || reached || lp.ins[j].ended || lp.ins[j].head.is_some() {
                break;
            }
            lp.fetch(j, out)?;
        }
    }
    Ok(())
}

fn deliver(
    lp: &mut Loop<'_, '_>,
    i: usize,
    m: &Message,
    logic: &mut dyn StageLogic,
    out: &mut Outputs<'_>,
) -> anyhow::Result<()> {
    let t0 = mono_now_ns();
    let is_final = m.header().flags & FLAG_FINAL != 0;
    let sent = m.header().sent_mono_ns;
    // Feedback waits D epochs by design and a recording tap waits in the merge (both
    // excluded from age and hop alike); the end-of-run flush is no hop.
    let timed = lp.ins[i].input.latency && lp.ins[i].input.feedback_delay_epochs.is_none();
    if sent != 0 && !is_final && timed {
        out.latency.record_hop(t0.saturating_sub(sent));
    }
    out.final_flag = if is_final { FLAG_FINAL } else { 0 };
    logic.on_message(i, m, out)?;
    out.final_flag = 0;
    let t1 = mono_now_ns();
    out.latency.record_service(t1.saturating_sub(t0));
    let ingest = m.header().ingest_mono_ns;
    if ingest != 0 && timed {
        if is_final {
            out.latency.record_final_age(t1.saturating_sub(ingest));
        } else {
            out.latency.record_age(t1.saturating_sub(ingest));
        }
    }
    lp.ins[i].handled += 1;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::{CorrectionWire, Watermark, FLAG_WATERMARK};
    use crate::spec::Topology;
    use crate::transport::chan::{ChanPublisher, ChanSubscriber};
    use crossbeam_channel::{bounded, Sender};

    const TOPO: &str = r#"
[[stage]]
name = "a"
outputs = [{ name = "x", type = "watermark" }, { name = "fb", type = "correction" }]
[[stage]]
name = "m"
inputs = [{ from = "a.x" }, { from = "b.y" }, { from = "a.fb", feedback_delay_epochs = 2 }]
[[stage]]
name = "b"
outputs = [{ name = "y", type = "watermark" }]
"#;

    #[derive(Default)]
    struct Rec(Vec<(usize, u64, u64)>);
    impl StageLogic for Rec {
        fn on_message(&mut self, input: usize, msg: &Message, _: &mut Outputs<'_>) -> anyhow::Result<()> {
            self.0
                .push((input, msg.header().epoch, msg.header().origin_t_s as u64));
            Ok(())
        }
    }

    fn wm(seq: u64, epoch: u64, t: f64, flags: u32) -> Message {
        let mut h = Header::new(epoch, t, 0);
        h.seq = seq;
        h.flags = flags;
        Watermark { header: h }.into()
    }
    fn fb(seq: u64, epoch: u64, flags: u32) -> Message {
        let mut h = Header::new(epoch, 0.0, 0);
        h.seq = seq;
        h.flags = flags;
        CorrectionWire {
            header: h,
            ..Default::default()
        }
        .into()
    }
    fn feed(tx: &Sender<Message>, msgs: Vec<Message>) {
        for m in msgs {
            tx.send(m).unwrap();
        }
    }

    /// The stage's inputs `in0`, `in1`, … over in-process channels.
    fn subscribers(
        rxs: impl IntoIterator<Item = crossbeam_channel::Receiver<Message>>,
        stop: &StopFlag,
    ) -> Vec<Box<dyn Subscriber<Message>>> {
        rxs.into_iter()
            .enumerate()
            .map(|(i, rx)| {
                Box::new(ChanSubscriber::new(format!("in{i}"), rx, stop.clone()))
                    as Box<dyn Subscriber<Message>>
            })
            .collect()
    }

    type RunResult = (Vec<(usize, u64, u64)>, Result<StageReport, StageError>);

    /// Runs stage `m`; the feedback arrives from another thread after `fb_delay`.
    fn run_m(x: Vec<Message>, y: Vec<Message>, f: Vec<Message>, fb_delay: Duration) -> RunResult {
        let topo = Topology::parse(TOPO, "t.toml").unwrap();
        let spec = topo.stage("m").unwrap().clone();
        let stop = StopFlag::new();
        let (txs, rxs): (Vec<_>, Vec<_>) = (0..3).map(|_| bounded::<Message>(64)).unzip();
        feed(&txs[0], x);
        feed(&txs[1], y);
        let ftx = txs[2].clone();
        let h = std::thread::spawn(move || {
            std::thread::sleep(fb_delay);
            feed(&ftx, f);
        });
        let subs = subscribers(rxs, &stop);
        let mut rec = Rec::default();
        let mut lat = StageLatency::new("m");
        let cfg = LoopConfig {
            idle_tick: Duration::from_millis(10),
            stop,
        };
        let r = run_stage(&spec, &mut rec, subs, vec![], &mut lat, &cfg);
        h.join().unwrap();
        (rec.0, r)
    }

    #[test]
    fn merge_order_is_epoch_time_input_and_feedback_k_applies_before_k_plus_d() {
        let x = vec![
            wm(0, 0, 0.0, 0),
            wm(1, 1, 1.0, 0),
            wm(2, 3, 3.0, 0),
            wm(3, 0, 0.0, FLAG_EOS),
        ];
        // input 1: a watermark at epoch 0 (never delivered), data at 1 (t earlier), 2, EOS
        let y = vec![
            wm(0, 0, 0.0, FLAG_WATERMARK),
            wm(1, 1, 0.5, 0),
            wm(2, 2, 2.0, 0),
            wm(3, 0, 0.0, FLAG_EOS),
        ];
        let f = vec![
            fb(0, 0, 0),
            fb(1, 1, 0),
            fb(2, 2, FLAG_WATERMARK),
            fb(3, 3, 0),
            fb(4, 0, FLAG_EOS),
        ];
        let (order, r) = run_m(x, y, f, Duration::from_millis(60));
        let rep = r.unwrap();
        assert_eq!(
            order,
            vec![
                (0, 0, 0),
                (1, 1, 0),
                (0, 1, 1),
                (2, 0, 0),
                (1, 2, 2),
                (2, 1, 0),
                (0, 3, 3)
            ],
            "fwd epochs 0,1 need no feedback; fb0 before epoch 2, fb1 before epoch 3"
        );
        assert_eq!(rep.handled, vec![3, 2, 2]);
        assert_eq!(
            rep.unapplied_feedback, 1,
            "fb epoch 3 would apply at 5 > last epoch"
        );
        assert_eq!(rep.total_loss(), 0);
    }

    const CLOSE_TOPO: &str = r#"
[[stage]]
name = "a"
outputs = [{ name = "x", type = "watermark" }]
[[stage]]
name = "b"
outputs = [{ name = "y", type = "watermark" }]
[[stage]]
name = "m"
inputs = [{ from = "a.x" }, { from = "b.y" }]
outputs = [{ name = "z", type = "watermark" }]
[[stage]]
name = "c"
inputs = [{ from = "m.z" }]
"#;

    /// Forwards every message it handles on output 0.
    struct Relay;
    impl StageLogic for Relay {
        fn on_message(&mut self, _: usize, msg: &Message, out: &mut Outputs<'_>) -> anyhow::Result<()> {
            out.send(0, msg.clone())
        }
    }

    fn close(seq: u64, epoch: u64) -> Message {
        let mut h = Header::epoch_close(epoch);
        h.seq = seq;
        Watermark { header: h }.into()
    }

    /// Runs the relay `m` of CLOSE_TOPO: `epoch0` is fed on inputs x and y, `epoch1` only
    /// once m sent something that closes epoch 0, so m must not need epoch 1 to get there.
    /// Returns the headers m sent and its report.
    fn relay_closing_epoch_0(
        epoch0: [Vec<Message>; 2],
        epoch1: [Vec<Message>; 2],
    ) -> (Vec<Header>, StageReport) {
        let topo = Topology::parse(CLOSE_TOPO, "t.toml").unwrap();
        let spec = topo.stage("m").unwrap().clone();
        let stop = StopFlag::new();
        let (tx_x, rx_x) = bounded::<Message>(16);
        let (tx_y, rx_y) = bounded::<Message>(16);
        let (tx_z, rx_z) = bounded::<Message>(16);
        let [x0, y0] = epoch0;
        feed(&tx_x, x0);
        feed(&tx_y, y0);
        let watcher = std::thread::spawn(move || {
            let mut seen = Vec::new();
            let mut later = Some(epoch1);
            while let Ok(m) = rx_z.recv_timeout(Duration::from_secs(10)) {
                let h = *m.header();
                seen.push(h);
                if h.closes_epoch() {
                    if let Some([x1, y1]) = later.take() {
                        feed(&tx_x, x1);
                        feed(&tx_y, y1);
                    }
                }
                if h.is_eos() {
                    break;
                }
            }
            seen
        });
        let subs: Vec<Box<dyn Subscriber<Message>>> = vec![
            Box::new(ChanSubscriber::new("x".into(), rx_x, stop.clone())),
            Box::new(ChanSubscriber::new("y".into(), rx_y, stop.clone())),
        ];
        let pubs: Vec<Box<dyn Publisher<Message>>> = vec![Box::new(
            crate::transport::chan::ChanPublisher::new("z".into(), vec![tx_z], stop.clone()),
        )];
        let mut lat = StageLatency::new("m");
        let cfg = LoopConfig {
            idle_tick: Duration::from_millis(10),
            stop,
        };
        let rep = run_stage(&spec, &mut Relay, subs, pubs, &mut lat, &cfg).unwrap();
        (watcher.join().unwrap(), rep)
    }

    #[test]
    fn epoch_closes_release_the_merge_and_ride_on_the_last_message_of_the_epoch() {
        // Closes as messages of their own after each input's data, or riding on it: either
        // way epoch 0 and its close go out before epoch 1 exists (the watcher feeds epoch 1
        // only once it saw the close), and the close rides on epoch 0's last message (with
        // closes of their own, both were queued when the loop looked for the next input, so
        // it had not waited and that message was still held). No close message of its own.
        let own_closes = [
            vec![wm(0, 0, 0.2, 0), close(1, 0)],
            vec![wm(0, 0, 0.5, 0), close(1, 0)],
        ];
        let riding = [
            vec![wm(0, 0, 0.2, FLAG_CLOSES_EPOCH)],
            vec![wm(0, 0, 0.5, FLAG_CLOSES_EPOCH)],
        ];
        for (what, epoch0, next_seq) in [("own closes", own_closes, 2), ("riding closes", riding, 1)] {
            let (sent, rep) = relay_closing_epoch_0(
                epoch0,
                [
                    vec![wm(next_seq, 1, 1.0, 0), wm(next_seq + 1, 0, 0.0, FLAG_EOS)],
                    vec![wm(next_seq, 0, 0.0, FLAG_EOS)],
                ],
            );
            let seen: Vec<_> = sent.iter().map(|h| (h.epoch, h.origin_t_s, h.flags)).collect();
            assert_eq!(
                seen,
                vec![
                    (0, 0.2, 0),
                    (0, 0.5, FLAG_CLOSES_EPOCH),
                    (1, 1.0, 0),
                    (0, 0.0, FLAG_EOS)
                ],
                "{what}"
            );
            assert_eq!(rep.handled, vec![2, 1], "{what}");
            assert_eq!(rep.sent, vec![4], "{what}");
        }
    }

    #[test]
    fn a_stage_sending_into_an_epoch_it_closed_is_an_error() {
        let topo = Topology::parse(CLOSE_TOPO, "t.toml").unwrap();
        let spec = topo.stage("a").unwrap().clone();
        let stop = StopFlag::new();
        let (tx, _rx) = bounded::<Message>(16);
        struct Late;
        impl StageLogic for Late {
            fn on_message(&mut self, _: usize, _: &Message, _: &mut Outputs<'_>) -> anyhow::Result<()> {
                Ok(())
            }
            fn produce(&mut self, out: &mut Outputs<'_>) -> anyhow::Result<bool> {
                out.send(0, wm(0, 3, 1.0, 0))?;
                out.close_epoch(3)?;
                out.send(0, wm(0, 3, 2.0, 0))?;
                Ok(false)
            }
        }
        let pubs: Vec<Box<dyn Publisher<Message>>> = vec![Box::new(
            crate::transport::chan::ChanPublisher::new("x".into(), vec![tx], stop.clone()),
        )];
        let mut lat = StageLatency::new("a");
        let cfg = LoopConfig {
            idle_tick: Duration::from_millis(10),
            stop,
        };
        let e = run_stage(&spec, &mut Late, vec![], pubs, &mut lat, &cfg).unwrap_err();
        assert_eq!(
            e.to_string(),
            "stage 'a': output 'x': message of epoch 3 after epoch 3 was closed"
        );
    }

    #[test]
    fn what_a_stage_sends_at_the_end_follows_the_last_closed_epoch() {
        // A stage whose last data was in epoch 3 while its inputs went on to close epoch
        // 7 (the IMU ended before the odometer) flushes its end-of-run output after them.
        let topo = Topology::parse(CLOSE_TOPO, "t.toml").unwrap();
        let spec = topo.stage("a").unwrap().clone();
        let stop = StopFlag::new();
        let (tx, rx) = bounded::<Message>(16);
        struct Tail;
        impl StageLogic for Tail {
            fn on_message(&mut self, _: usize, _: &Message, _: &mut Outputs<'_>) -> anyhow::Result<()> {
                Ok(())
            }
            fn produce(&mut self, out: &mut Outputs<'_>) -> anyhow::Result<bool> {
                out.send(0, wm(0, 3, 1.0, 0))?;
                out.close_epoch(7)?;
                out.final_flag = FLAG_FINAL;
                out.send(0, wm(0, 3, 2.0, 0))?;
                Ok(false)
            }
        }
        let pubs: Vec<Box<dyn Publisher<Message>>> = vec![Box::new(
            crate::transport::chan::ChanPublisher::new("x".into(), vec![tx], stop.clone()),
        )];
        let mut lat = StageLatency::new("a");
        let cfg = LoopConfig {
            idle_tick: Duration::from_millis(10),
            stop,
        };
        run_stage(&spec, &mut Tail, vec![], pubs, &mut lat, &cfg).unwrap();
        let got: Vec<(u64, f64)> = rx
            .try_iter()
            .filter(|m| m.header().flags & FLAG_EOS == 0 && !m.header().is_epoch_close())
            .map(|m| (m.header().epoch, m.header().origin_t_s))
            .collect();
        assert_eq!(got, vec![(3, 1.0), (8, 2.0)]);
    }

    #[test]
    fn stream_going_back_is_a_contract_error_naming_stage_and_input() {
        let x = vec![wm(0, 2, 2.0, 0), wm(1, 1, 1.0, 0)];
        let y = vec![wm(0, 9, 9.0, 0)];
        let (_, r) = run_m(x, y, vec![fb(0, 0, 0), fb(1, 1, 0)], Duration::ZERO);
        let e = r.unwrap_err().to_string();
        assert_eq!(
            e,
            "stage 'm': input 'a.x': message (epoch 1, t 1) after (epoch 2, t 2): stream must not go back"
        );
    }

    /// Sends four messages of epoch 0 at once.
    struct Burst;
    impl StageLogic for Burst {
        fn on_message(&mut self, _: usize, _: &Message, _: &mut Outputs<'_>) -> anyhow::Result<()> {
            Ok(())
        }
        fn produce(&mut self, out: &mut Outputs<'_>) -> anyhow::Result<bool> {
            for t in 0..4 {
                out.send(
                    0,
                    Watermark {
                        header: Header::new(0, t as f64, 0),
                    },
                )?;
            }
            Ok(false)
        }
    }
    /// Takes `busy` over each message.
    struct Slow {
        busy: Duration,
    }
    impl StageLogic for Slow {
        fn on_message(&mut self, _: usize, _: &Message, _: &mut Outputs<'_>) -> anyhow::Result<()> {
            std::thread::sleep(self.busy);
            Ok(())
        }
    }

    #[test]
    fn the_hop_runs_from_the_upstream_publish_to_the_start_of_handling() {
        let topo = Topology::parse(TOPO, "t.toml").unwrap();
        let stop = StopFlag::new();
        let cfg = LoopConfig {
            idle_tick: Duration::from_millis(10),
            stop: stop.clone(),
        };
        // Stage a publishes a burst; the loop stamps each message as it publishes it.
        let (tx, rx) = bounded::<Message>(64);
        let (fb_tx, _fb_rx) = bounded::<Message>(64);
        let pubs: Vec<Box<dyn Publisher<Message>>> = vec![
            Box::new(ChanPublisher::new("x".into(), vec![tx], stop.clone())),
            Box::new(ChanPublisher::new("fb".into(), vec![fb_tx], stop.clone())),
        ];
        let before = mono_now_ns();
        let mut lat_a = StageLatency::new("a");
        run_stage(
            topo.stage("a").unwrap(),
            &mut Burst,
            vec![],
            pubs,
            &mut lat_a,
            &cfg,
        )
        .unwrap();
        let after = mono_now_ns();
        let sent: Vec<Message> = rx.try_iter().collect();
        let data: Vec<&Message> = sent
            .iter()
            .filter(|m| !m.header().is_watermark() && !m.header().is_eos())
            .collect();
        assert_eq!(data.len(), 4);
        for m in sent.iter().filter(|m| !m.header().is_eos()) {
            let t = m.header().sent_mono_ns;
            assert!(before <= t && t <= after, "stamp {t} outside [{before}, {after}]");
        }
        assert_eq!(lat_a.hop_ns.len(), 0, "a source has no upstream");
        // Stage m takes 3 ms per message, so the k-th of the burst waits for the k before it.
        let (x_tx, x_rx) = bounded::<Message>(64);
        feed(&x_tx, sent.clone());
        let ended = |eos: Message| {
            let (t, r) = bounded::<Message>(1);
            t.send(eos).unwrap();
            r
        };
        let (y_rx, f_rx) = (ended(wm(0, 0, 0.0, FLAG_EOS)), ended(fb(0, 0, FLAG_EOS)));
        let subs = subscribers([x_rx, y_rx, f_rx], &stop);
        let busy = Duration::from_millis(3);
        let mut lat_m = StageLatency::new("m");
        let rep = run_stage(
            topo.stage("m").unwrap(),
            &mut Slow { busy },
            subs,
            vec![],
            &mut lat_m,
            &cfg,
        )
        .unwrap();
        assert_eq!(rep.handled[0], data.len() as u64);
        // One hop per data message: no end-of-stream or epoch-close marker counts.
        assert_eq!(lat_m.hop_ns.len(), data.len() as u64);
        let waited_ns = busy.as_nanos() as u64 * (data.len() as u64 - 1);
        assert!(
            lat_m.hop_ns.max() >= waited_ns,
            "last hop {} ns < {waited_ns} ns spent on the messages before it",
            lat_m.hop_ns.max()
        );
        // The same messages on an input marked `latency = false`: handled and timed as
        // service, but no hop.
        let tap = Topology::parse(
            &TOPO.replace(r#"{ from = "a.x" }"#, r#"{ from = "a.x", latency = false }"#),
            "t.toml",
        )
        .unwrap();
        let n_data = data.len() as u64;
        let (x_tx, x_rx) = bounded::<Message>(64);
        feed(&x_tx, sent);
        let (y_rx, f_rx) = (ended(wm(0, 0, 0.0, FLAG_EOS)), ended(fb(0, 0, FLAG_EOS)));
        let subs = subscribers([x_rx, y_rx, f_rx], &stop);
        let mut lat_tap = StageLatency::new("m");
        let rep = run_stage(
            tap.stage("m").unwrap(),
            &mut Slow { busy: Duration::ZERO },
            subs,
            vec![],
            &mut lat_tap,
            &cfg,
        )
        .unwrap();
        assert_eq!(rep.handled[0], n_data);
        assert_eq!(lat_tap.hop_ns.len(), 0, "a tap's merge wait is no hop");
        assert!(lat_tap.service_ns.len() >= n_data);
    }

    #[test]
    fn sequence_gaps_and_producer_restarts_are_counted() {
        let x = vec![
            wm(0, 0, 0.0, 0),
            wm(3, 1, 1.0, 0),
            wm(0, 2, 2.0, 0),
            wm(1, 0, 0.0, FLAG_EOS),
        ];
        let y = vec![wm(0, 0, 0.0, FLAG_EOS)];
        let f = vec![fb(0, 0, FLAG_EOS)];
        let (order, r) = run_m(x, y, f, Duration::ZERO);
        let rep = r.unwrap();
        assert_eq!(order.len(), 3);
        assert_eq!(rep.gaps, vec![2, 0, 0]);
        assert_eq!(rep.resets, vec![1, 0, 0]);
        assert_eq!(rep.total_loss(), 3);
    }
}
