//! The simulator service's set-up and motion (`breadcrumb-sim`): the world and the path from
//! their command-line specs, the vehicle's motion tick by tick, the AHRS noise.

use breadcrumb_interfaces::VehicleSetpoint;
use breadcrumb_node::args::{non_negative, positive};
use nalgebra::{Point3, UnitQuaternion, Vector3};

use crate::World;
use crate::control::{ControlLimits, Controlled};
use crate::vehicle::Path;

/// A spec that does not describe a world or a path; the text names the argument.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct SpecError(pub String);

fn bad(text: String) -> SpecError {
    SpecError(text)
}

fn parse_list(text: &str, what: &str) -> Result<Vec<f64>, SpecError> {
    text.split(',')
        .map(|v| {
            v.trim()
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| bad(format!("{what}: {v:?} is not a finite number")))
        })
        .collect()
}

/// The world of `--world`: `field:NX,NY,SPACING` (NX x NY markers, SPACING cells apart, ids
/// from 0) or a world file (JSON).
///
/// # Errors
/// [`SpecError`] naming `--world` and what is wrong.
pub fn world_from_spec(spec: &str) -> Result<World, SpecError> {
    let Some(rest) = spec.strip_prefix("field:") else {
        let text = breadcrumb_node::files::read_limited(
            spec.as_ref(),
            breadcrumb_node::files::MAX_DOCUMENT_BYTES,
        )
        .map_err(|e| bad(format!("--world: {e}")))?;
        return World::from_json(&text, spec).map_err(|e| bad(format!("--world {spec}: {e}")));
    };
    let v = parse_list(rest, "--world")?;
    let [nx, ny, spacing] = v.as_slice() else {
        return Err(bad(format!(
            "--world {spec:?}: expected three numbers NX,NY,SPACING"
        )));
    };
    let ok = |x: f64| (1.0..=64.0).contains(&x) && x.fract() == 0.0;
    if !(ok(*nx) && ok(*ny) && ok(*spacing)) {
        return Err(bad(format!(
            "--world {spec:?}: NX, NY and SPACING must be whole numbers from 1 to 64"
        )));
    }
    let w = World::marker_field(*nx as u32, *ny as u32, *spacing as i32);
    w.validate()
        .map_err(|e| bad(format!("--world {spec:?}: {e}")))?;
    Ok(w)
}

/// Writes the world's markers as a bookkeeping initial map (`{"markers":[...]}`), atomically.
///
/// # Errors
/// [`SpecError`] naming `--export-map` and the file system's error.
pub fn export_map(w: &World, path: &std::path::Path) -> Result<(), SpecError> {
    let markers: Vec<serde_json::Value> = w
        .markers
        .iter()
        .map(|m| {
            serde_json::json!({"id": m.id, "in_gripper": m.in_gripper, "pose": {
                "x_m": m.pose.x_m, "y_m": m.pose.y_m, "z_m": m.pose.z_m, "yaw_rad": m.pose.yaw_rad}})
        })
        .collect();
    let text = serde_json::to_string_pretty(&serde_json::json!({ "markers": markers }))
        .map_err(|e| bad(format!("--export-map: {e}")))?;
    breadcrumb_node::files::write_atomic(
        path,
        text.as_bytes(),
        breadcrumb_node::files::Access::Private,
    )
    .map_err(|e| bad(format!("--export-map: {e}")))
}

/// What moves the vehicle: `--path` and the numbers it uses (the service's arguments).
#[derive(Debug, Clone, clap::Args)]
pub struct MotionSpec {
    /// The path: `lawnmower` (over the marker field), `hover:X,Y,Z[,YAW]`, or
    /// `setpoint[:X,Y,Z]` (start there, then follow `vehicle/setpoint`).
    #[arg(long, default_value = "lawnmower")]
    pub path: String,
    /// Flying height above the foundation, metres (lawnmower, and the default setpoint start).
    #[arg(long = "altitude", default_value_t = 1.0, value_parser = positive)]
    pub altitude_m: f64,
    /// Speed along the lawnmower path, m/s.
    #[arg(long = "speed", default_value_t = 0.15, value_parser = non_negative)]
    pub speed_m_s: f64,
    /// Speed limit of the position controller, m/s (setpoint mode).
    #[arg(long = "max-speed", default_value_t = 0.5, value_parser = positive)]
    pub max_speed_m_s: f64,
    /// Control noise: standard deviation of the position disturbance, metres (setpoint mode).
    #[arg(long = "control-noise", default_value_t = 0.004, value_parser = non_negative)]
    pub control_noise_m: f64,
    /// Seed of the AHRS noise and of the controller's disturbance.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

impl MotionSpec {
    /// Whether the vehicle follows `vehicle/setpoint` (`--path setpoint[:X,Y,Z]`), so the
    /// service subscribes to it. A malformed path is refused by [`Motion::from_spec`].
    #[must_use]
    pub fn follows_setpoints(&self) -> bool {
        self.path.starts_with("setpoint")
    }
}

/// How the vehicle moves.
#[derive(Debug)]
pub enum Motion {
    /// Along a fixed path.
    Path(Path),
    /// To the setpoints of `vehicle/setpoint`, under a speed-limited, noisy controller; the
    /// target held (position, yaw, speed limit).
    Setpoint(Box<Controlled>, Option<(Point3<f64>, f64, f64)>),
}

impl Motion {
    /// The motion of `spec` over world `w`.
    ///
    /// # Errors
    /// [`SpecError`] naming `--path`.
    pub fn from_spec(spec: &MotionSpec, w: &World) -> Result<Self, SpecError> {
        let p = spec.path.as_str();
        if let Some(rest) = p.strip_prefix("setpoint") {
            let start = if let Some(xyz) = rest.strip_prefix(':') {
                match parse_list(xyz, "--path")?.as_slice() {
                    [x, y, z] => Point3::new(*x, *y, *z),
                    _ => return Err(bad(format!("--path {p:?}: expected setpoint:X,Y,Z"))),
                }
            } else if rest.is_empty() {
                // Above the markers' centre.
                let n = w.markers.len().max(1) as f64;
                let (sx, sy) = w
                    .markers
                    .iter()
                    .fold((0.0, 0.0), |(x, y), m| (x + m.pose.x_m, y + m.pose.y_m));
                Point3::new(sx / n, sy / n, spec.altitude_m)
            } else {
                return Err(bad(format!(
                    "--path {p:?}: expected setpoint or setpoint:X,Y,Z"
                )));
            };
            let limits = ControlLimits {
                max_speed_m_s: spec.max_speed_m_s,
                disturbance_m: spec.control_noise_m,
                ..ControlLimits::default()
            };
            let vehicle = Controlled::new(start, 0.0, limits, spec.seed);
            return Ok(Self::Setpoint(Box::new(vehicle), None));
        }
        if p == "lawnmower" {
            let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
            for m in &w.markers {
                lo = [lo[0].min(m.pose.x_m), lo[1].min(m.pose.y_m)];
                hi = [hi[0].max(m.pose.x_m), hi[1].max(m.pose.y_m)];
            }
            if w.markers.is_empty() {
                (lo, hi) = ([0.0, 0.0], [1.0, 1.0]);
            }
            return Ok(Self::Path(Path::Lawnmower {
                from_m: lo,
                to_m: hi,
                lane_m: (hi[1] - lo[1]).max(0.4) / 2.0,
                altitude_m: spec.altitude_m,
                speed_m_s: spec.speed_m_s,
                yaw_sway_rad: 0.3,
            }));
        }
        if let Some(rest) = p.strip_prefix("hover:") {
            let v = parse_list(rest, "--path")?;
            let (at, yaw) = match v.as_slice() {
                [x, y, z] => ([*x, *y, *z], 0.0),
                [x, y, z, yaw] => ([*x, *y, *z], *yaw),
                _ => return Err(bad(format!("--path {p:?}: expected hover:X,Y,Z[,YAW]"))),
            };
            return Ok(Self::Path(Path::Hover {
                at_m: at,
                yaw_rad: yaw,
            }));
        }
        Err(bad(format!(
            "--path {p:?}: expected lawnmower, hover:X,Y,Z[,YAW] or setpoint[:X,Y,Z]"
        )))
    }

    /// Takes a setpoint (setpoint mode; ignored on a path).
    ///
    /// # Errors
    /// A setpoint with a non-finite number is refused (and the old target kept).
    pub fn set_target(&mut self, sp: &VehicleSetpoint) -> Result<(), String> {
        if let Self::Setpoint(_, target) = self {
            let p = Point3::from(Vector3::from(sp.position_m));
            if !(p.coords.iter().all(|v| v.is_finite()) && sp.yaw_rad.is_finite()) {
                return Err(format!("setpoint with a non-finite number ignored: {sp:?}"));
            }
            *target = Some((p, sp.yaw_rad, sp.max_speed_m_s));
        }
        Ok(())
    }

    /// Whether the motion follows setpoints.
    #[must_use]
    pub fn follows_setpoints(&self) -> bool {
        matches!(self, Self::Setpoint(..))
    }

    /// The vehicle's pose `elapsed_s` after the start, `dt_s` after the last call.
    pub fn pose(&mut self, elapsed_s: f64, dt_s: f64) -> (Point3<f64>, UnitQuaternion<f64>) {
        match self {
            Self::Path(path) => path.pose_at(elapsed_s),
            Self::Setpoint(vehicle, target) => vehicle.step(dt_s, *target),
        }
    }
}

/// The AHRS's error: a Gaussian rotation of `sigma_rad` per axis (Box-Muller on SplitMix64).
#[derive(Debug, Clone)]
pub struct AhrsNoise {
    state: u64,
    sigma_rad: f64,
}

impl AhrsNoise {
    /// Noise of `sigma_rad` per axis, seeded.
    #[must_use]
    pub fn new(seed: u64, sigma_rad: f64) -> Self {
        Self {
            state: seed ^ 0xA5A5,
            sigma_rad,
        }
    }

    fn uniform(&mut self) -> f64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }

    fn gaussian(&mut self) -> f64 {
        let u = self.uniform().max(1e-300);
        let v = self.uniform();
        (-2.0 * u.ln()).sqrt() * (core::f64::consts::TAU * v).cos()
    }

    /// What the AHRS reads for the true attitude `q`, as `[w, x, y, z]`.
    pub fn measure(&mut self, q: &UnitQuaternion<f64>) -> [f64; 4] {
        let err = Vector3::new(self.gaussian(), self.gaussian(), self.gaussian()) * self.sigma_rad;
        let m = (UnitQuaternion::from_scaled_axis(err) * q).into_inner();
        [m.w, m.i, m.j, m.k]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(path: &str) -> MotionSpec {
        MotionSpec {
            path: path.to_owned(),
            altitude_m: 1.0,
            speed_m_s: 0.15,
            max_speed_m_s: 0.5,
            control_noise_m: 0.0,
            seed: 0,
        }
    }

    #[test]
    fn specs_parse_or_name_the_argument() {
        let w = world_from_spec("field:2,2,3").unwrap();
        assert_eq!(w.markers.len(), 4);
        for bad in [
            "field:0,2,3",
            "field:2,2",
            "field:a,b,c",
            "/nonexistent.json",
        ] {
            let e = world_from_spec(bad).unwrap_err().0;
            assert!(e.starts_with("--world"), "{e}");
        }
        assert!(matches!(
            Motion::from_spec(&spec("lawnmower"), &w),
            Ok(Motion::Path(_))
        ));
        assert!(Motion::from_spec(&spec("hover:1,1,1,0.5"), &w).is_ok());
        let mut sp = Motion::from_spec(&spec("setpoint"), &w).unwrap();
        assert!(sp.follows_setpoints());
        let bad_sp = VehicleSetpoint {
            position_m: [f64::NAN, 0.0, 1.0],
            ..VehicleSetpoint::default()
        };
        assert!(sp.set_target(&bad_sp).is_err());
        for bad in ["hover:1,1", "setpoint:1,2", "circle", "setpointx"] {
            let e = Motion::from_spec(&spec(bad), &w).unwrap_err().0;
            assert!(e.starts_with("--path"), "{e}");
        }
    }

    #[test]
    fn ahrs_noise_is_seeded_and_zero_is_exact() {
        let q = UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3);
        let mut exact = AhrsNoise::new(1, 0.0);
        let m = exact.measure(&q);
        assert!((m[0] - q.w).abs() < 1e-12);
        let (mut a, mut b) = (AhrsNoise::new(7, 0.01), AhrsNoise::new(7, 0.01));
        assert_eq!(a.measure(&q), b.measure(&q));
    }
}
