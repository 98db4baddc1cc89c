//! The node: its ports, its loop, its health.

use std::cell::{Cell, RefCell};
use std::ffi::OsString;
use std::fmt::Debug;
use std::rc::Rc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};

use anyhow::anyhow;
use breadcrumb_interfaces::process::{announce_ready, namespace_from_env, node_of};
use breadcrumb_interfaces::topics::{
    Client, Counted, Delivery, HEALTH, JOURNAL, MessageHeader, Publisher, Refusal, RequestTopic,
    Server, SliceHeader, SliceSample, Subscriber, Topic, TransportError,
};
use breadcrumb_interfaces::wire::Validate;
use breadcrumb_interfaces::{
    InputHealth, JournalHeader, JournalKind, MAX_HEALTH_INPUTS, Namespace, NodeHealth, NodeState,
    monotonic_now_ns, wire_text,
};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::local;
use iceoryx2::prelude::{CallbackProgression, IceoryxSend, WaitSetBuilder, ZeroCopySend, ipc};
use iceoryx2::service::Service;
use iceoryx2::waitset::WaitSetRunResult;
use iceoryx2::waitset::{WaitSet, WaitSetAttachmentError, WaitSetGuard};
use iceoryx2_bb_container::vector::Vector;
use serde_json::json;

use crate::log::Throttle;

/// The argument every service takes: print the ports as JSON and exit 0.
pub const DESCRIBE_FLAG: &str = "--describe";

/// Period of the health heartbeat.
const HEARTBEAT: Duration = Duration::from_secs(1);

/// How often [`Node::serve`] hands a state topic's history to subscribers that joined since.
pub const HISTORY_REFRESH: Duration = Duration::from_millis(100);

/// Takes [`DESCRIBE_FLAG`] out of the command line (the service's own parser never sees it).
pub(crate) fn split_describe(args: impl Iterator<Item = OsString>) -> (bool, Vec<OsString>) {
    let mut describe = false;
    let rest = args
        .filter(|a| {
            let is = a == DESCRIBE_FLAG;
            describe |= is;
            !is
        })
        .collect();
    (describe, rest)
}

/// What a port does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PortKind {
    /// Subscribes to a topic.
    Input,
    /// Publishes on a topic.
    Output,
    /// Answers a request-response service.
    Server,
    /// Asks a request-response service.
    Client,
}

impl PortKind {
    fn plural(self) -> &'static str {
        match self {
            Self::Input => "inputs",
            Self::Output => "outputs",
            Self::Server => "servers",
            Self::Client => "clients",
        }
    }
}

/// A declared port: what `--describe` prints.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Port {
    /// What it does.
    pub kind: PortKind,
    /// The topic inside the namespace.
    pub topic: &'static str,
    /// The payload's versioned type name.
    pub type_name: String,
}

#[derive(Debug, Default)]
struct Counters {
    inputs: Vec<(&'static str, InputCounts)>,
    published: u64,
    /// When a refused sample was last logged (any input).
    refusal_logged: Option<Instant>,
}

#[derive(Debug, Default, Clone)]
struct InputCounts {
    received: u64,
    dropped: u64,
    invalid: u64,
    last_invalid: String,
    last_ns: u64,
}

/// How often a refused sample is logged per input (every one is counted).
const REFUSAL_LOG_PERIOD: Duration = Duration::from_secs(5);

type Shared = Rc<RefCell<Counters>>;

/// A service process: its namespace, its iceoryx2 node, its ports and its health.
///
/// `S` is the iceoryx2 service type: `ipc::Service` between processes (every binary), or
/// `local::Service` for a node's wiring tested inside one process ([`crate::testing::InProcess`]).
pub struct Node<S: Transport = ipc::Service> {
    service: &'static str,
    namespace: Namespace,
    describe: bool,
    iox: iceoryx2::node::Node<S>,
    ports: Vec<Port>,
    counters: Shared,
    health: Option<Publisher<S, NodeHealth, MessageHeader>>,
    /// The journal of this node's servers' traffic, opened with the first server.
    journal: Option<Rc<Journal<S>>>,
    sequence: u64,
    wakeups: u64,
    state: NodeState,
    reason: String,
    throttle: Throttle,
    /// SIGINT / SIGTERM came (iceoryx2 reports it once; the node remembers).
    terminated: bool,
    last_beat: Option<Instant>,
    described: bool,
    /// Set by a [`StopHandle`] (a test stopping an in-process node).
    stop: Arc<AtomicBool>,
    /// Where the ready line goes: stdout (the supervisor), or a test's channel.
    ready: Option<mpsc::Sender<()>>,
}

impl<S: Transport> Debug for Node<S> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Node")
            .field("service", &self.service)
            .field("namespace", &self.namespace)
            .field("ports", &self.ports)
            .finish_non_exhaustive()
    }
}

impl Node<ipc::Service> {
    /// Opens the node `service` in the graph's namespace (from the environment), or, when
    /// `describe`, in a private namespace of its own that nothing else uses.
    ///
    /// # Errors
    /// An invalid namespace, or iceoryx2 refusing the node or the health topic.
    pub fn open(service: &'static str, describe: bool) -> anyhow::Result<Self> {
        let namespace = if describe {
            Namespace::new(&format!("describe-{}-{service}", std::process::id()))?
        } else {
            namespace_from_env()?
        };
        Self::open_in(service, namespace, describe)
    }
}

impl<S: Transport> Node<S> {
    /// Opens the node `service` in `namespace`, over any iceoryx2 service type: what
    /// [`Node::open`] does for a process, and [`crate::testing::InProcess`] for a test.
    ///
    /// # Errors
    /// iceoryx2 refusing the node or the health topic.
    pub fn open_in(
        service: &'static str,
        namespace: Namespace,
        describe: bool,
    ) -> anyhow::Result<Self> {
        let iox = node_of::<S>(service)?;
        // Installs iceoryx2's SIGINT / SIGTERM handlers now (a WaitSet would only on its first
        // wait), so a stop during start-up is a clean exit rather than death by the default
        // disposition. It fails only on those signals.
        let terminated = iox.wait(Duration::ZERO).is_err();
        let health = if describe {
            None
        } else {
            Some(HEALTH.publisher(&iox, &namespace)?)
        };
        Ok(Self {
            service,
            namespace,
            describe,
            iox,
            ports: Vec::new(),
            counters: Shared::default(),
            health,
            journal: None,
            sequence: 0,
            wakeups: 0,
            state: NodeState::Running,
            reason: String::new(),
            throttle: Throttle::default(),
            terminated,
            last_beat: None,
            described: false,
            stop: Arc::default(),
            ready: None,
        })
    }

    /// A handle that stops [`Node::run`] and [`Node::keep_going`] from another thread, as
    /// SIGTERM does a process (within a heartbeat period, as the loop wakes at least that often).
    #[must_use]
    pub fn stop_handle(&self) -> StopHandle {
        StopHandle(Arc::clone(&self.stop))
    }

    /// Sends the ready announcement to `to` instead of standard output (an in-process test).
    pub fn announce_ready_to(&mut self, to: mpsc::Sender<()>) {
        self.ready = Some(to);
    }

    fn stop_requested(&self) -> bool {
        self.terminated || self.stop.load(Ordering::Relaxed)
    }

    /// The service's name (its iceoryx2 node's).
    #[must_use]
    pub fn service(&self) -> &'static str {
        self.service
    }

    /// The namespace the ports open in.
    #[must_use]
    pub fn namespace(&self) -> &Namespace {
        &self.namespace
    }

    /// The iceoryx2 node, for a port the runtime does not wrap (declare it with
    /// [`Node::declare`]).
    #[must_use]
    pub fn iceoryx(&self) -> &iceoryx2::node::Node<S> {
        &self.iox
    }

    /// Whether this run only describes the ports (`--describe`).
    #[must_use]
    pub fn is_describing(&self) -> bool {
        self.describe
    }

    /// The ports declared so far.
    #[must_use]
    pub fn ports(&self) -> &[Port] {
        &self.ports
    }

    /// Records a port opened outside the runtime, so `--describe` lists it.
    pub fn declare(&mut self, kind: PortKind, topic: &'static str, type_name: impl Into<String>) {
        self.ports.push(Port {
            kind,
            topic,
            type_name: type_name.into(),
        });
    }

    fn new_input(&mut self, topic: &'static str) -> usize {
        let mut c = self.counters.borrow_mut();
        c.inputs.push((topic, InputCounts::default()));
        c.inputs.len() - 1
    }

    /// Subscribes to `topic`.
    ///
    /// # Errors
    /// iceoryx2's refusal, naming the topic.
    pub fn input<P: Debug + ZeroCopySend + 'static>(
        &mut self,
        topic: &Topic<P>,
    ) -> Result<Input<P, MessageHeader, S>, TransportError> {
        let sub = topic.subscriber(&self.iox, &self.namespace)?;
        self.declare(PortKind::Input, topic.name, topic.type_name());
        let counter = InputCounter {
            index: self.new_input(topic.name),
            counters: Rc::clone(&self.counters),
        };
        Ok(Input { sub, counter })
    }

    /// Subscribes to the slice topic `topic` (camera frames).
    ///
    /// # Errors
    /// iceoryx2's refusal, naming the topic.
    pub fn input_slice<T, H>(
        &mut self,
        topic: &Topic<[T], H>,
    ) -> Result<Input<[T], H, S>, TransportError>
    where
        T: Debug + ZeroCopySend + 'static,
        H: Debug + ZeroCopySend + Counted + Default + 'static,
    {
        let sub = topic.subscriber(&self.iox, &self.namespace)?;
        self.declare(PortKind::Input, topic.name, topic.type_name());
        let counter = InputCounter {
            index: self.new_input(topic.name),
            counters: Rc::clone(&self.counters),
        };
        Ok(Input { sub, counter })
    }

    /// Publishes on `topic`.
    ///
    /// # Errors
    /// iceoryx2's refusal, naming the topic.
    pub fn output<P: Debug + ZeroCopySend + Default + 'static>(
        &mut self,
        topic: &Topic<P>,
    ) -> Result<Output<P, MessageHeader, S>, TransportError> {
        let publisher = topic.publisher(&self.iox, &self.namespace)?;
        self.declare(PortKind::Output, topic.name, topic.type_name());
        Ok(Output {
            publisher,
            topic: topic.name,
            counters: Rc::clone(&self.counters),
        })
    }

    /// Publishes on the slice topic `topic`, at most `max_len` elements a sample.
    ///
    /// # Errors
    /// iceoryx2's refusal, naming the topic.
    pub fn output_slice<T, H>(
        &mut self,
        topic: &Topic<[T], H>,
        max_len: usize,
    ) -> Result<Output<[T], H, S>, TransportError>
    where
        T: Debug + ZeroCopySend + 'static,
        H: Debug + ZeroCopySend + Counted + Default + 'static,
    {
        let publisher = topic.publisher(&self.iox, &self.namespace, max_len)?;
        self.declare(PortKind::Output, topic.name, topic.type_name());
        Ok(Output {
            publisher,
            topic: topic.name,
            counters: Rc::clone(&self.counters),
        })
    }

    /// Serves the request-response service `topic`.
    ///
    /// # Errors
    /// iceoryx2's refusal, naming the topic.
    pub fn server<Req, Resp>(
        &mut self,
        topic: &RequestTopic<Req, Resp>,
    ) -> Result<Server<S, Req, Resp>, TransportError>
    where
        Req: Debug + ZeroCopySend + 'static,
        Resp: Debug + ZeroCopySend + 'static,
    {
        let mut server = topic.server(&self.iox, &self.namespace)?;
        self.declare(PortKind::Server, topic.name, request_type_name(topic));
        if !self.describe && self.journal.is_none() {
            self.journal = Some(Rc::new(Journal {
                publisher: JOURNAL.publisher(&self.iox, &self.namespace, JOURNAL_INITIAL_BYTES)?,
                service: self.service,
                sequence: Cell::new(0),
                failed: Cell::new(0),
            }));
        }
        // Every serving node publishes its journal: an output it declares once.
        if !self.ports.iter().any(|p| p.topic == JOURNAL.name) {
            self.declare(PortKind::Output, JOURNAL.name, JOURNAL.type_name());
        }
        if let Some(journal) = &self.journal {
            let journal = Rc::clone(journal);
            // SAFETY: `type_name` only returns the derive's string literal.
            let (q, r) = unsafe {
                (
                    <Req as ZeroCopySend>::type_name(),
                    <Resp as ZeroCopySend>::type_name(),
                )
            };
            let name = topic.name;
            server.journal(Box::new(move |kind, bytes, answers| {
                let type_name = if kind == JournalKind::Request { q } else { r };
                journal.write(name, type_name, kind, bytes, answers)
            }));
        }
        let counter = InputCounter {
            index: self.new_input(topic.name),
            counters: Rc::clone(&self.counters),
        };
        server.on_request(Box::new(move |refused| match refused {
            None => counter.count(1, 0),
            Some(r) => counter.refused(r),
        }));
        Ok(server)
    }

    /// Asks the request-response service `topic`.
    ///
    /// # Errors
    /// iceoryx2's refusal, naming the topic.
    pub fn client<Req, Resp>(
        &mut self,
        topic: &RequestTopic<Req, Resp>,
    ) -> Result<Client<S, Req, Resp>, TransportError>
    where
        Req: Debug + ZeroCopySend + 'static,
        Resp: Debug + ZeroCopySend + 'static,
    {
        let client = topic.client(&self.iox, &self.namespace)?;
        self.declare(PortKind::Client, topic.name, request_type_name(topic));
        Ok(client)
    }

    /// The ports as the JSON `--describe` prints.
    #[must_use]
    pub fn description(&self) -> serde_json::Value {
        let mut out = json!({"service": self.service});
        for kind in [
            PortKind::Input,
            PortKind::Output,
            PortKind::Server,
            PortKind::Client,
        ] {
            out[kind.plural()] = self
                .ports
                .iter()
                .filter(|p| p.kind == kind)
                .map(|p| json!({"topic": p.topic, "type_name": p.type_name}))
                .collect();
        }
        out
    }

    /// Under `--describe`: prints the ports declared so far (once) and returns true, so the
    /// service can return before it reads a file or makes anything; otherwise false. Call it
    /// once every port is open ([`Node::run`] calls it too).
    pub fn describe_now(&mut self) -> bool {
        if self.describe && !self.described {
            println!("{}", self.description());
            self.described = true;
        }
        self.describe
    }

    /// Announces that every port is open: the ready line for the supervisor, and a first
    /// heartbeat. Under `--describe`, nothing (the description is printed by [`Node::run`]).
    pub fn ready(&mut self) {
        if self.describe {
            return;
        }
        match &self.ready {
            // A test that went away is told nothing.
            Some(to) => drop(to.send(())),
            None => announce_ready(),
        }
        tracing::debug!(namespace = self.namespace.as_str(), "ready");
        self.beat();
    }

    /// Holds back on purpose (a stale input, say): `status` shows the reason.
    pub fn hold(&mut self, reason: &str) {
        if self.state != NodeState::Holding || self.reason != reason {
            self.state = NodeState::Holding;
            reason.clone_into(&mut self.reason);
            self.beat();
        }
    }

    /// Back at work after [`Node::hold`].
    pub fn resume(&mut self) {
        if self.state != NodeState::Running {
            self.state = NodeState::Running;
            self.reason.clear();
            self.beat();
        }
    }

    /// A warning throttled per `key` (see [`Throttle`]), counted in the health.
    pub fn warn(&mut self, key: &'static str, message: impl std::fmt::Display) {
        self.throttle.warn(key, message);
    }

    pub(crate) fn stopping(&mut self) {
        self.state = NodeState::Stopping;
        self.beat();
    }

    pub(crate) fn failed(&mut self, reason: &str) {
        self.state = NodeState::Failed;
        reason.clone_into(&mut self.reason);
        self.beat();
    }

    /// The health sample as of now.
    #[must_use]
    pub fn health(&self) -> NodeHealth {
        let c = self.counters.borrow();
        let mut h = NodeHealth {
            stamp_ns: monotonic_now_ns(),
            service: wire_text(self.service),
            pid: std::process::id(),
            state: self.state.into(),
            sequence: self.sequence,
            wakeups: self.wakeups,
            published: c.published,
            warnings: self.throttle.total(),
            reason: wire_text(&self.reason),
            ..NodeHealth::default()
        };
        for (topic, n) in c.inputs.iter().take(MAX_HEALTH_INPUTS) {
            // At most MAX_HEALTH_INPUTS, the capacity.
            let _ = h.inputs.push(InputHealth {
                topic: wire_text(topic),
                received: n.received,
                dropped: n.dropped,
                invalid: n.invalid,
                last_invalid: wire_text(&n.last_invalid),
                last_ns: n.last_ns,
            });
        }
        h
    }

    /// Blocking mode, for a service that makes long calls of its own between waits (the mission
    /// flies a plan step by step): false once SIGINT / SIGTERM has come, for good; publishes the
    /// heartbeat when it is due. Call it often: a stop takes effect, and the heartbeat beats,
    /// only as often as it is called. An interrupted wait (SIGSTOP / SIGCONT) is no stop.
    pub fn keep_going(&mut self) -> bool {
        if !self.terminated {
            self.terminated = matches!(
                self.iox.wait(Duration::ZERO),
                Err(iceoryx2::node::NodeWaitFailure::TerminationRequest)
            );
        }
        if !self.stop_requested() && self.last_beat.is_none_or(|t| t.elapsed() >= HEARTBEAT) {
            self.beat();
        }
        !self.stop_requested()
    }

    fn beat(&mut self) {
        let Some(health) = &self.health else {
            return;
        };
        self.last_beat = Some(Instant::now());
        let h = self.health();
        self.sequence += 1;
        if let Err(e) = health.publish(h) {
            self.throttle
                .warn("health", format!("cannot publish the heartbeat: {e}"));
        }
    }

    /// The loop: waits on every `wakers` input and `timers` period in one WaitSet and calls
    /// `handler` for each that fired (its notifications drained), until SIGINT / SIGTERM
    /// (`Ok`), [`Ctx::stop`] (`Ok`) or the handler's first error (returned, with the topic or
    /// timer that was being handled). An interrupted wait goes on waiting. Under `--describe`
    /// it prints the ports and returns at once.
    ///
    /// # Errors
    /// The handler's error, or the WaitSet's.
    pub fn run(
        &mut self,
        wakers: &[&dyn Wakeable<S>],
        timers: &[Duration],
        mut handler: impl FnMut(Wake, &mut Ctx<'_, S>) -> anyhow::Result<()>,
    ) -> anyhow::Result<()> {
        if self.describe_now() {
            return Ok(());
        }
        if self.stop_requested() {
            return Ok(());
        }
        let waitset = WaitSetBuilder::new()
            .create::<S>()
            .map_err(|e| anyhow!("cannot create the WaitSet: {e:?}"))?;
        let inputs = wakers
            .iter()
            .map(|w| S::attach(&waitset, w.listener()))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| anyhow!("cannot attach an input to the WaitSet: {e:?}"))?;
        let ticks = timers
            .iter()
            .map(|&t| waitset.attach_interval(t))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| anyhow!("cannot attach a timer to the WaitSet: {e:?}"))?;
        let heartbeat = waitset
            .attach_interval(HEARTBEAT)
            .map_err(|e| anyhow!("cannot attach the heartbeat to the WaitSet: {e:?}"))?;
        let mut failure: Option<anyhow::Error> = None;
        let mut stop = false;
        loop {
            let result = waitset.wait_and_process_once(|id| {
                self.wakeups += 1;
                if self.stop.load(Ordering::Relaxed) {
                    stop = true;
                    return CallbackProgression::Stop;
                }
                if id.has_event_from(&heartbeat) {
                    self.beat();
                }
                // One attachment per call: the input or timer it belongs to, if any.
                let wake = if let Some(i) = inputs.iter().position(|g| id.has_event_from(g)) {
                    if let Err(e) = wakers[i].drain() {
                        failure = Some(e.into());
                        return CallbackProgression::Stop;
                    }
                    Wake::Input(i)
                } else if let Some(j) = ticks.iter().position(|g| id.has_event_from(g)) {
                    Wake::Timer(j)
                } else {
                    return CallbackProgression::Continue;
                };
                let mut ctx = Ctx {
                    node: self,
                    stop: false,
                };
                let r = handler(wake, &mut ctx);
                stop |= ctx.stop;
                if let Err(e) = r {
                    let what = match wake {
                        Wake::Input(i) => format!("handling {}", wakers[i].topic()),
                        Wake::Timer(j) => format!("on timer {j} ({:?})", timers[j]),
                    };
                    failure = Some(e.context(what));
                    return CallbackProgression::Stop;
                }
                if stop {
                    CallbackProgression::Stop
                } else {
                    CallbackProgression::Continue
                }
            });
            match result.map_err(|e| anyhow!("the WaitSet failed: {e:?}"))? {
                WaitSetRunResult::TerminationRequest => {
                    self.terminated = true;
                    return Ok(());
                }
                WaitSetRunResult::Interrupt => {
                    tracing::debug!("the wait was interrupted (SIGSTOP / SIGCONT?): waiting on");
                }
                WaitSetRunResult::StopRequest => {
                    return match failure.take() {
                        Some(e) => Err(e),
                        None => Ok(()),
                    };
                }
                WaitSetRunResult::AllEventsHandled => {}
            }
        }
    }
}

/// Something a state topic's subscribers can join late: see [`Node::serve`].
pub trait State {
    /// Hands the history to subscribers that joined since the last call (iceoryx2 hands it
    /// only when the publisher updates its connections, which it does by itself only when it
    /// sends).
    ///
    /// # Errors
    /// Why not, as text.
    fn update_connections(&self) -> Result<(), String>;
    /// The topic, for warnings.
    fn topic(&self) -> &'static str;
}

impl<P: ?Sized + Debug + IceoryxSend, H: Debug + ZeroCopySend + Counted, S: Transport> State
    for Output<P, H, S>
{
    fn update_connections(&self) -> Result<(), String> {
        use iceoryx2::port::update_connections::UpdateConnections as _;
        self.publisher
            .port()
            .update_connections()
            .map_err(|e| format!("{e:?}"))
    }
    fn topic(&self) -> &'static str {
        self.topic
    }
}

impl<S: Transport> Node<S> {
    /// The loop of a request server that publishes a state on the side (bookkeeping's map, the
    /// planner's plan): `serve` once now (requests sent before the server existed woke nobody),
    /// the ready line, then `serve` at every request; every [`HISTORY_REFRESH`] the state
    /// hands its history to subscribers that joined since, so a late one gets the current
    /// state within that time. A refresh that fails is a throttled warning, not a stop. Stops
    /// as [`Node::run`].
    ///
    /// # Errors
    /// `serve`'s error, or the WaitSet's.
    pub fn serve(
        &mut self,
        server: &dyn Wakeable<S>,
        state: &dyn State,
        mut serve: impl FnMut(&mut Ctx<'_, S>) -> anyhow::Result<()>,
    ) -> anyhow::Result<()> {
        if !self.describe {
            serve(&mut Ctx {
                node: self,
                stop: false,
            })?;
        }
        self.ready();
        self.run(&[server], &[HISTORY_REFRESH], |wake, ctx| match wake {
            Wake::Input(_) => serve(ctx),
            Wake::Timer(_) => {
                if let Err(e) = state.update_connections() {
                    let topic = state.topic();
                    ctx.warn(
                        "refresh",
                        format!("{topic}: cannot update connections: {e}"),
                    );
                }
                Ok(())
            }
        })
    }
}

fn request_type_name<Req: ZeroCopySend, Resp: ZeroCopySend>(_: &RequestTopic<Req, Resp>) -> String {
    // SAFETY: `type_name` only returns the derive's string literal.
    let (q, r) = unsafe {
        (
            <Req as ZeroCopySend>::type_name(),
            <Resp as ZeroCopySend>::type_name(),
        )
    };
    format!("{q} -> {r}")
}

/// Stops a node from another thread: see [`Node::stop_handle`].
#[derive(Debug, Clone)]
pub struct StopHandle(Arc<AtomicBool>);

impl StopHandle {
    /// Asks the node to stop, as SIGTERM would.
    pub fn stop(&self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

/// What woke the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// The input at this index of `wakers` has samples (or requests).
    Input(usize),
    /// The timer at this index of `timers` is due.
    Timer(usize),
}

/// What a handler may do to its node while it runs.
pub struct Ctx<'a, S: Transport = ipc::Service> {
    node: &'a mut Node<S>,
    stop: bool,
}

impl<S: Transport> Ctx<'_, S> {
    /// Ends the loop after this wake-up ([`Node::run`] returns `Ok`).
    pub fn stop(&mut self) {
        self.stop = true;
    }

    /// See [`Node::hold`].
    pub fn hold(&mut self, reason: &str) {
        self.node.hold(reason);
    }

    /// See [`Node::resume`].
    pub fn resume(&mut self) {
        self.node.resume();
    }

    /// See [`Node::warn`].
    pub fn warn(&mut self, key: &'static str, message: impl std::fmt::Display) {
        self.node.warn(key, message);
    }
}

/// The iceoryx2 service types a [`Node`] runs on: `ipc::Service` between processes (every
/// binary) and `local::Service` inside one (a wiring test, [`crate::testing::InProcess`]).
/// Wiring written over `S: Transport` runs on both.
pub trait Transport: Service + 'static {
    /// Attaches `listener` to `waitset` (what the two types' listeners share, spelled once).
    ///
    /// # Errors
    /// iceoryx2's refusal.
    fn attach<'w, 'a>(
        waitset: &'w WaitSet<Self>,
        listener: &'a Listener<Self>,
    ) -> Result<WaitSetGuard<'w, 'a, Self>, WaitSetAttachmentError>;
}

macro_rules! transport {
    ($($t:ty),*) => {$(
        impl Transport for $t {
            fn attach<'w, 'a>(
                waitset: &'w WaitSet<Self>,
                listener: &'a Listener<Self>,
            ) -> Result<WaitSetGuard<'w, 'a, Self>, WaitSetAttachmentError> {
                waitset.attach_notification(listener)
            }
        }
    )*};
}
transport!(ipc::Service, local::Service);

/// Something the loop can wait on: an input or a request server.
pub trait Wakeable<S: Transport = ipc::Service> {
    /// The listener to attach.
    fn listener(&self) -> &Listener<S>;
    /// Consumes its pending wake-ups.
    ///
    /// # Errors
    /// [`TransportError::Io`].
    fn drain(&self) -> Result<usize, TransportError>;
    /// The topic, for errors.
    fn topic(&self) -> &str;
}

impl<S: Transport, Req: Debug + ZeroCopySend, Resp: Debug + ZeroCopySend> Wakeable<S>
    for Server<S, Req, Resp>
{
    fn listener(&self) -> &Listener<S> {
        Server::listener(self)
    }
    fn drain(&self) -> Result<usize, TransportError> {
        self.drain_notifications()
    }
    fn topic(&self) -> &str {
        Server::topic(self)
    }
}

/// A recorder's or a viewer's tap wakes the loop as an input does.
impl Wakeable for Box<dyn breadcrumb_interfaces::tap::Tap> {
    fn listener(&self) -> &Listener<ipc::Service> {
        (**self).listener()
    }
    fn drain(&self) -> Result<usize, TransportError> {
        (**self).drain()
    }
    fn topic(&self) -> &str {
        (**self).topic()
    }
}

/// The first slice a journal publisher loans, bytes (it grows to the largest request: a plan
/// request is about 50 kB).
const JOURNAL_INITIAL_BYTES: usize = 4096;

/// A node's journal of its servers' traffic ([`JOURNAL`]).
struct Journal<S: Transport> {
    publisher: Publisher<S, [u8], JournalHeader>,
    service: &'static str,
    sequence: Cell<u64>,
    /// Entries that could not be published (logged, the first and then every hundredth).
    failed: Cell<u64>,
}

impl<S: Transport> Journal<S> {
    /// Publishes one entry; its sequence. A failure is logged, never the server's: the
    /// journal is a record of the traffic, not part of it.
    fn write(
        &self,
        topic: &str,
        type_name: &str,
        kind: JournalKind,
        bytes: &[u8],
        answers: u64,
    ) -> u64 {
        let sequence = self.sequence.get();
        self.sequence.set(sequence + 1);
        let header = JournalHeader {
            stamp_ns: monotonic_now_ns(),
            sequence,
            request_sequence: if kind == JournalKind::Request {
                sequence
            } else {
                answers
            },
            service: wire_text(self.service),
            topic: wire_text(topic),
            type_name: wire_text(type_name),
            kind: kind.into(),
            payload_len: u32::try_from(bytes.len()).unwrap_or(u32::MAX),
        };
        if let Err(e) = self.publisher.publish_slice(header, bytes) {
            let failed = self.failed.get() + 1;
            self.failed.set(failed);
            if failed % 100 == 1 {
                tracing::warn!("{topic}: not journaled ({failed} so far): {e}");
            }
        }
        sequence
    }
}

/// A subscription, counting what it takes for the node's health.
pub struct Input<
    P: ?Sized + Debug + IceoryxSend + 'static,
    H: Debug + ZeroCopySend + Counted + 'static = MessageHeader,
    S: Transport = ipc::Service,
> {
    sub: Subscriber<S, P, H>,
    counter: InputCounter,
}

/// One input's entry in the node's counters.
struct InputCounter {
    index: usize,
    counters: Shared,
}

impl InputCounter {
    fn count(&self, received: u64, dropped: u64) {
        let mut c = self.counters.borrow_mut();
        if let Some((_, n)) = c.inputs.get_mut(self.index) {
            n.received += received;
            n.dropped += dropped;
            if received > 0 {
                n.last_ns = monotonic_now_ns();
            }
        }
    }

    /// A sample refused at the boundary: counted as received, dropped and invalid, its reason
    /// kept for the health and logged at most once per [`REFUSAL_LOG_PERIOD`].
    fn refused(&self, refusal: &Refusal) {
        self.count(1, 1);
        let mut c = self.counters.borrow_mut();
        let due = c
            .refusal_logged
            .is_none_or(|t| t.elapsed() >= REFUSAL_LOG_PERIOD);
        let Some((_, n)) = c.inputs.get_mut(self.index) else {
            return;
        };
        let log = due || n.last_invalid.is_empty();
        if log {
            tracing::warn!("{refusal} ({} refused on this input so far)", n.invalid + 1);
            c.refusal_logged = Some(Instant::now());
        }
        drop(c);
        // The topic is the input's own: the health keeps what and who.
        self.invalid(format!("{}, from {}", refusal.invalid, refusal.peer));
    }

    /// One more invalid sample on this input, `why` its reason in the health.
    fn invalid(&self, why: String) {
        if let Some((_, n)) = self.counters.borrow_mut().inputs.get_mut(self.index) {
            n.invalid += 1;
            n.last_invalid = why;
        }
    }
}

impl<P: ?Sized + Debug + IceoryxSend, H: Debug + ZeroCopySend + Counted, S: Transport> Debug
    for Input<P, H, S>
{
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Input")
            .field("topic", &self.sub.topic())
            .finish_non_exhaustive()
    }
}

impl<P: ?Sized + Debug + IceoryxSend, H: Debug + ZeroCopySend + Counted, S: Transport>
    Input<P, H, S>
{
    /// The subscriber underneath.
    #[must_use]
    pub fn port(&self) -> &Subscriber<S, P, H> {
        &self.sub
    }

    /// Counts a sample the node refused (stale, out of order) as dropped.
    pub fn refuse(&self) {
        self.counter.count(0, 1);
    }

    /// Counts a sample that passed the boundary but that the service cannot take (a NaN
    /// setpoint, a plan whose cell size is no length) as dropped and invalid, `why` kept as the
    /// input's last refusal in the health. The caller logs it (see [`Ctx::warn`]).
    pub fn reject(&self, why: &str) {
        self.counter.count(0, 1);
        self.counter
            .invalid(format!("refused by the service: {why}"));
    }
}

impl<P: ?Sized + Debug + IceoryxSend, H: Debug + ZeroCopySend + Counted, S: Transport> Wakeable<S>
    for Input<P, H, S>
{
    fn listener(&self) -> &Listener<S> {
        self.sub.listener()
    }
    fn drain(&self) -> Result<usize, TransportError> {
        self.sub.drain_notifications()
    }
    fn topic(&self) -> &str {
        self.sub.topic()
    }
}

impl InputCounter {
    /// The next delivery of `receive` that passed the checks; the refused ones on the way are
    /// counted (invalid) and logged.
    fn next_valid<T>(
        &self,
        mut receive: impl FnMut() -> Result<Option<Delivery<T>>, TransportError>,
    ) -> Result<Option<T>, TransportError> {
        while let Some(d) = receive()? {
            match d {
                Delivery::Valid(v) => {
                    self.count(1, 0);
                    return Ok(Some(v));
                }
                Delivery::Refused(r) => self.refused(&r),
            }
        }
        Ok(None)
    }

    /// The newest of `next`'s values; the older ones are counted as dropped.
    fn newest<T>(
        &self,
        mut next: impl FnMut() -> Result<Option<T>, TransportError>,
    ) -> Result<Option<T>, TransportError> {
        let mut newest = None;
        while let Some(v) = next()? {
            if newest.replace(v).is_some() {
                self.count(0, 1);
            }
        }
        Ok(newest)
    }
}

impl<P, H, S> Input<P, H, S>
where
    P: Debug + ZeroCopySend + Validate,
    H: Debug + ZeroCopySend + Counted,
    S: Transport,
{
    /// The oldest buffered sample that passes the checks, if any: a checked copy. Samples
    /// refused at the boundary on the way are counted (invalid, in the health) and logged.
    ///
    /// # Errors
    /// [`TransportError::Io`].
    pub fn receive(&self) -> Result<Option<P>, TransportError> {
        self.counter.next_valid(|| self.sub.receive())
    }

    /// The newest buffered sample that passes the checks; the older ones are counted as
    /// dropped.
    ///
    /// # Errors
    /// [`TransportError::Io`].
    pub fn latest(&self) -> Result<Option<P>, TransportError> {
        self.counter.newest(|| self.receive())
    }
}

impl<T, H, S> Input<[T], H, S>
where
    T: Debug + ZeroCopySend + Validate,
    H: Debug + ZeroCopySend + Counted + SliceHeader<T> + Copy,
    S: Transport,
{
    /// The oldest buffered sample that passes the checks, if any (its header checked against
    /// its elements). Refused samples are counted and logged as for a value input.
    ///
    /// # Errors
    /// [`TransportError::Io`].
    pub fn receive(&self) -> Result<Option<SliceSample<S, T, H>>, TransportError> {
        self.counter.next_valid(|| self.sub.receive())
    }

    /// The newest buffered sample that passes the checks; the older ones are counted as
    /// dropped (a consumer that fell behind works on the newest frame).
    ///
    /// # Errors
    /// [`TransportError::Io`].
    pub fn latest(&self) -> Result<Option<SliceSample<S, T, H>>, TransportError> {
        self.counter.newest(|| self.receive())
    }
}

/// A publisher, counting what it sends for the node's health.
pub struct Output<
    P: ?Sized + Debug + IceoryxSend + 'static,
    H: Debug + ZeroCopySend + Counted + 'static = MessageHeader,
    S: Transport = ipc::Service,
> {
    publisher: Publisher<S, P, H>,
    topic: &'static str,
    counters: Shared,
}

impl<P: ?Sized + Debug + IceoryxSend, H: Debug + ZeroCopySend + Counted, S: Transport> Debug
    for Output<P, H, S>
{
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Output")
            .field("topic", &self.publisher.topic())
            .finish_non_exhaustive()
    }
}

impl<P: ?Sized + Debug + IceoryxSend, H: Debug + ZeroCopySend + Counted, S: Transport>
    Output<P, H, S>
{
    /// The publisher underneath (to loan and write in place, then [`Output::send`]).
    #[must_use]
    pub fn port(&self) -> &Publisher<S, P, H> {
        &self.publisher
    }

    /// Sends a sample loaned from [`Output::port`] and wakes the receivers.
    ///
    /// # Errors
    /// [`TransportError::Io`].
    pub fn send(
        &self,
        sample: iceoryx2::sample_mut::SampleMut<S, P, H>,
    ) -> Result<(), TransportError> {
        self.publisher.send(sample)?;
        self.counters.borrow_mut().published += 1;
        Ok(())
    }
}

impl<P: Debug + ZeroCopySend + Default, H: Debug + ZeroCopySend + Counted + Default, S: Transport>
    Output<P, H, S>
{
    /// Publishes `value` and wakes the receivers.
    ///
    /// # Errors
    /// [`TransportError::Io`].
    pub fn publish(&self, value: P) -> Result<(), TransportError> {
        self.publisher.publish(value)?;
        self.counters.borrow_mut().published += 1;
        Ok(())
    }
}

impl<T: Debug + ZeroCopySend + Copy, H: Debug + ZeroCopySend + Counted + Default, S: Transport>
    Output<[T], H, S>
{
    /// Copies `values` with `header` into a sample, sends it and wakes the receivers.
    ///
    /// # Errors
    /// [`TransportError::Io`].
    pub fn publish_slice(&self, header: H, values: &[T]) -> Result<(), TransportError> {
        self.publisher.publish_slice(header, values)?;
        self.counters.borrow_mut().published += 1;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn describe_is_taken_out_of_the_arguments() {
        let (d, rest) = split_describe(
            ["svc", "--alpha", "1", "--describe"]
                .into_iter()
                .map(OsString::from),
        );
        assert!(d);
        assert_eq!(rest, ["svc", "--alpha", "1"]);
        let (d, rest) = split_describe(["svc"].into_iter().map(OsString::from));
        assert!(!d);
        assert_eq!(rest.len(), 1);
    }
}
