//! `breadcrumb-camera`: publishes mono8 frames on `camera/frames`, each written once into a
//! loaned shared-memory sample, at a fixed rate (a WaitSet interval). With the `sim` source it
//! renders from the simulator's latest `sim/world` and publishes each frame's ground truth on
//! `camera/frame_truth`; `images:DIR` replays a folder (and its recorded truth); `opencv:...`
//! reads a `VideoCapture`.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use breadcrumb_camera::{
    ImagesSource, OpencvSource, RecordedTruth, SimSource, SourceError, record_png,
};
use breadcrumb_camera_model::FisheyeCamera;
use breadcrumb_interfaces::process::{announce_ready, namespace_from_env, node};
use breadcrumb_interfaces::topics::{FRAME_TRUTH, FRAMES, SIM_WORLD};
use breadcrumb_interfaces::{FrameHeader, monotonic_now_ns};
use breadcrumb_sim::RenderOptions;
use clap::Parser;
use iceoryx2::prelude::{CallbackProgression, WaitSetBuilder, ipc};
use iceoryx2::waitset::WaitSetRunResult;

/// The camera service.
#[derive(Debug, Parser)]
#[command(name = "breadcrumb-camera", version, about)]
struct Args {
    /// Where frames come from: `sim`, `opencv:DEVICE|FILE|PIPELINE` or `images:DIR`.
    #[arg(long, default_value = "sim")]
    source: String,
    /// Camera calibration (Kannala-Brandt YAML) [default: the shipped tank camera].
    #[arg(long, value_name = "FILE")]
    camera: Option<PathBuf>,
    /// Frame rate, Hz.
    #[arg(long, default_value_t = 15.0)]
    rate_hz: f64,
    /// Sensor noise of the simulator, grey levels.
    #[arg(long, default_value_t = 2.0)]
    noise_sigma: f64,
    /// Rays per pixel along each axis near markers (simulator).
    #[arg(long, default_value_t = 3)]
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
}

enum Source {
    Sim(Box<SimSource>),
    Opencv(OpencvSource),
    Images(ImagesSource),
}

/// Logs a failing frame at most once a second, so a broken source does not flood the log.
struct Complaints {
    last: Option<Instant>,
    suppressed: u64,
}

impl Complaints {
    fn say(&mut self, e: &SourceError) {
        if self
            .last
            .is_none_or(|t| t.elapsed() >= Duration::from_secs(1))
        {
            let more = if self.suppressed > 0 {
                format!(" ({} more since the last report)", self.suppressed)
            } else {
                String::new()
            };
            eprintln!("camera: frame skipped: {e}{more}");
            self.last = Some(Instant::now());
            self.suppressed = 0;
        } else {
            self.suppressed += 1;
        }
    }
}

fn main() -> Result<()> {
    let args = Args::parse();
    if !(args.rate_hz.is_finite() && args.rate_hz > 0.0 && args.rate_hz <= 1000.0) {
        bail!("--rate-hz {} must be in (0, 1000]", args.rate_hz);
    }
    if !(args.noise_sigma.is_finite() && args.noise_sigma >= 0.0) {
        bail!("--noise-sigma {} must be 0 or more", args.noise_sigma);
    }
    let camera = match &args.camera {
        Some(path) => FisheyeCamera::from_file(path)
            .with_context(|| format!("--camera {}", path.display()))?,
        None => FisheyeCamera::default_camera(),
    };
    let (width, height) = (camera.width, camera.height);
    let stride = width as usize;
    let mut source = if args.source == "sim" {
        Source::Sim(Box::new(SimSource::new(
            camera,
            RenderOptions {
                noise_sigma_dn: args.noise_sigma,
                seed: args.seed,
                supersample: args.supersample.clamp(1, 8),
            },
        )))
    } else if let Some(spec) = args.source.strip_prefix("opencv:") {
        Source::Opencv(OpencvSource::open(spec)?)
    } else if let Some(dir) = args.source.strip_prefix("images:") {
        Source::Images(ImagesSource::open(std::path::Path::new(dir))?)
    } else {
        return Err(SourceError::Spec(args.source).into());
    };
    if let Some(dir) = &args.record {
        std::fs::create_dir_all(dir).with_context(|| format!("--record {}", dir.display()))?;
    }
    let mut truth_log = match &args.record {
        Some(dir) => Some(
            std::fs::File::create(dir.join("truth.jsonl"))
                .with_context(|| format!("--record {}: truth.jsonl", dir.display()))?,
        ),
        None => None,
    };

    let ns = namespace_from_env()?;
    let node = node("camera")?;
    let frames = FRAMES.publisher(&node, &ns, stride * height as usize)?;
    let truth = FRAME_TRUTH.publisher(&node, &ns)?;
    let world = match source {
        Source::Sim(_) => Some(SIM_WORLD.subscriber(&node, &ns)?),
        _ => None,
    };
    let waitset = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .context("cannot create the WaitSet")?;
    let tick = waitset
        .attach_interval(Duration::from_secs_f64(1.0 / args.rate_hz))
        .context("cannot attach the frame tick")?;
    announce_ready();
    eprintln!(
        "camera: {} at {} Hz, {width} x {height} mono8",
        args.source, args.rate_hz
    );

    // Sequence numbers start at the start's monotonic microseconds, so a restarted camera never
    // reuses one (consumers pair messages by frame).
    let mut seq: u64 = monotonic_now_ns() / 1_000;
    let mut recorded: u64 = 0;
    let mut complaints = Complaints {
        last: None,
        suppressed: 0,
    };
    let mut failure: Option<anyhow::Error> = None;
    // Frames rendered since the start: the seed of each frame's sensor noise, so a run
    // reproduces.
    let mut rendered: u64 = 0;
    let mut frame = |seq: u64, recorded: &mut u64| -> Result<Result<(), SourceError>> {
        let stamp_ns = monotonic_now_ns();
        if let (Source::Sim(sim), Some(sub)) = (&mut source, &world) {
            sub.drain_notifications()?;
            if let Some(sample) = sub.latest()?
                && let Err(e) = sim.update(&sample)
            {
                return Ok(Err(e));
            }
            if !sim.has_world() {
                return Ok(Err(SourceError::World("waiting for sim/world".to_owned())));
            }
            // A simulator that stopped must not look like a still world.
            if let Some(age) = sim.world_age().filter(|a| a.as_millis() > 250) {
                return Ok(Err(SourceError::World(format!(
                    "sim/world is {} ms old: is the simulator running?",
                    age.as_millis()
                ))));
            }
        }
        let mut sample = frames
            .port()
            .loan_slice(stride * height as usize)
            .map_err(|e| anyhow::anyhow!("camera/frames: loan failed: {e:?}"))?;
        let payload = sample.payload_mut();
        let frame_truth = match &mut source {
            Source::Sim(sim) => match sim.render(rendered, payload, stride) {
                Ok(t) => {
                    rendered += 1;
                    Some(t)
                }
                Err(e) => return Ok(Err(e)),
            },
            Source::Opencv(cap) => {
                if let Err(e) = cap.read(width, height, payload, stride) {
                    return Ok(Err(e));
                }
                None
            }
            Source::Images(images) => match images.read(width, height, payload, stride) {
                Ok(t) => t.map(|t| t.frame_truth(seq)),
                Err(e) => return Ok(Err(e)),
            },
        };
        // Recording copies the frame (it is a replay tool): the frame goes out first, and a
        // failed write is reported, not fatal.
        let copy = args.record.as_ref().map(|_| sample.payload().to_vec());
        // A rendered frame is stamped with the simulated instant it shows (its exposure).
        let stamp_ns = match (&source, &frame_truth) {
            _ if args.stamp == "publish" => monotonic_now_ns(),
            (Source::Sim(_), Some(t)) => t.source_stamp_ns,
            _ => stamp_ns,
        };
        *sample.user_header_mut() = FrameHeader::mono8(seq, stamp_ns, width, height);
        frames.send(sample)?;
        let mut frame_truth = frame_truth;
        if let Some(t) = &mut frame_truth {
            t.frame_seq = seq;
            t.source_stamp_ns = stamp_ns;
            truth.publish(*t)?;
        }
        if let (Some(dir), Some(copy)) = (&args.record, copy) {
            let written = record_png(dir, *recorded, &copy, width, height, stride)
                .map_err(|e| e.to_string())
                .and_then(|()| match (&mut truth_log, &frame_truth) {
                    (Some(log), Some(t)) => {
                        use std::io::Write;
                        serde_json::to_string(&RecordedTruth::of(*recorded, t))
                            .map_err(|e| e.to_string())
                            .and_then(|line| writeln!(log, "{line}").map_err(|e| e.to_string()))
                    }
                    _ => Ok(()),
                });
            match written {
                Ok(()) => *recorded += 1,
                Err(e) => eprintln!("camera: frame {seq} sent but not recorded: {e}"),
            }
        }
        Ok(Ok(()))
    };
    let result = waitset.wait_and_process(|id| {
        if id.has_event_from(&tick) {
            match frame(seq, &mut recorded) {
                Ok(Ok(())) => seq += 1,
                Ok(Err(e)) => complaints.say(&e),
                Err(e) => {
                    failure = Some(e);
                    return CallbackProgression::Stop;
                }
            }
        }
        CallbackProgression::Continue
    });
    if let Some(e) = failure {
        return Err(e);
    }
    match result.context("the WaitSet failed")? {
        WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt => Ok(()),
        other => bail!("the WaitSet stopped: {other:?}"),
    }
}
