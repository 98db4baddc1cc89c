//! `breadcrumb simulate-noise`, `breadcrumb calibrate` and `breadcrumb calibration show`.

use std::path::{Path, PathBuf};
use std::time::Duration;

use breadcrumb_camera_model::{Camera, DEFAULT_CAMERA_NAME};
use breadcrumb_noise::calibration::{SHIPPED_NAME, Validation};
use breadcrumb_noise::{Calibration, DEFAULT_ALPHA_M, DEFAULT_MARKER_SIDE_M};
use breadcrumb_noise_calibration::calibrate::{self, DEFAULT_SAMPLES, Settings, Stage};
use breadcrumb_noise_calibration::{Outcome, SimError, Simulator, report};
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::Vector3;
use serde_json::{Value, json};

use crate::args;
use crate::failure::Failure;

/// The simulated camera and marker.
#[derive(Debug, Args)]
pub(crate) struct SimArgs {
    /// Camera calibration (the authors' YAML, or ROS / OpenCV camera_info); default: the
    /// shipped tank calibration.
    #[arg(long, value_name = "FILE")]
    camera: Option<PathBuf>,
    /// Marker side, metres.
    #[arg(long, value_name = "S", default_value_t = DEFAULT_MARKER_SIDE_M, allow_hyphen_values = true,
          value_parser = args::small_length_m)]
    marker_size: f64,
    /// Corner noise, pixels (one standard deviation per coordinate).
    #[arg(long, value_name = "SIGMA", required = true, allow_hyphen_values = true,
          value_parser = args::pixels)]
    pixel_noise: f64,
    /// Random seed.
    #[arg(long, value_name = "K", default_value_t = 1)]
    seed: u64,
}

impl SimArgs {
    fn camera(&self) -> Result<(Camera, String), Failure> {
        match &self.camera {
            Some(path) => {
                let cam = Camera::from_file(path).map_err(|e| Failure::bad("--camera", e))?;
                let name = path.file_name().map_or_else(
                    || path.display().to_string(),
                    |n| n.to_string_lossy().into_owned(),
                );
                Ok((cam, name))
            }
            None => Ok((Camera::default_camera(), DEFAULT_CAMERA_NAME.to_owned())),
        }
    }
}

/// Arguments of `breadcrumb simulate-noise`.
#[derive(Debug, Args)]
pub(crate) struct SimulateArgs {
    #[command(flatten)]
    sim: SimArgs,
    /// The marker centre in the camera frame, X,Y,Z metres (Z is depth, positive).
    #[arg(long, value_name = "X,Y,Z", required = true, allow_hyphen_values = true,
          value_parser = args::xyz)]
    at: [f64; 3],
    /// The marker's turn about the optical axis, degrees.
    #[arg(long, value_name = "DEG", default_value_t = 0.0, allow_hyphen_values = true,
          value_parser = args::finite)]
    yaw: f64,
    /// Noisy samples to draw.
    #[arg(long, value_name = "N", required = true, value_parser = clap::value_parser!(u32).range(2..=10_000_000))]
    samples: u32,
}

fn sim_failure(e: SimError) -> Failure {
    match e {
        SimError::BehindCamera(_) => Failure::bad("--at", e),
        SimError::InvalidParameter {
            name: "pixel noise",
            ..
        } => Failure::bad("--pixel-noise", e),
        SimError::InvalidParameter {
            name: "marker size",
            ..
        } => Failure::bad("--marker-size", e),
        other => Failure::Run(other.to_string()),
    }
}

/// Runs `breadcrumb simulate-noise`.
pub(crate) fn run_simulate(a: &SimulateArgs) -> Result<Value, Failure> {
    let (camera, _) = a.sim.camera()?;
    let sim = Simulator::new(camera, a.sim.marker_size, a.sim.pixel_noise).map_err(sim_failure)?;
    let p = Vector3::from(a.at);
    let outcome = sim
        .simulate(&p, a.yaw.to_radians(), a.samples as usize, a.sim.seed, 0)
        .map_err(sim_failure)?;
    let fmt = |v: [f64; 3]| format!("({:.4}, {:.4}, {:.4})", v[0], v[1], v[2]);
    match outcome {
        Outcome::Measured(s) => {
            let mut out = json!({
                "position": s.position,
                "mean": s.mean,
                "covariance": s.covariance,
                "eigenvalues": s.eigenvalues,
                "largest_eigenvector": s.largest_eigenvector,
                "angle_deg": s.angle_deg,
            });
            if s.failed_samples > 0 {
                out["failed_samples"] = json!(s.failed_samples);
            }
            Ok(out)
        }
        Outcome::OutsideImage {
            position,
            corner_px,
        } => Err(Failure::Run(format!(
            "simulate-noise: a marker at {} m has a corner outside the {} x {} image (pixel ({:.1}, {:.1}))",
            fmt(position),
            sim.camera().width,
            sim.camera().height,
            corner_px[0],
            corner_px[1]
        ))),
        Outcome::PastUsableAngle {
            position,
            corner_px,
        } => Err(Failure::Run(format!(
            "simulate-noise: a marker at {} m has a corner (pixel ({:.1}, {:.1})) past the lens model's usable angle (OpenCV's fisheye undistortion stops at θd = 90°, and the model must not fold)",
            fmt(position),
            corner_px[0],
            corner_px[1]
        ))),
        Outcome::TooSmall { position, side_px } => Err(Failure::Run(format!(
            "simulate-noise: a marker at {} m is only {side_px:.1} px across; it must be at least {:.1} px (10 px to be detected, 20 σ to be measured)",
            fmt(position),
            breadcrumb_noise::calibration::min_marker_side_px(a.sim.pixel_noise)
        ))),
        Outcome::PnpFailed {
            position,
            failed_samples,
        } => Err(Failure::Run(format!(
            "simulate-noise: PnP found no pose for {failed_samples} of {} samples at {} m",
            a.samples,
            fmt(position)
        ))),
    }
}

/// Arguments of `breadcrumb calibrate`.
#[derive(Debug, Args)]
pub(crate) struct CalibrateArgs {
    #[command(flatten)]
    sim: SimArgs,
    /// Where to write the calibration (JSON).
    #[arg(long, value_name = "FILE", required = true)]
    out: PathBuf,
    /// Where to write the validation report (validation.json and SVG plots).
    #[arg(long, value_name = "DIR")]
    report_dir: Option<PathBuf>,
    /// Noisy samples per position.
    #[arg(long, value_name = "N", default_value_t = DEFAULT_SAMPLES as u32,
          value_parser = clap::value_parser!(u32).range(10..=1_000_000))]
    samples: u32,
    /// Acceptance radius α for the validation's C*, metres.
    #[arg(long, value_name = "A", default_value_t = DEFAULT_ALPHA_M, allow_hyphen_values = true,
          value_parser = args::small_length_m)]
    alpha: f64,
}

/// The validation summary printed by `calibrate` and `calibration show`.
pub(crate) fn summary(v: &Validation) -> Value {
    json!({
        "conservative_fraction": v.conservative_fraction,
        "worst_shortfall": v.worst_shortfall,
        "direction_error_deg": {
            "median": v.direction_error_deg.median,
            "p95": v.direction_error_deg.p95,
            "max": v.direction_error_deg.max,
        },
        "tightness_median": v.tightness_median,
        "seconds": v.seconds,
    })
}

/// Runs `breadcrumb calibrate`.
pub(crate) fn run_calibrate(a: &CalibrateArgs) -> Result<Value, Failure> {
    let (camera, camera_name) = a.sim.camera()?;
    // Refuse unwritable destinations before minutes of work.
    crate::files::check_writable(&a.out).map_err(|why| Failure::bad("--out", why))?;
    if let Some(dir) = &a.report_dir {
        std::fs::create_dir_all(dir)
            .map_err(|e| Failure::bad("--report-dir", format!("{}: {e}", dir.display())))?;
    }
    let mut settings = Settings::new(camera, &camera_name, a.sim.marker_size, a.sim.pixel_noise);
    settings.samples = a.samples as usize;
    settings.seed = a.sim.seed;
    settings.alpha_m = a.alpha;
    settings.command_line = command_line();
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template("{msg:>24} [{bar:40}] {pos}/{len} ({eta})")
            .expect("the template is valid")
            .progress_chars("=> "),
    );
    bar.enable_steady_tick(Duration::from_millis(250));
    let progress = |stage: Stage, done: usize, total: usize| {
        let msg = match stage {
            Stage::Training => "simulating training grid",
            Stage::Test => "simulating test grid",
            Stage::Sweeps => "simulating sweeps",
            Stage::Fitting => "fitting",
            Stage::WholeDomain => "simulating whole domain",
        };
        if bar.length() != Some(total as u64) || bar.message() != msg {
            bar.set_length(total as u64);
            bar.set_message(msg);
        }
        bar.set_position(done as u64);
    };
    let run = calibrate::calibrate(&settings, &progress).map_err(|e| match e {
        calibrate::CalibrateError::Sim(s) => sim_failure(s),
        other => Failure::Run(format!("calibrate: {other}")),
    })?;
    let text = serde_json::to_string_pretty(&run.calibration).expect("plain data serializes");
    // Never write a file that would not load back (a non-finite figure, say).
    Calibration::from_json_str(&text, &a.out.display().to_string()).map_err(|e| {
        Failure::Run(format!(
            "calibrate: the result is not a valid calibration: {e}"
        ))
    })?;
    crate::files::write_atomic(&a.out, &text)
        .map_err(|e| Failure::Run(format!("calibrate: {}: {e}", a.out.display())))?;
    if let Some(dir) = &a.report_dir {
        bar.set_message("simulating sweeps");
        let sweep_progress = |done: usize, total: usize| progress(Stage::Sweeps, done, total);
        report::write(&run, dir, &sweep_progress).map_err(|e| {
            Failure::Run(format!(
                "calibrate: the calibration is written to {}, but the report failed: {e}",
                a.out.display()
            ))
        })?;
    }
    bar.finish_and_clear();
    Ok(summary(&run.calibration.validation))
}

fn command_line() -> String {
    std::iter::once("breadcrumb".to_owned())
        .chain(std::env::args().skip(1))
        .map(|a| {
            if a.contains(char::is_whitespace) {
                format!("'{a}'")
            } else {
                a
            }
        })
        .collect::<Vec<_>>()
        .join(" ")
}

/// `breadcrumb calibration ...`.
#[derive(Debug, Subcommand)]
pub(crate) enum CalibrationCommand {
    /// Print the validation summary of a calibration file (default: the shipped one).
    Show {
        /// The calibration file.
        file: Option<PathBuf>,
    },
}

/// Loads `--calibration FILE` or the shipped calibration.
pub(crate) fn load_calibration(
    path: Option<&Path>,
    arg: &str,
) -> Result<(Calibration, String), Failure> {
    match path {
        Some(p) => Calibration::from_file(p)
            .map(|c| (c, p.display().to_string()))
            .map_err(|e| Failure::bad(arg, e)),
        None => Ok((Calibration::shipped(), SHIPPED_NAME.to_owned())),
    }
}

/// Runs `breadcrumb calibration show`.
pub(crate) fn run_calibration(c: &CalibrationCommand) -> Result<Value, Failure> {
    match c {
        CalibrationCommand::Show { file } => {
            let (calibration, _) = load_calibration(file.as_deref(), "FILE")?;
            Ok(summary(&calibration.validation))
        }
    }
}
