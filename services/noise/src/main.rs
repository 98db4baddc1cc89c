//! `breadcrumb-noise`: the predicted covariance of every observation of `detector/observations`
//! from the calibration file (Algorithm 3 of the paper), published on `noise/covariances` with
//! the frame's stamp ([`breadcrumb_noise::covariances_of`]).

use std::path::PathBuf;

use breadcrumb_interfaces::StageSpan;
use breadcrumb_interfaces::monotonic_now_ns;
use breadcrumb_interfaces::topics::{COVARIANCES, OBSERVATIONS};
use breadcrumb_node::args::CameraArg;
use breadcrumb_node::{Node, Transport};
use breadcrumb_noise::{Calibration, NoiseModel, covariances_of};

/// The noise service.
#[derive(Debug, clap::Parser)]
#[command(name = "breadcrumb-noise", version, about)]
struct Args {
    /// Noise calibration [default: the shipped calibration of the camera: the tank camera's
    /// or the BlueROV2 camera's].
    #[arg(long, value_name = "FILE")]
    calibration: Option<PathBuf>,
    /// The camera the frames come from; refused if the calibration was made for another one.
    #[command(flatten)]
    camera: CameraArg,
}

fn main() -> std::process::ExitCode {
    breadcrumb_node::main("noise", wiring)
}

#[expect(clippy::needless_pass_by_value)] // the shape breadcrumb_node::main calls
fn wiring<S: Transport>(args: Args, node: &mut Node<S>) -> anyhow::Result<()> {
    let camera = args.camera.camera();
    let calibration = Calibration::for_camera(args.calibration.as_deref(), &camera)
        .map_err(anyhow::Error::msg)?;
    let alpha = calibration.alpha_m;
    let model = NoiseModel::new(calibration.predictor());
    let observations = node.input(&OBSERVATIONS)?;
    let covariances = node.output(&COVARIANCES)?;
    node.ready();
    tracing::info!(
        "calibration for {} (alpha {alpha} m)",
        calibration.camera_name
    );
    node.run(&[&observations], &[], |_, _| {
        while let Some(frame) = observations.receive()? {
            let received_ns = monotonic_now_ns();
            let mut out = covariances_of(&model, alpha, &frame);
            drop(frame);
            out.trace.noise = StageSpan::since(received_ns);
            covariances.publish(out)?;
        }
        Ok(())
    })
}

#[cfg(test)]
#[path = "wiring_tests.rs"]
mod wiring_tests;
