//! The vehicle over MAVLink (`breadcrumb-mavlink`), without its transport: the frames and their
//! conversions ([`frames`]), the link's state and the messages it sends and reads ([`link`]).

pub mod frames;
pub mod link;
