//! The fusion service's work, without its transport: one frame's usable marker readings, the
//! marker map and the attitude at the frame's stamp become a world-frame position of the
//! vehicle with its covariance and certainty `C*`.

use std::collections::VecDeque;

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

use crate::{FusionError, fuse, reading_from_marker};

/// One usable marker reading of a frame: the marker's position in the camera frame and its
/// predicted covariance there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraReading {
    /// Marker id.
    pub id: u32,
    /// Marker centre in the camera frame, metres (the paper's `p`).
    pub p_camera_m: Vector3<f64>,
    /// Its predicted covariance in the camera frame, m² (Algorithm 3).
    pub sigma_camera_m2: Matrix3<f64>,
}

/// A fused position of the camera (the vehicle's origin).
#[derive(Debug, Clone, PartialEq)]
pub struct Localized {
    /// World position, metres.
    pub position_m: Vector3<f64>,
    /// Its covariance, world frame, m².
    pub covariance_m2: Matrix3<f64>,
    /// `C*` of the fused covariance (Eq. 1 with α).
    pub certainty: f64,
    /// The markers used, in the readings' order.
    pub marker_ids: Vec<u32>,
}

/// Why no position came out of a frame.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LocalizeError {
    /// No reading of a marker the map knows as a landmark (not in the gripper).
    #[error("no usable marker of the map in view")]
    NoUsableMarkers,
    /// The fusion failed numerically.
    #[error(transparent)]
    Fusion(#[from] FusionError),
    /// The certainty could not be computed.
    #[error("the fused covariance has no certainty: {0}")]
    Certainty(String),
}

/// Fuses `readings` of markers whose world positions `landmark(id)` gives (`None`: unknown to
/// the map or in the gripper, ignored), with `world_from_camera` the camera's attitude.
///
/// # Errors
/// [`LocalizeError`].
pub fn localize(
    readings: &[CameraReading],
    landmark: impl Fn(u32) -> Option<Vector3<f64>>,
    world_from_camera: &Rotation3<f64>,
    alpha_m: f64,
) -> Result<Localized, LocalizeError> {
    let mut used = Vec::with_capacity(readings.len());
    let mut world = Vec::with_capacity(readings.len());
    for r in readings {
        if let Some(m) = landmark(r.id) {
            world.push(reading_from_marker(
                &m,
                &r.p_camera_m,
                &r.sigma_camera_m2,
                world_from_camera,
            ));
            used.push(r.id);
        }
    }
    if world.is_empty() {
        return Err(LocalizeError::NoUsableMarkers);
    }
    let fused = fuse(&world)?;
    let certainty = breadcrumb_noise::certainty_of(&fused.covariance_m2, alpha_m)
        .map_err(|e| LocalizeError::Certainty(e.to_string()))?;
    Ok(Localized {
        position_m: fused.position_m,
        covariance_m2: fused.covariance_m2,
        certainty,
        marker_ids: used,
    })
}

/// Recent attitude samples, to look the attitude up at a frame's stamp.
#[derive(Debug, Clone, Default)]
pub struct AttitudeHistory {
    samples: VecDeque<(u64, UnitQuaternion<f64>)>,
    capacity: usize,
}

impl AttitudeHistory {
    /// A history of at most `capacity` samples.
    #[must_use]
    pub fn new(capacity: usize) -> Self {
        Self {
            samples: VecDeque::with_capacity(capacity),
            capacity: capacity.max(2),
        }
    }

    /// Adds a sample (stamps in increasing order; an older one is dropped).
    pub fn push(&mut self, stamp_ns: u64, world_from_vehicle: UnitQuaternion<f64>) {
        if self.samples.back().is_some_and(|(t, _)| *t >= stamp_ns) {
            return;
        }
        if self.samples.len() == self.capacity {
            self.samples.pop_front();
        }
        self.samples.push_back((stamp_ns, world_from_vehicle));
    }

    /// The newest sample's stamp, if there is one.
    #[must_use]
    pub fn newest_ns(&self) -> Option<u64> {
        self.samples.back().map(|(t, _)| *t)
    }

    /// The attitude at `stamp_ns`: interpolated (slerp) between the samples around it, or the
    /// nearest sample if it is within `max_gap_ns` of the stamp; `None` otherwise (stale).
    #[must_use]
    pub fn at(&self, stamp_ns: u64, max_gap_ns: u64) -> Option<UnitQuaternion<f64>> {
        let after = self.samples.iter().position(|(t, _)| *t >= stamp_ns);
        match after {
            Some(0) => {
                let (t, q) = self.samples[0];
                (t - stamp_ns <= max_gap_ns).then_some(q)
            }
            Some(i) if self.samples[i].0 == stamp_ns => Some(self.samples[i].1),
            Some(i) => {
                let (t0, q0) = self.samples[i - 1];
                let (t1, q1) = self.samples[i];
                if t1 - t0 > max_gap_ns {
                    return None;
                }
                let f = (stamp_ns - t0) as f64 / (t1 - t0).max(1) as f64;
                Some(q0.slerp(&q1, f))
            }
            None => {
                let (t, q) = *self.samples.back()?;
                (stamp_ns - t <= max_gap_ns).then_some(q)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::downward_camera;

    #[test]
    fn two_markers_locate_the_camera_and_unknown_ones_are_ignored() {
        let r = downward_camera(0.3);
        let camera = Vector3::new(1.0, 2.0, 1.0);
        let markers = [
            (0, Vector3::new(0.8, 2.1, 0.0)),
            (1, Vector3::new(1.3, 1.7, 0.0)),
        ];
        let sigma = Matrix3::from_diagonal(&Vector3::new(4e-6, 1e-6, 1e-6));
        let mut readings: Vec<CameraReading> = markers
            .iter()
            .map(|(id, m)| CameraReading {
                id: *id,
                p_camera_m: r.inverse() * (m - camera),
                sigma_camera_m2: sigma,
            })
            .collect();
        readings.push(CameraReading {
            id: 9,
            p_camera_m: Vector3::new(0.0, 0.0, 1.0),
            sigma_camera_m2: sigma,
        });
        let landmark = |id: u32| markers.iter().find(|(i, _)| *i == id).map(|(_, m)| *m);
        let got = localize(&readings, landmark, &r, 0.02).expect("fuses");
        assert!((got.position_m - camera).norm() < 1e-12);
        assert_eq!(got.marker_ids, vec![0, 1]);
        assert!(got.certainty > 0.99);
        assert_eq!(
            localize(&readings[2..], landmark, &r, 0.02),
            Err(LocalizeError::NoUsableMarkers)
        );
    }

    #[test]
    fn attitude_is_interpolated_at_the_stamp_and_refused_when_stale() {
        let mut h = AttitudeHistory::new(4);
        let q = |yaw: f64| UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw);
        h.push(100, q(0.0));
        h.push(200, q(0.2));
        let mid = h.at(150, 1000).expect("between");
        assert!((mid.angle_to(&q(0.1))).abs() < 1e-12);
        assert!(
            h.at(1300, 1000).is_none(),
            "a second after the last sample is stale"
        );
        assert!(h.at(250, 1000).is_some());
        h.push(150, q(5.0)); // out of order: dropped
        assert!((h.at(200, 0).expect("exact").angle_to(&q(0.2))).abs() < 1e-12);
    }
}
