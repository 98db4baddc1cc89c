//! The calibrated noise model: a calibration file (schema [`SCHEMA`]) and the predictor it
//! defines.
//!
//! `λ*(p)` and `λs(p)` are each a first-principles shape times a fitted correction:
//!
//! `log λ*(p) = log(|p|⁴ σ² / (2 f² s²)) + S*(q(p)) + log k*`
//! `log λs(p) = log(|p|² σ² / (4 f²)) + Ss(q(p)) + log ks`
//!
//! where the first terms are the depth and lateral noise of a square of side `s` at range `|p|`
//! through focal length `f` with corner noise `σ` (see [`crate::FirstPrinciples`]), `S*` and `Ss`
//! are tensor-product cubic B-splines fitted by regularized least squares to simulated data, and
//! `k*`, `ks` are safety factors chosen on held-out data. Taking the physics out first leaves the
//! splines a smooth, bounded correction to fit (the fisheye's compression off axis and the
//! marker's foreshortening), so they need few knots and never have to reproduce a fourth power.
//!
//! The splines' coordinates `q(p) = (θ cos φ, θ sin φ, z)` are the ray's angle off axis `θ` at
//! azimuth `φ` (where the lens's behaviour lives: equal steps of `q` are nearly equal steps across
//! the image) and the depth `z`.

use std::path::Path;

use breadcrumb_camera_model::{Camera, MIN_MARKER_SIDE_PX, MarkerView};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::{Domain, Eigenvalues, NoiseError, NoisePredictor};

/// The calibration file's schema; a file of another version is refused.
pub const SCHEMA: &str = "breadcrumb.noise-calibration.v1";

/// The calibration shipped for the default camera (the tank calibration) and σ = 0.15 px.
pub const SHIPPED_JSON: &str = include_str!("../calibrations/flir_senko_tank.json");
/// Name of the shipped calibration, for messages.
pub const SHIPPED_NAME: &str = "flir_senko_tank.json (shipped)";
/// The calibration shipped for the stock BlueROV2 camera's 1080p stream at σ = 0.15 px.
pub const SHIPPED_BLUEROV2_JSON: &str = include_str!("../calibrations/bluerov2_1080p.json");
/// Name of the BlueROV2 camera's shipped calibration, for messages.
pub const SHIPPED_BLUEROV2_NAME: &str = "bluerov2_1080p.json (shipped)";

/// Why a calibration file was refused. Each message names the file.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    /// The file could not be read.
    #[error("{origin}: cannot read: {source}")]
    Io {
        /// The file.
        origin: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// Not JSON of the calibration's shape.
    #[error("{origin}: not a noise calibration: {detail}")]
    Parse {
        /// The file.
        origin: String,
        /// The parser's message.
        detail: String,
    },
    /// A calibration of another schema version.
    #[error(
        "{origin}: schema `{found}` is not `{SCHEMA}`; regenerate it with `breadcrumb calibrate`"
    )]
    Schema {
        /// The file.
        origin: String,
        /// The schema it declares.
        found: String,
    },
    /// A field is inconsistent.
    #[error("{origin}: `{field}` {problem}")]
    Field {
        /// The file.
        origin: String,
        /// The field.
        field: String,
        /// What is wrong.
        problem: String,
    },
}

/// A regular grid of positions: `counts[i]` points evenly from `lower[i]` to `upper[i]`
/// (x, y, depth in the camera frame, metres).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Grid {
    /// Smallest x, y, depth, metres.
    pub lower: [f64; 3],
    /// Largest x, y, depth, metres.
    pub upper: [f64; 3],
    /// Points along x, y, depth.
    pub counts: [usize; 3],
}

impl Grid {
    /// The paper's training grid: 25 x 25 x 10 = 6250 positions over the authors' domain.
    pub const TRAINING: Self = Self {
        lower: [-1.5, -1.5, 0.25],
        upper: [1.5, 1.5, 2.0],
        counts: [25, 25, 10],
    };

    /// The grid of midpoints between neighbouring points of `self` (24 x 24 x 9 = 5184 for the
    /// training grid): every point off the training grid, none outside its box.
    #[must_use]
    pub fn midpoints(&self) -> Self {
        let step = |i: usize| (self.upper[i] - self.lower[i]) / (self.counts[i] - 1) as f64;
        Self {
            lower: [0, 1, 2].map(|i| self.lower[i] + step(i) / 2.0),
            upper: [0, 1, 2].map(|i| self.upper[i] - step(i) / 2.0),
            counts: self.counts.map(|n| n - 1),
        }
    }

    /// Every position, x fastest, depth slowest.
    #[must_use]
    pub fn positions(&self) -> Vec<Vector3<f64>> {
        let axis = |i: usize| -> Vec<f64> {
            let n = self.counts[i];
            (0..n)
                .map(|k| {
                    if n == 1 {
                        self.lower[i]
                    } else {
                        self.lower[i] + (self.upper[i] - self.lower[i]) * k as f64 / (n - 1) as f64
                    }
                })
                .collect()
        };
        let (xs, ys, zs) = (axis(0), axis(1), axis(2));
        let mut out = Vec::with_capacity(xs.len() * ys.len() * zs.len());
        for &z in &zs {
            for &y in &ys {
                for &x in &xs {
                    out.push(Vector3::new(x, y, z));
                }
            }
        }
        out
    }

    /// Number of positions, `None` when it does not fit in a `usize`.
    #[must_use]
    pub fn checked_len(&self) -> Option<usize> {
        self.counts
            .iter()
            .try_fold(1_usize, |n, &c| n.checked_mul(c))
    }

    /// Number of positions (saturating; see [`Grid::checked_len`]).
    #[must_use]
    pub fn len(&self) -> usize {
        self.checked_len().unwrap_or(usize::MAX)
    }

    /// True for a grid without positions.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Extra training positions around the optical axis, beyond the paper's grid: rings at
/// `angles_deg` off axis, `azimuths` positions each (turned half a step from ring to ring), plus
/// the axis itself, at `depths` depths evenly inside the box (none on the grid's depths). The
/// grid has only its axis column within 3.6° of the axis, too few to set the safety factors of
/// the near-axis cells, where the reading's bias makes a bump narrower than the knots.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxisRefinement {
    /// Depths, evenly spaced strictly inside the depth range.
    pub depths: usize,
    /// Ring angles off axis, degrees.
    pub angles_deg: Vec<f64>,
    /// Positions per ring.
    pub azimuths: usize,
}

impl AxisRefinement {
    /// The default refinement: 12 depths, rings at 0.5° to 8°, 4 per ring.
    #[must_use]
    pub fn standard() -> Self {
        Self {
            depths: 12,
            angles_deg: vec![0.5, 1.5, 3.0, 4.5, 6.0, 8.0],
            azimuths: 4,
        }
    }

    /// The positions, inside `domain` (x, y clipped by construction: the rings are narrow).
    #[must_use]
    pub fn positions(&self, domain: &Domain) -> Vec<Vector3<f64>> {
        let [z0, z1] = domain.depth_m;
        let mut out = Vec::new();
        for d in 0..self.depths {
            let z = z0 + (z1 - z0) * (d as f64 + 0.5) / self.depths as f64;
            out.push(Vector3::new(0.0, 0.0, z));
            for (ring, &a) in self.angles_deg.iter().enumerate() {
                let r = z * a.to_radians().tan();
                for k in 0..self.azimuths {
                    let phi = core::f64::consts::TAU * (k as f64 + 0.5 * (ring % 2) as f64)
                        / self.azimuths as f64;
                    let p = Vector3::new(r * phi.cos(), r * phi.sin(), z);
                    if domain.contains(&p) {
                        out.push(p);
                    }
                }
            }
        }
        out
    }
}

/// A tensor-product uniform cubic B-spline over the box `[lower, upper]` with `segments[i]`
/// equal segments along axis `i`, hence `segments[i] + 3` basis functions along it.
/// `coefficients` are indexed `(i0 * n1 + i1) * n2 + i2`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TensorSpline {
    /// Lower corner of the box.
    pub lower: [f64; 3],
    /// Upper corner of the box.
    pub upper: [f64; 3],
    /// Segments along each axis.
    pub segments: [usize; 3],
    /// Coefficients, `(segments + 3)` per axis, row-major.
    pub coefficients: Vec<f64>,
}

/// The four non-zero cubic B-spline weights at a point and the first basis function they
/// belong to.
fn axis_weights(t: f64, lower: f64, upper: f64, segments: usize) -> (usize, [f64; 4]) {
    let h = (upper - lower) / segments as f64;
    let x = ((t - lower) / h).clamp(0.0, segments as f64);
    let i = (x.floor() as usize).min(segments - 1);
    let u = x - i as f64;
    let (u2, u3) = (u * u, u * u * u);
    let w = [
        (1.0 - u).powi(3) / 6.0,
        (3.0 * u3 - 6.0 * u2 + 4.0) / 6.0,
        (-3.0 * u3 + 3.0 * u2 + 3.0 * u + 1.0) / 6.0,
        u3 / 6.0,
    ];
    (i, w)
}

impl TensorSpline {
    /// Basis functions along each axis (saturating: a count that does not fit is refused by
    /// the calibration's check, [`TensorSpline::checked_len`]).
    #[must_use]
    pub fn basis_counts(&self) -> [usize; 3] {
        self.segments.map(|s| s.saturating_add(3))
    }

    /// Number of coefficients, `None` when it does not fit in a `usize` (a crafted file's
    /// segments, which would otherwise wrap to a small count).
    #[must_use]
    pub fn checked_len(&self) -> Option<usize> {
        self.segments
            .iter()
            .try_fold(1_usize, |n, &s| n.checked_mul(s.checked_add(3)?))
    }

    /// Number of coefficients (saturating; see [`TensorSpline::checked_len`]).
    #[must_use]
    pub fn len(&self) -> usize {
        self.checked_len().unwrap_or(usize::MAX)
    }

    /// True for a spline without coefficients.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The 64 non-zero basis functions at `q` (clamped into the box): `(index, weight)`.
    #[must_use]
    pub fn basis(&self, q: [f64; 3]) -> [(usize, f64); 64] {
        let [n0, n1, n2] = self.basis_counts();
        let _ = n0;
        let a =
            [0, 1, 2].map(|k| axis_weights(q[k], self.lower[k], self.upper[k], self.segments[k]));
        let mut out = [(0, 0.0); 64];
        let mut m = 0;
        for (d0, w0) in a[0].1.iter().enumerate() {
            for (d1, w1) in a[1].1.iter().enumerate() {
                for (d2, w2) in a[2].1.iter().enumerate() {
                    let idx = ((a[0].0 + d0) * n1 + a[1].0 + d1) * n2 + a[2].0 + d2;
                    out[m] = (idx, w0 * w1 * w2);
                    m += 1;
                }
            }
        }
        out
    }

    /// The spline's value at `q` (clamped into the box).
    #[must_use]
    pub fn eval(&self, q: [f64; 3]) -> f64 {
        self.basis(q)
            .iter()
            .map(|&(i, w)| w * self.coefficients[i])
            .sum()
    }

    /// True when `q` lies in the box.
    #[must_use]
    pub fn contains(&self, q: [f64; 3]) -> bool {
        (0..3).all(|k| q[k] >= self.lower[k] && q[k] <= self.upper[k])
    }
}

/// The box of spline coordinates a domain needs: `θ` up to the angle of the domain's farthest
/// lateral corner at its smallest depth, and the domain's depths.
#[must_use]
pub fn spline_box(domain: &Domain) -> ([f64; 3], [f64; 3]) {
    let lateral = domain.x_m[0]
        .abs()
        .max(domain.x_m[1].abs())
        .hypot(domain.y_m[0].abs().max(domain.y_m[1].abs()));
    let theta_max = lateral.atan2(domain.depth_m[0]);
    (
        [-theta_max, -theta_max, domain.depth_m[0]],
        [theta_max, theta_max, domain.depth_m[1]],
    )
}

/// The spline coordinates of a position: `(θ cos φ, θ sin φ, z)`.
#[must_use]
pub fn spline_coordinates(p: &Vector3<f64>) -> [f64; 3] {
    let r = p.x.hypot(p.y);
    let theta = r.atan2(p.z);
    if r < 1e-15 {
        [0.0, 0.0, p.z]
    } else {
        [theta * p.x / r, theta * p.y / r, p.z]
    }
}

/// One fitted eigenvalue: the spline correction and its safety factor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FittedEigenvalue {
    /// The correction `S(q)` to the first-principles shape, natural log.
    pub spline: TensorSpline,
    /// Safety factor `k` on the variance, chosen on held-out data over the whole domain.
    pub safety_factor: f64,
    /// Larger factors for cells of angle off axis and depth where the held-out ratios are worse
    /// than overall (near the optical axis the reading's bias and IPPE's fronto-parallel
    /// ambiguity make bumps narrower than the knots): the factor used at a position is the
    /// larger of `safety_factor` and its cell's.
    pub safety_bands: Vec<SafetyBand>,
    /// Weight of the second-difference penalty of the fit.
    pub smoothing: f64,
    /// Quantile of the held-out ratios `measured / fitted` that sets the safety factor.
    pub safety_quantile: f64,
    /// Root-mean-square held-out residual of the fit, natural log.
    pub holdout_rms_log: f64,
}

/// A cell of angle off axis and depth with its own safety factor: the positions with
/// `θ < theta_max_deg` and `z < depth_max_m` not in an earlier cell (cells are listed row by row,
/// angle outer, depth inner).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetyBand {
    /// End of the band, degrees off axis.
    pub theta_max_deg: f64,
    /// End of the band, depth in metres.
    pub depth_max_m: f64,
    /// The band's factor.
    pub factor: f64,
    /// Held-out points it was set from.
    pub points: usize,
}

impl FittedEigenvalue {
    /// The safety factor at spline coordinates `q`.
    #[must_use]
    pub fn safety_at(&self, q: [f64; 3]) -> f64 {
        let theta_deg = q[0].hypot(q[1]).to_degrees();
        let band = self
            .safety_bands
            .iter()
            .find(|b| theta_deg < b.theta_max_deg && q[2] < b.depth_max_m)
            .map_or(1.0, |b| b.factor);
        self.safety_factor.max(band)
    }
}

/// Median / 95th percentile / maximum, degrees.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DirectionError {
    /// Median, degrees.
    pub median: f64,
    /// 95th percentile, degrees.
    pub p95: f64,
    /// Maximum, degrees.
    pub max: f64,
}

/// The paper's two-worst-cases fusion test: the two test positions whose predicted bound falls
/// furthest short, fused with Algorithm 1, measured against predicted.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TwoWorstFusion {
    /// The two positions, camera frame, metres.
    pub positions: [[f64; 3]; 2],
    /// Largest eigenvalue of the two measured covariances fused, m².
    pub measured_lambda_m2: f64,
    /// Largest eigenvalue of the two predicted covariances fused, m².
    pub predicted_lambda_m2: f64,
    /// `C*` of the two measured covariances fused.
    pub measured_cstar: f64,
    /// `C*` of the two predicted covariances fused.
    pub predicted_cstar: f64,
    /// The fused prediction bounds the fused measurement: `predicted_lambda_m2 >=
    /// measured_lambda_m2` (so `predicted_cstar <= measured_cstar`).
    pub conservative: bool,
}

/// The validation figures on the held-out test grid.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Validation {
    /// Fraction of test positions where `C*(Σ*) <= C*(Σ_measured)` (paper: 0.983).
    pub conservative_fraction: f64,
    /// Stricter: fraction where `λ*_predicted >= λ*_measured` (C* saturates at 1 near the
    /// lens, where the paper's comparison cannot fail).
    pub lambda_conservative_fraction: f64,
    /// Largest `(C*(Σ*) − C*(Σ_measured)) / C*(Σ*)` (paper: 0.034).
    pub worst_shortfall: f64,
    /// Angle between the measured largest eigenvector and the line of sight.
    pub direction_error_deg: DirectionError,
    /// Median of `λ*_predicted / λ*_measured`.
    pub tightness_median: f64,
    /// Fraction of test positions where `λs` bounds both small measured eigenvalues.
    pub small_bound_fraction: f64,
    /// The two-worst-cases fusion test.
    pub two_worst_fusion: TwoWorstFusion,
    /// The whole-domain check.
    pub whole_domain: WholeDomain,
    /// Test positions compared.
    pub test_positions: usize,
    /// Wall-clock time of the whole calibration, seconds.
    pub seconds: f64,
}

/// Validation over the whole domain, beyond the paper's protocol: seeded random positions
/// anywhere in the box (its boundary shell included) and the optical axis, against the second
/// moment about the truth (covariance plus bias), which is what `C*` is about.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WholeDomain {
    /// Positions compared (in view).
    pub positions: usize,
    /// Positions out of view, left out.
    pub out_of_view: usize,
    /// Fraction where `C*(Σ*) <= C*(M)`, `M` the measured second moment about the truth.
    pub conservative_fraction: f64,
    /// Fraction where `λmax(Σ*) >= λmax(M)`.
    pub lambda_conservative_fraction: f64,
    /// Largest `1 − λmax(Σ*) / λmax(M)`: how far the bound falls short where it does.
    pub worst_lambda_shortfall: f64,
    /// Where that is, camera frame, metres (`None` where the bound never falls short).
    pub worst_position: Option<[f64; 3]>,
    /// Median of `λmax(Σ*) / λmax(M)`.
    pub tightness_median: f64,
}

/// Positions of a grid the simulator could not use, by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Excluded {
    /// A corner outside the image.
    pub outside_image: usize,
    /// A corner past the lens model's usable angle (OpenCV's θd = π/2 limit or a fold).
    pub past_usable_angle: usize,
    /// The marker too small in the image (see [`min_marker_side_px`]).
    pub too_small: usize,
    /// PnP failed on some sample.
    pub pnp_failed: usize,
}

/// A calibration file: everything needed to predict, and how it was made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    /// Always [`SCHEMA`].
    pub schema: String,
    /// Where the camera came from (file name).
    pub camera_name: String,
    /// The camera.
    pub camera: Camera,
    /// Marker side, metres.
    pub marker_side_m: f64,
    /// Corner noise simulated, pixels.
    pub pixel_noise_px: f64,
    /// Acceptance radius α used for the validation's `C*`, metres.
    pub alpha_m: f64,
    /// Samples per position.
    pub samples: usize,
    /// Random seed.
    pub seed: u64,
    /// Where predictions are made: the training grid's box.
    pub domain: Domain,
    /// The training grid.
    pub training_grid: Grid,
    /// Extra training positions around the optical axis.
    pub axis_refinement: AxisRefinement,
    /// The held-out test grid.
    pub test_grid: Grid,
    /// Training positions (grid and axis refinement) left out, by reason.
    pub training_excluded: Excluded,
    /// Test positions left out, by reason.
    pub test_excluded: Excluded,
    /// `λ*(p)`.
    pub lambda_max: FittedEigenvalue,
    /// `λs(p)`, the bound on the two small eigenvalues.
    pub lambda_small: FittedEigenvalue,
    /// The validation on the test grid.
    pub validation: Validation,
    /// The command that produced the file.
    pub command_line: String,
}

/// Most positions a calibration's training grid may have (the shipped one has 6 250; the
/// check refuses a file whose grid could not be enumerated).
pub const MAX_TRAINING_POSITIONS: usize = 10_000_000;

impl Calibration {
    /// Whether this calibration was made for `camera`; if not, why (both cameras named by size
    /// and focal length).
    ///
    /// # Errors
    /// The mismatch, as one sentence.
    pub fn check_camera(&self, camera: &Camera) -> Result<(), String> {
        if *camera == self.camera {
            return Ok(());
        }
        Err(format!(
            "the calibration was made for camera {} ({} x {}, fx {}), not this one ({} x {}, fx {})",
            self.camera_name,
            self.camera.width,
            self.camera.height,
            self.camera.fx,
            camera.width,
            camera.height,
            camera.fx,
        ))
    }

    /// The shipped calibration of the default camera at σ = 0.15 px.
    #[must_use]
    pub fn shipped() -> Self {
        Self::from_json_str(SHIPPED_JSON, SHIPPED_NAME)
            .expect("the shipped calibration is valid (checked by a unit test)")
    }

    /// The calibration of `path` (checked against `camera`), or else the one that ships for
    /// `camera`: what a service given `--calibration` and `--camera` uses.
    ///
    /// # Errors
    /// Why: the file is refused, was made for another camera, or no calibration ships for the
    /// camera (each naming the command that makes one).
    pub fn for_camera(path: Option<&Path>, camera: &Camera) -> Result<Self, String> {
        let make = "make one with `breadcrumb calibrate --camera FILE --pixel-noise SIGMA \
                    --out OUT.json` and pass --calibration OUT.json";
        match path {
            Some(path) => {
                let c = Self::from_file(path).map_err(|e| format!("--calibration: {e}"))?;
                c.check_camera(camera)
                    .map_err(|why| format!("--calibration {}: {why}: {make}", path.display()))?;
                Ok(c)
            }
            None => Self::shipped_for(camera).ok_or_else(|| {
                format!(
                    "no calibration ships for this camera ({} x {}, fx {}): {make}",
                    camera.width, camera.height, camera.fx
                )
            }),
        }
    }

    /// The shipped calibration made for `camera`, if one was (the tank camera's and the
    /// BlueROV2 camera's ship, both at σ = 0.15 px).
    #[must_use]
    pub fn shipped_for(camera: &Camera) -> Option<Self> {
        [
            (SHIPPED_JSON, SHIPPED_NAME),
            (SHIPPED_BLUEROV2_JSON, SHIPPED_BLUEROV2_NAME),
        ]
        .into_iter()
        .map(|(json, name)| {
            Self::from_json_str(json, name)
                .expect("the shipped calibrations are valid (checked by a unit test)")
        })
        .find(|c| c.camera == *camera)
    }

    /// Reads a calibration file.
    ///
    /// # Errors
    /// [`CalibrationError`] naming the file.
    pub fn from_file(path: &Path) -> Result<Self, CalibrationError> {
        // The shipped calibration is 40 KB; a grid at the size limit of its segments far less
        // than this.
        const MAX_CALIBRATION_BYTES: u64 = 16 * 1024 * 1024;
        let origin = path.display().to_string();
        let text = breadcrumb_node::files::read_limited(path, MAX_CALIBRATION_BYTES).map_err(
            |source| CalibrationError::Io {
                origin: origin.clone(),
                source,
            },
        )?;
        Self::from_json_str(&text, &origin)
    }

    /// Parses a calibration; `origin` names it in errors. The schema is checked before
    /// anything else, so a file of another version gets that message rather than a field error.
    ///
    /// # Errors
    /// [`CalibrationError`].
    pub fn from_json_str(text: &str, origin: &str) -> Result<Self, CalibrationError> {
        let parse = |e: serde_json::Error| CalibrationError::Parse {
            origin: origin.to_owned(),
            detail: e.to_string(),
        };
        let value: serde_json::Value = serde_json::from_str(text).map_err(parse)?;
        let found = value.get("schema").and_then(|s| s.as_str()).unwrap_or("");
        if found != SCHEMA {
            return Err(CalibrationError::Schema {
                origin: origin.to_owned(),
                found: if found.is_empty() {
                    "(none)".to_owned()
                } else {
                    found.to_owned()
                },
            });
        }
        let calibration: Self =
            serde_path_to_error::deserialize(value).map_err(|e| CalibrationError::Parse {
                origin: origin.to_owned(),
                detail: format!("`{}`: {}", e.path(), e.inner()),
            })?;
        calibration.check(origin)?;
        Ok(calibration)
    }

    fn check(&self, origin: &str) -> Result<(), CalibrationError> {
        let field = |field: &str, problem: String| CalibrationError::Field {
            origin: origin.to_owned(),
            field: field.to_owned(),
            problem,
        };
        self.camera
            .validate()
            .map_err(|problem| field("camera", problem))?;
        for (name, v) in [
            ("marker_side_m", self.marker_side_m),
            ("pixel_noise_px", self.pixel_noise_px),
            ("alpha_m", self.alpha_m),
            ("camera.fx", self.camera.fx),
            ("camera.fy", self.camera.fy),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(field(name, format!("must be positive and finite, is {v}")));
            }
        }
        let d = &self.domain;
        if !(d.depth_m[0] > 0.0
            && d.depth_m[0] < d.depth_m[1]
            && d.x_m[0] < d.x_m[1]
            && d.y_m[0] < d.y_m[1])
        {
            return Err(field(
                "domain",
                format!("is not a box in front of the camera: {d}"),
            ));
        }
        let g = &self.training_grid;
        if g.checked_len().is_none_or(|n| n > MAX_TRAINING_POSITIONS) {
            return Err(field(
                "training_grid.counts",
                format!(
                    "{:?} are more than {MAX_TRAINING_POSITIONS} positions",
                    g.counts
                ),
            ));
        }
        if g.counts.iter().any(|&n| n < 2)
            || d.x_m != [g.lower[0], g.upper[0]]
            || d.y_m != [g.lower[1], g.upper[1]]
            || d.depth_m != [g.lower[2], g.upper[2]]
        {
            return Err(field(
                "domain",
                format!(
                    "{d} is not the training grid's box: predictions there would be extrapolated"
                ),
            ));
        }
        let needed = spline_box(d);
        for (name, fit) in [
            ("lambda_max", &self.lambda_max),
            ("lambda_small", &self.lambda_small),
        ] {
            let s = &fit.spline;
            if s.segments.contains(&0) {
                return Err(field(name, "has a spline axis without segments".to_owned()));
            }
            let Some(need) = s.checked_len() else {
                return Err(field(
                    &format!("{name}.spline.segments"),
                    format!(
                        "{:?} need more coefficients than a usize counts",
                        s.segments
                    ),
                ));
            };
            if s.coefficients.len() != need {
                return Err(field(
                    name,
                    format!(
                        "has {} coefficients where segments {:?} need {}",
                        s.coefficients.len(),
                        s.segments,
                        s.len()
                    ),
                ));
            }
            if (0..3)
                .any(|k| s.lower[k].partial_cmp(&s.upper[k]) != Some(core::cmp::Ordering::Less))
            {
                return Err(field(name, "has an empty spline box".to_owned()));
            }
            if let Some(bad) = s
                .coefficients
                .iter()
                .find(|c| !c.is_finite() || c.abs() > 700.0)
            {
                return Err(field(
                    name,
                    format!("has a coefficient {bad}: e^{bad} would not be a finite correction"),
                ));
            }
            if (0..3).any(|k| s.lower[k] > needed.0[k] + 1e-9 || s.upper[k] < needed.1[k] - 1e-9) {
                return Err(field(
                    name,
                    "has a spline box that does not cover the domain: it would be extrapolated"
                        .to_owned(),
                ));
            }
            if let Some(b) = fit
                .safety_bands
                .iter()
                .find(|b| !(b.factor.is_finite() && b.factor >= 1.0 && b.theta_max_deg.is_finite()))
            {
                return Err(field(
                    name,
                    format!(
                        "has a safety band with factor {} up to {}°",
                        b.factor, b.theta_max_deg
                    ),
                ));
            }
            if !(fit.safety_factor.is_finite() && fit.safety_factor >= 1.0) {
                return Err(field(
                    name,
                    format!("has safety factor {}, must be >= 1", fit.safety_factor),
                ));
            }
        }
        Ok(())
    }

    /// The predictor this calibration defines.
    #[must_use]
    pub fn predictor(&self) -> Calibrated {
        Calibrated {
            view: self.marker_view(),
            calibration: self.clone(),
        }
    }

    /// The first-principles shape of `λ*` at `p` (no correction, no safety), m².
    #[must_use]
    pub fn large_shape_m2(&self, p: &Vector3<f64>) -> f64 {
        let sd = p.norm_squared() * self.pixel_noise_px
            / (core::f64::consts::SQRT_2 * self.camera.focal_px() * self.marker_side_m);
        sd * sd
    }

    /// The first-principles shape of `λs` at `p`, m².
    #[must_use]
    pub fn small_shape_m2(&self, p: &Vector3<f64>) -> f64 {
        let sd = p.norm() * self.pixel_noise_px / (2.0 * self.camera.focal_px());
        sd * sd
    }

    /// The visibility gate the simulator used: a flat marker of the calibration's side wholly
    /// in the usable image and at least [`min_marker_side_px`] across.
    #[must_use]
    pub fn marker_view(&self) -> MarkerView {
        MarkerView::new(self.camera.clone(), min_marker_side_px(self.pixel_noise_px))
    }
}

/// The smallest marker, in image pixels, that is simulated and predicted for corner noise `σ`:
/// big enough to detect ([`MIN_MARKER_SIDE_PX`]) and at least 20 σ across, below which PnP
/// answers are dominated by the noise (biased, not Gaussian) rather than described by a
/// covariance.
#[must_use]
pub fn min_marker_side_px(pixel_noise_px: f64) -> f64 {
    MIN_MARKER_SIDE_PX.max(20.0 * pixel_noise_px)
}

/// The calibrated predictor of a [`Calibration`].
#[derive(Debug, Clone)]
pub struct Calibrated {
    calibration: Calibration,
    view: MarkerView,
}

impl Calibrated {
    /// The calibration.
    #[must_use]
    pub fn calibration(&self) -> &Calibration {
        &self.calibration
    }

    /// `λ*` and `λs` before the safety factors (the bare fit), m², without domain checks.
    #[must_use]
    pub fn fitted_m2(&self, p: &Vector3<f64>) -> Eigenvalues {
        let c = &self.calibration;
        let q = spline_coordinates(p);
        Eigenvalues {
            large_m2: c.large_shape_m2(p) * c.lambda_max.spline.eval(q).exp(),
            small_m2: c.small_shape_m2(p) * c.lambda_small.spline.eval(q).exp(),
        }
    }
}

impl NoisePredictor for Calibrated {
    fn eigenvalues_m2(&self, p: &Vector3<f64>) -> Result<Eigenvalues, NoiseError> {
        let c = &self.calibration;
        c.domain.check(p)?;
        // Yaw 0, as trained: a detected marker of another yaw differs by a fraction of a pixel
        // at the image edge.
        if self.view.flat_marker_px(p, c.marker_side_m, 0.0).is_err() {
            return Err(NoiseError::OutOfView([p.x, p.y, p.z]));
        }
        let fitted = self.fitted_m2(p);
        let q = spline_coordinates(p);
        Ok(Eigenvalues {
            large_m2: fitted.large_m2 * c.lambda_max.safety_at(q),
            small_m2: fitted.small_m2 * c.lambda_small.safety_at(q),
        })
    }

    fn domain(&self) -> Domain {
        self.calibration.domain
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::NoiseModel;

    #[test]
    fn shipped_calibration_loads_and_predicts() {
        let c = Calibration::shipped();
        assert_eq!(c.schema, SCHEMA);
        assert_eq!(c.camera, Camera::default_camera());
        let bluerov = Camera::from_yaml_str(
            breadcrumb_camera_model::BLUEROV2_CAMERA_YAML,
            breadcrumb_camera_model::BLUEROV2_CAMERA_NAME,
        )
        .unwrap();
        let shipped = Calibration::shipped_for(&bluerov).unwrap();
        assert_eq!(shipped.camera_name, "bluerov2_1080p.yaml");
        assert_eq!(
            Calibration::shipped_for(&Camera::default_camera()).map(|s| s.camera_name),
            Some(c.camera_name.clone())
        );
        let mut other = bluerov.clone();
        other.fx += 1.0;
        assert!(Calibration::shipped_for(&other).is_none());
        // What a service with --camera and --calibration takes.
        let e = Calibration::for_camera(None, &other).unwrap_err();
        assert!(
            e.contains("no calibration ships") && e.contains("breadcrumb calibrate"),
            "{e}"
        );
        let dir = tempfile::tempdir().unwrap();
        let tank = dir.path().join("tank.json");
        std::fs::write(&tank, SHIPPED_JSON).unwrap();
        let e = Calibration::for_camera(Some(&tank), &bluerov).unwrap_err();
        assert!(
            e.contains("tank.json") && e.contains("was made for camera"),
            "{e}"
        );
        let picked = Calibration::for_camera(None, &bluerov).unwrap();
        assert_eq!(picked.camera, bluerov);
        assert_eq!((c.marker_side_m, c.pixel_noise_px), (0.1143, 0.15));
        assert_eq!(c.training_grid, Grid::TRAINING);
        assert_eq!(c.test_grid.len(), 5184);
        let model = NoiseModel::new(c.predictor());
        // 1 m straight below: the simulator's scatter is 6.1e-6 m² (NOTES §7: about 6e-6, the
        // authors' fit 6.8e-6), and the reading is biased 2.5 mm short there, so the second
        // moment about the truth, which the calibration bounds, is 1.26e-5 m².
        let below = model.covariance(&Vector3::new(0.0, 0.0, 1.0)).unwrap();
        let l = below.eigenvalues.large_m2;
        assert!(l > 1.26e-5 && l < 2.5e-5, "{l}");
        assert!(below.eigenvalues.small_m2 < l / 10.0, "nearly rank one");
        // Grows with range, roughly as |p|⁴.
        let near = model.covariance(&Vector3::new(0.3, 0.2, 0.8)).unwrap();
        let far = model.covariance(&Vector3::new(0.6, 0.4, 1.6)).unwrap();
        let ratio = far.eigenvalues.large_m2 / near.eigenvalues.large_m2;
        assert!(ratio > 10.0 && ratio < 22.0, "{ratio}");
    }

    #[test]
    fn calibrated_predictor_never_extrapolates() {
        let model = NoiseModel::new(Calibration::shipped().predictor());
        assert!(matches!(
            model.covariance(&Vector3::new(0.0, 0.0, 2.5)),
            Err(NoiseError::OutOfDomain { .. })
        ));
        assert!(matches!(
            model.covariance(&Vector3::new(0.0, 0.0, -1.0)),
            Err(NoiseError::BehindCamera(_))
        ));
        // Inside the box but the marker's corners leave the 1080-pixel-high image.
        assert!(matches!(
            model.covariance(&Vector3::new(0.0, 1.5, 0.25)),
            Err(NoiseError::OutOfView(_))
        ));
        assert!(matches!(
            model.covariance(&Vector3::new(f64::NAN, 0.0, 1.0)),
            Err(NoiseError::NonFinite(_))
        ));
    }

    #[test]
    fn bad_files_get_one_line_naming_the_file() {
        let e = Calibration::from_json_str(
            "{\"schema\": \"breadcrumb.noise-calibration.v0\"}",
            "c.json",
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.starts_with("c.json: schema `breadcrumb.noise-calibration.v0`"),
            "{e}"
        );
        assert!(!e.contains('\n'));
        let e = Calibration::from_json_str("[1, 2", "c.json")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("c.json: not a noise calibration"), "{e}");
        let e = Calibration::from_json_str("{}", "c.json")
            .unwrap_err()
            .to_string();
        assert!(e.contains("schema `(none)`"), "{e}");

        let mut v: serde_json::Value = serde_json::from_str(SHIPPED_JSON).unwrap();
        v["lambda_max"]["spline"]["coefficients"]
            .as_array_mut()
            .unwrap()
            .pop();
        let e = Calibration::from_json_str(&v.to_string(), "c.json")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("`lambda_max`") && e.contains("coefficients"),
            "{e}"
        );

        // The domain must be the training grid's box: a wider one would extrapolate.
        let mut v: serde_json::Value = serde_json::from_str(SHIPPED_JSON).unwrap();
        v["domain"]["depth_m"] = serde_json::json!([0.25, 50.0]);
        let e = Calibration::from_json_str(&v.to_string(), "c.json")
            .unwrap_err()
            .to_string();
        assert!(e.contains("`domain`") && e.contains("extrapolated"), "{e}");
        // A wrong type names its field.
        let mut v: serde_json::Value = serde_json::from_str(SHIPPED_JSON).unwrap();
        v["camera"]["fx"] = serde_json::json!("abc");
        let e = Calibration::from_json_str(&v.to_string(), "c.json")
            .unwrap_err()
            .to_string();
        assert!(e.contains("camera.fx"), "{e}");
        // The camera is checked as a camera file would be.
        let mut v: serde_json::Value = serde_json::from_str(SHIPPED_JSON).unwrap();
        v["camera"]["width"] = serde_json::json!(0);
        let e = Calibration::from_json_str(&v.to_string(), "c.json")
            .unwrap_err()
            .to_string();
        assert!(e.contains("`camera`") && e.contains("empty image"), "{e}");

        // Segments whose coefficient count wraps to 0 in a usize, with no coefficients: refused
        // by name (before, the empty list matched the wrapped count and `coverage` panicked).
        let mut v: serde_json::Value = serde_json::from_str(SHIPPED_JSON).unwrap();
        v["lambda_max"]["spline"]["segments"] =
            serde_json::json!([4_194_301, 4_194_301, 1_048_573]);
        v["lambda_max"]["spline"]["coefficients"] = serde_json::json!([]);
        let e = Calibration::from_json_str(&v.to_string(), "c.json")
            .unwrap_err()
            .to_string();
        assert!(e.contains("lambda_max.spline.segments"), "{e}");
        // A training grid too large to enumerate.
        let mut v: serde_json::Value = serde_json::from_str(SHIPPED_JSON).unwrap();
        v["training_grid"]["counts"] = serde_json::json!([4_294_967_296_u64, 4_294_967_296_u64, 2]);
        let e = Calibration::from_json_str(&v.to_string(), "c.json")
            .unwrap_err()
            .to_string();
        assert!(e.contains("training_grid.counts"), "{e}");

        let mut v: serde_json::Value = serde_json::from_str(SHIPPED_JSON).unwrap();
        v["pixel_noise_px"] = serde_json::json!(-0.15);
        let e = Calibration::from_json_str(&v.to_string(), "c.json")
            .unwrap_err()
            .to_string();
        assert!(e.contains("pixel_noise_px"), "{e}");

        let e = Calibration::from_file(Path::new("/nonexistent/c.json"))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("/nonexistent/c.json: cannot read"), "{e}");
    }

    #[test]
    fn grids_are_the_papers() {
        assert_eq!(Grid::TRAINING.len(), 6250);
        let test = Grid::TRAINING.midpoints();
        assert_eq!(test.counts, [24, 24, 9]);
        let train = Grid::TRAINING.positions();
        let train_values = |k: usize| -> Vec<f64> { train.iter().map(|t| t[k]).collect() };
        let axes = [train_values(0), train_values(1), train_values(2)];
        for p in test.positions() {
            // Off the grid along every axis, so off it altogether.
            for (k, values) in axes.iter().enumerate() {
                assert!(
                    values.iter().all(|t| (t - p[k]).abs() > 1e-6),
                    "{p:?} axis {k}"
                );
            }
            assert!(p.z > 0.25 && p.z < 2.0 && p.x.abs() < 1.5);
        }
    }

    #[test]
    fn spline_reproduces_a_linear_function() {
        // Uniform cubic B-splines reproduce linear functions with the coefficients at the
        // Greville abscissae, here lower + (i − 1) h; a wrong basis or index order fails this.
        let s0 = TensorSpline {
            lower: [-1.0, 0.0, 0.5],
            upper: [1.0, 3.0, 2.5],
            segments: [4, 3, 5],
            coefficients: Vec::new(),
        };
        let [n0, n1, n2] = s0.basis_counts();
        let h = [0, 1, 2].map(|k| (s0.upper[k] - s0.lower[k]) / s0.segments[k] as f64);
        let at = |k: usize, i: usize| s0.lower[k] + (i as f64 - 1.0) * h[k];
        let f = |q: [f64; 3]| 0.5 + 2.0 * q[0] - 0.7 * q[1] + 3.0 * q[2];
        let mut coefficients = Vec::new();
        for i0 in 0..n0 {
            for i1 in 0..n1 {
                for i2 in 0..n2 {
                    coefficients.push(f([at(0, i0), at(1, i1), at(2, i2)]));
                }
            }
        }
        let s = TensorSpline { coefficients, ..s0 };
        for q in [
            [-1.0, 0.0, 0.5],
            [0.33, 1.7, 1.1],
            [1.0, 3.0, 2.5],
            [-0.5, 2.2, 2.0],
        ] {
            assert!((s.eval(q) - f(q)).abs() < 1e-12, "{q:?}");
        }
    }

    #[test]
    fn spline_basis_is_a_partition_of_unity() {
        let s = TensorSpline {
            lower: [-1.0, -1.0, 0.0],
            upper: [1.0, 1.0, 2.0],
            segments: [3, 4, 2],
            coefficients: vec![1.0; 6 * 7 * 5],
        };
        for q in [
            [-1.0, -1.0, 0.0],
            [0.3, -0.7, 1.9],
            [1.0, 1.0, 2.0],
            [0.0, 0.0, 1.0],
        ] {
            let total: f64 = s.basis(q).iter().map(|(_, w)| w).sum();
            assert!((total - 1.0).abs() < 1e-12);
            assert!((s.eval(q) - 1.0).abs() < 1e-12);
        }
    }
}
