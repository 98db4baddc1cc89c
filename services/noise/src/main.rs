//! `breadcrumb-noise`: the predicted covariance of every observation of `detector/observations`
//! from the calibration file (Algorithm 3 of the paper), published on `noise/covariances` with
//! the frame's stamp. An observation outside the calibrated domain, or not finite, is flagged
//! unusable rather than extrapolated.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use breadcrumb_camera_model::FisheyeCamera;
use breadcrumb_interfaces::process::{announce_ready, namespace_from_env, node};
use breadcrumb_interfaces::topics::{COVARIANCES, OBSERVATIONS};
use breadcrumb_interfaces::{
    ObservationCovariances, PredictedCovariance, StageSpan, Usability, monotonic_now_ns,
};
use breadcrumb_noise::{Calibration, NoiseError, NoiseModel, certainty};
use clap::Parser;
use iceoryx2::prelude::{CallbackProgression, WaitSetBuilder, ipc};
use iceoryx2::waitset::WaitSetRunResult;
use iceoryx2_bb_container::vector::Vector;
use nalgebra::Vector3;

/// The noise service.
#[derive(Debug, Parser)]
#[command(name = "breadcrumb-noise", version, about)]
struct Args {
    /// Noise calibration [default: the shipped calibration of the tank camera].
    #[arg(long, value_name = "FILE")]
    calibration: Option<PathBuf>,
    /// The camera the frames come from; refused if the calibration was made for another one.
    #[arg(long, value_name = "FILE")]
    camera: Option<PathBuf>,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let calibration = match &args.calibration {
        Some(path) => Calibration::from_file(path)
            .with_context(|| format!("--calibration {}", path.display()))?,
        None => Calibration::shipped(),
    };
    if let Some(path) = &args.camera {
        let camera = FisheyeCamera::from_file(path)
            .with_context(|| format!("--camera {}", path.display()))?;
        if camera != calibration.camera {
            bail!(
                "--calibration was made for camera {} ({} x {}, fx {}), not --camera {} ({} x {}, fx {}): recalibrate with `breadcrumb calibrate --camera {}`",
                calibration.camera_name,
                calibration.camera.width,
                calibration.camera.height,
                calibration.camera.fx,
                path.display(),
                camera.width,
                camera.height,
                camera.fx,
                path.display()
            );
        }
    }
    let alpha = calibration.alpha_m;
    let model = NoiseModel::new(calibration.predictor());

    let ns = namespace_from_env()?;
    let node = node("noise")?;
    let observations = OBSERVATIONS.subscriber(&node, &ns)?;
    let covariances = COVARIANCES.publisher(&node, &ns)?;
    let waitset = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .context("cannot create the WaitSet")?;
    let guard = waitset
        .attach_notification(observations.listener())
        .context("cannot attach the observation listener")?;
    announce_ready();
    eprintln!(
        "noise: calibration for {} (alpha {} m)",
        calibration.camera_name, alpha
    );

    let mut failure: Option<anyhow::Error> = None;
    let process = || -> Result<()> {
        observations.drain_notifications()?;
        while let Some(sample) = observations.receive()? {
            let received_ns = monotonic_now_ns();
            let mut out = ObservationCovariances {
                frame_seq: sample.frame_seq,
                source_stamp_ns: sample.source_stamp_ns,
                trace: sample.trace,
                ..ObservationCovariances::default()
            };
            for o in sample.observations.as_slice() {
                let p = Vector3::from(o.position_camera_m);
                let entry = match model.covariance(&p) {
                    Ok(pred) => PredictedCovariance {
                        id: o.id,
                        usability: Usability::Usable,
                        lambda_max_m2: pred.lambda_max_m2,
                        covariance_camera_m2: pred.covariance_m2.transpose().into(),
                        certainty: certainty(pred.lambda_max_m2, alpha),
                    },
                    Err(NoiseError::NonFinite(_) | NoiseError::BehindCamera(_)) => {
                        unusable(o.id, Usability::InvalidReading)
                    }
                    Err(_) => unusable(o.id, Usability::OutOfDomain),
                };
                // As many entries as observations: both are bounded by MAX_OBSERVATIONS.
                let _ = out.entries.push(entry);
            }
            drop(sample);
            out.trace.noise = StageSpan::since(received_ns);
            covariances.publish(out)?;
        }
        Ok(())
    };
    let result = waitset.wait_and_process(|id| {
        if id.has_event_from(&guard)
            && let Err(e) = process()
        {
            failure = Some(e);
            return CallbackProgression::Stop;
        }
        CallbackProgression::Continue
    });
    if let Some(e) = failure {
        return Err(e);
    }
    match result.context("the WaitSet failed")? {
        WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt => Ok(()),
        other => bail!("the WaitSet stopped: {other:?}"),
    }
}

fn unusable(id: u32, usability: Usability) -> PredictedCovariance {
    PredictedCovariance {
        id,
        usability,
        ..PredictedCovariance::default()
    }
}
