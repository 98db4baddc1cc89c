//! Regularized least-squares fit of a tensor-product B-spline (faer), with the smoothing weight
//! and the safety factor chosen by k-fold cross-validation.

use breadcrumb_noise::calibration::{FittedEigenvalue, SafetyBand, TensorSpline};
use faer::linalg::solvers::Solve;
use faer::{Mat, Side};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

/// Why a fit failed.
#[derive(Debug, thiserror::Error)]
pub enum FitError {
    /// Too few data points for the folds and the spline.
    #[error(
        "{points} usable positions are too few to fit {coefficients} coefficients with {folds}-fold validation"
    )]
    TooFewPoints {
        /// Points given.
        points: usize,
        /// Coefficients of the spline.
        coefficients: usize,
        /// Folds.
        folds: usize,
    },
    /// A value to fit is not finite.
    #[error("data point {index} is not finite")]
    NonFinite {
        /// Its index.
        index: usize,
    },
    /// The normal equations are not positive definite.
    #[error("the regularized normal equations are not positive definite (smoothing {smoothing})")]
    Singular {
        /// The smoothing weight tried.
        smoothing: f64,
    },
}

/// One observation: spline coordinates and the value to fit there.
#[derive(Debug, Clone, Copy)]
pub struct Point {
    /// Spline coordinates.
    pub q: [f64; 3],
    /// Value (a natural-log ratio).
    pub y: f64,
}

/// How to fit.
#[derive(Debug, Clone)]
pub struct FitSettings {
    /// The spline's box and segments (its coefficients are ignored).
    pub template: TensorSpline,
    /// Smoothing weights tried; the one with the least held-out error wins.
    pub smoothing_candidates: Vec<f64>,
    /// Folds of the cross-validation.
    pub folds: usize,
    /// Quantile of the held-out ratios that becomes the safety factor.
    pub safety_quantile: f64,
    /// Seed of the fold assignment.
    pub seed: u64,
    /// Ends of the bands of `hypot(q0, q1)` (degrees; the angle off axis in breadcrumb's
    /// coordinates) that get their own safety factors; empty for none.
    pub safety_band_edges_deg: Vec<f64>,
    /// Ends of the bands of `q2` (the depth, metres) that split each angle band.
    pub safety_band_edges_depth_m: Vec<f64>,
}

/// Normal equations `BᵀB`, `Bᵀy` of a subset, and the penalty, kept apart so that the
/// smoothing weight can vary without rebuilding them.
struct Normal {
    gram: Mat<f64>,
    rhs: Mat<f64>,
}

fn normal_equations(template: &TensorSpline, points: &[Point]) -> Normal {
    let n = template.len();
    let mut gram = Mat::<f64>::zeros(n, n);
    let mut rhs = Mat::<f64>::zeros(n, 1);
    for p in points {
        let basis = template.basis(p.q);
        for &(i, wi) in &basis {
            rhs[(i, 0)] += wi * p.y;
            for &(j, wj) in &basis {
                gram[(i, j)] += wi * wj;
            }
        }
    }
    Normal { gram, rhs }
}

/// The second-difference penalty `Σ_k D_kᵀ D_k` along the three axes of the coefficient grid.
fn penalty(template: &TensorSpline) -> Mat<f64> {
    let [n0, n1, n2] = template.basis_counts();
    let idx = |i: [usize; 3]| (i[0] * n1 + i[1]) * n2 + i[2];
    let n = template.len();
    let mut p = Mat::<f64>::zeros(n, n);
    let d = [1.0, -2.0, 1.0];
    for i0 in 0..n0 {
        for i1 in 0..n1 {
            for i2 in 0..n2 {
                let at = [i0, i1, i2];
                for (axis, &len) in [n0, n1, n2].iter().enumerate() {
                    if at[axis] == 0 || at[axis] + 1 >= len {
                        continue;
                    }
                    let rows: [usize; 3] = [0, 1, 2].map(|k| {
                        let mut j = at;
                        j[axis] = at[axis] + k - 1;
                        idx(j)
                    });
                    for a in 0..3 {
                        for b in 0..3 {
                            p[(rows[a], rows[b])] += d[a] * d[b];
                        }
                    }
                }
            }
        }
    }
    p
}

/// Ridge towards zero on every coefficient. Coefficients that no data point touches (a part of
/// the spline's box the camera cannot see) are otherwise set by the second-difference penalty
/// alone, which extrapolates the slope at the edge of the data without bound; with the ridge they
/// decay to zero, the first-principles shape, within a few knots. Data-backed coefficients carry
/// Gram weights five orders of magnitude larger and do not notice it.
pub const RIDGE: f64 = 1e-6;

fn solve(normal: &Normal, penalty: &Mat<f64>, smoothing: f64) -> Result<Vec<f64>, FitError> {
    let n = normal.gram.nrows();
    let a = Mat::<f64>::from_fn(n, n, |i, j| {
        normal.gram[(i, j)] + smoothing * penalty[(i, j)] + if i == j { RIDGE } else { 0.0 }
    });
    let llt = a
        .llt(Side::Lower)
        .map_err(|_| FitError::Singular { smoothing })?;
    let x = llt.solve(&normal.rhs);
    Ok((0..n).map(|i| x[(i, 0)]).collect())
}

fn eval(template: &TensorSpline, coefficients: &[f64], q: [f64; 3]) -> f64 {
    template
        .basis(q)
        .iter()
        .map(|&(i, w)| w * coefficients[i])
        .sum()
}

/// The `q`-quantile of `values` (linear interpolation between order statistics).
#[must_use]
pub fn quantile(values: &[f64], q: f64) -> f64 {
    let mut v: Vec<f64> = values.to_vec();
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        return f64::NAN;
    }
    let pos = q.clamp(0.0, 1.0) * (v.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
}

/// Fits the spline: chooses the smoothing weight by `folds`-fold cross-validation, sets the
/// safety factor to the `safety_quantile` of the held-out ratios `exp(y − ŷ)` (at least 1), and
/// refits on all points.
///
/// # Errors
/// [`FitError`].
pub fn fit(settings: &FitSettings, points: &[Point]) -> Result<FittedEigenvalue, FitError> {
    let template = &settings.template;
    let folds = settings.folds.max(2);
    if points.len() < folds * 4 {
        return Err(FitError::TooFewPoints {
            points: points.len(),
            coefficients: template.len(),
            folds,
        });
    }
    if let Some(index) = points
        .iter()
        .position(|p| !p.y.is_finite() || p.q.iter().any(|v| !v.is_finite()))
    {
        return Err(FitError::NonFinite { index });
    }
    let mut order: Vec<usize> = (0..points.len()).collect();
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(settings.seed));
    let fold_of = {
        let mut f = vec![0; points.len()];
        for (rank, &i) in order.iter().enumerate() {
            f[i] = rank % folds;
        }
        f
    };
    let pen = penalty(template);
    let full = normal_equations(template, points);
    // Per fold: the normal equations of the held-out points, subtracted from the full ones.
    let held: Vec<Normal> = (0..folds)
        .map(|k| {
            let out: Vec<Point> = points
                .iter()
                .zip(&fold_of)
                .filter(|&(_, &f)| f == k)
                .map(|(p, _)| *p)
                .collect();
            normal_equations(template, &out)
        })
        .collect();
    let mut best: Option<(f64, f64, Vec<f64>)> = None; // (rms, smoothing, residuals)
    for &smoothing in &settings.smoothing_candidates {
        let mut residuals = vec![0.0; points.len()];
        for (k, h) in held.iter().enumerate() {
            let train = Normal {
                gram: &full.gram - &h.gram,
                rhs: &full.rhs - &h.rhs,
            };
            let c = solve(&train, &pen, smoothing)?;
            for (i, p) in points.iter().enumerate() {
                if fold_of[i] == k {
                    residuals[i] = p.y - eval(template, &c, p.q);
                }
            }
        }
        let rms = (residuals.iter().map(|r| r * r).sum::<f64>() / residuals.len() as f64).sqrt();
        if best.as_ref().is_none_or(|b| rms < b.0) {
            best = Some((rms, smoothing, residuals));
        }
    }
    let (rms, smoothing, residuals) = best.ok_or(FitError::Singular {
        smoothing: f64::NAN,
    })?;
    let ratios: Vec<f64> = residuals.iter().map(|r| r.exp()).collect();
    let safety_factor = quantile(&ratios, settings.safety_quantile).max(1.0);
    let mut safety_bands = Vec::new();
    let mut theta_start = 0.0;
    for &theta_end in &settings.safety_band_edges_deg {
        let mut depth_start = f64::NEG_INFINITY;
        for &depth_end in &settings.safety_band_edges_depth_m {
            let in_band: Vec<f64> = points
                .iter()
                .zip(&ratios)
                .filter(|(p, _)| {
                    let t = p.q[0].hypot(p.q[1]).to_degrees();
                    (theta_start..theta_end).contains(&t)
                        && (depth_start..depth_end).contains(&p.q[2])
                })
                .map(|(_, r)| *r)
                .collect();
            safety_bands.push(SafetyBand {
                theta_max_deg: theta_end,
                depth_max_m: depth_end,
                factor: if in_band.is_empty() {
                    1.0
                } else {
                    quantile(&in_band, settings.safety_quantile).max(1.0)
                },
                points: in_band.len(),
            });
            depth_start = depth_end;
        }
        theta_start = theta_end;
    }
    let coefficients = solve(&full, &pen, smoothing)?;
    Ok(FittedEigenvalue {
        spline: TensorSpline {
            coefficients,
            ..template.clone()
        },
        safety_factor,
        safety_bands,
        smoothing,
        safety_quantile: settings.safety_quantile,
        holdout_rms_log: rms,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::RngExt;

    #[test]
    fn recovers_a_smooth_function_and_bounds_its_noise() {
        let template = TensorSpline {
            lower: [-1.0, -1.0, 0.0],
            upper: [1.0, 1.0, 1.0],
            segments: [4, 4, 2],
            coefficients: Vec::new(),
        };
        let f = |q: [f64; 3]| 0.3 * q[0] * q[0] - 0.2 * q[1] + 0.1 * q[2];
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let points: Vec<Point> = (0..2000)
            .map(|_| {
                let q = [
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(0.0..1.0),
                ];
                Point {
                    q,
                    y: f(q) + 0.05 * (rng.random_range(0.0..1.0) - 0.5),
                }
            })
            .collect();
        let settings = FitSettings {
            template,
            smoothing_candidates: vec![1e-3, 1e-1, 10.0],
            folds: 5,
            safety_quantile: 0.99,
            seed: 1,
            safety_band_edges_deg: Vec::new(),
            safety_band_edges_depth_m: Vec::new(),
        };
        let fitted = fit(&settings, &points).unwrap();
        for q in [[0.0, 0.0, 0.5], [0.7, -0.4, 0.2], [-0.9, 0.9, 0.9]] {
            let e = (fitted.spline.eval(q) - f(q)).abs();
            assert!(e < 0.01, "{q:?}: error {e}");
        }
        // Uniform noise of half-width 0.025: the 99 % ratio is about exp(0.025).
        assert!(
            (fitted.safety_factor - 0.025_f64.exp()).abs() < 0.01,
            "{}",
            fitted.safety_factor
        );
        assert!(fitted.holdout_rms_log < 0.02);
    }

    #[test]
    fn refuses_bad_data() {
        let template = TensorSpline {
            lower: [0.0; 3],
            upper: [1.0; 3],
            segments: [1, 1, 1],
            coefficients: Vec::new(),
        };
        let settings = FitSettings {
            template,
            smoothing_candidates: vec![1.0],
            folds: 5,
            safety_quantile: 0.99,
            seed: 1,
            safety_band_edges_deg: Vec::new(),
            safety_band_edges_depth_m: Vec::new(),
        };
        let few = vec![
            Point {
                q: [0.5; 3],
                y: 0.0
            };
            3
        ];
        assert!(matches!(
            fit(&settings, &few),
            Err(FitError::TooFewPoints { .. })
        ));
        let mut nan = vec![
            Point {
                q: [0.5; 3],
                y: 0.0
            };
            40
        ];
        nan[7].y = f64::NAN;
        assert!(matches!(
            fit(&settings, &nan),
            Err(FitError::NonFinite { index: 7 })
        ));
    }
}
