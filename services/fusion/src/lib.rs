//! Fusion of marker readings into one position with its covariance (Sec. III of the paper,
//! after Smith and Cheeseman 1986), and the prediction of what a vantage point would fuse.
//!
//! - [`fuse`]: information form, `Σ⁻¹ = Σᵢ Σᵢ⁻¹`, `x = Σ (Σᵢ Σᵢ⁻¹ xᵢ)`.
//! - [`fuse_sequential`]: Algorithm 1 with the erratum fixed (start from reading 1, fuse from
//!   reading 2 on, so the first reading is not counted twice); equal to [`fuse`], kept as the
//!   reference the tests compare against.
//! - [`rotate_to_world`], [`reading_from_marker`]: a camera-frame reading of a marker whose world
//!   pose is known becomes a world-frame reading of the camera, `c = m − R p`, `Σ_c = R Σ_p Rᵀ`.
//! - [`predict_view`]: every marker a downward camera at a world position would see, its
//!   predicted world covariance and certainty, and the fused result.
//!
//! Numerical failures are values ([`FusionError`]), never panics.

pub mod localize;
pub mod service;

use breadcrumb_camera_model::Camera;
use breadcrumb_noise::{NoiseError, NoiseModel, NoisePredictor, certainty, lambda_max};
use nalgebra::{Matrix3, Rotation3, Vector3};

/// One position reading with its covariance, both in one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reading {
    /// Position, metres.
    pub position_m: Vector3<f64>,
    /// Covariance, m².
    pub covariance_m2: Matrix3<f64>,
}

/// The result of a fusion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fused {
    /// Fused position, metres.
    pub position_m: Vector3<f64>,
    /// Fused covariance, m².
    pub covariance_m2: Matrix3<f64>,
}

/// Why a fusion could not be done. `index` is the offending reading's position in the input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FusionError {
    /// Nothing to fuse.
    #[error("no readings to fuse")]
    Empty,
    /// A reading has a NaN or infinite entry.
    #[error("reading {index} is not finite")]
    NonFinite {
        /// Offending reading.
        index: usize,
    },
    /// A covariance is not symmetric positive definite.
    #[error("covariance of reading {index} is not symmetric positive definite")]
    NotPositiveDefinite {
        /// Offending reading.
        index: usize,
    },
    /// The fused information matrix could not be inverted (readings of absurd scale).
    #[error("the fused information matrix is singular")]
    Singular,
}

/// Relative tolerance for symmetry of an input covariance.
const SYMMETRY_TOLERANCE: f64 = 1e-9;

fn validate(index: usize, r: &Reading) -> Result<(), FusionError> {
    let finite =
        r.position_m.iter().all(|v| v.is_finite()) && r.covariance_m2.iter().all(|v| v.is_finite());
    if !finite {
        return Err(FusionError::NonFinite { index });
    }
    let s = &r.covariance_m2;
    let scale = s.amax();
    if scale <= 0.0 || (s - s.transpose()).amax() > SYMMETRY_TOLERANCE * scale {
        return Err(FusionError::NotPositiveDefinite { index });
    }
    Ok(())
}

fn inverse_spd(s: &Matrix3<f64>, index: usize) -> Result<Matrix3<f64>, FusionError> {
    // Symmetrize away rounding before factoring, so the inverse is exactly symmetric too.
    let s = (s + s.transpose()) * 0.5;
    let inv = s
        .cholesky()
        .ok_or(FusionError::NotPositiveDefinite { index })?
        .inverse();
    Ok((inv + inv.transpose()) * 0.5)
}

/// Fuses readings in information form: `Σ⁻¹ = Σᵢ Σᵢ⁻¹`, `x = Σ (Σᵢ Σᵢ⁻¹ xᵢ)`.
///
/// # Errors
/// [`FusionError`] naming the first offending reading.
pub fn fuse(readings: &[Reading]) -> Result<Fused, FusionError> {
    fuse_all(readings.iter().copied())
}

fn fuse_all(readings: impl Iterator<Item = Reading>) -> Result<Fused, FusionError> {
    let mut information = Matrix3::zeros();
    let mut weighted = Vector3::zeros();
    let mut count = 0;
    for (index, r) in readings.enumerate() {
        validate(index, &r)?;
        let inv = inverse_spd(&r.covariance_m2, index)?;
        information += inv;
        weighted += inv * r.position_m;
        count += 1;
    }
    if count == 0 {
        return Err(FusionError::Empty);
    }
    let covariance_m2 = information
        .cholesky()
        .ok_or(FusionError::Singular)?
        .inverse();
    let covariance_m2 = (covariance_m2 + covariance_m2.transpose()) * 0.5;
    if !covariance_m2.iter().all(|v| v.is_finite()) {
        return Err(FusionError::Singular);
    }
    Ok(Fused {
        position_m: covariance_m2 * weighted,
        covariance_m2,
    })
}

/// Fuses covariances only (the planner's and checker's use: what certainty would these markers
/// give), without allocating.
///
/// # Errors
/// As [`fuse`].
pub fn fuse_covariances(covariances: &[Matrix3<f64>]) -> Result<Matrix3<f64>, FusionError> {
    fuse_all(covariances.iter().map(|c| Reading {
        position_m: Vector3::zeros(),
        covariance_m2: *c,
    }))
    .map(|f| f.covariance_m2)
}

/// Algorithm 1 of the paper, erratum fixed: `Σ ← Σ₁, x ← x₁`, then for `i = 2..n`:
/// `K = Σ (Σ + Σᵢ)⁻¹`, `x ← x + K (xᵢ − x)`, `Σ ← Σ − K Σ`.
///
/// # Errors
/// As [`fuse`].
pub fn fuse_sequential(readings: &[Reading]) -> Result<Fused, FusionError> {
    let (first, rest) = readings.split_first().ok_or(FusionError::Empty)?;
    validate(0, first)?;
    inverse_spd(&first.covariance_m2, 0)?;
    let mut x = first.position_m;
    let mut s = first.covariance_m2;
    for (i, r) in rest.iter().enumerate() {
        let index = i + 1;
        validate(index, r)?;
        inverse_spd(&r.covariance_m2, index)?;
        let gain = s * inverse_spd(&(s + r.covariance_m2), index)?;
        x += gain * (r.position_m - x);
        s -= gain * s;
        s = (s + s.transpose()) * 0.5;
    }
    Ok(Fused {
        position_m: x,
        covariance_m2: s,
    })
}

/// `R Σ Rᵀ`: a camera-frame covariance in the world frame, `R = world_from_camera`.
#[must_use]
pub fn rotate_to_world(
    world_from_camera: &Rotation3<f64>,
    sigma_camera: &Matrix3<f64>,
) -> Matrix3<f64> {
    let r = world_from_camera.matrix();
    let s = r * sigma_camera * r.transpose();
    (s + s.transpose()) * 0.5
}

/// The world-frame reading of the camera's position from one marker: the marker's map position
/// `marker_world_m`, its measured position `p_camera_m` in the camera frame with covariance
/// `sigma_camera_m2`, and the attitude `world_from_camera`. The map position is taken as exact
/// (markers sit on an error-correcting foundation), so `c = m − R p` and `Σ_c = R Σ_p Rᵀ`.
#[must_use]
pub fn reading_from_marker(
    marker_world_m: &Vector3<f64>,
    p_camera_m: &Vector3<f64>,
    sigma_camera_m2: &Matrix3<f64>,
    world_from_camera: &Rotation3<f64>,
) -> Reading {
    Reading {
        position_m: marker_world_m - world_from_camera * p_camera_m,
        covariance_m2: rotate_to_world(world_from_camera, sigma_camera_m2),
    }
}

/// `world_from_camera` of a camera looking straight down with heading `yaw_rad` about world z
/// (world z up; camera z along the optical axis, so camera z = −world z, and camera x along the
/// heading).
#[must_use]
pub fn downward_camera(yaw_rad: f64) -> Rotation3<f64> {
    let (s, c) = yaw_rad.sin_cos();
    Rotation3::from_matrix_unchecked(Matrix3::new(c, s, 0.0, s, -c, 0.0, 0.0, 0.0, -1.0))
}

/// Corner offsets of a square marker, in units of half its side.
const CORNERS: [(f64, f64); 4] = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)];

/// True when every point (camera frame) projects inside the image.
fn in_image(camera: &Camera, points: &[Vector3<f64>]) -> bool {
    points
        .iter()
        .all(|p| camera.project(p).is_some_and(|px| camera.contains(px)))
}

/// True when a square marker of side `side_m` centred at `p_camera_m`, lying parallel to the
/// image plane (a flat marker under a downward camera), is wholly in the image.
#[must_use]
pub fn flat_marker_in_image(camera: &Camera, p_camera_m: &Vector3<f64>, side_m: f64) -> bool {
    let half = 0.5 * side_m;
    let corners = CORNERS.map(|(a, b)| p_camera_m + Vector3::new(a * half, b * half, 0.0));
    in_image(camera, &corners)
}

/// A marker at a known world pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlacedMarker {
    /// Marker id.
    pub id: u32,
    /// Centre of the marker's face, world frame, metres.
    pub position_world_m: Vector3<f64>,
    /// Heading about world z, radians.
    pub yaw_rad: f64,
}

/// Why a marker does not count from a vantage point.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Unusable {
    /// A corner falls outside the image or behind the lens.
    #[error("not fully in the image")]
    OutOfImage,
    /// The noise model refused the position.
    #[error("{0}")]
    Noise(NoiseError),
}

/// A visible marker's predicted contribution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PredictedReading {
    /// `Σ(p)` rotated into the world frame, m².
    pub covariance_world_m2: Matrix3<f64>,
    /// Largest eigenvalue, m².
    pub lambda_max_m2: f64,
    /// `C*` of this marker alone.
    pub certainty: f64,
}

/// One marker as seen from the vantage point.
#[derive(Debug, Clone, PartialEq)]
pub struct MarkerView {
    /// Marker id.
    pub id: u32,
    /// The marker's centre in the camera frame, metres.
    pub relative_position_m: Vector3<f64>,
    /// Its prediction, or why it does not count.
    pub prediction: Result<PredictedReading, Unusable>,
}

/// What a vantage point would fuse.
#[derive(Debug, Clone, PartialEq)]
pub struct View {
    /// Every marker, in input order.
    pub markers: Vec<MarkerView>,
    /// The fused world covariance and its certainty, if any marker counts.
    pub fused: Option<(Matrix3<f64>, f64)>,
}

/// Predicts what a camera at `camera_world_m` with attitude `world_from_camera` would fuse from
/// `markers` (square, side `marker_side_m`, lying flat): a marker counts when its four corners
/// project inside the image and the noise model covers its relative position. Occlusion is the
/// caller's business (the plan checker removes occluded markers first).
///
/// # Errors
/// [`FusionError`] only if the fusion of the predicted covariances fails (a broken noise model).
pub fn predict_view<P: NoisePredictor>(
    model: &NoiseModel<P>,
    camera: &Camera,
    camera_world_m: &Vector3<f64>,
    world_from_camera: &Rotation3<f64>,
    markers: &[PlacedMarker],
    marker_side_m: f64,
    alpha_m: f64,
) -> Result<View, FusionError> {
    let camera_from_world = world_from_camera.inverse();
    let half = 0.5 * marker_side_m;
    let views: Vec<MarkerView> = markers
        .iter()
        .map(|m| {
            let p = camera_from_world * (m.position_world_m - camera_world_m);
            let heading = Rotation3::from_axis_angle(&Vector3::z_axis(), m.yaw_rad);
            let corners = CORNERS.map(|(a, b)| {
                let corner = m.position_world_m + heading * Vector3::new(a * half, b * half, 0.0);
                camera_from_world * (corner - camera_world_m)
            });
            let in_image = in_image(camera, &corners);
            let prediction = if p.z <= 0.0 {
                Err(Unusable::Noise(NoiseError::BehindCamera([p.x, p.y, p.z])))
            } else if in_image {
                model
                    .covariance(&p)
                    .map(|pred| PredictedReading {
                        covariance_world_m2: rotate_to_world(
                            world_from_camera,
                            &pred.covariance_m2,
                        ),
                        lambda_max_m2: pred.lambda_max_m2,
                        certainty: certainty(pred.lambda_max_m2, alpha_m),
                    })
                    .map_err(Unusable::Noise)
            } else {
                Err(Unusable::OutOfImage)
            };
            MarkerView {
                id: m.id,
                relative_position_m: p,
                prediction,
            }
        })
        .collect();
    let usable: Vec<Matrix3<f64>> = views
        .iter()
        .filter_map(|v| v.prediction.as_ref().ok().map(|p| p.covariance_world_m2))
        .collect();
    let fused = if usable.is_empty() {
        None
    } else {
        let sigma = fuse_covariances(&usable)?;
        let lambda = lambda_max(&sigma).map_err(|_| FusionError::Singular)?;
        Some((sigma, certainty(lambda, alpha_m)))
    };
    Ok(View {
        markers: views,
        fused,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_spd(rng: &mut ChaCha8Rng) -> Matrix3<f64> {
        let a = Matrix3::from_fn(|_, _| rng.random_range(-1.0..1.0));
        a * a.transpose() * 1e-4 + Matrix3::identity() * 1e-6
    }

    fn random_reading(rng: &mut ChaCha8Rng) -> Reading {
        Reading {
            position_m: Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0)),
            covariance_m2: random_spd(rng),
        }
    }

    fn close(a: &Matrix3<f64>, b: &Matrix3<f64>) -> bool {
        (a - b).amax() <= 1e-9 * a.amax()
    }

    #[test]
    fn information_form_equals_sequential_kalman_form() {
        let mut rng = ChaCha8Rng::seed_from_u64(42);
        for n in 2..=6 {
            for _ in 0..50 {
                let readings: Vec<Reading> = (0..n).map(|_| random_reading(&mut rng)).collect();
                let a = fuse(&readings).unwrap();
                let b = fuse_sequential(&readings).unwrap();
                assert!(close(&a.covariance_m2, &b.covariance_m2), "n = {n}");
                assert!((a.position_m - b.position_m).amax() < 1e-9, "n = {n}");
            }
        }
    }

    #[test]
    fn fusing_a_reading_with_its_twin_halves_the_covariance() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let r = random_reading(&mut rng);
        let f = fuse(&[r, r]).unwrap();
        assert!(close(&f.covariance_m2, &(r.covariance_m2 * 0.5)));
        assert!((f.position_m - r.position_m).amax() < 1e-12);
        // The paper's Algorithm 1 as printed fuses the first reading with itself too: one
        // reading would come out halved. Fixed, a single reading is returned unchanged.
        let single = fuse_sequential(&[r]).unwrap();
        assert_eq!(single.covariance_m2, r.covariance_m2);
    }

    #[test]
    fn one_dimensional_erratum_fused_variance() {
        // Two readings of variance r1², r2² on one axis fuse to r1² r2² / (r1² + r2²).
        let (r1, r2) = (0.3_f64, 0.2_f64);
        let reading = |v: f64| Reading {
            position_m: Vector3::zeros(),
            covariance_m2: Matrix3::from_diagonal(&Vector3::new(v, 1.0, 1.0)),
        };
        let f = fuse(&[reading(r1 * r1), reading(r2 * r2)]).unwrap();
        let expected = r1 * r1 * r2 * r2 / (r1 * r1 + r2 * r2);
        assert!((f.covariance_m2[(0, 0)] - expected).abs() < 1e-15);
    }

    #[test]
    fn bad_inputs_are_status_values() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let good = random_reading(&mut rng);
        assert_eq!(fuse(&[]), Err(FusionError::Empty));
        assert_eq!(fuse_sequential(&[]), Err(FusionError::Empty));

        let mut nan = good;
        nan.covariance_m2[(1, 1)] = f64::NAN;
        assert_eq!(fuse(&[good, nan]), Err(FusionError::NonFinite { index: 1 }));
        let mut inf = good;
        inf.position_m.x = f64::INFINITY;
        assert_eq!(
            fuse_sequential(&[inf]),
            Err(FusionError::NonFinite { index: 0 })
        );

        let mut indefinite = good;
        indefinite.covariance_m2 = Matrix3::from_diagonal(&Vector3::new(1e-4, -1e-4, 1e-4));
        assert_eq!(
            fuse(&[good, indefinite]),
            Err(FusionError::NotPositiveDefinite { index: 1 })
        );
        assert_eq!(
            fuse_sequential(&[good, indefinite]),
            Err(FusionError::NotPositiveDefinite { index: 1 })
        );

        let mut asymmetric = good;
        asymmetric.covariance_m2[(0, 2)] += 1e-5;
        assert_eq!(
            fuse(&[asymmetric]),
            Err(FusionError::NotPositiveDefinite { index: 0 })
        );
        let zero = Reading {
            position_m: Vector3::zeros(),
            covariance_m2: Matrix3::zeros(),
        };
        assert_eq!(
            fuse(&[zero]),
            Err(FusionError::NotPositiveDefinite { index: 0 })
        );
    }

    #[test]
    fn camera_frame_covariance_rotated_by_a_known_attitude() {
        // Variance 4e-4 along camera z (the depth), 1e-6 across. A downward camera sees depth
        // along world −z: the world covariance has 4e-4 at (z, z).
        let sigma_camera = Matrix3::from_diagonal(&Vector3::new(1e-6, 1e-6, 4e-4));
        let down = downward_camera(0.3);
        let world = rotate_to_world(&down, &sigma_camera);
        assert!((world[(2, 2)] - 4e-4).abs() < 1e-18);
        assert!((world[(0, 0)] - 1e-6).abs() < 1e-18);

        // A camera yawed by 90° and pitched so its optical axis points along world +x: the large
        // variance lands on world (x, x).
        let forward = Rotation3::from_matrix_unchecked(Matrix3::new(
            0.0, 0.0, 1.0, //
            -1.0, 0.0, 0.0, //
            0.0, -1.0, 0.0,
        ));
        let world = rotate_to_world(&forward, &sigma_camera);
        let expected = Matrix3::from_diagonal(&Vector3::new(4e-4, 1e-6, 1e-6));
        assert!(close(&world, &expected), "{world}");

        // A 45° rotation about camera x mixes y and z equally.
        let tilt = Rotation3::from_axis_angle(&Vector3::x_axis(), core::f64::consts::FRAC_PI_4);
        let world = rotate_to_world(&tilt, &sigma_camera);
        let mid = 0.5 * (1e-6 + 4e-4);
        assert!((world[(1, 1)] - mid).abs() < 1e-15 && (world[(2, 2)] - mid).abs() < 1e-15);
        assert!((world[(1, 2)] + 0.5 * (4e-4 - 1e-6)).abs() < 1e-15);
    }

    #[test]
    fn downward_camera_is_a_proper_rotation_looking_down() {
        for yaw in [0.0, 0.7, -2.0] {
            let r = downward_camera(yaw);
            assert!((r.matrix().determinant() - 1.0).abs() < 1e-12);
            assert!((r.matrix() * r.matrix().transpose() - Matrix3::identity()).amax() < 1e-12);
            let axis = r * Vector3::z();
            assert!((axis - Vector3::new(0.0, 0.0, -1.0)).amax() < 1e-12);
        }
    }

    #[test]
    fn downward_camera_x_follows_the_heading() {
        let r = downward_camera(core::f64::consts::FRAC_PI_2);
        assert!(
            (r * Vector3::x() - Vector3::y()).amax() < 1e-12,
            "yaw 90°: camera x = world +y"
        );
    }

    #[test]
    fn predicted_view_is_in_the_world_frame() {
        use breadcrumb_noise::{DEFAULT_ALPHA_M, DEFAULT_MARKER_SIDE_M};
        let camera = Camera::default_camera();
        let model =
            NoiseModel::first_principles(camera.focal_px(), DEFAULT_MARKER_SIDE_M, 0.15).unwrap();
        let at = Vector3::new(0.3, -0.2, 1.0);
        let attitude = downward_camera(0.6);
        let markers = [
            PlacedMarker {
                id: 4,
                position_world_m: Vector3::new(0.0, 0.0, 0.0),
                yaw_rad: 0.2,
            },
            PlacedMarker {
                id: 7,
                position_world_m: Vector3::new(0.8, 0.1, 0.0),
                yaw_rad: 0.0,
            },
            PlacedMarker {
                id: 9,
                position_world_m: Vector3::new(0.0, 0.0, 2.0),
                yaw_rad: 0.0,
            },
        ];
        let view = predict_view(
            &model,
            &camera,
            &at,
            &attitude,
            &markers,
            DEFAULT_MARKER_SIDE_M,
            DEFAULT_ALPHA_M,
        )
        .unwrap();
        let mut world = Vec::new();
        for (v, m) in view.markers.iter().zip(&markers).take(2) {
            let p = attitude.inverse() * (m.position_world_m - at);
            assert!((v.relative_position_m - p).amax() < 1e-12);
            let pred = v.prediction.as_ref().unwrap();
            let expected = rotate_to_world(&attitude, &model.covariance(&p).unwrap().covariance_m2);
            assert!(close(&pred.covariance_world_m2, &expected));
            // Off the optical axis the world covariance is not the camera-frame one.
            assert!(!close(
                &pred.covariance_world_m2,
                &model.covariance(&p).unwrap().covariance_m2
            ));
            world.push(pred.covariance_world_m2);
        }
        assert!(matches!(
            view.markers[2].prediction,
            Err(Unusable::Noise(NoiseError::BehindCamera(_)))
        ));
        let (fused, cstar) = view.fused.unwrap();
        assert!(close(&fused, &fuse_covariances(&world).unwrap()));
        assert!(cstar >= view.markers[0].prediction.as_ref().unwrap().certainty);
    }

    #[test]
    fn camera_position_from_a_marker() {
        // A yaw that is not its own inverse, so R and Rᵀ differ.
        let down = downward_camera(0.9);
        let marker = Vector3::new(1.0, 2.0, 0.0);
        let camera = Vector3::new(1.2, 1.9, 1.0);
        let p = down.inverse() * (marker - camera);
        assert!(
            (p.z - 1.0).abs() < 1e-12,
            "depth is the height above the marker"
        );
        let reading = reading_from_marker(&marker, &p, &Matrix3::identity(), &down);
        assert!((reading.position_m - camera).amax() < 1e-12);
    }
}
