//! The 3D scene: the structure, the markers and the plan's next steps ([`crate::SCENE`]), and the
//! vehicle with its covariance ellipsoid ([`crate::VEHICLE`]), in the `world` frame (z up,
//! metres). Each update carries its whole entities, so a reader that seeks into a recording
//! sees the whole scene from the last message.

use breadcrumb_interfaces::messages::{
    MarkerMap, MissionStatus, PlanAction, PlanActionKind, PlanHeader, PoseEstimate, SimWorld, Slot,
};
use foxglove::schemas::{
    Color, CubePrimitive, LinePrimitive, Point3, Pose, SceneEntity, SceneUpdate, SpherePrimitive,
    TextPrimitive, Vector3,
};
use iceoryx2_bb_container::vector::Vector as _;
use nalgebra::{Matrix3, Rotation3, SymmetricEigen, UnitQuaternion};

use crate::{SCENE, ViewMessage, WORLD_FRAME, color, encoded, index_of, quaternion, timestamp};

/// The side of a marker's black square where no simulator says it: the project's AprilTag.
const DEFAULT_MARKER_SIDE_M: f64 = 0.1143;

/// The most blocks a scene draws (the simulator's most): a plan or a world that claims more is
/// drawn up to here, so one message cannot make a scene of millions of cubes.
const MAX_DRAWN: usize = breadcrumb_interfaces::messages::MAX_SIM_BLOCKS;

/// How many of the plan's next actions are drawn.
const NEXT_STEPS: usize = 3;

/// The thickness of the foundation's plate drawn under layer 0, metres.
const FOUNDATION_THICKNESS_M: f64 = 0.02;

/// The latest of each message the structure is made of.
#[derive(Default)]
pub(crate) struct Scene {
    pub(crate) map: Option<MarkerMap>,
    pub(crate) plan: Option<(PlanHeader, Vec<PlanAction>)>,
    pub(crate) mission: Option<MissionStatus>,
    pub(crate) world: Option<Box<SimWorld>>,
}

fn v3(p: [f64; 3]) -> Vector3 {
    Vector3 {
        x: p[0],
        y: p[1],
        z: p[2],
    }
}

fn pose(p: [f64; 3], q: [f64; 4]) -> Option<Pose> {
    Some(Pose {
        position: Some(v3(p)),
        orientation: Some(quaternion(q)),
    })
}

fn level(p: [f64; 3]) -> Option<Pose> {
    pose(p, [1.0, 0.0, 0.0, 0.0])
}

fn yawed(p: [f64; 3], yaw: f64) -> Option<Pose> {
    let (s, c) = (yaw / 2.0).sin_cos();
    pose(p, [c, 0.0, 0.0, s])
}

/// The centre of slot `s` for cells of side `c`.
fn centre(s: Slot, c: f64) -> [f64; 3] {
    [
        (f64::from(s[0]) + 0.5) * c,
        (f64::from(s[1]) + 0.5) * c,
        (f64::from(s[2]) + 0.5) * c,
    ]
}

fn cube(p: [f64; 3], size: [f64; 3], color: Color) -> CubePrimitive {
    CubePrimitive {
        pose: level(p),
        size: Some(v3(size)),
        color: Some(color),
    }
}

fn text(p: [f64; 3], text: String, color: Color) -> TextPrimitive {
    TextPrimitive {
        pose: level(p),
        billboard: true,
        font_size: 14.0,
        scale_invariant: true,
        color: Some(color),
        text,
    }
}

fn entity(stamp: u64, id: &str) -> SceneEntity {
    SceneEntity {
        timestamp: Some(timestamp(stamp)),
        frame_id: WORLD_FRAME.to_owned(),
        id: id.to_owned(),
        ..SceneEntity::default()
    }
}

impl Scene {
    fn cell(&self) -> Option<f64> {
        let usable = |c: f64| c.is_finite() && c > 0.0;
        self.plan
            .as_ref()
            .map(|(h, _)| h.cell_size_m)
            .filter(|c| usable(*c))
            .or_else(|| {
                self.world
                    .as_ref()
                    .map(|w| w.cell_size_m)
                    .filter(|c| usable(*c))
            })
    }

    /// The slots the vehicle has filled: the plan's blocks before the mission's next action
    /// (what the vehicle believes it did), or the simulator's blocks without a plan.
    fn placed(&self) -> Vec<Slot> {
        match (&self.plan, &self.mission) {
            (Some((header, actions)), Some(m)) if m.plan_id == header.plan_id => actions
                .iter()
                .filter(|a| a.index < m.next_action && a.kind == PlanActionKind::PlaceBlock)
                .map(|a| a.to)
                .take(MAX_DRAWN)
                .collect(),
            (Some(_), _) => Vec::new(),
            (None, _) => self
                .world
                .as_ref()
                .map(|w| {
                    w.blocks
                        .as_slice()
                        .iter()
                        .copied()
                        .take(MAX_DRAWN)
                        .collect()
                })
                .unwrap_or_default(),
        }
    }

    /// The whole structure as one [`SCENE`] message.
    pub(crate) fn update(&self, stamp: u64) -> ViewMessage {
        let mut update = SceneUpdate::default();
        if let Some(c) = self.cell() {
            update.entities.push(self.structure(stamp, c));
            update.entities.push(self.next_steps(stamp, c));
        }
        update.entities.push(self.markers(stamp));
        ViewMessage {
            channel: index_of(SCENE),
            log_time_ns: stamp,
            data: encoded(&update),
        }
    }

    /// The foundation under the plan's footprint (or the simulator's blocks and markers) with
    /// a cell to spare, and the placed blocks.
    fn structure(&self, stamp: u64, c: f64) -> SceneEntity {
        let mut e = entity(stamp, "structure");
        let placed = self.placed();
        // In cells, as f64: a slot at i32's ends, or a marker far away, is no overflow.
        let mut footprint: Vec<[f64; 2]> = self
            .plan
            .as_ref()
            .map(|(_, a)| {
                a.iter()
                    .take(MAX_DRAWN)
                    .map(|a| [f64::from(a.to[0]), f64::from(a.to[1])])
                    .collect()
            })
            .unwrap_or_default();
        footprint.extend(placed.iter().map(|s| [f64::from(s[0]), f64::from(s[1])]));
        if let Some(w) = &self.world {
            // The cell the marker lies in.
            footprint.extend(
                w.markers
                    .as_slice()
                    .iter()
                    .map(|m| [(m.pose.x_m / c).floor(), (m.pose.y_m / c).floor()])
                    .filter(|p| p.iter().all(|v| v.is_finite())),
            );
        }
        if let (Some(lo), Some(hi)) = (
            footprint
                .iter()
                .copied()
                .reduce(|a, b| [a[0].min(b[0]), a[1].min(b[1])]),
            footprint
                .iter()
                .copied()
                .reduce(|a, b| [a[0].max(b[0]), a[1].max(b[1])]),
        ) {
            let (x0, y0) = ((lo[0] - 1.0) * c, (lo[1] - 1.0) * c);
            let (x1, y1) = ((hi[0] + 2.0) * c, (hi[1] + 2.0) * c);
            e.cubes.push(cube(
                [
                    (x0 + x1) / 2.0,
                    (y0 + y1) / 2.0,
                    -FOUNDATION_THICKNESS_M / 2.0,
                ],
                [x1 - x0, y1 - y0, FOUNDATION_THICKNESS_M],
                color(0.55, 0.55, 0.5, 1.0),
            ));
        }
        for s in placed {
            e.cubes.push(cube(
                centre(s, c),
                [c * 0.98; 3],
                color(0.85, 0.75, 0.55, 1.0),
            ));
        }
        e
    }

    /// The mission's next actions: a block's slot as a ghost, a marker's move as a line from
    /// where it lies to where it goes.
    fn next_steps(&self, stamp: u64, c: f64) -> SceneEntity {
        let mut e = entity(stamp, "next_steps");
        let Some((header, actions)) = &self.plan else {
            return e;
        };
        let next = self
            .mission
            .as_ref()
            .filter(|m| m.plan_id == header.plan_id)
            .map_or(0, |m| m.next_action);
        let ahead = actions.iter().filter(|a| a.index >= next).take(NEXT_STEPS);
        for (i, a) in ahead.enumerate() {
            let fade = 0.6 - 0.15 * i as f64;
            let to = centre(a.to, c);
            if a.kind == PlanActionKind::PlaceBlock {
                e.cubes
                    .push(cube(to, [c * 0.98; 3], color(0.2, 0.8, 0.3, fade)));
                e.texts.push(text(
                    [to[0], to[1], to[2] + c],
                    format!("{}: block", a.index),
                    color(0.2, 0.8, 0.3, 1.0),
                ));
            } else {
                let from = centre(a.from, c);
                let (from, to) = (
                    [from[0], from[1], from[2] - c / 2.0],
                    [to[0], to[1], to[2] - c / 2.0],
                );
                e.lines.push(LinePrimitive {
                    r#type: 0, // LINE_STRIP
                    thickness: 3.0,
                    scale_invariant: true,
                    points: [from, to]
                        .iter()
                        .map(|p| Point3 {
                            x: p[0],
                            y: p[1],
                            z: p[2],
                        })
                        .collect(),
                    color: Some(color(0.95, 0.8, 0.1, fade + 0.3)),
                    ..LinePrimitive::default()
                });
                e.texts.push(text(
                    [to[0], to[1], to[2] + c],
                    format!("{}: marker {}", a.index, a.marker_id),
                    color(0.95, 0.8, 0.1, 1.0),
                ));
            }
        }
        e
    }

    /// Every marker of the map at its resting pose, its id above it; one the vehicle carries
    /// in orange.
    fn markers(&self, stamp: u64) -> SceneEntity {
        let mut e = entity(stamp, "markers");
        let side = self
            .world
            .as_ref()
            .map(|w| w.marker_side_m)
            .filter(|s| s.is_finite() && *s > 0.0)
            .unwrap_or(DEFAULT_MARKER_SIDE_M);
        let Some(map) = &self.map else {
            return e;
        };
        for m in map.markers.as_slice() {
            let carried = m.in_gripper.is_true();
            let tint = if carried {
                color(1.0, 0.5, 0.0, 0.8)
            } else {
                color(0.05, 0.05, 0.05, 1.0)
            };
            let p = m.pose.position_m();
            e.cubes.push(CubePrimitive {
                pose: yawed([p[0], p[1], p[2] - 0.001], m.pose.yaw_rad),
                size: Some(v3([side, side, 0.002])),
                color: Some(tint),
            });
            let label = if carried {
                format!("{} (carried)", m.id)
            } else {
                m.id.to_string()
            };
            e.texts.push(text(
                [p[0], p[1], p[2] + side / 2.0],
                label,
                color(1.0, 1.0, 1.0, 1.0),
            ));
        }
        e
    }
}

/// The vehicle at the fused camera position turned by its attitude, and the position's 3-sigma
/// covariance ellipsoid (a sphere scaled along the covariance's eigenvectors).
pub(crate) fn vehicle(stamp: u64, fix: &PoseEstimate, attitude: [f64; 4]) -> SceneUpdate {
    let mut e = entity(stamp, "vehicle");
    let p = fix.position_world_m;
    e.cubes.push(CubePrimitive {
        pose: pose(p, attitude),
        size: Some(v3([0.46, 0.34, 0.25])), // a BlueROV2's hull
        color: Some(color(0.2, 0.4, 0.9, 0.35)),
    });
    if let Some((axes, orientation)) = ellipsoid(&fix.covariance_world_m2) {
        e.spheres.push(SpherePrimitive {
            pose: pose(p, orientation),
            size: Some(v3(axes)),
            color: Some(color(1.0, 0.4, 0.1, 0.6)),
        });
    }
    e.texts.push(text(
        [p[0], p[1], p[2] + 0.3],
        format!("C* {:.3}", fix.certainty),
        color(1.0, 1.0, 1.0, 1.0),
    ));
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![e],
    }
}

/// The 3-sigma ellipsoid of `cov`: its diameters along its axes, and the rotation from the
/// world to the axes as `[w, x, y, z]`; `None` for a covariance that is not finite and
/// positive semi-definite.
fn ellipsoid(cov: &[[f64; 3]; 3]) -> Option<([f64; 3], [f64; 4])> {
    let m = Matrix3::from_fn(|r, c| cov[r][c]);
    if !m.iter().all(|v| v.is_finite()) {
        return None;
    }
    // Bounded iterations: a covariance the solver does not settle on gives no ellipsoid.
    let eigen = SymmetricEigen::try_new(m, f64::EPSILON, 1000)?;
    // Rounding leaves a singular covariance's zero eigenvalue a hair below zero.
    let largest = eigen.eigenvalues.amax();
    if eigen.eigenvalues.iter().any(|l| *l < -1e-12 * largest) {
        return None;
    }
    let eigenvalues = eigen.eigenvalues.map(|l| l.max(0.0));
    let mut axes = eigen.eigenvectors;
    if axes.determinant() < 0.0 {
        axes.column_mut(2).neg_mut(); // a rotation, not a reflection
    }
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(axes));
    let d = eigenvalues.map(|l| 6.0 * l.sqrt());
    Some(([d[0], d[1], d[2]], [q.w, q.i, q.j, q.k]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ellipsoid_of_an_axis_aligned_covariance_has_its_three_sigma_diameters() {
        let (d, q) = ellipsoid(&[[4e-6, 0.0, 0.0], [0.0, 1e-6, 0.0], [0.0, 0.0, 9e-6]]).unwrap();
        let mut sorted = d;
        sorted.sort_by(f64::total_cmp);
        for (got, want) in sorted.iter().zip([6e-3, 12e-3, 18e-3]) {
            assert!((got - want).abs() < 1e-12, "{d:?}");
        }
        let norm: f64 = q.iter().map(|v| v * v).sum();
        assert!((norm - 1.0).abs() < 1e-12);
        assert!(ellipsoid(&[[f64::NAN, 0.0, 0.0], [0.0; 3], [0.0; 3]]).is_none());
        assert!(ellipsoid(&[[-1.0, 0.0, 0.0], [0.0; 3], [0.0; 3]]).is_none());
    }
}
