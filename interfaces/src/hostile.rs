//! A hostile peer, for drills and tests: samples and requests that break their types'
//! invariants, sent on any registered topic ([`crate::registry::TopicInfo::hostile`]).
//!
//! A same-user process can publish anything on a topic whose producer it has replaced, and
//! send any request beside the real clients. This module is that process, written from the
//! payloads' layouts ([`crate::layout`]) so every topic is covered without a line per type:
//!
//! - [`Breakage::Codes`]: every enum and bool code `0xFFFF_FFFF`;
//! - [`Breakage::Counts`]: every vector and string length one past its capacity (a slice
//!   topic's header describing another payload than the one sent);
//! - [`Breakage::NonFinite`]: every floating-point number NaN (not refused at the boundary: a
//!   number is any number there; the stages that cannot take one refuse it).
//!
//! (Codes and floats inside a vector are broken in its first element, the vector given a length
//! of one.) The broken bytes are written into the loaned sample in shared memory and never
//! become a Rust value here (a vector whose length exceeds its capacity must not be dropped).
//! The publisher stays open [`LINGER`] after the last sample, so a subscriber that polls (the
//! camera takes the newest world once a frame) finds them before it goes.

use core::fmt::Debug;
use core::mem::MaybeUninit;

use iceoryx2::prelude::ZeroCopySend;

use crate::Namespace;
use crate::layout::{Layout, Shape, TypeLayout};
use crate::topics::{RequestTopic, SliceHeader, Topic};

/// How long a hostile publisher stays open after its last sample.
pub const LINGER: core::time::Duration = core::time::Duration::from_millis(300);

/// What a hostile sample breaks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Breakage {
    /// Enum and bool codes out of range.
    Codes,
    /// Vector and string lengths past their capacities; a slice header against its payload.
    Counts,
    /// Every float NaN.
    NonFinite,
}

impl Breakage {
    /// All of them, in the order [`crate::registry::TopicInfo::hostile`] sends them.
    pub const ALL: [Self; 3] = [Self::Codes, Self::Counts, Self::NonFinite];
}

/// Writes `breakage` into the bytes of a value of `layout` at `at`; how many fields it broke.
///
/// # Safety
/// `at` points to `layout.size` writable bytes holding a value of that layout.
unsafe fn patch(layout: &TypeLayout, at: *mut u8, breakage: Breakage) -> usize {
    // SAFETY (every write): the offsets come from the compiler's layout of the value at `at`.
    unsafe {
        match (&layout.shape, breakage) {
            (Shape::Enum { .. }, Breakage::Codes) => {
                at.cast::<u32>().write_unaligned(u32::MAX);
                1
            }
            (
                Shape::Vec {
                    capacity,
                    len_offset,
                    ..
                }
                | Shape::String {
                    capacity,
                    len_offset,
                },
                Breakage::Counts,
            ) => {
                at.add(*len_offset)
                    .cast::<u64>()
                    .write_unaligned(*capacity as u64 + 1);
                1
            }
            (Shape::Scalar { name: "f64" }, Breakage::NonFinite) => {
                at.cast::<f64>().write_unaligned(f64::NAN);
                1
            }
            (Shape::Scalar { name: "f32" }, Breakage::NonFinite) => {
                at.cast::<f32>().write_unaligned(f32::NAN);
                1
            }
            // Codes and floats inside a vector: its first element broken, and a length of one.
            (
                Shape::Vec {
                    element,
                    capacity,
                    len_offset,
                },
                _,
            ) if *capacity > 0 => {
                // The element's bytes are not initialised by the vector's default: zeros (a
                // number 0, a code 0) first, so the sample is the same every run.
                at.write_bytes(0, element.size);
                let broke = patch(element, at, breakage);
                if broke > 0 {
                    at.add(*len_offset).cast::<u64>().write_unaligned(1);
                }
                broke
            }
            (Shape::Struct { fields, .. }, _) => fields
                .iter()
                .map(|f| patch(&f.layout, at.add(f.offset), breakage))
                .sum(),
            (Shape::Array { element, len }, _) => (0..*len)
                .map(|i| patch(element, at.add(i * element.size), breakage))
                .sum(),
            _ => 0,
        }
    }
}

/// A default `P` with `breakage` written into it, in `slot`; how many fields it broke.
fn write_broken<P: Layout + Default>(slot: &mut MaybeUninit<P>, breakage: Breakage) -> usize {
    slot.write(P::default());
    // SAFETY: `slot` holds a `P`, whose layout this is.
    unsafe { patch(&P::layout(), slot.as_mut_ptr().cast::<u8>(), breakage) }
}

pub(crate) fn send_value<P>(
    topic: &Topic<P>,
    node: &iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>,
    ns: &Namespace,
) -> Result<usize, String>
where
    P: Debug + ZeroCopySend + Default + Layout + 'static,
{
    let publisher = topic.publisher(node, ns).map_err(|e| e.to_string())?;
    each_breakage(|breakage| {
        let mut sample = publisher
            .port()
            .loan_uninit()
            .map_err(|e| format!("{}: loan: {e:?}", topic.name))?;
        if write_broken(sample.payload_mut(), breakage) == 0 {
            return Ok(false); // nothing of this kind in the type; the default is not sent
        }
        // SAFETY: the payload was written (a default, then bytes patched in place).
        let sample = unsafe { sample.assume_init() };
        publisher.send(sample).map_err(|e| e.to_string())?;
        Ok(true)
    })
}

/// Calls `send_one` with every [`Breakage`] (true: it sent something), then keeps the caller's
/// port open [`LINGER`]; how many it sent.
fn each_breakage(
    mut send_one: impl FnMut(Breakage) -> Result<bool, String>,
) -> Result<usize, String> {
    let mut sent = 0;
    for breakage in Breakage::ALL {
        if send_one(breakage)? {
            sent += 1;
        }
    }
    std::thread::sleep(LINGER);
    Ok(sent)
}

pub(crate) fn send_slice<T, H>(
    topic: &Topic<[T], H>,
    node: &iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>,
    ns: &Namespace,
) -> Result<usize, String>
where
    T: Debug + ZeroCopySend + Default + Copy + 'static,
    H: Debug + ZeroCopySend + SliceHeader<T> + Default + Copy + Layout + 'static,
{
    let publisher = topic.publisher(node, ns, 4).map_err(|e| e.to_string())?;
    each_breakage(|breakage| {
        let values = [T::default(); 3];
        let mut header = MaybeUninit::new(H::describing(&values));
        // SAFETY: `header` holds an `H`, whose layout this is.
        let broke = unsafe { patch(&H::layout(), header.as_mut_ptr().cast::<u8>(), breakage) };
        // Counts: a header that describes three values, sent with one.
        let len = if breakage == Breakage::Counts { 1 } else { 3 };
        if broke == 0 && breakage != Breakage::Counts {
            return Ok(false);
        }
        let mut sample = publisher
            .port()
            .loan_slice_uninit(len)
            .map_err(|e| format!("{}: loan: {e:?}", topic.name))?;
        // SAFETY: a header of plain numbers and codes: any bytes are a value of it, and it has
        // no destructor; the broken one lives only in shared memory from here on.
        *sample.user_header_mut() = unsafe { header.assume_init() };
        let sample = sample.write_from_slice(&values[..len]);
        publisher.send(sample).map_err(|e| e.to_string())?;
        Ok(true)
    })
}

pub(crate) fn send_request<Req, Resp>(
    topic: &RequestTopic<Req, Resp>,
    node: &iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>,
    ns: &Namespace,
) -> Result<usize, String>
where
    Req: Debug + ZeroCopySend + Default + Layout + 'static,
    Resp: Debug + ZeroCopySend + 'static,
{
    let client = topic.client(node, ns).map_err(|e| e.to_string())?;
    each_breakage(|breakage| {
        let mut request = client
            .port()
            .loan_uninit()
            .map_err(|e| format!("{}: loan: {e:?}", topic.name))?;
        if write_broken(request.payload_mut(), breakage) == 0 {
            return Ok(false);
        }
        // SAFETY: the payload was written (a default, then bytes patched in place).
        let request = unsafe { request.assume_init() };
        // The reply (a refusal) is not awaited: a hostile client need not read it.
        let _pending = client.send(request).map_err(|e| e.to_string())?;
        Ok(true)
    })
}
