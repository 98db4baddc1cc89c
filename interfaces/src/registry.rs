//! The registry: every topic of the graph, listed once. Whatever lists topics derives from
//! [`registry`]: the type-name and round-trip tests, the `breadcrumb topics` listing (and the
//! README table made from it), the status probes' check.
//!
//! A topic is added by declaring it in the `topics!` block of [`crate::topics`] (its kind,
//! constant, type and QoS), which also registers it; the tests that iterate the registry then
//! hold it to a versioned type name, a round trip and a layout for every payload type.

use core::fmt::Debug;
use core::time::Duration;

use iceoryx2::prelude::{NodeBuilder, ZeroCopySend, ipc, local};

use crate::Namespace;
use crate::layout::{Layout, Shape, TypeLayout};
use crate::topics::{Delivery, PubSubQos, RequestTopic, SliceHeader, Topic};
use crate::wire::Validate;

/// How a registered topic's services are used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TopicKind {
    /// Publish-subscribe of one value a sample.
    PublishSubscribe,
    /// Publish-subscribe of a slice with a user header (frames, plans).
    PublishSubscribeSlice,
    /// Request-response.
    RequestResponse,
}

impl TopicKind {
    /// The name `breadcrumb topics` prints.
    #[must_use]
    pub const fn name(self) -> &'static str {
        match self {
            Self::PublishSubscribe => "publish_subscribe",
            Self::PublishSubscribeSlice => "publish_subscribe_slice",
            Self::RequestResponse => "request_response",
        }
    }
}

/// One registered topic.
#[derive(Debug, Clone)]
pub struct TopicInfo {
    /// Name inside the namespace (`fusion/pose`).
    pub name: &'static str,
    /// How it is used.
    pub kind: TopicKind,
    /// The payload's versioned type name (a slice's element and header; a request's request and
    /// reply).
    pub type_name: String,
    /// Its QoS (publish-subscribe only).
    pub qos: Option<PubSubQos>,
    /// Sends a default payload through the topic in process (`local::Service`) in namespace
    /// `ns` and checks it arrives equal.
    pub roundtrip: fn(&Namespace) -> Result<(), String>,
    /// The layouts of the payload's types: the value; a slice's element and header; a
    /// request's request and reply ([`crate::layout`]).
    pub layouts: fn() -> Vec<TypeLayout>,
    /// A hostile peer on the topic in namespace `ns` ([`crate::hostile`]): publishes samples
    /// (or, on a request topic, sends requests beside the real clients) that break the type's
    /// invariants, one per [`crate::hostile::Breakage`] the type can suffer; how many it sent.
    /// A topic of one publisher needs its producer stopped first.
    pub hostile: fn(&iceoryx2::node::Node<ipc::Service>, &Namespace) -> Result<usize, String>,
    /// A tap on the topic in namespace `ns` for a recorder ([`crate::tap`]); `None` for a
    /// request service, which a third process cannot see.
    pub tap: Option<Tapper>,
    /// An injector on the topic in namespace `ns` for a replay ([`crate::inject`]); `None` for
    /// a request service.
    pub inject: Option<Injector>,
}

/// Opens a [`crate::inject::Inject`] on a topic.
pub type Injector = fn(
    &iceoryx2::node::Node<ipc::Service>,
    &Namespace,
) -> Result<Box<dyn crate::inject::Inject>, crate::topics::TransportError>;

/// Opens a [`crate::tap::Tap`] on a topic.
pub type Tapper = fn(
    &iceoryx2::node::Node<ipc::Service>,
    &Namespace,
) -> Result<Box<dyn crate::tap::Tap>, crate::topics::TransportError>;

pub(crate) fn value_layouts<P: Layout>(_: &Topic<P>) -> Vec<TypeLayout> {
    vec![P::layout()]
}

pub(crate) fn slice_layouts<T: Layout, H: Layout>(_: &Topic<[T], H>) -> Vec<TypeLayout> {
    vec![T::layout(), H::layout()]
}

pub(crate) fn request_layouts<Req: Layout, Resp: Layout>(
    _: &RequestTopic<Req, Resp>,
) -> Vec<TypeLayout> {
    vec![Req::layout(), Resp::layout()]
}

/// The layout of every struct a registered topic carries, once each, by wire type name.
#[must_use]
pub fn layouts() -> Vec<(&'static str, TypeLayout)> {
    let mut out: Vec<(&'static str, TypeLayout)> = Vec::new();
    for t in registry() {
        for l in (t.layouts)() {
            if let Shape::Struct { type_name, .. } = l.shape
                && !out.iter().any(|(n, _)| *n == type_name)
            {
                out.push((type_name, l));
            }
        }
    }
    out
}

fn local_node() -> Result<iceoryx2::node::Node<local::Service>, String> {
    NodeBuilder::new()
        .create::<local::Service>()
        .map_err(|e| format!("{e:?}"))
}

pub(crate) fn roundtrip_value<P>(topic: &Topic<P>, ns: &Namespace) -> Result<(), String>
where
    P: Debug + ZeroCopySend + Default + PartialEq + Validate + 'static,
{
    let node = local_node()?;
    let sub = topic.subscriber(&node, ns).map_err(|e| e.to_string())?;
    let publisher = topic.publisher(&node, ns).map_err(|e| e.to_string())?;
    publisher.publish(P::default()).map_err(|e| e.to_string())?;
    let got = sub.receive().map_err(|e| e.to_string())?;
    match got
        .map(Delivery::valid)
        .transpose()
        .map_err(|e| e.to_string())?
    {
        Some(s) if s == P::default() => Ok(()),
        Some(s) => Err(format!("{}: sent the default, got {s:?}", topic.name)),
        None => Err(format!("{}: nothing arrived", topic.name)),
    }
}

pub(crate) fn roundtrip_slice<T, H>(topic: &Topic<[T], H>, ns: &Namespace) -> Result<(), String>
where
    T: Debug + ZeroCopySend + Default + Copy + PartialEq + Validate + 'static,
    H: Debug + ZeroCopySend + SliceHeader<T> + Default + Copy + PartialEq + 'static,
{
    let node = local_node()?;
    let sub = topic.subscriber(&node, ns).map_err(|e| e.to_string())?;
    let publisher = topic.publisher(&node, ns, 3).map_err(|e| e.to_string())?;
    let values = [T::default(); 3];
    let header = H::describing(&values);
    publisher
        .publish_slice(header, &values)
        .map_err(|e| e.to_string())?;
    let got = sub.receive().map_err(|e| e.to_string())?;
    match got
        .map(Delivery::valid)
        .transpose()
        .map_err(|e| e.to_string())?
    {
        Some(s) if s.payload() == values && *s.user_header() == header => Ok(()),
        Some(s) => Err(format!("{}: got {:?}", topic.name, s.payload())),
        None => Err(format!("{}: nothing arrived", topic.name)),
    }
}

pub(crate) fn roundtrip_request<Req, Resp>(
    topic: &RequestTopic<Req, Resp>,
    ns: &Namespace,
) -> Result<(), String>
where
    Req: Debug + ZeroCopySend + Default + PartialEq + Validate + Layout + 'static,
    Resp: Debug + ZeroCopySend + Default + Clone + PartialEq + Validate + Layout + 'static,
{
    let node = local_node()?;
    let server = topic.server(&node, ns).map_err(|e| e.to_string())?;
    let client = topic.client(&node, ns).map_err(|e| e.to_string())?;
    let pending = client.request(Req::default()).map_err(|e| e.to_string())?;
    let active = server
        .receive()
        .map_err(|e| e.to_string())?
        .ok_or_else(|| format!("{}: no request arrived", topic.name))?;
    if *active.payload() != Req::default() {
        return Err(format!(
            "{}: got request {:?}",
            topic.name,
            active.payload()
        ));
    }
    server
        .reply(&active, Resp::default())
        .map_err(|e| e.to_string())?;
    let reply = client
        .wait_reply_cloned(&pending, Duration::from_secs(1))
        .map_err(|e| e.to_string())?;
    if reply == Resp::default() {
        Ok(())
    } else {
        Err(format!("{}: got reply {reply:?}", topic.name))
    }
}

macro_rules! value {
    ($t:expr) => {
        $crate::registry::TopicInfo {
            name: $t.name,
            kind: $crate::registry::TopicKind::PublishSubscribe,
            type_name: $t.type_name().to_owned(),
            qos: Some($t.qos),
            roundtrip: |ns| $crate::registry::roundtrip_value(&$t, ns),
            layouts: || $crate::registry::value_layouts(&$t),
            hostile: |node, ns| $crate::hostile::send_value(&$t, node, ns),
            tap: Some(|node, ns| $crate::tap::value(&$t, node, ns)),
            inject: Some(|node, ns| $crate::inject::value(&$t, node, ns)),
        }
    };
}

macro_rules! slice {
    ($t:expr) => {
        $crate::registry::TopicInfo {
            name: $t.name,
            kind: $crate::registry::TopicKind::PublishSubscribeSlice,
            type_name: $t.type_name(),
            qos: Some($t.qos),
            roundtrip: |ns| $crate::registry::roundtrip_slice(&$t, ns),
            layouts: || $crate::registry::slice_layouts(&$t),
            hostile: |node, ns| $crate::hostile::send_slice(&$t, node, ns),
            tap: Some(|node, ns| $crate::tap::slice(&$t, node, ns)),
            inject: Some(|node, ns| $crate::inject::slice(&$t, node, ns)),
        }
    };
}

macro_rules! request {
    ($t:expr) => {
        $crate::registry::TopicInfo {
            name: $t.name,
            kind: $crate::registry::TopicKind::RequestResponse,
            type_name: $t.type_name(),
            qos: None,
            roundtrip: |ns| $crate::registry::roundtrip_request(&$t, ns),
            layouts: || $crate::registry::request_layouts(&$t),
            hostile: |node, ns| $crate::hostile::send_request(&$t, node, ns),
            tap: None,
            inject: None,
        }
    };
}

/// The registry's entries of the topics `with_declared!` lists.
macro_rules! entries {
    ($( $kind:ident $name:ident ),*) => {
        vec![$( $kind!(crate::topics::$name) ),*]
    };
}

/// Every topic of the graph: those declared in [`crate::topics`], in their order.
#[must_use]
pub fn registry() -> Vec<TopicInfo> {
    crate::topics::with_declared!(entries)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::topics::HEALTH;

    fn versioned(name: &str) -> bool {
        let version = name.rsplit_once(".v").map(|(_, v)| v);
        name.starts_with("breadcrumb.")
            && version.is_some_and(|v| !v.is_empty() && v.bytes().all(|b| b.is_ascii_digit()))
    }

    #[test]
    fn every_registered_topic_has_versioned_type_names_and_round_trips() {
        let r = registry();
        let mut names: Vec<&str> = r.iter().map(|t| t.name).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), r.len(), "a topic is registered twice");
        for t in &r {
            // Every named type of the payload: `[u8] + breadcrumb.FrameHeader.v1` has one, a
            // request `A -> B` two.
            let typed: Vec<&str> = t
                .type_name
                .split([' ', '[', ']', '+'])
                .filter(|w| !w.is_empty() && *w != "->" && *w != "u8")
                .collect();
            assert!(!typed.is_empty(), "{}: {}", t.name, t.type_name);
            for w in typed {
                assert!(versioned(w), "{}: type {w} has no versioned name", t.name);
            }
            let ns = Namespace::new(&format!("test-{}/registry/{}", std::process::id(), t.name))
                .expect("a valid namespace");
            (t.roundtrip)(&ns).unwrap_or_else(|e| panic!("{}: {e}", t.name));
        }
    }

    #[test]
    fn the_status_probes_watch_every_registered_stream() {
        // `breadcrumb status` counts the rate of every publish-subscribe topic but the health
        // topic, which it reads as the nodes' health instead.
        let streams: Vec<&str> = registry()
            .iter()
            .filter(|t| t.kind != TopicKind::RequestResponse && t.name != HEALTH.name)
            .map(|t| t.name)
            .collect();
        assert_eq!(streams, crate::topics::ALL_TOPIC_NAMES);
    }
}
