//! The node runtime every breadcrumb service stands on.
//!
//! A service binary is wiring: it parses its arguments, declares its ports on a [`Node`] and hands
//! its library's functions to [`Node::run`]. Everything else lives here, once:
//! - **start** ([`main`]): the arguments (clap; a bad one is one line naming it, exit 2), the logs
//!   ([`log`]: time, level, service; the `BREADCRUMB_LOG` filter), the graph's namespace from
//!   the environment, the iceoryx2 node named after the service;
//! - **ports**: inputs ([`Input`], every sample or only the latest), outputs ([`Output`]),
//!   request servers and clients, all opened through the topics of `breadcrumb-interfaces`;
//! - **readiness**: the ready line once every port is open ([`Node::ready`]);
//! - **the loop** ([`Node::run`]): one WaitSet over the inputs and timers; SIGINT / SIGTERM stop
//!   it with exit 0; an interrupted wait (SIGSTOP then SIGCONT, a debugger) goes on waiting; an
//!   error of the handler stops it with exit 1, logged once with its cause;
//! - **health**: a [`NodeHealth`](breadcrumb_interfaces::NodeHealth) heartbeat on `node/health`
//!   every second (inputs' counters, drops, the hold or error reason) that `breadcrumb status`
//!   reads;
//! - **warnings** that repeat are throttled ([`Throttle`]);
//! - **`--describe`**: any service prints the ports it declares as JSON and exits, having opened
//!   them in a private namespace of its own, so the description is what the process really
//!   opens, never a second list.
//!
//! ```no_run
//! use breadcrumb_interfaces::topics::{OBSERVATIONS, POSE};
//!
//! #[derive(clap::Parser)]
//! struct Args {}
//!
//! fn main() -> std::process::ExitCode {
//!     breadcrumb_node::main("counter", |_args: Args, node| {
//!         let observations = node.input(&OBSERVATIONS)?;
//!         node.ready();
//!         let mut frames = 0u64;
//!         node.run(&[&observations], &[], |_wake, _ctx| {
//!             while let Some(o) = observations.receive()? {
//!                 frames += 1;
//!                 tracing::debug!(frame = o.frame_seq, frames, "observations");
//!             }
//!             Ok(())
//!         })
//!     })
//! }
//! # let _ = POSE;
//! ```

pub mod args;
pub mod cpu;
/// The file discipline of the run and state directories ([`breadcrumb_interfaces::files`]).
pub use breadcrumb_interfaces::files;
pub mod join;
pub mod log;
mod node;
pub mod testing;

pub use join::FrameJoin;
pub use log::Throttle;
pub use node::{
    Ctx, DESCRIBE_FLAG, HISTORY_REFRESH, Input, Node, Output, Port, PortKind, State, StopHandle,
    Transport, Wake, Wakeable,
};

use std::process::ExitCode;

/// Exit status of a service that stopped on an error (a setup failure or a handler's error).
pub const EXIT_FAILURE: u8 = 1;
/// Exit status of a service given a bad argument (clap's, kept for every argument check).
pub const EXIT_USAGE: u8 = 2;

/// Runs a service: parses `A` from the command line, starts the logs, opens the node `service`
/// and calls `body`, mapping the outcome to the exit status (0, or [`EXIT_FAILURE`] with the
/// error and its causes logged on one line).
pub fn main<A: clap::Parser>(
    service: &'static str,
    body: impl FnOnce(A, &mut Node) -> anyhow::Result<()>,
) -> ExitCode {
    let (describe, argv) = node::split_describe(std::env::args_os());
    let args = match A::try_parse_from(argv) {
        Ok(args) => args,
        // --help and --version print and exit 0.
        Err(e) if !e.use_stderr() => e.exit(),
        Err(e) => {
            eprintln!("error: {} (see --help)", one_line(&e));
            return ExitCode::from(EXIT_USAGE);
        }
    };
    log::init(service);
    let mut node = match Node::open(service, describe) {
        Ok(n) => n,
        Err(e) => {
            tracing::error!("{e:#}");
            return ExitCode::from(EXIT_FAILURE);
        }
    };
    match body(args, &mut node) {
        Ok(()) => {
            node.stopping();
            ExitCode::SUCCESS
        }
        Err(e) => {
            let text = format!("{e:#}");
            tracing::error!("{text}");
            node.failed(&text);
            ExitCode::from(EXIT_FAILURE)
        }
    }
}

/// clap's multi-line message as one line: the message and the arguments it names, without the
/// usage block or the `error: ` prefix.
#[must_use]
pub fn one_line(err: &clap::Error) -> String {
    let text = err.render().to_string();
    let parts: Vec<&str> = text
        .lines()
        .take_while(|l| !l.starts_with("Usage:") && !l.starts_with("For more information"))
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect();
    let joined = parts.join(" ");
    joined.strip_prefix("error: ").unwrap_or(&joined).to_owned()
}

/// A usage error: one line naming the argument, exit [`EXIT_USAGE`], as clap does for the ones it
/// checks itself. For checks that need more than one argument, made after parsing.
pub fn usage_error(argument: &str, why: impl std::fmt::Display) -> ! {
    eprintln!("error: invalid value for '{argument}': {why}");
    std::process::exit(i32::from(EXIT_USAGE))
}
