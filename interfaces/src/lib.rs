//! The contract between breadcrumb's processes.
//!
//! Every message that crosses a process boundary is defined here, once: its layout
//! (`#[repr(C)]`, fixed size, [`ZeroCopySend`](iceoryx2::prelude::ZeroCopySend)), its explicit
//! versioned type name (`breadcrumb.<Type>.v<N>`, so that moving a type between modules never
//! breaks matching between processes), the topic it travels on and that topic's QoS
//! ([`topics`]). Services open their ports through [`topics`] only, so a name or a buffer size
//! is never spelled twice.
//!
//! Conventions shared by every message:
//! - Lengths in metres (`_m`), covariances in square metres (`_m2`), angles in radians (`_rad`)
//!   unless a name says otherwise, pixels as `_px`.
//! - Stamps are nanoseconds of `CLOCK_MONOTONIC` ([`monotonic_now_ns`]), the same clock in every
//!   process of the machine, so a latency is a subtraction.
//! - Every message derived from a camera frame carries that frame's `source_stamp_ns` and
//!   `frame_seq`, so stale data can be refused and the loop's latency measured end to end.
//! - Matrices are row-major `[[f64; 3]; 3]`.
//! - The world frame has z up; the camera frame is OpenCV's (x right, y down, z along the optical
//!   axis, so a marker's depth is its z).

pub mod files;
pub mod hostile;
pub mod inject;
pub mod layout;
pub mod messages;
pub mod private;
pub mod process;
pub mod registry;
pub mod tap;
pub mod topics;
pub mod wire;

pub use messages::*;
pub use topics::{Namespace, TransportError};

/// Now, in nanoseconds of `CLOCK_MONOTONIC`: the clock of every stamp in the graph.
#[must_use]
pub fn monotonic_now_ns() -> u64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    // tv_sec and tv_nsec of CLOCK_MONOTONIC are never negative.
    (t.tv_sec as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(t.tv_nsec as u64)
}
