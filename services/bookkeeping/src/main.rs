//! `breadcrumb-bookkeeping`: the marker map service.
//!
//! Serves [`MARKER_REQUESTS`] (pick-up, put-down) and publishes the map on [`MARKER_MAP`] at
//! start and after every accepted change. An accepted change is persisted to `--store` before it
//! is published and acknowledged ([`Bookkeeper::respond`]).
//!
//! iceoryx2 hands a late subscriber the topic's history only when the publisher updates its
//! connections, which it does by itself only when it sends. The map changes rarely, so the loop
//! also ticks every [`breadcrumb_node::HISTORY_REFRESH`] to update them: a subscriber that joins gets the current
//! map within that time (it is not woken for it; it finds it on its next receive).

use std::path::PathBuf;

use anyhow::bail;
use breadcrumb_bookkeeping::{BookError, Bookkeeper, DEFAULT_MIN_SEPARATION_M};
use breadcrumb_interfaces::topics::{MARKER_MAP, MARKER_REQUESTS};
use breadcrumb_node::{Node, Transport};

/// The marker map service of breadcrumb.
#[derive(Debug, clap::Parser)]
#[command(name = "breadcrumb-bookkeeping", version, about)]
struct Args {
    /// The store: a JSON file the map is persisted in (created from --initial if absent).
    #[arg(long, value_name = "PATH")]
    store: PathBuf,
    /// The initial map, `{"markers": [...]}`: a missing store is made from it, an existing one
    /// must have been made from it.
    #[arg(long, value_name = "FILE")]
    initial: Option<PathBuf>,
    /// Begin a new store from --initial (a new epoch), keeping the old one beside it.
    #[arg(long, requires = "initial")]
    reset: bool,
    /// A put-down closer than this (metres, horizontally) to a resting marker is refused.
    #[arg(long, value_name = "M", default_value_t = DEFAULT_MIN_SEPARATION_M,
          value_parser = breadcrumb_node::args::non_negative, allow_negative_numbers = true)]
    min_separation: f64,
}

fn main() -> std::process::ExitCode {
    breadcrumb_node::main("bookkeeping", wiring)
}

#[expect(clippy::needless_pass_by_value)] // the shape breadcrumb_node::main calls
fn wiring<S: Transport>(args: Args, node: &mut Node<S>) -> anyhow::Result<()> {
    let publisher = node.output(&MARKER_MAP)?;
    let server = node.server(&MARKER_REQUESTS)?;
    if node.describe_now() {
        return Ok(()); // before the store is read or made
    }
    let initial = args.initial.as_deref();
    let start = Bookkeeper::start(&args.store, initial, args.min_separation, args.reset);
    let mut keeper = match start {
        Err(BookError::NoInitialMap { path }) => bail!(
            "store {} does not exist: give --initial FILE to create it",
            path.display()
        ),
        other => other?,
    };
    // Late subscribers get this through the topic's history.
    publisher.publish(keeper.book().message_now())?;
    node.serve(&server, &publisher, |_| {
        while let Some(active) = server.receive()? {
            let response = keeper.respond(active.payload());
            // Published before the reply, so a client holding `Accepted` finds the version.
            if response.changed {
                publisher.publish(keeper.book().message_now())?;
            }
            tracing::info!("{}", response.line);
            if let Err(e) = server.reply(&active, response.reply) {
                // Not fatal: the client retries and is answered from memory.
                tracing::warn!("request {}: {e}", response.reply.request_id);
            }
        }
        Ok(())
    })
}

#[cfg(test)]
#[path = "wiring_tests.rs"]
mod wiring_tests;
