//! `breadcrumb-detector` (being written).
fn main() {}
