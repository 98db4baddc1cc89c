//! The calibration: simulate the training and test grids, fit `λ*(p)` and `λs(p)`, validate on
//! the test grid.

use std::time::Instant;

use breadcrumb_camera_model::Camera;
use breadcrumb_fusion::fuse_covariances;
use breadcrumb_noise::calibration::{
    AxisRefinement, Calibration, DirectionError, Excluded, FittedEigenvalue, Grid, SCHEMA,
    TensorSpline, TwoWorstFusion, Validation, WholeDomain, spline_box, spline_coordinates,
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
    pub camera: Camera,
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
    /// Extra training positions around the optical axis.
    pub axis_refinement: AxisRefinement,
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
    pub fn new(camera: Camera, camera_name: &str, marker_side_m: f64, pixel_noise_px: f64) -> Self {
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
            axis_refinement: AxisRefinement::standard(),
            segments_large: [16, 16, 4],
            segments_small: [10, 10, 3],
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
    /// Simulating the whole-domain check.
    WholeDomain,
}

/// The random streams of the test grid's positions start here (the training grid's at 0).
pub const TEST_STREAMS: u64 = 0x7e57_0000_0000_0000;
/// The random streams of the whole-domain check start here.
pub const WHOLE_DOMAIN_STREAMS: u64 = 0x0d0a_0000_0000_0000;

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
            Outcome::PastUsableAngle { .. } => e.past_usable_angle += 1,
            Outcome::TooSmall { .. } => e.too_small += 1,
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
    let (lower, upper) = spline_box(domain);
    TensorSpline {
        lower,
        upper,
        segments,
        coefficients: Vec::new(),
    }
}

/// Positions for the whole-domain check: `n` seeded uniform positions in the box and 36 on the
/// optical axis, which the paper's test grid never reaches.
#[must_use]
pub fn whole_domain_positions(domain: &Domain, n: usize, seed: u64) -> Vec<Vector3<f64>> {
    use rand::{RngExt, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x000d_0a11);
    let mut out: Vec<Vector3<f64>> = (0..n)
        .map(|_| {
            Vector3::new(
                rng.random_range(domain.x_m[0]..=domain.x_m[1]),
                rng.random_range(domain.y_m[0]..=domain.y_m[1]),
                rng.random_range(domain.depth_m[0]..=domain.depth_m[1]),
            )
        })
        .collect();
    let [z0, z1] = domain.depth_m;
    out.extend((0..36).map(|i| Vector3::new(0.0, 0.0, z0 + (z1 - z0) * f64::from(i) / 35.0)));
    out
}

/// Bands of the angle off axis, degrees, with their own safety factors: near the axis the
/// reading's bias (and, closest to the lens, IPPE's fronto-parallel ambiguity) makes bumps a few
/// degrees wide, narrower than the spline's knots.
pub const SAFETY_BAND_EDGES_DEG: [f64; 6] = [1.0, 4.0, 10.0, 25.0, 50.0, 90.0];
/// Depth bands, metres, splitting each angle band (the last one ends past any domain).
pub const SAFETY_BAND_EDGES_DEPTH_M: [f64; 2] = [0.5, 1000.0];

/// Random positions of the whole-domain check (plus the axis).
pub const WHOLE_DOMAIN_POSITIONS: usize = 1000;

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
    let run_grid = |stage: Stage,
                    positions: &[Vector3<f64>],
                    stream_base: u64|
     -> Result<Vec<Outcome>, SimError> {
        let total = positions.len();
        let done = std::sync::atomic::AtomicUsize::new(0);
        let tick = || {
            let d = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            progress(stage, d, total);
        };
        let seed = settings.seed ^ stream_base;
        sim.simulate_all(positions, settings.samples, seed, &tick)
    };
    let box_domain = Domain {
        x_m: [settings.training.lower[0], settings.training.upper[0]],
        y_m: [settings.training.lower[1], settings.training.upper[1]],
        depth_m: [settings.training.lower[2], settings.training.upper[2]],
    };
    let mut training_positions = settings.training.positions();
    training_positions.extend(settings.axis_refinement.positions(&box_domain));
    let training = run_grid(Stage::Training, &training_positions, 0)?;
    let test = run_grid(Stage::Test, &settings.test.positions(), TEST_STREAMS)?;
    progress(Stage::Fitting, 0, 2);

    let domain = box_domain;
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
        axis_refinement: settings.axis_refinement.clone(),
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
            safety_band_edges_deg: SAFETY_BAND_EDGES_DEG.to_vec(),
            safety_band_edges_depth_m: SAFETY_BAND_EDGES_DEPTH_M.to_vec(),
        };
        fit::fit(&fit_settings, &points).map_err(|source| CalibrateError::Fit { which, source })
    };
    let shapes = calibration.clone();
    calibration.lambda_max = fit_one("lambda_max", settings.segments_large, &|s, p| {
        (s.second_moment_eigenvalues[2] / shapes.large_shape_m2(p)).ln()
    })?;
    progress(Stage::Fitting, 1, 2);
    calibration.lambda_small = fit_one("lambda_small", settings.segments_small, &|s, p| {
        (s.second_moment_eigenvalues[1] / shapes.small_shape_m2(p)).ln()
    })?;
    progress(Stage::Fitting, 2, 2);

    let cases = compare(&calibration, &test);
    if cases.len() < 2 {
        return Err(CalibrateError::Settings(format!(
            "only {} test positions could be measured: nothing to validate against",
            cases.len()
        )));
    }
    let whole_positions = whole_domain_positions(&domain, WHOLE_DOMAIN_POSITIONS, settings.seed);
    let whole = run_grid(Stage::WholeDomain, &whole_positions, WHOLE_DOMAIN_STREAMS)?;
    let whole_domain = whole_domain_check(&calibration, &whole);
    calibration.validation = validate(&cases, settings.alpha_m, start.elapsed().as_secs_f64());
    calibration.validation.whole_domain = whole_domain;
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
        safety_bands: Vec::new(),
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
        whole_domain: WholeDomain {
            positions: 0,
            out_of_view: 0,
            conservative_fraction: f64::NAN,
            lambda_conservative_fraction: f64::NAN,
            worst_lambda_shortfall: f64::NAN,
            worst_position: None,
            tightness_median: f64::NAN,
        },
        test_positions: 0,
        seconds: 0.0,
    }
}

/// The whole-domain check of a calibration against simulated outcomes (second moments about the
/// truth).
#[must_use]
pub fn whole_domain_check(calibration: &Calibration, outcomes: &[Outcome]) -> WholeDomain {
    let model = breadcrumb_noise::NoiseModel::new(calibration.predictor());
    let mut ratios = Vec::new();
    let (mut conservative, mut lambda_conservative, mut out_of_view) = (0, 0, 0);
    let (mut worst, mut worst_position) = (0.0_f64, None);
    for o in outcomes {
        let Some(s) = o.stats().filter(|s| s.failed_samples == 0) else {
            out_of_view += 1;
            continue;
        };
        let p = Vector3::from(s.position);
        let Ok(pred) = model.covariance(&p) else {
            out_of_view += 1;
            continue;
        };
        let measured = s.second_moment_eigenvalues[2];
        let ratio = pred.lambda_max_m2 / measured;
        ratios.push(ratio);
        if certainty(pred.lambda_max_m2, calibration.alpha_m)
            <= certainty(measured, calibration.alpha_m)
        {
            conservative += 1;
        }
        if ratio >= 1.0 {
            lambda_conservative += 1;
        } else if 1.0 - ratio > worst {
            worst = 1.0 - ratio;
            worst_position = Some(s.position);
        }
    }
    let n = ratios.len().max(1) as f64;
    WholeDomain {
        positions: ratios.len(),
        out_of_view,
        conservative_fraction: f64::from(conservative) / n,
        lambda_conservative_fraction: f64::from(lambda_conservative) / n,
        worst_lambda_shortfall: worst,
        worst_position,
        tightness_median: quantile(&ratios, 0.5),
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
        whole_domain: empty_validation().whole_domain,
        test_positions: cases.len(),
        seconds,
    }
}
