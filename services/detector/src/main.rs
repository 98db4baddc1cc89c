//! `breadcrumb-detector`: AprilTag detection on each shared-memory frame of `camera/frames`
//! (borrowed, never copied), fisheye undistortion of the corners and `SOLVEPNP_IPPE_SQUARE`;
//! publishes `detector/observations` with the frame's stamp. When it falls behind it works on the
//! newest frame. Between full-frame passes it searches only windows around the tags of the last
//! frame and around the markers of `bookkeeping/marker_map` it expects to come into view
//! (`--full-frame-every`).

use breadcrumb_detector::service::{DetectorOptions, check_frame, observe_frame};
use breadcrumb_detector::{PoseStage, TrackingDetector, hints_from_map};
use breadcrumb_interfaces::topics::{FRAMES, MARKER_MAP, OBSERVATIONS};
use breadcrumb_interfaces::{MarkerMap, StageSpan, monotonic_now_ns};
use breadcrumb_node::args::CameraArg;
use breadcrumb_node::{Node, Transport};
use iceoryx2_bb_container::vector::Vector as _;

/// The detector service.
#[derive(Debug, clap::Parser)]
#[command(name = "breadcrumb-detector", version, about)]
struct Args {
    #[command(flatten)]
    camera: CameraArg,
    #[command(flatten)]
    options: DetectorOptions,
}

fn main() -> std::process::ExitCode {
    breadcrumb_node::main("detector", wiring)
}

#[expect(clippy::needless_pass_by_value)] // the shape breadcrumb_node::main calls
fn wiring<S: Transport>(args: Args, node: &mut Node<S>) -> anyhow::Result<()> {
    let camera = args.camera.camera();
    let o = &args.options;
    let (config, tracking) = o.configs();
    let mut detector = TrackingDetector::new(&config, tracking)?;
    let mut pose = PoseStage::new(&camera, o.marker_side)?;
    let frames = node.input_slice(&FRAMES)?;
    // The map: where known markers will come into view (read at each frame, not waited on).
    let maps = node.input(&MARKER_MAP)?;
    let observations = node.output(&OBSERVATIONS)?;
    node.ready();
    tracing::info!(
        "{} (decimate {}, {} threads, a full pass every {} frames) for a {} x {} camera",
        o.family,
        o.decimate,
        o.threads,
        o.full_frame_every,
        camera.width,
        camera.height
    );
    let mut map: Option<MarkerMap> = None;
    node.run(&[&frames], &[], |_, ctx| {
        while let Some(m) = maps.receive()? {
            if m.supersedes(map.as_ref()) {
                map = Some(m);
            }
        }
        let Some(frame) = frames.latest()? else {
            return Ok(());
        };
        // The detector's span starts as it takes the frame.
        let received_ns = monotonic_now_ns();
        let header = *frame.user_header();
        if let Err(why) = check_frame(&header, frame.payload().len(), &camera) {
            frames.reject(&why);
            ctx.warn("frame", format!("{why} (frame skipped)"));
            return Ok(());
        }
        let found = detector.detect_frame(
            header.seq,
            frame.payload(),
            header.width as usize,
            header.height as usize,
            header.stride_bytes as usize,
        )?;
        tracing::debug!(
            frame = header.seq,
            pass = ?found.pass,
            lost = ?found.lost,
            tags = found.tags.len(),
            pixels = found.pixels_searched,
            us = monotonic_now_ns().saturating_sub(received_ns) / 1000,
        );
        let tags = found.tags;
        drop(frame);
        let (mut out, skipped) = observe_frame(&mut pose, &header, &tags, o.edge_margin_px);
        for (id, why) in skipped {
            ctx.warn(
                "tag",
                format!("frame {}: tag {id} skipped: {why}", header.seq),
            );
        }
        if let Some(map) = &map {
            let seen = out.observations.as_slice();
            detector.expect(hints_from_map(&camera, o.marker_side, map, seen));
        }
        out.trace.detector = StageSpan::since(received_ns);
        observations.publish(out)?;
        Ok(())
    })
}
