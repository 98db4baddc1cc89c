//! `breadcrumb-detector-truth`: a stand-in for the detector that reads the ground truth from the
//! simulator instead of the pixels. For each frame of `camera/frames` it takes the frame's
//! truth (`camera/frame_truth`) and the world (`sim/world`) and publishes, on
//! `detector/observations`, every marker that is wholly in the image and not hidden behind a
//! block, at its true pose ([`breadcrumb_sim::truth::observe`]). Swapping it in for
//! `breadcrumb-detector` in a graph file tests the rest of the loop without detection noise.

use std::collections::{HashMap, VecDeque};

use breadcrumb_interfaces::topics::{FRAME_TRUTH, FRAMES, OBSERVATIONS, SIM_WORLD};
use breadcrumb_interfaces::{FrameTruth, MarkerObservations, StageSpan, monotonic_now_ns};
use breadcrumb_node::args::CameraArg;
use breadcrumb_node::{Node, Transport};
use breadcrumb_sim::World;
use breadcrumb_sim::truth::observe;
use iceoryx2_bb_container::vector::Vector as _;

/// The ground-truth detector.
#[derive(Debug, clap::Parser)]
#[command(name = "breadcrumb-detector-truth", version, about)]
struct Args {
    #[command(flatten)]
    camera: CameraArg,
}

/// Frame truths kept for frames still on their way.
const TRUTHS: usize = 64;
/// Frames kept waiting for their truth.
const WAITING: usize = 16;

fn main() -> std::process::ExitCode {
    breadcrumb_node::main("detector", wiring)
}

#[expect(clippy::needless_pass_by_value)] // the shape breadcrumb_node::main calls
fn wiring<S: Transport>(args: Args, node: &mut Node<S>) -> anyhow::Result<()> {
    let camera = args.camera.camera();
    let frames = node.input_slice(&FRAMES)?;
    let truths = node.input(&FRAME_TRUTH)?;
    let worlds = node.input(&SIM_WORLD)?;
    let observations = node.output(&OBSERVATIONS)?;
    node.ready();
    tracing::info!("observations from the simulator's ground truth");
    let mut world: Option<(u64, World)> = None;
    let mut truth_by_seq: HashMap<u64, FrameTruth> = HashMap::new();
    let mut order: VecDeque<u64> = VecDeque::new();
    // Frames waiting for their truth: seq, stamp, when this service took the frame.
    let mut waiting: VecDeque<(u64, u64, u64)> = VecDeque::new();
    node.run(&[&frames, &truths], &[], |_, ctx| {
        if let Some(msg) = worlds.latest()?
            && world.as_ref().is_none_or(|(v, _)| *v != msg.version)
        {
            match World::from_message(&msg) {
                Ok(w) => world = Some((msg.version, w)),
                Err(e) => {
                    worlds.reject(&e.to_string());
                    ctx.warn(
                        "world",
                        format!("sim/world version {} refused: {e}", msg.version),
                    );
                }
            }
        }
        while let Some(t) = truths.receive()? {
            truth_by_seq.insert(t.frame_seq, t);
            order.push_back(t.frame_seq);
            if order.len() > TRUTHS
                && let Some(old) = order.pop_front()
            {
                truth_by_seq.remove(&old);
            }
        }
        while let Some(f) = frames.receive()? {
            let h = f.user_header();
            waiting.push_back((h.seq, h.stamp_ns, monotonic_now_ns()));
            if waiting.len() > WAITING {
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
            out.trace.detector = StageSpan::since(received_ns);
            observations.publish(out)?;
        }
        Ok(())
    })
}
