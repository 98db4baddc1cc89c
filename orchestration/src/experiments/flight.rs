//! Prediction against flight (`breadcrumb demo`'s `prediction_vs_flight`): per plan step, the
//! certainty `C*` the plan checker predicts for it beside the position error the localization
//! loop actually had while the mission did the step, so the planner's prediction is checked
//! against the simulated world.
//!
//! [`record`] watches the run from outside, as `breadcrumb localize` does: every pose of
//! `fusion/pose` paired with its frame's truth (`camera/frame_truth`), and every change of
//! `mission/status`. [`compare`] then gives each pose to the step the mission had in progress
//! when the pose's frame was exposed (the newest status change stamped at or before the frame's
//! stamp; both are `CLOCK_MONOTONIC`): from the first status naming step `i` (flying to its
//! site) to the first naming step `i + 1`, so a step's poses include the flight to its site, the
//! holds and the manipulator's act. The pose a step acted on is the newest one exposed before the
//! mission said `Acting` (a move acts twice: pick-up and put-down).
//!
//! `C*` (Eq. 1, `erf(α / (√λmax √2))³`) bounds from below the probability that a reading lies
//! within `α` of the truth along each principal axis of its covariance. The summary gives the
//! fraction of poses within `α` both as a distance (`|e| <= α`, a stricter test) and per world
//! axis (`max |e_k| <= α`, the box the bound is about, in world rather than principal axes);
//! an honest prediction has the empirical fractions at or above the predicted certainties.

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use breadcrumb_interfaces::process::node;
use breadcrumb_interfaces::topics::{FRAME_TRUTH, MISSION_STATUS, POSE};
use breadcrumb_interfaces::{FusionStatus, MissionState, Namespace};
use iceoryx2::prelude::{CallbackProgression, WaitSetBuilder, ipc};
use nalgebra::{Matrix3, Vector3};
use serde_json::{Value, json};

/// One pose with a position, paired with its frame's truth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct PoseRecord {
    /// The frame's stamp (exposure), ns of `CLOCK_MONOTONIC`.
    pub stamp_ns: u64,
    /// Fused minus true camera position, world frame, metres.
    pub error_m: [f64; 3],
    /// `√λmax` of the pose's own covariance, metres (NaN if it has none).
    pub sigma_max_m: f64,
    /// The pose's own `C*`.
    pub certainty: f64,
    /// Markers fused.
    pub markers: usize,
}

/// A change of the mission's status.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct StatusRecord {
    /// When the mission said it, ns of `CLOCK_MONOTONIC`.
    pub stamp_ns: u64,
    /// Its plan.
    pub plan_id: u64,
    /// The action in progress.
    pub next_action: u32,
    /// Its state.
    pub state: MissionState,
}

/// What [`record`] saw.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct Flight {
    /// The poses with a position whose frame's truth was found.
    pub poses: Vec<PoseRecord>,
    /// Changes of `(plan, action, state)`, in arrival order.
    pub statuses: Vec<StatusRecord>,
    /// Poses without a position (fusion status not `Ok`).
    pub without_position: usize,
    /// Poses with a position whose frame's truth was not (or no longer) at hand.
    pub without_truth: usize,
}

/// Truths kept for pairing: 17 s of frames at 15 Hz.
const TRUTHS_KEPT: usize = 256;

/// Records the poses (with their errors) and the mission's status changes in namespace `ns`
/// until `stop`.
///
/// # Errors
/// A transport error, as one line.
pub(crate) fn record(ns: &Namespace, stop: &AtomicBool) -> Result<Flight, String> {
    let node = node(&format!("flight-{}", std::process::id())).map_err(|e| e.to_string())?;
    let poses = POSE.subscriber(&node, ns).map_err(|e| e.to_string())?;
    let truths = FRAME_TRUTH
        .subscriber(&node, ns)
        .map_err(|e| e.to_string())?;
    let status = MISSION_STATUS
        .subscriber(&node, ns)
        .map_err(|e| e.to_string())?;
    let waitset = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .map_err(|e| format!("cannot create the WaitSet: {e:?}"))?;
    let mut guards = Vec::new();
    for listener in [poses.listener(), truths.listener(), status.listener()] {
        guards.push(
            waitset
                .attach_notification(listener)
                .map_err(|e| format!("{e:?}"))?,
        );
    }
    let mut truth_by_seq: HashMap<u64, [f64; 3]> = HashMap::new();
    let mut truth_order: VecDeque<u64> = VecDeque::new();
    let mut flight = Flight::default();
    let err = |e: breadcrumb_interfaces::topics::TransportError| e.to_string();
    while !stop.load(Ordering::Relaxed) {
        waitset
            .wait_and_process_once_with_timeout(
                |id| {
                    if guards.iter().any(|g| id.has_event_from(g)) {
                        CallbackProgression::Stop
                    } else {
                        CallbackProgression::Continue
                    }
                },
                Duration::from_millis(500),
            )
            .map_err(|e| format!("the WaitSet failed: {e:?}"))?;
        let _ = poses.drain_notifications();
        let _ = truths.drain_notifications();
        let _ = status.drain_notifications();
        while let Some(s) = status.receive().map_err(err)? {
            let Some(s) = s.ok() else { continue };
            // A checked sample's state code names a state.
            let Ok(state) = s.state.get() else { continue };
            let r = StatusRecord {
                stamp_ns: s.stamp_ns,
                plan_id: s.plan_id,
                next_action: s.next_action,
                state,
            };
            let changed = flight.statuses.last().is_none_or(|l| {
                (l.plan_id, l.next_action, l.state) != (r.plan_id, r.next_action, r.state)
            });
            if changed {
                flight.statuses.push(r);
            }
        }
        while let Some(t) = truths.receive().map_err(err)? {
            let Some(t) = t.ok() else { continue };
            truth_by_seq.insert(t.frame_seq, t.vehicle.position_m);
            truth_order.push_back(t.frame_seq);
            if truth_order.len() > TRUTHS_KEPT
                && let Some(old) = truth_order.pop_front()
            {
                truth_by_seq.remove(&old);
            }
        }
        while let Some(p) = poses.receive().map_err(err)? {
            let Some(p) = p.ok() else { continue };
            if p.status != FusionStatus::Ok {
                flight.without_position += 1;
                continue;
            }
            let Some(truth) = truth_by_seq.get(&p.frame_seq) else {
                flight.without_truth += 1;
                continue;
            };
            let e = Vector3::from(p.position_world_m) - Vector3::from(*truth);
            let c = p.covariance_world_m2;
            let lambda_max = Matrix3::from_fn(|r, k| c[r][k])
                .symmetric_eigenvalues()
                .max();
            flight.poses.push(PoseRecord {
                stamp_ns: p.source_stamp_ns,
                error_m: [e.x, e.y, e.z],
                sigma_max_m: if lambda_max.is_finite() && lambda_max >= 0.0 {
                    lambda_max.sqrt()
                } else {
                    f64::NAN
                },
                certainty: p.certainty,
                markers: p.marker_ids.len(),
            });
        }
    }
    Ok(flight)
}

/// One step of the plan: what it does and its predicted `C*` (`None`: no prediction).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Step {
    /// The action, in words.
    pub action: String,
    /// Its predicted certainty.
    pub predicted: Option<f64>,
}

/// Whether the mission is doing its `next_action` in this state.
const fn in_progress(state: MissionState) -> bool {
    matches!(
        state,
        MissionState::Flying
            | MissionState::HoldingStalePose
            | MissionState::HoldingLowCertainty
            | MissionState::Acting
    )
}

#[derive(Default)]
struct StepTally {
    norms: Vec<f64>,
    /// The largest error's pose: its error, the mission's state then and the markers fused.
    worst: Option<(f64, MissionState, usize)>,
    sigmas: Vec<f64>,
    certainties: Vec<f64>,
    within_axes: usize,
    /// Errors of the poses the step acted on.
    at_act: Vec<f64>,
}

fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

fn max(v: &[f64]) -> Option<f64> {
    v.iter().copied().reduce(f64::max)
}

fn norm(e: [f64; 3]) -> f64 {
    Vector3::from(e).norm()
}

fn fraction(n: usize, of: usize) -> Option<f64> {
    (of > 0).then(|| n as f64 / of as f64)
}

/// The comparison of `steps` (plan `plan_id`'s actions in order) with what `flight` saw, at
/// acceptance radius `alpha_m`: `{"per_step": [..], "summary": {..}}`.
pub(crate) fn compare(steps: &[Step], flight: &Flight, plan_id: u64, alpha_m: f64) -> Value {
    let mut statuses = flight.statuses.clone();
    statuses.sort_by_key(|s| s.stamp_ns);
    let mut poses = flight.poses.clone();
    poses.sort_by_key(|p| p.stamp_ns);
    let step_of = |s: &StatusRecord| {
        (s.plan_id == plan_id && in_progress(s.state) && (s.next_action as usize) < steps.len())
            .then_some(s.next_action as usize)
    };
    let mut tally: Vec<StepTally> = steps.iter().map(|_| StepTally::default()).collect();
    let mut unattributed = 0usize;
    for p in &poses {
        let at = statuses.partition_point(|s| s.stamp_ns <= p.stamp_ns);
        let Some((i, state)) = at
            .checked_sub(1)
            .and_then(|k| step_of(&statuses[k]).map(|i| (i, statuses[k].state)))
        else {
            unattributed += 1;
            continue;
        };
        let t = &mut tally[i];
        let e = norm(p.error_m);
        if t.worst.is_none_or(|(w, _, _)| e > w) {
            t.worst = Some((e, state, p.markers));
        }
        t.norms.push(e);
        t.within_axes += usize::from(p.error_m.iter().all(|e| e.abs() <= alpha_m));
        if p.sigma_max_m.is_finite() {
            t.sigmas.push(p.sigma_max_m);
        }
        if p.certainty.is_finite() {
            t.certainties.push(p.certainty);
        }
    }
    // The pose each act was decided on: the newest exposed before the mission said `Acting`.
    for s in statuses.iter().filter(|s| s.state == MissionState::Acting) {
        let Some(i) = step_of(s) else { continue };
        let at = poses.partition_point(|p| p.stamp_ns < s.stamp_ns);
        if let Some(p) = at.checked_sub(1).map(|k| &poses[k]) {
            tally[i].at_act.push(norm(p.error_m));
        }
    }

    let per_step: Vec<Value> = steps
        .iter()
        .zip(&tally)
        .enumerate()
        .map(|(i, (s, t))| {
            json!({
                "step": i,
                "action": s.action,
                "predicted_certainty": s.predicted,
                "poses": t.norms.len(),
                "error_mean_m": mean(&t.norms),
                "error_max_m": max(&t.norms),
                "worst_pose": t.worst.map(|(_, state, markers)| {
                    json!({"mission_state": format!("{state:?}"), "markers_fused": markers})
                }),
                "within_alpha": fraction(
                    t.norms.iter().filter(|&&e| e <= alpha_m).count(),
                    t.norms.len()
                ),
                "error_at_act_m": max(&t.at_act),
                "sigma_max_mean_m": mean(&t.sigmas),
                "fused_certainty_mean": mean(&t.certainties),
            })
        })
        .collect();

    let predicted: Vec<f64> = steps.iter().filter_map(|s| s.predicted).collect();
    let norms: Vec<f64> = tally.iter().flat_map(|t| t.norms.iter().copied()).collect();
    let attributed = norms.len();
    // The prediction each pose is held to: its step's.
    let weighted: Vec<f64> = steps
        .iter()
        .zip(&tally)
        .filter_map(|(s, t)| s.predicted.map(|c| (c, t.norms.len())))
        .flat_map(|(c, n)| std::iter::repeat_n(c, n))
        .collect();
    let within = norms.iter().filter(|&&e| e <= alpha_m).count();
    let within_axes: usize = tally.iter().map(|t| t.within_axes).sum();
    let flown: Vec<(usize, f64)> = tally
        .iter()
        .enumerate()
        .filter_map(|(i, t)| max(&t.norms).map(|m| (i, m)))
        .collect();
    let steps_within = flown.iter().filter(|&&(_, m)| m <= alpha_m).count();
    let acts: Vec<f64> = tally
        .iter()
        .flat_map(|t| t.at_act.iter().copied())
        .collect();
    let worst = flown
        .iter()
        .copied()
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(i, m)| {
            json!({
                "step": i,
                "action": steps[i].action,
                "error_max_m": m,
                "predicted_certainty": steps[i].predicted,
                "mission_state": tally[i].worst.map(|(_, state, _)| format!("{state:?}")),
                "markers_fused": tally[i].worst.map(|(_, _, markers)| markers),
            })
        });
    let mean_predicted = mean(&predicted);
    let fraction_within = fraction(within, attributed);
    let fraction_acts = fraction(acts.iter().filter(|&&e| e <= alpha_m).count(), acts.len());
    let sigmas: Vec<f64> = tally
        .iter()
        .flat_map(|t| t.sigmas.iter().copied())
        .collect();
    json!({
        "per_step": per_step,
        "summary": {
            "alpha_m": alpha_m,
            "steps": steps.len(),
            "steps_with_poses": flown.len(),
            "poses_attributed": attributed,
            "poses_unattributed": unattributed,
            "poses_without_position": flight.without_position,
            "poses_without_truth": flight.without_truth,
            "mean_predicted_certainty": mean_predicted,
            "min_predicted_certainty": predicted.iter().copied().reduce(f64::min),
            "pose_weighted_predicted_certainty": mean(&weighted),
            "fraction_poses_within_alpha": fraction_within,
            "fraction_poses_within_alpha_per_axis": fraction(within_axes, attributed),
            "fraction_steps_max_error_within_alpha": fraction(steps_within, flown.len()),
            "acts": acts.len(),
            "fraction_acts_within_alpha": fraction_acts,
            "error_mean_m": mean(&norms),
            "error_max_m": max(&norms),
            "sigma_max_mean_m": mean(&sigmas),
            "prediction_holds": fraction_within
                .zip(mean_predicted)
                .map(|(f, c)| f >= c),
            "prediction_holds_at_acts": fraction_acts
                .zip(mean_predicted)
                .map(|(f, c)| f >= c),
            "worst_step": worst,
        }
    })
}

/// One line for stderr from [`compare`]'s `summary`.
pub(crate) fn summary_line(summary: &Value) -> String {
    let f = |k: &str| summary[k].as_f64().unwrap_or(f64::NAN);
    let u = |k: &str| summary[k].as_u64().unwrap_or(0);
    let worst = &summary["worst_step"];
    let worst = if worst.is_null() {
        "no step flown".to_owned()
    } else {
        format!(
            "worst step {} ({}) {:.1} mm ({}, {} markers)",
            worst["step"],
            worst["action"].as_str().unwrap_or("?"),
            worst["error_max_m"].as_f64().unwrap_or(f64::NAN) * 1e3,
            worst["mission_state"].as_str().unwrap_or("?"),
            worst["markers_fused"]
        )
    };
    format!(
        "prediction vs flight: {} steps, mean predicted C* {:.4}; {:.1} % of {} poses within \
         {:.0} mm ({:.1} % per axis), {:.1} % of steps' max error within, {:.1} % of {} acts; {}",
        u("steps"),
        f("mean_predicted_certainty"),
        f("fraction_poses_within_alpha") * 100.0,
        u("poses_attributed"),
        f("alpha_m") * 1e3,
        f("fraction_poses_within_alpha_per_axis") * 100.0,
        f("fraction_steps_max_error_within_alpha") * 100.0,
        f("fraction_acts_within_alpha") * 100.0,
        u("acts"),
        worst
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn status(stamp_ns: u64, next_action: u32, state: MissionState) -> StatusRecord {
        StatusRecord {
            stamp_ns,
            plan_id: 7,
            next_action,
            state,
        }
    }

    fn pose(stamp_ns: u64, x: f64) -> PoseRecord {
        PoseRecord {
            stamp_ns,
            error_m: [x, 0.0, 0.0],
            sigma_max_m: 0.004,
            certainty: 0.99,
            markers: 2,
        }
    }

    #[test]
    fn poses_go_to_the_step_in_progress_at_their_exposure() {
        let steps = [
            Step {
                action: "place block [0, 0, 0]".to_owned(),
                predicted: Some(0.9),
            },
            Step {
                action: "place block [1, 0, 0]".to_owned(),
                predicted: Some(0.7),
            },
            Step {
                action: "place block [2, 0, 0]".to_owned(),
                predicted: Some(0.8),
            },
        ];
        let flight = Flight {
            poses: vec![
                pose(5, 0.5),   // before the plan: nobody's
                pose(15, 0.01), // step 0 flying
                pose(25, 0.03), // step 0 acting, the pose it acted on is this one
                pose(35, 0.01), // step 1
                pose(36, 0.01), // step 1
                pose(60, 0.5),  // done
            ],
            statuses: vec![
                StatusRecord {
                    plan_id: 0,
                    ..status(1, 0, MissionState::Idle)
                },
                status(10, 0, MissionState::Flying),
                status(26, 0, MissionState::Acting),
                status(30, 1, MissionState::Flying),
                status(50, 3, MissionState::Done),
            ],
            without_position: 2,
            without_truth: 1,
        };
        let v = compare(&steps, &flight, 7, 0.02);
        let per = v["per_step"].as_array().unwrap();
        assert_eq!(per.len(), 3);
        assert_eq!(per[0]["poses"], 2);
        assert_eq!(per[0]["error_max_m"], 0.03);
        assert_eq!(per[0]["error_at_act_m"], 0.03);
        assert_eq!(per[0]["within_alpha"], 0.5);
        assert_eq!(per[1]["poses"], 2);
        assert_eq!(per[1]["error_at_act_m"], Value::Null);
        assert_eq!(per[2]["poses"], 0);
        assert_eq!(per[2]["error_mean_m"], Value::Null);
        let s = &v["summary"];
        assert_eq!(s["poses_attributed"], 4);
        assert_eq!(s["poses_unattributed"], 2);
        assert_eq!(s["steps_with_poses"], 2);
        assert_eq!(s["fraction_poses_within_alpha"], 0.75);
        assert_eq!(s["fraction_steps_max_error_within_alpha"], 0.5);
        assert!((s["mean_predicted_certainty"].as_f64().unwrap() - 0.8).abs() < 1e-12);
        assert!((s["pose_weighted_predicted_certainty"].as_f64().unwrap() - 0.8).abs() < 1e-12);
        assert_eq!(s["prediction_holds"], false);
        assert_eq!(s["worst_step"]["step"], 0);
        assert_eq!(s["acts"], 1);
        assert_eq!(s["worst_step"]["mission_state"], "Flying");
        assert_eq!(per[0]["worst_pose"]["markers_fused"], 2);
        assert!(
            summary_line(s).contains("worst step 0 (place block [0, 0, 0]) 30.0 mm (Flying, 2")
        );
    }
}
