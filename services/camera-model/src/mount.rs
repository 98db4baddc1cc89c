//! Where the camera sits on the vehicle.
//!
//! The camera's frame is the optical one (z along the optical axis, x to the image's right, y
//! down the image); the vehicle's body frame is x forward, y left, z up (FLU). A mount is the
//! rotation `vehicle_from_camera` and the camera's optical centre in the body frame, written as
//! ROS URDF writes a fixed joint: `x,y,z` in metres and `roll,pitch,yaw` in degrees, fixed axes
//! (`R = Rz(yaw) Ry(pitch) Rx(roll)`). The authors' downward camera at the vehicle's origin is
//! `0,0,0,180,0,0`; a forward camera 20 cm ahead is `0.2,0,0,-90,0,-90`.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// A camera's mount on the vehicle: `vehicle_from_camera` and the camera's position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraMount {
    /// The rotation from the camera's optical frame to the vehicle's body frame.
    pub vehicle_from_camera: Rotation3<f64>,
    /// The camera's optical centre in the body frame (FLU), metres.
    pub position_m: Vector3<f64>,
}

impl Default for CameraMount {
    /// The authors' mount: looking down, at the vehicle's origin.
    fn default() -> Self {
        Self::downward()
    }
}

impl CameraMount {
    /// The authors' mount: camera z along the vehicle's −z (down), camera x along the vehicle's
    /// x (forward), camera y along its −y; at the vehicle's origin.
    #[must_use]
    pub fn downward() -> Self {
        Self {
            vehicle_from_camera: Rotation3::from_matrix_unchecked(Matrix3::new(
                1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0,
            )),
            position_m: Vector3::zeros(),
        }
    }

    /// A mount from `[x, y, z, roll, pitch, yaw]` (metres, degrees; see the module).
    ///
    /// # Errors
    /// What is wrong: a value that is not finite, or an offset over 10 m.
    pub fn from_xyz_rpy(v: [f64; 6]) -> Result<Self, String> {
        if let Some(bad) = v.iter().find(|x| !x.is_finite()) {
            return Err(format!("holds {bad}"));
        }
        let [x, y, z, roll, pitch, yaw] = v;
        let position_m = Vector3::new(x, y, z);
        if position_m.norm() > 10.0 {
            return Err(format!(
                "puts the camera {:.1} m from the vehicle's origin (more than 10 m)",
                position_m.norm()
            ));
        }
        Ok(Self {
            vehicle_from_camera: Rotation3::from_euler_angles(
                roll.to_radians(),
                pitch.to_radians(),
                yaw.to_radians(),
            ),
            position_m,
        })
    }

    /// Parses `X,Y,Z,ROLL,PITCH,YAW` (metres, degrees).
    ///
    /// # Errors
    /// What is wrong with `spec`, naming it.
    pub fn parse(spec: &str) -> Result<Self, String> {
        let v: Vec<f64> = spec
            .split(',')
            .map(|x| x.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| format!("{spec:?}: expected six numbers X,Y,Z,ROLL,PITCH,YAW"))?;
        let v: [f64; 6] = v
            .try_into()
            .map_err(|_| format!("{spec:?}: expected six numbers X,Y,Z,ROLL,PITCH,YAW"))?;
        Self::from_xyz_rpy(v).map_err(|e| format!("{spec:?}: {e}"))
    }

    /// `X,Y,Z,ROLL,PITCH,YAW` (metres, degrees), as [`Self::parse`] reads it.
    #[must_use]
    pub fn describe(&self) -> String {
        let (r, p, y) = self.vehicle_from_camera.euler_angles();
        let t = self.position_m;
        let clean = |v: f64| if v.abs() < 1e-9 { 0.0 } else { v };
        format!(
            "{},{},{},{},{},{}",
            clean(t.x),
            clean(t.y),
            clean(t.z),
            clean(r.to_degrees()),
            clean(p.to_degrees()),
            clean(y.to_degrees())
        )
    }

    /// `world_from_camera` for the vehicle's attitude `world_from_vehicle`.
    #[must_use]
    pub fn world_from_camera(&self, world_from_vehicle: &UnitQuaternion<f64>) -> Rotation3<f64> {
        world_from_vehicle.to_rotation_matrix() * self.vehicle_from_camera
    }

    /// The camera's position in the world, for the vehicle's position and attitude.
    #[must_use]
    pub fn camera_position(
        &self,
        vehicle_world_m: &Vector3<f64>,
        world_from_vehicle: &UnitQuaternion<f64>,
    ) -> Vector3<f64> {
        vehicle_world_m + world_from_vehicle * self.position_m
    }

    /// A point and its covariance in the camera frame, in the vehicle's body frame: `R p + t`,
    /// `R Σ Rᵀ`.
    #[must_use]
    pub fn to_vehicle(
        &self,
        p_camera_m: &Vector3<f64>,
        sigma_camera_m2: &Matrix3<f64>,
    ) -> (Vector3<f64>, Matrix3<f64>) {
        let r = self.vehicle_from_camera.matrix();
        (
            r * p_camera_m + self.position_m,
            r * sigma_camera_m2 * r.transpose(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_downward_mount_is_roll_180() {
        let m = CameraMount::parse("0,0,0,180,0,0").unwrap();
        assert!(
            (m.vehicle_from_camera.matrix() - CameraMount::downward().vehicle_from_camera.matrix())
                .norm()
                < 1e-12
        );
        assert_eq!(CameraMount::downward().describe(), "0,0,0,180,0,0");
    }

    #[test]
    fn the_ros_forward_camera_looks_forward() {
        let m = CameraMount::parse("0.2, 0, -0.1, -90, 0, -90").unwrap();
        let r = m.vehicle_from_camera;
        // Optical axis forward, image right is the vehicle's right (−y), image down is down.
        assert!((r * Vector3::z() - Vector3::x()).norm() < 1e-12);
        assert!((r * Vector3::x() + Vector3::y()).norm() < 1e-12);
        assert!((r * Vector3::y() + Vector3::z()).norm() < 1e-12);
        let back = CameraMount::parse(&m.describe()).unwrap();
        assert!((back.vehicle_from_camera.matrix() - r.matrix()).norm() < 1e-12);
        assert!((back.position_m - m.position_m).norm() < 1e-12);
    }

    #[test]
    fn the_offset_turns_with_the_attitude() {
        let m = CameraMount::parse("0.2,0,-0.1,180,0,0").unwrap();
        // Heading along world y (yaw 90°): forward is +y.
        let q = UnitQuaternion::from_euler_angles(0.0, 0.0, core::f64::consts::FRAC_PI_2);
        let c = m.camera_position(&Vector3::new(1.0, 1.8, 1.1), &q);
        assert!((c - Vector3::new(1.0, 2.0, 1.0)).norm() < 1e-12, "{c}");
        // A reading 1 m below the camera is 1.1 m below the vehicle, 0.2 m ahead.
        let (p, s) = m.to_vehicle(
            &Vector3::new(0.0, 0.0, 1.0),
            &Matrix3::from_diagonal(&Vector3::new(1.0, 2.0, 3.0)),
        );
        assert!((p - Vector3::new(0.2, 0.0, -1.1)).norm() < 1e-12, "{p}");
        assert!((s - Matrix3::from_diagonal(&Vector3::new(1.0, 2.0, 3.0))).norm() < 1e-12);
    }

    #[test]
    fn bad_mounts_are_named() {
        for bad in ["1,2,3", "a,b,c,d,e,f", "0,0,0,NaN,0,0", "20,0,0,0,0,0"] {
            let e = CameraMount::parse(bad).unwrap_err();
            assert!(e.contains(bad), "{e}");
        }
    }
}
