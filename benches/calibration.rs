//! One full noise calibration at the default settings (the paper's grids, 1000 samples per
//! position), timed once; prints the time and the validation figures as JSON
//! (target: at most 3 minutes on this 2-core machine).
//!
//! `cargo bench -p breadcrumb-benches --bench calibration`

use std::time::Instant;

use breadcrumb_camera_model::{Camera, DEFAULT_CAMERA_NAME};
use breadcrumb_noise::{DEFAULT_MARKER_SIDE_M, DEFAULT_PIXEL_NOISE_PX};
use breadcrumb_noise_calibration::calibrate::{Settings, calibrate};

fn main() {
    // `cargo bench` passes `--bench`; a filter that does not name this bench skips it, as
    // criterion's benches do.
    let filters: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    if !filters.is_empty() && !filters.iter().any(|f| "calibration".contains(f.as_str())) {
        return;
    }
    let settings = Settings::new(
        Camera::default_camera(),
        DEFAULT_CAMERA_NAME,
        DEFAULT_MARKER_SIDE_M,
        DEFAULT_PIXEL_NOISE_PX,
    );
    let threads = rayon::current_num_threads();
    let start = Instant::now();
    let run = calibrate(&settings, &|_, _, _| {}).expect("the default calibration runs");
    let seconds = start.elapsed().as_secs_f64();
    let v = &run.calibration.validation;
    println!(
        "{}",
        serde_json::json!({
            "bench": "calibration",
            "threads": threads,
            "samples_per_position": settings.samples,
            "positions": settings.training.len()
                + run.calibration.axis_refinement.positions(&run.calibration.domain).len()
                + settings.test.len()
                + v.whole_domain.positions
                + v.whole_domain.out_of_view,
            "seconds": seconds,
            "conservative_fraction": v.conservative_fraction,
            "lambda_conservative_fraction": v.lambda_conservative_fraction,
            "worst_shortfall": v.worst_shortfall,
            "direction_error_deg_p95": v.direction_error_deg.p95,
            "tightness_median": v.tightness_median,
        })
    );
}
