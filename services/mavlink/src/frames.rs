//! The project's frames and the autopilot's, and the conversions between them.
//!
//! - **World** (the marker map's, the fusion's): right-handed, z up, x and y level. Its heading
//!   is [`WorldHeading`]: the bearing of its x axis from north, clockwise. The default, 90°,
//!   makes it ENU (x east, y north, z up: ROS REP 103).
//! - **Vehicle body**: x forward, y left, z up (FLU).
//! - **Autopilot** (MAVLink, ArduPilot): local NED (x north, y east, z down), body FRD (x
//!   forward, y right, z down); attitude as the rotation `ned_from_frd` (its quaternion, or
//!   roll, pitch, yaw applied z-y-x).
//!
//! The poses on `fusion/pose` are already the vehicle's origin: the fusion takes the camera's
//! mount (`--camera-mount`) out of each reading with the attitude at the frame's stamp.

use nalgebra::{Matrix3, Matrix6, Rotation3, UnitQuaternion, Vector3};

/// The world's heading: the bearing of its x axis from north, clockwise, radians.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorldHeading {
    /// Bearing of world x from north, clockwise, radians (π/2: ENU).
    pub x_bearing_rad: f64,
}

impl Default for WorldHeading {
    /// ENU: world x points east.
    fn default() -> Self {
        Self {
            x_bearing_rad: std::f64::consts::FRAC_PI_2,
        }
    }
}

/// `frd_from_flu` (its own inverse): y and z turned over.
#[must_use]
pub fn frd_from_flu() -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0)))
}

impl WorldHeading {
    /// A heading of `degrees` (bearing of world x from north, clockwise).
    ///
    /// # Errors
    /// A bearing that is not finite.
    pub fn from_degrees(degrees: f64) -> Result<Self, String> {
        if !degrees.is_finite() {
            return Err(format!("a world heading of {degrees} degrees"));
        }
        Ok(Self {
            x_bearing_rad: degrees.to_radians(),
        })
    }

    /// `ned_from_world`: north = x cos β + y sin β, east = x sin β − y cos β, down = −z.
    #[must_use]
    pub fn ned_from_world(&self) -> Rotation3<f64> {
        let (s, c) = self.x_bearing_rad.sin_cos();
        Rotation3::from_matrix_unchecked(Matrix3::new(c, s, 0.0, s, -c, 0.0, 0.0, 0.0, -1.0))
    }

    /// A world position in local NED (the frames share their origin).
    #[must_use]
    pub fn position_to_ned(&self, p_world: &Vector3<f64>) -> Vector3<f64> {
        self.ned_from_world() * p_world
    }

    /// A local NED position in the world frame.
    #[must_use]
    pub fn position_from_ned(&self, p_ned: &Vector3<f64>) -> Vector3<f64> {
        self.ned_from_world().inverse() * p_ned
    }

    /// A world covariance in local NED: `R C Rᵀ`.
    #[must_use]
    pub fn covariance_to_ned(&self, c_world: &Matrix3<f64>) -> Matrix3<f64> {
        let r = self.ned_from_world();
        r.matrix() * c_world * r.matrix().transpose()
    }

    /// The vehicle's attitude as the autopilot gives it (`ned_from_frd`) as the project's
    /// `world_from_vehicle` (body FLU).
    #[must_use]
    pub fn attitude_from_ned(&self, ned_from_frd: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
        let r =
            self.ned_from_world().inverse() * ned_from_frd.to_rotation_matrix() * frd_from_flu();
        UnitQuaternion::from_rotation_matrix(&r)
    }

    /// The project's `world_from_vehicle` as the autopilot's `ned_from_frd`.
    #[must_use]
    pub fn attitude_to_ned(&self, world_from_vehicle: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
        let r = self.ned_from_world() * world_from_vehicle.to_rotation_matrix() * frd_from_flu();
        UnitQuaternion::from_rotation_matrix(&r)
    }

    /// A world heading (yaw about world z, counter-clockwise from world x) as a NED yaw
    /// (clockwise from north).
    #[must_use]
    pub fn yaw_to_ned(&self, yaw_world_rad: f64) -> f64 {
        wrap_pi(self.x_bearing_rad - yaw_world_rad)
    }

    /// A NED yaw (clockwise from north) as a world heading (counter-clockwise from world x):
    /// the inverse of [`Self::yaw_to_ned`].
    #[must_use]
    pub fn yaw_from_ned(&self, yaw_ned_rad: f64) -> f64 {
        wrap_pi(self.x_bearing_rad - yaw_ned_rad)
    }
}

/// An angle in (−π, π].
#[must_use]
pub fn wrap_pi(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let r = a.rem_euclid(t);
    if r > std::f64::consts::PI { r - t } else { r }
}

/// The variance given to the attitude of a fix that carries no attitude information of its
/// own (the fusion turns the camera's readings by the AHRS's attitude; it does not measure
/// one): a standard deviation of π, rad².
pub const NO_ATTITUDE_VARIANCE_RAD2: f64 = std::f64::consts::PI * std::f64::consts::PI;

/// A 6 × 6 pose covariance (x, y, z, roll, pitch, yaw) as MAVLink's 21 floats: the upper
/// triangle, row by row (position variances at 0, 6 and 11; attitude at 15, 18 and 20).
#[must_use]
pub fn upper_triangle(c: &Matrix6<f64>) -> [f32; 21] {
    let mut out = [0.0f32; 21];
    let mut k = 0;
    for r in 0..6 {
        for col in r..6 {
            #[expect(clippy::cast_possible_truncation)] // MAVLink carries f32
            {
                out[k] = c[(r, col)] as f32;
            }
            k += 1;
        }
    }
    out
}

/// The pose covariance a fix sends: its NED position covariance, no correlation with the
/// attitude, and [`NO_ATTITUDE_VARIANCE_RAD2`] on each attitude axis.
#[must_use]
pub fn fix_covariance(position_ned_m2: &Matrix3<f64>) -> Matrix6<f64> {
    let mut c = Matrix6::zeros();
    c.fixed_view_mut::<3, 3>(0, 0).copy_from(position_ned_m2);
    for i in 3..6 {
        c[(i, i)] = NO_ATTITUDE_VARIANCE_RAD2;
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    fn close(a: &Vector3<f64>, b: &Vector3<f64>) -> bool {
        (a - b).norm() < 1e-12
    }

    #[test]
    fn an_enu_world_position_arrives_as_north_east_down() {
        let h = WorldHeading::default();
        // 1 m east, 2 m north, 3 m up.
        let p = h.position_to_ned(&Vector3::new(1.0, 2.0, 3.0));
        assert!(close(&p, &Vector3::new(2.0, 1.0, -3.0)), "{p}");
        assert!(close(
            &h.position_from_ned(&p),
            &Vector3::new(1.0, 2.0, 3.0)
        ));
        // A world whose x points north: y points west.
        let north = WorldHeading::from_degrees(0.0).unwrap();
        let p = north.position_to_ned(&Vector3::new(1.0, 2.0, 3.0));
        assert!(close(&p, &Vector3::new(1.0, -2.0, -3.0)), "{p}");
        // x at 30° east of north: 1 m along x is cos 30° north, sin 30° east.
        let h30 = WorldHeading::from_degrees(30.0).unwrap();
        let p = h30.position_to_ned(&Vector3::new(1.0, 0.0, 0.0));
        let (s, c) = 30f64.to_radians().sin_cos();
        assert!(close(&p, &Vector3::new(c, s, 0.0)), "{p}");
        assert!(WorldHeading::from_degrees(f64::NAN).is_err());
    }

    #[test]
    fn a_world_covariance_arrives_with_its_axes_swapped_and_its_correlations_kept() {
        let h = WorldHeading::default();
        // Long along world x (east), short along y (north), x-z correlated.
        let c = Matrix3::new(4e-6, 0.0, 1e-6, 0.0, 1e-6, 0.0, 1e-6, 0.0, 9e-6);
        let n = h.covariance_to_ned(&c);
        let want = Matrix3::new(1e-6, 0.0, 0.0, 0.0, 4e-6, -1e-6, 0.0, -1e-6, 9e-6);
        assert!((n - want).norm() < 1e-18, "{n}");
        let six = upper_triangle(&fix_covariance(&n));
        #[expect(clippy::cast_possible_truncation)]
        let f = |x: f64| x as f32;
        assert_eq!(six[0], f(1e-6));
        assert_eq!(six[6], f(4e-6));
        assert_eq!(six[7], f(-1e-6));
        assert_eq!(six[11], f(9e-6));
        assert!(six[1].abs() < 1e-20, "{}", six[1]);
        for i in [15, 18, 20] {
            assert_eq!(six[i], f(NO_ATTITUDE_VARIANCE_RAD2));
        }
        assert_eq!(six.iter().filter(|v| v.abs() > 1e-20).count(), 7);
    }

    #[test]
    fn the_autopilots_attitude_arrives_as_the_world_frame_rotation() {
        let h = WorldHeading::default();
        // Level, nose north (NED yaw 0): in ENU the vehicle's x points north = world +y.
        let level_north = UnitQuaternion::identity();
        let w = h.attitude_from_ned(&level_north);
        assert!(close(&(w * Vector3::x()), &Vector3::y()), "{w}");
        assert!(close(&(w * Vector3::z()), &Vector3::z()), "its up is up");
        assert!(
            close(&(w * Vector3::y()), &(-Vector3::x())),
            "its left is west"
        );
        // Yaw 90° (nose east): the vehicle's x is world x.
        let east = UnitQuaternion::from_euler_angles(0.0, 0.0, FRAC_PI_2);
        let w = h.attitude_from_ned(&east);
        assert!(w.angle_to(&UnitQuaternion::identity()) < 1e-12, "{w}");
        // Roll 10° right wing down (FRD roll +): the vehicle's left (FLU y) goes up.
        let roll = UnitQuaternion::from_euler_angles(10f64.to_radians(), 0.0, FRAC_PI_2);
        let w = h.attitude_from_ned(&roll);
        assert!((w * Vector3::y()).z > 0.17, "{}", w * Vector3::y());
        // Pitch 20° nose up: the nose rises in the world.
        let pitch = UnitQuaternion::from_euler_angles(0.0, 20f64.to_radians(), 0.3);
        assert!((h.attitude_from_ned(&pitch) * Vector3::x()).z > 0.34);
        // And back, for any attitude and heading.
        for (deg, q) in [(90.0, roll), (0.0, pitch), (-73.0, east)] {
            let hd = WorldHeading::from_degrees(deg).unwrap();
            let back = hd.attitude_to_ned(&hd.attitude_from_ned(&q));
            assert!(back.angle_to(&q) < 1e-12);
        }
        // A world yaw turns into a NED yaw: world yaw 0 (along x, east) is NED yaw 90°.
        assert!((h.yaw_to_ned(0.0) - FRAC_PI_2).abs() < 1e-12);
        assert!((h.yaw_to_ned(FRAC_PI_2)).abs() < 1e-12, "world y is north");
        assert!((h.yaw_to_ned(-FRAC_PI_2) - PI).abs() < 1e-12);
        for yaw in [0.0, 1.0, -2.5, 3.0] {
            assert!((h.yaw_from_ned(h.yaw_to_ned(yaw)) - yaw).abs() < 1e-12);
        }
    }
}
