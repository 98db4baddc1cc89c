//! A tap on a topic, for a recorder: a subscriber that hands out each sample that passes the
//! boundary's checks as its bytes in memory ([`crate::layout::defined_bytes`]: every field bit
//! for bit, padding and unused places zero) with the sample's own stamp, without a line per
//! type ([`crate::registry::TopicInfo::tap`]).
//!
//! A value's bytes are the value's; a slice sample's are its header's followed by its
//! elements'. A refused sample is handed out as its [`Refusal`], so the recorder counts and
//! reports what it did not record.

use core::fmt::Debug;

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::{ZeroCopySend, ipc};

use crate::Namespace;
use crate::layout::{Layout, TypeLayout, defined_bytes, extend_defined, read_u64_field};
use crate::topics::{
    Delivery, MessageHeader, Origin, Refusal, SliceHeader, Subscriber, Topic, TransportError,
};
use crate::wire::Validate;

/// The fields a sample's own stamp is read from, the first one it has: when it was made
/// (`stamp_ns`), or when the frame it comes from was (`source_stamp_ns`). Monotonic
/// nanoseconds ([`crate::monotonic_now_ns`]).
pub const STAMP_FIELDS: [&str; 2] = ["stamp_ns", "source_stamp_ns"];

/// What a tap took from its topic.
#[derive(Debug)]
pub enum Tapped {
    /// A sample that passed the checks: its bytes are in the caller's buffer.
    Sample {
        /// Its own stamp ([`STAMP_FIELDS`]), if its type has one.
        stamp_ns: Option<u64>,
        /// Its publisher and the publisher's count ([`crate::topics::MessageHeader`]), on a
        /// value topic.
        origin: Option<Origin>,
    },
    /// A sample refused at the boundary (nothing in the buffer).
    Refused {
        /// Why.
        refusal: Refusal,
        /// Its publisher and the publisher's count, on a value topic.
        origin: Option<Origin>,
    },
}

/// A subscriber that hands out samples as bytes.
pub trait Tap {
    /// The topic's name inside the namespace.
    fn topic(&self) -> &'static str;

    /// The oldest buffered sample, its bytes into `out` (replacing what it held).
    ///
    /// # Errors
    /// [`TransportError::Io`].
    fn next(&self, out: &mut Vec<u8>) -> Result<Option<Tapped>, TransportError>;

    /// The oldest buffered sample taken and checked as [`Tap::next`] does, its bytes not copied
    /// (a sample a decimating recorder leaves out); its stamp is not read.
    ///
    /// # Errors
    /// [`TransportError::Io`].
    fn skip(&self) -> Result<Option<Tapped>, TransportError>;

    /// The listener a WaitSet waits on for the topic's samples.
    fn listener(&self) -> &Listener<ipc::Service>;

    /// Consumes the pending wake-ups; how many there were.
    ///
    /// # Errors
    /// [`TransportError::Io`].
    fn drain(&self) -> Result<usize, TransportError>;
}

/// The stamp of a value of `layout` from its bytes.
fn stamp_of(layout: &TypeLayout, bytes: &[u8]) -> Option<u64> {
    STAMP_FIELDS
        .iter()
        .find_map(|f| read_u64_field(layout, f, bytes))
}

struct ValueTap<P: Debug + ZeroCopySend + 'static> {
    topic: &'static str,
    sub: Subscriber<ipc::Service, P, MessageHeader>,
    layout: TypeLayout,
}

impl<P: Debug + ZeroCopySend + Validate + Layout + 'static> Tap for ValueTap<P> {
    fn topic(&self) -> &'static str {
        self.topic
    }

    fn listener(&self) -> &Listener<ipc::Service> {
        self.sub.listener()
    }

    fn drain(&self) -> Result<usize, TransportError> {
        self.sub.drain_notifications()
    }

    fn next(&self, out: &mut Vec<u8>) -> Result<Option<Tapped>, TransportError> {
        Ok(self.sub.receive_from()?.map(|(d, origin)| match d {
            Delivery::Valid(v) => {
                defined_bytes(&v, out);
                Tapped::Sample {
                    stamp_ns: stamp_of(&self.layout, out),
                    origin: Some(origin),
                }
            }
            Delivery::Refused(refusal) => Tapped::Refused {
                refusal,
                origin: Some(origin),
            },
        }))
    }

    fn skip(&self) -> Result<Option<Tapped>, TransportError> {
        Ok(self
            .sub
            .receive_from()?
            .map(|(d, origin)| skipped(d, Some(origin))))
    }
}

/// What a skipped delivery was.
fn skipped<T>(d: Delivery<T>, origin: Option<Origin>) -> Tapped {
    match d {
        Delivery::Valid(_) => Tapped::Sample {
            stamp_ns: None,
            origin,
        },
        Delivery::Refused(refusal) => Tapped::Refused { refusal, origin },
    }
}

struct SliceTap<T: Debug + ZeroCopySend + 'static, H: Debug + ZeroCopySend + 'static> {
    topic: &'static str,
    sub: Subscriber<ipc::Service, [T], H>,
    header: TypeLayout,
}

impl<T, H> Tap for SliceTap<T, H>
where
    T: Debug + ZeroCopySend + Validate + Layout + 'static,
    H: Debug + ZeroCopySend + SliceHeader<T> + Layout + Default + Copy + 'static,
{
    fn topic(&self) -> &'static str {
        self.topic
    }

    fn listener(&self) -> &Listener<ipc::Service> {
        self.sub.listener()
    }

    fn drain(&self) -> Result<usize, TransportError> {
        self.sub.drain_notifications()
    }

    fn next(&self, out: &mut Vec<u8>) -> Result<Option<Tapped>, TransportError> {
        Ok(self.sub.receive()?.map(|d| match d {
            Delivery::Valid(s) => {
                defined_bytes(s.user_header(), out);
                let stamp_ns = stamp_of(&self.header, out);
                extend_defined(s.payload(), out);
                Tapped::Sample {
                    stamp_ns,
                    origin: None,
                }
            }
            Delivery::Refused(refusal) => Tapped::Refused {
                refusal,
                origin: None,
            },
        }))
    }

    fn skip(&self) -> Result<Option<Tapped>, TransportError> {
        Ok(self.sub.receive()?.map(|d| skipped(d, None)))
    }
}

/// A tap on the value topic `topic` in `ns`.
///
/// # Errors
/// The subscriber not opened.
pub fn value<P>(
    topic: &Topic<P>,
    node: &iceoryx2::node::Node<ipc::Service>,
    ns: &Namespace,
) -> Result<Box<dyn Tap>, TransportError>
where
    P: Debug + ZeroCopySend + Validate + Layout + 'static,
{
    Ok(Box::new(ValueTap {
        topic: topic.name,
        sub: topic.subscriber(node, ns)?,
        layout: P::layout(),
    }))
}

/// A tap on the slice topic `topic` in `ns`.
///
/// # Errors
/// The subscriber not opened.
pub fn slice<T, H>(
    topic: &Topic<[T], H>,
    node: &iceoryx2::node::Node<ipc::Service>,
    ns: &Namespace,
) -> Result<Box<dyn Tap>, TransportError>
where
    T: Debug + ZeroCopySend + Validate + Layout + 'static,
    H: Debug + ZeroCopySend + SliceHeader<T> + Layout + Default + Copy + 'static,
{
    Ok(Box::new(SliceTap {
        topic: topic.name,
        sub: topic.subscriber(node, ns)?,
        header: H::layout(),
    }))
}
