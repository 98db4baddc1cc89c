//! The planner's currency: the predicted certainty `C*` of a step, from the same noise model,
//! fusion and occlusion test the plan checker uses ([`crate::check`](mod@crate::check)), made cheap enough to
//! score every choice the planner makes.
//!
//! A step's vantage point is the camera at the working standoff above the slot worked on,
//! looking straight down (heading 0). A marker resting at slot `m` is then read at a relative
//! position that depends only on the integer offset `m − e` of its slot from the eye's slot `e`,
//! so each offset's reading (its information matrix `Σ⁻¹` in the world frame, or nothing when
//! the marker is out of the image or the model's domain) is computed once, through
//! [`breadcrumb_fusion::predict_view`] exactly as the checker computes it, and kept in a table.
//! What changes as a plan grows is only which lines of sight placed blocks cut; that is tested
//! per query against a dense occupancy grid, segment against box, as the checker does.
//!
//! Fusing the visible readings is a sum of information matrices; `λmax(Σ) = 1 / λmin(Σ⁻¹)`;
//! `C* = erf(α / (√(λmax) √2))³`. The result agrees with the checker's to rounding (a test).

use breadcrumb_camera_model::Camera;
use breadcrumb_fusion::{PlacedMarker, predict_view};
use breadcrumb_noise::{NoiseModel, NoisePredictor, certainty};
use nalgebra::{Matrix3, Vector3};

use crate::check::CheckOptions;
use crate::occlusion::{Occupancy, segment_enters_box};
use crate::structure::Slot;

/// One reading in the table: the information matrix of a marker at an offset, world frame.
type Information = Matrix3<f64>;

/// The certainty of steps, cached per slot offset (see the module's documentation).
#[derive(Debug, Clone)]
pub struct StepCertainty {
    alpha: f64,
    required: f64,
    /// Offsets covered by the table: `|di|, |dj| <= reach`, `dk` in `dk_lo..=dk_hi`.
    reach: i32,
    dk_lo: i32,
    dk_hi: i32,
    table: Vec<Option<Reading>>,
}

/// A marker at one offset: its information matrix, and the cells (relative to the eye's slot)
/// whose blocks would cut its line of sight.
#[derive(Debug, Clone)]
struct Reading {
    information: Information,
    sightline: Vec<[i32; 3]>,
}

impl StepCertainty {
    /// The table for `model` and `camera`, cell side `cell` metres, judged as `options` say.
    #[must_use]
    pub fn new<P: NoisePredictor>(
        model: &NoiseModel<P>,
        camera: &Camera,
        options: CheckOptions,
        cell: f64,
    ) -> Self {
        let domain = model.predictor().domain();
        let mount = options.mount;
        let eye = Vector3::new(0.0, 0.0, options.standoff_m) + mount.position_m;
        // Where a readable marker can be, relative to the eye's slot: the domain's box (camera
        // frame) carried through the mount, bounded by its corners; one cell of slack for
        // rounding.
        let (mut lo, mut hi) = (
            Vector3::repeat(f64::INFINITY),
            Vector3::repeat(f64::NEG_INFINITY),
        );
        for x in domain.x_m {
            for y in domain.y_m {
                for z in domain.depth_m {
                    let p = eye + mount.vehicle_from_camera * Vector3::new(x, y, z);
                    lo = lo.inf(&p);
                    hi = hi.sup(&p);
                }
            }
        }
        let lateral = lo.x.abs().max(hi.x.abs()).max(lo.y.abs()).max(hi.y.abs());
        let reach = ((lateral / cell).ceil() as i32 + 1).clamp(1, 64);
        let dk_hi = ((hi.z / cell).floor() as i32 + 1).min(64);
        let dk_lo = ((lo.z / cell).ceil() as i32 - 1).max(-64);
        let side = (2 * reach + 1) as usize;
        let levels = (dk_hi - dk_lo + 1).max(0) as usize;
        let mut table = Vec::with_capacity(side * side * levels);
        for dk in dk_lo..=dk_hi {
            for dj in -reach..=reach {
                for di in -reach..=reach {
                    let marker = PlacedMarker {
                        id: 0,
                        position_world_m: Vector3::new(
                            f64::from(di) * cell,
                            f64::from(dj) * cell,
                            f64::from(dk) * cell + 1e-6,
                        ),
                        yaw_rad: 0.0,
                    };
                    let info = predict_view(
                        model,
                        camera,
                        &eye,
                        &mount.vehicle_from_camera,
                        &[marker],
                        options.marker_side_m,
                        options.alpha_m,
                    )
                    .ok()
                    .and_then(|v| {
                        v.markers
                            .first()
                            .and_then(|m| m.prediction.as_ref().ok())
                            .and_then(|p| p.covariance_world_m2.try_inverse())
                    });
                    table.push(info.map(|information| Reading {
                        information,
                        sightline: sightline(cell, &eye, [di, dj, dk]),
                    }));
                }
            }
        }
        Self {
            alpha: options.alpha_m,
            required: options.required_certainty,
            reach,
            dk_lo,
            dk_hi,
            table,
        }
    }

    /// The certainty a step needs.
    #[must_use]
    pub fn required(&self) -> f64 {
        self.required
    }

    /// The reading of a marker at `offset` (marker slot − eye slot), if it can be read at all.
    fn reading(&self, offset: [i32; 3]) -> Option<&Reading> {
        let [di, dj, dk] = offset;
        if di.abs() > self.reach || dj.abs() > self.reach || dk < self.dk_lo || dk > self.dk_hi {
            return None;
        }
        let side = 2 * self.reach + 1;
        let idx = ((dk - self.dk_lo) * side + (dj + self.reach)) * side + (di + self.reach);
        self.table[idx as usize].as_ref()
    }

    /// `C*` from the camera above `eye` of the markers resting at `markers` other than index
    /// `except`, past the placed blocks of `occupancy` and `extra` (0 when none is read).
    #[must_use]
    pub fn vantage(
        &self,
        eye: Slot,
        markers: &[Slot],
        except: Option<usize>,
        occupancy: &Occupancy,
        extra: Option<Slot>,
    ) -> f64 {
        let mut sum = Matrix3::zeros();
        let mut any = false;
        for (i, &m) in markers.iter().enumerate() {
            if Some(i) == except {
                continue;
            }
            let Some(reading) = self.reading(offset(eye, m)) else {
                continue;
            };
            if hidden_by(reading, eye, occupancy, extra) {
                continue;
            }
            sum += reading.information;
            any = true;
        }
        if !any {
            return 0.0;
        }
        self.certainty_of_information(&sum)
    }

    /// `C*` of the fused reading whose information matrix is `information`.
    #[must_use]
    pub fn certainty_of_information(&self, information: &Matrix3<f64>) -> f64 {
        let lambda_min_info = smallest_eigenvalue(information);
        if lambda_min_info.is_nan() || lambda_min_info <= 0.0 {
            return 0.0;
        }
        certainty(1.0 / lambda_min_info, self.alpha)
    }

    /// `C*` of placing a block at `slot` with the markers at `markers`.
    #[must_use]
    pub fn placement(&self, slot: Slot, markers: &[Slot], occupancy: &Occupancy) -> f64 {
        self.vantage(slot, markers, None, occupancy, None)
    }

    /// `C*` of moving marker `i` from where it rests to `to`: pick-up times put-down, each seen
    /// by the other markers (as the checker scores a move).
    #[must_use]
    pub fn move_certainty(
        &self,
        i: usize,
        to: Slot,
        markers: &[Slot],
        occupancy: &Occupancy,
    ) -> f64 {
        let from = markers[i];
        self.vantage(from, markers, Some(i), occupancy, None)
            * self.vantage(to, markers, Some(i), occupancy, None)
    }
}

fn hidden_by(reading: &Reading, eye: Slot, occupancy: &Occupancy, extra: Option<Slot>) -> bool {
    reading.sightline.iter().any(|d| {
        let s = [eye[0] + d[0], eye[1] + d[1], eye[2] + d[2]];
        occupancy.get(s) || extra == Some(s)
    })
}

/// The cells, relative to the eye's slot, that the line of sight from the camera above a slot to
/// a marker resting at `offset` from it runs through (exactly, segment against box, as the
/// checker tests it; the cells of the segment's bounding box at or above the foundation).
fn sightline(cell: f64, eye: &Vector3<f64>, offset: [i32; 3]) -> Vec<[i32; 3]> {
    // The slot's rest point is its cell's centre: the eye and the marker both sit half a cell in.
    let eye = eye + Vector3::new(0.5 * cell, 0.5 * cell, 0.0);
    let marker = Vector3::new(
        (f64::from(offset[0]) + 0.5) * cell,
        (f64::from(offset[1]) + 0.5) * cell,
        f64::from(offset[2]) * cell + 1e-6,
    );
    #[allow(clippy::cast_possible_truncation)]
    let cell_of = |v: f64| (v / cell).floor() as i32;
    let lo = [0, 1, 2].map(|ax| cell_of(eye[ax].min(marker[ax])));
    let hi = [0, 1, 2].map(|ax| cell_of(eye[ax].max(marker[ax])));
    let mut out = Vec::new();
    for k in lo[2]..=hi[2] {
        for j in lo[1]..=hi[1] {
            for i in lo[0]..=hi[0] {
                if segment_enters_box(&eye, &marker, [i, j, k], cell) {
                    out.push([i, j, k]);
                }
            }
        }
    }
    out
}

/// The smallest eigenvalue of a symmetric positive semi-definite 3 x 3 matrix: Newton's method on
/// its characteristic polynomial from 0. The polynomial's roots are real and 0 lies left of them
/// all, so the iterates rise monotonically to the smallest; the first is already
/// `1 / Σ(1/λᵢ)`. (The closed trigonometric form costs an `acos` and a `cos`; this costs a few
/// multiplications.) A matrix that is not positive definite gives 0 or less.
#[must_use]
pub fn smallest_eigenvalue(a: &Matrix3<f64>) -> f64 {
    let (a00, a01, a02) = (a[(0, 0)], a[(0, 1)], a[(0, 2)]);
    let (a11, a12, a22) = (a[(1, 1)], a[(1, 2)], a[(2, 2)]);
    // det(A − λI) = c0 − c1 λ + c2 λ² − λ³.
    let c2 = a00 + a11 + a22;
    let c1 = a00 * a11 - a01 * a01 + a00 * a22 - a02 * a02 + a11 * a22 - a12 * a12;
    let c0 = a.determinant();
    if c0.is_nan() || c1.is_nan() || c0 <= 0.0 || c1 <= 0.0 {
        return c0.min(0.0);
    }
    let mut x = 0.0_f64;
    // Quadratic convergence, in 3 to 6 steps; a repeated root converges linearly (rate 2/3).
    for _ in 0..120 {
        let p = c0 - x * (c1 - x * (c2 - x));
        let dp = -c1 + x * (2.0 * c2 - 3.0 * x);
        let step = p / dp;
        let next = x - step;
        if next.is_nan() || next <= x {
            break;
        }
        x = next;
        if step.abs() <= 1e-14 * x {
            break;
        }
    }
    x
}

fn offset(eye: Slot, marker: Slot) -> [i32; 3] {
    [
        marker[0].saturating_sub(eye[0]),
        marker[1].saturating_sub(eye[1]),
        marker[2].saturating_sub(eye[2]),
    ]
}

/// `ln C*`, floored so that a blind step counts as a very large but finite loss.
#[must_use]
pub fn log_certainty(c: f64) -> f64 {
    c.max(1e-300).ln()
}

/// What the planner judges a step's certainty with: the noise calibration (and the camera it was
/// made for) and where that camera sits on the vehicle.
#[derive(Debug, Clone)]
pub struct Judge {
    /// The noise calibration; its camera is the vehicle's.
    pub calibration: breadcrumb_noise::Calibration,
    /// The camera's mount.
    pub mount: breadcrumb_camera_model::CameraMount,
}

impl Judge {
    /// The certainty table of steps at `standoff_m` requiring `required_certainty`, cell side
    /// `cell` metres.
    #[must_use]
    pub fn step_certainty(
        &self,
        standoff_m: f64,
        required_certainty: f64,
        cell: f64,
    ) -> StepCertainty {
        let model = NoiseModel::new(self.calibration.predictor());
        let options = CheckOptions {
            mount: self.mount,
            ..CheckOptions::for_calibration(&self.calibration, standoff_m, required_certainty)
        };
        StepCertainty::new(&model, &self.calibration.camera, options, cell)
    }
}

impl Default for Judge {
    /// The shipped tank camera's calibration, looking down from the vehicle's origin: the
    /// paper's.
    fn default() -> Self {
        Self {
            calibration: breadcrumb_noise::Calibration::shipped(),
            mount: breadcrumb_camera_model::CameraMount::downward(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use breadcrumb_noise::{Calibration, DEFAULT_REQUIRED_CERTAINTY, DEFAULT_STANDOFF_M};

    fn shipped() -> (StepCertainty, Calibration) {
        let calibration = Calibration::shipped();
        let model = NoiseModel::new(calibration.predictor());
        let options = CheckOptions::for_calibration(
            &calibration,
            DEFAULT_STANDOFF_M,
            DEFAULT_REQUIRED_CERTAINTY,
        );
        (
            StepCertainty::new(&model, &calibration.camera, options, 0.4),
            calibration,
        )
    }

    #[test]
    fn the_smallest_eigenvalue_matches_nalgebra() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..1000 {
            let a = Matrix3::from_fn(|_, _| rng.random_range(-1.0..1.0));
            // Information matrices of readings: SPD, condition numbers up to 1e4.
            let scale = 10f64.powf(rng.random_range(0.0..4.0));
            let m = a * a.transpose() * scale + Matrix3::identity();
            let want = m
                .symmetric_eigenvalues()
                .iter()
                .copied()
                .fold(f64::INFINITY, f64::min);
            let got = smallest_eigenvalue(&m);
            assert!(
                (got - want).abs() <= 1e-9 * want.abs().max(1.0),
                "{got} {want}"
            );
        }
        // Diagonal and repeated eigenvalues.
        assert!(
            (smallest_eigenvalue(&Matrix3::from_diagonal(&Vector3::new(3.0, 1.0, 2.0))) - 1.0)
                .abs()
                < 1e-12
        );
        // A triple root converges only linearly and its polynomial cancels: ~1e-5 relative,
        // a change of C* far below anything the planner compares.
        assert!((smallest_eigenvalue(&(Matrix3::identity() * 2.0)) - 2.0).abs() < 1e-4);
    }

    /// The planner's cached certainty is the checker's, step by step, on real plans.
    #[test]
    fn the_cached_certainty_is_the_checkers() {
        let (cert, calibration) = shipped();
        let model = NoiseModel::new(calibration.predictor());
        let options = CheckOptions::for_calibration(
            &calibration,
            DEFAULT_STANDOFF_M,
            DEFAULT_REQUIRED_CERTAINTY,
        );
        for (spec, r) in [
            ("pyramid:10,8,6", 1.5),
            ("box:6,5,3", 2.0),
            ("wall:12,4", 1.0),
        ] {
            let s = crate::Structure::from_arg(spec)
                .and_then(|s| s.with_markers(3))
                .unwrap_or_else(|e| panic!("{e}"));
            let planned = crate::plan_with(&s, crate::PlanOptions::new(r), &cert)
                .unwrap_or_else(|e| panic!("{spec}: {e}"));
            let plan = &planned.plan;
            let report = crate::check(plan, &model, &calibration.camera, options)
                .unwrap_or_else(|e| panic!("{e}"));
            let predicted = crate::predict(plan, &cert);
            for (step, (got, want)) in predicted.per_step.iter().zip(&report.per_step).enumerate() {
                assert!(
                    (got - want.certainty).abs() <= 1e-9,
                    "{spec} step {step}: planner {got}, checker {}",
                    want.certainty
                );
            }
        }
    }

    /// With a camera off the vehicle's origin and tilted, the cached table and the checker
    /// still agree step by step (the eye and the sightlines move with the mount), and the
    /// certainties are not the downward camera's; a camera looking forward reads no marker
    /// below it.
    #[test]
    fn the_mount_moves_the_eye_of_both_the_cache_and_the_checker() {
        use breadcrumb_camera_model::CameraMount;
        let calibration = Calibration::shipped();
        let model = NoiseModel::new(calibration.predictor());
        let at = |mount: &str| {
            let options = CheckOptions {
                mount: CameraMount::parse(mount).unwrap(),
                ..CheckOptions::for_calibration(
                    &calibration,
                    DEFAULT_STANDOFF_M,
                    DEFAULT_REQUIRED_CERTAINTY,
                )
            };
            (
                StepCertainty::new(&model, &calibration.camera, options, 0.4),
                options,
            )
        };
        let (down, _) = at("0,0,0,180,0,0");
        let s = crate::Structure::from_arg("pyramid:6,5,3")
            .and_then(|s| s.with_markers(3))
            .unwrap();
        let planned = crate::plan_with(&s, crate::PlanOptions::new(1.5), &down).unwrap();
        // The same plan judged from mounts far off the origin and tilted (the cache's reach
        // follows the mount, or it misses markers the checker reads).
        let (offset, _) = at("0.3,0.1,-0.1,180,-15,0");
        for mount in [
            "0.3,0.1,-0.1,180,-15,0",
            "1.0,0,0,180,0,0",
            "0,0,0,180,-40,0",
        ] {
            let (cert, options) = at(mount);
            let report = crate::check(&planned.plan, &model, &calibration.camera, options).unwrap();
            let predicted = crate::predict(&planned.plan, &cert);
            assert!(
                report.per_step.len() > 10 && predicted.per_step.len() == report.per_step.len(),
                "{mount}"
            );
            for (step, (got, want)) in predicted.per_step.iter().zip(&report.per_step).enumerate() {
                assert!(
                    (got - want.certainty).abs() <= 1e-9,
                    "{mount}, step {step}: planner {got}, checker {}",
                    want.certainty
                );
            }
        }
        let occ = Occupancy::new(&[], 0.4);
        // A marker far out: out of the downward camera's reach, read by the offset one.
        let far = [[4, 3, -2]];
        let (a, b) = (
            down.vantage([0, 0, 0], &far, None, &occ, None),
            offset.vantage([0, 0, 0], &far, None, &occ, None),
        );
        assert!((a - b).abs() > 1e-3, "{a} {b}");
        // Markers under the vehicle and behind it: the downward camera reads them, a camera
        // looking forward does not.
        let under = [[0, 0, 0], [-1, 0, 0]];
        assert!(down.vantage([0, 0, 0], &under, None, &occ, None) > 0.99);
        let (forward, _) = at("0,0,0,-90,0,-90");
        assert_eq!(forward.vantage([0, 0, 0], &under, None, &occ, None), 0.0);
    }

    #[test]
    #[ignore = "prints the single-marker certainty by offset"]
    fn print_offsets() {
        let (c, _) = shipped();
        let occ = Occupancy::new(&[], 0.4);
        for dk in [1, 0, -1, -2] {
            println!("dk = {dk}");
            for dj in 0..=4 {
                let row: Vec<String> = (0..=4)
                    .map(|di| {
                        let v = c.vantage([0, 0, 0], &[[di, dj, dk]], None, &occ, None);
                        format!("{:9.2e}", 1.0 - v)
                    })
                    .collect();
                println!("  {}", row.join(" "));
            }
        }
    }
}
