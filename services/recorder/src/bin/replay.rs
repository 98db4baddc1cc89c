//! `breadcrumb-replay`: publishes a recording again ([`breadcrumb_recorder::replay`]): each
//! message of the chosen topics on its topic in the graph's namespace, with the bytes and stamps
//! it was recorded with, at the recorded pace (`--rate 1`), a multiple of it, or as fast as it
//! can (`--rate max`). It exits 0 once the file is done, or at SIGINT / SIGTERM.
//!
//! Its outputs are the file's channels, which it does not know before it reads the file, so a
//! graph declares them (`ports = { outputs = [...] }`) and it describes none.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::Context as _;
use breadcrumb_interfaces::registry::registry;
use breadcrumb_interfaces::topics::FRAMES;
use breadcrumb_node::Node;
use breadcrumb_recorder::replay::{PACE_TIMEOUT, Rate, Replay, Step};

/// The replay of breadcrumb.
#[derive(Debug, clap::Parser)]
#[command(name = "breadcrumb-replay", version, about)]
struct Args {
    /// The MCAP file a recorder wrote.
    file: PathBuf,
    /// The pace: a factor of the recorded one (1: as recorded), or `max`: as fast as the loop
    /// takes the frames (each one once `--after` has answered the one before).
    #[arg(long, default_value = "1")]
    rate: Rate,
    /// At `--rate max`, send a frame only once this topic (the loop's last stage) has answered
    /// the one before, or half a second later; `none`: send every message at once (a stage
    /// that takes the newest frame then skips frames).
    #[arg(long, value_name = "TOPIC|none", default_value = "fusion/pose")]
    after: String,
    /// Once done, write what was replayed, skipped and paced here (JSON).
    #[arg(long, value_name = "FILE")]
    summary: Option<PathBuf>,
    /// Replay only this topic (repeatable; default: every channel the file has).
    #[arg(long = "topic", value_name = "NAME")]
    topics: Vec<String>,
    /// Once ready, wait for SIGUSR1 before the first message: whoever starts the replay sends it
    /// once the stages it feeds are up, so they miss nothing.
    #[arg(long)]
    paused: bool,
}

fn main() -> std::process::ExitCode {
    breadcrumb_node::main("replay", wiring)
}

#[expect(clippy::needless_pass_by_value)] // the shape breadcrumb_node::main calls
fn wiring(args: Args, node: &mut Node) -> anyhow::Result<()> {
    if node.describe_now() {
        return Ok(()); // its outputs are the file's: declared by the graph
    }
    let mut replay = Replay::open(&args.file, &args.topics, args.rate)?;
    if args.after != "none" && args.rate == Rate::Max {
        let registry = registry();
        let after = registry
            .iter()
            .find(|t| t.name == args.after)
            .with_context(|| format!("--after {}: no such topic", args.after))?;
        replay.pace(node.iceoryx(), node.namespace(), FRAMES.name, after)?;
    }
    let go = Arc::new(AtomicBool::new(!args.paused));
    signal_hook::flag::register(signal_hook::consts::SIGUSR1, Arc::clone(&go))?;
    node.ready();
    while !go.load(Ordering::Relaxed) {
        if !node.keep_going() {
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    tracing::info!("replaying {} at {:?}", args.file.display(), args.rate);
    while node.keep_going() {
        match replay.step(node.iceoryx(), node.namespace())? {
            Step::Sent => {}
            // Short naps: a stop and the heartbeat are seen while a slow recording waits.
            Step::Wait(d) => std::thread::sleep(d.min(Duration::from_millis(50))),
            Step::End => break,
        }
    }
    let summary = replay.finish();
    let sent: u64 = summary.replayed.iter().map(|c| c.sent).sum();
    let refused: u64 = summary.replayed.iter().map(|c| c.refused).sum();
    tracing::info!(
        "replayed {sent} messages on {} topics ({refused} refused, {} channels skipped){}",
        summary.replayed.len(),
        summary.skipped.len(),
        summary
            .cut_short
            .as_ref()
            .map_or(String::new(), |why| format!("; {why}"))
    );
    if let Some(path) = &args.summary {
        let text = serde_json::to_string_pretty(&summary).context("the replay's summary")?;
        std::fs::write(path, text)
            .with_context(|| format!("--summary {}: cannot write it", path.display()))?;
    }
    if let Some(p) = &summary.paced {
        tracing::info!(
            "paced by {}: {} frames answered, {} sent after {} ms without an answer{}",
            p.after,
            p.answered,
            p.timed_out,
            PACE_TIMEOUT.as_millis(),
            p.stopped
                .as_ref()
                .map_or(String::new(), |why| format!("; {why}"))
        );
    }
    Ok(())
}
