//! The simulated vehicle's position controller: it flies toward the commanded setpoint at a
//! limited speed, with a slowly wandering disturbance (currents, thruster noise) as control
//! noise, so the vehicle never sits exactly where it was told.

use nalgebra::{Point3, UnitQuaternion, Vector3};

/// The controller's limits and noise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlLimits {
    /// Largest speed, m/s (a setpoint may ask for less).
    pub max_speed_m_s: f64,
    /// Largest turn rate, rad/s.
    pub max_yaw_rate_rad_s: f64,
    /// Standard deviation of the position disturbance, metres (per axis, steady state).
    pub disturbance_m: f64,
    /// Its correlation time, seconds.
    pub disturbance_tau_s: f64,
}

impl Default for ControlLimits {
    fn default() -> Self {
        Self {
            max_speed_m_s: 0.5,
            max_yaw_rate_rad_s: 0.6,
            disturbance_m: 0.004,
            disturbance_tau_s: 2.0,
        }
    }
}

/// The vehicle under position control.
#[derive(Debug, Clone)]
pub struct Controlled {
    /// Where the controller has got the vehicle (before the disturbance).
    nominal: Point3<f64>,
    yaw: f64,
    disturbance: Vector3<f64>,
    limits: ControlLimits,
    rng: u64,
}

impl Controlled {
    /// A vehicle at `start` with heading `yaw_rad`.
    #[must_use]
    pub fn new(start: Point3<f64>, yaw_rad: f64, limits: ControlLimits, seed: u64) -> Self {
        Self {
            nominal: start,
            yaw: yaw_rad,
            disturbance: Vector3::zeros(),
            limits,
            rng: seed ^ 0x1234_5678,
        }
    }

    fn gaussian(&mut self) -> f64 {
        let mut u = || {
            self.rng = self.rng.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.rng;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        };
        let (a, b) = (u().max(1e-300), u());
        (-2.0 * a.ln()).sqrt() * (core::f64::consts::TAU * b).cos()
    }

    /// Advances `dt_s` toward `target` (position, heading) at most `speed_m_s` fast; returns the
    /// vehicle's true pose.
    pub fn step(
        &mut self,
        dt_s: f64,
        target: Option<(Point3<f64>, f64, f64)>,
    ) -> (Point3<f64>, UnitQuaternion<f64>) {
        let dt = dt_s.clamp(0.0, 1.0);
        if let Some((p, yaw, speed)) = target {
            let speed = speed.clamp(0.0, self.limits.max_speed_m_s);
            let d = p - self.nominal;
            let n = d.norm();
            if n > 1e-12 {
                self.nominal += d * ((speed * dt).min(n) / n);
            }
            let dyaw = (yaw - self.yaw + core::f64::consts::PI).rem_euclid(core::f64::consts::TAU)
                - core::f64::consts::PI;
            let turn = self.limits.max_yaw_rate_rad_s * dt;
            self.yaw += dyaw.clamp(-turn, turn);
        }
        // Ornstein-Uhlenbeck disturbance: exact discretization.
        let tau = self.limits.disturbance_tau_s.max(1e-3);
        let a = (-dt / tau).exp();
        let s = self.limits.disturbance_m * (1.0 - a * a).sqrt();
        let noise = Vector3::new(self.gaussian(), self.gaussian(), self.gaussian() * 0.5);
        self.disturbance = self.disturbance * a + noise * s;
        (
            self.nominal + self.disturbance,
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), self.yaw),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_vehicle_flies_to_the_setpoint_at_its_speed_and_jitters_there() {
        let mut v = Controlled::new(Point3::new(0.0, 0.0, 1.0), 0.0, ControlLimits::default(), 1);
        let target = Some((Point3::new(1.0, 0.0, 1.0), 0.5, 0.25));
        let (p, _) = v.step(1.0, target);
        assert!((p.x - 0.25).abs() < 0.03, "0.25 m in a second: {p}");
        let mut last = p;
        for _ in 0..100 {
            (last, _) = v.step(0.1, target);
        }
        assert!(
            (last - Point3::new(1.0, 0.0, 1.0)).norm() < 0.03,
            "arrived: {last}"
        );
        assert!(
            (last - Point3::new(1.0, 0.0, 1.0)).norm() > 0.0,
            "never exactly"
        );
        let (_, q) = v.step(0.1, target);
        assert!((q.angle() - 0.5).abs() < 1e-9, "turned to the heading");
    }
}
