//! Measurements shared by the criterion benches and `breadcrumb bench`: the transport hop
//! ([`transport`], its ends pinned by [`placement`]) and the rendered frames the detection stage is timed on ([`frames`]).

pub mod frames;
pub mod placement;
pub mod transport;
