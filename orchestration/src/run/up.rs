//! `breadcrumb up GRAPH.toml`: runs a graph until SIGINT or SIGTERM.
//!
//! Prints one JSON line once every service is ready, `{"namespace", "run_dir", "status_file",
//! "cpu_latency_us", "services": [{"name", "pid"}]}` (`cpu_latency_us`: the graph's CPU latency
//! request if it is in force, else null), then blocks; on SIGINT or SIGTERM it stops the services in
//! reverse order and prints a second line with their final states, `{"namespace", "stopped":
//! true, "services": [{"name", "state", "restarts", "last_exit"}]}`. The services' own output
//! and the supervisor's log go to standard error.

use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use breadcrumb_interfaces::Namespace;
use serde_json::{Value, json};
use signal_hook::consts::{SIGINT, SIGTERM};
use signal_hook::iterator::Signals;

use crate::failure::Failure;
use breadcrumb_runtime::graph::Graph;
use breadcrumb_runtime::supervisor::{self, SupervisorError, SupervisorOptions};

/// `breadcrumb up`: start a graph of services and supervise it.
#[derive(Debug, clap::Args)]
pub(crate) struct UpArgs {
    /// The graph file (TOML): services, binaries, arguments, order, restart policy.
    #[arg(value_name = "GRAPH.toml")]
    graph: PathBuf,
    /// The namespace of the graph's topics; overrides the graph file's (default `breadcrumb`).
    #[arg(long, value_name = "NS", value_parser = crate::args::namespace)]
    namespace: Option<Namespace>,
    /// A service's log filter, over the graph's `log = "..."` (repeatable): `fusion=debug`,
    /// `camera=warn,breadcrumb_camera=trace` (the filter is `tracing`'s `EnvFilter` syntax).
    #[arg(long = "log", value_name = "SERVICE=FILTER", value_parser = log_arg)]
    log: Vec<(String, String)>,
}

fn log_arg(s: &str) -> Result<(String, String), String> {
    match s.split_once('=') {
        Some((service, filter)) if !service.is_empty() && !filter.trim().is_empty() => {
            Ok((service.to_owned(), filter.to_owned()))
        }
        _ => Err(format!("{s:?}: expected SERVICE=FILTER, e.g. fusion=debug")),
    }
}

/// Runs `breadcrumb up`.
pub(crate) fn run(args: &UpArgs) -> Result<Value, Failure> {
    // iceoryx2's warnings (no config file: defaults used) are noise here; IOX2_LOG_LEVEL wins.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let graph = Graph::load(&args.graph).map_err(|e| Failure::Usage(e.to_string()))?;
    let namespace = args
        .namespace
        .clone()
        .or_else(|| graph.namespace.clone())
        .unwrap_or_default();
    let mut options = SupervisorOptions::for_namespace(namespace).map_err(|e| {
        if let SupervisorError::NotPrivate(why) = e {
            Failure::Run(why) // the directory, not the argument, is at fault
        } else if args.namespace.is_some() {
            Failure::bad("--namespace", e)
        } else {
            Failure::Usage(format!("{}: {e}", args.graph.display()))
        }
    })?;

    for (service, filter) in &args.log {
        if !graph.services.iter().any(|s| &s.name == service) {
            return Err(Failure::bad(
                "--log",
                format!(
                    "{}: no service {service:?} in the graph",
                    args.graph.display()
                ),
            ));
        }
        options.log_filters.insert(service.clone(), filter.clone());
    }
    // Before any child exists: a signal during the start stops what was started.
    let cancel = Arc::new(AtomicBool::new(false));
    let mut signals = Signals::new([SIGINT, SIGTERM])
        .map_err(|e| Failure::Run(format!("cannot handle SIGINT and SIGTERM: {e}")))?;
    for sig in [SIGINT, SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&cancel))
            .map_err(|e| Failure::Run(format!("cannot handle SIGINT and SIGTERM: {e}")))?;
    }
    options.cancel = Some(cancel);

    let running = supervisor::start(&graph, &options).map_err(|e| match e {
        // A graph whose flow is wrong is bad input, like a cycle of `after`s; a binary that
        // cannot describe itself is a failure of the work.
        supervisor::SupervisorError::Check(c) if !c.is_describe() => Failure::Usage(c.to_string()),
        e => Failure::Run(e.to_string()),
    })?;
    let services: Vec<Value> = running
        .services()
        .iter()
        .map(|s| json!({"name": s.name, "pid": s.pid}))
        .collect();
    let ready = json!({
        "namespace": running.namespace().as_str(),
        "graph": std::path::absolute(&graph.path)
            .unwrap_or_else(|_| graph.path.clone())
            .display()
            .to_string(),
        "run_dir": running.run_dir().display().to_string(),
        "status_file": running.status_file().map(|p| p.display().to_string()),
        "cpu_latency_us": running.cpu_latency_us(),
        "services": services,
    });
    {
        let mut out = std::io::stdout().lock();
        // A reader that went away does not stop the graph.
        let _ = writeln!(out, "{ready}");
        let _ = out.flush();
    }

    let signal = signals.forever().next();
    let name = match signal {
        Some(SIGINT) => "SIGINT",
        Some(SIGTERM) => "SIGTERM",
        _ => "a signal",
    };
    {
        let mut err = std::io::stderr().lock();
        let _ = writeln!(err, "[supervisor] {name}: stopping the graph");
    }
    let namespace = running.namespace().as_str().to_owned();
    let stopped: Vec<Value> = running
        .shutdown()
        .iter()
        .map(|s| {
            json!({
                "name": s.name,
                "state": s.state,
                "restarts": s.restarts,
                "last_exit": s.last_exit,
            })
        })
        .collect();
    Ok(json!({"namespace": namespace, "stopped": true, "services": stopped}))
}
