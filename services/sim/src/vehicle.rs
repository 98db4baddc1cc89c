//! The simulated vehicle's motion: a path flown at constant speed, as a pure function of time.

use nalgebra::{Point3, UnitQuaternion, Vector3};

/// A path over the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Path {
    /// Hold still at a point with a heading.
    Hover {
        /// Position, metres.
        at_m: [f64; 3],
        /// Heading about world z, radians.
        yaw_rad: f64,
    },
    /// Back and forth along lanes parallel to x over the rectangle `[x0, x1] x [y0, y1]`,
    /// `lane_m` apart, at `altitude_m`, then back the same way (a closed loop), heading swaying
    /// by `yaw_sway_rad` so the attitude is exercised.
    Lawnmower {
        /// Corner `[x0, y0]`, metres.
        from_m: [f64; 2],
        /// Corner `[x1, y1]`, metres.
        to_m: [f64; 2],
        /// Lane spacing, metres.
        lane_m: f64,
        /// Height above the foundation, metres.
        altitude_m: f64,
        /// Speed along the path, m/s.
        speed_m_s: f64,
        /// Amplitude of the heading's sway, radians.
        yaw_sway_rad: f64,
    },
}

impl Path {
    /// The vehicle's pose at `t_s` seconds from the start: position and `world_from_vehicle`
    /// (vehicle x forward, z up; level).
    #[must_use]
    pub fn pose_at(&self, t_s: f64) -> (Point3<f64>, UnitQuaternion<f64>) {
        match *self {
            Path::Hover { at_m, yaw_rad } => (
                Point3::from(Vector3::from(at_m)),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_rad),
            ),
            Path::Lawnmower {
                from_m,
                to_m,
                lane_m,
                altitude_m,
                speed_m_s,
                yaw_sway_rad,
            } => {
                let waypoints = lawnmower(from_m, to_m, lane_m);
                let p = along(&waypoints, speed_m_s.max(0.0) * t_s.max(0.0));
                let yaw = yaw_sway_rad * (0.2 * t_s).sin();
                (
                    Point3::new(p[0], p[1], altitude_m),
                    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
                )
            }
        }
    }
}

/// The lanes' corner points, there and back (closed).
fn lawnmower(from: [f64; 2], to: [f64; 2], lane: f64) -> Vec<[f64; 2]> {
    let lane = if lane.is_finite() && lane > 0.0 {
        lane
    } else {
        1.0
    };
    let lanes = (((to[1] - from[1]).abs() / lane).floor() as usize).min(10_000) + 1;
    let dy = if to[1] >= from[1] { lane } else { -lane };
    let mut out = Vec::with_capacity(4 * lanes);
    for k in 0..lanes {
        let y = from[1] + dy * k as f64;
        let (a, b) = if k % 2 == 0 {
            (from[0], to[0])
        } else {
            (to[0], from[0])
        };
        out.push([a, y]);
        out.push([b, y]);
    }
    let back: Vec<[f64; 2]> = out.iter().rev().skip(1).copied().collect();
    out.extend(back);
    out
}

/// The point at arc length `s` along the closed polyline `w` (wrapping around).
fn along(w: &[[f64; 2]], s: f64) -> [f64; 2] {
    let seg = |i: usize| {
        let (a, b) = (w[i], w[(i + 1) % w.len()]);
        (a, b, (b[0] - a[0]).hypot(b[1] - a[1]))
    };
    let total: f64 = (0..w.len()).map(|i| seg(i).2).sum();
    if w.is_empty() {
        return [0.0, 0.0];
    }
    if total <= 0.0 {
        return w[0];
    }
    let mut s = s % total;
    for i in 0..w.len() {
        let (a, b, l) = seg(i);
        if s <= l && l > 0.0 {
            let f = s / l;
            return [a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])];
        }
        s -= l;
    }
    w[0]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_lawnmower_covers_its_rectangle_at_its_speed_and_loops() {
        let path = Path::Lawnmower {
            from_m: [0.0, 0.0],
            to_m: [2.0, 1.0],
            lane_m: 0.5,
            altitude_m: 1.2,
            speed_m_s: 0.5,
            yaw_sway_rad: 0.0,
        };
        let (p0, _) = path.pose_at(0.0);
        assert!((p0 - Point3::new(0.0, 0.0, 1.2)).norm() < 1e-12);
        let (p1, _) = path.pose_at(2.0); // 1 m along the first lane
        assert!((p1 - Point3::new(1.0, 0.0, 1.2)).norm() < 1e-12);
        // Lanes at y = 0, 0.5, 1: length 3 x 2 + 2 x 0.5 = 7 m there, 7 m back.
        let (p2, _) = path.pose_at(28.0);
        assert!((p2 - p0).norm() < 1e-9, "closed loop: {p2}");
        let (p3, _) = path.pose_at(14.0);
        assert!(
            (p3 - Point3::new(2.0, 1.0, 1.2)).norm() < 1e-9,
            "far corner: {p3}"
        );
    }
}
