//! The noise simulator (Sec. IV and V-C of the paper): how a flat marker's position reading
//! scatters when its corners carry pixel noise.

use breadcrumb_camera_model::{
    Camera, MIN_MARKER_SIDE_PX, MarkerView, ViewProblem, flat_marker_corners,
};
use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;
use serde::Serialize;

use crate::cv::{CvCamera, CvError, SquareSolver};

/// Samples per independent random stream. Streams are fixed by `(seed, position, chunk)`, so a
/// result does not depend on the number of threads.
const CHUNK: usize = 256;

/// Why the simulator refused to run.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A parameter is out of range.
    #[error("{name} must be {expected}, got {value}")]
    InvalidParameter {
        /// The parameter.
        name: &'static str,
        /// What it must be.
        expected: &'static str,
        /// What it was.
        value: f64,
    },
    /// The marker's position is not in front of the camera.
    #[error("position ({:.4}, {:.4}, {:.4}) m is behind the camera (depth must be > 0)", .0[0], .0[1], .0[2])]
    BehindCamera([f64; 3]),
    /// OpenCV raised an exception.
    #[error(transparent)]
    OpenCv(#[from] CvError),
}

/// The simulated scene: camera, marker and noise.
#[derive(Debug, Clone)]
pub struct Simulator {
    camera: Camera,
    view: MarkerView,
    marker_side_m: f64,
    pixel_noise_px: f64,
}

/// The smallest marker, in image pixels, the simulator measures for corner noise `σ`: a marker
/// must be big enough to detect ([`MIN_MARKER_SIDE_PX`]) and at least 20 σ across, or PnP
/// answers are dominated by the noise (biased, not Gaussian) rather than described by a
/// covariance.
#[must_use]
pub fn min_marker_side_px(pixel_noise_px: f64) -> f64 {
    MIN_MARKER_SIDE_PX.max(20.0 * pixel_noise_px)
}

/// The sample statistics of one position.
#[derive(Debug, Clone, Serialize)]
pub struct NoiseStats {
    /// The marker centre's true position, camera frame, metres.
    pub position: [f64; 3],
    /// Mean of the recovered positions, metres.
    pub mean: [f64; 3],
    /// Sample covariance of the recovered positions, m² (row-major).
    pub covariance: [[f64; 3]; 3],
    /// Its eigenvalues, ascending, m².
    pub eigenvalues: [f64; 3],
    /// Unit eigenvector of the largest eigenvalue, oriented away from the camera (`· p >= 0`).
    pub largest_eigenvector: [f64; 3],
    /// Angle between that eigenvector and the line of sight `p`, degrees.
    pub angle_deg: f64,
    /// Second moment of the recovered positions about the truth, `E[(t − p)(t − p)ᵀ]`, m²:
    /// the covariance plus the bias `b bᵀ`. `C*` is about the distance from the truth, so this is
    /// what the calibration bounds.
    pub second_moment: [[f64; 3]; 3],
    /// Its eigenvalues, ascending, m².
    pub second_moment_eigenvalues: [f64; 3],
    /// Samples whose pose was recovered (the statistics use these).
    pub samples: usize,
    /// Samples where PnP found no pose.
    pub failed_samples: usize,
}

impl NoiseStats {
    /// Largest eigenvalue `λ*`, m².
    #[must_use]
    pub fn lambda_max_m2(&self) -> f64 {
        self.eigenvalues[2]
    }
}

/// What the simulator found at one position.
#[derive(Debug, Clone, Serialize)]
#[serde(tag = "status", rename_all = "snake_case")]
#[allow(
    clippy::large_enum_variant,
    reason = "most outcomes are measurements; boxing them would add an allocation per position to save a few hundred bytes on the rare refusals"
)]
pub enum Outcome {
    /// Every sample gave a pose (or all but `failed_samples`, reported in the statistics).
    Measured(NoiseStats),
    /// A noise-free corner falls outside the image: no detector would see the whole marker.
    OutsideImage {
        /// The position, metres.
        position: [f64; 3],
        /// The first corner outside, pixels (NaN when it does not project at all).
        corner_px: [f64; 2],
    },
    /// A corner lies past the lens model's usable angle: where OpenCV's fisheye undistortion
    /// clamps the distorted angle θd to π/2, or where the model folds back; the pipeline under
    /// test would misread it.
    PastUsableAngle {
        /// The position, metres.
        position: [f64; 3],
        /// The first such corner, pixels.
        corner_px: [f64; 2],
    },
    /// The marker is too small in the image to be detected, or to be measured above the noise
    /// (see [`min_marker_side_px`]).
    TooSmall {
        /// The position, metres.
        position: [f64; 3],
        /// Its shortest side in the image, pixels.
        side_px: f64,
    },
    /// Fewer than two samples gave a pose: no covariance can be formed.
    PnpFailed {
        /// The position, metres.
        position: [f64; 3],
        /// Samples that failed.
        failed_samples: usize,
    },
}

impl Outcome {
    /// The statistics, when measured.
    #[must_use]
    pub fn stats(&self) -> Option<&NoiseStats> {
        match self {
            Self::Measured(s) => Some(s),
            _ => None,
        }
    }
}

/// Running sums of deviations from the true position (small numbers: no cancellation).
#[derive(Default, Clone, Copy)]
struct Sums {
    n: usize,
    failed: usize,
    sum: Vector3<f64>,
    outer: Matrix3<f64>,
}

impl Sums {
    fn merge(self, o: Self) -> Self {
        Self {
            n: self.n + o.n,
            failed: self.failed + o.failed,
            sum: self.sum + o.sum,
            outer: self.outer + o.outer,
        }
    }
}

impl Simulator {
    /// A simulator for `camera`, markers of side `marker_side_m` and i.i.d. Gaussian corner noise
    /// of `pixel_noise_px` (one standard deviation per pixel coordinate).
    ///
    /// # Errors
    /// [`SimError::InvalidParameter`] for a side or σ that is not positive and finite.
    pub fn new(camera: Camera, marker_side_m: f64, pixel_noise_px: f64) -> Result<Self, SimError> {
        for (name, value) in [
            ("marker size", marker_side_m),
            ("pixel noise", pixel_noise_px),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(SimError::InvalidParameter {
                    name,
                    expected: "positive and finite",
                    value,
                });
            }
        }
        Ok(Self {
            view: MarkerView::new(camera.clone(), min_marker_side_px(pixel_noise_px)),
            camera,
            marker_side_m,
            pixel_noise_px,
        })
    }

    /// The camera.
    #[must_use]
    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// Marker side, metres.
    #[must_use]
    pub fn marker_side_m(&self) -> f64 {
        self.marker_side_m
    }

    /// Corner noise, pixels.
    #[must_use]
    pub fn pixel_noise_px(&self) -> f64 {
        self.pixel_noise_px
    }

    /// The marker's four corners in the camera frame for its centre at `p` (camera frame),
    /// lying parallel to the image plane and facing the camera, turned by `yaw_rad` about the
    /// optical axis ([`flat_marker_corners`]).
    #[must_use]
    pub fn corners(&self, p: &Vector3<f64>, yaw_rad: f64) -> [Vector3<f64>; 4] {
        flat_marker_corners(p, self.marker_side_m, yaw_rad)
    }

    /// The noise-free corner pixels, or why the marker cannot be simulated there.
    fn clean_corners(&self, p: &Vector3<f64>, yaw_rad: f64) -> Result<[[f64; 2]; 4], ViewProblem> {
        self.view.corners_px(&self.corners(p, yaw_rad))
    }

    /// Simulates `samples` readings of a marker at `p` (camera frame, metres; yaw about the
    /// optical axis in radians). `stream` selects an independent random stream for the same
    /// `seed` (the grid passes the position's index). Runs on the rayon pool.
    ///
    /// # Errors
    /// [`SimError`] for a bad parameter, a position not in front of the camera, or an OpenCV
    /// exception.
    pub fn simulate(
        &self,
        p: &Vector3<f64>,
        yaw_rad: f64,
        samples: usize,
        seed: u64,
        stream: u64,
    ) -> Result<Outcome, SimError> {
        let position = [p.x, p.y, p.z];
        if !p.iter().all(|v| v.is_finite()) || !yaw_rad.is_finite() {
            return Err(SimError::InvalidParameter {
                name: "position",
                expected: "finite",
                value: p
                    .iter()
                    .chain([yaw_rad].iter())
                    .copied()
                    .find(|v| !v.is_finite())
                    .unwrap_or(f64::NAN),
            });
        }
        if p.z <= 0.0 {
            return Err(SimError::BehindCamera(position));
        }
        if samples < 2 {
            return Err(SimError::InvalidParameter {
                name: "samples",
                expected: "at least 2",
                value: samples as f64,
            });
        }
        let clean = match self.clean_corners(p, yaw_rad) {
            Ok(c) => c,
            Err(ViewProblem::OutsideImage(corner_px)) => {
                return Ok(Outcome::OutsideImage {
                    position,
                    corner_px,
                });
            }
            Err(ViewProblem::BehindCamera) => {
                return Ok(Outcome::OutsideImage {
                    position,
                    corner_px: [f64::NAN; 2],
                });
            }
            Err(ViewProblem::PastUsableAngle(corner_px)) => {
                return Ok(Outcome::PastUsableAngle {
                    position,
                    corner_px,
                });
            }
            Err(ViewProblem::TooSmall(side_px)) => {
                return Ok(Outcome::TooSmall { position, side_px });
            }
        };
        let chunks = samples.div_ceil(CHUNK);
        // Chunk sums are collected in order and added in order, so the floating-point result
        // does not depend on how rayon scheduled the chunks.
        let parts: Vec<Sums> = (0..chunks)
            .into_par_iter()
            .map(|chunk| {
                let n = CHUNK.min(samples - chunk * CHUNK);
                self.run_chunk(p, &clean, n, rng_for(seed, stream, chunk as u64))
            })
            .collect::<Result<_, _>>()?;
        let sums = parts.into_iter().fold(Sums::default(), Sums::merge);
        if sums.n < 2 {
            return Ok(Outcome::PnpFailed {
                position,
                failed_samples: sums.failed,
            });
        }
        Ok(Outcome::Measured(stats(p, &sums)))
    }

    fn run_chunk(
        &self,
        p: &Vector3<f64>,
        clean: &[[f64; 2]; 4],
        n: usize,
        mut rng: ChaCha8Rng,
    ) -> Result<Sums, SimError> {
        let cv = CvCamera::new(&self.camera)?;
        let mut solver = SquareSolver::new(self.marker_side_m)?;
        let mut sums = Sums::default();
        for _ in 0..n {
            let mut noisy = *clean;
            for px in &mut noisy {
                for coord in px.iter_mut() {
                    let z: f64 = StandardNormal.sample(&mut rng);
                    *coord += self.pixel_noise_px * z;
                }
            }
            match solver.solve(&cv, &noisy)? {
                Some(t) => {
                    let d = t - p;
                    sums.n += 1;
                    sums.sum += d;
                    sums.outer += d * d.transpose();
                }
                None => sums.failed += 1,
            }
        }
        Ok(sums)
    }

    /// Simulates every position of `positions` (yaw 0), in parallel; position `i` uses stream
    /// `i`. `progress` is called once per finished position.
    ///
    /// # Errors
    /// The first [`SimError`] met.
    pub fn simulate_all(
        &self,
        positions: &[Vector3<f64>],
        samples: usize,
        seed: u64,
        progress: &(dyn Fn() + Sync),
    ) -> Result<Vec<Outcome>, SimError> {
        positions
            .par_iter()
            .enumerate()
            .map(|(i, p)| {
                let out = self.simulate(p, 0.0, samples, seed, i as u64);
                progress();
                out
            })
            .collect()
    }
}

/// An independent stream for `(seed, stream, chunk)`.
fn rng_for(seed: u64, stream: u64, chunk: u64) -> ChaCha8Rng {
    let mut key = [0u8; 32];
    key[..8].copy_from_slice(&seed.to_le_bytes());
    key[8..16].copy_from_slice(&stream.to_le_bytes());
    key[16..24].copy_from_slice(b"brdcrumb");
    let mut rng = ChaCha8Rng::from_seed(key);
    rng.set_stream(chunk);
    rng
}

fn stats(p: &Vector3<f64>, s: &Sums) -> NoiseStats {
    let n = s.n as f64;
    let mean_dev = s.sum / n;
    let cov = (s.outer - mean_dev * mean_dev.transpose() * n) / (n - 1.0);
    let cov = 0.5 * (cov + cov.transpose());
    let (eigenvalues, largest) = ascending_eigen(&cov);
    let moment = s.outer / n;
    let moment = 0.5 * (moment + moment.transpose());
    let (second_moment_eigenvalues, _) = ascending_eigen(&moment);
    let mut v = largest;
    if v.dot(p) < 0.0 {
        v = -v;
    }
    let angle_deg = v.angle(p).to_degrees();
    let mean = p + mean_dev;
    NoiseStats {
        position: [p.x, p.y, p.z],
        mean: [mean.x, mean.y, mean.z],
        covariance: [0, 1, 2].map(|r| [0, 1, 2].map(|c| cov[(r, c)])),
        eigenvalues,
        second_moment: [0, 1, 2].map(|r| [0, 1, 2].map(|c| moment[(r, c)])),
        second_moment_eigenvalues,
        largest_eigenvector: [v.x, v.y, v.z],
        angle_deg,
        samples: s.n,
        failed_samples: s.failed,
    }
}

/// Eigenvalues ascending and the unit eigenvector of the largest.
#[must_use]
pub fn ascending_eigen(m: &Matrix3<f64>) -> ([f64; 3], Vector3<f64>) {
    let eig = SymmetricEigen::new(*m);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let values = order.map(|i| eig.eigenvalues[i]);
    let v = eig.eigenvectors.column(order[2]).normalize();
    (values, v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cv::CvCamera;

    fn sim() -> Simulator {
        Simulator::new(Camera::default_camera(), 0.1143, 0.15).unwrap()
    }

    #[test]
    fn same_seed_same_numbers_whatever_the_thread_count() {
        let s = sim();
        let p = Vector3::new(0.3, -0.2, 1.0);
        let run = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| s.simulate(&p, 0.0, 700, 9, 3).unwrap())
        };
        let (a, b) = (run(1), run(3));
        let (a, b) = (a.stats().unwrap(), b.stats().unwrap());
        assert_eq!(a.covariance, b.covariance);
        assert_eq!(a.samples, 700);
        let other = s.simulate(&p, 0.0, 700, 9, 4).unwrap();
        assert_ne!(
            other.stats().unwrap().covariance,
            a.covariance,
            "streams differ"
        );
    }

    /// The sampled covariance against first-order propagation of the pixel noise through the
    /// same OpenCV pipeline, `Σ ≈ σ² J Jᵀ` with `J` the Jacobian of the recovered position with
    /// respect to the eight corner coordinates (central differences): an independent check of
    /// the sampling, the noise model and the statistics.
    #[test]
    fn sampled_covariance_matches_linear_propagation() {
        let s = sim();
        let p = Vector3::new(0.3, -0.2, 1.0);
        let clean = match s.clean_corners(&p, 0.0) {
            Ok(c) => c,
            Err(_) => panic!("in view"),
        };
        let cv = CvCamera::new(s.camera()).unwrap();
        let mut solver = SquareSolver::new(s.marker_side_m()).unwrap();
        let h = 1e-3;
        let mut j = nalgebra::SMatrix::<f64, 3, 8>::zeros();
        for k in 0..8 {
            let mut plus = clean;
            let mut minus = clean;
            plus[k / 2][k % 2] += h;
            minus[k / 2][k % 2] -= h;
            let a = solver.solve(&cv, &plus).unwrap().unwrap();
            let b = solver.solve(&cv, &minus).unwrap().unwrap();
            j.set_column(k, &((a - b) / (2.0 * h)));
        }
        let linear = j * j.transpose() * (0.15 * 0.15);
        let (lin_eig, lin_v) = ascending_eigen(&linear);
        let sampled = s.simulate(&p, 0.0, 6000, 2, 0).unwrap();
        let st = sampled.stats().unwrap();
        let ratio = st.eigenvalues[2] / lin_eig[2];
        // Sampling error of λ* at 6000 samples is about 2 %.
        assert!((ratio - 1.0).abs() < 0.08, "sampled / linear λ* = {ratio}");
        let v = Vector3::from(st.largest_eigenvector);
        assert!(v.dot(&lin_v).abs() > 0.999, "same direction");
        // And the recovered positions are centred on the truth to well within one σ.
        let bias = (Vector3::from(st.mean) - p).norm();
        assert!(bias < 0.5 * st.eigenvalues[2].sqrt(), "bias {bias}");
    }

    #[test]
    fn unusable_positions_are_reported_not_dropped() {
        let s = sim();
        let out = s
            .simulate(&Vector3::new(0.0, 1.5, 0.25), 0.0, 100, 1, 0)
            .unwrap();
        assert!(matches!(out, Outcome::OutsideImage { .. }), "{out:?}");
        assert!(matches!(
            s.simulate(&Vector3::new(0.0, 0.0, -1.0), 0.0, 100, 1, 0),
            Err(SimError::BehindCamera(_))
        ));
        assert!(
            s.simulate(&Vector3::new(f64::NAN, 0.0, 1.0), 0.0, 100, 1, 0)
                .is_err()
        );
        assert!(
            s.simulate(&Vector3::new(0.0, 0.0, 1.0), 0.0, 1, 1, 0)
                .is_err()
        );
        assert!(Simulator::new(Camera::default_camera(), 0.1143, 0.0).is_err());
        assert!(Simulator::new(Camera::default_camera(), f64::NAN, 0.1).is_err());
        // A corner past OpenCV's θd = π/2 limit: a camera whose image reaches that far.
        let mut wide = Camera::default_camera();
        wide.fx = 300.0;
        wide.fy = 300.0;
        let w = Simulator::new(wide, 0.1143, 0.15).unwrap();
        let out = w
            .simulate(&Vector3::new(1.4, 0.0, 0.05), 0.0, 100, 1, 0)
            .unwrap();
        assert!(matches!(out, Outcome::PastUsableAngle { .. }), "{out:?}");
        // A lens that folds inside the image: past the fold, refused.
        let mut folding = Camera::default_camera();
        folding.lens = breadcrumb_camera_model::Lens::Fisheye([-0.5, 0.0, 0.0, 0.0]);
        let f = Simulator::new(folding, 0.1143, 0.15).unwrap();
        let out = f
            .simulate(&Vector3::new(1.7, 0.0, 1.0), 0.0, 100, 1, 0)
            .unwrap();
        assert!(matches!(out, Outcome::PastUsableAngle { .. }), "{out:?}");
        // Too small to detect, or too small for the noise.
        let out = s
            .simulate(&Vector3::new(0.0, 0.0, 500.0), 0.0, 100, 1, 0)
            .unwrap();
        assert!(matches!(out, Outcome::TooSmall { .. }), "{out:?}");
        let noisy = Simulator::new(Camera::default_camera(), 0.1143, 100.0).unwrap();
        let out = noisy
            .simulate(&Vector3::new(0.0, 0.0, 1.0), 0.0, 100, 1, 0)
            .unwrap();
        assert!(matches!(out, Outcome::TooSmall { .. }), "{out:?}");
    }

    #[test]
    fn yaw_turns_the_corners_about_the_optical_axis() {
        let s = sim();
        let p = Vector3::new(0.2, 0.1, 1.0);
        let c0 = s.corners(&p, 0.0);
        let c90 = s.corners(&p, core::f64::consts::FRAC_PI_2);
        for (a, b) in c0.iter().zip(&c90) {
            let (da, db) = (a - p, b - p);
            assert!(
                (da.z).abs() < 1e-15 && (db.z).abs() < 1e-15,
                "parallel to the image"
            );
            assert!((da.dot(&db)).abs() < 1e-12, "turned 90°");
            assert!((da.norm() - 0.1143 / 2.0_f64.sqrt()).abs() < 1e-12);
        }
        // Yaw changes the noise only slightly (the square's orientation in the image).
        let a = s.simulate(&p, 0.0, 3000, 1, 0).unwrap();
        let b = s.simulate(&p, 0.7, 3000, 1, 0).unwrap();
        let r = a.stats().unwrap().eigenvalues[2] / b.stats().unwrap().eigenvalues[2];
        assert!((r - 1.0).abs() < 0.2, "{r}");
    }
}
