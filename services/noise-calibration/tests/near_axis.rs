//! The shipped calibration where the paper's test grid never looks: the optical axis, where the
//! readings are biased and, closest to the lens, IPPE's fronto-parallel ambiguity makes the
//! noise nearly isotropic. (Measured ratios predicted / measured at these points: 1.05 to 1.42,
//! and 2.5 on the axis at 0.3 m.)
#![allow(clippy::unwrap_used, missing_docs)]

use breadcrumb_noise::{Calibration, NoiseModel};
use breadcrumb_noise_calibration::Simulator;
use nalgebra::Vector3;

#[test]
fn the_bound_holds_on_the_optical_axis() {
    let c = Calibration::shipped();
    let model = NoiseModel::new(c.predictor());
    let sim = Simulator::new(c.camera.clone(), c.marker_side_m, c.pixel_noise_px).unwrap();
    for (i, z) in [0.25, 0.3, 0.5, 0.8, 1.0, 1.3, 1.7, 2.0]
        .into_iter()
        .enumerate()
    {
        for (x, y) in [(0.0, 0.0), (0.01, 0.0), (0.0, -0.03)] {
            let p = Vector3::new(x, y, z);
            let measured = sim.simulate(&p, 0.0, 3000, 77, i as u64).unwrap();
            let m = measured.stats().unwrap().second_moment_eigenvalues;
            let pred = model.covariance(&p).unwrap();
            // 3000 samples: the measured eigenvalues carry about 3 % sampling error.
            assert!(
                pred.lambda_max_m2 >= 0.97 * m[2],
                "{p:?}: predicted {:.3e} < measured {:.3e}",
                pred.lambda_max_m2,
                m[2]
            );
            assert!(
                pred.lambda_max_m2 <= 4.0 * m[2],
                "{p:?}: predicted {:.3e} far above measured {:.3e}",
                pred.lambda_max_m2,
                m[2]
            );
        }
    }
}
