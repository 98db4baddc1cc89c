//! Observations from the ground truth, for `breadcrumb-detector-truth` (the detector's stand-in
//! that reads the simulator instead of the pixels).

use breadcrumb_camera_model::Camera;
use breadcrumb_interfaces::{FrameTruth, MarkerObservation};
use nalgebra::{Point3, Rotation3, UnitQuaternion, Vector3};

use crate::World;
use crate::world::pose_to_nalgebra;

/// Every marker of `world` that is wholly in the image of the camera at `truth` and not hidden
/// behind a block, at its true pose (corners in IPPE_SQUARE's order, decision margin 100).
#[must_use]
pub fn observe(world: &World, truth: &FrameTruth, camera: &Camera) -> Vec<MarkerObservation> {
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
