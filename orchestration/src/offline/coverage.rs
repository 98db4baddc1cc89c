//! `breadcrumb coverage` and `breadcrumb coverage-radius`: queries of the noise model.

use std::path::PathBuf;

use breadcrumb_camera_model::Camera;
use breadcrumb_fusion::{PlacedMarker, downward_camera, flat_marker_in_image, predict_view};
use breadcrumb_noise::{
    CoverageLimit, DEFAULT_ALPHA_M, DEFAULT_MARKER_SIDE_M, DEFAULT_PIXEL_NOISE_PX,
    DEFAULT_REQUIRED_CERTAINTY, DEFAULT_STANDOFF_M, FirstPrinciples, NoiseError, NoiseModel,
    NoisePredictor, coverage_limit, coverage_radius,
};
use clap::Args;
use nalgebra::{Matrix3, Vector3};
use serde::Serialize;
use serde_json::Value;

use crate::args::{self, MarkerSpec};
use crate::failure::Failure;

/// The noise model's parameters, shared by the queries.
#[derive(Debug, Args)]
pub(crate) struct ModelArgs {
    /// Noise calibration (from `breadcrumb calibrate`); default: the shipped calibration of the
    /// tank camera at 0.15 px. It fixes the camera, the marker size and the pixel noise.
    #[arg(long, value_name = "FILE", conflicts_with = "first_principles")]
    calibration: Option<PathBuf>,
    /// Use the analytic first-principles model instead of a calibration (for a camera or σ
    /// without one).
    #[arg(long)]
    first_principles: bool,
    /// Camera calibration (YAML); with a noise calibration it must be the calibration's camera.
    #[arg(long, value_name = "FILE")]
    camera: Option<PathBuf>,
    /// Marker side, metres [default: the calibration's, or 0.1143].
    #[arg(long, value_name = "S", allow_hyphen_values = true, value_parser = args::small_length_m)]
    marker_size: Option<f64>,
    /// Corner noise, pixels (one standard deviation) [default: the calibration's, or 0.15].
    #[arg(long, value_name = "SIGMA", allow_hyphen_values = true, value_parser = args::pixels)]
    pixel_noise: Option<f64>,
    /// Acceptance radius α of Eq. 1, metres.
    #[arg(long, value_name = "A", default_value_t = DEFAULT_ALPHA_M, allow_hyphen_values = true,
          value_parser = args::small_length_m)]
    alpha: f64,
}

/// The loaded model and what it was made for.
pub(crate) struct LoadedModel {
    pub(crate) camera: Camera,
    pub(crate) marker_side_m: f64,
    pub(crate) model: NoiseModel<Box<dyn NoisePredictor>>,
}

impl ModelArgs {
    pub(crate) fn load(&self) -> Result<LoadedModel, Failure> {
        let camera = match &self.camera {
            Some(path) => Some(Camera::from_file(path).map_err(|e| Failure::bad("--camera", e))?),
            None => None,
        };
        if self.first_principles {
            let camera = camera.unwrap_or_else(Camera::default_camera);
            let side = self.marker_size.unwrap_or(DEFAULT_MARKER_SIDE_M);
            let sigma = self.pixel_noise.unwrap_or(DEFAULT_PIXEL_NOISE_PX);
            let predictor = FirstPrinciples::new(camera.focal_px(), side, sigma).map_err(|e| {
                let arg = match &e {
                    NoiseError::InvalidParameter {
                        name: "marker size",
                        ..
                    } => "--marker-size",
                    NoiseError::InvalidParameter {
                        name: "pixel noise",
                        ..
                    } => "--pixel-noise",
                    _ => "--camera",
                };
                Failure::bad(arg, e)
            })?;
            return Ok(LoadedModel {
                camera,
                marker_side_m: side,
                model: NoiseModel::new(Box::new(predictor)),
            });
        }
        let (calibration, name) =
            crate::offline::noise::load_calibration(self.calibration.as_deref(), "--calibration")?;
        let mismatch = |arg: &str, what: String| {
            Failure::bad(
                arg,
                format!(
                    "{what} differs from the calibration's ({name}); calibrate for it with \
                     `breadcrumb calibrate` or pass --first-principles"
                ),
            )
        };
        if let Some(c) = &camera
            && *c != calibration.camera
        {
            return Err(mismatch("--camera", "the camera".to_owned()));
        }
        if let Some(s) = self.marker_size
            && (s - calibration.marker_side_m).abs() > 1e-12
        {
            return Err(mismatch(
                "--marker-size",
                format!("{s} m (calibrated for {} m)", calibration.marker_side_m),
            ));
        }
        if let Some(s) = self.pixel_noise
            && (s - calibration.pixel_noise_px).abs() > 1e-12
        {
            return Err(mismatch(
                "--pixel-noise",
                format!("{s} px (calibrated for {} px)", calibration.pixel_noise_px),
            ));
        }
        Ok(LoadedModel {
            camera: calibration.camera.clone(),
            marker_side_m: calibration.marker_side_m,
            model: NoiseModel::new(Box::new(calibration.predictor())),
        })
    }
}

/// Arguments of `breadcrumb coverage`.
#[derive(Debug, Args)]
pub(crate) struct CoverageArgs {
    /// A marker: `ID:X,Y,Z[:YAW]`, world position in metres (z up) and heading in degrees; repeat.
    #[arg(long = "marker", value_name = "ID:X,Y,Z[:YAW]", required = true,
          allow_hyphen_values = true, value_parser = args::marker_spec)]
    markers: Vec<MarkerSpec>,
    /// World position of the downward-looking camera, X,Y,Z metres.
    #[arg(long, value_name = "X,Y,Z", allow_hyphen_values = true, value_parser = args::xyz)]
    at: [f64; 3],
    /// Heading of the camera about world z, degrees.
    #[arg(long, value_name = "DEG", default_value_t = 0.0, allow_hyphen_values = true,
          value_parser = args::finite)]
    yaw: f64,
    #[command(flatten)]
    model: ModelArgs,
}

#[derive(Serialize)]
struct MarkerOut {
    id: u32,
    relative_position: [f64; 3],
    sigma: Option<[[f64; 3]; 3]>,
    lambda_max: Option<f64>,
    cstar: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    unusable: Option<String>,
}

#[derive(Serialize)]
struct FusedOut {
    sigma: Option<[[f64; 3]; 3]>,
    cstar: f64,
}

#[derive(Serialize)]
struct CoverageOut {
    markers: Vec<MarkerOut>,
    fused: FusedOut,
}

fn rows(m: &Matrix3<f64>) -> [[f64; 3]; 3] {
    [0, 1, 2].map(|r| [0, 1, 2].map(|c| m[(r, c)] + 0.0))
}

/// Runs `breadcrumb coverage`.
pub(crate) fn run(a: &CoverageArgs) -> Result<Value, Failure> {
    for (i, m) in a.markers.iter().enumerate() {
        if a.markers[..i].iter().any(|o| o.id == m.id) {
            return Err(Failure::bad(
                "--marker",
                format!("marker id {} is given twice", m.id),
            ));
        }
        if let Some(o) = a.markers[..i].iter().find(|o| o.position == m.position) {
            return Err(Failure::bad(
                "--marker",
                format!("markers {} and {} rest at the same position", o.id, m.id),
            ));
        }
    }
    let LoadedModel {
        camera,
        marker_side_m,
        model,
    } = a.model.load()?;
    let placed: Vec<PlacedMarker> = a
        .markers
        .iter()
        .map(|m| PlacedMarker {
            id: m.id,
            position_world_m: Vector3::from(m.position),
            yaw_rad: m.yaw_deg.to_radians(),
        })
        .collect();
    let view = predict_view(
        &model,
        &camera,
        &Vector3::from(a.at),
        &downward_camera(a.yaw.to_radians()),
        &placed,
        marker_side_m,
        a.model.alpha,
    )
    .map_err(|e| Failure::Run(format!("coverage: {e}")))?;
    let markers = view
        .markers
        .iter()
        .map(|v| {
            // `+ 0.0` turns a negative zero into zero.
            let relative_position = [0, 1, 2].map(|k| v.relative_position_m[k] + 0.0);
            match &v.prediction {
                Ok(p) => MarkerOut {
                    id: v.id,
                    relative_position,
                    sigma: Some(rows(&p.covariance_world_m2)),
                    lambda_max: Some(p.lambda_max_m2),
                    cstar: p.certainty,
                    unusable: None,
                },
                Err(why) => MarkerOut {
                    id: v.id,
                    relative_position,
                    sigma: None,
                    lambda_max: None,
                    cstar: 0.0,
                    unusable: Some(why.to_string()),
                },
            }
        })
        .collect();
    let fused = match view.fused {
        Some((sigma, cstar)) => FusedOut {
            sigma: Some(rows(&sigma)),
            cstar,
        },
        None => FusedOut {
            sigma: None,
            cstar: 0.0,
        },
    };
    Ok(serde_json::to_value(CoverageOut { markers, fused }).expect("plain numbers serialize"))
}

/// Arguments of `breadcrumb coverage-radius`.
#[derive(Debug, Args)]
pub(crate) struct RadiusArgs {
    /// Height of the camera above the marker, metres.
    #[arg(long, value_name = "H", default_value_t = DEFAULT_STANDOFF_M, allow_hyphen_values = true,
          value_parser = args::small_length_m)]
    standoff: f64,
    /// Certainty one marker must give, strictly between 0 and 1.
    #[arg(long, value_name = "C", default_value_t = DEFAULT_REQUIRED_CERTAINTY, allow_hyphen_values = true,
          value_parser = args::certainty)]
    certainty: f64,
    #[command(flatten)]
    model: ModelArgs,
}

#[derive(Serialize)]
struct RadiusOut {
    standoff: f64,
    certainty: f64,
    alpha: f64,
    radius: f64,
    limited_by: CoverageLimit,
}

/// Runs `breadcrumb coverage-radius`.
pub(crate) fn run_radius(a: &RadiusArgs) -> Result<Value, Failure> {
    let LoadedModel {
        camera,
        marker_side_m,
        model,
    } = a.model.load()?;
    let in_view = |p: &Vector3<f64>| flat_marker_in_image(&camera, p, marker_side_m);
    let radius = coverage_radius(&model, a.standoff, a.certainty, a.model.alpha, in_view)
        .map_err(|e| Failure::Run(format!("coverage-radius: {e}")))?;
    let limited_by = coverage_limit(
        &model,
        a.standoff,
        a.certainty,
        a.model.alpha,
        in_view,
        radius,
    );
    Ok(serde_json::to_value(RadiusOut {
        standoff: a.standoff,
        certainty: a.certainty,
        alpha: a.model.alpha,
        radius,
        limited_by,
    })
    .expect("plain numbers serialize"))
}
