//! The noise model of one fiducial marker seen through the fisheye (Sec. IV of the paper).
//!
//! - [`NoiseModel::covariance`]: Algorithm 3, `Σ(p) = V diag(λ*(p), λs, λs) Vᵀ` with
//!   `V = [p/|p|, u, w]` orthonormal.
//! - [`NoisePredictor`]: the predictor of the largest eigenvalue `λ*(p)` (the paper's `β`) and of
//!   the bound `λs(p)` on the other two. [`Calibrated`] is the fitted model of a calibration file
//!   (the shipped default for the tank camera: [`Calibration::shipped`]); [`FirstPrinciples`] is
//!   the analytic model, for a camera without a calibration.
//! - [`certainty`]: Eq. 1, `C*(Σ) = erf(α / (√λmax √2))³`.
//! - [`coverage_radius`]: how far sideways one marker still gives a required certainty.

use nalgebra::{Matrix3, SymmetricEigen, Vector3};

pub mod calibration;

pub use calibration::{Calibrated, Calibration, CalibrationError};

/// The authors' marker side: 4.5 in.
pub const DEFAULT_MARKER_SIDE_M: f64 = 0.1143;
/// Pixel noise of a refined corner (NOTES §7: about 0.15 px after corner refinement).
pub const DEFAULT_PIXEL_NOISE_PX: f64 = 0.15;
/// Acceptance radius α of the error-correcting foundation (Eq. 1).
pub const DEFAULT_ALPHA_M: f64 = 0.02;
/// Certainty a step needs, as in the authors' code.
pub const DEFAULT_REQUIRED_CERTAINTY: f64 = 0.92;
/// Working standoff of the camera above the surface being built on (NOTES §7).
pub const DEFAULT_STANDOFF_M: f64 = 1.0;

/// Why a prediction or a parameter was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NoiseError {
    /// A reading or position has NaN or infinite components.
    #[error("position {0:?} is not finite")]
    NonFinite([f64; 3]),
    /// The marker is not in front of the lens.
    #[error("position {0:?} is behind the camera (depth must be positive)")]
    BehindCamera([f64; 3]),
    /// The predictor was not fitted there; a prediction would be an extrapolation.
    #[error("position {position:?} is outside the noise model's domain {domain}")]
    OutOfDomain {
        /// Relative position, camera frame, metres.
        position: [f64; 3],
        /// The domain, for the message.
        domain: Domain,
    },
    /// The marker would not be wholly in the camera's image there (or past the angle the
    /// calibration's undistortion handles): the calibration has no data for it.
    #[error("position {0:?} puts part of the marker outside the camera's usable image")]
    OutOfView([f64; 3]),
    /// A parameter is out of its range.
    #[error("{name} = {value}: {why}")]
    InvalidParameter {
        /// Parameter name as the user knows it.
        name: &'static str,
        /// The value given.
        value: f64,
        /// What it must be.
        why: &'static str,
    },
    /// A covariance is not a finite symmetric matrix.
    #[error("covariance is not finite and symmetric")]
    InvalidCovariance,
    /// Not even a marker straight below gives the required certainty.
    #[error(
        "a marker {standoff_m} m straight below gives certainty {best:.5}, below the required {required}"
    )]
    RequirementUnreachable {
        /// Standoff, metres.
        standoff_m: f64,
        /// Certainty straight below (0 if out of the domain).
        best: f64,
        /// Required certainty.
        required: f64,
    },
}

/// Eq. 1 of the paper: `C*(Σ) = erf(α / (√λmax √2))³`, a lower bound on the probability that a
/// reading with largest eigenvalue `lambda_max_m2` (m²) lies within `alpha_m` (m) of the truth.
///
/// `lambda_max_m2 <= 0` (a perfect reading) gives 1; NaN gives NaN.
#[must_use]
pub fn certainty(lambda_max_m2: f64, alpha_m: f64) -> f64 {
    if lambda_max_m2 <= 0.0 {
        return 1.0;
    }
    let e = libm::erf(alpha_m / (lambda_max_m2.sqrt() * core::f64::consts::SQRT_2));
    e * e * e
}

/// The `λ*` at which [`certainty`] equals `required`: the inverse of Eq. 1.
///
/// # Errors
/// [`NoiseError::InvalidParameter`] unless `0 < required < 1` and `alpha_m > 0`.
pub fn lambda_for_certainty(required: f64, alpha_m: f64) -> Result<f64, NoiseError> {
    check_certainty(required)?;
    check_positive("alpha", alpha_m)?;
    // erf is increasing: bisect erf(x) = required^(1/3) for x = α / (√λ √2).
    let target = required.cbrt();
    let (mut lo, mut hi) = (0.0_f64, 10.0_f64);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if libm::erf(mid) < target {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let x = 0.5 * (lo + hi);
    let sigma = alpha_m / (x * core::f64::consts::SQRT_2);
    Ok(sigma * sigma)
}

/// Largest eigenvalue of a symmetric 3 x 3 covariance, m².
///
/// # Errors
/// [`NoiseError::InvalidCovariance`] for a non-finite or non-symmetric matrix.
pub fn lambda_max(sigma: &Matrix3<f64>) -> Result<f64, NoiseError> {
    let symmetric = (sigma - sigma.transpose()).amax() <= 1e-12 * sigma.amax().max(1e-300);
    if !sigma.iter().all(|v| v.is_finite()) || !symmetric {
        return Err(NoiseError::InvalidCovariance);
    }
    Ok(SymmetricEigen::new(*sigma).eigenvalues.max())
}

/// [`certainty`] of a covariance matrix.
///
/// # Errors
/// [`NoiseError::InvalidCovariance`].
pub fn certainty_of(sigma: &Matrix3<f64>, alpha_m: f64) -> Result<f64, NoiseError> {
    Ok(certainty(lambda_max(sigma)?, alpha_m))
}

fn check_positive(name: &'static str, value: f64) -> Result<(), NoiseError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(NoiseError::InvalidParameter {
            name,
            value,
            why: "must be a positive finite number",
        })
    }
}

fn check_certainty(value: f64) -> Result<(), NoiseError> {
    if value > 0.0 && value < 1.0 {
        Ok(())
    } else {
        Err(NoiseError::InvalidParameter {
            name: "certainty",
            value,
            why: "must lie strictly between 0 and 1",
        })
    }
}

/// Box of relative positions (camera frame) a predictor is valid over.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Domain {
    /// Lateral x range, metres.
    pub x_m: [f64; 2],
    /// Lateral y range, metres.
    pub y_m: [f64; 2],
    /// Depth (z) range, metres.
    pub depth_m: [f64; 2],
}

impl Default for Domain {
    /// The authors' fitted domain: x, y in \[-1.5, 1.5\] m, depth in \[0.25, 2.0\] m.
    fn default() -> Self {
        Self {
            x_m: [-1.5, 1.5],
            y_m: [-1.5, 1.5],
            depth_m: [0.25, 2.0],
        }
    }
}

impl core::fmt::Display for Domain {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "x in [{}, {}] m, y in [{}, {}] m, depth in [{}, {}] m",
            self.x_m[0], self.x_m[1], self.y_m[0], self.y_m[1], self.depth_m[0], self.depth_m[1]
        )
    }
}

impl Domain {
    /// True when `p` lies in the box (bounds included).
    #[must_use]
    pub fn contains(&self, p: &Vector3<f64>) -> bool {
        let within = |v: f64, r: [f64; 2]| v >= r[0] && v <= r[1];
        within(p.x, self.x_m) && within(p.y, self.y_m) && within(p.z, self.depth_m)
    }

    /// Largest `|p|` in the box, metres.
    #[must_use]
    pub fn max_range_m(&self) -> f64 {
        let far = |r: [f64; 2]| r[0].abs().max(r[1].abs());
        Vector3::new(far(self.x_m), far(self.y_m), far(self.depth_m)).norm()
    }

    fn check(&self, p: &Vector3<f64>) -> Result<(), NoiseError> {
        let position = [p.x, p.y, p.z];
        if !p.iter().all(|v| v.is_finite()) {
            return Err(NoiseError::NonFinite(position));
        }
        if p.z <= 0.0 {
            return Err(NoiseError::BehindCamera(position));
        }
        if !self.contains(p) {
            return Err(NoiseError::OutOfDomain {
                position,
                domain: *self,
            });
        }
        Ok(())
    }
}

/// The two eigenvalues of Algorithm 3 at one position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Eigenvalues {
    /// `λ*(p)`, the variance along the line of sight, m².
    pub large_m2: f64,
    /// `λs(p)`, the bound on the variance across it, m².
    pub small_m2: f64,
}

/// Predictor of a marker's position noise at relative position `p` (camera frame, metres; the
/// marker lying flat): the largest eigenvalue `λ*(p)` (the paper's `β`) and a bound `λs(p)` on
/// the two small ones (the paper's constant 1e-4 m²).
pub trait NoisePredictor: Send + Sync {
    /// `λ*(p)` and `λs(p)`, m².
    ///
    /// # Errors
    /// [`NoiseError::OutOfDomain`] or [`NoiseError::OutOfView`] where the predictor was not
    /// fitted (it never extrapolates), [`NoiseError::BehindCamera`], [`NoiseError::NonFinite`].
    fn eigenvalues_m2(&self, p_camera_m: &Vector3<f64>) -> Result<Eigenvalues, NoiseError>;

    /// The box where the predictor may be valid (positions in it can still be out of view).
    fn domain(&self) -> Domain;
}

impl<P: NoisePredictor + ?Sized> NoisePredictor for Box<P> {
    fn eigenvalues_m2(&self, p_camera_m: &Vector3<f64>) -> Result<Eigenvalues, NoiseError> {
        (**self).eigenvalues_m2(p_camera_m)
    }
    fn domain(&self) -> Domain {
        (**self).domain()
    }
}

impl<P: NoisePredictor + ?Sized> NoisePredictor for &P {
    fn eigenvalues_m2(&self, p_camera_m: &Vector3<f64>) -> Result<Eigenvalues, NoiseError> {
        (**self).eigenvalues_m2(p_camera_m)
    }
    fn domain(&self) -> Domain {
        (**self).domain()
    }
}

/// The first-principles default for `λ*(p)`, used until a calibration is loaded.
///
/// Depth comes from the marker's apparent size: `w = f s / d` pixels for side `s` at range `d`
/// through focal length `f`, so `∂d/∂w = −d² / (f s)`. The least-squares size of a square from
/// its four corners, each coordinate with i.i.d. noise `σ`, has standard deviation `σ / √2`.
/// Hence the standard deviation along the line of sight is `d² σ / (√2 f s)` and
///
/// `λ*(p) = κ (|p|² σ / (√2 f s))²`
///
/// with a safety factor `κ`. The model ignores the fisheye's off-axis compression and the
/// marker's foreshortening (it lies flat, tilted by the ray's angle), both of which make real
/// readings noisier off axis. `κ = 2` by default: at the one point where a reference exists
/// (a marker 1 m straight below the tank camera at σ = 0.15 px, NOTES §7: 6.8e-6 m² from the
/// authors' fit) the bare formula gives 4.4e-6 m², a ratio of 1.55. Off-axis accuracy is not
/// validated; the calibrated spline replaces this model wherever a calibration exists.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FirstPrinciples {
    /// Focal length, pixels.
    pub focal_px: f64,
    /// Marker side, metres.
    pub marker_side_m: f64,
    /// Corner noise, pixels (one standard deviation per coordinate).
    pub pixel_noise_px: f64,
    /// Safety factor `κ` on the variance.
    pub safety_factor: f64,
    /// Where the model is used.
    pub domain: Domain,
}

impl FirstPrinciples {
    /// Safety factor on the variance; see the type's documentation.
    pub const DEFAULT_SAFETY_FACTOR: f64 = 2.0;

    /// The model for a camera of focal length `focal_px`, markers of side `marker_side_m` and
    /// corner noise `pixel_noise_px`, over the authors' domain.
    ///
    /// # Errors
    /// [`NoiseError::InvalidParameter`] for a non-positive or non-finite parameter.
    pub fn new(focal_px: f64, marker_side_m: f64, pixel_noise_px: f64) -> Result<Self, NoiseError> {
        check_positive("focal length", focal_px)?;
        check_positive("marker size", marker_side_m)?;
        check_positive("pixel noise", pixel_noise_px)?;
        Ok(Self {
            focal_px,
            marker_side_m,
            pixel_noise_px,
            safety_factor: Self::DEFAULT_SAFETY_FACTOR,
            domain: Domain::default(),
        })
    }

    /// Upper bound over the domain on the two small eigenvalues: the lateral noise of the
    /// marker's centre. The centroid of four corners has noise `σ / 2` pixels, i.e. `d σ / (2 f)`
    /// metres at range `d`; this takes the largest range of the domain and the same safety factor.
    #[must_use]
    pub fn lambda_small_bound_m2(&self) -> f64 {
        let s = self.domain.max_range_m() * self.pixel_noise_px / (2.0 * self.focal_px);
        self.safety_factor * s * s
    }
}

impl NoisePredictor for FirstPrinciples {
    fn eigenvalues_m2(&self, p: &Vector3<f64>) -> Result<Eigenvalues, NoiseError> {
        self.domain.check(p)?;
        let sd = p.norm_squared() * self.pixel_noise_px
            / (core::f64::consts::SQRT_2 * self.focal_px * self.marker_side_m);
        Ok(Eigenvalues {
            large_m2: self.safety_factor * sd * sd,
            small_m2: self.lambda_small_bound_m2(),
        })
    }

    fn domain(&self) -> Domain {
        self.domain
    }
}

/// A covariance predicted by [`NoiseModel::covariance`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction {
    /// `Σ(p)` in the camera frame, m².
    pub covariance_m2: Matrix3<f64>,
    /// Its largest eigenvalue, `max(λ*(p), λs(p))`, m².
    pub lambda_max_m2: f64,
    /// The predictor's eigenvalues.
    pub eigenvalues: Eigenvalues,
}

/// Algorithm 3 of the paper: the predicted covariance of a marker's position reading.
#[derive(Debug, Clone)]
pub struct NoiseModel<P> {
    predictor: P,
}

impl NoiseModel<FirstPrinciples> {
    /// The first-principles model.
    ///
    /// # Errors
    /// [`NoiseError::InvalidParameter`].
    pub fn first_principles(
        focal_px: f64,
        marker_side_m: f64,
        pixel_noise_px: f64,
    ) -> Result<Self, NoiseError> {
        Ok(Self::new(FirstPrinciples::new(
            focal_px,
            marker_side_m,
            pixel_noise_px,
        )?))
    }
}

impl<P: NoisePredictor> NoiseModel<P> {
    /// The model of a predictor of `λ*` and `λs`.
    pub fn new(predictor: P) -> Self {
        Self { predictor }
    }

    /// The predictor.
    pub fn predictor(&self) -> &P {
        &self.predictor
    }

    /// Algorithm 3: `Σ(p) = V diag(λ*(p), λs, λs) Vᵀ` for a marker at `p_camera_m`.
    ///
    /// With `v = p/|p|` this equals `λs I + (λ* − λs) v vᵀ` exactly, for any orthonormal
    /// completion `u, w` of `v`; that form is used, so the result is symmetric to the last bit and
    /// no inverse is taken.
    ///
    /// # Errors
    /// From the predictor: out of domain, behind the camera, not finite.
    pub fn covariance(&self, p_camera_m: &Vector3<f64>) -> Result<Prediction, NoiseError> {
        let eigenvalues = self.predictor.eigenvalues_m2(p_camera_m)?;
        let Eigenvalues { large_m2, small_m2 } = eigenvalues;
        let v = p_camera_m.normalize();
        let covariance_m2 =
            Matrix3::identity() * small_m2 + (v * v.transpose()) * (large_m2 - small_m2);
        Ok(Prediction {
            covariance_m2,
            lambda_max_m2: large_m2.max(small_m2),
            eigenvalues,
        })
    }
}

/// The coverage radius: for a camera `standoff_m` above a marker (looking down, the marker flat),
/// the largest horizontal offset `r` such that the marker alone gives at least
/// `required_certainty` (Eq. 1 with `alpha_m`) at every offset up to `r` in every direction.
///
/// Offsets are swept along 32 azimuths in 1 mm steps and the first failure refined by bisection
/// to 1 µm, so a predictor that is not monotone in the offset is handled; positions outside the
/// predictor's domain, or where `visible` says the marker is not in view (the camera's field of
/// view), count as failures.
///
/// # Errors
/// [`NoiseError::InvalidParameter`] for a bad argument, [`NoiseError::RequirementUnreachable`]
/// when not even the point straight below qualifies.
pub fn coverage_radius<P: NoisePredictor>(
    model: &NoiseModel<P>,
    standoff_m: f64,
    required_certainty: f64,
    alpha_m: f64,
    visible: impl Fn(&Vector3<f64>) -> bool,
) -> Result<f64, NoiseError> {
    check_positive("standoff", standoff_m)?;
    check_positive("alpha", alpha_m)?;
    check_certainty(required_certainty)?;
    let ok_at = |r: f64, azimuth: f64| -> bool {
        let p = Vector3::new(r * azimuth.cos(), r * azimuth.sin(), standoff_m);
        visible(&p)
            && model
                .covariance(&p)
                .is_ok_and(|pred| certainty(pred.lambda_max_m2, alpha_m) >= required_certainty)
    };
    if !ok_at(0.0, 0.0) {
        let below = Vector3::new(0.0, 0.0, standoff_m);
        let best = if visible(&below) {
            model
                .covariance(&below)
                .map_or(0.0, |pred| certainty(pred.lambda_max_m2, alpha_m))
        } else {
            0.0
        };
        return Err(NoiseError::RequirementUnreachable {
            standoff_m,
            best,
            required: required_certainty,
        });
    }
    const AZIMUTHS: usize = 32;
    const STEP_M: f64 = 1e-3;
    let max_r = model.predictor.domain().max_range_m() + STEP_M;
    let mut radius = f64::INFINITY;
    for a in 0..AZIMUTHS {
        let azimuth = a as f64 * core::f64::consts::TAU / AZIMUTHS as f64;
        let cap = max_r.min(radius);
        let (mut good, mut bad) = (0.0, None);
        let mut r = STEP_M;
        while r <= cap {
            if ok_at(r, azimuth) {
                good = r;
            } else {
                bad = Some(r);
                break;
            }
            r += STEP_M;
        }
        let found = match bad {
            // No failure up to the best radius so far: this azimuth does not shrink it.
            None => cap,
            Some(mut bad) => {
                while bad - good > 1e-6 {
                    let mid = 0.5 * (good + bad);
                    if ok_at(mid, azimuth) {
                        good = mid;
                    } else {
                        bad = mid;
                    }
                }
                good
            }
        };
        radius = radius.min(found);
    }
    Ok(radius)
}

/// What bounds a coverage radius: the first reason found just beyond it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CoverageLimit {
    /// The certainty falls below the requirement.
    Certainty,
    /// The noise model's domain ends (a calibration is not extrapolated).
    Domain,
    /// The marker leaves the camera's usable image.
    View,
}

/// Why coverage stops just beyond `radius_m` (as found by [`coverage_radius`] with the same
/// arguments): probes 32 azimuths 0.1 mm further out and names the first failure's cause.
pub fn coverage_limit<P: NoisePredictor>(
    model: &NoiseModel<P>,
    standoff_m: f64,
    required_certainty: f64,
    alpha_m: f64,
    visible: impl Fn(&Vector3<f64>) -> bool,
    radius_m: f64,
) -> CoverageLimit {
    let r = radius_m + 1e-4;
    let mut saw_domain = false;
    for a in 0..32 {
        let azimuth = f64::from(a) * core::f64::consts::TAU / 32.0;
        let p = Vector3::new(r * azimuth.cos(), r * azimuth.sin(), standoff_m);
        if !visible(&p) {
            return CoverageLimit::View;
        }
        match model.covariance(&p) {
            Ok(pred) if certainty(pred.lambda_max_m2, alpha_m) < required_certainty => {
                return CoverageLimit::Certainty;
            }
            Ok(_) => {}
            Err(NoiseError::OutOfView(_)) => return CoverageLimit::View,
            Err(_) => saw_domain = true,
        }
    }
    if saw_domain {
        CoverageLimit::Domain
    } else {
        CoverageLimit::Certainty
    }
}

/// The noise service's work on one frame (`breadcrumb-noise`): the predicted covariance of every
/// observation, in order, with the frame's sequence, stamp and trace. An observation outside the
/// calibrated domain is flagged [`Usability::OutOfDomain`](breadcrumb_interfaces::Usability),
/// one not finite or behind the camera [`Usability::InvalidReading`](breadcrumb_interfaces::Usability);
/// neither is extrapolated.
#[must_use]
pub fn covariances_of<P: NoisePredictor>(
    model: &NoiseModel<P>,
    alpha_m: f64,
    frame: &breadcrumb_interfaces::MarkerObservations,
) -> breadcrumb_interfaces::ObservationCovariances {
    use breadcrumb_interfaces::{ObservationCovariances, PredictedCovariance, Usability};
    use iceoryx2_bb_container::vector::Vector as _;
    let unusable = |id, usability| PredictedCovariance {
        id,
        usability,
        ..PredictedCovariance::default()
    };
    let mut out = ObservationCovariances {
        frame_seq: frame.frame_seq,
        source_stamp_ns: frame.source_stamp_ns,
        trace: frame.trace,
        ..ObservationCovariances::default()
    };
    for o in frame.observations.as_slice() {
        let p = Vector3::from(o.position_camera_m);
        let entry = match model.covariance(&p) {
            Ok(pred) => PredictedCovariance {
                id: o.id,
                usability: Usability::Usable.into(),
                lambda_max_m2: pred.lambda_max_m2,
                covariance_camera_m2: pred.covariance_m2.transpose().into(),
                certainty: certainty(pred.lambda_max_m2, alpha_m),
            },
            Err(NoiseError::NonFinite(_) | NoiseError::BehindCamera(_)) => {
                unusable(o.id, Usability::InvalidReading.into())
            }
            Err(_) => unusable(o.id, Usability::OutOfDomain.into()),
        };
        // As many entries as observations: both are bounded by MAX_OBSERVATIONS.
        let _ = out.entries.push(entry);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn model() -> NoiseModel<FirstPrinciples> {
        NoiseModel::first_principles(443.19, DEFAULT_MARKER_SIDE_M, DEFAULT_PIXEL_NOISE_PX).unwrap()
    }

    #[test]
    fn certainty_golden_value() {
        // λ = 1e-4 m², α = 2 cm: erf(√2)³.
        let c = certainty(1e-4, 0.02);
        assert!((c - 0.86962).abs() < 1e-5, "{c}");
    }

    #[test]
    fn certainty_decreases_with_lambda_and_inverts() {
        let mut last = 1.0;
        for i in 1..50 {
            let c = certainty(f64::from(i) * 1e-5, 0.02);
            assert!(c < last);
            last = c;
        }
        let lambda = lambda_for_certainty(0.92, 0.02).unwrap();
        assert!((certainty(lambda, 0.02) - 0.92).abs() < 1e-12);
        assert!(lambda_for_certainty(1.0, 0.02).is_err());
        assert!(lambda_for_certainty(0.5, 0.0).is_err());
    }

    /// Checks Algorithm 3's output at `p`: symmetric, positive definite, eigenvalues
    /// `{λ*, λs, λs}`, the eigenvector of `λ*` along `p`.
    fn check_eigen_structure<P: NoisePredictor>(m: &NoiseModel<P>, p: &Vector3<f64>) {
        let pred = m.covariance(p).unwrap();
        let s = pred.covariance_m2;
        assert_eq!(s, s.transpose(), "symmetric");
        assert!(s.cholesky().is_some(), "positive definite");
        let Eigenvalues {
            large_m2: lambda_star,
            small_m2: ls,
        } = m.predictor().eigenvalues_m2(p).unwrap();
        let eig = SymmetricEigen::new(s);
        // The eigenvalue nearest λ* is λ*, and its eigenvector is along p.
        let star = (0..3)
            .min_by(|&a, &b| {
                (eig.eigenvalues[a] - lambda_star)
                    .abs()
                    .total_cmp(&(eig.eigenvalues[b] - lambda_star).abs())
            })
            .unwrap();
        let scale = lambda_star.max(ls);
        assert!((eig.eigenvalues[star] - lambda_star).abs() < 1e-9 * scale);
        for k in (0..3).filter(|&k| k != star) {
            assert!((eig.eigenvalues[k] - ls).abs() < 1e-9 * scale);
        }
        if (lambda_star - ls).abs() > 1e-6 * scale {
            let v = eig.eigenvectors.column(star).into_owned();
            let cos = v.dot(&p.normalize()).abs();
            assert!(cos > 1.0 - 1e-9, "eigenvector of λ* along p: cos = {cos}");
        }
        assert_eq!(pred.lambda_max_m2, scale);
    }

    /// A predictor with a constant `λ*`, to check Algorithm 3 over the whole domain.
    struct Constant(f64, f64);
    impl NoisePredictor for Constant {
        fn eigenvalues_m2(&self, p: &Vector3<f64>) -> Result<Eigenvalues, NoiseError> {
            Domain::default().check(p)?;
            Ok(Eigenvalues {
                large_m2: self.0,
                small_m2: self.1,
            })
        }
        fn domain(&self) -> Domain {
            Domain::default()
        }
    }

    #[test]
    fn covariance_has_the_stated_eigen_structure() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let random_p = |rng: &mut ChaCha8Rng| {
            Vector3::new(
                rng.random_range(-1.5..1.5),
                rng.random_range(-1.5..1.5),
                rng.random_range(0.25..2.0),
            )
        };
        // The paper's regime: λ* an order of magnitude above λs, so its eigenvector (along p)
        // is the largest.
        let rank_one = NoiseModel::new(Constant(1e-5, 1e-7));
        for _ in 0..200 {
            let p = random_p(&mut rng);
            check_eigen_structure(&rank_one, &p);
            let eig = SymmetricEigen::new(rank_one.covariance(&p).unwrap().covariance_m2);
            let largest = eig.eigenvalues.imax();
            let cos = eig.eigenvectors.column(largest).dot(&p.normalize()).abs();
            assert!(cos > 1.0 - 1e-9, "largest eigenvector along p: cos = {cos}");
        }
        // The first-principles model: λs bounds the lateral noise at the far end of the domain,
        // so close to the lens it exceeds λ* and is the largest.
        let m = model();
        for _ in 0..200 {
            check_eigen_structure(&m, &random_p(&mut rng));
        }
    }

    impl FirstPrinciples {
        fn large(&self, p: &Vector3<f64>) -> Result<f64, NoiseError> {
            self.eigenvalues_m2(p).map(|e| e.large_m2)
        }
    }

    #[test]
    fn first_principles_scales_with_range_to_the_fourth() {
        let fp = FirstPrinciples::new(443.19, DEFAULT_MARKER_SIDE_M, 0.15).unwrap();
        let a = fp.large(&Vector3::new(0.1, 0.2, 0.5)).unwrap();
        let b = fp.large(&Vector3::new(0.2, 0.4, 1.0)).unwrap();
        assert!((b / a - 16.0).abs() < 1e-9);
        // 1 m straight below: 2 x (0.15 / (√2 · 443.19 · 0.1143))² ≈ 8.8e-6 m², above the
        // authors' 6.8e-6 m² there (NOTES §7).
        let below = fp.large(&Vector3::new(0.0, 0.0, 1.0)).unwrap();
        assert!(below > 6.8e-6 && below < 1.0e-5, "{below}");
    }

    #[test]
    fn predictions_outside_the_domain_are_refused() {
        let m = model();
        assert!(matches!(
            m.covariance(&Vector3::new(0.0, 0.0, -1.0)),
            Err(NoiseError::BehindCamera(_))
        ));
        assert!(matches!(
            m.covariance(&Vector3::new(2.0, 0.0, 1.0)),
            Err(NoiseError::OutOfDomain { .. })
        ));
        assert!(matches!(
            m.covariance(&Vector3::new(0.0, f64::NAN, 1.0)),
            Err(NoiseError::NonFinite(_))
        ));
        assert!(FirstPrinciples::new(443.0, 0.1143, 0.0).is_err());
        assert!(FirstPrinciples::new(f64::NAN, 0.1143, 0.1).is_err());
    }

    #[test]
    fn coverage_radius_matches_the_closed_form() {
        let m = model();
        let fp = *m.predictor();
        let r = coverage_radius(&m, 1.0, 0.92, 0.02, |_| true).unwrap();
        assert_eq!(
            coverage_limit(&m, 1.0, 0.92, 0.02, |_| true, r),
            CoverageLimit::Certainty
        );
        // λ*(d) = κ (d² σ / (√2 f s))² = λ_req  =>  d⁴ = λ_req / (κ (σ / (√2 f s))²).
        let lambda_req = lambda_for_certainty(0.92, 0.02).unwrap();
        let k = fp.pixel_noise_px / (core::f64::consts::SQRT_2 * fp.focal_px * fp.marker_side_m);
        let d = (lambda_req / (fp.safety_factor * k * k)).powf(0.25);
        let expected = (d * d - 1.0).sqrt();
        assert!((r - expected).abs() < 1e-5, "{r} vs {expected}");
        // Just inside qualifies, just outside does not.
        let c = |off: f64| {
            certainty(
                m.covariance(&Vector3::new(off, 0.0, 1.0))
                    .unwrap()
                    .lambda_max_m2,
                0.02,
            )
        };
        assert!(c(r - 1e-4) >= 0.92 && c(r + 1e-4) < 0.92);
    }

    #[test]
    fn coverage_radius_is_capped_by_the_domain_and_refuses_the_impossible() {
        let m = model();
        // A lax requirement is met all the way to the domain's lateral edge (1.5 m).
        let r = coverage_radius(&m, 0.5, 0.5, 0.02, |_| true).unwrap();
        assert!((r - 1.5).abs() < 1e-5, "{r}");
        assert!(matches!(
            coverage_radius(&m, 2.0, 0.92, 0.02, |_| true),
            Err(NoiseError::RequirementUnreachable { .. })
        ));
        assert!(coverage_radius(&m, 0.0, 0.9, 0.02, |_| true).is_err());
        assert!(coverage_radius(&m, 1.0, 1.5, 0.02, |_| true).is_err());
    }

    #[test]
    fn lambda_max_checks_its_input() {
        let mut s = Matrix3::identity() * 1e-4;
        assert!((lambda_max(&s).unwrap() - 1e-4).abs() < 1e-18);
        s[(0, 1)] = 1e-5;
        assert_eq!(lambda_max(&s), Err(NoiseError::InvalidCovariance));
        s[(0, 1)] = f64::NAN;
        assert_eq!(lambda_max(&s), Err(NoiseError::InvalidCovariance));
    }
}
