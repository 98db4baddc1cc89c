//! `breadcrumb-detector-truth`: a stand-in for the detector that reads the ground truth from the
//! simulator instead of the pixels. For each frame of `camera/frames` it takes the frame's
//! truth (`camera/frame_truth`) and the world (`sim/world`) and publishes, on
//! `detector/observations`, every marker that is wholly in the image and not hidden behind a
//! block, at its true pose. Swapping it in for `breadcrumb-detector` in a graph file tests the
//! rest of the loop without detection noise.

use std::collections::{HashMap, VecDeque};

use anyhow::{Context, Result, bail};
use breadcrumb_camera_model::FisheyeCamera;
use breadcrumb_interfaces::process::{announce_ready, namespace_from_env, node};
use breadcrumb_interfaces::topics::{FRAME_TRUTH, FRAMES, OBSERVATIONS, SIM_WORLD};
use breadcrumb_interfaces::{FrameTruth, MarkerObservation, MarkerObservations, SimWorld};
use breadcrumb_sim::World;
use breadcrumb_sim::world::pose_to_nalgebra;
use clap::Parser;
use iceoryx2::prelude::{CallbackProgression, WaitSetBuilder, ipc};
use iceoryx2::waitset::WaitSetRunResult;
use iceoryx2_bb_container::vector::Vector;
use nalgebra::{Point3, Rotation3, UnitQuaternion, Vector3};

/// The ground-truth detector.
#[derive(Debug, Parser)]
#[command(name = "breadcrumb-detector-truth", version, about)]
struct Args {
    /// Camera calibration (Kannala-Brandt YAML) [default: the shipped tank camera].
    #[arg(long, value_name = "FILE")]
    camera: Option<std::path::PathBuf>,
}

fn observe(world: &World, truth: &FrameTruth, camera: &FisheyeCamera) -> Vec<MarkerObservation> {
    let (eye, q) = pose_to_nalgebra(&truth.camera);
    let camera_from_world = q.inverse();
    let mut out = Vec::new();
    for m in world.markers.iter().filter(|m| !m.in_gripper) {
        let centre = Point3::from(Vector3::from(m.pose.position_m()));
        let p = camera_from_world * (centre - eye);
        if p.z <= 0.0 || !world.line_of_sight(&eye.coords.into(), &centre.coords.into()) {
            continue;
        }
        // The marker's corners in the camera frame, as IPPE_SQUARE orders them.
        let world_from_marker = Rotation3::from_axis_angle(&Vector3::z_axis(), m.pose.yaw_rad);
        let h = world.marker_side_m / 2.0;
        let corners = [[-h, h], [h, h], [h, -h], [-h, -h]].map(|[x, y]| {
            camera_from_world * (centre + world_from_marker * Vector3::new(x, y, 0.0) - eye)
        });
        let px: Vec<[f64; 2]> = corners
            .iter()
            .filter_map(|c| camera.project(c).filter(|px| camera.contains(*px)))
            .collect();
        let [a, b, c, d] = px.as_slice() else {
            continue;
        };
        let orientation = UnitQuaternion::from_rotation_matrix(
            &(camera_from_world.to_rotation_matrix() * world_from_marker),
        );
        let o = orientation.quaternion();
        out.push(MarkerObservation {
            id: m.id,
            decision_margin: 100.0,
            corners_px: [*a, *b, *c, *d],
            position_camera_m: [p.x, p.y, p.z],
            orientation_camera: [o.w, o.i, o.j, o.k],
        });
    }
    out
}

fn main() -> Result<()> {
    let args = Args::parse();
    let camera = match &args.camera {
        Some(path) => FisheyeCamera::from_file(path)
            .with_context(|| format!("--camera {}", path.display()))?,
        None => FisheyeCamera::default_camera(),
    };
    let ns = namespace_from_env()?;
    let node = node("detector")?;
    let frames = FRAMES.subscriber(&node, &ns)?;
    let truths = FRAME_TRUTH.subscriber(&node, &ns)?;
    let worlds = SIM_WORLD.subscriber(&node, &ns)?;
    let observations = OBSERVATIONS.publisher(&node, &ns)?;
    let waitset = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .context("cannot create the WaitSet")?;
    let guards = [
        waitset.attach_notification(frames.listener()),
        waitset.attach_notification(truths.listener()),
    ]
    .into_iter()
    .collect::<Result<Vec<_>, _>>()
    .context("cannot attach the listeners")?;
    announce_ready();
    eprintln!("detector-truth: observations from the simulator's ground truth");

    let mut world: Option<(u64, World)> = None;
    let mut truth_by_seq: HashMap<u64, FrameTruth> = HashMap::new();
    let mut order: VecDeque<u64> = VecDeque::new();
    // Frames waiting for their truth: seq, stamp, when this service took the frame.
    let mut waiting: VecDeque<(u64, u64, u64)> = VecDeque::new();
    let mut failure: Option<anyhow::Error> = None;
    let mut process = || -> Result<()> {
        frames.drain_notifications()?;
        truths.drain_notifications()?;
        if let Some(w) = worlds.latest()? {
            let msg: &SimWorld = &w;
            if world.as_ref().is_none_or(|(v, _)| *v != msg.version) {
                match World::from_message(msg) {
                    Ok(w) => world = Some((msg.version, w)),
                    Err(e) => eprintln!(
                        "detector-truth: sim/world version {} refused: {e}",
                        msg.version
                    ),
                }
            }
        }
        while let Some(t) = truths.receive()? {
            truth_by_seq.insert(t.frame_seq, *t);
            order.push_back(t.frame_seq);
            if order.len() > 64
                && let Some(old) = order.pop_front()
            {
                truth_by_seq.remove(&old);
            }
        }
        while let Some(f) = frames.receive()? {
            let h = f.user_header();
            waiting.push_back((h.seq, h.stamp_ns, breadcrumb_interfaces::monotonic_now_ns()));
            if waiting.len() > 16 {
                waiting.pop_front();
            }
        }
        let Some((_, w)) = &world else {
            return Ok(());
        };
        while let Some(&(seq, stamp, received_ns)) = waiting.front() {
            let Some(truth) = truth_by_seq.get(&seq) else {
                break; // its truth is on the way
            };
            // Its span runs from the frame being taken: the wait for its truth is this
            // stage's, not the hop's.
            waiting.pop_front();
            let mut out = MarkerObservations {
                frame_seq: seq,
                source_stamp_ns: stamp,
                ..MarkerObservations::default()
            };
            for o in observe(w, truth, &camera) {
                if out.observations.push(o).is_err() {
                    break;
                }
            }
            out.trace.detector = breadcrumb_interfaces::StageSpan::since(received_ns);
            observations.publish(out)?;
        }
        Ok(())
    };
    let result = waitset.wait_and_process(|id| {
        if guards.iter().any(|g| id.has_event_from(g))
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
