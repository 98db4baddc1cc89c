//! `breadcrumb graph check FILE` and `breadcrumb graph dot FILE`: a graph file's data flow,
//! from the services' real ports ([`breadcrumb_runtime::flow`]), without starting anything.
//!
//! - `check`: exit 0 and nothing on standard output when the graph is sound (one line
//!   `FILE: ok, N services, M topics` on standard error); otherwise exit 1 and one line per problem on
//!   standard output, each `FILE: what`, naming the service and the topic: a file that cannot
//!   be loaded, a service that cannot describe itself, or a flow that is wrong.
//! - `dot`: the flow as a Graphviz `digraph` on standard output (services as boxes, topics as
//!   ellipses, publisher -> topic -> subscriber, client -> topic -> server, requests dashed);
//!   exit 1 and the problems' lines as `check` prints them when the ports cannot be had. A flow
//!   with problems is still drawn.

use std::path::PathBuf;

use serde_json::Value;

use crate::failure::Failure;
use breadcrumb_runtime::flow::{self, Flow};
use breadcrumb_runtime::graph::Graph;

/// `breadcrumb graph`: look at a graph file's data flow.
#[derive(Debug, clap::Subcommand)]
pub(crate) enum GraphCommand {
    /// Check a graph file before running it: every input produced, no topic with more
    /// producers than it allows, no `after` against the flow. Exit 0, or exit 1 with one line
    /// per problem on standard output.
    Check {
        /// The graph file (TOML).
        #[arg(value_name = "GRAPH.toml")]
        file: PathBuf,
    },
    /// Draw a graph file's data flow as a Graphviz digraph (`| dot -Tsvg > graph.svg`).
    Dot {
        /// The graph file (TOML).
        #[arg(value_name = "GRAPH.toml")]
        file: PathBuf,
    },
}

/// Runs `breadcrumb graph`.
pub(crate) fn run(command: &GraphCommand) -> Result<Value, Failure> {
    // iceoryx2's warnings (no config file: defaults used) are noise here; IOX2_LOG_LEVEL wins.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    match command {
        GraphCommand::Check { file } => {
            let graph = Graph::load(file).map_err(|e| Failure::Problems(vec![e.to_string()]))?;
            let checked = flow::check(&graph).map_err(|e| Failure::Problems(e.lines()))?;
            eprintln!(
                "{}: ok, {} services, {} topics",
                file.display(),
                checked.graph.services.len(),
                checked.flow.topic_count()
            );
            Ok(Value::Null)
        }
        GraphCommand::Dot { file } => {
            let graph = Graph::load(file).map_err(|e| Failure::Problems(vec![e.to_string()]))?;
            let flow = Flow::of(&graph).map_err(|problems| {
                Failure::Problems(
                    flow::CheckError {
                        path: graph.path.display().to_string(),
                        problems,
                    }
                    .lines(),
                )
            })?;
            let title = file.file_name().map_or_else(
                || file.display().to_string(),
                |n| n.to_string_lossy().into_owned(),
            );
            Ok(Value::String(flow.dot(&title)))
        }
    }
}
