//! The breadcrumb service graph at run time, without the command line: what `breadcrumb up`,
//! `status`, `graph`, `localize`, `demo` and `bench` stand on.
//!
//! - [`graph`]: the graph file (services, binaries, arguments, ports of those that cannot
//!   describe themselves, `after`, restart policies, `extends`), parsed and validated;
//! - [`flow`]: every service's ports (`--describe`, or the file's), the checks made on them
//!   before anything starts, the derived start order, the Graphviz drawing;
//! - [`supervisor`]: starts a checked graph in order, restarts crashed services, stops them all;
//! - [`status`]: the status file of a running graph and its run directory;
//! - [`rates`]: the rate of every topic of a running graph.
//!
//! Dependencies point one way: `supervisor` -> `flow` -> `graph`, and `supervisor` -> `status`.
//!
//! ```
//! use breadcrumb_runtime::flow;
//! use breadcrumb_runtime::graph::{BinarySearch, Graph};
//!
//! // Two stand-ins that cannot describe themselves, so their ports are declared.
//! let text = r#"
//! [[service]]
//! name = "camera"
//! binary = "/bin/sh"
//! ports = { outputs = ["camera/frames"] }
//! [[service]]
//! name = "detector"
//! binary = "/bin/sh"
//! ports = { inputs = ["camera/frames"] }
//! "#;
//! let graph = Graph::parse(text, "graph.toml".as_ref(), &BinarySearch::default())?;
//! let checked = flow::check(&graph)?;
//! // `after` was left out: the detector starts after the camera that feeds it.
//! assert_eq!(checked.graph.services[1].after, ["camera"]);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod flow;
pub mod graph;
pub mod rates;
pub mod reaper;
pub mod status;
pub mod supervisor;
