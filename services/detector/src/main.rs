//! `breadcrumb-detector`: AprilTag detection on each shared-memory frame of `camera/frames`
//! (borrowed, never copied), fisheye undistortion of the corners and `SOLVEPNP_IPPE_SQUARE`;
//! publishes `detector/observations` with the frame's stamp. Blocks in a WaitSet on the frame
//! topic; when it falls behind it works on the newest frame. Between full-frame passes it
//! searches only windows around the tags of the last frame and around the markers of
//! `bookkeeping/marker_map` it expects to come into view (`--full-frame-every`).

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use breadcrumb_camera_model::FisheyeCamera;
use breadcrumb_detector::{
    DetectorConfig, PoseStage, TrackingConfig, TrackingDetector, hints_from_map,
};
use breadcrumb_interfaces::process::{announce_ready, namespace_from_env, node};
use breadcrumb_interfaces::topics::{FRAMES, MARKER_MAP, OBSERVATIONS};
use breadcrumb_interfaces::{
    MarkerMap, MarkerObservations, PixelFormat, StageSpan, monotonic_now_ns,
};
use clap::Parser;
use iceoryx2::prelude::{CallbackProgression, WaitSetBuilder, ipc};
use iceoryx2::waitset::WaitSetRunResult;
use iceoryx2_bb_container::vector::Vector;

/// The detector service.
#[derive(Debug, Parser)]
#[command(name = "breadcrumb-detector", version, about)]
struct Args {
    /// Camera calibration (Kannala-Brandt YAML) [default: the shipped tank camera].
    #[arg(long, value_name = "FILE")]
    camera: Option<PathBuf>,
    /// Tag family.
    #[arg(long, default_value = "tag36h11")]
    family: String,
    /// Quad detection on a frame decimated by this factor (2 halves the time and loses the
    /// small, far markers).
    #[arg(long, default_value_t = 1.0)]
    decimate: f32,
    /// Threads of the AprilTag library.
    #[arg(long, default_value_t = 2)]
    threads: u8,
    /// Side of the markers' black square, metres.
    #[arg(long, default_value_t = 0.1143)]
    marker_side: f64,
    /// Detections below this decision margin are dropped.
    #[arg(long, default_value_t = 20.0)]
    min_margin: f32,
    /// Smallest white-black grey difference of a candidate region (AprilTag's default 5 makes
    /// sensor noise a candidate everywhere).
    #[arg(long, default_value_t = 15)]
    min_white_black_diff: u8,
    /// A full-frame pass every this many frames; in between only windows around the last
    /// frame's tags are searched, and a tag lost from its window brings the full pass forward
    /// to that frame. 1: a full pass on every frame.
    #[arg(long, default_value_t = TrackingConfig::default().full_frame_every)]
    full_frame_every: u32,
    /// A window's margin around its tag, as a fraction of the tag's size in pixels.
    #[arg(long, default_value_t = TrackingConfig::default().margin_fraction)]
    window_margin: f64,
}

fn main() -> Result<()> {
    let args = Args::parse();
    if !(args.marker_side.is_finite() && args.marker_side > 0.0) {
        bail!("--marker-side {} must be positive", args.marker_side);
    }
    let camera = match &args.camera {
        Some(path) => FisheyeCamera::from_file(path)
            .with_context(|| format!("--camera {}", path.display()))?,
        None => FisheyeCamera::default_camera(),
    };
    let mut detector = TrackingDetector::new(
        &DetectorConfig {
            family: args.family.clone(),
            decimate: args.decimate,
            threads: args.threads,
            min_decision_margin: args.min_margin,
            min_white_black_diff: args.min_white_black_diff,
            ..DetectorConfig::default()
        },
        TrackingConfig {
            full_frame_every: args.full_frame_every,
            margin_fraction: args.window_margin,
            ..TrackingConfig::default()
        },
    )?;
    let mut pose = PoseStage::new(&camera, args.marker_side)?;

    let ns = namespace_from_env()?;
    let node = node("detector")?;
    let frames = FRAMES.subscriber(&node, &ns)?;
    // The map: where known markers will come into view (read at each frame, not waited on).
    let maps = MARKER_MAP.subscriber(&node, &ns)?;
    let observations = OBSERVATIONS.publisher(&node, &ns)?;
    let waitset = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .context("cannot create the WaitSet")?;
    let guard = waitset
        .attach_notification(frames.listener())
        .context("cannot attach the frame listener")?;
    announce_ready();
    eprintln!(
        "detector: {} (decimate {}, {} threads, a full pass every {} frames) for a {} x {} camera",
        args.family,
        args.decimate,
        args.threads,
        args.full_frame_every,
        camera.width,
        camera.height
    );

    let mut failure: Option<anyhow::Error> = None;
    let mut last_complaint: Option<String> = None;
    let mut map: Option<MarkerMap> = None;
    let mut process = || -> Result<()> {
        frames.drain_notifications()?;
        maps.drain_notifications()?;
        while let Some(m) = maps.receive()? {
            if map.as_ref().is_none_or(|old| m.version >= old.version) {
                map = Some((*m).clone());
            }
        }
        let Some(frame) = frames.latest()? else {
            return Ok(());
        };
        // The detector's span starts as it takes the frame.
        let received_ns = monotonic_now_ns();
        let header = *frame.user_header();
        let checked = header
            .validate(frame.payload().len())
            .and_then(|()| header.expect_size(camera.width, camera.height));
        let problem = match checked {
            Err(e) => Some(format!("{e} (frame skipped)")),
            Ok(()) if header.pixel_format != PixelFormat::Mono8 => Some(format!(
                "frame {}: pixel format {:?}, expected Mono8 (frame skipped)",
                header.seq, header.pixel_format
            )),
            Ok(()) => None,
        };
        if let Some(p) = problem {
            // Say it once per kind of problem, not once per frame.
            let kind = p
                .split_once(':')
                .map_or(p.as_str(), |(_, rest)| rest)
                .to_owned();
            if last_complaint.as_deref() != Some(kind.as_str()) {
                eprintln!("detector: {p}");
                last_complaint = Some(kind);
            }
            return Ok(());
        }
        last_complaint = None;
        let tags = detector
            .detect(
                frame.payload(),
                header.width as usize,
                header.height as usize,
                header.stride_bytes as usize,
            )?
            .tags;
        let mut out = MarkerObservations {
            frame_seq: header.seq,
            source_stamp_ns: header.stamp_ns,
            ..MarkerObservations::default()
        };
        for tag in &tags {
            match pose.observe(tag) {
                Ok(Some(obs)) => {
                    if out.observations.push(obs).is_err() {
                        break; // more markers than a message carries: the first ones are kept
                    }
                }
                Ok(None) => {}
                Err(e) => eprintln!(
                    "detector: frame {}: tag {} skipped: {e}",
                    header.seq, tag.id
                ),
            }
        }
        drop(frame);
        if let Some(map) = &map {
            let seen = out.observations.as_slice();
            detector.expect(hints_from_map(&camera, args.marker_side, map, seen));
        }
        out.trace.detector = StageSpan::since(received_ns);
        observations.publish(out)?;
        Ok(())
    };
    let result = waitset.wait_and_process(|id| {
        if id.has_event_from(&guard)
            && let Err(e) = process()
        {
            failure = Some(e);
            return CallbackProgression::Stop;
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
