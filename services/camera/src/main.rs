//! `breadcrumb-camera` (being written).
fn main() {}
