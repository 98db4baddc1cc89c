//! `breadcrumb-recorder`: every registered stream of the namespace (or the `--topic`s given)
//! into one MCAP file ([`breadcrumb_recorder`]), until SIGINT / SIGTERM, when it writes the
//! file's summary and says what it recorded. A chunk is closed at least once a second, so a
//! recorder that is killed leaves a file readable up to then.
//!
//! It reads the topics through taps, not through declared inputs: a recorder reads whatever
//! flows and is no consumer the graph's flow check should ask a producer for.

use std::path::PathBuf;

use anyhow::Context as _;
use breadcrumb_interfaces::files::read_limited;
use breadcrumb_interfaces::topics::FRAMES;
use breadcrumb_node::{Node, Wakeable};
use breadcrumb_recorder::place::{chosen_streams, decimations, output_path};
use breadcrumb_recorder::{DEFAULT_NICE, FLUSH_PERIOD, Recording, lower_priority};

/// The recorder of breadcrumb.
#[derive(Debug, clap::Parser)]
#[command(name = "breadcrumb-recorder", version, about)]
struct Args {
    /// The MCAP file to write (it must not exist), or a directory to write
    /// `<namespace>-<unix seconds>.mcap` in [default: the user's recordings directory,
    /// `$XDG_STATE_HOME/breadcrumb/recordings` or `~/.local/state/breadcrumb/recordings`].
    #[arg(long, value_name = "FILE|DIR")]
    out: Option<PathBuf>,
    /// Record only this topic (repeatable; default: every registered stream).
    #[arg(long = "topic", value_name = "NAME")]
    topics: Vec<String>,
    /// Record one sample in N of a topic, `TOPIC=N` (repeatable): `camera/frames=15` keeps a
    /// frame a second of a 15 Hz camera.
    #[arg(long = "every", value_name = "TOPIC=N")]
    every: Vec<String>,
    /// Lower the recorder's scheduling priority by this much (0 to 19), so the loop's stages
    /// win the CPU when both want it.
    #[arg(long, default_value_t = DEFAULT_NICE, value_parser = clap::value_parser!(i32).range(0..=19))]
    nice: i32,
    /// Run only on CPU time nothing else wants (Linux's `SCHED_IDLE`, below any `nice`): the
    /// loop never waits for the recorder, which falls behind, and counts what it missed, when
    /// the CPUs are busy.
    #[arg(long)]
    idle: bool,
    /// Leave out the view channels (the camera as JPEG, the tags, the 3D scene, transforms and
    /// plot values in Foxglove's schemas).
    #[arg(long)]
    no_views: bool,
    /// At most this many camera images a second in the views (each one a JPEG to encode; the
    /// exact frames are recorded as `camera/frames` whatever this is).
    #[arg(long, default_value_t = 5.0, value_parser = breadcrumb_node::args::positive)]
    view_image_hz: f64,
    /// The camera and its mount on the vehicle (the views' vehicle-to-camera transform).
    #[command(flatten)]
    camera: breadcrumb_node::args::CameraArg,
    /// Close a file once it holds this many megabytes (10^6 bytes) and go on in a new part,
    /// `NAME.part-1.mcap`, `NAME.part-2.mcap`..., each a whole recording (0: no cap).
    #[arg(long, value_name = "MB", default_value_t = DEFAULT_MAX_MB)]
    max_mb: u64,
    /// Keep at most this many parts on disk, removing the oldest (default: every part).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    keep_parts: Option<u64>,
    /// Read the streams every 20 ms rather than as each message comes, and the camera's
    /// frames only once this topic (the loop's last stage) has answered them (a message
    /// stamped after the last frame read), or a poll later: copying and compressing a frame
    /// then never takes a CPU the loop wants for it, and the recorder wakes no process of the
    /// loop. `none`: wake on every message and read it as it comes.
    #[arg(long, value_name = "TOPIC|none", default_value = "fusion/pose")]
    after: String,
    /// Keep this file in the recording as an attachment (the graph, a calibration; repeatable).
    #[arg(long = "attach", value_name = "FILE")]
    attach: Vec<PathBuf>,
}

/// How often a paced recorder (`--after`) reads the streams: well within the time the
/// shallowest buffer (the frames', two deep) takes to fill.
const PACED_POLL: std::time::Duration = std::time::Duration::from_millis(20);

/// A part's default size cap, MB: under the 4 GiB a FAT32 stick holds.
const DEFAULT_MAX_MB: u64 = 2000;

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
    lower_priority(args.nice).map_err(anyhow::Error::msg)?;
    if args.idle {
        breadcrumb_recorder::run_when_idle().map_err(anyhow::Error::msg)?;
    }
    // A file over the process's size limit (`ulimit -f`) is then a failed write, which stops
    // the recording with its reason as a full disk does, not a signal that kills the recorder
    // before it says anything.
    signal_hook::flag::register(
        signal_hook::consts::SIGXFSZ,
        std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false)),
    )
    .context("cannot handle SIGXFSZ")?;
    let chosen = chosen_streams(&args.topics).map_err(anyhow::Error::msg)?;
    let every = decimations(&args.every).map_err(anyhow::Error::msg)?;
    let ns = node.namespace().as_str();
    let out = output_path(args.out.as_deref(), ns)?;
    let mut recording = Recording::create(&out, ns)?;
    recording.set_max_bytes(
        (args.max_mb > 0).then(|| args.max_mb.saturating_mul(1_000_000)),
        args.keep_parts
            .map(|k| usize::try_from(k).unwrap_or(usize::MAX)),
    );
    for path in &args.attach {
        let text = read_limited(path, MAX_ATTACHMENT_BYTES)
            .with_context(|| format!("--attach {}", path.display()))?;
        let name = path.file_name().map_or_else(
            || path.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        );
        recording.attach(&name, "text/plain", text.as_bytes())?;
    }
    if !args.no_views {
        recording.add_views(breadcrumb_view::Settings {
            image_period_ns: (1e9 / args.view_image_hz) as u64,
            mount: args.camera.mount(),
            ..breadcrumb_view::Settings::default()
        })?;
    }
    let mut taps = Vec::new();
    for info in &chosen {
        let n = every
            .iter()
            .find(|(t, _)| t == info.name)
            .map_or(1, |e| e.1);
        recording.add_every(info, n)?;
        let open = info.tap.context("a stream has a tap")?;
        taps.push(open(node.iceoryx(), node.namespace())?);
    }
    // Paced: read on a timer, the frames once the loop's last stage has answered them.
    let paced = match args.after.as_str() {
        "none" => false,
        pace => {
            if !chosen.iter().any(|t| t.name == pace) {
                tracing::warn!(
                    "--after {pace}: not a recorded stream; frames are read 40 ms after they come"
                );
            }
            if let Some(frames) = chosen.iter().find(|t| t.name == FRAMES.name) {
                recording.defer(frames, Some(pace));
            }
            true
        }
    };
    tracing::info!("recording {} topics into {}", taps.len(), out.display());
    node.ready();
    let (wakers, period): (Vec<&dyn Wakeable>, _) = if paced {
        (Vec::new(), PACED_POLL)
    } else {
        (
            taps.iter().map(|t| t as &dyn Wakeable).collect(),
            FLUSH_PERIOD / 4,
        )
    };
    let polled = node.run(&wakers, &[period], |_, _| {
        recording.poll(&taps)?;
        Ok(())
    });
    if let Err(e) = polled {
        // A full disk (or a file over its limit): the loop goes on without the recorder, and
        // the parts written keep what was flushed before.
        anyhow::bail!(
            "{e:#}; recorded before it: {}",
            recording
                .parts()
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    recording.poll_all(&taps)?;
    let parts = recording.parts().to_vec();
    recording.finish_views()?;
    let views = recording.view_counts();
    let counts = recording.finish()?;
    if let Some((written, cost, behind)) = views {
        tracing::info!(
            "views: {written} messages; {} camera images at {:.1} ms each, {:.1} % of the frames' bytes; {behind} messages left out (the views' thread behind)",
            cost.images,
            1e3 * cost.seconds / cost.images.max(1) as f64,
            100.0 * cost.jpeg_bytes as f64 / cost.raw_bytes.max(1) as f64
        );
    }
    let total = |f: fn(&breadcrumb_recorder::TopicCount) -> u64| {
        counts.iter().map(f).fold(0u64, u64::saturating_add)
    };
    let (recorded, refused, missing) = (
        total(|c| c.recorded),
        total(|c| c.refused),
        total(|c| c.missing),
    );
    tracing::info!(
        "recorded {recorded} messages on {} topics into {} ({refused} refused, {missing} missing from publishers' sequences)",
        counts.iter().filter(|c| c.recorded > 0).count(),
        parts
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    );
    Ok(())
}
