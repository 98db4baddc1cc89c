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

use breadcrumb_noise::Domain;
use rayon::prelude::*;
use serde_json::json;

use crate::certainty::StepCertainty;
use crate::choose::{self, Cluster, Stuck, World, linked};
use crate::cluster::{ClusterError, Clusters, cluster_until_radius, slot_centre_m};
use crate::occlusion::{Occupancy, segment_blocked};
use crate::plan::{Action, MarkerStart, Plan, PlanError, Replay, SCHEMA, covers, describe};
use crate::refine::{RefineError, Refinement, farthest_slots, refine_destinations};
use crate::structure::{Slot, Structure, components};
use crate::tour::find_tour;
use crate::walk::{Point, Rest, WalkError, WalkOptions, walk_to_coverage};

/// Largest coverage radius accepted, metres: far beyond any marker's reach (the shipped
/// calibration's domain ends 2.1 m from the camera), and a bound on the planner's search windows.
pub const MAX_RADIUS_M: f64 = 20.0;

/// Parameters of a plan.
#[derive(Debug, Clone, Copy)]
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
    /// Also solve the cone program of [`crate::refine`] on each cluster and record its
    /// destinations in [`ClusterPlan::refinement`]: an analysis beside the plan, which it does not
    /// change. (The program's destinations are slots of the cluster, whose tops the station search
    /// already scores by certainty among every free rest around it: feeding them in changed no
    /// plan of Table I or of the 1800-block pyramid, so they are not fed in.)
    pub refine: bool,
    /// Certainty every step should reach: the planner's choices avoid steps below it wherever
    /// they can, and the plan reports those it could not avoid.
    pub required_certainty: f64,
    /// k-means seeds tried at most (`seed`, `seed + 1`, ...); the best plan is kept (fewest
    /// steps below the requirement, then highest P(success), then fewest steps).
    pub seeds: u32,
    /// A further seed is tried only while the best plan so far has a step below the
    /// requirement or P(success) below this.
    pub target_p: f64,
    /// No further seed is started after this many seconds (the first always runs to the end,
    /// unless `deadline` cuts it).
    pub timeout_s: f64,
    /// When planning is abandoned, whatever it has done: a seed in progress at the deadline is
    /// cut (checked between clusters), the best plan of the seeds finished before it kept, and
    /// [`AssembleError::Timeout`] if none had finished. `None`: no bound.
    pub deadline: Option<std::time::Instant>,
    /// Called after every cluster planned (the CLI prints a line a second from it).
    pub progress: Option<fn(&PlanProgress)>,
}

/// How far planning has got: the seed being tried, and its layer and cluster.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlanProgress {
    /// The k-means seed being tried.
    pub seed: u64,
    /// Seeds finished so far.
    pub seeds_done: u32,
    /// The layer (1-based) and the layers in all.
    pub layer: usize,
    /// Layers in all.
    pub layers: usize,
    /// The cluster of the layer just planned (1-based), and the layer's clusters.
    pub cluster: usize,
    /// Clusters of the layer.
    pub clusters: usize,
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
            required_certainty: breadcrumb_noise::DEFAULT_REQUIRED_CERTAINTY,
            seeds: 4,
            target_p: 0.99,
            timeout_s: 10.0,
            deadline: None,
            progress: None,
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
    /// What the convex refinement found (with [`PlanOptions::refine`], for clusters of more slots
    /// than markers): the analysis only, `destinations` are the station search's.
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
    /// How certain the plan is predicted to be.
    pub prediction: Prediction,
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
    /// The deadline ([`PlanOptions::deadline`]) passed before any seed finished.
    #[error(
        "planning stopped at its time limit after {after_s:.1} s, in layer {layer} of {layers} of the first seed: no plan (give a longer --timeout, or plan a smaller structure)"
    )]
    Timeout {
        /// Seconds spent.
        after_s: f64,
        /// The layer it was in (1-based).
        layer: usize,
        /// Layers in all.
        layers: usize,
    },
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

/// Certainty each hop of the approach gait keeps where it can.
const WALK_CERTAINTY: f64 = 0.999;

/// The gait's coverage by certainty: a marker of `markers` within the plan's radius and level
/// rule of the point, and the camera above the point reading `markers` (past the placed blocks)
/// with a fused `C*` of at least `floor`.
struct CertainCoverage<'b, 'a> {
    builder: &'b Builder<'a>,
    floor: f64,
}

impl crate::walk::Coverage<3> for CertainCoverage<'_, '_> {
    fn covers(&self, markers: &[Point<3>], point: &Point<3>) -> bool {
        let b = self.builder;
        let eye = b.slot(point);
        let at: Vec<Slot> = markers.iter().map(|m| b.slot(m)).collect();
        at.iter().any(|&m| covers(m, eye, b.cell, b.radius))
            && b.world.cert.vantage(eye, &at, None, &b.world.occ, None) >= self.floor
    }
}

/// The planner's working state: the plan so far, replayed as it is made, and the same state as
/// the certainty-scored choices see it.
struct Builder<'a> {
    cell: f64,
    radius: f64,
    replay: Replay,
    world: World<'a>,
    actions: Vec<Action>,
    /// Columns a walk may use: the structure's footprint and a margin around it.
    bounds: [i32; 4],
    standoff: f64,
    domain: Domain,
}

impl Builder<'_> {
    fn sight(&self) -> Sight<'_> {
        Sight {
            replay: &self.replay,
            cell: self.cell,
            standoff: self.standoff,
            domain: self.domain,
            extra: None,
        }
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
        self.world.apply(&action);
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

/// Plans the assembly of `structure` (with its marker starts) by Algorithm 2, every choice scored
/// by the shipped calibration's certainty at [`PlanOptions::standoff_m`] and
/// [`PlanOptions::required_certainty`] (see [`plan_with`] for another noise model).
///
/// # Errors
/// [`AssembleError`] naming the layer and cluster where planning failed.
pub fn plan(structure: &Structure, options: PlanOptions) -> Result<Planned, AssembleError> {
    let cert = crate::certainty::Judge::default().step_certainty(
        options.standoff_m,
        options.required_certainty,
        structure.cell_size_m,
    );
    plan_with(structure, options, &cert)
}

/// [`plan`] with the step certainty `cert` (a noise model, camera and requirement of the
/// caller's; its cell must be the structure's).
///
/// # Errors
/// [`AssembleError`] naming the layer and cluster where planning failed.
pub fn plan_with(
    structure: &Structure,
    options: PlanOptions,
    cert: &StepCertainty,
) -> Result<Planned, AssembleError> {
    let started = std::time::Instant::now();
    let mut best: Option<Planned> = None;
    let mut first_error = None;
    let mut tried = 0u64;
    let mut seeds_done = 0_u32;
    for n in 0..options.seeds.max(1) {
        if n > 0 {
            let good = best.as_ref().is_some_and(|b| {
                b.prediction.below_required.is_empty() && b.prediction.p_success >= options.target_p
            });
            if good || started.elapsed().as_secs_f64() >= options.timeout_s {
                break;
            }
        }
        tried += 1;
        let seeded = PlanOptions {
            seed: options.seed.wrapping_add(u64::from(n)),
            ..options
        };
        match plan_one(structure, seeded, cert, seeds_done) {
            // Cut at the deadline: the best of the seeds finished before it, if any.
            Err(e @ AssembleError::Timeout { .. }) => {
                if best.is_none() {
                    return Err(e);
                }
                break;
            }
            Ok(planned) => {
                seeds_done += 1;
                let better = best.as_ref().is_none_or(|b| {
                    let (x, y) = (&planned.prediction, &b.prediction);
                    (
                        x.below_required.len(),
                        -x.p_success,
                        planned.plan.actions.len(),
                    ) < (y.below_required.len(), -y.p_success, b.plan.actions.len())
                });
                if better {
                    best = Some(planned);
                }
            }
            Err(e) => {
                if first_error.is_none() {
                    first_error = Some(e);
                }
            }
        }
    }
    match best {
        Some(mut planned) => {
            if let Some(serde_json::Value::Object(p)) = planned.plan.extra.get_mut("planner") {
                p.insert("seeds_tried".to_owned(), json!(tried));
            }
            Ok(planned)
        }
        None => Err(first_error.unwrap_or(AssembleError::BadRadius(options.radius_m))),
    }
}

/// How certain a plan is predicted to be, by the planner's own [`StepCertainty`] (the
/// checker's model: a test holds them equal).
#[derive(Debug, Clone, PartialEq)]
pub struct Prediction {
    /// Product of the steps' `C*`.
    pub p_success: f64,
    /// The smallest step `C*`.
    pub min_certainty: f64,
    /// Indices of the steps below the required certainty.
    pub below_required: Vec<usize>,
    /// Every step's `C*`, as `plan.actions`.
    pub per_step: Vec<f64>,
}

/// Replays `plan` through `cert`.
#[must_use]
pub fn predict(plan: &Plan, cert: &StepCertainty) -> Prediction {
    let mut occ = Occupancy::new(&plan.slots, plan.cell_size);
    let mut markers: Vec<Slot> = plan.markers.iter().map(|m| m.slot).collect();
    let mut per_step = Vec::with_capacity(plan.actions.len());
    for action in &plan.actions {
        let c = match *action {
            Action::PlaceBlock { slot } => {
                let c = cert.placement(slot, &markers, &occ);
                occ.set(slot);
                c
            }
            Action::MoveMarker { marker, to, .. } => {
                let c = cert.move_certainty(marker as usize, to, &markers, &occ);
                if let Some(m) = markers.get_mut(marker as usize) {
                    *m = to;
                }
                c
            }
        };
        per_step.push(c);
    }
    let required = cert.required();
    Prediction {
        p_success: per_step.iter().product(),
        min_certainty: per_step.iter().copied().fold(1.0, f64::min),
        below_required: (0..per_step.len())
            .filter(|&i| per_step[i] < required)
            .collect(),
        per_step,
    }
}

/// One plan, for `options.seed`.
fn plan_one(
    structure: &Structure,
    options: PlanOptions,
    cert: &StepCertainty,
    seeds_done: u32,
) -> Result<Planned, AssembleError> {
    let started = std::time::Instant::now();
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
        world: World {
            cert,
            cell,
            radius,
            occ: Occupancy::new(&structure.blocks, cell),
            markers: structure.marker_starts.clone(),
            bounds,
        },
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
    let layer_count = clustered.len();
    for (li, (k, slots, clusters)) in clustered.into_iter().enumerate() {
        let clusters = clusters.map_err(|source| AssembleError::Cluster { layer: k, source })?;
        let parts = components(&slots);
        let from = centroid_m(b.replay.markers(), cell);
        let order = find_tour(&clusters.centres_m, from);
        let mut planned = Vec::with_capacity(order.len());
        for (n, &c) in order.iter().enumerate() {
            if options
                .deadline
                .is_some_and(|d| std::time::Instant::now() >= d)
            {
                return Err(AssembleError::Timeout {
                    after_s: started.elapsed().as_secs_f64(),
                    layer: li + 1,
                    layers: layer_count,
                });
            }
            let next = order.get(n + 1).copied();
            planned.push(build_cluster(
                &mut b, &clusters, c, next, k, &parts, options,
            )?);
            if let Some(report) = options.progress {
                report(&PlanProgress {
                    seed: options.seed,
                    seeds_done,
                    layer: li + 1,
                    layers: layer_count,
                    cluster: n + 1,
                    clusters: order.len(),
                });
            }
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
    let prediction = predict(&plan, cert);
    Ok(Planned {
        plan,
        layers,
        prediction,
    })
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
    b: &mut Builder<'_>,
    clusters: &Clusters,
    c: usize,
    next: Option<usize>,
    k: i32,
    parts: &[(Slot, usize)],
    options: PlanOptions,
) -> Result<ClusterPlan, AssembleError> {
    let slots = &clusters.members[c];
    let start = b.actions.len();
    let m = b.replay.markers().len();
    let stranded = |why: String| AssembleError::Stranded {
        layer: k,
        cluster: slots[0],
        why,
        parts: parts.to_vec(),
    };
    // The convex refinement, as an analysis beside the plan (see `PlanOptions::refine`).
    let refinement = (options.refine && slots.len() > m)
        .then(|| refine_destinations(slots, &farthest_slots(slots, m), b.cell, b.radius));

    // Approach: when no marker is in reach of the cluster, the gait brings them until one covers
    // the slot of the cluster nearest them.
    // Reached: some block of it can be placed with the required certainty (capped at the gait's:
    // a requirement near 1 is the station search's to meet, not a reason to walk).
    let enough = b.world.cert.required().min(WALK_CERTAINTY);
    let reached = slots
        .iter()
        .any(|&s| b.replay.covered(s, None) && b.world.placement(s) >= enough);
    if !reached {
        approach(b, slots, &stranded)?;
    }

    let cluster = Cluster {
        slots,
        members: slots.iter().copied().collect(),
        next: next.map(|n| {
            let p = clusters.centres_m[n];
            [p[0] / b.cell - 0.5, p[1] / b.cell - 0.5]
        }),
        paper_order: options.step_up == StepUp::AfterCluster,
    };
    let mut world = b.world.clone();
    let (acts, stations) = choose::build(&mut world, &cluster).map_err(|stuck| match stuck {
        Stuck::NoCover(open) => stranded(format!(
            "no marker can get within {} m of the slots {open:?} (markers at {:?})",
            b.radius,
            b.replay.markers()
        )),
        Stuck::CannotStepOff(at) => {
            stranded(format!("the markers at {at:?} cannot step off the cluster"))
        }
    })?;
    for a in acts {
        b.act(a)?;
    }
    Ok(ClusterPlan {
        slots: slots.clone(),
        centre_m: clusters.centres_m[c],
        width_m: clusters.widths_m[c],
        destinations: stations,
        refinement,
        actions: start..b.actions.len(),
    })
}

/// The gait of [`walk_to_coverage`] over real rest positions, until a marker covers the slot of
/// `slots` nearest the markers: each hop covered by a marker in the camera's sight where one
/// can be, else by the radius alone.
fn approach(
    b: &mut Builder<'_>,
    slots: &[Slot],
    stranded: &dyn Fn(String) -> AssembleError,
) -> Result<(), AssembleError> {
    let centre = centroid_m(b.replay.markers(), b.cell);
    let first = *slots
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
    // Each hop seen with a margin of certainty where the gait can keep one, else with the
    // required certainty, else by the radius alone.
    let certain = |floor: f64| {
        let coverage = CertainCoverage { builder: b, floor };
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
    let required = b.world.cert.required();
    let walk = certain(WALK_CERTAINTY.max(required))
        .or_else(|_| certain(required))
        .or_else(|_| walk_with(Some(b.sight())))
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
    Ok(())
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
                    let plain = planned(spec, m, r);
                    let refined = planned_with(spec, m, r, true);
                    // The refinement is an analysis: the plan is the same. It never makes a
                    // cluster's worst slot-to-marker distance worse.
                    assert_eq!(
                        refined.plan.actions, plain.plan.actions,
                        "{spec} r={r} m={m}"
                    );
                    for c in refined.layers.iter().flat_map(|l| &l.clusters) {
                        if let Some(Ok(x)) = &c.refinement {
                            assert!(x.worst_after_m <= x.worst_before_m + 1e-12, "{spec}: {x:?}");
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
