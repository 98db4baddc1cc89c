//! The fusion service's work (`breadcrumb-fusion`): one frame's observations, their predicted
//! covariances, the marker map and the attitude in, one [`PoseEstimate`] out.

use breadcrumb_camera_model::CameraMount;
use breadcrumb_interfaces::{
    FusionStatus, MarkerMap, MarkerObservations, ObservationCovariances, PoseEstimate, Usability,
};
use iceoryx2_bb_container::vector::Vector as _;
use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

use crate::FusionError;
use crate::localize::{AttitudeHistory, CameraReading, LocalizeError, localize};

/// Where the vehicle's attitude comes from.
#[derive(Debug, Clone)]
pub enum Attitude {
    /// The AHRS samples (`vehicle/attitude`), interpolated at the frame's stamp.
    Ahrs(AttitudeHistory),
    /// A fixed `world_from_vehicle` rotation.
    Constant(UnitQuaternion<f64>),
}

impl Attitude {
    /// Parses `ahrs` or `constant:W,X,Y,Z` (a `world_from_vehicle` quaternion, normalised).
    ///
    /// # Errors
    /// What is wrong with `spec`, naming it.
    pub fn parse(spec: &str) -> Result<Self, String> {
        if spec == "ahrs" {
            return Ok(Self::Ahrs(AttitudeHistory::new(256)));
        }
        let Some(rest) = spec.strip_prefix("constant:") else {
            return Err(format!("{spec:?}: expected ahrs or constant:W,X,Y,Z"));
        };
        let v: Vec<f64> = rest
            .split(',')
            .map(|x| x.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| format!("{spec:?}: not four numbers"))?;
        let [w, x, y, z] = v.as_slice() else {
            return Err(format!("{spec:?}: expected four numbers W,X,Y,Z"));
        };
        let q = Quaternion::new(*w, *x, *y, *z);
        if !(q.coords.iter().all(|c| c.is_finite()) && q.norm() > 1e-9) {
            return Err(format!("{spec:?}: not a rotation quaternion"));
        }
        Ok(Self::Constant(UnitQuaternion::from_quaternion(q)))
    }

    /// What it is, for the log: `ahrs`, or `constant W,X,Y,Z`.
    #[must_use]
    pub fn describe(&self) -> String {
        match self {
            Self::Ahrs(_) => "ahrs".to_owned(),
            Self::Constant(q) => {
                let q = q.quaternion();
                format!("constant {},{},{},{}", q.w, q.i, q.j, q.k)
            }
        }
    }

    /// Whether the attitude at `stamp_ns` is final: a constant one always is; the AHRS's once
    /// a sample stamped at or after it has come (until then the lookup holds the newest sample,
    /// and a later lookup of the same stamp would interpolate to another value).
    #[must_use]
    pub fn settled(&self, stamp_ns: u64) -> bool {
        match self {
            Self::Constant(_) => true,
            Self::Ahrs(h) => h.newest_ns().is_some_and(|t| t >= stamp_ns),
        }
    }

    /// Records an AHRS sample (ignored by a constant attitude).
    ///
    /// A sample no AHRS sends is refused (`false`): a quaternion that is not finite or far from
    /// unit length (normalizing it would invent an attitude), or a stamp more than a second
    /// ahead of now (it would hold back every real sample after it).
    #[must_use = "a refused sample is counted by the caller"]
    pub fn push(&mut self, stamp_ns: u64, world_from_vehicle: [f64; 4]) -> bool {
        let [w, x, y, z] = world_from_vehicle;
        let q = Quaternion::new(w, x, y, z);
        let norm = q.norm();
        let ahead =
            stamp_ns > breadcrumb_interfaces::monotonic_now_ns().saturating_add(1_000_000_000);
        if !(norm.is_finite() && (0.9..=1.1).contains(&norm)) || ahead {
            return false;
        }
        if let Self::Ahrs(h) = self {
            h.push(stamp_ns, UnitQuaternion::from_quaternion(q));
        }
        true
    }
}

/// The pose of one frame: every usable observation whose covariance entry matches it (same id,
/// in order) and whose marker is a landmark of `map`, fused in the world frame. The position is
/// the vehicle's origin: each reading is carried from the camera into the body frame through
/// `mount` (its offset turned by the attitude at the frame's stamp), so the camera's offset
/// never reaches a consumer of the pose. An id seen twice
/// in one frame (a duplicate tag or a false decode) is not trusted at all. A frame with no
/// attitude within `max_gap_ns` of its stamp, no usable marker or a degenerate fusion gets the
/// status that says so and no position.
#[must_use]
pub fn estimate(
    obs: &MarkerObservations,
    cov: &ObservationCovariances,
    map: Option<&MarkerMap>,
    attitude: &Attitude,
    mount: &CameraMount,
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
        out.status = FusionStatus::NoAttitude.into();
        return out;
    };
    let world_from_vehicle = world_from_vehicle.to_rotation_matrix();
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
            let (p, sigma) = mount.to_vehicle(
                &Vector3::from(o.position_camera_m),
                &Matrix3::from_fn(|r, k| c[r][k]),
            );
            // Readings in the body frame: `localize` then fuses them with `world_from_vehicle`
            // and locates the vehicle's origin.
            CameraReading {
                id: e.id,
                p_camera_m: p,
                sigma_camera_m2: sigma,
            }
        })
        .collect();
    let landmark = |id: u32| {
        map.and_then(|m| m.landmark(id))
            .map(|e| Vector3::from(e.pose.position_m()))
    };
    match localize(&readings, landmark, &world_from_vehicle, alpha) {
        Ok(l) => {
            out.status = FusionStatus::Ok.into();
            out.position_world_m = l.position_m.into();
            out.covariance_world_m2 = l.covariance_m2.transpose().into();
            out.certainty = l.certainty;
            for id in l.marker_ids {
                let _ = out.marker_ids.push(id);
            }
        }
        Err(LocalizeError::NoUsableMarkers) => out.status = FusionStatus::NoUsableMarkers.into(),
        Err(LocalizeError::Fusion(FusionError::NonFinite { .. })) => {
            out.status = FusionStatus::NonFinite.into();
        }
        Err(_) => out.status = FusionStatus::NotPositiveDefinite.into(),
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use breadcrumb_camera_model::CameraMount;
    use breadcrumb_interfaces::{MarkerObservation, PredictedCovariance};

    #[test]
    fn attitudes_parse_or_are_named() {
        assert!(matches!(Attitude::parse("ahrs"), Ok(Attitude::Ahrs(_))));
        let Ok(Attitude::Constant(q)) = Attitude::parse("constant:2,0,0,0") else {
            panic!("a constant attitude")
        };
        assert!((q.w - 1.0).abs() < 1e-12);
        for bad in [
            "constant:1,0,0",
            "constant:0,0,0,0",
            "constant:a,b,c,d",
            "imu",
            "constant:NaN,0,0,0",
        ] {
            let e = Attitude::parse(bad).unwrap_err();
            assert!(e.contains(bad), "{e}");
        }
    }

    fn frame(ids: &[u32]) -> (MarkerObservations, ObservationCovariances) {
        let mut obs = MarkerObservations {
            frame_seq: 7,
            source_stamp_ns: 1_000,
            ..MarkerObservations::default()
        };
        let mut cov = ObservationCovariances {
            frame_seq: 7,
            ..ObservationCovariances::default()
        };
        for &id in ids {
            let _ = obs.observations.push(MarkerObservation {
                id,
                position_camera_m: [0.1 * f64::from(id), 0.0, 1.0],
                ..MarkerObservation::default()
            });
            let _ = cov.entries.push(PredictedCovariance {
                id,
                usability: Usability::Usable.into(),
                covariance_camera_m2: [[1e-6, 0.0, 0.0], [0.0, 1e-6, 0.0], [0.0, 0.0, 4e-6]],
                ..PredictedCovariance::default()
            });
        }
        (obs, cov)
    }

    #[test]
    fn statuses_name_what_is_missing() {
        let (obs, cov) = frame(&[1, 2]);
        // An AHRS with no sample near the frame: no attitude.
        let ahrs = Attitude::parse("ahrs").unwrap();
        assert_eq!(
            estimate(&obs, &cov, None, &ahrs, &CameraMount::downward(), 1, 0.02).status,
            FusionStatus::NoAttitude
        );
        // Level, but no map: no usable marker.
        let level = Attitude::parse("constant:1,0,0,0").unwrap();
        let e = estimate(&obs, &cov, None, &level, &CameraMount::downward(), 1, 0.02);
        assert_eq!(e.status, FusionStatus::NoUsableMarkers);
        assert_eq!((e.frame_seq, e.source_stamp_ns), (7, 1_000));
        // A duplicated id is not trusted, even with a map.
        let (obs, cov) = frame(&[3, 3]);
        assert_eq!(
            estimate(&obs, &cov, None, &level, &CameraMount::downward(), 1, 0.02).status,
            FusionStatus::NoUsableMarkers
        );
    }

    /// A camera 25 cm ahead of and 10 cm below the vehicle's origin, tilted 20° forward, on a
    /// vehicle rolled, pitched and turned: the readings the camera would make of three
    /// markers give back the vehicle's origin, not the camera's position, and the covariance
    /// turns with the mount.
    #[test]
    fn the_pose_is_the_vehicle_origin_whatever_the_mount() {
        use breadcrumb_interfaces::{MarkerMapEntry, MarkerPose};
        let mount = CameraMount::parse("0.25,0.05,-0.1,180,-20,0").unwrap();
        let world_from_vehicle = UnitQuaternion::from_euler_angles(0.05, -0.08, 1.2);
        let vehicle = Vector3::new(0.7, -0.3, 1.1);
        let camera = mount.camera_position(&vehicle, &world_from_vehicle);
        let world_from_camera = mount.world_from_camera(&world_from_vehicle);
        let markers = [
            Vector3::new(0.9, -0.2, 0.0),
            Vector3::new(0.5, -0.6, 0.0),
            Vector3::new(1.2, 0.1, 0.0),
        ];
        let mut map = MarkerMap::default();
        let (mut obs, mut cov) = frame(&[]);
        let sigma_camera = Matrix3::new(1e-6, 0.0, 0.0, 0.0, 2e-6, 0.0, 0.0, 0.0, 9e-6);
        for (id, m) in (0_u32..).zip(&markers) {
            let _ = map.markers.push(MarkerMapEntry {
                id,
                in_gripper: false.into(),
                pose: MarkerPose {
                    x_m: m.x,
                    y_m: m.y,
                    z_m: m.z,
                    yaw_rad: 0.0,
                },
            });
            let seen = world_from_camera.inverse() * (m - camera);
            let _ = obs.observations.push(MarkerObservation {
                id,
                position_camera_m: seen.into(),
                ..MarkerObservation::default()
            });
            let _ = cov.entries.push(PredictedCovariance {
                id,
                usability: Usability::Usable.into(),
                covariance_camera_m2: sigma_camera.transpose().into(),
                ..PredictedCovariance::default()
            });
        }
        let q = world_from_vehicle.quaternion();
        let attitude =
            Attitude::parse(&format!("constant:{},{},{},{}", q.w, q.i, q.j, q.k)).unwrap();
        let e = estimate(&obs, &cov, Some(&map), &attitude, &mount, 100, 0.02);
        assert_eq!(e.status, FusionStatus::Ok);
        let got = Vector3::from(e.position_world_m);
        assert!(
            (got - vehicle).norm() < 1e-9,
            "{got} vs the vehicle's {vehicle}"
        );
        assert!((got - camera).norm() > 0.2, "not the camera's position");
        // Each reading's covariance in the world is the camera's turned by world_from_camera;
        // three equal ones fuse to a third of it.
        let r = world_from_camera.matrix();
        let want = r * sigma_camera * r.transpose() / 3.0;
        let c = Matrix3::from_fn(|i, k| e.covariance_world_m2[i][k]);
        assert!(
            (c - want).norm() < 1e-12 * want.norm().max(1.0),
            "{c} vs {want}"
        );
        // The downward mount at the origin locates the camera itself: another answer.
        let e = estimate(
            &obs,
            &cov,
            Some(&map),
            &attitude,
            &CameraMount::downward(),
            100,
            0.02,
        );
        assert!((Vector3::from(e.position_world_m) - vehicle).norm() > 0.1);
    }
}
