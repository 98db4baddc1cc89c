//! Every topic of the graph, in one place: its name, payload type and QoS, and the helpers that
//! open it.
//!
//! A topic is an iceoryx2 publish-subscribe service paired with an event service of the same
//! name: the sender notifies after each sample, so a receiver blocks in a
//! [`WaitSet`](iceoryx2::prelude::WaitSet) on its [`Subscriber::listener`] instead of spinning.
//! Request-response services ([`RequestTopic`]) pair the same way, one event service for
//! requests and one for replies.
//!
//! Names are `<namespace>/<topic>`; the [`Namespace`] lets two graphs (two vehicles, or two
//! tests) share a machine without seeing each other.

use core::fmt::Debug;
use core::marker::PhantomData;
use core::time::Duration;

use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::{AllocationStrategy, IceoryxSend, ServiceName, ZeroCopySend};
use iceoryx2::sample::Sample;
use iceoryx2::sample_mut::SampleMut;
use iceoryx2::service::Service;

use crate::layout::{Layout, defined_bytes};
use crate::wire::{Invalid, Validate, checked_copy};

use crate::messages::{
    FrameHeader, FrameTruth, JournalHeader, JournalKind, ManipulatorCommand, ManipulatorReply,
    MarkerMap, MarkerObservations, MarkerReply, MarkerRequest, MissionControl, MissionStatus,
    NodeHealth, ObservationCovariances, PlanAction, PlanHeader, PlanReply, PlanRequest,
    PoseEstimate, SimWorld, VehicleAttitude, VehicleSetpoint, VehicleStatus,
};

/// Failure to open or use a topic; every variant names the topic.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TransportError {
    /// The namespace or topic does not make a valid iceoryx2 service name.
    #[error("invalid service name {name:?}: {detail}")]
    InvalidName {
        /// The name tried.
        name: String,
        /// Why iceoryx2 refused it.
        detail: String,
    },
    /// The service could not be opened or created (for instance: it exists with another payload
    /// type or incompatible QoS).
    #[error("{topic}: cannot open the service: {detail}")]
    Open {
        /// Full service name.
        topic: String,
        /// iceoryx2's error.
        detail: String,
    },
    /// A port (publisher, subscriber, notifier, ...) could not be created.
    #[error("{topic}: cannot create a {port}: {detail}")]
    Port {
        /// Full service name.
        topic: String,
        /// Kind of port.
        port: &'static str,
        /// iceoryx2's error.
        detail: String,
    },
    /// A sample (or a reply) broke its type's invariants: refused.
    #[error(transparent)]
    Invalid(Refusal),
    /// Loaning, sending or notifying failed.
    #[error("{topic}: {operation} failed: {detail}")]
    Io {
        /// Full service name.
        topic: String,
        /// What was attempted.
        operation: &'static str,
        /// iceoryx2's error.
        detail: String,
    },
}

/// Prefix of every service name of one graph.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Namespace(String);

impl Default for Namespace {
    fn default() -> Self {
        Self("breadcrumb".to_owned())
    }
}

/// Longest namespace, characters: its topics' iceoryx2 service names and its run directory must
/// stay within the system's limits (a 300-character one failed with "File name too long").
pub const MAX_NAMESPACE_LEN: usize = 100;

impl Namespace {
    /// A namespace: letters, digits, `_`, `-`, `.` and `/`, not empty, no leading or trailing `/`,
    /// at most [`MAX_NAMESPACE_LEN`] characters.
    ///
    /// # Errors
    /// [`TransportError::InvalidName`].
    pub fn new(name: &str) -> Result<Self, TransportError> {
        let valid_chars = name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.' | '/'));
        if name.is_empty() || !valid_chars || name.starts_with('/') || name.ends_with('/') {
            return Err(TransportError::InvalidName {
                name: name.to_owned(),
                detail: "use letters, digits, '_', '-', '.' and inner '/'".to_owned(),
            });
        }
        if name.len() > MAX_NAMESPACE_LEN {
            return Err(TransportError::InvalidName {
                name: format!("{}...", &name[..16]),
                detail: format!(
                    "a namespace has at most {MAX_NAMESPACE_LEN} characters, this one {}",
                    name.len()
                ),
            });
        }
        Ok(Self(name.to_owned()))
    }

    /// The namespace as text.
    #[must_use]
    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// Full name of `topic` in this namespace.
    #[must_use]
    pub fn qualify(&self, topic: &str) -> String {
        format!("{}/{}", self.0, topic)
    }

    fn service_name(&self, topic: &str) -> Result<ServiceName, TransportError> {
        let full = self.qualify(topic);
        ServiceName::new(&full).map_err(|e| TransportError::InvalidName {
            name: full.clone(),
            detail: format!("{e:?}"),
        })
    }
}

/// Quality of service of a publish-subscribe topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PubSubQos {
    /// Samples a late subscriber receives on connecting (0: none).
    pub history_size: usize,
    /// Samples a subscriber buffers before the overflow policy applies.
    pub subscriber_max_buffer_size: usize,
    /// True: a full buffer drops its oldest sample (sensor data: the newest matters). False: the
    /// publisher is refused instead (nothing may be lost).
    pub safe_overflow: bool,
    /// Most publishers.
    pub max_publishers: usize,
    /// Most subscribers.
    pub max_subscribers: usize,
    /// Longest expected gap between two samples, if the stream is periodic. It is advisory:
    /// receivers use it as their staleness limit; it is not enforced by iceoryx2, so a dead
    /// publisher never makes a receiver's open fail.
    pub expected_period: Option<Duration>,
}

const SENSOR_QOS: PubSubQos = PubSubQos {
    history_size: 0,
    subscriber_max_buffer_size: 4,
    safe_overflow: true,
    max_publishers: 1,
    max_subscribers: 8,
    expected_period: None,
};

const STATE_QOS: PubSubQos = PubSubQos {
    history_size: 1,
    subscriber_max_buffer_size: 4,
    safe_overflow: true,
    max_publishers: 1,
    max_subscribers: 8,
    expected_period: None,
};

/// The user header of every value topic: how many messages its publisher sent (or tried to)
/// before this one (from 0), written by [`Publisher::send`]. A receiver that finds a gap in one
/// publisher's counts knows how many it missed; the recorder counts them, and on a topic of one
/// publisher writes the count as the message's MCAP `sequence`. A restarted publisher counts
/// from 0 again, under a new publisher id. A slice topic's header carries its own numbers (a
/// frame's `seq`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("breadcrumb.MessageHeader.v1")]
pub struct MessageHeader {
    /// Messages the publisher sent before this one.
    pub count: u64,
}

/// A user header the publisher writes its count into ([`MessageHeader`]); a slice topic's
/// header, which carries numbers of its own, takes none.
pub trait Counted {
    /// Writes the publisher's count of the messages it sent before this one.
    fn set_count(&mut self, _count: u64) {}
    /// The publisher's count, if this header carries one.
    fn count(&self) -> Option<u64> {
        None
    }
}

impl Counted for MessageHeader {
    fn set_count(&mut self, count: u64) {
        self.count = count;
    }
    fn count(&self) -> Option<u64> {
        Some(self.count)
    }
}
impl Counted for FrameHeader {}
impl Counted for PlanHeader {}
impl Counted for JournalHeader {}

/// Where a sample came from: its publisher, and the publisher's count if its header carries one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Origin {
    /// The publisher's iceoryx2 id.
    pub publisher: u128,
    /// Messages the publisher sent before this one ([`MessageHeader`]).
    pub count: Option<u64>,
}

/// A publish-subscribe topic carrying `Payload` (a type or a slice `[T]`) with user header
/// `Header`.
#[derive(Debug)]
pub struct Topic<Payload: ?Sized, Header = MessageHeader> {
    /// Name inside the namespace, e.g. `camera/frames`.
    pub name: &'static str,
    /// Its QoS.
    pub qos: PubSubQos,
    _types: PhantomData<fn(&Payload, &Header)>,
}

impl<P: ?Sized, H> Clone for Topic<P, H> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<P: ?Sized, H> Copy for Topic<P, H> {}

impl<P: ?Sized, H> Topic<P, H> {
    /// A topic descriptor.
    #[must_use]
    pub const fn new(name: &'static str, qos: PubSubQos) -> Self {
        Self {
            name,
            qos,
            _types: PhantomData,
        }
    }
}

/// Declares the topic constants, and `with_declared!(callback)`, which calls `callback!` with
/// every topic as `kind NAME` (kind: `value`, `slice` or `request`), in declaration order: a
/// topic is declared here, once, and the registry (with every test and listing that iterates
/// it) is made from that list, without this module knowing it.
macro_rules! topics {
    ($( $(#[$doc:meta])* $kind:ident $name:ident : $ty:ty = $init:expr; )*) => {
        $( $(#[$doc])* pub const $name: $ty = $init; )*

        /// Calls `$callback!` with every topic declared in this module (`kind NAME, ...`).
        macro_rules! with_declared {
            ($callback:ident) => {
                $callback!($( $kind $name ),*)
            };
        }
        pub(crate) use with_declared;
    };
}

topics! {
    /// Camera frames: mono8 pixels as a `[u8]` slice with a [`FrameHeader`]. Frames are written once
    /// into the loaned sample and never copied between services. A subscriber that falls behind
    /// loses its oldest frames, never the newest.
    slice FRAMES: Topic<[u8], FrameHeader> = Topic::new(
        "camera/frames",
        PubSubQos {
            subscriber_max_buffer_size: 2,
            expected_period: Some(Duration::from_millis(500)),
            ..SENSOR_QOS
        },
    );
    /// The ground truth of each frame the `sim` camera renders. Buffered deeper than sensor data:
    /// reports and tests pair every pose with its frame's truth.
    value FRAME_TRUTH: Topic<FrameTruth> = Topic::new(
        "camera/frame_truth",
        PubSubQos {
            subscriber_max_buffer_size: 64,
            ..SENSOR_QOS
        },
    );
    /// Markers detected in a frame.
    value OBSERVATIONS: Topic<MarkerObservations> = Topic::new("detector/observations", SENSOR_QOS);
    /// Predicted covariances of the observations of a frame.
    value COVARIANCES: Topic<ObservationCovariances> = Topic::new("noise/covariances", SENSOR_QOS);
    /// The fused pose. A late subscriber gets the latest one at once.
    value POSE: Topic<PoseEstimate> = Topic::new("fusion/pose", STATE_QOS);
    /// The marker map, published on every change; a late subscriber gets the current map.
    value MARKER_MAP: Topic<MarkerMap> = Topic::new("bookkeeping/marker_map", STATE_QOS);
    /// The vehicle's attitude. Fusion looks up the attitude at each frame's exposure, tens of
    /// milliseconds back: a late subscriber gets the last 320 ms (at 100 Hz), and one starved of the
    /// CPU for a while still finds the samples around a frame.
    value ATTITUDE: Topic<VehicleAttitude> = Topic::new(
        "vehicle/attitude",
        PubSubQos {
            history_size: 32,
            subscriber_max_buffer_size: 32,
            ..SENSOR_QOS
        },
    );
    /// The simulated world's ground truth, published by the simulator as the vehicle moves; a late
    /// subscriber gets the current state at once. Buffered deeper than other states: it comes at
    /// the simulator's 100 Hz, and a recorder that reads on a timer keeps every one.
    value SIM_WORLD: Topic<SimWorld> = Topic::new(
        "sim/world",
        PubSubQos {
            subscriber_max_buffer_size: 16,
            ..STATE_QOS
        },
    );
    /// The assembly plan: `[PlanAction]` with a [`PlanHeader`]. A late subscriber gets the latest;
    /// a subscriber that stops reading loses old plans rather than stalling the planner.
    slice PLAN: Topic<[PlanAction], PlanHeader> = Topic::new(
        "planner/plan",
        PubSubQos {
            subscriber_max_buffer_size: 2,
            ..STATE_QOS
        },
    );
    /// Progress of the mission.
    value MISSION_STATUS: Topic<MissionStatus> = Topic::new("mission/status", STATE_QOS);
    /// The operator's pause, resume and abort, read by the mission (and the vehicle's link, which
    /// takes the vehicle back on resume after the pilot had it).
    value MISSION_CONTROL: Topic<MissionControl> = Topic::new(
        "mission/control",
        PubSubQos {
            // Operators' commands may overlap (an abort typed while a pause waits).
            max_publishers: 8,
            ..STATE_QOS
        },
    );
    /// Setpoints for the vehicle's position controller (the mission commands, the vehicle follows).
    value SETPOINT: Topic<VehicleSetpoint> = Topic::new("vehicle/setpoint", STATE_QOS);
    /// The vehicle's link, armed state, mode and pilot override, as its driver sees them.
    value VEHICLE_STATUS: Topic<VehicleStatus> = Topic::new("vehicle/status", STATE_QOS);
    /// Every node's heartbeat ([`NodeHealth`]), published by the node runtime: one topic, one
    /// publisher per node, read by `breadcrumb status`. A late reader gets each node's last one.
    value HEALTH: Topic<NodeHealth> = Topic::new(
        "node/health",
        PubSubQos {
            history_size: 1,
            subscriber_max_buffer_size: 64,
            safe_overflow: true,
            max_publishers: 32,
            max_subscribers: 8,
            expected_period: Some(Duration::from_secs(1)),
        },
    );
    /// Every request a server took and every reply it sent ([`JournalHeader`] with the payload's
    /// bytes), published by the node runtime: one topic, one publisher per serving node, so a
    /// recorder sees the request-response traffic it cannot subscribe to.
    /// A recorder that subscribes late gets each server's last 8 entries (a plan requested as
    /// the graph starts). Kept small: a plan request's entry is about 50 kB, and each
    /// publisher's shared memory holds every place a subscriber may buffer.
    slice JOURNAL: Topic<[u8], JournalHeader> = Topic::new(
        "node/journal",
        PubSubQos {
            history_size: 8,
            subscriber_max_buffer_size: 8,
            safe_overflow: true,
            max_publishers: 32,
            max_subscribers: 8,
            expected_period: None,
        },
    );
    /// Manipulator commands to the vehicle (the simulator's, or a real one's driver).
    request MANIPULATOR: RequestTopic<ManipulatorCommand, ManipulatorReply> =
        RequestTopic::new("vehicle/manipulator");
    /// Planning requests to the planner service; the plan itself goes out on [`PLAN`].
    request PLAN_REQUESTS: RequestTopic<PlanRequest, PlanReply> =
        RequestTopic::new("planner/requests");
    /// Marker pick-up and put-down requests to the bookkeeping service.
    request MARKER_REQUESTS: RequestTopic<MarkerRequest, MarkerReply> =
        RequestTopic::new("bookkeeping/marker_requests");
}

/// Every publish-subscribe topic's name, for tools that watch the whole graph (`breadcrumb
/// status`).
pub const ALL_TOPIC_NAMES: [&str; 14] = [
    FRAMES.name,
    FRAME_TRUTH.name,
    OBSERVATIONS.name,
    COVARIANCES.name,
    POSE.name,
    MARKER_MAP.name,
    ATTITUDE.name,
    SIM_WORLD.name,
    PLAN.name,
    MISSION_STATUS.name,
    MISSION_CONTROL.name,
    SETPOINT.name,
    VEHICLE_STATUS.name,
    JOURNAL.name,
];

/// A sender: an iceoryx2 publisher and the notifier that wakes the receivers.
#[derive(Debug)]
pub struct Publisher<
    S: Service,
    P: Debug + IceoryxSend + ?Sized + 'static,
    H: Debug + ZeroCopySend + 'static,
> {
    port: iceoryx2::port::publisher::Publisher<S, P, H>,
    notifier: Notifier<S>,
    topic: String,
    /// Messages sent so far ([`Counted`]).
    sent: core::sync::atomic::AtomicU64,
}

/// A receiver: an iceoryx2 subscriber and the listener a WaitSet waits on.
#[derive(Debug)]
pub struct Subscriber<
    S: Service,
    P: Debug + IceoryxSend + ?Sized + 'static,
    H: Debug + ZeroCopySend + 'static,
> {
    port: iceoryx2::port::subscriber::Subscriber<S, P, H>,
    listener: Listener<S>,
    topic: String,
}

/// An opened service with its name, for the ports and the paired event service.
struct Opened<F> {
    service: F,
    name: ServiceName,
    topic: String,
}

fn open_error(topic: &str, e: impl core::fmt::Display) -> TransportError {
    TransportError::Open {
        topic: topic.to_owned(),
        detail: e.to_string(),
    }
}

fn port_error(topic: &str, port: &'static str, e: impl core::fmt::Display) -> TransportError {
    TransportError::Port {
        topic: topic.to_owned(),
        port,
        detail: e.to_string(),
    }
}

fn io_error(topic: &str, operation: &'static str, e: impl core::fmt::Display) -> TransportError {
    TransportError::Io {
        topic: topic.to_owned(),
        operation,
        detail: e.to_string(),
    }
}

/// The event service that wakes the receivers of `name`.
fn event_ports<S: Service>(
    node: &Node<S>,
    name: &ServiceName,
    topic: &str,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<S>, TransportError> {
    node.service_builder(name)
        .event()
        .open_or_create()
        .map_err(|e| open_error(topic, e))
}

fn configure<S: Service, P: Debug + ?Sized + iceoryx2::prelude::IceoryxSend, H>(
    builder: iceoryx2::service::builder::publish_subscribe::Builder<P, H, S>,
    qos: &PubSubQos,
) -> iceoryx2::service::builder::publish_subscribe::Builder<P, H, S>
where
    H: Debug + ZeroCopySend,
{
    builder
        .history_size(qos.history_size)
        .subscriber_max_buffer_size(qos.subscriber_max_buffer_size)
        .enable_safe_overflow(qos.safe_overflow)
        .max_publishers(qos.max_publishers)
        .max_subscribers(qos.max_subscribers)
}

type PubSubFactory<S, P, H> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, P, H>;
type PubSubBuilder<S, P, H> = iceoryx2::service::builder::publish_subscribe::Builder<P, H, S>;
type PublisherPort<S, P, H> = iceoryx2::port::publisher::Publisher<S, P, H>;

/// What sized payloads and slices share; iceoryx2 opens the two through different `impl`s, so
/// the type-specific calls come in as closures.
impl<P: Debug + IceoryxSend + ?Sized + 'static, H: Debug + ZeroCopySend + Default + 'static>
    Topic<P, H>
{
    fn open<S: Service, E: core::fmt::Display>(
        &self,
        node: &Node<S>,
        ns: &Namespace,
        open_or_create: impl FnOnce(PubSubBuilder<S, P, H>) -> Result<PubSubFactory<S, P, H>, E>,
    ) -> Result<Opened<PubSubFactory<S, P, H>>, TransportError> {
        let topic = ns.qualify(self.name);
        let name = ns.service_name(self.name)?;
        let builder = configure(
            node.service_builder(&name)
                .publish_subscribe::<P>()
                .user_header::<H>(),
            &self.qos,
        );
        let service = open_or_create(builder).map_err(|e| open_error(&topic, e))?;
        Ok(Opened {
            service,
            name,
            topic,
        })
    }

    fn make_publisher<S: Service, E: core::fmt::Display>(
        node: &Node<S>,
        opened: &Opened<PubSubFactory<S, P, H>>,
        create: impl FnOnce(&PubSubFactory<S, P, H>) -> Result<PublisherPort<S, P, H>, E>,
    ) -> Result<Publisher<S, P, H>, TransportError> {
        let port =
            create(&opened.service).map_err(|e| port_error(&opened.topic, "publisher", e))?;
        Ok(Publisher {
            port,
            notifier: notifier(node, &opened.name, &opened.topic)?,
            topic: opened.topic.clone(),
            sent: core::sync::atomic::AtomicU64::new(0),
        })
    }

    fn make_subscriber<S: Service>(
        node: &Node<S>,
        opened: &Opened<PubSubFactory<S, P, H>>,
    ) -> Result<Subscriber<S, P, H>, TransportError> {
        let port = opened
            .service
            .subscriber_builder()
            .create()
            .map_err(|e| port_error(&opened.topic, "subscriber", e))?;
        Ok(Subscriber {
            port,
            listener: listener(node, &opened.name, &opened.topic)?,
            topic: opened.topic.clone(),
        })
    }
}

impl<P: Debug + ZeroCopySend + 'static, H: Debug + ZeroCopySend + Default + 'static> Topic<P, H> {
    /// The payload's versioned type name (`breadcrumb.PoseEstimate.v1`), as iceoryx2 matches it.
    #[must_use]
    pub fn type_name(&self) -> &'static str {
        // SAFETY: `type_name` only returns the derive's string literal.
        unsafe { <P as ZeroCopySend>::type_name() }
    }

    /// Opens (creating if needed) the topic and a publisher on it.
    ///
    /// # Errors
    /// [`TransportError`] naming the topic.
    pub fn publisher<S: Service>(
        &self,
        node: &Node<S>,
        ns: &Namespace,
    ) -> Result<Publisher<S, P, H>, TransportError> {
        let opened = self.open(node, ns, |b| b.open_or_create())?;
        Self::make_publisher(node, &opened, |f| f.publisher_builder().create())
    }

    /// Opens (creating if needed) the topic and a subscriber on it.
    ///
    /// # Errors
    /// [`TransportError`] naming the topic.
    pub fn subscriber<S: Service>(
        &self,
        node: &Node<S>,
        ns: &Namespace,
    ) -> Result<Subscriber<S, P, H>, TransportError> {
        let opened = self.open(node, ns, |b| b.open_or_create())?;
        Self::make_subscriber(node, &opened)
    }
}

impl<T: Debug + ZeroCopySend + 'static, H: Debug + ZeroCopySend + Default + 'static> Topic<[T], H> {
    /// The payload's type name: the element's and the user header's (`[u8] + breadcrumb.FrameHeader.v1`).
    #[must_use]
    pub fn type_name(&self) -> String {
        // SAFETY: `type_name` only returns the derive's string literal.
        let (t, h) = unsafe {
            (
                <T as ZeroCopySend>::type_name(),
                <H as ZeroCopySend>::type_name(),
            )
        };
        format!("[{t}] + {h}")
    }

    /// Opens the topic and a publisher whose loans start at `initial_max_len` elements (a
    /// frame's bytes, a plan's actions) and grow by powers of two past that.
    ///
    /// # Errors
    /// [`TransportError`] naming the topic.
    pub fn publisher<S: Service>(
        &self,
        node: &Node<S>,
        ns: &Namespace,
        initial_max_len: usize,
    ) -> Result<Publisher<S, [T], H>, TransportError> {
        let opened = self.open(node, ns, |b| b.open_or_create())?;
        Self::make_publisher(node, &opened, |f| {
            f.publisher_builder()
                .initial_max_slice_len(initial_max_len.max(1))
                .allocation_strategy(AllocationStrategy::PowerOfTwo)
                .create()
        })
    }

    /// Opens the topic and a subscriber on it.
    ///
    /// # Errors
    /// [`TransportError`] naming the topic.
    pub fn subscriber<S: Service>(
        &self,
        node: &Node<S>,
        ns: &Namespace,
    ) -> Result<Subscriber<S, [T], H>, TransportError> {
        let opened = self.open(node, ns, |b| b.open_or_create())?;
        Self::make_subscriber(node, &opened)
    }
}

fn notifier<S: Service>(
    node: &Node<S>,
    name: &ServiceName,
    topic: &str,
) -> Result<Notifier<S>, TransportError> {
    event_ports(node, name, topic)?
        .notifier_builder()
        .create()
        .map_err(|e| port_error(topic, "notifier", e))
}

fn listener<S: Service>(
    node: &Node<S>,
    name: &ServiceName,
    topic: &str,
) -> Result<Listener<S>, TransportError> {
    event_ports(node, name, topic)?
        .listener_builder()
        .create()
        .map_err(|e| port_error(topic, "listener", e))
}

fn drain<S: Service>(listener: &Listener<S>, topic: &str) -> Result<usize, TransportError> {
    let mut n = 0;
    listener
        .try_wait(|_| n += 1)
        .map_err(|e| io_error(topic, "wait", e))?;
    Ok(n)
}

impl<
    S: Service,
    P: Debug + IceoryxSend + ?Sized + 'static,
    H: Debug + ZeroCopySend + Counted + 'static,
> Publisher<S, P, H>
{
    /// The iceoryx2 publisher, to loan samples from and write them in place.
    #[must_use]
    pub fn port(&self) -> &iceoryx2::port::publisher::Publisher<S, P, H> {
        &self.port
    }

    /// Full name of the topic.
    #[must_use]
    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// Hands the topic's history to the subscribers that came since the last send (a state's
    /// publisher calls it now and then, so a late subscriber still gets the state).
    ///
    /// # Errors
    /// [`TransportError::Io`].
    pub fn update_connections(&self) -> Result<(), TransportError> {
        use iceoryx2::port::update_connections::UpdateConnections as _;
        self.port
            .update_connections()
            .map_err(|e| io_error(&self.topic, "update connections", format!("{e:?}")))
    }

    /// Sends a sample written in place and wakes the receivers.
    ///
    /// # Errors
    /// [`TransportError::Io`].
    pub fn send(&self, mut sample: SampleMut<S, P, H>) -> Result<(), TransportError> {
        // A send that fails still takes its number: its receivers see a message missing.
        let count = self
            .sent
            .fetch_add(1, core::sync::atomic::Ordering::Relaxed);
        sample.user_header_mut().set_count(count);
        sample
            .send()
            .map_err(|e| io_error(&self.topic, "send", e))?;
        self.notifier
            .notify()
            .map_err(|e| io_error(&self.topic, "notify", e))?;
        Ok(())
    }
}

impl<
    S: Service,
    P: Debug + ZeroCopySend + 'static,
    H: Debug + ZeroCopySend + Default + Counted + 'static,
> Publisher<S, P, H>
{
    /// Moves `value` into a loaned sample, sends it and wakes the receivers.
    ///
    /// # Errors
    /// [`TransportError::Io`].
    pub fn publish(&self, value: P) -> Result<(), TransportError> {
        let sample = self
            .port
            .loan_uninit()
            .map_err(|e| io_error(&self.topic, "loan", e))?;
        self.send(sample.write_payload(value))
    }
}

impl<
    S: Service,
    T: Debug + ZeroCopySend + Copy + 'static,
    H: Debug + ZeroCopySend + Default + Counted + 'static,
> Publisher<S, [T], H>
{
    /// Copies `values` into a loaned slice with `header`, sends it and wakes the receivers.
    /// Producers of large payloads (frames) loan from [`Publisher::port`] and write in place
    /// instead, then call [`Publisher::send`].
    ///
    /// # Errors
    /// [`TransportError::Io`].
    pub fn publish_slice(&self, header: H, values: &[T]) -> Result<(), TransportError> {
        let mut sample = self
            .port
            .loan_slice_uninit(values.len())
            .map_err(|e| io_error(&self.topic, "loan", e))?;
        *sample.user_header_mut() = header;
        self.send(sample.write_from_slice(values))
    }
}

impl<S: Service, P: Debug + IceoryxSend + ?Sized + 'static, H: Debug + ZeroCopySend + 'static>
    Subscriber<S, P, H>
{
    /// The iceoryx2 subscriber.
    #[must_use]
    pub fn port(&self) -> &iceoryx2::port::subscriber::Subscriber<S, P, H> {
        &self.port
    }

    /// The listener to attach to a WaitSet: it fires when a sample was published.
    #[must_use]
    pub fn listener(&self) -> &Listener<S> {
        &self.listener
    }

    /// Full name of the topic.
    #[must_use]
    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// Consumes the pending wake-ups (call it when the WaitSet fired, before receiving); returns
    /// how many there were.
    ///
    /// # Errors
    /// [`TransportError::Io`].
    pub fn drain_notifications(&self) -> Result<usize, TransportError> {
        drain(&self.listener, &self.topic)
    }
}

impl<
    S: Service,
    P: Debug + ZeroCopySend + Validate + 'static,
    H: Debug + ZeroCopySend + Counted + 'static,
> Subscriber<S, P, H>
{
    /// The oldest buffered sample, if any: a copy of it, checked ([`Validate`]) after it was
    /// copied, so the peer cannot change what was checked; or why it was refused.
    ///
    /// # Errors
    /// [`TransportError::Io`].
    pub fn receive(&self) -> Result<Option<Delivery<P>>, TransportError> {
        Ok(self.receive_from()?.map(|(d, _)| d))
    }

    /// As [`Self::receive`], with where the sample came from.
    ///
    /// # Errors
    /// [`TransportError::Io`].
    pub fn receive_from(&self) -> Result<Option<(Delivery<P>, Origin)>, TransportError> {
        let Some(sample) = self
            .port
            .receive()
            .map_err(|e| io_error(&self.topic, "receive", e))?
        else {
            return Ok(None);
        };
        let checked = checked_copy(sample.payload());
        let origin = Origin {
            publisher: sample.header().publisher_id().value(),
            count: sample.user_header().count(),
        };
        drop(sample);
        Ok(Some((
            match checked {
                Ok(copy) => Delivery::Valid(copy),
                Err(invalid) => Delivery::Refused(Refusal {
                    topic: self.topic.clone(),
                    peer: format!("publisher {:032x}", origin.publisher),
                    invalid,
                }),
            },
            origin,
        )))
    }
}

impl<
    S: Service,
    P: Debug + ZeroCopySend + Validate + 'static,
    H: Debug + ZeroCopySend + Counted + 'static,
> Subscriber<S, P, H>
{
    /// The newest buffered delivery, dropping the older ones (refused or not).
    ///
    /// # Errors
    /// [`TransportError::Io`].
    pub fn latest(&self) -> Result<Option<Delivery<P>>, TransportError> {
        let mut newest = None;
        while let Some(d) = self.receive()? {
            newest = Some(d);
        }
        Ok(newest)
    }
}

impl<S: Service, T, H> Subscriber<S, [T], H>
where
    T: Debug + ZeroCopySend + Validate + 'static,
    H: Debug + ZeroCopySend + SliceHeader<T> + Copy + 'static,
{
    /// The oldest buffered sample, if any, with a checked copy of its header and its elements
    /// checked in place ([`SliceHeader::check_payload`]); or why it was refused. The elements
    /// stay in shared memory (a frame is not copied): a peer that rewrites them after the check
    /// can make them wrong, never unsound, as every field of an element is valid for any bits.
    ///
    /// # Errors
    /// [`TransportError::Io`].
    pub fn receive(&self) -> Result<Option<SliceDelivery<S, T, H>>, TransportError> {
        let Some(sample) = self
            .port
            .receive()
            .map_err(|e| io_error(&self.topic, "receive", e))?
        else {
            return Ok(None);
        };
        let header = *sample.user_header();
        let checked = header
            .validate()
            .map_err(|e| e.within("header"))
            .and_then(|()| header.check_payload(sample.payload()))
            .and_then(|()| crate::wire::validate_all(sample.payload()));
        Ok(Some(match checked {
            Ok(()) => Delivery::Valid(SliceSample { header, sample }),
            Err(invalid) => Delivery::Refused(Refusal {
                topic: self.topic.clone(),
                peer: format!("publisher {:032x}", sample.header().publisher_id().value()),
                invalid,
            }),
        }))
    }
}

/// What a slice topic's receive gives.
pub type SliceDelivery<S, T, H> = Delivery<SliceSample<S, T, H>>;

/// What a receive gives: a sample that passed the checks, or why one did not.
#[derive(Debug)]
pub enum Delivery<T> {
    /// The sample, checked.
    Valid(T),
    /// A sample was taken and refused.
    Refused(Refusal),
}

impl<T> Delivery<T> {
    /// The sample, `None` for a refused one (a consumer that only skips them).
    #[must_use]
    pub fn ok(self) -> Option<T> {
        match self {
            Self::Valid(v) => Some(v),
            Self::Refused(_) => None,
        }
    }

    /// The sample, or the refusal as an error (a test, or a consumer that stops on one).
    ///
    /// # Errors
    /// [`TransportError::Invalid`].
    pub fn valid(self) -> Result<T, TransportError> {
        match self {
            Self::Valid(v) => Ok(v),
            Self::Refused(r) => Err(TransportError::Invalid(r)),
        }
    }
}

/// A sample refused at the boundary: the topic, the peer that sent it and what is wrong.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{topic}: refused a sample from {peer}: {invalid}")]
pub struct Refusal {
    /// Full name of the topic.
    pub topic: String,
    /// The sending port (iceoryx2's publisher or client id).
    pub peer: String,
    /// What is wrong.
    pub invalid: Invalid,
}

/// A slice sample (a camera frame, a plan) that passed the checks: its header as checked (a
/// copy) and the elements in shared memory.
#[derive(Debug)]
pub struct SliceSample<
    S: Service,
    T: Debug + ZeroCopySend + 'static,
    H: Debug + ZeroCopySend + 'static,
> {
    header: H,
    sample: Sample<S, [T], H>,
}

impl<S: Service, T: Debug + ZeroCopySend + 'static, H: Debug + ZeroCopySend + 'static>
    SliceSample<S, T, H>
{
    /// The header, as checked.
    #[must_use]
    pub fn user_header(&self) -> &H {
        &self.header
    }

    /// The elements.
    #[must_use]
    pub fn payload(&self) -> &[T] {
        self.sample.payload()
    }
}

/// The header of a slice topic, checked against its elements.
pub trait SliceHeader<T>: Validate + Counted {
    /// Whether the header describes `payload` (a frame's size, a plan's count).
    ///
    /// # Errors
    /// What does not match.
    fn check_payload(&self, payload: &[T]) -> Result<(), Invalid>;
    /// A header that describes `payload` (a round-trip test's sample).
    fn describing(payload: &[T]) -> Self;
    /// How many elements a payload this header describes holds, exactly (a sender that makes
    /// its samples from bytes, a replay, sends no more than that).
    fn expected_len(&self) -> usize;
}

impl SliceHeader<u8> for FrameHeader {
    fn check_payload(&self, payload: &[u8]) -> Result<(), Invalid> {
        self.validate(payload.len()).map_err(Invalid::new)
    }
    fn describing(payload: &[u8]) -> Self {
        // One row: any length is a frame of that width.
        Self::mono8(0, 0, u32::try_from(payload.len()).unwrap_or(u32::MAX), 1)
    }
    fn expected_len(&self) -> usize {
        self.payload_len()
    }
}

impl SliceHeader<u8> for JournalHeader {
    fn check_payload(&self, payload: &[u8]) -> Result<(), Invalid> {
        if self.payload_len as usize == payload.len() {
            Ok(())
        } else {
            Err(Invalid::new(format!(
                "the header counts {} bytes, the sample holds {}",
                self.payload_len,
                payload.len()
            )))
        }
    }
    fn describing(payload: &[u8]) -> Self {
        Self {
            payload_len: u32::try_from(payload.len()).unwrap_or(u32::MAX),
            ..Self::default()
        }
    }
    fn expected_len(&self) -> usize {
        self.payload_len as usize
    }
}

impl SliceHeader<PlanAction> for PlanHeader {
    fn check_payload(&self, payload: &[PlanAction]) -> Result<(), Invalid> {
        if self.action_count as usize == payload.len() {
            Ok(())
        } else {
            Err(Invalid::new(format!(
                "the header counts {} actions, the sample holds {}",
                self.action_count,
                payload.len()
            )))
        }
    }
    fn describing(payload: &[PlanAction]) -> Self {
        Self {
            action_count: u32::try_from(payload.len()).unwrap_or(u32::MAX),
            ..Self::default()
        }
    }
    fn expected_len(&self) -> usize {
        self.action_count as usize
    }
}

/// Most servers of a request topic: one answers.
pub const REQUEST_MAX_SERVERS: usize = 1;
/// Most clients of a request topic.
pub const REQUEST_MAX_CLIENTS: usize = 8;

/// A request-response service with `Req` requests and `Resp` replies.
#[derive(Debug)]
pub struct RequestTopic<Req, Resp> {
    /// Name inside the namespace.
    pub name: &'static str,
    _types: PhantomData<fn(&Req, &Resp)>,
}

impl<Req, Resp> Clone for RequestTopic<Req, Resp> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<Req, Resp> Copy for RequestTopic<Req, Resp> {}

type RequestFactory<S, Req, Resp> =
    iceoryx2::service::port_factory::request_response::PortFactory<S, Req, (), Resp, ()>;
/// The iceoryx2 client of a [`RequestTopic`].
pub type ClientPort<S, Req, Resp> = iceoryx2::port::client::Client<S, Req, (), Resp, ()>;
type ServerPort<S, Req, Resp> = iceoryx2::port::server::Server<S, Req, (), Resp, ()>;
/// A request sent, awaiting its reply.
pub type Pending<S, Req, Resp> = iceoryx2::pending_response::PendingResponse<S, Req, (), Resp, ()>;
type Active<S, Req, Resp> = iceoryx2::active_request::ActiveRequest<S, Req, (), Resp, ()>;

/// The client side of a [`RequestTopic`].
#[derive(Debug)]
pub struct Client<S: Service, Req: Debug + ZeroCopySend, Resp: Debug + ZeroCopySend> {
    port: ClientPort<S, Req, Resp>,
    request_notifier: Notifier<S>,
    reply_listener: Listener<S>,
    topic: String,
}

/// The server side of a [`RequestTopic`].
pub struct Server<S: Service, Req: Debug + ZeroCopySend, Resp: Debug + ZeroCopySend> {
    port: ServerPort<S, Req, Resp>,
    request_listener: Listener<S>,
    reply_notifier: Notifier<S>,
    topic: String,
    refused: core::cell::Cell<u64>,
    on_request: Option<RequestHook>,
    journal: Option<JournalHook>,
}

/// Called with each request a [`Server`] takes and each reply it sends, with the payload's bytes
/// (padding zeroed) and, for a reply, the journal sequence of its request; returns the entry's
/// sequence (the node runtime publishes them on [`JOURNAL`]).
pub type JournalHook = Box<dyn Fn(JournalKind, &[u8], u64) -> u64>;

/// Called with every request a [`Server`] takes: `None` for one that passed the checks, the
/// refusal for one that did not (the node runtime counts and reports them).
pub type RequestHook = Box<dyn Fn(Option<&Refusal>)>;

impl<S: Service, Req: Debug + ZeroCopySend, Resp: Debug + ZeroCopySend> Debug
    for Server<S, Req, Resp>
{
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Server")
            .field("topic", &self.topic)
            .field("refused", &self.refused.get())
            .finish_non_exhaustive()
    }
}

impl<Req: Debug + ZeroCopySend, Resp: Debug + ZeroCopySend> RequestTopic<Req, Resp> {
    /// The request's and the reply's versioned type names, `request -> reply`.
    #[must_use]
    pub fn type_name(&self) -> String {
        // SAFETY: `type_name` only returns the derive's string literal.
        let (q, r) = unsafe {
            (
                <Req as ZeroCopySend>::type_name(),
                <Resp as ZeroCopySend>::type_name(),
            )
        };
        format!("{q} -> {r}")
    }

    /// A request-response descriptor.
    #[must_use]
    pub const fn new(name: &'static str) -> Self {
        Self {
            name,
            _types: PhantomData,
        }
    }

    fn service<S: Service>(
        &self,
        node: &Node<S>,
        ns: &Namespace,
    ) -> Result<Opened<RequestFactory<S, Req, Resp>>, TransportError> {
        let topic = ns.qualify(self.name);
        let name = ns.service_name(self.name)?;
        let service = node
            .service_builder(&name)
            .request_response::<Req, Resp>()
            .max_active_requests_per_client(4)
            .max_response_buffer_size(2)
            .max_servers(REQUEST_MAX_SERVERS)
            .max_clients(REQUEST_MAX_CLIENTS)
            .open_or_create()
            .map_err(|e| open_error(&topic, e))?;
        Ok(Opened {
            service,
            name,
            topic,
        })
    }

    /// The event service that wakes clients when a reply was sent.
    fn replies_name(&self, ns: &Namespace) -> Result<ServiceName, TransportError> {
        ns.service_name(&format!("{}/replies", self.name))
    }

    /// Opens (creating if needed) the service and a client on it.
    ///
    /// # Errors
    /// [`TransportError`] naming the service.
    pub fn client<S: Service>(
        &self,
        node: &Node<S>,
        ns: &Namespace,
    ) -> Result<Client<S, Req, Resp>, TransportError> {
        let Opened {
            service,
            name: requests,
            topic,
        } = self.service(node, ns)?;
        let replies = self.replies_name(ns)?;
        let port = service
            .client_builder()
            .create()
            .map_err(|e| port_error(&topic, "client", e))?;
        Ok(Client {
            port,
            request_notifier: notifier(node, &requests, &topic)?,
            reply_listener: listener(node, &replies, &topic)?,
            topic,
        })
    }

    /// Opens (creating if needed) the service and its server.
    ///
    /// # Errors
    /// [`TransportError`] naming the service.
    pub fn server<S: Service>(
        &self,
        node: &Node<S>,
        ns: &Namespace,
    ) -> Result<Server<S, Req, Resp>, TransportError> {
        let Opened {
            service,
            name: requests,
            topic,
        } = self.service(node, ns)?;
        let replies = self.replies_name(ns)?;
        let port = service
            .server_builder()
            .create()
            .map_err(|e| port_error(&topic, "server", e))?;
        Ok(Server {
            port,
            request_listener: listener(node, &requests, &topic)?,
            reply_notifier: notifier(node, &replies, &topic)?,
            topic,
            refused: core::cell::Cell::new(0),
            on_request: None,
            journal: None,
        })
    }
}

/// A checked copy of `reply`, or its refusal as an error.
fn checked_reply<S: Service, Resp: Debug + ZeroCopySend + Validate>(
    topic: &str,
    reply: &iceoryx2::response::Response<S, Resp, ()>,
) -> Result<Resp, TransportError> {
    checked_copy(reply.payload()).map_err(|invalid| {
        TransportError::Invalid(Refusal {
            topic: topic.to_owned(),
            peer: format!("server {:032x}", reply.header().server_id().value()),
            invalid,
        })
    })
}

impl<S: Service, Req: Debug + ZeroCopySend, Resp: Debug + ZeroCopySend> Client<S, Req, Resp> {
    /// Sends `request` and wakes the server; the returned handle receives the reply.
    ///
    /// # Errors
    /// [`TransportError::Io`].
    pub fn request(&self, request: Req) -> Result<Pending<S, Req, Resp>, TransportError> {
        let pending = self
            .port
            .send_copy(request)
            .map_err(|e| io_error(&self.topic, "request", e))?;
        self.request_notifier
            .notify()
            .map_err(|e| io_error(&self.topic, "notify", e))?;
        Ok(pending)
    }

    /// The iceoryx2 client, to loan a request and write it in place ([`Client::send`]).
    #[must_use]
    pub fn port(&self) -> &ClientPort<S, Req, Resp> {
        &self.port
    }

    /// Sends a request written in place and wakes the server; the returned handle receives
    /// the reply.
    ///
    /// # Errors
    /// [`TransportError::Io`].
    pub fn send(
        &self,
        request: iceoryx2::request_mut::RequestMut<S, Req, (), Resp, ()>,
    ) -> Result<Pending<S, Req, Resp>, TransportError> {
        let pending = request
            .send()
            .map_err(|e| io_error(&self.topic, "request", e))?;
        self.request_notifier
            .notify()
            .map_err(|e| io_error(&self.topic, "notify", e))?;
        Ok(pending)
    }

    /// Waits up to `timeout` for the reply to `pending`.
    ///
    /// # Errors
    /// [`TransportError::Io`] on a transport failure or when no reply came within `timeout` (the
    /// server is dead or busy).
    pub fn wait_reply(
        &self,
        pending: &Pending<S, Req, Resp>,
        timeout: Duration,
    ) -> Result<Resp, TransportError>
    where
        Resp: Copy + Validate,
    {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            if let Some(reply) = pending
                .receive()
                .map_err(|e| io_error(&self.topic, "receive reply", e))?
            {
                return checked_reply(&self.topic, &reply);
            }
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                return Err(io_error(
                    &self.topic,
                    "wait for reply",
                    format!("no reply within {timeout:?}"),
                ));
            }
            self.reply_listener
                .timed_wait(|_| {}, left)
                .map_err(|e| io_error(&self.topic, "wait for reply", e))?;
        }
    }

    /// [`Client::wait_reply`] for replies that are `Clone` but not `Copy` (a reply carrying a
    /// `StaticString`, such as [`PlanReply`]): waits up to `timeout` for the reply to `pending`
    /// and returns a clone of it.
    ///
    /// # Errors
    /// [`TransportError::Io`] on a transport failure or when no reply came within `timeout` (the
    /// server is dead or busy).
    pub fn wait_reply_cloned(
        &self,
        pending: &Pending<S, Req, Resp>,
        timeout: Duration,
    ) -> Result<Resp, TransportError>
    where
        Resp: Clone + Validate,
    {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            if let Some(reply) = pending
                .receive()
                .map_err(|e| io_error(&self.topic, "receive reply", e))?
            {
                return checked_reply(&self.topic, &reply);
            }
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                return Err(io_error(
                    &self.topic,
                    "wait for reply",
                    format!("no reply within {timeout:?}"),
                ));
            }
            self.reply_listener
                .timed_wait(|_| {}, left)
                .map_err(|e| io_error(&self.topic, "wait for reply", e))?;
        }
    }
}

impl<S: Service, Req: Debug + ZeroCopySend, Resp: Debug + ZeroCopySend> Server<S, Req, Resp> {
    /// Full name of the service.
    #[must_use]
    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// The listener to attach to a WaitSet: it fires when a request arrived.
    #[must_use]
    pub fn listener(&self) -> &Listener<S> {
        &self.request_listener
    }

    /// Consumes the pending wake-ups; returns how many there were.
    ///
    /// # Errors
    /// [`TransportError::Io`].
    pub fn drain_notifications(&self) -> Result<usize, TransportError> {
        drain(&self.request_listener, &self.topic)
    }

    /// Calls `hook` with every request taken from now on.
    pub fn on_request(&mut self, hook: RequestHook) {
        self.on_request = Some(hook);
    }

    /// Journals every request taken and every reply sent from now on through `hook`.
    pub fn journal(&mut self, hook: JournalHook) {
        self.journal = Some(hook);
    }

    /// Requests refused so far.
    #[must_use]
    pub fn refused(&self) -> u64 {
        self.refused.get()
    }

    /// The next pending request that passes the checks ([`Validate`], on a copy), if any. A
    /// request that does not is refused: counted ([`Server::refused`]), handed to the hook,
    /// and left unanswered (its fields cannot be trusted to answer it).
    ///
    /// # Errors
    /// [`TransportError::Io`].
    pub fn receive(&self) -> Result<Option<Request<S, Req, Resp>>, TransportError>
    where
        Req: Validate + Layout,
    {
        loop {
            let Some(active) = self
                .port
                .receive()
                .map_err(|e| io_error(&self.topic, "receive request", e))?
            else {
                return Ok(None);
            };
            match checked_copy(active.payload()) {
                Ok(payload) => {
                    if let Some(hook) = &self.on_request {
                        hook(None);
                    }
                    let journal_sequence = self.journal.as_ref().map_or(0, |journal| {
                        let mut bytes = Vec::new();
                        defined_bytes(&payload, &mut bytes);
                        journal(JournalKind::Request, &bytes, 0)
                    });
                    return Ok(Some(Request {
                        payload,
                        active,
                        journal_sequence,
                    }));
                }
                Err(invalid) => {
                    let refusal = Refusal {
                        topic: self.topic.clone(),
                        peer: format!("client {:032x}", active.header().client_id().value()),
                        invalid,
                    };
                    self.refused.set(self.refused.get() + 1);
                    if let Some(hook) = &self.on_request {
                        hook(Some(&refusal));
                    }
                }
            }
        }
    }

    /// Answers `request` with `reply` and wakes the clients.
    ///
    /// # Errors
    /// [`TransportError::Io`].
    pub fn reply(&self, request: &Request<S, Req, Resp>, reply: Resp) -> Result<(), TransportError>
    where
        Resp: Layout,
    {
        // Journaled once sent: a reply that failed to go is not in the journal.
        let journaled = self.journal.as_ref().map(|_| {
            let mut bytes = Vec::new();
            defined_bytes(&reply, &mut bytes);
            bytes
        });
        request
            .active
            .send_copy(reply)
            .map_err(|e| io_error(&self.topic, "reply", e))?;
        if let (Some(journal), Some(bytes)) = (&self.journal, journaled) {
            journal(JournalKind::Reply, &bytes, request.journal_sequence);
        }
        self.reply_notifier
            .notify()
            .map_err(|e| io_error(&self.topic, "notify", e))?;
        Ok(())
    }
}

/// A request that passed the checks: its payload (a checked copy) and the handle to answer it.
pub struct Request<S: Service, Req: Debug + ZeroCopySend, Resp: Debug + ZeroCopySend> {
    payload: Req,
    active: Active<S, Req, Resp>,
    /// Its entry in the server's journal (0 without one).
    journal_sequence: u64,
}

impl<S: Service, Req: Debug + ZeroCopySend, Resp: Debug + ZeroCopySend> Request<S, Req, Resp> {
    /// The request, as checked.
    #[must_use]
    pub fn payload(&self) -> &Req {
        &self.payload
    }
}

impl<S: Service, Req: Debug + ZeroCopySend, Resp: Debug + ZeroCopySend> Debug
    for Request<S, Req, Resp>
{
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Request")
            .field("payload", &self.payload)
            .finish_non_exhaustive()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::*;
    use iceoryx2::prelude::{CallbackProgression, NodeBuilder, WaitSetBuilder, local};
    use iceoryx2_bb_container::string::StaticString;
    use iceoryx2_bb_container::vector::{StaticVec, Vector};

    fn node() -> Node<local::Service> {
        NodeBuilder::new().create::<local::Service>().unwrap()
    }

    /// A namespace no other test uses.
    fn ns(test: &str) -> Namespace {
        Namespace::new(&format!("test-{}/{test}", std::process::id())).unwrap()
    }

    fn roundtrip<P>(topic: Topic<P>, value: &P, test: &str)
    where
        P: Debug + ZeroCopySend + Clone + PartialEq + Validate + 'static,
    {
        let node = node();
        let ns = ns(test);
        let subscriber = topic.subscriber(&node, &ns).unwrap();
        let publisher = topic.publisher(&node, &ns).unwrap();
        assert_eq!(publisher.topic(), ns.qualify(topic.name));
        publisher.publish(value.clone()).unwrap();
        assert!(
            subscriber.drain_notifications().unwrap() >= 1,
            "receiver woken"
        );
        let sample = subscriber
            .receive()
            .unwrap()
            .expect("a sample")
            .valid()
            .unwrap();
        assert_eq!(&sample, value);
        assert!(subscriber.receive().unwrap().is_none());
    }

    fn observation(id: u32) -> MarkerObservation {
        MarkerObservation {
            id,
            decision_margin: 42.5,
            corners_px: [[1.0, 2.0], [3.0, 4.0], [5.0, 6.0], [7.0, 8.0]],
            position_camera_m: [0.1, -0.2, 1.0],
            orientation_camera: [1.0, 0.0, 0.0, 0.0],
        }
    }

    #[test]
    fn frames_roundtrip_without_copies_and_wake_a_waitset() {
        let node = node();
        let ns = ns("frames");
        let (w, h) = (64_u32, 48_u32);
        let subscriber = FRAMES.subscriber(&node, &ns).unwrap();
        let publisher = FRAMES.publisher(&node, &ns, (w * h) as usize).unwrap();

        let header = FrameHeader::mono8(7, 123_456_789, w, h);
        let mut sample = publisher
            .port()
            .loan_slice_uninit(header.payload_len())
            .unwrap();
        *sample.user_header_mut() = header;
        let sample = sample.write_from_fn(|i| (i % 251) as u8);
        publisher.send(sample).unwrap();

        let waitset = WaitSetBuilder::new().create::<local::Service>().unwrap();
        let guard = waitset.attach_notification(subscriber.listener()).unwrap();
        let mut woken = false;
        waitset
            .wait_and_process_once_with_timeout(
                |id| {
                    woken |= id.has_event_from(&guard);
                    CallbackProgression::Stop
                },
                Duration::from_secs(1),
            )
            .unwrap();
        assert!(woken, "the WaitSet fires on a published frame");
        subscriber.drain_notifications().unwrap();

        let frame = subscriber
            .receive()
            .unwrap()
            .expect("a frame")
            .valid()
            .unwrap();
        assert_eq!(*frame.user_header(), header);
        frame.user_header().validate(frame.payload().len()).unwrap();
        assert!(
            frame
                .payload()
                .iter()
                .enumerate()
                .all(|(i, &b)| b == (i % 251) as u8)
        );
    }

    #[test]
    fn observations_roundtrip() {
        let mut observations = StaticVec::new();
        observations.push(observation(3)).unwrap();
        observations.push(observation(9)).unwrap();
        let value = MarkerObservations {
            frame_seq: 11,
            source_stamp_ns: 99,
            trace: LoopTrace {
                detector: StageSpan {
                    received_ns: 100,
                    done_ns: 900,
                },
                noise: StageSpan {
                    received_ns: 950,
                    done_ns: 990,
                },
                fusion: StageSpan::default(),
            },
            observations,
        };
        roundtrip(OBSERVATIONS, &value, "observations");
    }

    #[test]
    fn covariances_roundtrip() {
        let mut entries = StaticVec::new();
        entries
            .push(PredictedCovariance {
                id: 3,
                usability: Usability::OutOfDomain.into(),
                lambda_max_m2: 1e-5,
                covariance_camera_m2: [[1e-5, 0.0, 0.0], [0.0, 1e-7, 0.0], [0.0, 0.0, 1e-7]],
                certainty: 0.99,
            })
            .unwrap();
        let value = ObservationCovariances {
            frame_seq: 11,
            source_stamp_ns: 99,
            trace: LoopTrace {
                detector: StageSpan {
                    received_ns: 100,
                    done_ns: 900,
                },
                noise: StageSpan {
                    received_ns: 950,
                    done_ns: 990,
                },
                fusion: StageSpan::default(),
            },
            entries,
        };
        roundtrip(COVARIANCES, &value, "covariances");
    }

    #[test]
    fn pose_roundtrip() {
        let mut marker_ids = StaticVec::new();
        marker_ids.push(3).unwrap();
        marker_ids.push(9).unwrap();
        let value = PoseEstimate {
            frame_seq: 11,
            source_stamp_ns: 99,
            trace: LoopTrace {
                detector: StageSpan {
                    received_ns: 100,
                    done_ns: 900,
                },
                noise: StageSpan {
                    received_ns: 950,
                    done_ns: 990,
                },
                fusion: StageSpan::default(),
            },
            status: FusionStatus::Ok.into(),
            position_world_m: [1.0, 2.0, 1.0],
            covariance_world_m2: [[1e-6, 0.0, 0.0], [0.0, 1e-6, 0.0], [0.0, 0.0, 4e-6]],
            certainty: 0.97,
            marker_ids,
        };
        roundtrip(POSE, &value, "pose");
    }

    #[test]
    fn marker_map_roundtrip_and_lookup() {
        let mut markers = StaticVec::new();
        for (id, in_gripper) in [(0, false), (1, true)] {
            markers
                .push(MarkerMapEntry {
                    id,
                    in_gripper: in_gripper.into(),
                    pose: MarkerPose {
                        x_m: 0.2 + f64::from(id),
                        y_m: 0.2,
                        z_m: 0.0,
                        yaw_rad: 0.5,
                    },
                })
                .unwrap();
        }
        let value = MarkerMap {
            epoch: 0x1234_5678_9abc_def0,
            version: 4,
            stamp_ns: 5,
            markers,
        };
        assert!(value.landmark(0).is_some());
        assert!(value.get(1).is_some() && value.landmark(1).is_none());
        assert!(value.get(2).is_none());
        roundtrip(MARKER_MAP, &value, "marker_map");
    }

    #[test]
    fn attitude_roundtrip() {
        let value = VehicleAttitude {
            stamp_ns: 17,
            world_from_vehicle: [0.0, 1.0, 0.0, 0.0],
        };
        roundtrip(ATTITUDE, &value, "attitude");
    }

    #[test]
    fn mission_status_roundtrip() {
        let value = MissionStatus {
            stamp_ns: 1,
            plan_id: 2,
            state: MissionState::HoldingLowCertainty.into(),
            next_action: 3,
            actions_total: 40,
            blocks_placed: 2,
            markers_moved: 1,
            certainty: 0.8,
            required_certainty: 0.92,
            reason: StaticString::try_from("certainty 0.80 < 0.92").unwrap(),
            acknowledged: 17,
        };
        roundtrip(MISSION_STATUS, &value, "mission_status");
    }

    #[test]
    fn plan_roundtrip() {
        let node = node();
        let ns = ns("plan");
        let subscriber = PLAN.subscriber(&node, &ns).unwrap();
        let publisher = PLAN.publisher(&node, &ns, 16).unwrap();
        let actions: Vec<PlanAction> = (0..40)
            .map(|i| PlanAction {
                index: i,
                kind: if i % 3 == 0 {
                    PlanActionKind::MoveMarker.into()
                } else {
                    PlanActionKind::PlaceBlock.into()
                },
                marker_id: i % 2,
                from: [0, 0, 0],
                to: [i as i32, 1, 0],
            })
            .collect();
        let header = PlanHeader {
            plan_id: 77,
            stamp_ns: 1,
            cell_size_m: 0.4,
            coverage_radius_m: 1.5,
            action_count: 40,
        };
        // 40 actions exceed the initial 16: the loan grows.
        publisher.publish_slice(header, &actions).unwrap();
        let plan = subscriber
            .receive()
            .unwrap()
            .expect("a plan")
            .valid()
            .unwrap();
        assert_eq!(*plan.user_header(), header);
        assert_eq!(plan.payload(), actions.as_slice());
    }

    #[test]
    fn marker_requests_roundtrip() {
        let node = node();
        let ns = ns("marker_requests");
        let server = MARKER_REQUESTS.server(&node, &ns).unwrap();
        let client = MARKER_REQUESTS.client(&node, &ns).unwrap();
        let request = MarkerRequest {
            request_id: 5,
            operation: MarkerOperation::PutDown.into(),
            marker_id: 2,
            pose: MarkerPose {
                x_m: 1.0,
                y_m: 2.0,
                z_m: 0.4,
                yaw_rad: 0.0,
            },
        };
        let pending = client.request(request).unwrap();
        assert!(server.drain_notifications().unwrap() >= 1, "server woken");
        let active = server.receive().unwrap().expect("a request");
        assert_eq!(*active.payload(), request);
        let reply = MarkerReply {
            request_id: 5,
            status: MarkerReplyStatus::NotInGripper.into(),
            map_version: 8,
        };
        server.reply(&active, reply).unwrap();
        assert_eq!(
            client.wait_reply(&pending, Duration::from_secs(1)).unwrap(),
            reply
        );
    }

    #[test]
    fn a_missing_reply_times_out_with_the_topic_named() {
        let node = node();
        let ns = ns("no_server");
        let _server = MARKER_REQUESTS.server(&node, &ns).unwrap();
        let client = MARKER_REQUESTS.client(&node, &ns).unwrap();
        let pending = client.request(MarkerRequest::default()).unwrap();
        let err = client
            .wait_reply(&pending, Duration::from_millis(20))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("bookkeeping/marker_requests") && err.contains("no reply"),
            "{err}"
        );
    }

    #[test]
    fn every_payload_has_a_versioned_type_name() {
        use iceoryx2::prelude::ZeroCopySend as Z;
        // SAFETY: `type_name` only returns the derive's string literal.
        let names = unsafe {
            [
                <FrameHeader as Z>::type_name(),
                <MarkerObservation as Z>::type_name(),
                <StageSpan as Z>::type_name(),
                <LoopTrace as Z>::type_name(),
                <MarkerObservations as Z>::type_name(),
                <PredictedCovariance as Z>::type_name(),
                <ObservationCovariances as Z>::type_name(),
                <PoseEstimate as Z>::type_name(),
                <MarkerPose as Z>::type_name(),
                <MarkerMapEntry as Z>::type_name(),
                <MarkerMap as Z>::type_name(),
                <MarkerRequest as Z>::type_name(),
                <MarkerReply as Z>::type_name(),
                <VehicleAttitude as Z>::type_name(),
                <PlanAction as Z>::type_name(),
                <PlanHeader as Z>::type_name(),
                <MissionStatus as Z>::type_name(),
            ]
        };
        for name in names {
            let version = name.rsplit_once(".v").map(|(_, v)| v);
            assert!(
                name.starts_with("breadcrumb.")
                    && version
                        .is_some_and(|v| !v.is_empty() && v.bytes().all(|b| b.is_ascii_digit())),
                "{name}"
            );
        }
    }

    #[test]
    fn bad_namespaces_and_frames_are_refused() {
        assert!(Namespace::new("").is_err());
        assert!(Namespace::new("/abs").is_err());
        assert!(Namespace::new("a b").is_err());
        let h = FrameHeader::mono8(1, 0, 1440, 1080);
        assert!(h.validate(1440 * 1080).is_ok());
        assert!(matches!(
            h.validate(1440 * 1080 - 1),
            Err(FrameError::PayloadTooShort { .. })
        ));
        let narrow = FrameHeader {
            stride_bytes: 100,
            ..h
        };
        assert!(matches!(
            narrow.validate(1 << 24),
            Err(FrameError::StrideTooShort { .. })
        ));
        assert!(matches!(
            FrameHeader::mono8(1, 0, 0, 10).validate(0),
            Err(FrameError::Empty { .. })
        ));
        let err = h.expect_size(640, 480).unwrap_err().to_string();
        assert!(
            err.contains("1440 x 1080") && err.contains("640 x 480"),
            "{err}"
        );
    }
}
