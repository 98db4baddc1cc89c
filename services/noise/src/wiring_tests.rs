//! The wiring of `main.rs` on a thread of the test, over `local::Service`: what comes out of
//! `noise/covariances` for a frame on `detector/observations`.

use std::time::Duration;

use breadcrumb_interfaces::topics::{COVARIANCES, Delivery, OBSERVATIONS};
use breadcrumb_interfaces::{MarkerObservation, MarkerObservations, Usability};
use breadcrumb_node::args::CameraArg;
use breadcrumb_node::testing::{InProcess, wait_for};
use breadcrumb_noise::{Calibration, NoiseModel, covariances_of};
use iceoryx2_bb_container::vector::Vector as _;

use super::{Args, wiring};

const WITHIN: Duration = Duration::from_secs(10);

fn observation(id: u32, position_camera_m: [f64; 3]) -> MarkerObservation {
    MarkerObservation {
        id,
        position_camera_m,
        orientation_camera: [1.0, 0.0, 0.0, 0.0],
        ..MarkerObservation::default()
    }
}

#[test]
fn each_frame_gets_the_models_covariances_with_its_stamp_and_a_noise_span() -> anyhow::Result<()> {
    let args = Args {
        calibration: None,
        camera: CameraArg {
            file: None,
            mount: None,
        },
    };
    let node = InProcess::start("noise", args, wiring)?;
    let peer = node.peer()?;
    let frames = OBSERVATIONS.publisher(&peer, node.namespace())?;
    let out = COVARIANCES.subscriber(&peer, node.namespace())?;

    let mut frame = MarkerObservations {
        frame_seq: 41,
        source_stamp_ns: 123_456_789,
        ..MarkerObservations::default()
    };
    for o in [
        observation(3, [0.1, -0.05, 1.2]),
        observation(4, [f64::NAN, 0.0, 1.0]),
        observation(5, [0.0, 0.0, -1.0]),
    ] {
        frame.observations.push(o).expect("room for three");
    }
    frames.publish(frame.clone())?;
    let got = wait_for("covariances", WITHIN, || {
        Ok(out.receive()?.map(Delivery::valid).transpose()?)
    })?;

    let calibration = Calibration::shipped();
    let model = NoiseModel::new(calibration.predictor());
    let mut want = covariances_of(&model, calibration.alpha_m, &frame);
    assert!(got.trace.noise.done_ns >= got.trace.noise.received_ns);
    assert!(
        got.trace.noise.received_ns > 0,
        "the noise stage's span is stamped"
    );
    want.trace.noise = got.trace.noise;
    assert_eq!(got, want);
    let usability: Vec<_> = got.entries.iter().map(|e| e.usability).collect();
    assert_eq!(
        usability,
        [
            Usability::Usable,
            Usability::InvalidReading,
            Usability::InvalidReading
        ]
    );
    node.stop()
}
