//! Noise characterization of a fiducial marker seen through the vehicle's fisheye: the
//! simulator (OpenCV), the fit of the calibrated noise model, and its validation.

pub mod calibrate;
pub use breadcrumb_detector::pose as cv;
pub mod fit;
pub mod report;
pub mod simulate;

pub use simulate::{NoiseStats, Outcome, SimError, Simulator};
