//! `breadcrumb-recorder`: every registered stream of the namespace (or the `--topic`s given)
//! into one MCAP file ([`breadcrumb_recorder`]), until SIGINT / SIGTERM, when it writes the
//! file's summary and says what it recorded. A chunk is closed at least once a second, so a
//! recorder that is killed leaves a file readable up to then.
//!
//! It reads the topics through taps, not through declared inputs: a recorder reads whatever
//! flows and is no consumer the graph's flow check should ask a producer for.

use std::path::PathBuf;

use anyhow::{Context as _, bail};
use breadcrumb_interfaces::files::read_limited;
use breadcrumb_interfaces::registry::{TopicKind, registry};
use breadcrumb_interfaces::tap::Tap;
use breadcrumb_interfaces::topics::TransportError;
use breadcrumb_node::{Node, Wakeable};
use breadcrumb_recorder::{FLUSH_PERIOD, Recording, unix_now_ns};

/// The recorder of breadcrumb.
#[derive(Debug, clap::Parser)]
#[command(name = "breadcrumb-recorder", version, about)]
struct Args {
    /// The MCAP file to write (it must not exist), or a directory to write
    /// `<namespace>-<unix seconds>.mcap` in.
    #[arg(long, value_name = "FILE|DIR")]
    out: PathBuf,
    /// Record only this topic (repeatable; default: every registered stream).
    #[arg(long = "topic", value_name = "NAME")]
    topics: Vec<String>,
    /// Keep this file in the recording as an attachment (the graph, a calibration; repeatable).
    #[arg(long = "attach", value_name = "FILE")]
    attach: Vec<PathBuf>,
}

/// A tap wakes the loop as an input does.
struct Waker<'a>(&'a dyn Tap);

impl Wakeable for Waker<'_> {
    fn listener(&self) -> &iceoryx2::port::listener::Listener<iceoryx2::prelude::ipc::Service> {
        self.0.listener()
    }
    fn drain(&self) -> Result<usize, TransportError> {
        self.0.drain()
    }
    fn topic(&self) -> &str {
        self.0.topic()
    }
}

/// The largest file `--attach` keeps.
const MAX_ATTACHMENT_BYTES: u64 = 64 * 1024 * 1024;

fn main() -> std::process::ExitCode {
    breadcrumb_node::main("recorder", wiring)
}

#[expect(clippy::needless_pass_by_value)] // the shape breadcrumb_node::main calls
fn wiring(args: Args, node: &mut Node) -> anyhow::Result<()> {
    if node.describe_now() {
        return Ok(()); // no declared ports: taps
    }
    let registry = registry();
    for t in &args.topics {
        match registry.iter().find(|i| i.name == t) {
            None => bail!("--topic {t}: no such topic (see `breadcrumb topics`)"),
            Some(i) if i.kind == TopicKind::RequestResponse => {
                bail!("--topic {t}: a request service, which a recorder cannot see")
            }
            Some(_) => {}
        }
    }
    let chosen: Vec<_> = registry
        .iter()
        .filter(|i| i.tap.is_some())
        .filter(|i| args.topics.is_empty() || args.topics.iter().any(|t| t == i.name))
        .collect();
    let ns = node.namespace().as_str();
    let out = if args.out.is_dir() {
        let secs = unix_now_ns() / 1_000_000_000;
        args.out
            .join(format!("{}-{secs}.mcap", ns.replace('/', "_")))
    } else {
        args.out.clone()
    };
    let mut recording = Recording::create(&out, ns)?;
    for path in &args.attach {
        let text = read_limited(path, MAX_ATTACHMENT_BYTES)
            .with_context(|| format!("--attach {}", path.display()))?;
        let name = path.file_name().map_or_else(
            || path.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        );
        recording.attach(&name, "text/plain", text.as_bytes())?;
    }
    let mut taps = Vec::new();
    for info in &chosen {
        recording.add(info)?;
        let open = info.tap.context("a stream has a tap")?;
        taps.push(open(node.iceoryx(), node.namespace())?);
    }
    tracing::info!("recording {} topics into {}", taps.len(), out.display());
    node.ready();
    let wakers: Vec<Waker<'_>> = taps.iter().map(|t| Waker(&**t)).collect();
    let wakers: Vec<&dyn Wakeable> = wakers.iter().map(|w| w as &dyn Wakeable).collect();
    node.run(&wakers, &[FLUSH_PERIOD / 4], |_, _| {
        recording.poll(&taps)?;
        Ok(())
    })?;
    recording.poll(&taps)?;
    let counts = recording.finish()?;
    let recorded: u64 = counts.iter().map(|c| c.recorded).sum();
    let refused: u64 = counts.iter().map(|c| c.refused).sum();
    tracing::info!(
        "recorded {recorded} messages on {} topics into {} ({refused} refused)",
        counts.iter().filter(|c| c.recorded > 0).count(),
        out.display()
    );
    Ok(())
}
