//! `breadcrumb-bookkeeping` (skeleton; being written).
fn main() {}
