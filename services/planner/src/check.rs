//! The plan checker (NOTES §6): replays a plan state by state and predicts how well the vehicle
//! is localized at every step.
//!
//! At each step the camera is at the working standoff above the slot being worked on (the
//! block's slot for a placement; the pick-up and the put-down slots for a marker move), looking
//! straight down. A marker counts when the segment from the camera to its centre passes through
//! no placed block (segment against box, exactly), its four corners are in the image and the
//! noise model covers its relative position; the counted markers' predicted covariances are
//! rotated into the world frame and fused ([`breadcrumb_fusion::predict_view`]). A step's
//! certainty is `C*` of that fused covariance (a move: pick-up times put-down, since both must
//! succeed), and P(success) is the product over the steps.
//!
//! A step is infeasible when no marker counts from a vantage point, or when it breaks the
//! plan's coverage invariant (no other resting marker within the radius). Occupancy
//! violations (a block into a marker's slot, say) are not steps of a plan at all: the check
//! fails with the action named.

use breadcrumb_camera_model::Camera;
use breadcrumb_camera_model::CameraMount;
use breadcrumb_fusion::{PlacedMarker, predict_view};
use breadcrumb_noise::{NoiseModel, NoisePredictor};
use nalgebra::Vector3;
use serde::Serialize;

use crate::occlusion::Occupancy;
use crate::plan::{Action, Plan, PlanError, Replay, describe, rest_point_m};
use crate::structure::Slot;

/// How steps are judged.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CheckOptions {
    /// Camera height above the surface being worked on, metres.
    pub standoff_m: f64,
    /// Acceptance radius α of Eq. 1, metres.
    pub alpha_m: f64,
    /// Certainty a step needs (steps below it are counted, not made infeasible).
    pub required_certainty: f64,
    /// Marker side, metres.
    pub marker_side_m: f64,
    /// Where the camera sits on the vehicle (the vehicle flies level, heading along world x,
    /// its origin `standoff_m` above the surface worked on).
    pub mount: CameraMount,
}

impl CheckOptions {
    /// The options for `calibration` (its α and marker side) at `standoff_m`, requiring
    /// `required_certainty`.
    #[must_use]
    pub fn for_calibration(
        calibration: &breadcrumb_noise::Calibration,
        standoff_m: f64,
        required_certainty: f64,
    ) -> Self {
        Self {
            standoff_m,
            alpha_m: calibration.alpha_m,
            required_certainty,
            marker_side_m: calibration.marker_side_m,
            mount: CameraMount::downward(),
        }
    }
}

/// A step that cannot be carried out.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Infeasible {
    /// Index of the action.
    pub step: usize,
    /// The action.
    pub action: String,
    /// Why.
    pub why: String,
}

/// One step's prediction.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StepCertainty {
    /// `C*` of the step (a move: pick-up times put-down), 0 when infeasible.
    pub certainty: f64,
    /// Markers counted (a move: the fewer of its two vantage points).
    pub visible: usize,
    /// Markers hidden behind placed blocks (a move: both vantage points together).
    pub occluded: usize,
}

/// What [`check`] finds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CheckReport {
    /// Actions.
    pub steps: usize,
    /// `place_block` actions.
    pub block_placements: usize,
    /// `move_marker` actions.
    pub marker_moves: usize,
    /// Product of the steps' certainties.
    pub p_success: f64,
    /// Smallest step certainty.
    pub min_certainty: f64,
    /// Fraction of block placements with at least two markers counted.
    pub steps_with_two_markers_visible: f64,
    /// Steps that cannot be carried out, with why.
    pub infeasible_steps: Vec<Infeasible>,
    /// Camera-to-marker lines of sight blocked by placed blocks, over all vantage points.
    pub occluded_sightlines: usize,
    /// Steps whose certainty is below the requirement.
    pub steps_below_required: usize,
    /// The requirement.
    pub required_certainty: f64,
    /// Per step.
    #[serde(skip)]
    pub per_step: Vec<StepCertainty>,
}

/// What a camera above `slot` would fuse from the resting markers other than `except`.
struct Vantage {
    certainty: f64,
    visible: usize,
    occluded: Vec<u32>,
    unusable: Vec<u32>,
}

struct Checker<'a, P> {
    model: &'a NoiseModel<P>,
    camera: &'a Camera,
    options: CheckOptions,
    cell: f64,
}

impl<P: NoisePredictor> Checker<'_, P> {
    fn vantage(
        &self,
        slot: Slot,
        replay: &Replay,
        occupancy: &Occupancy,
        except: Option<u32>,
    ) -> Vantage {
        let p = rest_point_m(slot, self.cell);
        let mount = &self.options.mount;
        let eye = Vector3::new(p[0], p[1], p[2] + self.options.standoff_m) + mount.position_m;
        let mut seen = Vec::new();
        let mut occluded = Vec::new();
        for (id, &m) in replay.markers().iter().enumerate() {
            let id = id as u32;
            if Some(id) == except {
                continue;
            }
            let q = rest_point_m(m, self.cell);
            // The marker's face, a hair above the block it lies on.
            let centre = Vector3::new(q[0], q[1], q[2] + 1e-6);
            if occupancy.blocks(&eye, &centre) {
                occluded.push(id);
            } else {
                seen.push(PlacedMarker {
                    id,
                    position_world_m: centre,
                    yaw_rad: 0.0,
                });
            }
        }
        let view = predict_view(
            self.model,
            self.camera,
            &eye,
            &mount.vehicle_from_camera,
            &seen,
            self.options.marker_side_m,
            self.options.alpha_m,
        );
        match view {
            Ok(view) => {
                let unusable = view
                    .markers
                    .iter()
                    .filter(|m| m.prediction.is_err())
                    .map(|m| m.id)
                    .collect();
                let visible = view.markers.iter().filter(|m| m.prediction.is_ok()).count();
                Vantage {
                    certainty: view.fused.map_or(0.0, |(_, c)| c),
                    visible,
                    occluded,
                    unusable,
                }
            }
            Err(_) => Vantage {
                certainty: 0.0,
                visible: 0,
                occluded,
                unusable: seen.iter().map(|m| m.id).collect(),
            },
        }
    }
}

fn no_marker_why(slot: Slot, what: &str, v: &Vantage) -> String {
    let mut why = format!("no marker in view from above {slot:?} ({what})");
    if !v.occluded.is_empty() {
        why += &format!("; hidden behind placed blocks: {:?}", v.occluded);
    }
    if !v.unusable.is_empty() {
        why += &format!(
            "; out of the camera's view or the noise model's domain: {:?}",
            v.unusable
        );
    }
    why
}

/// Replays `plan` and predicts every step's certainty with `model` for `camera`.
///
/// # Errors
/// [`PlanError::Violation`] for an action that breaks occupancy (not a coverage shortfall, which
/// is reported as an infeasible step), [`PlanError::Incomplete`] for a plan that leaves slots
/// unplaced.
pub fn check<P: NoisePredictor>(
    plan: &Plan,
    model: &NoiseModel<P>,
    camera: &Camera,
    options: CheckOptions,
) -> Result<CheckReport, PlanError> {
    let checker = Checker {
        model,
        camera,
        options,
        cell: plan.cell_size,
    };
    let mut replay = Replay::new(plan)?;
    let mut occupancy = Occupancy::new(&plan.slots, plan.cell_size);
    let mut per_step = Vec::with_capacity(plan.actions.len());
    let mut infeasible = Vec::new();
    let (mut placements, mut with_two) = (0usize, 0usize);
    let mut occluded_sightlines = 0;
    for (index, action) in plan.actions.iter().enumerate() {
        let mut whys = Vec::new();
        if let Some(v) = replay.uncovered(action) {
            whys.push(v.to_string());
        }
        let step = match *action {
            Action::PlaceBlock { slot } => {
                let v = checker.vantage(slot, &replay, &occupancy, None);
                placements += 1;
                if v.visible >= 2 {
                    with_two += 1;
                }
                if v.visible == 0 {
                    whys.push(no_marker_why(slot, "block placement", &v));
                }
                StepCertainty {
                    certainty: v.certainty,
                    visible: v.visible,
                    occluded: v.occluded.len(),
                }
            }
            Action::MoveMarker { marker, from, to } => {
                let pick = checker.vantage(from, &replay, &occupancy, Some(marker));
                let put = checker.vantage(to, &replay, &occupancy, Some(marker));
                if pick.visible == 0 {
                    whys.push(no_marker_why(from, "pick-up", &pick));
                }
                if put.visible == 0 {
                    whys.push(no_marker_why(to, "put-down", &put));
                }
                StepCertainty {
                    certainty: pick.certainty * put.certainty,
                    visible: pick.visible.min(put.visible),
                    occluded: pick.occluded.len() + put.occluded.len(),
                }
            }
        };
        occluded_sightlines += step.occluded;
        let mut step = step;
        if !whys.is_empty() {
            // An infeasible step cannot succeed, whatever the markers it does see say.
            step.certainty = 0.0;
            infeasible.push(Infeasible {
                step: index,
                action: describe(action),
                why: whys.join("; "),
            });
        }
        replay
            .apply(action)
            .map_err(|violation| PlanError::Violation {
                index,
                action: describe(action),
                violation,
            })?;
        if let Action::PlaceBlock { slot } = *action {
            occupancy.set(slot);
        }
        per_step.push(step);
    }
    replay.finish()?;
    let p_success = per_step.iter().map(|s| s.certainty).product();
    let min_certainty = per_step
        .iter()
        .map(|s| s.certainty)
        .fold(f64::INFINITY, f64::min);
    let steps_below_required = per_step
        .iter()
        .filter(|s| s.certainty < options.required_certainty)
        .count();
    Ok(CheckReport {
        steps: plan.actions.len(),
        block_placements: placements,
        marker_moves: plan.actions.len() - placements,
        p_success,
        min_certainty: if per_step.is_empty() {
            1.0
        } else {
            min_certainty
        },
        steps_with_two_markers_visible: if placements == 0 {
            0.0
        } else {
            with_two as f64 / placements as f64
        },
        infeasible_steps: infeasible,
        occluded_sightlines,
        steps_below_required,
        required_certainty: options.required_certainty,
        per_step,
    })
}
