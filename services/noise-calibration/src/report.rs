//! The validation report of a calibration: figures as JSON and plots as SVG.

use std::path::{Path, PathBuf};

use breadcrumb_noise::calibration::{Calibration, Validation};
use breadcrumb_noise::{NoiseModel, NoisePredictor};
use nalgebra::Vector3;
use plotters::prelude::*;
use serde::Serialize;

use crate::calibrate::{Run, TestCase};
use crate::simulate::{NoiseStats, SimError, Simulator};

/// Why the report could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A file could not be written.
    #[error("{path}: {detail}")]
    Write {
        /// The file.
        path: String,
        /// Why.
        detail: String,
    },
    /// The sweeps' simulation failed.
    #[error(transparent)]
    Sim(#[from] SimError),
}

/// A sweep of positions, simulated for the plots.
#[derive(Debug, Clone, Serialize)]
pub struct SweepPoint {
    /// The swept coordinate (depth or x), metres.
    pub s_m: f64,
    /// Measured largest eigenvalue, m² (None where the marker was not measurable).
    pub measured_m2: Option<f64>,
    /// Predicted `λ*` with safety, m² (None out of the model's domain or view).
    pub predicted_m2: Option<f64>,
    /// The bare fit, m².
    pub fitted_m2: Option<f64>,
}

#[derive(Serialize)]
struct ReportFile<'a> {
    validation: &'a Validation,
    depth_sweep: &'a [SweepPoint],
    lateral_sweep: &'a [SweepPoint],
    cases: &'a [TestCase],
}

/// The files written.
#[derive(Debug, Clone)]
pub struct Written {
    /// All of them.
    pub files: Vec<PathBuf>,
}

fn write_err(path: &Path) -> impl Fn(String) -> ReportError + '_ {
    move |detail| ReportError::Write {
        path: path.display().to_string(),
        detail,
    }
}

fn sweep(
    sim: &Simulator,
    calibration: &Calibration,
    points: &[(f64, Vector3<f64>)],
    samples: usize,
    seed: u64,
) -> Result<Vec<SweepPoint>, SimError> {
    let predictor = calibration.predictor();
    let model = NoiseModel::new(&predictor);
    let positions: Vec<Vector3<f64>> = points.iter().map(|(_, p)| *p).collect();
    let outcomes = sim.simulate_all(&positions, samples, seed, &|| {})?;
    Ok(points
        .iter()
        .zip(outcomes)
        .map(|((s, p), o)| SweepPoint {
            s_m: *s,
            measured_m2: o.stats().map(NoiseStats::lambda_max_m2),
            predicted_m2: model.covariance(p).ok().map(|c| c.eigenvalues.large_m2),
            fitted_m2: predictor
                .eigenvalues_m2(p)
                .ok()
                .map(|_| predictor.fitted_m2(p).large_m2),
        })
        .collect())
}

fn plot_sweep(
    path: &Path,
    title: &str,
    x_label: &str,
    points: &[SweepPoint],
) -> Result<(), ReportError> {
    let err = write_err(path);
    let values: Vec<f64> = points
        .iter()
        .flat_map(|p| [p.measured_m2, p.predicted_m2])
        .flatten()
        .filter(|v| *v > 0.0)
        .collect();
    let (lo, hi) = values
        .iter()
        .fold((f64::INFINITY, 0.0_f64), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
    let (lo, hi) = if lo.is_finite() {
        (lo / 1.5, hi * 1.5)
    } else {
        (1e-8, 1e-3)
    };
    let x0 = points.first().map_or(0.0, |p| p.s_m);
    let x1 = points.last().map_or(1.0, |p| p.s_m);
    let root = SVGBackend::new(path, (800, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, (lo..hi).log_scale())
        .map_err(|e| err(e.to_string()))?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc("λ* (m²)")
        .y_label_formatter(&|v| format!("{v:.0e}"))
        .draw()
        .map_err(|e| err(e.to_string()))?;
    let line = |f: fn(&SweepPoint) -> Option<f64>| -> Vec<(f64, f64)> {
        points
            .iter()
            .filter_map(|p| f(p).map(|v| (p.s_m, v)))
            .collect()
    };
    chart
        .draw_series(LineSeries::new(
            line(|p| p.predicted_m2),
            RED.stroke_width(2),
        ))
        .map_err(|e| err(e.to_string()))?
        .label("predicted (with safety factor)")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED));
    chart
        .draw_series(LineSeries::new(line(|p| p.fitted_m2), BLUE.mix(0.6)))
        .map_err(|e| err(e.to_string()))?
        .label("fitted spline")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE));
    chart
        .draw_series(
            line(|p| p.measured_m2)
                .into_iter()
                .map(|(x, y)| Circle::new((x, y), 3, BLACK.filled())),
        )
        .map_err(|e| err(e.to_string()))?
        .label("measured (simulator)")
        .legend(|(x, y)| Circle::new((x + 10, y), 3, BLACK.filled()));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(|e| err(e.to_string()))?;
    root.present().map_err(|e| err(e.to_string()))
}

/// The paper's Fig. 5b: in the plane y = 0, the measured largest eigenvector at each training
/// position (black) against the line of sight (red), drawn as short segments.
fn plot_directions(path: &Path, run: &Run, p95_deg: f64) -> Result<(), ReportError> {
    let err = write_err(path);
    let root = SVGBackend::new(path, (800, 520)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let d = run.calibration.domain;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("Largest eigenvector (black) vs line of sight (red), y = 0; test p95 error {p95_deg:.2}°"),
            ("sans-serif", 18),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d((d.x_m[0] - 0.1)..(d.x_m[1] + 0.1), (d.depth_m[1] + 0.1)..(d.depth_m[0] - 0.15))
        .map_err(|e| err(e.to_string()))?;
    chart
        .configure_mesh()
        .x_desc("x (m)")
        .y_desc("depth z (m)")
        .draw()
        .map_err(|e| err(e.to_string()))?;
    let half = 0.05;
    let mut segments = Vec::new();
    for s in run.training.iter().filter_map(|o| o.stats()) {
        let [x, y, z] = s.position;
        if y.abs() > 1e-9 {
            continue;
        }
        let p = Vector3::from(s.position).normalize();
        let v = Vector3::from(s.largest_eigenvector);
        segments.push((
            [
                (x - half * p.x, z - half * p.z),
                (x + half * p.x, z + half * p.z),
            ],
            RED.stroke_width(3),
        ));
        segments.push((
            [
                (x - half * v.x, z - half * v.z),
                (x + half * v.x, z + half * v.z),
            ],
            BLACK.stroke_width(1),
        ));
    }
    chart
        .draw_series(
            segments
                .into_iter()
                .map(|(pts, style)| PathElement::new(pts.to_vec(), style)),
        )
        .map_err(|e| err(e.to_string()))?;
    root.present().map_err(|e| err(e.to_string()))
}

/// Writes `validation.json` (the figures, the sweeps and every test case), `lambda_depth.svg`,
/// `lambda_lateral.svg` and `directions.svg` into `dir` (created if missing).
///
/// # Errors
/// [`ReportError`].
pub fn write(
    run: &Run,
    dir: &Path,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Written, ReportError> {
    std::fs::create_dir_all(dir).map_err(|e| write_err(dir)(e.to_string()))?;
    let c = &run.calibration;
    let sim = Simulator::new(c.camera.clone(), c.marker_side_m, c.pixel_noise_px)?;
    let d = c.domain;
    let depth_points: Vec<(f64, Vector3<f64>)> = (0..=35)
        .map(|i| {
            let z = d.depth_m[0] + (d.depth_m[1] - d.depth_m[0]) * f64::from(i) / 35.0;
            (z, Vector3::new(0.0, 0.0, z))
        })
        .collect();
    let lateral_points: Vec<(f64, Vector3<f64>)> = (0..=40)
        .map(|i| {
            let x = d.x_m[0] + (d.x_m[1] - d.x_m[0]) * f64::from(i) / 40.0;
            (x, Vector3::new(x, 0.0, 1.0))
        })
        .collect();
    let total = depth_points.len() + lateral_points.len();
    progress(0, total);
    let depth = sweep(&sim, c, &depth_points, c.samples, c.seed ^ 0xd)?;
    progress(depth_points.len(), total);
    let lateral = sweep(&sim, c, &lateral_points, c.samples, c.seed ^ 0x1a)?;
    progress(total, total);
    let json_path = dir.join("validation.json");
    let json = serde_json::to_string(&ReportFile {
        validation: &c.validation,
        depth_sweep: &depth,
        lateral_sweep: &lateral,
        cases: &run.cases,
    })
    .map_err(|e| write_err(&json_path)(e.to_string()))?;
    std::fs::write(&json_path, json).map_err(|e| write_err(&json_path)(e.to_string()))?;
    let depth_svg = dir.join("lambda_depth.svg");
    plot_sweep(
        &depth_svg,
        "λ* straight below the camera (x = y = 0)",
        "depth z (m)",
        &depth,
    )?;
    let lateral_svg = dir.join("lambda_lateral.svg");
    plot_sweep(
        &lateral_svg,
        "λ* along x at depth 1 m (y = 0)",
        "x (m)",
        &lateral,
    )?;
    let directions_svg = dir.join("directions.svg");
    plot_directions(&directions_svg, run, c.validation.direction_error_deg.p95)?;
    Ok(Written {
        files: vec![json_path, depth_svg, lateral_svg, directions_svg],
    })
}
