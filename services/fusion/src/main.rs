//! `breadcrumb-fusion`: world-frame fusion of every usable observation of a frame into the
//! vehicle's position with its covariance and certainty `C*`, published on `fusion/pose` with
//! the frame's stamp, once per frame (with a status when no position came out).
//!
//! Inputs: `detector/observations` and `noise/covariances` (joined by frame), the newest
//! `bookkeeping/marker_map` and the attitude (`vehicle/attitude` or a constant). The work is
//! [`breadcrumb_fusion::service::estimate`].

use std::collections::VecDeque;

use breadcrumb_fusion::service::{Attitude, estimate};
use breadcrumb_interfaces::topics::{ATTITUDE, COVARIANCES, MARKER_MAP, OBSERVATIONS, POSE};
use breadcrumb_interfaces::{
    MarkerMap, MarkerObservations, ObservationCovariances, StageSpan, monotonic_now_ns,
};
use breadcrumb_node::FrameJoin;
use breadcrumb_node::{Node, Transport};

/// The fusion service.
#[derive(Debug, clap::Parser)]
#[command(name = "breadcrumb-fusion", version, about)]
struct Args {
    /// Attitude source: `ahrs` (the `vehicle/attitude` topic) or `constant:W,X,Y,Z` (a fixed
    /// `world_from_vehicle` quaternion, e.g. `constant:1,0,0,0` for a level vehicle heading +x).
    #[arg(long, default_value = "ahrs", value_parser = Attitude::parse)]
    attitude: Attitude,
    /// α of the certainty `C*`, metres.
    #[arg(long, default_value_t = breadcrumb_noise::DEFAULT_ALPHA_M,
          value_parser = breadcrumb_node::args::positive)]
    alpha: f64,
    /// Largest gap between a frame's stamp and the attitude samples around it, milliseconds.
    #[arg(long, default_value_t = 100)]
    max_attitude_gap_ms: u64,
    /// How long a frame waits for an attitude sample stamped at or after it, milliseconds.
    /// With one, the attitude is interpolated at the frame's stamp, so the pose depends on the
    /// samples only, not on when they arrived (a replay re-runs it to the bit); without one
    /// by then, the newest sample within `--max-attitude-gap-ms` is held. 0: never wait.
    #[arg(long, default_value_t = 50)]
    attitude_wait_ms: u64,
    /// The camera's mount on the vehicle (the calibration itself is not used here): the pose
    /// is the vehicle's origin, the camera's offset taken out with the attitude at each
    /// frame's stamp.
    #[command(flatten)]
    camera: breadcrumb_node::args::CameraArg,
}

/// The last frames' observations, waiting for their covariances; and the most frames joined
/// that wait for their attitude (the oldest goes out on what there is when one more comes).
const PENDING_FRAMES: usize = 8;

/// A frame joined, waiting for the attitude at its stamp to be settled.
struct Joined {
    observations: MarkerObservations,
    covariances: ObservationCovariances,
    received_ns: u64,
}

fn main() -> std::process::ExitCode {
    breadcrumb_node::main("fusion", wiring)
}

fn wiring<S: Transport>(args: Args, node: &mut Node<S>) -> anyhow::Result<()> {
    let mut attitude = args.attitude;
    let max_gap_ns = args.max_attitude_gap_ms.saturating_mul(1_000_000);
    let mount = args.camera.mount();
    let wait_ns = args.attitude_wait_ms.saturating_mul(1_000_000);
    // A frame's wait ends on the next attitude sample; the timer ends it when none comes (no
    // timer where nothing ever waits: a constant attitude, or no wait).
    let waits = wait_ns > 0 && matches!(attitude, Attitude::Ahrs(_));
    let recheck = std::time::Duration::from_millis((args.attitude_wait_ms / 2).max(5));
    let timers: &[std::time::Duration] = if waits { &[recheck] } else { &[] };
    let observations = node.input(&OBSERVATIONS)?;
    let covariances = node.input(&COVARIANCES)?;
    let maps = node.input(&MARKER_MAP)?;
    let attitudes = node.input(&ATTITUDE)?;
    let pose = node.output(&POSE)?;
    node.ready();
    tracing::info!("alpha {} m, attitude {}", args.alpha, attitude.describe());
    let mut map: Option<MarkerMap> = None;
    let mut pending: FrameJoin<MarkerObservations> = FrameJoin::new(PENDING_FRAMES);
    let mut joined: VecDeque<Joined> = VecDeque::with_capacity(PENDING_FRAMES);
    let wakers: [&dyn breadcrumb_node::Wakeable<S>; 4] =
        [&maps, &attitudes, &observations, &covariances];
    node.run(&wakers, timers, |_, _| {
        // The map: the newest version of the newest store wins (history gives it to a late
        // start).
        while let Some(m) = maps.receive()? {
            if m.supersedes(map.as_ref()) {
                map = Some(m);
            }
        }
        while let Some(a) = attitudes.receive()? {
            if !attitude.push(a.stamp_ns, a.world_from_vehicle) {
                attitudes.reject("an attitude that is no rotation or is stamped ahead");
            }
        }
        // The covariances first, then the observations: a frame's observations were sent
        // before its covariances, so every covariance taken here finds its observations even
        // when both came while this pass ran (the other order lost such a frame).
        let mut fresh = Vec::new();
        while let Some(c) = covariances.receive()? {
            fresh.push(c);
        }
        while let Some(o) = observations.receive()? {
            pending.push(o.frame_seq, o);
        }
        for c in fresh {
            // The span starts as fusion takes the covariances (not at the wake-up: they may
            // arrive while it handles the other inputs of an earlier one), and holds the wait
            // for the attitude.
            let received_ns = monotonic_now_ns();
            let Some(obs) = pending.take(c.frame_seq) else {
                covariances.refuse(); // its observations were dropped: a stale frame
                continue;
            };
            joined.push_back(Joined {
                observations: obs,
                covariances: c,
                received_ns,
            });
        }
        // In frame order: a frame goes once its attitude is settled, or its wait is over, or
        // too many wait behind it.
        while let Some(j) = joined.front() {
            let waited = monotonic_now_ns().saturating_sub(j.received_ns) >= wait_ns;
            if !(attitude.settled(j.observations.source_stamp_ns)
                || waited
                || joined.len() > PENDING_FRAMES)
            {
                break;
            }
            let Some(j) = joined.pop_front() else { break };
            let mut e = estimate(
                &j.observations,
                &j.covariances,
                map.as_ref(),
                &attitude,
                &mount,
                max_gap_ns,
                args.alpha,
            );
            e.trace = j.covariances.trace;
            e.trace.fusion = StageSpan::since(j.received_ns);
            pose.publish(e)?;
        }
        Ok(())
    })
}

#[cfg(test)]
#[path = "wiring_tests.rs"]
mod wiring_tests;
