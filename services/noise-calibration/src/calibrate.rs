//! The calibration: simulate the training and test grids, fit `λ*(p)` and `λs(p)`, validate on
//! the test grid.

use std::time::Instant;

use breadcrumb_camera_model::FisheyeCamera;
use breadcrumb_fusion::fuse_covariances;
use breadcrumb_noise::calibration::{
    Calibration, DirectionError, Excluded, FittedEigenvalue, Grid, SCHEMA, TensorSpline,
    TwoWorstFusion, Validation, spline_coordinates,
};
use breadcrumb_noise::{Domain, certainty, lambda_max};
use nalgebra::{Matrix3, Vector3};
use serde::Serialize;

use crate::fit::{self, FitError, FitSettings, Point, quantile};
use crate::simulate::{NoiseStats, Outcome, SimError, Simulator};

/// Why a calibration failed.
#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    /// The simulator refused.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// A fit failed.
    #[error("fitting {which}: {source}")]
    Fit {
        /// `lambda_max` or `lambda_small`.
        which: &'static str,
        /// Why.
        source: FitError,
    },
    /// A setting is unusable.
    #[error("{0}")]
    Settings(String),
}

/// Everything a calibration run needs.
#[derive(Debug, Clone)]
pub struct Settings {
    /// The camera.
    pub camera: FisheyeCamera,
    /// Where it came from, for the file.
    pub camera_name: String,
    /// Marker side, metres.
    pub marker_side_m: f64,
    /// Corner noise, pixels.
    pub pixel_noise_px: f64,
    /// α for the validation's `C*`, metres.
    pub alpha_m: f64,
    /// Samples per position.
    pub samples: usize,
    /// Random seed.
    pub seed: u64,
    /// Training grid.
    pub training: Grid,
    /// Test grid.
    pub test: Grid,
    /// Spline segments for `λ*` along (θx, θy, depth).
    pub segments_large: [usize; 3],
    /// Spline segments for `λs`.
    pub segments_small: [usize; 3],
    /// Quantile of held-out ratios that sets the safety factors.
    pub safety_quantile: f64,
    /// The command line, recorded in the file.
    pub command_line: String,
}

impl Settings {
    /// The paper's grids and this crate's fitted defaults for a camera, marker side and σ.
    #[must_use]
    pub fn new(
        camera: FisheyeCamera,
        camera_name: &str,
        marker_side_m: f64,
        pixel_noise_px: f64,
    ) -> Self {
        Self {
            camera,
            camera_name: camera_name.to_owned(),
            marker_side_m,
            pixel_noise_px,
            alpha_m: breadcrumb_noise::DEFAULT_ALPHA_M,
            samples: DEFAULT_SAMPLES,
            seed: 1,
            training: Grid::TRAINING,
            test: Grid::TRAINING.midpoints(),
            segments_large: [10, 10, 4],
            segments_small: [6, 6, 3],
            safety_quantile: 0.995,
            command_line: String::new(),
        }
    }
}

/// Default samples per position: enough that the sample `λ*` is within about 4 % (one
/// standard deviation, `√(2 / N)`), and a full calibration fits in three minutes on two cores.
pub const DEFAULT_SAMPLES: usize = 1000;

/// Which stage a progress report is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// Simulating the training grid.
    Training,
    /// Simulating the test grid.
    Test,
    /// Simulating the report's sweeps.
    Sweeps,
    /// Fitting.
    Fitting,
}

/// One test position compared.
#[derive(Debug, Clone, Serialize)]
pub struct TestCase {
    /// Position, camera frame, metres.
    pub position: [f64; 3],
    /// Measured largest eigenvalue, m².
    pub measured_lambda_m2: f64,
    /// Predicted largest eigenvalue (with safety), m².
    pub predicted_lambda_m2: f64,
    /// Measured middle eigenvalue, m².
    pub measured_small_m2: f64,
    /// Predicted `λs` (with safety), m².
    pub predicted_small_m2: f64,
    /// `C*` of the measured covariance.
    pub measured_cstar: f64,
    /// `C*` of the prediction.
    pub predicted_cstar: f64,
    /// Angle of the measured largest eigenvector off the line of sight, degrees.
    pub direction_error_deg: f64,
    #[serde(skip)]
    measured_covariance: Matrix3<f64>,
    #[serde(skip)]
    predicted_covariance: Matrix3<f64>,
}

/// A finished calibration with its data, for the report.
#[derive(Debug, Clone)]
pub struct Run {
    /// The calibration file's content.
    pub calibration: Calibration,
    /// Simulator outcomes on the training grid.
    pub training: Vec<Outcome>,
    /// Simulator outcomes on the test grid.
    pub test: Vec<Outcome>,
    /// The test comparisons.
    pub cases: Vec<TestCase>,
}

fn excluded(outcomes: &[Outcome]) -> Excluded {
    let mut e = Excluded::default();
    for o in outcomes {
        match o {
            Outcome::OutsideImage { .. } => e.outside_image += 1,
            Outcome::BeyondUndistortion { .. } => e.beyond_undistortion += 1,
            Outcome::PnpFailed { .. } => e.pnp_failed += 1,
            Outcome::Measured(s) if s.failed_samples > 0 => e.pnp_failed += 1,
            Outcome::Measured(_) => {}
        }
    }
    e
}

/// Positions usable for fitting or testing: measured, no sample lost.
fn usable(outcomes: &[Outcome]) -> impl Iterator<Item = &NoiseStats> {
    outcomes
        .iter()
        .filter_map(Outcome::stats)
        .filter(|s| s.failed_samples == 0)
}

fn template(domain: &Domain, segments: [usize; 3]) -> TensorSpline {
    // θ off axis reaches atan(|(x, y)|max / zmin) in the box; the spline's box covers it.
    let lateral = domain.x_m[1]
        .abs()
        .max(domain.x_m[0].abs())
        .hypot(domain.y_m[1].abs().max(domain.y_m[0].abs()));
    let theta_max = lateral
        .atan2(domain.depth_m[0])
        .min(core::f64::consts::FRAC_PI_2);
    TensorSpline {
        lower: [-theta_max, -theta_max, domain.depth_m[0]],
        upper: [theta_max, theta_max, domain.depth_m[1]],
        segments,
        coefficients: Vec::new(),
    }
}

/// Runs the calibration. `progress(stage, done, total)` is called as work finishes.
///
/// # Errors
/// [`CalibrateError`].
pub fn calibrate(
    settings: &Settings,
    progress: &(dyn Fn(Stage, usize, usize) + Sync),
) -> Result<Run, CalibrateError> {
    let start = Instant::now();
    if settings.samples < 10 {
        return Err(CalibrateError::Settings(format!(
            "samples = {}: need at least 10 per position for a covariance",
            settings.samples
        )));
    }
    let sim = Simulator::new(
        settings.camera.clone(),
        settings.marker_side_m,
        settings.pixel_noise_px,
    )?;
    let run_grid =
        |stage: Stage, grid: &Grid, stream_base: u64| -> Result<Vec<Outcome>, SimError> {
            let positions = grid.positions();
            let total = positions.len();
            let done = std::sync::atomic::AtomicUsize::new(0);
            let tick = || {
                let d = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                progress(stage, d, total);
            };
            let seed = settings.seed ^ stream_base;
            sim.simulate_all(&positions, settings.samples, seed, &tick)
        };
    let training = run_grid(Stage::Training, &settings.training, 0)?;
    let test = run_grid(Stage::Test, &settings.test, 0x7e57_0000_0000_0000)?;
    progress(Stage::Fitting, 0, 2);

    let domain = Domain {
        x_m: [settings.training.lower[0], settings.training.upper[0]],
        y_m: [settings.training.lower[1], settings.training.upper[1]],
        depth_m: [settings.training.lower[2], settings.training.upper[2]],
    };
    let mut calibration = Calibration {
        schema: SCHEMA.to_owned(),
        camera_name: settings.camera_name.clone(),
        camera: settings.camera.clone(),
        marker_side_m: settings.marker_side_m,
        pixel_noise_px: settings.pixel_noise_px,
        alpha_m: settings.alpha_m,
        samples: settings.samples,
        seed: settings.seed,
        domain,
        training_grid: settings.training,
        test_grid: settings.test,
        training_excluded: excluded(&training),
        test_excluded: excluded(&test),
        lambda_max: placeholder(),
        lambda_small: placeholder(),
        validation: empty_validation(),
        command_line: settings.command_line.clone(),
    };
    let fit_one = |which: &'static str,
                   segments: [usize; 3],
                   target: &dyn Fn(&NoiseStats, &Vector3<f64>) -> f64|
     -> Result<FittedEigenvalue, CalibrateError> {
        let points: Vec<Point> = usable(&training)
            .map(|s| {
                let p = Vector3::from(s.position);
                Point {
                    q: spline_coordinates(&p),
                    y: target(s, &p),
                }
            })
            .collect();
        let fit_settings = FitSettings {
            template: template(&domain, segments),
            smoothing_candidates: vec![1e-5, 1e-4, 1e-3, 1e-2, 1e-1, 1.0],
            folds: 5,
            safety_quantile: settings.safety_quantile,
            seed: settings.seed,
        };
        fit::fit(&fit_settings, &points).map_err(|source| CalibrateError::Fit { which, source })
    };
    let shapes = calibration.clone();
    calibration.lambda_max = fit_one("lambda_max", settings.segments_large, &|s, p| {
        (s.eigenvalues[2] / shapes.large_shape_m2(p)).ln()
    })?;
    progress(Stage::Fitting, 1, 2);
    calibration.lambda_small = fit_one("lambda_small", settings.segments_small, &|s, p| {
        (s.eigenvalues[1] / shapes.small_shape_m2(p)).ln()
    })?;
    progress(Stage::Fitting, 2, 2);

    let cases = compare(&calibration, &test);
    calibration.validation = validate(&cases, settings.alpha_m, start.elapsed().as_secs_f64());
    Ok(Run {
        calibration,
        training,
        test,
        cases,
    })
}

fn placeholder() -> FittedEigenvalue {
    FittedEigenvalue {
        spline: TensorSpline {
            lower: [0.0; 3],
            upper: [1.0; 3],
            segments: [1; 3],
            coefficients: vec![0.0; 64],
        },
        safety_factor: 1.0,
        smoothing: 0.0,
        safety_quantile: 0.0,
        holdout_rms_log: 0.0,
    }
}

fn empty_validation() -> Validation {
    Validation {
        conservative_fraction: f64::NAN,
        lambda_conservative_fraction: f64::NAN,
        worst_shortfall: f64::NAN,
        direction_error_deg: DirectionError {
            median: f64::NAN,
            p95: f64::NAN,
            max: f64::NAN,
        },
        tightness_median: f64::NAN,
        small_bound_fraction: f64::NAN,
        two_worst_fusion: TwoWorstFusion {
            positions: [[f64::NAN; 3]; 2],
            measured_lambda_m2: f64::NAN,
            predicted_lambda_m2: f64::NAN,
            measured_cstar: f64::NAN,
            predicted_cstar: f64::NAN,
            conservative: false,
        },
        test_positions: 0,
        seconds: 0.0,
    }
}

/// Compares the calibration's predictions with measured test outcomes.
#[must_use]
pub fn compare(calibration: &Calibration, outcomes: &[Outcome]) -> Vec<TestCase> {
    let model = breadcrumb_noise::NoiseModel::new(calibration.predictor());
    usable(outcomes)
        .filter_map(|s| {
            let p = Vector3::from(s.position);
            let pred = model.covariance(&p).ok()?;
            let measured = Matrix3::from_fn(|r, c| s.covariance[r][c]);
            Some(TestCase {
                position: s.position,
                measured_lambda_m2: s.eigenvalues[2],
                predicted_lambda_m2: pred.lambda_max_m2,
                measured_small_m2: s.eigenvalues[1],
                predicted_small_m2: pred.eigenvalues.small_m2,
                measured_cstar: certainty(s.eigenvalues[2], calibration.alpha_m),
                predicted_cstar: certainty(pred.lambda_max_m2, calibration.alpha_m),
                direction_error_deg: s.angle_deg,
                measured_covariance: measured,
                predicted_covariance: pred.covariance_m2,
            })
        })
        .collect()
}

/// The validation figures of a set of test comparisons.
#[must_use]
pub fn validate(cases: &[TestCase], alpha_m: f64, seconds: f64) -> Validation {
    let n = cases.len().max(1) as f64;
    let conservative = cases
        .iter()
        .filter(|c| c.predicted_cstar <= c.measured_cstar)
        .count();
    let lambda_conservative = cases
        .iter()
        .filter(|c| c.predicted_lambda_m2 >= c.measured_lambda_m2)
        .count();
    let shortfall =
        |c: &TestCase| ((c.predicted_cstar - c.measured_cstar) / c.predicted_cstar).max(0.0);
    let worst_shortfall = cases.iter().map(shortfall).fold(0.0, f64::max);
    let angles: Vec<f64> = cases.iter().map(|c| c.direction_error_deg).collect();
    let tightness: Vec<f64> = cases
        .iter()
        .map(|c| c.predicted_lambda_m2 / c.measured_lambda_m2)
        .collect();
    let small_ok = cases
        .iter()
        .filter(|c| c.predicted_small_m2 >= c.measured_small_m2)
        .count();
    // The paper's test: the two worst over-predictions of C* (predicted C* furthest above the
    // measured; ties, as where both saturate at 1, broken by the measured / predicted λ ratio),
    // fused both ways.
    let mut worst: Vec<&TestCase> = cases.iter().collect();
    let key = |c: &TestCase| {
        (
            c.predicted_cstar - c.measured_cstar,
            c.measured_lambda_m2 / c.predicted_lambda_m2,
        )
    };
    worst.sort_by(|a, b| {
        let (ka, kb) = (key(a), key(b));
        kb.0.total_cmp(&ka.0).then(kb.1.total_cmp(&ka.1))
    });
    let two_worst_fusion = match worst.as_slice() {
        [a, b, ..] => {
            let fused = |m: [Matrix3<f64>; 2]| {
                fuse_covariances(&m)
                    .ok()
                    .and_then(|s| lambda_max(&s).ok())
                    .unwrap_or(f64::NAN)
            };
            let measured_lambda_m2 = fused([a.measured_covariance, b.measured_covariance]);
            let predicted_lambda_m2 = fused([a.predicted_covariance, b.predicted_covariance]);
            let measured_cstar = certainty(measured_lambda_m2, alpha_m);
            let predicted_cstar = certainty(predicted_lambda_m2, alpha_m);
            TwoWorstFusion {
                positions: [a.position, b.position],
                measured_lambda_m2,
                predicted_lambda_m2,
                measured_cstar,
                predicted_cstar,
                conservative: predicted_lambda_m2 >= measured_lambda_m2,
            }
        }
        _ => empty_validation().two_worst_fusion,
    };
    Validation {
        conservative_fraction: conservative as f64 / n,
        lambda_conservative_fraction: lambda_conservative as f64 / n,
        worst_shortfall,
        direction_error_deg: DirectionError {
            median: quantile(&angles, 0.5),
            p95: quantile(&angles, 0.95),
            max: angles.iter().copied().fold(0.0, f64::max),
        },
        tightness_median: quantile(&tightness, 0.5),
        small_bound_fraction: small_ok as f64 / n,
        two_worst_fusion,
        test_positions: cases.len(),
        seconds,
    }
}
