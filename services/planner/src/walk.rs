//! WalkToCoverage: the hopping gait of Sec. III and Alg. 2 of the paper.
//!
//! Markers are the vehicle's feet. While the target is not covered, the rear marker (the one
//! farthest from the target that the others cover where it rests) is picked up and put down at
//! the far edge, towards the target, of what the other markers cover; each hop is covered at
//! pick-up and at put-down by the markers that stay. The paper's 1D example (beacons at −0.1 and
//! 0.1, `Σ(r) = r²`, `C = 1 − Σ ≥ 0.95`, task at 0.7) gives the hops to 0.324 and 0.548.
//!
//! Generic over the dimension: `Point<1>`, `Point<2>` and `Point<3>` all work.

use nalgebra::SVector;

/// A point in `D` dimensions, metres.
pub type Point<const D: usize> = SVector<f64, D>;

/// Whether a set of resting markers localizes the vehicle well enough at a point.
pub trait Coverage<const D: usize> {
    /// True when `markers` together give the required certainty at `point`.
    fn covers(&self, markers: &[Point<D>], point: &Point<D>) -> bool;
}

impl<const D: usize, F: Fn(&[Point<D>], &Point<D>) -> bool> Coverage<D> for F {
    fn covers(&self, markers: &[Point<D>], point: &Point<D>) -> bool {
        self(markers, point)
    }
}

/// Covered when some marker lies within `radius` (the planner's coverage radius `r`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RadiusCoverage {
    /// Coverage radius, metres.
    pub radius: f64,
}

impl<const D: usize> Coverage<D> for RadiusCoverage {
    fn covers(&self, markers: &[Point<D>], point: &Point<D>) -> bool {
        markers.iter().any(|m| (m - point).norm() <= self.radius)
    }
}

/// Markers whose readings have an isotropic variance `variance(distance)`, fused in information
/// form (`1/Σ = Σᵢ 1/Σᵢ`), covered when `certainty(Σ) >= threshold`. The paper's 1D model is
/// [`IsotropicCoverage::quadratic`].
#[derive(Debug, Clone, Copy)]
pub struct IsotropicCoverage<V, C> {
    /// Variance of one reading at a distance.
    pub variance: V,
    /// Certainty of a fused variance.
    pub certainty: C,
    /// Certainty required.
    pub threshold: f64,
}

/// The paper's 1D model: `Σ(r) = r²`, `C = 1 − Σ`.
pub type QuadraticCoverage = IsotropicCoverage<fn(f64) -> f64, fn(f64) -> f64>;

impl QuadraticCoverage {
    /// `Σ(r) = r²`, `C = 1 − Σ`, covered when `C >= threshold`.
    #[must_use]
    pub fn quadratic(threshold: f64) -> Self {
        fn square(r: f64) -> f64 {
            r * r
        }
        fn one_minus(s: f64) -> f64 {
            1.0 - s
        }
        Self {
            variance: square,
            certainty: one_minus,
            threshold,
        }
    }
}

impl<V, C> IsotropicCoverage<V, C>
where
    V: Fn(f64) -> f64,
    C: Fn(f64) -> f64,
{
    /// Fused variance of `markers` at `point` (0 when a marker is exactly there, infinite when
    /// there are none).
    pub fn fused_variance<const D: usize>(&self, markers: &[Point<D>], point: &Point<D>) -> f64 {
        let mut information = 0.0;
        for m in markers {
            let v = (self.variance)((m - point).norm());
            if v <= 0.0 {
                return 0.0;
            }
            information += 1.0 / v;
        }
        1.0 / information
    }
}

impl<const D: usize, V, C> Coverage<D> for IsotropicCoverage<V, C>
where
    V: Fn(f64) -> f64,
    C: Fn(f64) -> f64,
{
    fn covers(&self, markers: &[Point<D>], point: &Point<D>) -> bool {
        !markers.is_empty()
            && (self.certainty)(self.fused_variance(markers, point)) >= self.threshold
    }
}

/// Where a marker may be put down.
#[derive(Debug, Clone, Copy)]
pub enum Rest<'a, const D: usize> {
    /// Anywhere: the hop goes to the far edge of coverage on the way to the target.
    Anywhere,
    /// Only at these points (rest slots of a structure); a point a marker holds is skipped. The
    /// hop goes to the covered free point nearest the target.
    Among(&'a [Point<D>]),
}

/// Limits of a walk.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WalkOptions {
    /// Most hops before giving up.
    pub max_hops: usize,
    /// Resolution of the search for the edge of coverage, metres.
    pub tolerance_m: f64,
    /// Only make hops after which the markers are still connected (each linked to the next by
    /// coverage), so a walk that starts connected never strands a marker behind. Off by
    /// default (the paper's gait); the assembly planner turns it on.
    pub keep_connected: bool,
}

impl Default for WalkOptions {
    fn default() -> Self {
        Self {
            max_hops: 10_000,
            tolerance_m: 1e-9,
            keep_connected: false,
        }
    }
}

/// One marker move: `MoveMarker(marker, to)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hop<const D: usize> {
    /// Index of the marker, in input order.
    pub marker: usize,
    /// Where it was picked up.
    pub from: Point<D>,
    /// Where it was put down.
    pub to: Point<D>,
}

/// A finished walk.
#[derive(Debug, Clone, PartialEq)]
pub struct Walk<const D: usize> {
    /// The hops, in order.
    pub hops: Vec<Hop<D>>,
    /// Where the markers rest at the end, in input order.
    pub markers: Vec<Point<D>>,
    /// The smallest set of markers, nearest first, that covers the target at the end.
    pub covered_by: Vec<usize>,
}

/// Why no walk exists.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WalkError {
    /// No markers were given.
    #[error("no markers")]
    NoMarkers,
    /// A coordinate is NaN or infinite.
    #[error("{what} is not finite")]
    NonFinite {
        /// Which input.
        what: String,
    },
    /// No marker can hop: none is covered by the others where it rests, or none can get closer
    /// to the target while staying covered.
    #[error(
        "stranded after {hops} hops: no marker can be picked up and put down closer to the target while covered by another"
    )]
    Stranded {
        /// Hops made before getting stuck.
        hops: usize,
    },
    /// The hop limit was reached.
    #[error("target not covered after {limit} hops")]
    TooManyHops {
        /// The limit.
        limit: usize,
    },
}

fn check_finite<const D: usize>(what: impl Fn() -> String, p: &Point<D>) -> Result<(), WalkError> {
    if p.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(WalkError::NonFinite { what: what() })
    }
}

/// Moves markers by the hopping gait until `coverage` covers `target`.
///
/// # Errors
/// [`WalkError`].
pub fn walk_to_coverage<const D: usize>(
    markers: &[Point<D>],
    target: &Point<D>,
    coverage: &impl Coverage<D>,
    rest: Rest<'_, D>,
    options: WalkOptions,
) -> Result<Walk<D>, WalkError> {
    if markers.is_empty() {
        return Err(WalkError::NoMarkers);
    }
    for (i, m) in markers.iter().enumerate() {
        check_finite(|| format!("marker {i}"), m)?;
    }
    check_finite(|| "target".to_owned(), target)?;
    for (i, m) in markers.iter().enumerate() {
        // Coordinates near f64::MAX overflow the distances the gait works with.
        check_finite(
            || format!("distance from marker {i} to the target"),
            &Point::<D>::from_element((m - target).norm()),
        )?;
    }
    if let Rest::Among(points) = rest {
        for (i, p) in points.iter().enumerate() {
            check_finite(|| format!("rest position {i}"), p)?;
        }
    }

    let mut at = markers.to_vec();
    let mut hops = Vec::new();
    while !coverage.covers(&at, target) {
        if hops.len() >= options.max_hops {
            return Err(WalkError::TooManyHops {
                limit: options.max_hops,
            });
        }
        let hop = next_hop(&at, target, coverage, rest, options)
            .ok_or(WalkError::Stranded { hops: hops.len() })?;
        at[hop.marker] = hop.to;
        hops.push(hop);
    }
    let covered_by = smallest_cover(&at, target, coverage);
    Ok(Walk {
        hops,
        markers: at,
        covered_by,
    })
}

/// Indices of markers sorted by distance to `target`, farthest first (ties: lower index first).
fn by_distance_desc<const D: usize>(at: &[Point<D>], target: &Point<D>) -> Vec<usize> {
    let mut order: Vec<usize> = (0..at.len()).collect();
    order.sort_by(|&a, &b| {
        let (da, db) = ((at[a] - target).norm(), (at[b] - target).norm());
        db.total_cmp(&da).then(a.cmp(&b))
    });
    order
}

fn next_hop<const D: usize>(
    at: &[Point<D>],
    target: &Point<D>,
    coverage: &impl Coverage<D>,
    rest: Rest<'_, D>,
    options: WalkOptions,
) -> Option<Hop<D>> {
    let nearest = at
        .iter()
        .map(|m| (m - target).norm())
        .fold(f64::INFINITY, f64::min);
    for mover in by_distance_desc(at, target) {
        let others: Vec<Point<D>> = at
            .iter()
            .enumerate()
            .filter(|&(i, _)| i != mover)
            .map(|(_, p)| *p)
            .collect();
        if others.is_empty() || !coverage.covers(&others, &at[mover]) {
            continue;
        }
        // With `keep_connected`, the markers must stay linked with the mover at its new rest.
        let linked_at = |p: &Point<D>| {
            let mut after = at.to_vec();
            after[mover] = *p;
            connected(&after, coverage)
        };
        let to = match rest {
            Rest::Anywhere => edge_towards(&others, target, coverage, options.tolerance_m)
                .filter(|p| !options.keep_connected || linked_at(p)),
            Rest::Among(points) => nearest_free(points, at, &others, target, coverage, options)
                .filter(|_| !options.keep_connected)
                .or_else(|| {
                    if options.keep_connected {
                        nearest_free_where(
                            points, at, &others, target, coverage, options, linked_at,
                        )
                    } else {
                        None
                    }
                }),
        };
        if let Some(to) = to
            && (to - target).norm() < nearest - options.tolerance_m
        {
            return Some(Hop {
                marker: mover,
                from: at[mover],
                to,
            });
        }
    }
    None
}

/// True when every marker of `markers` reaches every other through markers that cover each
/// other pairwise.
pub fn connected<const D: usize>(markers: &[Point<D>], coverage: &impl Coverage<D>) -> bool {
    let Some(first) = markers.first() else {
        return true;
    };
    let mut reached = vec![false; markers.len()];
    reached[0] = true;
    let mut stack = vec![*first];
    let mut count = 1;
    while let Some(p) = stack.pop() {
        for (i, q) in markers.iter().enumerate() {
            if !reached[i] && coverage.covers(core::slice::from_ref(&p), q) {
                reached[i] = true;
                count += 1;
                stack.push(*q);
            }
        }
    }
    count == markers.len()
}

/// The farthest point from the marker of `others` nearest the target, along the segment to the
/// target, up to which `others` cover every sampled point.
fn edge_towards<const D: usize>(
    others: &[Point<D>],
    target: &Point<D>,
    coverage: &impl Coverage<D>,
    tolerance_m: f64,
) -> Option<Point<D>> {
    let anchor = *others
        .iter()
        .min_by(|a, b| (*a - target).norm().total_cmp(&(*b - target).norm()))?;
    let length = (target - anchor).norm();
    if length <= tolerance_m {
        return None;
    }
    let dir = (target - anchor) / length;
    let covered = |s: f64| coverage.covers(others, &(anchor + dir * s));
    // Coarse scan for the first uncovered sample, then bisection on that step.
    const STEPS: usize = 256;
    let step = length / STEPS as f64;
    let (mut good, mut bad) = (0.0, length);
    for k in 1..=STEPS {
        let s = step * k as f64;
        if covered(s) {
            good = s;
        } else {
            bad = s;
            break;
        }
    }
    if good >= length {
        return Some(*target);
    }
    // Capped: at large coordinates neighbouring floats are farther apart than the tolerance.
    for _ in 0..128 {
        if bad - good <= tolerance_m {
            break;
        }
        let mid = 0.5 * (good + bad);
        if covered(mid) {
            good = mid;
        } else {
            bad = mid;
        }
    }
    (good > tolerance_m).then(|| anchor + dir * good)
}

/// The free rest point nearest the target that `others` cover.
fn nearest_free<const D: usize>(
    points: &[Point<D>],
    at: &[Point<D>],
    others: &[Point<D>],
    target: &Point<D>,
    coverage: &impl Coverage<D>,
    options: WalkOptions,
) -> Option<Point<D>> {
    points
        .iter()
        .filter(|p| at.iter().all(|m| (*m - *p).norm() > options.tolerance_m))
        .filter(|p| coverage.covers(others, p))
        .min_by(|a, b| (*a - target).norm().total_cmp(&(*b - target).norm()))
        .copied()
}

/// As [`nearest_free`], among the points that also pass `keep`.
fn nearest_free_where<const D: usize>(
    points: &[Point<D>],
    at: &[Point<D>],
    others: &[Point<D>],
    target: &Point<D>,
    coverage: &impl Coverage<D>,
    options: WalkOptions,
    keep: impl Fn(&Point<D>) -> bool,
) -> Option<Point<D>> {
    points
        .iter()
        .filter(|p| at.iter().all(|m| (*m - *p).norm() > options.tolerance_m))
        .filter(|p| coverage.covers(others, p))
        .filter(|p| keep(p))
        .min_by(|a, b| (*a - target).norm().total_cmp(&(*b - target).norm()))
        .copied()
}

/// Greedy: add markers nearest first until the target is covered.
fn smallest_cover<const D: usize>(
    at: &[Point<D>],
    target: &Point<D>,
    coverage: &impl Coverage<D>,
) -> Vec<usize> {
    let mut order = by_distance_desc(at, target);
    order.reverse();
    let mut chosen = Vec::new();
    let mut points = Vec::new();
    for i in order {
        chosen.push(i);
        points.push(at[i]);
        if coverage.covers(&points, target) {
            break;
        }
    }
    chosen
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn p1(x: f64) -> Point<1> {
        Point::<1>::new(x)
    }

    /// Every hop starts where its marker is and is covered by the other markers at pick-up and
    /// at put-down; the walk ends covered.
    fn assert_valid_walk<const D: usize>(
        start: &[Point<D>],
        target: &Point<D>,
        coverage: &impl Coverage<D>,
        walk: &Walk<D>,
    ) {
        let mut at = start.to_vec();
        for (k, hop) in walk.hops.iter().enumerate() {
            assert_eq!(
                at[hop.marker], hop.from,
                "hop {k} starts where its marker is"
            );
            let others: Vec<Point<D>> = at
                .iter()
                .enumerate()
                .filter(|&(i, _)| i != hop.marker)
                .map(|(_, p)| *p)
                .collect();
            assert!(
                coverage.covers(&others, &hop.from),
                "hop {k}: pick-up covered"
            );
            assert!(
                coverage.covers(&others, &hop.to),
                "hop {k}: put-down covered"
            );
            at[hop.marker] = hop.to;
        }
        assert_eq!(at, walk.markers);
        assert!(coverage.covers(&at, target), "target covered at the end");
        let cover: Vec<Point<D>> = walk.covered_by.iter().map(|&i| at[i]).collect();
        assert!(coverage.covers(&cover, target), "covered_by covers");
    }

    #[test]
    fn paper_one_dimensional_example() {
        let start = [p1(-0.1), p1(0.1)];
        let target = p1(0.7);
        let coverage = QuadraticCoverage::quadratic(0.95);
        let walk = walk_to_coverage(
            &start,
            &target,
            &coverage,
            Rest::Anywhere,
            WalkOptions::default(),
        )
        .unwrap();
        assert_eq!(walk.hops.len(), 2);
        assert_eq!(walk.hops[0].marker, 0);
        assert_eq!(walk.hops[1].marker, 1);
        // MoveBeacon(b1, 0.324), MoveBeacon(b2, 0.548): each hop lands sqrt(0.05) past the
        // front beacon.
        let edge = 0.05_f64.sqrt();
        assert!((walk.hops[0].to.x - (0.1 + edge)).abs() < 1e-6);
        assert!((walk.hops[1].to.x - (0.1 + 2.0 * edge)).abs() < 1e-6);
        assert!((walk.hops[0].to.x - 0.324).abs() < 1e-3);
        assert!((walk.hops[1].to.x - 0.548).abs() < 1e-3);
        assert_eq!(walk.covered_by, vec![1]);
        assert_valid_walk(&start, &target, &coverage, &walk);
    }

    #[test]
    fn already_covered_needs_no_hop() {
        let start = [p1(0.0), p1(0.1)];
        let walk = walk_to_coverage(
            &start,
            &p1(0.05),
            &RadiusCoverage { radius: 0.2 },
            Rest::Anywhere,
            WalkOptions::default(),
        )
        .unwrap();
        assert!(walk.hops.is_empty());
        assert_eq!(walk.covered_by.len(), 1);
    }

    #[test]
    fn random_walks_in_two_and_three_dimensions_are_valid() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let coverage = RadiusCoverage { radius: 1.5 };
        for _ in 0..100 {
            let m = rng.random_range(2..5);
            let start2: Vec<Point<2>> = (0..m)
                .map(|_| Point::<2>::new(rng.random_range(-0.5..0.5), rng.random_range(-0.5..0.5)))
                .collect();
            let target2 =
                Point::<2>::new(rng.random_range(-20.0..20.0), rng.random_range(-20.0..20.0));
            let walk = walk_to_coverage(
                &start2,
                &target2,
                &coverage,
                Rest::Anywhere,
                WalkOptions::default(),
            )
            .unwrap();
            assert_valid_walk(&start2, &target2, &coverage, &walk);

            let start3: Vec<Point<3>> = start2
                .iter()
                .map(|p| Point::<3>::new(p.x, p.y, 0.0))
                .collect();
            let target3 = Point::<3>::new(target2.x, target2.y, rng.random_range(0.0..3.0));
            let walk = walk_to_coverage(
                &start3,
                &target3,
                &coverage,
                Rest::Anywhere,
                WalkOptions::default(),
            )
            .unwrap();
            assert_valid_walk(&start3, &target3, &coverage, &walk);
        }
    }

    #[test]
    fn hops_land_only_on_free_rest_points() {
        // A 2D grid of rest slots 0.4 m apart; two markers walk 5 m along x.
        let grid: Vec<Point<2>> = (0..20)
            .flat_map(|i| {
                (0..3).map(move |j| Point::<2>::new(0.4 * f64::from(i), 0.4 * f64::from(j)))
            })
            .collect();
        let start = [Point::<2>::new(0.0, 0.0), Point::<2>::new(0.4, 0.0)];
        let target = Point::<2>::new(7.2, 0.8);
        let coverage = RadiusCoverage { radius: 1.0 };
        let walk = walk_to_coverage(
            &start,
            &target,
            &coverage,
            Rest::Among(&grid),
            WalkOptions::default(),
        )
        .unwrap();
        assert!(!walk.hops.is_empty());
        for hop in &walk.hops {
            assert!(grid.iter().any(|g| (g - hop.to).norm() < 1e-12));
        }
        let mut ends = walk.markers.clone();
        ends.dedup();
        assert_eq!(ends.len(), 2, "markers never share a slot");
        assert_valid_walk(&start, &target, &coverage, &walk);
    }

    #[test]
    fn huge_coordinates_end_instead_of_spinning() {
        let coverage = RadiusCoverage { radius: 1.5e7 };
        let walk = walk_to_coverage(
            &[p1(0.0), p1(1e7)],
            &p1(5e7),
            &coverage,
            Rest::Anywhere,
            WalkOptions::default(),
        )
        .unwrap();
        assert!(!walk.hops.is_empty());
        assert!(matches!(
            walk_to_coverage(
                &[p1(-1e308), p1(0.1)],
                &p1(1e308),
                &RadiusCoverage { radius: 1.0 },
                Rest::Anywhere,
                WalkOptions::default()
            ),
            Err(WalkError::NonFinite { .. })
        ));
    }

    #[test]
    fn impossible_walks_are_errors() {
        let coverage = RadiusCoverage { radius: 0.2 };
        // One marker: nothing covers it while it moves.
        assert_eq!(
            walk_to_coverage(
                &[p1(0.0)],
                &p1(1.0),
                &coverage,
                Rest::Anywhere,
                WalkOptions::default()
            ),
            Err(WalkError::Stranded { hops: 0 })
        );
        // Two markers too far apart to cover each other.
        assert_eq!(
            walk_to_coverage(
                &[p1(0.0), p1(0.5)],
                &p1(2.0),
                &coverage,
                Rest::Anywhere,
                WalkOptions::default()
            ),
            Err(WalkError::Stranded { hops: 0 })
        );
        assert_eq!(
            walk_to_coverage::<1>(
                &[],
                &p1(1.0),
                &coverage,
                Rest::Anywhere,
                WalkOptions::default()
            ),
            Err(WalkError::NoMarkers)
        );
        assert!(matches!(
            walk_to_coverage(
                &[p1(0.0), p1(f64::NAN)],
                &p1(1.0),
                &coverage,
                Rest::Anywhere,
                WalkOptions::default()
            ),
            Err(WalkError::NonFinite { .. })
        ));
        assert_eq!(
            walk_to_coverage(
                &[p1(0.0), p1(0.1)],
                &p1(100.0),
                &coverage,
                Rest::Anywhere,
                WalkOptions {
                    max_hops: 3,
                    ..WalkOptions::default()
                }
            ),
            Err(WalkError::TooManyHops { limit: 3 })
        );
    }
}
