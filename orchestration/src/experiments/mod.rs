//! The measured runs on the simulated world, each starting a built-in graph (or one given) under
//! the runtime's supervisor: `breadcrumb localize` (the loop's accuracy and latency), `demo` (the
//! whole build), `bench` (the loop's latency, piece by piece).

pub(crate) mod bench;
pub(crate) mod built_in;
pub(crate) mod demo;
pub(crate) mod flight;
pub(crate) mod localize;
pub(crate) mod recording;
pub(crate) mod replay;
