//! An injector on a topic, for a replay: a publisher that sends a sample given as the bytes a
//! [`crate::tap`] handed out (a value's bytes; a slice's header's followed by its elements'),
//! without a line per type ([`crate::registry::TopicInfo::inject`]).
//!
//! The bytes come from a file, so they are checked as a subscriber checks a sample
//! ([`Validate`], a slice header against its elements) before anything is sent: a recording
//! that was cut short or tampered with is refused here, with the reason, and never reaches a
//! consumer. Every payload is valid for any bits (enums and bools travel as codes), so reading
//! bytes into one is sound; only the check says whether it makes sense.

use core::fmt::Debug;
use core::mem::{ManuallyDrop, size_of};

use iceoryx2::prelude::{ZeroCopySend, ipc};

use crate::Namespace;
use crate::topics::{Publisher, SliceHeader, Topic, TransportError};
use crate::wire::{Invalid, Validate, checked_from_bytes, validate_all};

/// Why a sample was not sent.
#[derive(Debug, thiserror::Error)]
pub enum InjectError {
    /// The bytes are not the size of a sample of the topic's type.
    #[error("{topic}: {len} bytes are no sample of it ({expected})")]
    Size {
        /// The topic's name.
        topic: &'static str,
        /// How many bytes were given.
        len: usize,
        /// What a sample's size is.
        expected: String,
    },
    /// The bytes make a sample its subscribers would refuse.
    #[error("{topic}: a sample its subscribers would refuse: {invalid}")]
    Invalid {
        /// The topic's name.
        topic: &'static str,
        /// What is wrong.
        invalid: Invalid,
    },
    /// No sample of that size could be loaned (shared memory exhausted).
    #[error("{topic}: no sample of {len} bytes could be loaned: {why}")]
    Loan {
        /// The topic's name.
        topic: &'static str,
        /// How many bytes were asked for.
        len: usize,
        /// iceoryx2's error.
        why: String,
    },
    /// The transport failed.
    #[error(transparent)]
    Transport(#[from] TransportError),
}

/// A publisher that sends samples given as bytes.
pub trait Inject {
    /// The topic's name inside the namespace.
    fn topic(&self) -> &'static str;

    /// Sends the sample whose bytes are `bytes`.
    ///
    /// # Errors
    /// [`InjectError`]: nothing was sent.
    fn send(&self, bytes: &[u8]) -> Result<(), InjectError>;

    /// Hands the topic's history (the last samples sent, for a topic that keeps some: the
    /// marker map) to subscribers that came since: call it now and then, as a state's
    /// publisher does.
    ///
    /// # Errors
    /// [`TransportError::Io`].
    fn update_connections(&self) -> Result<(), TransportError>;
}

/// A `T` read from the start of `bytes` (at least `size_of::<T>()` of them), never dropped.
fn read<T: ZeroCopySend>(bytes: &[u8]) -> ManuallyDrop<T> {
    debug_assert!(bytes.len() >= size_of::<T>());
    // SAFETY: `bytes` holds `size_of::<T>()` bytes (checked by every caller); a payload type is
    // self-contained and valid for any bits (every enum and bool a code), and the value is
    // never dropped, so a length past a capacity frees nothing.
    ManuallyDrop::new(unsafe { core::ptr::read_unaligned(bytes.as_ptr().cast::<T>()) })
}

struct ValueInject<P: Debug + ZeroCopySend + 'static> {
    topic: &'static str,
    publisher: Publisher<ipc::Service, P, crate::topics::MessageHeader>,
}

impl<P: Debug + ZeroCopySend + Validate + 'static> Inject for ValueInject<P> {
    fn topic(&self) -> &'static str {
        self.topic
    }

    fn update_connections(&self) -> Result<(), TransportError> {
        self.publisher.update_connections()
    }

    fn send(&self, bytes: &[u8]) -> Result<(), InjectError> {
        if bytes.len() != size_of::<P>() {
            return Err(InjectError::Size {
                topic: self.topic,
                len: bytes.len(),
                expected: format!("{} bytes", size_of::<P>()),
            });
        }
        let value = checked_from_bytes::<P>(bytes).map_err(|invalid| InjectError::Invalid {
            topic: self.topic,
            invalid,
        })?;
        let sample = self
            .publisher
            .port()
            .loan_uninit()
            .map_err(|e| InjectError::Loan {
                topic: self.topic,
                len: bytes.len(),
                why: format!("{e:?}"),
            })?;
        // Checked: a value its subscribers take.
        self.publisher.send(sample.write_payload(value))?;
        Ok(())
    }
}

struct SliceInject<T: Debug + ZeroCopySend + 'static, H: Debug + ZeroCopySend + 'static> {
    topic: &'static str,
    publisher: Publisher<ipc::Service, [T], H>,
}

impl<T, H> Inject for SliceInject<T, H>
where
    T: Debug + ZeroCopySend + Validate + Copy + 'static,
    H: Debug + ZeroCopySend + SliceHeader<T> + Default + Copy + 'static,
{
    fn topic(&self) -> &'static str {
        self.topic
    }

    fn update_connections(&self) -> Result<(), TransportError> {
        self.publisher.update_connections()
    }

    fn send(&self, bytes: &[u8]) -> Result<(), InjectError> {
        let (h, t) = (size_of::<H>(), size_of::<T>().max(1));
        if bytes.len() < h || !(bytes.len() - h).is_multiple_of(t) {
            return Err(InjectError::Size {
                topic: self.topic,
                len: bytes.len(),
                expected: format!("a {h}-byte header and {t}-byte elements"),
            });
        }
        let header = *read::<H>(bytes);
        let n = (bytes.len() - h) / t;
        // The header first, and the count it gives: nothing is loaned for a sample that is
        // refused (a tiny file can unpack to a huge one).
        let invalid = |invalid| InjectError::Invalid {
            topic: self.topic,
            invalid,
        };
        header.validate().map_err(|e| invalid(e.within("header")))?;
        if n != header.expected_len() {
            return Err(InjectError::Size {
                topic: self.topic,
                len: bytes.len(),
                expected: format!(
                    "its header describes {} elements, the bytes hold {n}",
                    header.expected_len()
                ),
            });
        }
        let mut sample =
            self.publisher
                .port()
                .loan_slice_uninit(n)
                .map_err(|e| InjectError::Loan {
                    topic: self.topic,
                    len: bytes.len(),
                    why: format!("{e:?}"),
                })?;
        *sample.user_header_mut() = header;
        let elements = &bytes[h..];
        for (i, slot) in sample.payload_mut().iter_mut().enumerate() {
            slot.write(*read::<T>(&elements[i * t..]));
        }
        // SAFETY: every element was written above.
        let sample = unsafe { sample.assume_init() };
        // Checked as a subscriber checks it, in our own memory (no peer writes there).
        header
            .check_payload(sample.payload())
            .and_then(|()| validate_all(sample.payload()))
            .map_err(invalid)?;
        self.publisher.send(sample)?;
        Ok(())
    }
}

/// An injector on the value topic `topic` in `ns`.
///
/// # Errors
/// The publisher not opened.
pub fn value<P>(
    topic: &Topic<P>,
    node: &iceoryx2::node::Node<ipc::Service>,
    ns: &Namespace,
) -> Result<Box<dyn Inject>, TransportError>
where
    P: Debug + ZeroCopySend + Validate + 'static,
{
    Ok(Box::new(ValueInject {
        topic: topic.name,
        publisher: topic.publisher(node, ns)?,
    }))
}

/// An injector on the slice topic `topic` in `ns`.
///
/// # Errors
/// The publisher not opened.
pub fn slice<T, H>(
    topic: &Topic<[T], H>,
    node: &iceoryx2::node::Node<ipc::Service>,
    ns: &Namespace,
) -> Result<Box<dyn Inject>, TransportError>
where
    T: Debug + ZeroCopySend + Validate + Copy + 'static,
    H: Debug + ZeroCopySend + SliceHeader<T> + Default + Copy + 'static,
{
    Ok(Box::new(SliceInject {
        topic: topic.name,
        publisher: topic.publisher(node, ns, 1)?,
    }))
}
