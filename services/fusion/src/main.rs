//! `breadcrumb-fusion`: world-frame fusion of every usable observation of a frame into the
//! vehicle's position with its covariance and certainty `C*`, published on `fusion/pose` with
//! the frame's stamp, once per frame (with a status when no position came out).
//!
//! Inputs: `detector/observations` (positions in the camera frame), `noise/covariances` (their
//! predicted covariances, by frame), `bookkeeping/marker_map` (landmarks: markers in the
//! gripper or unknown to the map are ignored) and the attitude: `vehicle/attitude` (the AHRS,
//! interpolated at the frame's stamp) or a configured constant.

use std::collections::VecDeque;

use anyhow::{Context, Result, bail};
use breadcrumb_camera_model::vehicle_from_downward_camera;
use breadcrumb_fusion::FusionError;
use breadcrumb_fusion::localize::{AttitudeHistory, CameraReading, LocalizeError, localize};
use breadcrumb_interfaces::process::{announce_ready, namespace_from_env, node};
use breadcrumb_interfaces::topics::{ATTITUDE, COVARIANCES, MARKER_MAP, OBSERVATIONS, POSE};
use breadcrumb_interfaces::{
    FusionStatus, MarkerMap, MarkerObservations, ObservationCovariances, PoseEstimate, StageSpan,
    Usability, monotonic_now_ns,
};
use clap::Parser;
use iceoryx2::prelude::{CallbackProgression, WaitSetBuilder, ipc};
use iceoryx2::waitset::WaitSetRunResult;
use iceoryx2_bb_container::vector::Vector;
use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

/// The fusion service.
#[derive(Debug, Parser)]
#[command(name = "breadcrumb-fusion", version, about)]
struct Args {
    /// Attitude source: `ahrs` (the `vehicle/attitude` topic) or `constant:W,X,Y,Z` (a fixed
    /// `world_from_vehicle` quaternion, e.g. `constant:1,0,0,0` for a level vehicle heading +x).
    #[arg(long, default_value = "ahrs")]
    attitude: String,
    /// α of the certainty `C*`, metres.
    #[arg(long, default_value_t = breadcrumb_noise::DEFAULT_ALPHA_M)]
    alpha: f64,
    /// Largest gap between a frame's stamp and the attitude samples around it, milliseconds.
    #[arg(long, default_value_t = 100)]
    max_attitude_gap_ms: u64,
}

enum Attitude {
    Ahrs(AttitudeHistory),
    Constant(UnitQuaternion<f64>),
}

fn parse_attitude(spec: &str) -> Result<Attitude> {
    if spec == "ahrs" {
        return Ok(Attitude::Ahrs(AttitudeHistory::new(256)));
    }
    let Some(rest) = spec.strip_prefix("constant:") else {
        bail!("--attitude {spec:?}: expected ahrs or constant:W,X,Y,Z");
    };
    let v: Vec<f64> = rest
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("--attitude {spec:?}: not four numbers"))?;
    let [w, x, y, z] = v.as_slice() else {
        bail!("--attitude {spec:?}: expected four numbers W,X,Y,Z");
    };
    let q = Quaternion::new(*w, *x, *y, *z);
    if !(q.coords.iter().all(|c| c.is_finite()) && q.norm() > 1e-9) {
        bail!("--attitude {spec:?}: not a rotation quaternion");
    }
    Ok(Attitude::Constant(UnitQuaternion::from_quaternion(q)))
}

/// The last frames' observations, waiting for their covariances.
const PENDING_FRAMES: usize = 8;

fn estimate(
    obs: &MarkerObservations,
    cov: &ObservationCovariances,
    map: Option<&MarkerMap>,
    attitude: &Attitude,
    max_gap_ns: u64,
    alpha: f64,
) -> PoseEstimate {
    let mut out = PoseEstimate {
        frame_seq: obs.frame_seq,
        source_stamp_ns: obs.source_stamp_ns,
        ..PoseEstimate::default()
    };
    let world_from_vehicle = match attitude {
        Attitude::Constant(q) => Some(*q),
        Attitude::Ahrs(h) => h.at(obs.source_stamp_ns, max_gap_ns),
    };
    let Some(world_from_vehicle) = world_from_vehicle else {
        out.status = FusionStatus::NoAttitude;
        return out;
    };
    let world_from_camera =
        world_from_vehicle.to_rotation_matrix() * vehicle_from_downward_camera();
    // Entries follow the observations in order; an id seen twice in one frame (a duplicate tag
    // or a false decode) is not trusted at all.
    let observed = obs.observations.as_slice();
    let twice = |id: u32| observed.iter().filter(|o| o.id == id).count() > 1;
    let readings: Vec<CameraReading> = cov
        .entries
        .as_slice()
        .iter()
        .zip(observed)
        .filter(|(e, o)| e.usability == Usability::Usable && e.id == o.id && !twice(e.id))
        .map(|(e, o)| {
            let c = e.covariance_camera_m2;
            CameraReading {
                id: e.id,
                p_camera_m: Vector3::from(o.position_camera_m),
                sigma_camera_m2: Matrix3::from_fn(|r, k| c[r][k]),
            }
        })
        .collect();
    let landmark = |id: u32| {
        map.and_then(|m| m.landmark(id))
            .map(|e| Vector3::from(e.pose.position_m()))
    };
    match localize(&readings, landmark, &world_from_camera, alpha) {
        Ok(l) => {
            out.status = FusionStatus::Ok;
            out.position_world_m = l.position_m.into();
            out.covariance_world_m2 = l.covariance_m2.transpose().into();
            out.certainty = l.certainty;
            for id in l.marker_ids {
                let _ = out.marker_ids.push(id);
            }
        }
        Err(LocalizeError::NoUsableMarkers) => out.status = FusionStatus::NoUsableMarkers,
        Err(LocalizeError::Fusion(FusionError::NonFinite { .. })) => {
            out.status = FusionStatus::NonFinite;
        }
        Err(_) => out.status = FusionStatus::NotPositiveDefinite,
    }
    out
}

fn main() -> Result<()> {
    let args = Args::parse();
    if !(args.alpha.is_finite() && args.alpha > 0.0) {
        bail!("--alpha {} must be positive", args.alpha);
    }
    let mut attitude = parse_attitude(&args.attitude)?;
    let max_gap_ns = args.max_attitude_gap_ms.saturating_mul(1_000_000);

    let ns = namespace_from_env()?;
    let node = node("fusion")?;
    let observations = OBSERVATIONS.subscriber(&node, &ns)?;
    let covariances = COVARIANCES.subscriber(&node, &ns)?;
    let maps = MARKER_MAP.subscriber(&node, &ns)?;
    let attitudes = ATTITUDE.subscriber(&node, &ns)?;
    let pose = POSE.publisher(&node, &ns)?;
    let waitset = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .context("cannot create the WaitSet")?;
    let guards = [
        waitset.attach_notification(observations.listener()),
        waitset.attach_notification(covariances.listener()),
        waitset.attach_notification(maps.listener()),
        waitset.attach_notification(attitudes.listener()),
    ]
    .into_iter()
    .collect::<Result<Vec<_>, _>>()
    .context("cannot attach the listeners")?;
    announce_ready();
    eprintln!("fusion: attitude {}, alpha {} m", args.attitude, args.alpha);

    let mut map: Option<MarkerMap> = None;
    let mut pending: VecDeque<MarkerObservations> = VecDeque::with_capacity(PENDING_FRAMES);
    let mut failure: Option<anyhow::Error> = None;
    let mut process = || -> Result<()> {
        maps.drain_notifications()?;
        attitudes.drain_notifications()?;
        observations.drain_notifications()?;
        covariances.drain_notifications()?;
        // The map: the newest version wins (history gives it to a late start).
        while let Some(m) = maps.receive()? {
            if map.as_ref().is_none_or(|old| m.version >= old.version) {
                map = Some((*m).clone());
            }
        }
        while let Some(a) = attitudes.receive()? {
            if let Attitude::Ahrs(h) = &mut attitude {
                let [w, x, y, z] = a.world_from_vehicle;
                h.push(
                    a.stamp_ns,
                    UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
                );
            }
        }
        while let Some(o) = observations.receive()? {
            if pending.len() == PENDING_FRAMES {
                pending.pop_front();
            }
            pending.push_back((*o).clone());
        }
        while let Some(c) = covariances.receive()? {
            // The span starts as fusion takes the covariances (not at the wake-up: they may
            // arrive while it handles the other inputs of an earlier one).
            let received_ns = monotonic_now_ns();
            let Some(i) = pending.iter().position(|o| o.frame_seq == c.frame_seq) else {
                continue; // its observations were dropped: a stale frame
            };
            let obs = pending.remove(i).expect("the index was just found");
            // Frames older than this one will never get their covariances now.
            pending.retain(|o| o.frame_seq > obs.frame_seq);
            let mut estimate = estimate(&obs, &c, map.as_ref(), &attitude, max_gap_ns, args.alpha);
            estimate.trace = c.trace;
            estimate.trace.fusion = StageSpan::since(received_ns);
            pose.publish(estimate)?;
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
