//! `breadcrumb-sim` (being written).
fn main() {}
