//! The vehicle over MAVLink (`breadcrumb-mavlink`), without its transport: the frames and their
//! conversions ([`frames`]), the link's state and the messages it sends and reads ([`link`]), and an open endpoint with its reader ([`transport`]).

pub mod frames;
pub mod link;
pub mod transport;
