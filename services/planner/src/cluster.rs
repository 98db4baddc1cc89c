//! ClusterUntilRadius of Algorithm 2 (NOTES §5): split a layer into the fewest k-means clusters
//! whose widths stay within the coverage radius and which each hold at least `m` slots.

use rand_xoshiro::Xoshiro256Plus;
use rand_xoshiro::rand_core::SeedableRng;

use crate::structure::Slot;

/// Why a layer could not be clustered.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ClusterError {
    /// Nothing to cluster.
    #[error("layer has no slot to cluster")]
    Empty,
    /// A bad radius.
    #[error("cluster width bound {0} m must be positive and finite")]
    BadRadius(f64),
    /// Not even one slot per cluster keeps the width within the bound (cannot happen for a
    /// positive radius, kept for completeness of the search).
    #[error("no clustering of the layer keeps every cluster within {radius_m} m")]
    Unreachable {
        /// The bound, metres.
        radius_m: f64,
    },
    /// k-means asked for no cluster or more clusters than points.
    #[error("k-means with {k} clusters failed: {detail}")]
    KMeans {
        /// Clusters asked for.
        k: usize,
        /// What was wrong.
        detail: String,
    },
}

/// A clustering of one layer.
#[derive(Debug, Clone, PartialEq)]
pub struct Clusters {
    /// The clusters' slots, each sorted; clusters in order of their smallest slot.
    pub members: Vec<Vec<Slot>>,
    /// Each cluster's width: the largest distance between two of its slot centres, metres.
    pub widths_m: Vec<f64>,
    /// Each cluster's centre: the mean of its slot centres (x, y), metres.
    pub centres_m: Vec<[f64; 2]>,
}

/// The (x, y) centre of a slot's cube, metres.
#[must_use]
pub fn slot_centre_m(slot: Slot, cell_size_m: f64) -> [f64; 2] {
    [
        (f64::from(slot[0]) + 0.5) * cell_size_m,
        (f64::from(slot[1]) + 0.5) * cell_size_m,
    ]
}

/// The largest distance between two of `points`: over the convex hull's vertices (Andrew's
/// monotone chain), so a cluster of n slots costs O(n log n + h²), not O(n²).
#[must_use]
pub fn width_m(points: &[[f64; 2]]) -> f64 {
    let hull = convex_hull(points);
    let mut best = 0.0_f64;
    for (i, a) in hull.iter().enumerate() {
        for b in &hull[i + 1..] {
            best = best.max((a[0] - b[0]).hypot(a[1] - b[1]));
        }
    }
    best
}

/// The convex hull of `points` (Andrew's monotone chain): its vertices counter-clockwise, without
/// collinear ones; one or two points when all of `points` coincide or lie on a line.
#[must_use]
pub fn convex_hull(points: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let mut p: Vec<[f64; 2]> = points.to_vec();
    p.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    p.dedup();
    if p.len() < 3 {
        return p;
    }
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let mut hull: Vec<[f64; 2]> = Vec::with_capacity(2 * p.len());
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &[f64; 2]>> = if pass == 0 {
            Box::new(p.iter())
        } else {
            Box::new(p.iter().rev())
        };
        for &q in iter {
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], q) <= 0.0
            {
                hull.pop();
            }
            hull.push(q);
        }
        hull.pop();
    }
    hull
}

/// The farthest-point traversal (Gonzalez) of `points` from a seeded first point: `order[..k]`
/// are `k` well-spread centres for any `k`, and `radii[k - 1]` is the largest distance from a
/// point to its nearest of them. Stops once that radius is at most `stop_radius_m`.
///
/// Two facts the search uses: the first `k` centres plus the farthest remaining point are `k + 1`
/// points pairwise more than `radii[k - 1]` apart, so if any `k` clusters of width at most `r`
/// exist, two of them share a cluster and `radii[k - 1] <= r`; and seeding k-means with them
/// makes it deterministic and O(n k) to start (k-means++ costs O(n k²)).
#[must_use]
pub fn farthest_point_order(
    points: &[[f64; 2]],
    seed: u64,
    stop_radius_m: f64,
) -> (Vec<usize>, Vec<f64>) {
    let n = points.len();
    if n == 0 {
        return (Vec::new(), Vec::new());
    }
    let mut rng = Xoshiro256Plus::seed_from_u64(seed);
    let first = (rand_xoshiro::rand_core::RngCore::next_u64(&mut rng) % n as u64) as usize;
    let d = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
    let mut nearest: Vec<f64> = points.iter().map(|&p| d(p, points[first])).collect();
    let mut order = vec![first];
    let mut radii = Vec::new();
    loop {
        let (far, &r) = nearest
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1).then(b.0.cmp(&a.0)))
            .unwrap_or((0, &0.0));
        radii.push(r);
        if r <= stop_radius_m || order.len() == n {
            return (order, radii);
        }
        order.push(far);
        let q = points[far];
        for (k, p) in points.iter().enumerate() {
            nearest[k] = nearest[k].min(d(*p, q));
        }
    }
}

/// Lloyd iterations at most, as linfa's `max_n_iterations`.
const KMEANS_MAX_ITERATIONS: usize = 100;
/// Convergence: the centroids moved less than this in all (L2 over every coordinate), metres.
const KMEANS_TOLERANCE: f64 = 1e-6;

/// Squared distance of two plane points, summed in the order linfa's `sq_l2_dist` sums.
#[inline]
fn sq_dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    let mut r = 0.0;
    let d0 = a[0] - b[0];
    r += d0 * d0;
    let d1 = a[1] - b[1];
    r += d1 * d1;
    r
}

/// The index of the nearest centroid (the first on a tie) and its squared distance.
#[inline]
fn closest(centroids: &[[f64; 2]], p: [f64; 2]) -> usize {
    let mut best = 0;
    let mut best_d = f64::INFINITY;
    for (i, &c) in centroids.iter().enumerate() {
        let d = sq_dist(c, p);
        if d < best_d {
            best = i;
            best_d = d;
        }
    }
    best
}

/// k-means of plane points from the centroids `start`: linfa-clustering 0.8's algorithm
/// (Lloyd's iteration in its "m_k-means" form, where each old centroid counts as one more member
/// of its cluster so none empties), step for step and sum for sum, so its labels are linfa's
/// (the test `lloyd_is_linfas_kmeans` holds them to it). Returns each point's cluster.
///
/// Written out rather than called because the layer clustering is the planner's hot loop: linfa
/// is generic over dimension and distance and walks ndarray row views, about ten times slower on
/// 2-D points than this flat loop (ClusterUntilRadius runs k-means a dozen times per layer).
fn lloyd(
    points: &[[f64; 2]],
    mut centroids: Vec<[f64; 2]>,
    max_iterations: usize,
    tolerance: f64,
) -> Vec<usize> {
    let k = centroids.len();
    let mut labels = vec![0usize; points.len()];
    let mut sums = vec![[0.0f64; 2]; k];
    let mut counts = vec![0usize; k];
    for _ in 0..max_iterations {
        sums.fill([0.0, 0.0]);
        counts.fill(1);
        for (p, label) in points.iter().zip(&mut labels) {
            let c = closest(&centroids, *p);
            *label = c;
            sums[c][0] += p[0];
            sums[c][1] += p[1];
            counts[c] += 1;
        }
        let mut moved = 0.0;
        for ((c, s), &n) in centroids.iter_mut().zip(&sums).zip(&counts) {
            let n = n as f64;
            let new = [(s[0] + c[0]) / n, (s[1] + c[1]) / n];
            let d0 = c[0] - new[0];
            moved += d0 * d0;
            let d1 = c[1] - new[1];
            moved += d1 * d1;
            *c = new;
        }
        if moved.sqrt() < tolerance {
            break;
        }
    }
    for (p, label) in points.iter().zip(&mut labels) {
        *label = closest(&centroids, *p);
    }
    labels
}

/// k-means of `slots` into `k` clusters (`lloyd`), started from the first `k` points of the
/// seeded farthest-point traversal, widths computed from the labels.
///
/// # Errors
/// [`ClusterError::KMeans`].
pub fn kmeans(
    slots: &[Slot],
    cell_size_m: f64,
    k: usize,
    seed: u64,
) -> Result<Clusters, ClusterError> {
    let centres: Vec<[f64; 2]> = slots
        .iter()
        .map(|&s| slot_centre_m(s, cell_size_m))
        .collect();
    let (order, _) = farthest_point_order(&centres, seed, 0.0);
    kmeans_from(slots, &centres, &order[..k.min(order.len())])
}

fn kmeans_from(
    slots: &[Slot],
    centres: &[[f64; 2]],
    init: &[usize],
) -> Result<Clusters, ClusterError> {
    let k = init.len();
    if k == 0 || k > centres.len() {
        return Err(ClusterError::KMeans {
            k,
            detail: format!("{k} clusters of {} points", centres.len()),
        });
    }
    let start: Vec<[f64; 2]> = init.iter().map(|&i| centres[i]).collect();
    let labels = lloyd(centres, start, KMEANS_MAX_ITERATIONS, KMEANS_TOLERANCE);
    let mut members: Vec<Vec<Slot>> = vec![Vec::new(); k];
    let mut points: Vec<Vec<[f64; 2]>> = vec![Vec::new(); k];
    for (i, &label) in labels.iter().enumerate() {
        members[label].push(slots[i]);
        points[label].push(centres[i]);
    }
    let mut clusters: Vec<(Vec<Slot>, Vec<[f64; 2]>)> = members
        .into_iter()
        .zip(points)
        .filter(|(m, _)| !m.is_empty())
        .map(|(mut m, p)| {
            m.sort_unstable();
            (m, p)
        })
        .collect();
    clusters.sort_unstable_by_key(|(m, _)| m[0]);
    let widths_m = clusters.iter().map(|(_, p)| width_m(p)).collect();
    let centres_m = clusters
        .iter()
        .map(|(_, p)| {
            let n = p.len() as f64;
            [
                p.iter().map(|q| q[0]).sum::<f64>() / n,
                p.iter().map(|q| q[1]).sum::<f64>() / n,
            ]
        })
        .collect();
    Ok(Clusters {
        members: clusters.into_iter().map(|(m, _)| m).collect(),
        widths_m,
        centres_m,
    })
}

/// ClusterUntilRadius: the smallest `k` (binary search) whose k-means clusters are all at most
/// `radius_m` wide; then, from that `k` up, the first whose clusters also each hold at least
/// `min_slots` slots (the two conditions pull apart, NOTES §5). If no `k` up to twice the
/// first meets both (a layer of fewer than `min_slots` slots, say), the width-only clustering
/// is returned: the size condition is a preference of the marker placement, the width a
/// requirement of coverage.
///
/// The search starts at the first `k` whose farthest-point radius is at most `radius_m` (no
/// smaller `k` can fit, see [`farthest_point_order`]), doubles until k-means fits, then bisects.
///
/// # Errors
/// [`ClusterError`].
pub fn cluster_until_radius(
    slots: &[Slot],
    cell_size_m: f64,
    radius_m: f64,
    min_slots: usize,
    seed: u64,
) -> Result<Clusters, ClusterError> {
    if slots.is_empty() {
        return Err(ClusterError::Empty);
    }
    if !(radius_m.is_finite() && radius_m > 0.0) {
        return Err(ClusterError::BadRadius(radius_m));
    }
    let n = slots.len();
    let centres: Vec<[f64; 2]> = slots
        .iter()
        .map(|&s| slot_centre_m(s, cell_size_m))
        .collect();
    let (order, radii) = farthest_point_order(&centres, seed, 0.0);
    let fits = |c: &Clusters| c.widths_m.iter().all(|&w| w <= radius_m + 1e-9);
    let run = |k: usize| kmeans_from(slots, &centres, &order[..k.min(order.len())]);
    let k_lo = radii
        .iter()
        .position(|&r| r <= radius_m + 1e-9)
        .map_or(n, |i| i + 1);
    // Doubling from k_lo to the first k that fits (k = n always does: one slot each, width 0),
    // then bisection below it.
    let mut hi = k_lo;
    let mut lo = k_lo;
    let mut best = loop {
        let c = run(hi)?;
        if fits(&c) {
            break Some(c);
        }
        if hi >= n {
            break None;
        }
        lo = hi + 1;
        hi = (2 * hi).min(n);
    };
    while lo < hi {
        let mid = lo + (hi - lo) / 2;
        let c = run(mid)?;
        if fits(&c) {
            hi = mid;
            best = Some(c);
        } else {
            lo = mid + 1;
        }
    }
    let first = match best {
        Some(c) => c,
        None => run(hi)?,
    };
    if !fits(&first) {
        return Err(ClusterError::Unreachable { radius_m });
    }
    if first.members.iter().all(|m| m.len() >= min_slots) {
        return Ok(first);
    }
    for k in hi + 1..=(2 * hi).min(n) {
        let c = run(k)?;
        if fits(&c) && c.members.iter().all(|m| m.len() >= min_slots) {
            return Ok(c);
        }
    }
    Ok(first)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(side: i32) -> Vec<Slot> {
        (0..side)
            .flat_map(|j| (0..side).map(move |i| [i, j, 0]))
            .collect()
    }

    #[test]
    fn width_is_the_largest_pairwise_distance() {
        let pts = [
            [0.0, 0.0],
            [1.0, 0.0],
            [1.0, 1.0],
            [0.0, 1.0],
            [0.5, 0.5],
            [0.2, 0.9],
        ];
        assert!((width_m(&pts) - 2.0_f64.sqrt()).abs() < 1e-12);
        assert_eq!(width_m(&[[1.0, 1.0]]), 0.0);
        assert!((width_m(&[[0.0, 0.0], [3.0, 4.0]]) - 5.0).abs() < 1e-12);
        // Collinear points.
        assert!((width_m(&[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]) - 2.0).abs() < 1e-12);
    }

    /// linfa-clustering's k-means from the same start, labels per point.
    fn linfa_labels(points: &[[f64; 2]], start: &[[f64; 2]]) -> Vec<usize> {
        use linfa::DatasetBase;
        use linfa::traits::{Fit, Predict};
        use linfa_clustering::{KMeans, KMeansInit};
        use ndarray::Array2;
        let data = Array2::from_shape_fn((points.len(), 2), |(i, j)| points[i][j]);
        let init = Array2::from_shape_fn((start.len(), 2), |(i, j)| start[i][j]);
        let model = KMeans::params_with_rng(start.len(), Xoshiro256Plus::seed_from_u64(0))
            .init_method(KMeansInit::Precomputed(init))
            .n_runs(1)
            .max_n_iterations(KMEANS_MAX_ITERATIONS as u64)
            .tolerance(KMEANS_TOLERANCE)
            .fit(&DatasetBase::from(data.clone()))
            .unwrap();
        model.predict(&data).to_vec()
    }

    #[test]
    fn lloyd_is_linfas_kmeans() {
        // Grid layers (ties between equidistant centroids everywhere), a pyramid's rings and
        // scattered points, at the k the search visits.
        let mut rng = Xoshiro256Plus::seed_from_u64(3);
        let scattered: Vec<[f64; 2]> = (0..700)
            .map(|_| {
                let u = rand_xoshiro::rand_core::RngCore::next_u64(&mut rng);
                [(u >> 40) as f64 * 1e-5, (u & 0xff_ffff) as f64 * 1e-5]
            })
            .collect();
        let ring: Vec<[f64; 2]> = square(30)
            .into_iter()
            .filter(|s| s[0].min(s[1]).min(29 - s[0]).min(29 - s[1]) < 4)
            .map(|s| slot_centre_m(s, 0.2))
            .collect();
        let grid: Vec<[f64; 2]> = square(40).iter().map(|&s| slot_centre_m(s, 0.2)).collect();
        let mut compared = 0;
        for points in [&grid, &ring, &scattered] {
            let (order, _) = farthest_point_order(points, 5, 0.0);
            for k in [1, 2, 7, 40, 97, 150] {
                let start: Vec<[f64; 2]> = order[..k].iter().map(|&i| points[i]).collect();
                let ours = lloyd(
                    points,
                    start.clone(),
                    KMEANS_MAX_ITERATIONS,
                    KMEANS_TOLERANCE,
                );
                assert_eq!(ours, linfa_labels(points, &start), "k = {k}");
                compared += 1;
            }
        }
        assert_eq!(compared, 18);
    }

    #[test]
    fn clusters_respect_the_radius_and_are_deterministic() {
        let slots = square(20);
        let a = cluster_until_radius(&slots, 0.4, 1.5, 3, 7).unwrap();
        assert!(
            a.widths_m.iter().all(|&w| w <= 1.5 + 1e-9),
            "{:?}",
            a.widths_m
        );
        assert!(a.members.iter().all(|m| m.len() >= 3));
        assert_eq!(a.members.iter().map(Vec::len).sum::<usize>(), 400);
        // Widths are measured from the members, not from linfa's centroids.
        for (m, &w) in a.members.iter().zip(&a.widths_m) {
            let p: Vec<[f64; 2]> = m.iter().map(|&s| slot_centre_m(s, 0.4)).collect();
            assert_eq!(width_m(&p), w);
        }
        // An 8 m x 8 m layer in clusters at most 1.5 m wide needs at least (8 / 1.5)² / 2 of
        // them (a set of diameter 1.5 covers less than a 1.5 m square).
        assert!(a.members.len() >= 14, "{}", a.members.len());
        // And the search found the smallest such k among its candidates: one fewer does not fit.
        let fewer = kmeans(&slots, 0.4, a.members.len() - 1, 7).unwrap();
        assert!(
            fewer.widths_m.iter().any(|&w| w > 1.5 + 1e-9)
                || fewer.members.iter().any(|m| m.len() < 3)
        );
        let b = cluster_until_radius(&slots, 0.4, 1.5, 3, 7).unwrap();
        assert_eq!(a, b);
        // One cluster when the layer fits in the radius.
        let small = cluster_until_radius(&square(3), 0.4, 2.0, 3, 1).unwrap();
        assert_eq!(small.members.len(), 1);
    }

    #[test]
    fn bad_input_is_refused() {
        assert_eq!(
            cluster_until_radius(&[], 0.4, 1.0, 3, 1),
            Err(ClusterError::Empty)
        );
        assert!(matches!(
            cluster_until_radius(&square(2), 0.4, f64::NAN, 3, 1),
            Err(ClusterError::BadRadius(_))
        ));
    }
}
