//! `breadcrumb-camera`: publishes mono8 frames on `camera/frames`, each written once into a
//! loaned shared-memory sample, at a fixed rate. With the `sim` source it renders from the
//! simulator's latest `sim/world` and publishes each frame's ground truth on
//! `camera/frame_truth`; `images:DIR` replays a folder (and its recorded truth); `opencv:...`
//! reads a `VideoCapture` ([`breadcrumb_camera::Source`]).

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context as _;
use breadcrumb_camera::{Recorder, Source, VideoRecorder};
use breadcrumb_interfaces::topics::{FRAME_TRUTH, FRAMES, SIM_WORLD};
use breadcrumb_interfaces::{FrameHeader, monotonic_now_ns};
use breadcrumb_node::args::{CameraArg, non_negative, positive};
use breadcrumb_node::{Node, Transport};
use breadcrumb_sim::RenderOptions;

/// The camera service.
#[derive(Debug, clap::Parser)]
#[command(name = "breadcrumb-camera", version, about)]
struct Args {
    /// Where frames come from: `sim`, `opencv:DEVICE|FILE|PIPELINE` or `images:DIR`.
    #[arg(long, default_value = "sim")]
    source: String,
    #[command(flatten)]
    camera: CameraArg,
    /// Frame rate, Hz (at most 1000).
    #[arg(long, default_value_t = 15.0, value_parser = positive)]
    rate_hz: f64,
    /// Sensor noise of the simulator, grey levels.
    #[arg(long, default_value_t = 2.0, value_parser = non_negative)]
    noise_sigma: f64,
    /// Rays per pixel along each axis near markers (simulator), 1 to 8.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..=8))]
    supersample: u32,
    /// Seed of the simulator's sensor noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// What a frame's stamp marks: `exposure` (the simulated instant it shows; a real camera's
    /// capture time) or `publish` (the moment it is sent: for latency benchmarks of the graph).
    #[arg(long, default_value = "exposure", value_parser = ["exposure", "publish"])]
    stamp: String,
    /// Also write every frame as a PNG (and its truth to truth.jsonl) into this folder.
    #[arg(long, value_name = "DIR")]
    record: Option<PathBuf>,
    /// Also write every frame into this Motion-JPEG AVI at `--rate-hz` (what
    /// `--source opencv:FILE` plays back; JPEG at quality 95, so not bit-exact).
    #[arg(long, value_name = "FILE")]
    record_video: Option<PathBuf>,
}

/// How often the node looks for a frame a self-paced source has read.
const CAPTURE_POLL: Duration = Duration::from_millis(2);

fn main() -> std::process::ExitCode {
    breadcrumb_node::main("camera", wiring)
}

#[expect(clippy::needless_pass_by_value)] // the shape breadcrumb_node::main calls
fn wiring<S: Transport>(args: Args, node: &mut Node<S>) -> anyhow::Result<()> {
    if args.rate_hz > 1000.0 {
        breadcrumb_node::usage_error("--rate-hz", format!("{} is above 1000", args.rate_hz));
    }
    let render = RenderOptions {
        noise_sigma_dn: args.noise_sigma,
        seed: args.seed,
        supersample: args.supersample,
    };
    let camera = args.camera.camera();
    let frames = node.output_slice(&FRAMES, camera.width as usize * camera.height as usize)?;
    let truth = node.output(&FRAME_TRUTH)?;
    let needs_world = Source::spec_needs_world(&args.source);
    let world = needs_world.then(|| node.input(&SIM_WORLD)).transpose()?;
    if node.describe_now() {
        return Ok(()); // before any device, folder or recording is opened
    }
    let publish = args.stamp == "publish";
    let mut source = Source::open(
        &args.source,
        camera,
        args.camera.mount(),
        render,
        args.rate_hz,
        publish,
    )?;
    let (width, height) = (source.width, source.height);
    let recorder = args.record.as_deref().map(Recorder::create).transpose();
    let mut recorder = recorder.map_err(anyhow::Error::msg).context("--record")?;
    let video = args
        .record_video
        .as_deref()
        .map(|p| VideoRecorder::create(p, width, height, args.rate_hz))
        .transpose();
    let mut video = video
        .map_err(anyhow::Error::msg)
        .context("--record-video")?;
    node.ready();
    tracing::info!(
        "{} at {} Hz, {width} x {height} mono8",
        args.source,
        args.rate_hz
    );
    // Sequence numbers start at the start's monotonic microseconds, so a restarted camera
    // never reuses one (consumers pair messages by frame).
    let mut seq: u64 = monotonic_now_ns() / 1_000;
    // A source that paces itself (an OpenCV capture's thread) is looked at every 2 ms: a frame
    // waits at most that long between the driver and the bus (its stamp is the driver's).
    let tick = if source.paces_itself() {
        CAPTURE_POLL
    } else {
        Duration::from_secs_f64(1.0 / args.rate_hz)
    };
    node.run(&[], &[tick], |_, ctx| {
        match source.frame_waiting() {
            Ok(true) => {}
            Ok(false) => return Ok(()),
            Err(e) => {
                ctx.warn("frame", format!("frame skipped: {e}"));
                return Ok(());
            }
        }
        let taken_ns = monotonic_now_ns();
        let newest = match &world {
            Some(w) => w.latest()?,
            None => None,
        };
        let mut sample = frames
            .port()
            .port()
            .loan_slice(source.frame_bytes())
            .map_err(|e| anyhow::anyhow!("{}: loan failed: {e:?}", FRAMES.name))?;
        let (stamp_ns, frame_truth) =
            match source.fill(newest.as_ref(), seq, taken_ns, sample.payload_mut()) {
                Ok(f) => f,
                Err(e) => {
                    ctx.warn("frame", format!("frame skipped: {e}"));
                    return Ok(());
                }
            };
        // Recording copies the frame (it is a replay tool): the frame goes out first.
        let copy = (recorder.is_some() || video.is_some()).then(|| sample.payload().to_vec());
        *sample.user_header_mut() = FrameHeader::mono8(seq, stamp_ns, width, height);
        frames.send(sample)?;
        if let Some(t) = frame_truth {
            truth.publish(t)?;
        }
        if let (Some(r), Some(copy)) = (&mut recorder, &copy)
            && let Err(e) = r.record(copy, width, height, width as usize, frame_truth.as_ref())
        {
            ctx.warn("record", format!("frame {seq} sent but not recorded: {e}"));
        }
        if let (Some(v), Some(copy)) = (&mut video, &copy)
            && let Err(e) = v.record(copy, width, height, width as usize)
        {
            ctx.warn(
                "record",
                format!("frame {seq} sent but not in the video: {e}"),
            );
        }
        seq += 1;
        Ok(())
    })
}
