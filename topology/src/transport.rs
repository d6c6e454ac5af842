//! Publisher / subscriber back-ends.
//!
//! * [`ipc`]: iceoryx2 zero-copy shared memory between processes. Each output is one
//!   pub/sub service (lossless: `enable_safe_overflow(false)` + `RetryUntilDelivered`, so
//!   a slow consumer blocks the producer) plus a paired event service the producer
//!   notifies (consumers sleep on it, no busy polling) once for everything it sent before
//!   it blocks on its own input, and at least every half of the smallest consumer queue
//!   ([`Publisher::wake_consumers`]), plus a `ready`
//!   event service for the start-up handshake (no sample is sent before every declared
//!   consumer is connected).
//! * [`chan`]: crossbeam bounded channels between threads of one process.
//!
//! Both lose nothing by design; any loss that still happens is counted
//! ([`Publisher::lost`] and the receiver's sequence-gap count in the stage loop).

use crate::messages::Message;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    #[error("termination requested")]
    Shutdown,
    #[error("{0}: producer disconnected without end-of-stream")]
    Disconnected(String),
    #[error("{0}: consumer disconnected")]
    ConsumerGone(String),
    #[error("{what}: {detail}")]
    Ipc { what: String, detail: String },
    #[error("{0}: start-up handshake timed out")]
    HandshakeTimeout(String),
    #[error("{0}: wrong message type {1:?}")]
    WrongType(String, crate::messages::MsgType),
}

pub(crate) fn ipc_err(what: &str, e: impl std::fmt::Debug) -> TransportError {
    TransportError::Ipc {
        what: what.to_string(),
        detail: format!("{e:?}"),
    }
}

/// Sending side of one output.
pub trait Publisher<T> {
    /// Publishes `msg` to every consumer; blocks while a consumer's queue is full.
    fn publish(&mut self, msg: &T) -> Result<(), TransportError>;
    /// Deliveries that did not reach a declared consumer so far.
    fn lost(&self) -> u64;
    /// Wakes consumers for what was published since the last wake-up. The stage loop calls
    /// it before it blocks and at the end; a back-end that defers wake-ups must still wake
    /// its consumers before one of their queues can fill.
    fn wake_consumers(&mut self) -> Result<(), TransportError> {
        Ok(())
    }
}

/// Receiving side of one input.
pub trait Subscriber<T> {
    /// The next message, waiting (without spinning) at most `timeout`.
    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<T>, TransportError>;
    /// The next message if one is queued, without waiting.
    fn try_recv(&mut self) -> Result<Option<T>, TransportError> {
        self.recv_timeout(Duration::ZERO)
    }
    /// Called by the stage loop when it has been idle for a while; the iceoryx2
    /// back-end re-announces readiness so a restarted producer can finish its handshake.
    fn on_idle(&mut self) {}
}

/// Stop request shared by the threads of one run; also true after SIGINT/SIGTERM.
#[derive(Debug, Clone, Default)]
pub struct StopFlag(Arc<AtomicBool>);

static SIGNALLED: AtomicBool = AtomicBool::new(false);

/// Installs iceoryx2's SIGINT/SIGTERM handler now (it is installed lazily on first use,
/// and a process that never touches it would die on SIGTERM leaving stale files).
pub fn install_signal_handler() {
    let _ = termination_requested();
}

/// Sticky: iceoryx2's `termination_requested` consumes the flag, this keeps it.
pub fn termination_requested() -> bool {
    if iceoryx2_bb_posix::signal::SignalHandler::termination_requested() {
        SIGNALLED.store(true, Ordering::SeqCst);
    }
    SIGNALLED.load(Ordering::SeqCst)
}

impl StopFlag {
    pub fn new() -> Self {
        StopFlag::default()
    }
    pub fn stop(&self) {
        self.0.store(true, Ordering::SeqCst);
    }
    pub fn is_stopped(&self) -> bool {
        self.0.load(Ordering::SeqCst) || termination_requested()
    }
}

/// Threads mode: crossbeam bounded channels.
pub mod chan {
    use super::*;
    use crossbeam_channel::{Receiver, RecvTimeoutError, SendTimeoutError, Sender};

    /// Fan-out to every consumer's bounded channel.
    pub struct ChanPublisher<T> {
        pub(crate) name: String,
        pub(crate) txs: Vec<Sender<T>>,
        pub(crate) stop: StopFlag,
        pub(crate) lost: u64,
    }

    impl<T: Clone> ChanPublisher<T> {
        pub fn new(name: String, txs: Vec<Sender<T>>, stop: StopFlag) -> Self {
            ChanPublisher {
                name,
                txs,
                stop,
                lost: 0,
            }
        }
    }

    impl<T: Clone> Publisher<T> for ChanPublisher<T> {
        fn publish(&mut self, msg: &T) -> Result<(), TransportError> {
            for tx in &self.txs {
                let mut m = msg.clone();
                loop {
                    match tx.send_timeout(m, Duration::from_millis(100)) {
                        Ok(()) => break,
                        Err(SendTimeoutError::Timeout(back)) => {
                            if self.stop.is_stopped() {
                                return Err(TransportError::Shutdown);
                            }
                            m = back;
                        }
                        Err(SendTimeoutError::Disconnected(_)) => {
                            self.lost += 1;
                            return Err(TransportError::ConsumerGone(self.name.clone()));
                        }
                    }
                }
            }
            Ok(())
        }
        fn lost(&self) -> u64 {
            self.lost
        }
    }

    pub struct ChanSubscriber<T> {
        pub(crate) name: String,
        pub(crate) rx: Receiver<T>,
        pub(crate) stop: StopFlag,
    }

    impl<T> ChanSubscriber<T> {
        pub fn new(name: String, rx: Receiver<T>, stop: StopFlag) -> Self {
            ChanSubscriber { name, rx, stop }
        }
    }

    impl<T> Subscriber<T> for ChanSubscriber<T> {
        fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<T>, TransportError> {
            if self.stop.is_stopped() {
                return Err(TransportError::Shutdown);
            }
            match self.rx.recv_timeout(timeout) {
                Ok(m) => Ok(Some(m)),
                Err(RecvTimeoutError::Timeout) => Ok(None),
                Err(RecvTimeoutError::Disconnected) => Err(TransportError::Disconnected(self.name.clone())),
            }
        }
        fn try_recv(&mut self) -> Result<Option<T>, TransportError> {
            if self.stop.is_stopped() {
                return Err(TransportError::Shutdown);
            }
            match self.rx.try_recv() {
                Ok(m) => Ok(Some(m)),
                Err(crossbeam_channel::TryRecvError::Empty) => Ok(None),
                Err(crossbeam_channel::TryRecvError::Disconnected) => {
                    Err(TransportError::Disconnected(self.name.clone()))
                }
            }
        }
    }
}

/// Processes mode: iceoryx2 0.10 shared memory.
pub mod ipc {
    use super::*;
    use crate::messages::{services, MsgType, MsgTypeVisitor, Wire, WireOf};
    use crate::spec::Topology;
    use iceoryx2::port::listener::Listener;
    use iceoryx2::port::notifier::Notifier;
    use iceoryx2::port::update_connections::UpdateConnections;
    use iceoryx2::prelude::*;
    use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
    use iceoryx2_bb_posix::file_descriptor_set::{FileDescriptorSet, FileDescriptorSetWaitError, FileEvent};
    use std::collections::BTreeSet;
    use std::time::Instant;

    /// iceoryx2 inter-process service flavour.
    pub type Ipc = iceoryx2::service::ipc::Service;
    pub type IpcNode = Node<Ipc>;

    /// File prefix of every pignav iceoryx2 resource (`/dev/shm/pignav_*`), so pignav's
    /// files are told apart from other iceoryx2 users and checked for leaks.
    pub const FILE_PREFIX: &str = "pignav_";

    /// The iceoryx2 config all pignav processes share (global defaults + [`FILE_PREFIX`]).
    pub fn pignav_config() -> &'static Config {
        static CFG: std::sync::OnceLock<Config> = std::sync::OnceLock::new();
        CFG.get_or_init(|| {
            quiet_logs();
            let mut c = Config::global_config().clone();
            if let Ok(p) = FileName::new(FILE_PREFIX.as_bytes()) {
                c.global.prefix = p;
            }
            c
        })
    }

    /// Creates the node of one stage process (warning-free logging, signal handler on).
    pub fn create_node(name: &str) -> Result<IpcNode, TransportError> {
        quiet_logs();
        install_signal_handler();
        let n: NodeName = name.try_into().map_err(|e| ipc_err(name, e))?;
        NodeBuilder::new()
            .name(&n)
            .config(pignav_config())
            .create::<Ipc>()
            .map_err(|e| ipc_err(name, e))
    }

    /// iceoryx2 warns on stderr when no config file exists; keep errors only unless
    /// IOX2_LOG_LEVEL is set.
    pub fn quiet_logs() {
        if std::env::var("IOX2_LOG_LEVEL").is_err() {
            set_log_level(LogLevel::Error);
        }
    }

    /// Service settings derived from the topology so every process opens the service
    /// with identical parameters (a mismatch is an open error in iceoryx2).
    #[derive(Debug, Clone)]
    pub struct EdgeParams {
        pub run_id: String,
        pub stage: String,
        pub output: String,
        pub ty: MsgType,
        /// Number of declared consumers.
        pub consumers: usize,
        /// Service-wide maximum subscriber buffer.
        pub max_queue: usize,
        /// Smallest consumer queue (bounds how long wake-ups may be deferred).
        pub min_queue: usize,
    }

    impl EdgeParams {
        pub fn new(topo: &Topology, run_id: &str, stage: &str, output: &str) -> Option<EdgeParams> {
            let ty = topo.stage(stage)?.outputs.iter().find(|o| o.name == output)?.ty;
            Some(EdgeParams {
                run_id: run_id.to_string(),
                stage: stage.to_string(),
                output: output.to_string(),
                ty,
                consumers: topo.consumers(stage, output).len(),
                max_queue: topo.max_queue(stage, output),
                min_queue: topo.min_queue(stage, output),
            })
        }
        fn label(&self) -> String {
            format!("{}.{}", self.stage, self.output)
        }
    }

    fn service_name(s: &str) -> Result<ServiceName, TransportError> {
        s.try_into().map_err(|e| ipc_err(s, e))
    }

    fn pubsub<W: Wire + ZeroCopySend>(
        node: &IpcNode,
        p: &EdgeParams,
    ) -> Result<PubSubFactory<Ipc, W, ()>, TransportError> {
        let name = services::data(&p.run_id, &p.stage, &p.output);
        node.service_builder(&service_name(&name)?)
            .publish_subscribe::<W>()
            .max_publishers(1)
            .max_subscribers(p.consumers.max(1) + 1)
            .history_size(0)
            .subscriber_max_buffer_size(p.max_queue)
            .subscriber_max_borrowed_samples(2)
            .enable_safe_overflow(false)
            .open_or_create()
            .map_err(|e| ipc_err(&name, e))
    }

    fn event(
        node: &IpcNode,
        name: &str,
        listeners: usize,
        notifiers: usize,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<Ipc>, TransportError> {
        node.service_builder(&service_name(name)?)
            .event()
            .max_listeners(listeners.max(1) + 1)
            .max_notifiers(notifiers.max(1) + 1)
            .open_or_create()
            .map_err(|e| ipc_err(name, e))
    }

    /// Retries a full consumer queue a few times at once, then sleeps between retries.
    /// iceoryx2's own wait yields the CPU up to 10,000 times first: at `--speed max` a
    /// producer always runs into its slowest consumer's full queue, and on 2 cores those
    /// yields took CPU from the very stage it waited for (the 10-minute replay made
    /// 393,223 `sched_yield` calls in ingest alone). The sleep is far shorter than the
    /// time a consumer needs to drain a queue of epoch messages, so throughput does not
    /// suffer, and at real time queues are never full.
    fn wait_for_space(info: &iceoryx2::port::BackpressureInfo) -> iceoryx2::port::BackpressureAction {
        const IMMEDIATE_RETRIES: u64 = 4;
        if info.retries >= IMMEDIATE_RETRIES {
            std::thread::sleep(Duration::from_micros(50));
        }
        iceoryx2::port::BackpressureAction::Retry
    }

    /// Producer side of one output.
    pub struct IpcPublisher<W: Wire + ZeroCopySend> {
        params: EdgeParams,
        service: PubSubFactory<Ipc, W, ()>,
        publisher: iceoryx2::port::publisher::Publisher<Ipc, W, ()>,
        notifier: Notifier<Ipc>,
        ready: Listener<Ipc>,
        ready_ids: BTreeSet<usize>,
        lost: u64,
        /// Sent since the consumers were last woken.
        unwoken: usize,
        /// Wake at least every this many messages: half the smallest consumer queue.
        wake_every: usize,
    }

    impl<W: Wire + ZeroCopySend> IpcPublisher<W> {
        /// The ready listener is created before the publisher port: a consumer only
        /// announces after it saw the port, so its announcement cannot be missed.
        pub fn create(node: &IpcNode, params: EdgeParams) -> Result<Self, TransportError> {
            let rname = services::ready_event(&params.run_id, &params.stage, &params.output);
            let ready = event(node, &rname, 1, params.consumers)?
                .listener_builder()
                .create()
                .map_err(|e| ipc_err(&rname, e))?;
            let service = pubsub::<W>(node, &params)?;
            let publisher = service
                .publisher_builder()
                .max_loaned_samples(2)
                .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
                .set_backpressure_handler(wait_for_space)
                .create()
                .map_err(|e| ipc_err(&params.label(), e))?;
            let ename = services::data_event(&params.run_id, &params.stage, &params.output);
            let notifier = event(node, &ename, params.consumers, 1)?
                .notifier_builder()
                .create()
                .map_err(|e| ipc_err(&ename, e))?;
            let wake_every = (params.min_queue / 2).max(1);
            Ok(IpcPublisher {
                params,
                service,
                publisher,
                notifier,
                ready,
                ready_ids: BTreeSet::new(),
                lost: 0,
                unwoken: 0,
                wake_every,
            })
        }

        /// Collects ready announcements; true once every declared consumer connected.
        pub fn poll_ready(&mut self) -> Result<bool, TransportError> {
            let ids = &mut self.ready_ids;
            self.ready
                .try_wait(|a| {
                    ids.insert(a.id.as_value());
                })
                .map_err(|e| ipc_err(&self.params.label(), e))?;
            let n = self.params.consumers;
            Ok((0..n).all(|i| self.ready_ids.contains(&i))
                && self.service.dynamic_config().number_of_subscribers() >= n)
        }
    }

    impl<W: Wire + ZeroCopySend> Publisher<W> for IpcPublisher<W> {
        fn publish(&mut self, msg: &W) -> Result<(), TransportError> {
            let s = self
                .publisher
                .loan_uninit()
                .map_err(|e| ipc_err(&self.params.label(), e))?;
            let recipients = s
                .write_payload(*msg)
                .send()
                .map_err(|e| ipc_err(&self.params.label(), e))?;
            self.lost += self.params.consumers.saturating_sub(recipients) as u64;
            self.unwoken += 1;
            // A consumer sleeps only on an empty queue that holds nothing sent since its
            // last wake-up, so waking every half queue means no queue can fill while its
            // consumer sleeps: the producer never waits for space a sleeper would free.
            if self.unwoken >= self.wake_every {
                self.wake_consumers()?;
            }
            Ok(())
        }
        fn lost(&self) -> u64 {
            self.lost
        }
        /// One notification for everything sent since the last: at `--speed max` a stage
        /// sends several messages per input it handles, and each notification is a system
        /// call plus, for a sleeping consumer, a wake-up.
        fn wake_consumers(&mut self) -> Result<(), TransportError> {
            if self.unwoken == 0 {
                return Ok(());
            }
            self.unwoken = 0;
            self.notifier
                .notify()
                .map_err(|e| ipc_err(&self.params.label(), e))?;
            Ok(())
        }
    }

    /// Consumer side of one input.
    pub struct IpcSubscriber<W: Wire + ZeroCopySend> {
        label: String,
        service: PubSubFactory<Ipc, W, ()>,
        subscriber: iceoryx2::port::subscriber::Subscriber<Ipc, W, ()>,
        listener: Listener<Ipc>,
        ready: Notifier<Ipc>,
        consumer_id: usize,
        announced: bool,
        /// When the last idle announcement went out ([`IDLE_ANNOUNCE_EVERY`]).
        last_idle_announce: Option<Instant>,
    }

    /// How often a waiting consumer announces itself again, for a producer that was
    /// restarted and waits for its consumers: not every idle tick (1 ms in a paced run),
    /// which would be a system call per input and millisecond.
    const IDLE_ANNOUNCE_EVERY: Duration = Duration::from_millis(50);

    impl<W: Wire + ZeroCopySend> IpcSubscriber<W> {
        pub fn create(
            node: &IpcNode,
            params: EdgeParams,
            consumer_id: usize,
            queue: usize,
        ) -> Result<Self, TransportError> {
            let service = pubsub::<W>(node, &params)?;
            let label = params.label();
            let subscriber = service
                .subscriber_builder()
                .buffer_size(queue)
                .create()
                .map_err(|e| ipc_err(&label, e))?;
            let ename = services::data_event(&params.run_id, &params.stage, &params.output);
            let listener = event(node, &ename, params.consumers, 1)?
                .listener_builder()
                .create()
                .map_err(|e| ipc_err(&ename, e))?;
            let rname = services::ready_event(&params.run_id, &params.stage, &params.output);
            let ready = event(node, &rname, 1, params.consumers)?
                .notifier_builder()
                .create()
                .map_err(|e| ipc_err(&rname, e))?;
            Ok(IpcSubscriber {
                label,
                service,
                subscriber,
                listener,
                ready,
                consumer_id,
                announced: false,
                last_idle_announce: None,
            })
        }

        /// Connects to the producer once its port exists and announces readiness.
        pub fn try_announce(&mut self) -> Result<bool, TransportError> {
            if self.service.dynamic_config().number_of_publishers() == 0 {
                return Ok(false);
            }
            self.subscriber
                .update_connections()
                .map_err(|e| ipc_err(&self.label, e))?;
            self.ready
                .notify_with_custom_event_id(EventId::new(self.consumer_id))
                .map_err(|e| ipc_err(&self.label, e))?;
            self.announced = true;
            Ok(true)
        }

        /// Notifications waiting at the listener, drained (what a sleeping consumer
        /// would be woken by).
        #[cfg(test)]
        pub(crate) fn pending_wake_ups(&mut self) -> usize {
            let mut n = 0;
            let _ = self.listener.try_wait(|_| n += 1);
            n
        }

        /// Blocks until the producer's event fires or `timeout` passes. `select` times
        /// out on the microsecond clock; the listener's own timed wait sets SO_RCVTIMEO,
        /// which the kernel rounds up to whole scheduler ticks, so a 1 ms idle tick slept
        /// about 8 ms (each stage woke ~128 times a second, not 1,000).
        fn sleep_on_event(&self, timeout: Duration) -> Result<(), TransportError> {
            let set = FileDescriptorSet::new();
            let _attached = set.add(&self.listener).map_err(|e| ipc_err(&self.label, e))?;
            match set.timed_wait(timeout, FileEvent::Read, |_| {}) {
                Ok(_) => Ok(()),
                Err(_) if termination_requested() => Err(TransportError::Shutdown),
                Err(FileDescriptorSetWaitError::Interrupt) => Ok(()),
                Err(e) => Err(ipc_err(&self.label, e)),
            }
        }

        fn try_take(&mut self) -> Result<Option<Box<W>>, TransportError> {
            match self.subscriber.receive().map_err(|e| ipc_err(&self.label, e))? {
                Some(s) => Ok(Some(Box::new(*s))),
                None => Ok(None),
            }
        }
    }

    impl<W: Wire + ZeroCopySend> Subscriber<Box<W>> for IpcSubscriber<W> {
        fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<Box<W>>, TransportError> {
            if let Some(m) = self.try_take()? {
                return Ok(Some(m));
            }
            if termination_requested() {
                return Err(TransportError::Shutdown);
            }
            // Sleep on the producer's event, drain it, then look again: a sample sent
            // after the first look has its notification pending, so no wake-up is lost.
            self.sleep_on_event(timeout)?;
            match self.listener.try_wait(|_| {}) {
                Ok(_) => {}
                Err(_) if termination_requested() => return Err(TransportError::Shutdown),
                Err(e) => return Err(ipc_err(&self.label, e)),
            }
            if termination_requested() {
                return Err(TransportError::Shutdown);
            }
            self.try_take()
        }
        fn try_recv(&mut self) -> Result<Option<Box<W>>, TransportError> {
            self.try_take()
        }
        fn on_idle(&mut self) {
            let now = Instant::now();
            if self
                .last_idle_announce
                .is_some_and(|t| now - t < IDLE_ANNOUNCE_EVERY)
            {
                return;
            }
            self.last_idle_announce = Some(now);
            let _ = self.try_announce();
        }
    }

    /// Type-erased ports, so the stage loop sees `Message`s.
    pub struct Erased<P>(pub P);

    impl<W: Wire + ZeroCopySend + WireOf> Publisher<Message> for Erased<IpcPublisher<W>> {
        fn publish(&mut self, msg: &Message) -> Result<(), TransportError> {
            let w = W::of(msg).map_err(|t| TransportError::WrongType(self.0.params.label(), t))?;
            self.0.publish(w)
        }
        fn lost(&self) -> u64 {
            self.0.lost()
        }
        fn wake_consumers(&mut self) -> Result<(), TransportError> {
            self.0.wake_consumers()
        }
    }
    impl<W: Wire + ZeroCopySend + WireOf> Subscriber<Message> for Erased<IpcSubscriber<W>> {
        fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<Message>, TransportError> {
            Ok(self.0.recv_timeout(timeout)?.map(WireOf::into_message))
        }
        fn try_recv(&mut self) -> Result<Option<Message>, TransportError> {
            Ok(self.0.try_recv()?.map(WireOf::into_message))
        }
        fn on_idle(&mut self) {
            self.0.on_idle()
        }
    }

    /// Handshake-capable, type-erased endpoints of one stage process.
    pub trait ReadyPublisher: Publisher<Message> {
        fn poll_ready(&mut self) -> Result<bool, TransportError>;
    }
    pub trait ReadySubscriber: Subscriber<Message> {
        fn try_announce(&mut self) -> Result<bool, TransportError>;
    }
    impl<W: Wire + ZeroCopySend + WireOf> ReadyPublisher for Erased<IpcPublisher<W>> {
        fn poll_ready(&mut self) -> Result<bool, TransportError> {
            self.0.poll_ready()
        }
    }
    impl<W: Wire + ZeroCopySend + WireOf> ReadySubscriber for Erased<IpcSubscriber<W>> {
        fn try_announce(&mut self) -> Result<bool, TransportError> {
            self.0.try_announce()
        }
    }

    struct MakePub<'a>(&'a IpcNode, EdgeParams);
    impl MsgTypeVisitor for MakePub<'_> {
        type Out = Result<Box<dyn ReadyPublisher>, TransportError>;
        fn visit<T: Wire + ZeroCopySend + Into<Message> + WireOf>(self) -> Self::Out {
            Ok(Box::new(Erased(IpcPublisher::<T>::create(self.0, self.1)?)))
        }
    }
    struct MakeSub<'a>(&'a IpcNode, EdgeParams, usize, usize);
    impl MsgTypeVisitor for MakeSub<'_> {
        type Out = Result<Box<dyn ReadySubscriber>, TransportError>;
        fn visit<T: Wire + ZeroCopySend + Into<Message> + WireOf>(self) -> Self::Out {
            Ok(Box::new(Erased(IpcSubscriber::<T>::create(
                self.0, self.1, self.2, self.3,
            )?)))
        }
    }

    /// Inputs and outputs of one stage process, in topology order.
    pub type StagePorts = (Vec<Box<dyn ReadySubscriber>>, Vec<Box<dyn ReadyPublisher>>);

    /// All ports of `stage`, created publishers first, then the handshake: returns once
    /// every output's consumers and every input's producer are connected.
    pub fn open_stage_ports(
        node: &IpcNode,
        topo: &Topology,
        run_id: &str,
        stage: &str,
        handshake_timeout: Duration,
    ) -> Result<StagePorts, TransportError> {
        let spec = topo.stage(stage).ok_or_else(|| ipc_err(stage, "unknown stage"))?;
        let mut outs = Vec::new();
        for o in &spec.outputs {
            let p = EdgeParams::new(topo, run_id, stage, &o.name)
                .ok_or_else(|| ipc_err(&o.name, "unknown output"))?;
            outs.push(o.ty.visit(MakePub(node, p))?);
        }
        let mut ins = Vec::new();
        for (k, i) in spec.inputs.iter().enumerate() {
            let p = EdgeParams::new(topo, run_id, &i.from_stage, &i.from_output)
                .ok_or_else(|| ipc_err(&i.from_stage, "unknown output"))?;
            let id = topo
                .consumers(&i.from_stage, &i.from_output)
                .iter()
                .position(|c| c.stage == stage && c.input == k)
                .unwrap_or(0);
            ins.push(i.ty.visit(MakeSub(node, p, id, i.queue))?);
        }
        let deadline = Instant::now() + handshake_timeout;
        let mut announced = vec![false; ins.len()];
        let mut ready = vec![false; outs.len()];
        loop {
            for (a, s) in announced.iter_mut().zip(ins.iter_mut()) {
                if !*a {
                    *a = s.try_announce()?;
                }
            }
            for (r, p) in ready.iter_mut().zip(outs.iter_mut()) {
                if !*r {
                    *r = p.poll_ready()?;
                }
            }
            if announced.iter().all(|a| *a) && ready.iter().all(|r| *r) {
                return Ok((ins, outs));
            }
            if termination_requested() {
                return Err(TransportError::Shutdown);
            }
            if Instant::now() > deadline {
                return Err(TransportError::HandshakeTimeout(stage.to_string()));
            }
            // start-up only: a short sleep, not a data-path spin
            std::thread::sleep(Duration::from_millis(1));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::ipc::*;
    use super::{Publisher, Subscriber};
    use crate::messages::{Header, MsgType, Watermark};

    fn params(tag: &str, min_queue: usize) -> EdgeParams {
        EdgeParams {
            run_id: format!("wake{}{tag}", std::process::id()),
            stage: "src".into(),
            output: "out".into(),
            ty: MsgType::Watermark,
            consumers: 1,
            max_queue: min_queue,
            min_queue,
        }
    }

    /// A publisher and its one subscriber (queue `queue`), connected.
    fn connected(tag: &str, queue: usize) -> (IpcNode, IpcSubscriber<Watermark>, IpcPublisher<Watermark>) {
        let node = create_node(&format!("wake_test_{tag}")).unwrap();
        let p = params(tag, queue);
        let mut sub = IpcSubscriber::<Watermark>::create(&node, p.clone(), 0, queue).unwrap();
        let publ = IpcPublisher::<Watermark>::create(&node, p).unwrap();
        assert!(sub.try_announce().unwrap());
        (node, sub, publ)
    }

    fn message(seq: u64) -> Watermark {
        Watermark {
            header: Header {
                seq,
                ..Header::default()
            },
        }
    }

    #[test]
    fn wake_ups_come_every_half_queue_and_on_request_and_nothing_is_lost() {
        let (_node, mut sub, mut publ) = connected("a", 8);
        let mut seq = 0;
        let mut send = |n: u64, publ: &mut IpcPublisher<Watermark>| {
            for _ in 0..n {
                publ.publish(&message(seq)).unwrap();
                seq += 1;
            }
        };
        // Queue 8: one notification per 4 messages, none in between.
        send(3, &mut publ);
        assert_eq!(sub.pending_wake_ups(), 0);
        send(1, &mut publ);
        assert_eq!(sub.pending_wake_ups(), 1);
        send(2, &mut publ);
        assert_eq!(sub.pending_wake_ups(), 0);
        // Before a stage blocks it wakes its consumers for the rest, once.
        publ.wake_consumers().unwrap();
        assert_eq!(sub.pending_wake_ups(), 1);
        publ.wake_consumers().unwrap();
        assert_eq!(sub.pending_wake_ups(), 0);
        let got: Vec<u64> = std::iter::from_fn(|| sub.try_recv().unwrap().map(|m| m.header.seq)).collect();
        assert_eq!(got, (0..6).collect::<Vec<_>>());
    }

    #[test]
    fn a_sleeping_consumer_wakes_on_its_producers_event_not_its_timeout() {
        use std::sync::mpsc::channel;
        use std::time::{Duration, Instant};
        let node = create_node("wake_test_c").unwrap();
        let p = params("c", 4);
        let mut sub = IpcSubscriber::<Watermark>::create(&node, p.clone(), 0, 4).unwrap();
        let (ready_tx, ready_rx) = channel();
        let (go_tx, go_rx) = channel::<()>();
        let producer = std::thread::spawn(move || {
            let node = create_node("wake_test_c_producer").unwrap();
            let mut publ = IpcPublisher::<Watermark>::create(&node, p).unwrap();
            ready_tx.send(()).unwrap();
            go_rx.recv().unwrap();
            std::thread::sleep(Duration::from_millis(50));
            publ.publish(&message(0)).unwrap();
            publ.wake_consumers().unwrap();
            go_rx.recv().unwrap();
        });
        ready_rx.recv().unwrap();
        assert!(sub.try_announce().unwrap());
        // Nothing sent: the wait times out empty.
        assert!(sub.recv_timeout(Duration::from_millis(20)).unwrap().is_none());
        go_tx.send(()).unwrap();
        let t0 = Instant::now();
        let got = sub.recv_timeout(Duration::from_secs(30)).unwrap();
        let waited = t0.elapsed();
        go_tx.send(()).unwrap();
        producer.join().unwrap();
        assert_eq!(got.map(|m| m.header.seq), Some(0));
        assert!(
            waited < Duration::from_secs(15),
            "woken by the 30 s timeout, not the event: {waited:?}"
        );
        assert_eq!(
            sub.pending_wake_ups(),
            0,
            "the wait drained the notification it woke on"
        );
    }

    #[test]
    fn a_queue_of_one_wakes_on_every_message() {
        let (_node, mut sub, mut publ) = connected("b", 1);
        publ.publish(&message(0)).unwrap();
        assert_eq!(sub.pending_wake_ups(), 1);
        assert_eq!(sub.try_recv().unwrap().map(|m| m.header.seq), Some(0));
    }
}
