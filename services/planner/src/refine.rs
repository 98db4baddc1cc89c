//! Convex refinement of a cluster's marker destinations (`breadcrumb plan --refine`).
//!
//! Algorithm 2 puts the markers on `m` mutually farthest slots of a cluster: spread out, but at
//! the cluster's rim, so the slots in the middle are far from every marker. The refinement moves
//! the destinations to minimise the worst distance from a slot of the cluster to its assigned
//! marker (the nearest one), as a second-order cone program solved by clarabel:
//!
//! ```text
//! minimise   t
//! subject to ‖p_s − d_a(s)‖ ≤ t           for every slot s (a(s): its marker)
//!            ‖d_i − d_j‖ ≤ r              for every edge (i, j) of the destinations' spanning tree
//!            n_e · d_i ≤ c_e              for every marker i and edge e of the cluster's hull
//! ```
//!
//! The spanning tree (minimum, over the farthest-point destinations) keeps every marker within
//! coverage of another, so the markers stay linked; the hull keeps them over the cluster's
//! support. The farthest-point destinations satisfy every constraint, so the program is always
//! feasible. Assignment and program alternate (a minimax Lloyd iteration) until the assignment
//! is stable. The continuous destinations then snap to free slots of the cluster (distinct, the
//! nearest pairs first); the snapped set is kept only if it is still linked and its worst distance
//! beats the farthest-point one, so refinement never makes a cluster worse by its own measure.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SecondOrderConeT,
    SolverStatus, SupportedConeT,
};

use crate::cluster::{convex_hull, slot_centre_m};
use crate::structure::Slot;

/// Rounds of assignment and cone program at most.
const MAX_ROUNDS: usize = 6;

/// What refining one cluster's destinations did.
#[derive(Debug, Clone, PartialEq)]
pub struct Refinement {
    /// The refined destinations, or the farthest-point ones if refining did not help (an
    /// analysis: the planner's stations are its own, see `PlanOptions::refine`).
    pub destinations: Vec<Slot>,
    /// Worst distance from a slot to its nearest farthest-point destination, metres.
    pub worst_before_m: f64,
    /// Worst distance from a slot to its nearest destination of `destinations`, metres.
    pub worst_after_m: f64,
    /// The cone program's optimum before snapping to slots, metres.
    pub continuous_worst_m: f64,
    /// Whether `destinations` differ from the farthest-point ones.
    pub adopted: bool,
    /// Rounds of assignment and cone program run.
    pub rounds: usize,
}

/// Why a cluster could not be refined (the planner then keeps the farthest-point destinations).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RefineError {
    /// Clarabel did not solve the program.
    #[error("the cone program was not solved: {0}")]
    NotSolved(String),
    /// Clarabel refused the problem's data.
    #[error("clarabel refused the cone program: {0}")]
    Setup(String),
}

/// Worst distance from a slot of `slots` to its nearest of `destinations`, metres (horizontal).
#[must_use]
pub fn worst_distance_m(slots: &[Slot], destinations: &[Slot], cell: f64) -> f64 {
    let d: Vec<[f64; 2]> = destinations
        .iter()
        .map(|&s| slot_centre_m(s, cell))
        .collect();
    slots
        .iter()
        .map(|&s| nearest(slot_centre_m(s, cell), &d).1)
        .fold(0.0, f64::max)
}

fn nearest(p: [f64; 2], d: &[[f64; 2]]) -> (usize, f64) {
    d.iter()
        .enumerate()
        .map(|(i, q)| (i, (p[0] - q[0]).hypot(p[1] - q[1])))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap_or((0, f64::INFINITY))
}

/// Refines the destinations `initial` (slots of `slots`, pairwise within `radius_m`) of one
/// cluster; see the module documentation.
///
/// # Errors
/// [`RefineError`] if clarabel does not solve a program.
pub fn refine_destinations(
    slots: &[Slot],
    initial: &[Slot],
    cell: f64,
    radius_m: f64,
) -> Result<Refinement, RefineError> {
    let worst_before_m = worst_distance_m(slots, initial, cell);
    let unchanged = |rounds, continuous| Refinement {
        destinations: initial.to_vec(),
        worst_before_m,
        worst_after_m: worst_before_m,
        continuous_worst_m: continuous,
        adopted: false,
        rounds,
    };
    if initial.len() < 2 || slots.len() <= initial.len() {
        return Ok(unchanged(0, worst_before_m));
    }
    let p: Vec<[f64; 2]> = slots.iter().map(|&s| slot_centre_m(s, cell)).collect();
    let mut d: Vec<[f64; 2]> = initial.iter().map(|&s| slot_centre_m(s, cell)).collect();
    let tree = spanning_tree(&d);
    let hull = half_planes(&p);
    let mut assignment: Vec<usize> = p.iter().map(|&q| nearest(q, &d).0).collect();
    let mut continuous = worst_before_m;
    let mut rounds = 0;
    while rounds < MAX_ROUNDS {
        rounds += 1;
        let (solved, t) = solve(&p, &assignment, &tree, &hull, d.len(), radius_m)?;
        if t >= continuous - 1e-9 {
            break;
        }
        continuous = t;
        d = solved;
        let next: Vec<usize> = p.iter().map(|&q| nearest(q, &d).0).collect();
        if next == assignment {
            break;
        }
        assignment = next;
    }
    let snapped = snap(slots, &p, &d);
    let worst_after_m = worst_distance_m(slots, &snapped, cell);
    let linked = crate::choose::linked(&snapped, cell, radius_m);
    if linked && worst_after_m < worst_before_m - 1e-9 {
        Ok(Refinement {
            destinations: snapped,
            worst_before_m,
            worst_after_m,
            continuous_worst_m: continuous,
            adopted: true,
            rounds,
        })
    } else {
        Ok(unchanged(rounds, continuous))
    }
}

/// The minimum spanning tree's edges over `d` (Prim; m is small).
fn spanning_tree(d: &[[f64; 2]]) -> Vec<(usize, usize)> {
    let n = d.len();
    let dist = |a: usize, b: usize| (d[a][0] - d[b][0]).hypot(d[a][1] - d[b][1]);
    let mut inside = vec![false; n];
    inside[0] = true;
    let mut edges = Vec::with_capacity(n.saturating_sub(1));
    for _ in 1..n {
        let mut best: Option<(usize, usize, f64)> = None;
        for a in (0..n).filter(|&a| inside[a]) {
            for b in (0..n).filter(|&b| !inside[b]) {
                let w = dist(a, b);
                if best.is_none_or(|(_, _, bw)| w < bw) {
                    best = Some((a, b, w));
                }
            }
        }
        if let Some((a, b, _)) = best {
            inside[b] = true;
            edges.push((a, b));
        }
    }
    edges
}

/// The support as half-planes `n · x <= c`: the hull's edges; for slots on one line, that line
/// (both sides) and the segment's ends.
fn half_planes(p: &[[f64; 2]]) -> Vec<([f64; 2], f64)> {
    let hull = convex_hull(p);
    let dot = |n: [f64; 2], x: [f64; 2]| n[0] * x[0] + n[1] * x[1];
    match hull.len() {
        0 => Vec::new(),
        1 => {
            let a = hull[0];
            vec![
                ([1.0, 0.0], a[0]),
                ([-1.0, 0.0], -a[0]),
                ([0.0, 1.0], a[1]),
                ([0.0, -1.0], -a[1]),
            ]
        }
        2 => {
            let (a, b) = (hull[0], hull[1]);
            let u = [b[0] - a[0], b[1] - a[1]];
            let n = [-u[1], u[0]];
            let neg = |v: [f64; 2]| [-v[0], -v[1]];
            vec![
                (n, dot(n, a)),
                (neg(n), -dot(n, a)),
                (u, dot(u, b)),
                (neg(u), -dot(u, a)),
            ]
        }
        h => (0..h)
            .map(|i| {
                let (a, b) = (hull[i], hull[(i + 1) % h]);
                // Counter-clockwise hull: the outward normal of edge a -> b is (dy, -dx).
                let n = [b[1] - a[1], a[0] - b[0]];
                (n, dot(n, a))
            })
            .collect(),
    }
}

/// Solves the cone program for a fixed assignment: the destinations and the worst distance.
fn solve(
    p: &[[f64; 2]],
    assignment: &[usize],
    tree: &[(usize, usize)],
    hull: &[([f64; 2], f64)],
    m: usize,
    radius_m: f64,
) -> Result<(Vec<[f64; 2]>, f64), RefineError> {
    // Variables: x = [d_0x, d_0y, ..., d_(m-1)x, d_(m-1)y, t]; constraints A x + s = b, s in K.
    let n = 2 * m + 1;
    let t = 2 * m;
    let (mut rows, mut cols, mut vals, mut b) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut push = |r: usize, c: usize, v: f64| {
        rows.push(r);
        cols.push(c);
        vals.push(v);
    };
    let mut cones: Vec<SupportedConeT<f64>> = Vec::new();
    let mut row = 0;
    // Support: n_e . d_i + s = c_e, s >= 0.
    for i in 0..m {
        for &(nrm, c) in hull {
            push(row, 2 * i, nrm[0]);
            push(row, 2 * i + 1, nrm[1]);
            b.push(c);
            row += 1;
        }
    }
    if row > 0 {
        cones.push(NonnegativeConeT(row));
    }
    // Each slot: (t, p - d) in the second-order cone: s = (t, p_x - d_x, p_y - d_y).
    for (q, &i) in p.iter().zip(assignment) {
        push(row, t, -1.0);
        b.push(0.0);
        push(row + 1, 2 * i, 1.0);
        b.push(q[0]);
        push(row + 2, 2 * i + 1, 1.0);
        b.push(q[1]);
        row += 3;
        cones.push(SecondOrderConeT(3));
    }
    // Each tree edge: (r, d_i - d_j) in the second-order cone.
    for &(i, j) in tree {
        b.push(radius_m);
        for axis in 0..2 {
            push(row + 1 + axis, 2 * i + axis, -1.0);
            push(row + 1 + axis, 2 * j + axis, 1.0);
            b.push(0.0);
        }
        row += 3;
        cones.push(SecondOrderConeT(3));
    }
    let a = CscMatrix::new_from_triplets(row, n, rows, cols, vals);
    let pm = CscMatrix::<f64>::zeros((n, n));
    let mut q = vec![0.0; n];
    q[t] = 1.0;
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .max_iter(200)
        .build()
        .map_err(|e| RefineError::Setup(e.to_string()))?;
    let mut solver = DefaultSolver::new(&pm, &q, &a, &b, &cones, settings)
        .map_err(|e| RefineError::Setup(format!("{e:?}")))?;
    solver.solve();
    match solver.solution.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => {}
        other => return Err(RefineError::NotSolved(format!("{other:?}"))),
    }
    let x = &solver.solution.x;
    let d = (0..m).map(|i| [x[2 * i], x[2 * i + 1]]).collect();
    Ok((d, x[t]))
}

/// Snaps the continuous destinations `d` to distinct slots of the cluster, nearest pairs first.
fn snap(slots: &[Slot], p: &[[f64; 2]], d: &[[f64; 2]]) -> Vec<Slot> {
    let mut pairs: Vec<(f64, usize, usize)> = Vec::with_capacity(d.len() * p.len());
    for (i, di) in d.iter().enumerate() {
        for (s, ps) in p.iter().enumerate() {
            pairs.push(((di[0] - ps[0]).hypot(di[1] - ps[1]), i, s));
        }
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut chosen: Vec<Option<Slot>> = vec![None; d.len()];
    let mut taken = vec![false; p.len()];
    for (_, i, s) in pairs {
        if chosen[i].is_none() && !taken[s] {
            chosen[i] = Some(slots[s]);
            taken[s] = true;
        }
    }
    chosen.into_iter().flatten().collect()
}

/// `q` slots of `slots` as far from each other as possible: the subset maximising the smallest
/// pairwise distance (ties: the larger sum, then the first found), exactly when there are at
/// most 20 000 subsets, else greedily (farthest-point: start from the slot farthest from the
/// centre, add the slot farthest from those chosen).
#[must_use]
pub fn farthest_slots(slots: &[Slot], q: usize) -> Vec<Slot> {
    let n = slots.len();
    let q = q.min(n);
    if q == 0 {
        return Vec::new();
    }
    let d = |a: Slot, b: Slot| f64::from(a[0] - b[0]).hypot(f64::from(a[1] - b[1]));
    let subsets = (0..q).fold(1.0_f64, |acc, i| acc * (n - i) as f64 / (i + 1) as f64);
    if subsets <= 20_000.0 {
        let mut best: Option<(f64, f64, Vec<usize>)> = None;
        let mut idx: Vec<usize> = (0..q).collect();
        loop {
            let mut min = f64::INFINITY;
            let mut sum = 0.0;
            for a in 0..q {
                for b in a + 1..q {
                    let v = d(slots[idx[a]], slots[idx[b]]);
                    min = min.min(v);
                    sum += v;
                }
            }
            let better = best.as_ref().is_none_or(|(bm, bs, _)| {
                min > *bm + 1e-12 || (min > *bm - 1e-12 && sum > *bs + 1e-12)
            });
            if better {
                best = Some((min, sum, idx.clone()));
            }
            // Next combination in lexicographic order.
            let Some(pos) = (0..q).rev().find(|&p| idx[p] < n - q + p) else {
                break;
            };
            idx[pos] += 1;
            for p in pos + 1..q {
                idx[p] = idx[p - 1] + 1;
            }
        }
        return best.map_or_else(Vec::new, |(_, _, idx)| {
            idx.iter().map(|&i| slots[i]).collect()
        });
    }
    let cx = slots.iter().map(|s| f64::from(s[0])).sum::<f64>() / n as f64;
    let cy = slots.iter().map(|s| f64::from(s[1])).sum::<f64>() / n as f64;
    let first = slots
        .iter()
        .copied()
        .max_by(|a, b| {
            let da = (f64::from(a[0]) - cx).hypot(f64::from(a[1]) - cy);
            let db = (f64::from(b[0]) - cx).hypot(f64::from(b[1]) - cy);
            da.total_cmp(&db).then(b.cmp(a))
        })
        .unwrap_or(slots[0]);
    let mut chosen = vec![first];
    let mut nearest: Vec<f64> = slots.iter().map(|&s| d(s, first)).collect();
    while chosen.len() < q {
        let (i, _) = nearest
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1).then(b.0.cmp(&a.0)))
            .unwrap_or((0, &0.0));
        chosen.push(slots[i]);
        for (k, &s) in slots.iter().enumerate() {
            nearest[k] = nearest[k].min(d(s, slots[i]));
        }
    }
    chosen
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(n: i32) -> Vec<Slot> {
        let mut s = Vec::new();
        for i in 0..n {
            for j in 0..n {
                s.push([i, j, 0]);
            }
        }
        s
    }

    #[test]
    fn refinement_pulls_rim_destinations_inward_and_keeps_them_linked() {
        let slots = square(4); // 1.6 m square of 0.4 m cells, width 1.7 m
        let initial = farthest_slots(&slots, 3);
        let r = 1.8;
        let got = refine_destinations(&slots, &initial, 0.4, r).expect("solves");
        assert!(got.adopted, "{got:?}");
        assert!(got.worst_after_m < got.worst_before_m - 0.1, "{got:?}");
        assert!(
            got.continuous_worst_m <= got.worst_after_m + 1e-6,
            "{got:?}"
        );
        assert!(crate::choose::linked(&got.destinations, 0.4, r));
        let mut d = got.destinations.clone();
        d.sort_unstable();
        d.dedup();
        assert_eq!(d.len(), 3, "distinct slots");
        assert!(got.destinations.iter().all(|s| slots.contains(s)));
        // The measure is the one reported.
        assert!(
            (worst_distance_m(&slots, &got.destinations, 0.4) - got.worst_after_m).abs() < 1e-12
        );
    }

    #[test]
    fn the_coverage_tree_binds_when_the_radius_is_tight() {
        // A 1 x 8 row: two markers at its ends are 2.8 m apart; with r = 1.0 they may not drift
        // further apart than 1 m, so the optimum is worse than the unconstrained 0.6 m.
        let slots: Vec<Slot> = (0..8).map(|i| [i, 0, 0]).collect();
        let initial = vec![[3, 0, 0], [5, 0, 0]];
        let tight = refine_destinations(&slots, &initial, 0.4, 0.8).expect("solves");
        let loose = refine_destinations(&slots, &initial, 0.4, 3.0).expect("solves");
        assert!(
            tight.continuous_worst_m > loose.continuous_worst_m + 0.1,
            "{tight:?} {loose:?}"
        );
        assert!((loose.continuous_worst_m - 0.6).abs() < 1e-3, "{loose:?}");
        assert!(crate::choose::linked(&tight.destinations, 0.4, 0.8));
    }

    #[test]
    fn small_clusters_are_left_alone() {
        let slots = vec![[0, 0, 1], [1, 0, 1]];
        let got = refine_destinations(&slots, &slots, 0.4, 1.5).expect("trivial");
        assert!(!got.adopted);
        assert_eq!(got.destinations, slots);
    }
}
