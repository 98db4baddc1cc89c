//! Algorithm 2 of the paper, the layer-by-layer traversal (NOTES §5).
//!
//! For each layer, bottom up: [`cluster_until_radius`] splits it into clusters at most `r` wide
//! holding at least `m` slots; [`find_tour`] orders the clusters' centres; in each cluster `m`
//! mutually farthest slots become the markers' destinations; the markers walk there by the
//! hopping gait of [`walk_to_coverage`] over real rest positions (the foundation and the tops of
//! placed blocks, never a slot a marker or block holds) and then hop onto the destinations; every
//! other block of the cluster is placed; then each marker moves onto the nearest placed block of
//! the cluster, one layer up, and a block is placed where it stood.
//!
//! The planner keeps its state in a [`Replay`], so every action it emits is checked against the
//! plan's invariants as it is made, and the finished plan is validated again before it is
//! returned: an invalid plan is never emitted.
//!
//! Beyond the paper: a layer of several separate parts is planned like any other (markers walk
//! between the parts over whatever rest positions lie between, the foundation included); a
//! part the markers cannot reach gets [`AssembleError::Stranded`] naming the layer and its parts.
//! The gait only picks up a marker whose removal leaves the others linked by coverage, so no
//! marker is left behind.

use std::collections::HashSet;

use breadcrumb_noise::Domain;
use rayon::prelude::*;
use serde_json::json;

use crate::check::segment_blocked;
use crate::cluster::{ClusterError, Clusters, cluster_until_radius, slot_centre_m};
use crate::plan::{Action, MarkerStart, Plan, PlanError, Replay, SCHEMA, covers, describe};
use crate::refine::{RefineError, Refinement, refine_destinations};
use crate::structure::{Slot, Structure, components};
use crate::tour::find_tour;
use crate::walk::{Point, Rest, WalkError, WalkOptions, walk_to_coverage};

/// Largest coverage radius accepted, metres: far beyond any marker's reach (the shipped
/// calibration's domain ends 2.1 m from the camera), and a bound on the planner's search windows.
pub const MAX_RADIUS_M: f64 = 20.0;

/// Parameters of a plan.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanOptions {
    /// Coverage radius `r`, metres.
    pub radius_m: f64,
    /// Seed of k-means.
    pub seed: u64,
    /// When the markers on a cluster step up onto its blocks.
    pub step_up: StepUp,
    /// Camera height above the surface worked on, metres: the planner prefers hops and rests
    /// where a covering marker is in the camera's line of sight from there.
    pub standoff_m: f64,
    /// Where the noise model can see a marker, in the camera's frame (downward camera, heading
    /// along world x): the planner's line of sight also requires the marker inside it.
    pub sight_domain: Domain,
    /// Refine each cluster's destinations by the cone program of [`crate::refine`].
    pub refine: bool,
}

impl PlanOptions {
    /// Radius `r`, seed 0, early step-up.
    #[must_use]
    pub fn new(radius_m: f64) -> Self {
        Self {
            radius_m,
            seed: 0,
            step_up: StepUp::Early,
            standoff_m: breadcrumb_noise::DEFAULT_STANDOFF_M,
            sight_domain: Domain::default(),
            refine: false,
        }
    }
}

/// When the markers standing on a cluster's slots step up onto its placed blocks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum StepUp {
    /// As soon as there are placed blocks for them to step onto; then the cluster's other blocks
    /// (the default: markers sunk among placed blocks are hidden from most vantage points).
    #[default]
    Early,
    /// After every other block of the cluster is placed (Algorithm 2 as written).
    AfterCluster,
}

/// One cluster as planned.
#[derive(Debug, Clone, PartialEq)]
pub struct ClusterPlan {
    /// Its slots.
    pub slots: Vec<Slot>,
    /// Its centre (x, y), metres.
    pub centre_m: [f64; 2],
    /// Its width, metres.
    pub width_m: f64,
    /// The markers' destinations in it.
    pub destinations: Vec<Slot>,
    /// What the convex refinement did (with [`PlanOptions::refine`], for clusters of more slots
    /// than markers); on an error the farthest-point destinations were kept.
    pub refinement: Option<Result<Refinement, RefineError>>,
    /// The plan's actions for it: `actions[start..end]`.
    pub actions: core::ops::Range<usize>,
}

/// One layer as planned: its clusters in tour order.
#[derive(Debug, Clone, PartialEq)]
pub struct LayerPlan {
    /// The layer, `k`.
    pub k: i32,
    /// Clusters, in the order they are built.
    pub clusters: Vec<ClusterPlan>,
}

/// A plan with what the planner knows about how it was made (for the SVG and reports).
#[derive(Debug, Clone, PartialEq)]
pub struct Planned {
    /// The plan.
    pub plan: Plan,
    /// Per layer, bottom up.
    pub layers: Vec<LayerPlan>,
}

/// Why no plan was made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AssembleError {
    /// Fewer than two markers: a marker can only be moved while another localizes the vehicle.
    #[error(
        "{origin}: {markers} marker(s): a marker is picked up and put down while another localizes the vehicle, so at least 2 are needed"
    )]
    TooFewMarkers {
        /// The structure.
        origin: String,
        /// Markers given.
        markers: usize,
    },
    /// A bad radius.
    #[error("coverage radius {0} m must be positive and at most {MAX_RADIUS_M} m")]
    BadRadius(f64),
    /// The cell is wider than the radius: neighbouring slots do not cover each other.
    #[error(
        "coverage radius {radius_m} m is smaller than the cell ({cell_size_m} m): markers one cell apart would not cover each other"
    )]
    RadiusBelowCell {
        /// The radius.
        radius_m: f64,
        /// The cell.
        cell_size_m: f64,
    },
    /// The start slots are not linked by coverage.
    #[error(
        "{origin}: the markers' start slots {starts:?} are not linked by coverage at r = {radius_m} m (each must be within r of another, all in one group)"
    )]
    StartsApart {
        /// The structure.
        origin: String,
        /// The start slots.
        starts: Vec<Slot>,
        /// The radius.
        radius_m: f64,
    },
    /// Clustering failed.
    #[error("layer {layer}: {source}")]
    Cluster {
        /// The layer.
        layer: i32,
        /// Why.
        source: ClusterError,
    },
    /// The markers cannot get where they must.
    #[error("layer {layer}, cluster at {cluster:?}: {why}{}", parts_note(parts))]
    Stranded {
        /// The layer.
        layer: i32,
        /// A slot of the cluster.
        cluster: Slot,
        /// What failed.
        why: String,
        /// The layer's separate parts (a slot of each and its size), when there are several.
        parts: Vec<(Slot, usize)>,
    },
    /// The plan broke an invariant: a bug in the planner, reported rather than emitted.
    #[error("internal error, the plan would be invalid: {0}")]
    Invalid(PlanError),
}

fn parts_note(parts: &[(Slot, usize)]) -> String {
    if parts.len() < 2 {
        return String::new();
    }
    let list: Vec<String> = parts
        .iter()
        .map(|(s, n)| format!("{n} blocks at {s:?}"))
        .collect();
    format!(
        " (the layer has {} separate parts: {}; markers cannot walk between them at this radius)",
        parts.len(),
        list.join(", ")
    )
}

/// The gait's coverage on rest points in metres (x, y, level height): the same rule as
/// [`covers`], horizontal distance at most `r` and levels at most one cell apart.
/// With `sight`, a marker only covers a point when the camera above the point (at the
/// standoff) sees it past the placed blocks.
struct LevelCoverage<'a> {
    radius_m: f64,
    cell_size_m: f64,
    sight: Option<Sight<'a>>,
}

/// What the camera above a point can see: markers in the noise model's domain, past the placed
/// blocks.
#[derive(Clone, Copy)]
struct Sight<'a> {
    replay: &'a Replay,
    cell: f64,
    standoff: f64,
    domain: Domain,
    /// A slot treated as placed too (a block about to be placed).
    extra: Option<Slot>,
}

impl Sight<'_> {
    /// True when the camera above `point` (at the standoff) sees the marker resting at `marker`.
    fn sees(&self, point: &Point<3>, marker: &Point<3>) -> bool {
        let eye = nalgebra::Vector3::new(point.x, point.y, point.z + self.standoff);
        let (dx, dy, depth) = (marker.x - eye.x, marker.y - eye.y, eye.z - marker.z);
        let d = &self.domain;
        let inside = |v: f64, r: [f64; 2]| v >= r[0] && v <= r[1];
        // Camera x along world x, camera y along -world y (heading 0).
        inside(dx, d.x_m)
            && inside(-dy, d.y_m)
            && inside(depth, d.depth_m)
            && !segment_blocked(
                |s| self.replay.is_placed(s) || self.extra == Some(s),
                &eye,
                &nalgebra::Vector3::new(marker.x, marker.y, marker.z + 1e-6),
                self.cell,
            )
    }
}

impl crate::walk::Coverage<3> for LevelCoverage<'_> {
    fn covers(&self, markers: &[Point<3>], point: &Point<3>) -> bool {
        markers.iter().any(|m| {
            (m.x - point.x).hypot(m.y - point.y) <= self.radius_m + 1e-9
                && (m.z - point.z).abs() <= self.cell_size_m * 1.000_001
                && self.sight.is_none_or(|sight| sight.sees(point, m))
        })
    }
}

/// The planner's working state: the plan so far, replayed as it is made.
struct Builder {
    cell: f64,
    radius: f64,
    replay: Replay,
    actions: Vec<Action>,
    /// Columns a walk may use: the structure's footprint and a margin around it.
    bounds: [i32; 4],
    standoff: f64,
    domain: Domain,
}

impl Builder {
    fn sight(&self) -> Sight<'_> {
        Sight {
            replay: &self.replay,
            cell: self.cell,
            standoff: self.standoff,
            domain: self.domain,
            extra: None,
        }
    }

    /// Coverage of `point` by a marker of `markers` other than `except` that the camera above
    /// `point` sees, with `extra` placed as well.
    fn seen_among(
        &self,
        markers: &[Slot],
        point: Slot,
        except: Option<u32>,
        extra: Option<Slot>,
    ) -> bool {
        let sight = Sight {
            extra,
            ..self.sight()
        };
        let p = self.point(point);
        markers.iter().enumerate().any(|(id, &m)| {
            Some(id as u32) != except
                && covers(m, point, self.cell, self.radius)
                && sight.sees(&p, &self.point(m))
        })
    }

    fn act(&mut self, action: Action) -> Result<(), AssembleError> {
        let fail = |violation| {
            AssembleError::Invalid(PlanError::Violation {
                index: self.actions.len(),
                action: describe(&action),
                violation,
            })
        };
        if let Some(v) = self.replay.uncovered(&action) {
            return Err(fail(v));
        }
        self.replay.apply(&action).map_err(fail)?;
        self.actions.push(action);
        Ok(())
    }

    fn point(&self, s: Slot) -> Point<3> {
        Point::<3>::new(
            (f64::from(s[0]) + 0.5) * self.cell,
            (f64::from(s[1]) + 0.5) * self.cell,
            f64::from(s[2]) * self.cell,
        )
    }

    fn slot(&self, p: &Point<3>) -> Slot {
        // Rest points are slot centres; rounding recovers the slot exactly.
        #[allow(clippy::cast_possible_truncation)]
        let r = |v: f64| v.round() as i32;
        [
            r(p.x / self.cell - 0.5),
            r(p.y / self.cell - 0.5),
            r(p.z / self.cell),
        ]
    }

    fn move_marker(&mut self, marker: u32, to: Slot) -> Result<(), AssembleError> {
        let from = self.replay.markers()[marker as usize];
        self.act(Action::MoveMarker { marker, from, to })
    }

    /// True when the camera above `point` sees the marker resting at `marker`.
    fn sees(&self, point: Slot, marker: Slot) -> bool {
        self.sight().sees(&self.point(point), &self.point(marker))
    }

    /// Coverage of `point` by a resting marker other than `except`, seen from above `point`
    /// when `seen`.
    fn covered(&self, point: Slot, except: Option<u32>, seen: bool) -> bool {
        self.covered_among(self.replay.markers(), point, except, seen)
    }

    /// [`Self::covered`] with the markers at `markers` (the placed blocks as they are).
    fn covered_among(
        &self,
        markers: &[Slot],
        point: Slot,
        except: Option<u32>,
        seen: bool,
    ) -> bool {
        markers.iter().enumerate().any(|(id, &m)| {
            Some(id as u32) != except
                && covers(m, point, self.cell, self.radius)
                && (!seen || self.sees(point, m))
        })
    }

    /// True when the markers are linked by coverage once marker `i` rests at `to`.
    fn linked_after(&self, i: u32, to: Slot) -> bool {
        let mut after = self.replay.markers().to_vec();
        after[i as usize] = to;
        linked(&after, self.cell, self.radius)
    }

    /// Free rest points (column tops no marker holds) in a window around the markers and
    /// `target`, within the walk's bounds.
    fn rest_points(&self, target: Slot) -> Vec<Point<3>> {
        let reach = (self.radius / self.cell).ceil() as i32 + 1;
        let mut lo = [target[0], target[1]];
        let mut hi = lo;
        for m in self.replay.markers() {
            lo = [lo[0].min(m[0]), lo[1].min(m[1])];
            hi = [hi[0].max(m[0]), hi[1].max(m[1])];
        }
        let [bi0, bj0, bi1, bj1] = self.bounds;
        let i0 = (lo[0] - reach).max(bi0);
        let i1 = (hi[0] + reach).min(bi1);
        let j0 = (lo[1] - reach).max(bj0);
        let j1 = (hi[1] + reach).min(bj1);
        let mut out = Vec::new();
        for j in j0..=j1 {
            for i in i0..=i1 {
                let top = self.replay.top([i, j]);
                if self.replay.marker_at(top).is_none() {
                    out.push(self.point(top));
                }
            }
        }
        out
    }
}

/// True when every slot of `markers` reaches every other through slots that cover each other.
pub(crate) fn linked(markers: &[Slot], cell: f64, radius: f64) -> bool {
    let points: Vec<Point<3>> = markers
        .iter()
        .map(|s| Point::<3>::new(f64::from(s[0]), f64::from(s[1]), f64::from(s[2])))
        .collect();
    crate::walk::connected(&points, &|a: &[Point<3>], b: &Point<3>| {
        a.iter().any(|m| {
            #[allow(clippy::cast_possible_truncation)]
            let s = |p: &Point<3>| [p.x as i32, p.y as i32, p.z as i32];
            covers(s(m), s(b), cell, radius)
        })
    })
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

/// Plans the assembly of `structure` (with its marker starts) by Algorithm 2.
///
/// # Errors
/// [`AssembleError`] naming the layer and cluster where planning failed.
pub fn plan(structure: &Structure, options: PlanOptions) -> Result<Planned, AssembleError> {
    let m = structure.marker_starts.len();
    let cell = structure.cell_size_m;
    let radius = options.radius_m;
    if m < 2 {
        return Err(AssembleError::TooFewMarkers {
            origin: structure.origin.clone(),
            markers: m,
        });
    }
    if !(radius.is_finite() && radius > 0.0 && radius <= MAX_RADIUS_M) {
        return Err(AssembleError::BadRadius(radius));
    }
    if radius < cell {
        return Err(AssembleError::RadiusBelowCell {
            radius_m: radius,
            cell_size_m: cell,
        });
    }
    if !linked(&structure.marker_starts, cell, radius) {
        return Err(AssembleError::StartsApart {
            origin: structure.origin.clone(),
            starts: structure.marker_starts.clone(),
            radius_m: radius,
        });
    }
    let markers: Vec<MarkerStart> = structure
        .marker_starts
        .iter()
        .enumerate()
        .map(|(id, &slot)| MarkerStart {
            id: id as u32,
            slot,
        })
        .collect();
    let mut plan = Plan {
        schema: SCHEMA.to_owned(),
        cell_size: cell,
        coverage_radius: radius,
        markers,
        slots: structure.blocks.clone(),
        actions: Vec::new(),
        extra: serde_json::Map::new(),
    };
    let margin = (radius / cell).ceil() as i32 + 2;
    let mut bounds = [i32::MAX, i32::MAX, i32::MIN, i32::MIN];
    for s in structure.blocks.iter().chain(&structure.marker_starts) {
        bounds = [
            bounds[0].min(s[0] - margin),
            bounds[1].min(s[1] - margin),
            bounds[2].max(s[0] + margin),
            bounds[3].max(s[1] + margin),
        ];
    }
    let mut b = Builder {
        cell,
        radius,
        replay: Replay::new(&plan).map_err(AssembleError::Invalid)?,
        actions: Vec::with_capacity(structure.blocks.len() * 5 / 4),
        bounds,
        standoff: options.standoff_m,
        domain: options.sight_domain,
    };
    // Clustering a layer does not depend on the plan so far: all layers at once, in parallel.
    let clustered: Vec<(i32, Vec<Slot>, Result<Clusters, ClusterError>)> = structure
        .layers()
        .into_par_iter()
        .map(|(k, slots)| {
            let c = cluster_until_radius(&slots, cell, radius, m, options.seed);
            (k, slots, c)
        })
        .collect();
    let mut layers = Vec::new();
    for (k, slots, clusters) in clustered {
        let clusters = clusters.map_err(|source| AssembleError::Cluster { layer: k, source })?;
        let parts = components(&slots);
        let from = centroid_m(b.replay.markers(), cell);
        let order = find_tour(&clusters.centres_m, from);
        let mut planned = Vec::with_capacity(order.len());
        for &c in &order {
            planned.push(build_cluster(&mut b, &clusters, c, k, &parts, options)?);
        }
        layers.push(LayerPlan {
            k,
            clusters: planned,
        });
    }
    b.replay.finish().map_err(AssembleError::Invalid)?;
    plan.actions = b.actions;
    plan.extra.insert(
        "planner".to_owned(),
        json!({"structure": structure.origin, "seed": options.seed, "markers": m}),
    );
    plan.validate().map_err(AssembleError::Invalid)?;
    Ok(Planned { plan, layers })
}

fn centroid_m(slots: &[Slot], cell: f64) -> [f64; 2] {
    let n = slots.len().max(1) as f64;
    let mut c = [0.0, 0.0];
    for &s in slots {
        let p = slot_centre_m(s, cell);
        c[0] += p[0] / n;
        c[1] += p[1] / n;
    }
    c
}

fn build_cluster(
    b: &mut Builder,
    clusters: &Clusters,
    c: usize,
    k: i32,
    parts: &[(Slot, usize)],
    options: PlanOptions,
) -> Result<ClusterPlan, AssembleError> {
    let step_up = options.step_up;
    let slots = &clusters.members[c];
    let start = b.actions.len();
    let m = b.replay.markers().len();
    let stranded = |why: String| AssembleError::Stranded {
        layer: k,
        cluster: slots[0],
        why,
        parts: parts.to_vec(),
    };
    let mut destinations = farthest_slots(slots, m);
    let mut refinement = None;
    if options.refine && destinations.len() == m && slots.len() > m {
        let r = refine_destinations(slots, &destinations, b.cell, b.radius);
        if let Ok(r) = &r {
            destinations.clone_from(&r.destinations);
        }
        refinement = Some(r);
    }
    if destinations.len() < m {
        // A cluster smaller than the markers (the size condition could not be met): the other
        // markers wait beside it, each where it covers the whole cluster, so they stay linked
        // to the ones on it while those step off.
        let extra = beside(b, slots, m - destinations.len());
        destinations.extend(extra);
    }

    // Walk: the gait brings the markers until one covers the destination nearest them.
    let centre = centroid_m(b.replay.markers(), b.cell);
    let first = *destinations
        .iter()
        .min_by(|x, y| {
            let d = |s: &Slot| {
                let p = slot_centre_m(*s, b.cell);
                (p[0] - centre[0]).hypot(p[1] - centre[1])
            };
            d(x).total_cmp(&d(y))
        })
        .unwrap_or(&slots[0]);
    let rest = b.rest_points(first);
    let at: Vec<Point<3>> = b.replay.markers().iter().map(|&s| b.point(s)).collect();
    let walk_with = |sight| {
        let coverage = LevelCoverage {
            radius_m: b.radius,
            cell_size_m: b.cell,
            sight,
        };
        walk_to_coverage(
            &at,
            &b.point(first),
            &coverage,
            Rest::Among(&rest),
            WalkOptions {
                keep_connected: true,
                ..WalkOptions::default()
            },
        )
    };
    // Prefer a walk whose every hop is covered by a marker in sight; else by radius alone.
    let walk = walk_with(Some(b.sight()))
        .or_else(|_| walk_with(None))
        .map_err(|e| match e {
        WalkError::Stranded { hops } => stranded(format!(
            "the markers cannot walk to {first:?}: stranded after {hops} hops at {:?} (each hop \
             must land within {} m of another marker and at most one level from it)",
            b.replay.markers(),
            b.radius
        )),
        other => stranded(format!("the walk to {first:?} failed: {other}")),
    })?;
    for hop in &walk.hops {
        let to = b.slot(&hop.to);
        b.move_marker(hop.marker as u32, to)?;
    }

    // Then each marker not on a destination hops onto one: a marker whose pick-up is covered
    // and whose removal leaves the others linked, onto a destination the others cover. First a
    // small search for an order in which every pick-up and put-down has a covering marker in
    // sight (a greedy order can leave the last marker's pick-up blind); else greedily.
    if let Some(hops) = seen_hops(b, &destinations) {
        for (i, d) in hops {
            b.move_marker(i, d)?;
        }
    }
    loop {
        let open: Vec<Slot> = destinations
            .iter()
            .copied()
            .filter(|&d| b.replay.marker_at(d).is_none())
            .collect();
        if open.is_empty() {
            break;
        }
        let markers = b.replay.markers().to_vec();
        let mut movers: Vec<u32> = (0..m as u32)
            .filter(|&i| !destinations.contains(&markers[i as usize]))
            .collect();
        if movers.is_empty() {
            break; // fewer destinations than markers: the rest stay where they are
        }
        let far = |i: u32| {
            open.iter()
                .map(|d| dist(markers[i as usize], *d))
                .fold(f64::INFINITY, f64::min)
        };
        movers.sort_by(|&x, &y| far(y).total_cmp(&far(x)).then(x.cmp(&y)));
        let try_hop = |seen: bool| {
            movers.iter().find_map(|&i| {
                if !b.covered(markers[i as usize], Some(i), seen) {
                    return None;
                }
                open.iter()
                    .copied()
                    .filter(|&d| {
                        b.covered(d, Some(i), seen)
                            && b.replay.rest_problem(d, i).is_none()
                            && b.linked_after(i, d)
                    })
                    .min_by(|x, y| {
                        dist(markers[i as usize], *x).total_cmp(&dist(markers[i as usize], *y))
                    })
                    .map(|d| (i, d))
            })
        };
        let hop = try_hop(true).or_else(|| try_hop(false));
        let Some((i, d)) = hop else {
            return Err(stranded(format!(
                "no marker can hop onto the destinations {open:?} (markers at {markers:?})"
            )));
        };
        b.move_marker(i, d)?;
    }

    let in_cluster: HashSet<Slot> = slots.iter().copied().collect();
    if step_up == StepUp::Early {
        // One marker at a time: place a block beside it, step it up onto the block and place a
        // block where it stood, choosing the block so that all three steps keep a covering
        // marker in sight. What this cannot do in sight is left to the general order below.
        while let Some((i, at, t)) = seen_step_up(b, slots, &in_cluster) {
            b.act(Action::PlaceBlock { slot: t })?;
            b.move_marker(i, [t[0], t[1], t[2] + 1])?;
            b.act(Action::PlaceBlock { slot: at })?;
        }
    }

    // Place the blocks of the cluster not under a marker, farthest from the markers first
    // (the paper leaves the order open): a block between a slot and the marker nearest it is
    // nearer that marker, so it is placed later, and the nearest marker is never hidden by this
    // cluster's blocks.
    let mut order: Vec<(f64, Slot)> = slots
        .iter()
        .copied()
        .filter(|&s| b.replay.marker_at(s).is_none() && !b.replay.is_placed(s))
        .map(|s| {
            let near = b
                .replay
                .markers()
                .iter()
                .map(|&m| dist(m, s))
                .fold(f64::INFINITY, f64::min);
            (near, s)
        })
        .collect();
    order.sort_by(|x, y| y.0.total_cmp(&x.0).then(x.1.cmp(&y.1)));
    let on_cluster = b
        .replay
        .markers()
        .iter()
        .filter(|m| slots.contains(m))
        .count();
    // Paper order: every block, then the markers step up. Early step-up: only as many blocks
    // as there are markers on the cluster, then the markers step up onto them, then the rest:
    // a marker left on the layer's level among placed blocks is hidden from all but straight
    // above, so the paper order leaves the first pick-up blind (the checker measures this).
    let before = match step_up {
        StepUp::AfterCluster => order.len(),
        StepUp::Early => on_cluster.min(order.len()),
    };
    for &(_, s) in &order[..before] {
        b.act(Action::PlaceBlock { slot: s })?;
    }

    // Each marker on the cluster moves onto the nearest placed block of the cluster, one layer
    // up (or, when none is free, the nearest covered rest position off the cluster), and a block
    // is placed where it stood.
    loop {
        let markers = b.replay.markers().to_vec();
        let waiting: Vec<u32> = (0..m as u32)
            .filter(|&i| in_cluster.contains(&markers[i as usize]))
            .collect();
        if waiting.is_empty() {
            break;
        }
        let try_step = |seen: bool| {
            waiting.iter().find_map(|&i| {
                let at = markers[i as usize];
                if !b.covered(at, Some(i), seen) {
                    return None;
                }
                step_up_target(b, i, at, &in_cluster).map(|to| (i, at, to))
            })
        };
        let step = try_step(true).or_else(|| try_step(false));
        let Some((i, at, to)) = step else {
            return Err(stranded(format!(
                "the markers at {:?} cannot step off the cluster",
                waiting
                    .iter()
                    .map(|&i| markers[i as usize])
                    .collect::<Vec<_>>()
            )));
        };
        b.move_marker(i, to)?;
        b.act(Action::PlaceBlock { slot: at })?;
    }
    for &(_, s) in &order[before..] {
        b.act(Action::PlaceBlock { slot: s })?;
    }
    Ok(ClusterPlan {
        slots: slots.clone(),
        centre_m: clusters.centres_m[c],
        width_m: clusters.widths_m[c],
        destinations,
        refinement,
        actions: start..b.actions.len(),
    })
}

/// Nodes the search of [`seen_hops`] may visit.
const SEEN_HOPS_BUDGET: usize = 200_000;

/// Intermediate rest positions the search of [`seen_hops`] tries per hop.
const SEEN_HOPS_WAYPOINTS: usize = 10;

/// Hops that bring a marker onto every free destination, each pick-up and put-down covered by
/// a marker in the camera's sight and the markers linked after each hop: depth-first over
/// movers and targets, the targets being the free destinations and, as waypoints, the free rest
/// positions nearest them (a marker parked where the last one still sees it, then moved on),
/// the fewest hops first (iterative deepening), at most `2 m + 1` hops and [`SEEN_HOPS_BUDGET`]
/// nodes in all.
fn seen_hops(b: &Builder, destinations: &[Slot]) -> Option<Vec<(u32, Slot)>> {
    struct Search<'a> {
        b: &'a Builder,
        destinations: &'a [Slot],
        waypoints: Vec<Slot>,
        budget: usize,
        depth: usize,
    }
    impl Search<'_> {
        fn go(&mut self, markers: &mut Vec<Slot>, hops: &mut Vec<(u32, Slot)>) -> bool {
            let b = self.b;
            let open: Vec<Slot> = self
                .destinations
                .iter()
                .copied()
                .filter(|d| !markers.contains(d))
                .collect();
            let movers: Vec<u32> = (0..markers.len() as u32)
                .filter(|&i| !self.destinations.contains(&markers[i as usize]))
                .collect();
            if open.is_empty() || movers.is_empty() {
                return true;
            }
            if hops.len() >= self.depth {
                return false;
            }
            for &i in &movers {
                let from = markers[i as usize];
                if !b.covered_among(markers, from, Some(i), true) {
                    continue;
                }
                let mut targets = open.clone();
                targets.sort_by(|x, y| dist(from, *x).total_cmp(&dist(from, *y)));
                // A marker parked on a waypoint goes on to a destination, not to another waypoint.
                if !self.waypoints.contains(&from) {
                    targets.extend(
                        self.waypoints
                            .iter()
                            .copied()
                            .filter(|w| !markers.contains(w)),
                    );
                }
                for d in targets {
                    if self.budget == 0 {
                        return false;
                    }
                    self.budget -= 1;
                    if !b.covered_among(markers, d, Some(i), true)
                        || b.replay.rest_problem(d, i).is_some()
                    {
                        continue;
                    }
                    markers[i as usize] = d;
                    if linked(markers, b.cell, b.radius) {
                        hops.push((i, d));
                        if self.go(markers, hops) {
                            return true;
                        }
                        hops.pop();
                    }
                    markers[i as usize] = from;
                }
            }
            false
        }
    }
    let mut markers = b.replay.markers().to_vec();
    let open: Vec<Slot> = destinations
        .iter()
        .copied()
        .filter(|d| !markers.contains(d))
        .collect();
    let first = *open.first()?;
    let near_open = |s: Slot| {
        open.iter()
            .map(|&d| dist(s, d))
            .fold(f64::INFINITY, f64::min)
    };
    let mut waypoints: Vec<Slot> = b
        .rest_points(first)
        .iter()
        .map(|p| b.slot(p))
        .filter(|s| !destinations.contains(s))
        .collect();
    waypoints.sort_by(|x, y| near_open(*x).total_cmp(&near_open(*y)).then(x.cmp(y)));
    waypoints.truncate(SEEN_HOPS_WAYPOINTS);
    // Iterative deepening: the fewest hops first (one per free destination, then waypoints).
    let mut search = Search {
        b,
        destinations,
        waypoints,
        budget: SEEN_HOPS_BUDGET,
        depth: 0,
    };
    for depth in open.len()..=2 * markers.len() + 1 {
        search.depth = depth;
        let mut hops = Vec::new();
        if search.go(&mut markers, &mut hops) {
            return Some(hops);
        }
        if search.budget == 0 {
            break;
        }
    }
    None
}

/// Up to `n` free rest positions off the cluster's slots, each covering every slot of the
/// cluster (at its level and one up), nearest the cluster's centre first.
fn beside(b: &Builder, slots: &[Slot], n: usize) -> Vec<Slot> {
    let reach = (b.radius / b.cell).ceil() as i32 + 1;
    let (mut lo, mut hi) = ([i32::MAX; 2], [i32::MIN; 2]);
    for s in slots {
        lo = [lo[0].min(s[0]), lo[1].min(s[1])];
        hi = [hi[0].max(s[0]), hi[1].max(s[1])];
    }
    let centre = centroid_m(slots, b.cell);
    let in_cluster: HashSet<Slot> = slots.iter().copied().collect();
    let mut found: Vec<(f64, Slot)> = Vec::new();
    for j in lo[1] - reach..=hi[1] + reach {
        for i in lo[0] - reach..=hi[0] + reach {
            let top = b.replay.top([i, j]);
            if in_cluster.contains(&top) || b.replay.rest_problem(top, u32::MAX).is_some() {
                continue;
            }
            let all = slots.iter().all(|&s| {
                covers(top, s, b.cell, b.radius)
                    && covers(top, [s[0], s[1], s[2] + 1], b.cell, b.radius)
            });
            if all {
                let p = slot_centre_m(top, b.cell);
                found.push(((p[0] - centre[0]).hypot(p[1] - centre[1]), top));
            }
        }
    }
    found.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
    found.into_iter().take(n).map(|(_, s)| s).collect()
}

fn dist(a: Slot, b: Slot) -> f64 {
    f64::from(a[0] - b[0]).hypot(f64::from(a[1] - b[1]))
}

/// Where marker `i` at `at` steps off the cluster: the nearest free top of a placed block of
/// the cluster (one layer up); failing that, the nearest free rest position off the cluster's
/// unplaced slots. Either must be covered by the other markers.
/// A marker on the cluster, a free slot `t` of the cluster beside it, such that placing `t`,
/// stepping the marker onto it and placing a block where it stood each have a covering marker in
/// sight (the nearest such `t`, markers in index order).
fn seen_step_up(
    b: &Builder,
    slots: &[Slot],
    in_cluster: &HashSet<Slot>,
) -> Option<(u32, Slot, Slot)> {
    let markers = b.replay.markers().to_vec();
    for (i, &at) in markers.iter().enumerate() {
        let i = i as u32;
        if !in_cluster.contains(&at) {
            continue;
        }
        let mut free: Vec<Slot> = slots
            .iter()
            .copied()
            .filter(|&t| {
                t != at
                    && !b.replay.is_placed(t)
                    && b.replay.marker_at(t).is_none()
                    && dist(at, t) <= b.radius
            })
            .collect();
        free.sort_by(|x, y| dist(at, *x).total_cmp(&dist(at, *y)).then(x.cmp(y)));
        for t in free {
            let up = [t[0], t[1], t[2] + 1];
            if b.replay.marker_at(up).is_some() || !b.seen_among(&markers, t, None, None) {
                continue;
            }
            if !b.seen_among(&markers, at, Some(i), Some(t))
                || !b.seen_among(&markers, up, Some(i), Some(t))
                || !b.linked_after(i, up)
            {
                continue;
            }
            let mut after = markers.clone();
            after[i as usize] = up;
            if b.seen_among(&after, at, None, Some(t)) {
                return Some((i, at, t));
            }
        }
    }
    None
}

fn step_up_target(b: &Builder, i: u32, at: Slot, in_cluster: &HashSet<Slot>) -> Option<Slot> {
    let reach = 2 * ((b.radius / b.cell).ceil() as i32) + 1;
    let mut best: Option<(u8, f64, Slot)> = None;
    for j in at[1] - reach..=at[1] + reach {
        for ii in at[0] - reach..=at[0] + reach {
            let top = b.replay.top([ii, j]);
            if top == at || b.replay.rest_problem(top, i).is_some() {
                continue;
            }
            let on_cluster = in_cluster.contains(&[ii, j, at[2]]) && top[2] == at[2] + 1;
            if !on_cluster && in_cluster.contains(&top) {
                continue; // an unplaced slot of this cluster
            }
            if !b.covered(top, Some(i), false) {
                continue;
            }
            let unseen = !b.covered(top, Some(i), true);
            // Off the cluster, prefer a rest that keeps the markers linked, at the layer's level
            // or one up (the markers still on the cluster will rise one level, and a marker
            // below would lose them), and that covers the whole cluster: the markers still on
            // it step off later onto its tops, and their blocks are placed, covered by this one.
            let linked_after = b.linked_after(i, top);
            let rank = if on_cluster && linked_after {
                0
            } else {
                let level_ok = top[2] >= at[2];
                let covers_all = in_cluster.iter().all(|&s| {
                    covers(top, s, b.cell, b.radius)
                        && covers(top, [s[0], s[1], s[2] + 1], b.cell, b.radius)
                });
                match (linked_after, level_ok, covers_all) {
                    (true, true, true) => 1,
                    (true, true, false) => 2,
                    (true, false, _) => 3,
                    (false, _, _) => 4,
                }
            };
            let key = (rank + u8::from(unseen) * 8, dist(at, top), top);
            if best.as_ref().is_none_or(|bk| {
                (key.0, key.1) < (bk.0, bk.1) || ((key.0, key.1) == (bk.0, bk.1) && key.2 < bk.2)
            }) {
                best = Some(key);
            }
        }
    }
    best.map(|(_, _, s)| s)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn planned(spec: &str, m: usize, r: f64) -> Planned {
        planned_with(spec, m, r, false)
    }

    fn planned_with(spec: &str, m: usize, r: f64, refine: bool) -> Planned {
        let s = Structure::from_arg(spec)
            .and_then(|s| s.with_markers(m))
            .unwrap_or_else(|e| panic!("{spec}: {e}"));
        let p = plan(
            &s,
            PlanOptions {
                seed: 7,
                refine,
                ..PlanOptions::new(r)
            },
        )
        .unwrap_or_else(|e| panic!("{spec} r={r} refine={refine}: {e}"));
        // `plan` validates; validate again through a JSON round trip.
        let back = Plan::from_json_str(&p.plan.to_json(), spec).unwrap_or_else(|e| panic!("{e}"));
        back.validate().unwrap_or_else(|e| panic!("{spec}: {e}"));
        assert_eq!(back, p.plan);
        assert_eq!(p.plan.block_placements(), s.blocks.len());
        p
    }

    #[test]
    fn every_generated_shape_plans_validly() {
        for spec in [
            "pyramid:10,8,6",
            "box:6,5,3",
            "wall:12,4",
            "pyramid:3,1",
            "box:1,1,1",
            "box:2,1,1",
        ] {
            for r in [1.0, 1.5, 2.0, 2.5] {
                for m in [2, 3, 4] {
                    planned(spec, m, r);
                    let refined = planned_with(spec, m, r, true);
                    // Refinement never makes a cluster's worst slot-to-marker distance worse.
                    for c in refined.layers.iter().flat_map(|l| &l.clusters) {
                        if let Some(Ok(x)) = &c.refinement {
                            assert!(x.worst_after_m <= x.worst_before_m + 1e-12, "{spec}: {x:?}");
                            assert_eq!(x.destinations, c.destinations);
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn the_authors_structures_plan_validly() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("structures");
        // stack4.json is one column four high: from the foundation no marker gets within one
        // level of its third block, so it is refused, naming the layer.
        let stack = Structure::from_file(&dir.join("stack4.json"))
            .and_then(|s| s.with_markers(3))
            .unwrap_or_else(|e| panic!("{e}"));
        let e = plan(
            &stack,
            PlanOptions {
                seed: 1,
                ..PlanOptions::new(1.5)
            },
        )
        .map(|_| ())
        .unwrap_err()
        .to_string();
        assert!(e.contains("layer 2") && e.contains("one level"), "{e}");
        for name in ["pallet4.json", "pallet12.json"] {
            let s = Structure::from_file(&dir.join(name)).unwrap_or_else(|e| panic!("{e}"));
            let m = s.marker_starts.len().min(3);
            let s = s.with_markers(m).unwrap_or_else(|e| panic!("{e}"));
            if name == "pallet4.json" {
                // Its markers start 1.2 m apart: at r = 1 they cannot cover each other.
                let e = plan(
                    &s,
                    PlanOptions {
                        seed: 1,
                        ..PlanOptions::new(1.0)
                    },
                )
                .map(|_| ())
                .unwrap_err();
                assert!(matches!(e, AssembleError::StartsApart { .. }), "{e}");
            }
            for r in [1.5, 2.0, 2.5] {
                let p = plan(
                    &s,
                    PlanOptions {
                        seed: 1,
                        ..PlanOptions::new(r)
                    },
                )
                .unwrap_or_else(|e| panic!("{name} r={r}: {e}"));
                assert_eq!(p.plan.block_placements(), s.blocks.len());
            }
        }
    }

    #[test]
    fn a_layer_in_parts_is_walked_between_or_named() {
        // Two pads on the foundation 3 m apart: layer 0 in two parts, the markers walk over the
        // foundation between them.
        let mut blocks = Vec::new();
        for (i, j) in [
            (2, 2),
            (3, 2),
            (2, 3),
            (3, 3),
            (10, 2),
            (11, 2),
            (10, 3),
            (11, 3),
        ] {
            blocks.push([i, j, 0]);
        }
        let s = Structure::new(
            "pads",
            0.4,
            blocks.clone(),
            vec![[0, 0, 0], [1, 0, 0], [2, 0, 0]],
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let p = plan(
            &s,
            PlanOptions {
                seed: 1,
                ..PlanOptions::new(1.0)
            },
        )
        .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(p.layers[0].clusters.len(), 2);
        // Two towers four high, 4 m apart: from a tower's top the markers cannot step down (one
        // cell at a time) to reach the other; the error names the layer and its parts.
        let mut towers = Vec::new();
        for k in 0..4 {
            for (i, j) in [
                (2, 2),
                (3, 2),
                (2, 3),
                (3, 3),
                (14, 2),
                (15, 2),
                (14, 3),
                (15, 3),
            ] {
                towers.push([i, j, k]);
            }
        }
        let s = Structure::new("towers", 0.4, towers, vec![[0, 0, 0], [1, 0, 0], [2, 0, 0]])
            .unwrap_or_else(|e| panic!("{e}"));
        let e = plan(
            &s,
            PlanOptions {
                seed: 1,
                ..PlanOptions::new(1.0)
            },
        )
        .map(|_| ())
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("layer ") && e.contains("2 separate parts"),
            "{e}"
        );
    }

    #[test]
    fn random_supported_structures_plan_validly() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let mut planned_ok = 0;
        for case in 0..40 {
            // Random heights over a random footprint: columns are supported by construction.
            let (w, h) = (rng.random_range(1..8), rng.random_range(1..8));
            let mut blocks = Vec::new();
            for j in 0..h {
                for i in 0..w {
                    if rng.random_bool(0.8) {
                        for k in 0..rng.random_range(1..4) {
                            blocks.push([i + 3, j + 3, k]);
                        }
                    }
                }
            }
            if blocks.is_empty() {
                continue;
            }
            let m = rng.random_range(2..5);
            let r = [1.0, 1.5, 2.0][case % 3];
            let s = Structure::new("random", 0.4, blocks, Vec::new())
                .and_then(|s| s.with_markers(m))
                .unwrap_or_else(|e| panic!("{e}"));
            match plan(
                &s,
                PlanOptions {
                    seed: case as u64,
                    ..PlanOptions::new(r)
                },
            ) {
                // `plan` validated it; check once more from the file.
                Ok(p) => {
                    Plan::from_json_str(&p.plan.to_json(), "random")
                        .and_then(|p| p.validate())
                        .unwrap_or_else(|e| panic!("case {case}: {e}"));
                    planned_ok += 1;
                }
                // A refusal must name where and why; never a bug.
                Err(AssembleError::Stranded { .. }) => {}
                Err(e) => panic!("case {case}: {e}"),
            }
        }
        assert!(planned_ok >= 30, "{planned_ok} of 40 planned");
    }

    #[test]
    fn table_one_steps_fall_as_r_grows() {
        let steps: Vec<usize> = [1.0, 1.5, 2.0, 2.5]
            .iter()
            .map(|&r| planned("pyramid:10,8,6", 3, r).plan.actions.len())
            .collect();
        assert!(steps.windows(2).all(|w| w[1] <= w[0]), "{steps:?}");
        assert!(steps[0] > steps[3], "{steps:?}");
    }
}
