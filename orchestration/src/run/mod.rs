//! Running a graph and looking at it: `breadcrumb up`, `status`, `graph check` / `graph dot`,
//! `topics`, over the runtime library (`breadcrumb-runtime`).

pub(crate) mod graph;
pub(crate) mod status;
pub(crate) mod topics;
pub(crate) mod up;
