//! The planner's choices, scored by certainty.
//!
//! Every choice the planner makes inside a cluster (where the markers stand while its blocks are
//! placed, which marker hops where and in what order, the order of the placements, where a
//! marker standing on the cluster steps to) is scored by the predicted `C*` of the steps it
//! creates, through [`StepCertainty`] (the checker's noise model, fusion and occlusion test).
//! A choice's score is its *loss*: `Σ −ln C*` over its steps, plus [`MOVE_COST`] per marker move
//! (a move is a step of the plan: fewer is better when certainty is equal), plus
//! [`BELOW_REQUIRED`] for every step below the required certainty (so the planner meets the
//! requirement wherever any choice can).
//!
//! The cluster is built in two parts:
//! - stations: a beam search over short hop sequences (at most `m` hops, the empty one
//!   included) from where the markers stand, each sequence scored by its own moves plus the
//!   simulated finish of the cluster from where it leaves the markers;
//! - finish: a greedy policy, the same in simulation and in the plan: a marker standing on an
//!   unplaced slot of the cluster steps up (onto a block placed beside it, or onto a free top in
//!   reach) as soon as it can, the best such step first; the other blocks are placed farthest
//!   from the markers first (a block between a slot and its nearest marker is placed later, so
//!   that marker is not hidden).
//!
//! The plan's own invariant (every placement, pick-up and put-down within `r` of another resting
//! marker at most one level away, [`crate::plan::covers`]) and the markers staying linked by it
//! are hard constraints of every choice.

use std::collections::HashSet;

use rayon::prelude::*;

use crate::certainty::{StepCertainty, log_certainty};
use crate::occlusion::Occupancy;
use crate::plan::{Action, covers};
use crate::structure::Slot;

/// Loss charged per marker move on top of its certainty, in units of `−ln C*`.
pub const MOVE_COST: f64 = 2e-5;

/// Loss charged per step below the required certainty.
pub const BELOW_REQUIRED: f64 = 5.0;

/// How far (cells, each way) a marker standing on the cluster looks for a free top to step to.
const STEP_OFF_CELLS: i32 = 2;

/// Slots of a cluster the quick scores sample.
const PROXY_SAMPLE: usize = 6;

/// Loss charged for a marker left below the cluster's level at its end: it can no longer
/// cover the layers above, so the plan may strand; far more than any step below the
/// requirement (which only lowers P).
const SUNK: f64 = 1000.0;

/// Width of the station search's beam.
const BEAM: usize = 3;

/// Hops per beam state whose finish is simulated.
const EXPAND: usize = 4;

/// The planning state the choices work on: placed blocks and where the markers rest.
#[derive(Debug, Clone)]
pub(crate) struct World<'a> {
    pub cert: &'a StepCertainty,
    pub cell: f64,
    pub radius: f64,
    pub occ: Occupancy,
    pub markers: Vec<Slot>,
    /// Columns a marker may use: `[i0, j0, i1, j1]`.
    pub bounds: [i32; 4],
}

/// What a choice costs: loss and the steps it makes.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(crate) struct Cost {
    pub loss: f64,
    pub moves: usize,
}

impl Cost {
    fn add_step(&mut self, c: f64, required: f64) {
        self.loss += step_loss(c, required);
    }

    fn add_move(&mut self, c: f64, required: f64) {
        self.add_step(c, required);
        self.loss += MOVE_COST;
        self.moves += 1;
    }
}

/// Loss of one step of certainty `c` against `required` (as [`Cost`] counts it).
fn step_loss(c: f64, required: f64) -> f64 {
    -log_certainty(c) + if c < required { BELOW_REQUIRED } else { 0.0 }
}

pub(crate) fn dist(a: Slot, b: Slot) -> f64 {
    let (di, dj) = (f64::from(a[0] - b[0]), f64::from(a[1] - b[1]));
    (di * di + dj * dj).sqrt()
}

impl World<'_> {
    pub fn is_placed(&self, s: Slot) -> bool {
        self.occ.get(s)
    }

    /// The slot a marker would rest in on column `(i, j)`.
    pub fn top(&self, i: i32, j: i32) -> Slot {
        let mut k = 0;
        while self.occ.get([i, j, k]) {
            k += 1;
        }
        [i, j, k]
    }

    pub fn marker_at(&self, s: Slot) -> Option<usize> {
        self.markers.iter().position(|&m| m == s)
    }

    /// True when a marker other than `moving` could rest at `s` now.
    pub fn can_rest(&self, s: Slot, moving: Option<usize>) -> bool {
        if s[2] < 0 || self.is_placed(s) {
            return false;
        }
        if s[2] > 0 && !self.is_placed([s[0], s[1], s[2] - 1]) {
            return false;
        }
        match self.marker_at(s) {
            Some(o) => Some(o) == moving,
            None => true,
        }
    }

    /// The plan's coverage invariant at `point`, by the markers other than `except`.
    pub fn covered(&self, point: Slot, except: Option<usize>) -> bool {
        self.markers
            .iter()
            .enumerate()
            .any(|(i, &m)| Some(i) != except && covers(m, point, self.cell, self.radius))
    }

    /// True when the markers are linked by the coverage invariant.
    pub fn linked(&self) -> bool {
        linked(&self.markers, self.cell, self.radius)
    }

    /// True when marker `i` may hop to `to`: a rest, covered at pick-up and put-down, and the
    /// markers linked after.
    pub fn hop_allowed(&mut self, i: usize, to: Slot) -> bool {
        let from = self.markers[i];
        if to == from || !self.can_rest(to, Some(i)) {
            return false;
        }
        if !self.covered(from, Some(i)) || !self.covered(to, Some(i)) {
            return false;
        }
        self.markers[i] = to;
        let ok = self.linked();
        self.markers[i] = from;
        ok
    }

    pub fn placement(&self, s: Slot) -> f64 {
        self.cert.placement(s, &self.markers, &self.occ)
    }

    pub fn move_certainty(&self, i: usize, to: Slot) -> f64 {
        self.cert.move_certainty(i, to, &self.markers, &self.occ)
    }

    /// A placement the plan can make: in the structure, unplaced, supported, no marker there,
    /// covered.
    pub fn placeable(&self, s: Slot) -> bool {
        !self.is_placed(s)
            && (s[2] == 0 || self.is_placed([s[0], s[1], s[2] - 1]))
            && self.marker_at(s).is_none()
            && self.covered(s, None)
    }

    pub fn apply(&mut self, a: &Action) {
        match *a {
            Action::PlaceBlock { slot } => self.occ.set(slot),
            Action::MoveMarker { marker, to, .. } => self.markers[marker as usize] = to,
        }
    }

    /// Free rests in the columns `lo..=hi` (clipped to the bounds).
    fn rests_in(&self, lo: [i32; 2], hi: [i32; 2]) -> Vec<Slot> {
        let [bi0, bj0, bi1, bj1] = self.bounds;
        let mut out = Vec::new();
        for j in lo[1].max(bj0)..=hi[1].min(bj1) {
            for i in lo[0].max(bi0)..=hi[0].min(bi1) {
                let t = self.top(i, j);
                if self.marker_at(t).is_none() {
                    out.push(t);
                }
            }
        }
        out
    }
}

/// True when every slot of `markers` reaches every other through slots that cover each other.
pub(crate) fn linked(markers: &[Slot], cell: f64, radius: f64) -> bool {
    let n = markers.len();
    if n == 0 {
        return true;
    }
    let mut reached = vec![false; n];
    reached[0] = true;
    let mut stack = vec![0];
    let mut count = 1;
    while let Some(a) = stack.pop() {
        for b in 0..n {
            if !reached[b] && covers(markers[a], markers[b], cell, radius) {
                reached[b] = true;
                count += 1;
                stack.push(b);
            }
        }
    }
    count == n
}

/// One cluster to build.
pub(crate) struct Cluster<'c> {
    pub slots: &'c [Slot],
    pub members: HashSet<Slot>,
    /// The next cluster's centre (slot coordinates), where the markers should end up near.
    pub next: Option<[f64; 2]>,
    /// Algorithm 2 as written: markers on the cluster step off only once every other block of
    /// it is placed.
    pub paper_order: bool,
}

impl Cluster<'_> {
    fn bbox(&self) -> ([i32; 2], [i32; 2]) {
        let (mut lo, mut hi) = ([i32::MAX; 2], [i32::MIN; 2]);
        for s in self.slots {
            lo = [lo[0].min(s[0]), lo[1].min(s[1])];
            hi = [hi[0].max(s[0]), hi[1].max(s[1])];
        }
        (lo, hi)
    }

    fn unplaced(&self, w: &World<'_>) -> bool {
        self.slots.iter().any(|&s| !w.is_placed(s))
    }

    /// Markers standing on an unplaced slot of the cluster.
    fn waiting(&self, w: &World<'_>) -> Vec<usize> {
        (0..w.markers.len())
            .filter(|&i| self.members.contains(&w.markers[i]))
            .collect()
    }

    /// The cluster's level (its lowest slot's `k`).
    fn level(&self) -> i32 {
        self.slots.iter().map(|s| s[2]).min().unwrap_or(0)
    }

    fn toward_next(&self, t: Slot) -> f64 {
        self.next.map_or(0.0, |n| {
            let (di, dj) = (f64::from(t[0]) - n[0], f64::from(t[1]) - n[1]);
            (di * di + dj * dj).sqrt()
        })
    }
}

/// Loss per cell of distance from the next cluster where a marker steps to (a tie-breaker that
/// leaves the markers near the work to come).
const TOWARD_NEXT: f64 = 2e-5;

/// Why a cluster could not be finished.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Stuck {
    /// No placement is covered and no hop helps.
    NoCover(Vec<Slot>),
    /// Markers on the cluster cannot step off.
    CannotStepOff(Vec<Slot>),
}

/// One greedy step of the finish policy, or `None` when the cluster is done.
fn finish_step(w: &mut World<'_>, c: &Cluster<'_>) -> Result<Option<Vec<Action>>, Stuck> {
    match finish_step_with(w, c, false) {
        // Stuck with markers on the cluster: look for a step off anywhere in reach, down too.
        Err(Stuck::CannotStepOff(_)) => finish_step_with(w, c, true),
        other => other,
    }
}

fn finish_step_with(
    w: &mut World<'_>,
    c: &Cluster<'_>,
    wide: bool,
) -> Result<Option<Vec<Action>>, Stuck> {
    let required = w.cert.required();
    let waiting = c.waiting(w);
    let others_left = c.slots.iter().any(|&s| w.placeable(s));
    let waiting = if c.paper_order && others_left {
        Vec::new()
    } else {
        waiting
    };
    // What is left of the cluster besides the waiting markers' slots: a step off must leave it
    // covered.
    let sample: Vec<Slot> = if waiting.is_empty() {
        Vec::new()
    } else {
        let mut left = spread_sample(w, c, PROXY_SAMPLE);
        left.retain(|s| w.marker_at(*s).is_none());
        left
    };
    // 1. A marker on the cluster steps up as soon as it can: onto a free top in reach, or onto
    //    a block placed beside it first; then a block goes where it stood.
    let mut best: Option<(f64, Vec<Action>)> = None;
    for &i in &waiting {
        let at = w.markers[i];
        if !w.covered(at, Some(i)) {
            continue;
        }
        let reach = (w.radius / w.cell).floor() as i32;
        // Wide: any top a hop can reach with a partner within r of it.
        let reach = if wide {
            2 * reach + 1
        } else {
            reach.min(STEP_OFF_CELLS)
        };
        // (a) onto a free top nearby.
        for t in w.rests_in(
            [at[0] - reach, at[1] - reach],
            [at[0] + reach, at[1] + reach],
        ) {
            // Not down (a marker below the layer cannot cover the layers above it) unless
            // nothing else is left.
            if c.members.contains(&t) || (t[2] < at[2] && !wide) || !w.hop_allowed(i, t) {
                continue;
            }
            // Every term is a loss: a candidate is dropped as soon as its partial sum cannot
            // beat the best so far (the choice is the same as scoring them all).
            let bound = best.as_ref().map_or(f64::INFINITY, |(b, _)| *b);
            let mut loss = MOVE_COST + TOWARD_NEXT * c.toward_next(t);
            loss += step_loss(w.move_certainty(i, t), required);
            if loss >= bound {
                continue;
            }
            let from = w.markers[i];
            w.markers[i] = t;
            let ok = w.covered(at, None);
            if ok {
                loss += step_loss(w.placement(at), required);
            }
            if ok && loss < bound {
                w.occ.set(at);
                loss += station_proxy_within(w, &sample, bound - loss);
                w.occ.clear(at);
            }
            w.markers[i] = from;
            if !ok || loss >= bound {
                continue;
            }
            let acts = vec![
                Action::MoveMarker {
                    marker: i as u32,
                    from: at,
                    to: t,
                },
                Action::PlaceBlock { slot: at },
            ];
            if best.as_ref().is_none_or(|(b, _)| loss < *b) {
                best = Some((loss, acts));
            }
        }
        // (b) onto a block placed beside it.
        for &t in c.slots {
            if dist(t, at) > 1.5 || !w.placeable(t) {
                continue;
            }
            let up = [t[0], t[1], t[2] + 1];
            let bound = best.as_ref().map_or(f64::INFINITY, |(b, _)| *b);
            let mut loss =
                MOVE_COST + TOWARD_NEXT * c.toward_next(up) + step_loss(w.placement(t), required);
            if loss >= bound {
                continue;
            }
            w.occ.set(t);
            let mut ok = w.hop_allowed(i, up);
            if ok {
                loss += step_loss(w.move_certainty(i, up), required);
                w.markers[i] = up;
                ok = w.covered(at, None);
                if ok && loss < bound {
                    loss += step_loss(w.placement(at), required);
                    if loss < bound {
                        w.occ.set(at);
                        loss += station_proxy_within(w, &sample, bound - loss);
                        w.occ.clear(at);
                    }
                }
                w.markers[i] = at;
            }
            w.occ.clear(t);
            if !ok || loss >= bound {
                continue;
            }
            let acts = vec![
                Action::PlaceBlock { slot: t },
                Action::MoveMarker {
                    marker: i as u32,
                    from: at,
                    to: up,
                },
                Action::PlaceBlock { slot: at },
            ];
            if best.as_ref().is_none_or(|(b, _)| loss < *b) {
                best = Some((loss, acts));
            }
        }
    }
    // A step-off below the requirement waits while other blocks can be placed (the markers'
    // partners may yet be better placed for it); at the end it is taken all the same.
    let floor = station_proxy(w, &sample);
    if let Some((loss, acts)) = best
        && (loss - floor < BELOW_REQUIRED || !others_left)
    {
        return Ok(Some(acts));
    }
    // 2. The other blocks, farthest from the markers first.
    let near = |s: Slot| {
        w.markers
            .iter()
            .map(|&m| dist(m, s))
            .fold(f64::INFINITY, f64::min)
    };
    let next = c
        .slots
        .iter()
        .copied()
        .filter(|&s| w.placeable(s))
        .max_by(|&a, &b| near(a).total_cmp(&near(b)).then(b.cmp(&a)));
    if let Some(s) = next {
        return Ok(Some(vec![Action::PlaceBlock { slot: s }]));
    }
    if !c.unplaced(w) {
        return Ok(None);
    }
    // 3. Stuck: unplaced slots none of which is covered, or markers that cannot step off.
    if waiting.is_empty() {
        Err(Stuck::NoCover(
            c.slots
                .iter()
                .copied()
                .filter(|&s| !w.is_placed(s))
                .collect(),
        ))
    } else {
        Err(Stuck::CannotStepOff(
            waiting.iter().map(|&i| w.markers[i]).collect(),
        ))
    }
}

/// Runs the finish policy to the end of the cluster: its actions and their cost. On `Stuck`,
/// one repositioning hop (the best by the same score) is tried before giving up.
pub(crate) fn finish(w: &mut World<'_>, c: &Cluster<'_>) -> Result<(Vec<Action>, Cost), Stuck> {
    finish_within(w, c, f64::INFINITY)?.ok_or_else(|| Stuck::NoCover(Vec::new()))
}

/// [`finish`], giving up (`Ok(None)`) once its loss exceeds `bound`.
fn finish_within(
    w: &mut World<'_>,
    c: &Cluster<'_>,
    bound: f64,
) -> Result<Option<(Vec<Action>, Cost)>, Stuck> {
    let required = w.cert.required();
    let mut out = Vec::new();
    let mut cost = Cost::default();
    let mut rescues = 0;
    loop {
        if cost.loss > bound {
            return Ok(None);
        }
        let acts = match finish_step(w, c) {
            Ok(Some(acts)) => acts,
            Ok(None) => return Ok(Some((out, cost))),
            Err(stuck) => {
                rescues += 1;
                if rescues > 2 * w.markers.len() + 2 {
                    return Err(stuck);
                }
                match best_single_hop(w, c) {
                    Some(hop) => vec![hop],
                    None => return Err(stuck),
                }
            }
        };
        for a in &acts {
            match *a {
                Action::PlaceBlock { slot } => cost.add_step(w.placement(slot), required),
                Action::MoveMarker { marker, to, .. } => {
                    cost.add_move(w.move_certainty(marker as usize, to), required);
                }
            }
            w.apply(a);
            out.push(*a);
        }
    }
}

/// What the markers' positions at the end of a cluster are expected to cost later: each marker
/// must be picked up again, so the loss of its pick-up from where it rests (the others reading
/// from above it, past the placed blocks), and a little per cell from the next cluster. A marker
/// left behind, or sunk where its partners cannot see it, costs here what it will cost then.
fn readiness(w: &World<'_>, c: &Cluster<'_>) -> f64 {
    let required = w.cert.required();
    let level = c.level();
    (0..w.markers.len())
        .map(|i| {
            let t = w.markers[i];
            let pick = w.cert.vantage(t, &w.markers, Some(i), &w.occ, None);
            // A marker left below the cluster's level cannot cover the layers above it.
            let sunk = if t[2] < level { SUNK } else { 0.0 };
            step_loss(pick, required) + sunk + TOWARD_NEXT * c.toward_next(t)
        })
        .sum()
}

/// Candidate stations around the cluster: free rests within two cells of its box.
fn candidates(w: &World<'_>, c: &Cluster<'_>) -> Vec<Slot> {
    let (lo, hi) = c.bbox();
    // Below the cluster's level a marker is read from over a cell farther away and hidden by
    // the cluster's blocks: never a station.
    let level = c.level();
    let mut out = w.rests_in([lo[0] - 2, lo[1] - 2], [hi[0] + 2, hi[1] + 2]);
    out.retain(|t| t[2] >= level);
    out
}

/// [`station_proxy`], stopping once the sum passes `bound` (it then only matters that it did).
fn station_proxy_within(w: &World<'_>, sample: &[Slot], bound: f64) -> f64 {
    let required = w.cert.required();
    let mut sum = 0.0;
    for &s in sample {
        sum += if w.covered(s, None) {
            step_loss(w.placement(s), required)
        } else {
            BELOW_REQUIRED * 2.0
        };
        if sum > bound {
            break;
        }
    }
    sum
}

/// Quick score of the markers' stations for the cluster: the loss of placing a spread sample of
/// its unplaced slots from there (no simulation of what the placements hide).
fn station_proxy(w: &World<'_>, sample: &[Slot]) -> f64 {
    station_proxy_within(w, sample, f64::INFINITY)
}

/// Up to `n` unplaced slots of the cluster spread over it (farthest-point order).
fn spread_sample(w: &World<'_>, c: &Cluster<'_>, n: usize) -> Vec<Slot> {
    let open: Vec<Slot> = c
        .slots
        .iter()
        .copied()
        .filter(|&s| !w.is_placed(s))
        .collect();
    if open.len() <= n {
        return open;
    }
    let mut chosen = vec![open[0]];
    let mut nearest: Vec<f64> = open.iter().map(|&s| dist(s, open[0])).collect();
    while chosen.len() < n {
        let (k, _) = nearest
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1).then(b.0.cmp(&a.0)))
            .unwrap_or((0, &0.0));
        chosen.push(open[k]);
        for (q, &s) in open.iter().enumerate() {
            nearest[q] = nearest[q].min(dist(s, open[k]));
        }
    }
    chosen
}

/// The best single hop for the cluster's remaining work (used when the finish is stuck).
fn best_single_hop(w: &mut World<'_>, c: &Cluster<'_>) -> Option<Action> {
    let sample = spread_sample(w, c, PROXY_SAMPLE);
    let required = w.cert.required();
    let cands = candidates(w, c);
    let mut best: Option<(f64, Action)> = None;
    for i in 0..w.markers.len() {
        for &t in &cands {
            if !w.hop_allowed(i, t) {
                continue;
            }
            let mv = w.move_certainty(i, t);
            let from = w.markers[i];
            w.markers[i] = t;
            let score = step_loss(mv, required) + station_proxy(w, &sample);
            w.markers[i] = from;
            if best.as_ref().is_none_or(|(b, _)| score < *b) {
                best = Some((
                    score,
                    Action::MoveMarker {
                        marker: i as u32,
                        from,
                        to: t,
                    },
                ));
            }
        }
    }
    best.map(|(_, a)| a)
}

/// A hop sequence under consideration and its loss so far.
#[derive(Clone)]
struct Beam {
    hops: Vec<Action>,
    markers: Vec<Slot>,
    loss: f64,
}

/// Plans the cluster: the stations (a beam search over hop sequences of at most `m` hops, each
/// scored by its moves and the simulated finish), then the finish. Returns the actions and the
/// markers' stations (where they stood when the first block of the cluster was placed).
pub(crate) fn build(w: &mut World<'_>, c: &Cluster<'_>) -> Result<(Vec<Action>, Vec<Slot>), Stuck> {
    let required = w.cert.required();
    let m = w.markers.len();
    let sample = spread_sample(w, c, PROXY_SAMPLE);
    let cands = candidates(w, c);
    let simulate = |w: &World<'_>, markers: &[Slot], bound: f64| -> Option<f64> {
        let mut sim = w.clone();
        sim.markers = markers.to_vec();
        finish_within(&mut sim, c, bound)
            .ok()
            .flatten()
            .map(|(_, cost)| {
                // Markers left far from the next cluster cost a long hop later.
                cost.loss + readiness(&sim, c)
            })
    };
    let start = Beam {
        hops: Vec::new(),
        markers: w.markers.clone(),
        loss: 0.0,
    };
    let mut best: Option<(f64, Beam)> =
        simulate(w, &w.markers, f64::INFINITY).map(|f| (f, start.clone()));
    let mut beam = vec![start];
    for _depth in 0..=m {
        // Every hop from every beam state, scored quickly.
        let mut scored: Vec<(f64, Beam)> = Vec::new();
        // The best quick scores so far, ascending (at most `BEAM * EXPAND`).
        let mut top: Vec<f64> = Vec::with_capacity(BEAM * EXPAND + 1);
        // Every term of a sequence's score is a loss, so a hop whose sequence already loses more
        // than the best finished score cannot win: it is not scored at all.
        let bound = best.as_ref().map_or(f64::INFINITY, |(s, _)| *s);
        for b in &beam {
            let mut probe = World {
                markers: b.markers.clone(),
                ..w.clone()
            };
            for i in 0..m {
                // A marker hops at most twice in a sequence, never twice in a row (two hops in a
                // row by one marker are never better than one).
                let by_i = |h: &Action| matches!(h, Action::MoveMarker { marker, .. } if *marker as usize == i);
                if b.hops.iter().filter(|h| by_i(h)).count() >= 2 || b.hops.last().is_some_and(by_i)
                {
                    continue;
                }
                let pick =
                    probe
                        .cert
                        .vantage(probe.markers[i], &probe.markers, Some(i), &probe.occ, None);
                if pick <= 0.0 || b.loss + step_loss(pick, required) + MOVE_COST >= bound {
                    continue;
                }
                for &t in &cands {
                    if probe.marker_at(t).is_some() {
                        continue;
                    }
                    let put = probe
                        .cert
                        .vantage(t, &probe.markers, Some(i), &probe.occ, None);
                    if put <= 0.0 {
                        continue;
                    }
                    let mv = pick * put;
                    let loss = b.loss + step_loss(mv, required) + MOVE_COST;
                    if loss >= bound || !probe.hop_allowed(i, t) {
                        continue;
                    }
                    // Only the best `BEAM * EXPAND` quick scores go on: a hop that cannot enter
                    // them is not scored further.
                    let cut = if top.len() >= BEAM * EXPAND {
                        top[BEAM * EXPAND - 1]
                    } else {
                        f64::INFINITY
                    };
                    if loss >= cut {
                        continue;
                    }
                    let from = probe.markers[i];
                    probe.markers[i] = t;
                    let mut quick = loss + station_proxy_within(&probe, &sample, cut - loss);
                    if quick < cut {
                        quick += readiness(&probe, c);
                    }
                    if quick >= cut {
                        probe.markers[i] = from;
                        continue;
                    }
                    let at = top.partition_point(|&q| q <= quick);
                    top.insert(at, quick);
                    top.truncate(BEAM * EXPAND);
                    let mut next = b.clone();
                    next.hops.push(Action::MoveMarker {
                        marker: i as u32,
                        from,
                        to: t,
                    });
                    next.markers = probe.markers.clone();
                    next.loss = loss;
                    probe.markers[i] = from;
                    scored.push((quick, next));
                }
            }
        }
        if scored.is_empty() {
            break;
        }
        scored.sort_by(|a, b| a.0.total_cmp(&b.0));
        scored.truncate(BEAM * EXPAND);
        let shared: &World<'_> = w;
        let mut full: Vec<(f64, Beam)> = scored
            .into_par_iter()
            .filter_map(|(_, b)| {
                if b.loss >= bound {
                    return None;
                }
                simulate(shared, &b.markers, bound - b.loss).map(|f| (b.loss + f, b))
            })
            .collect();
        full.sort_by(|a, b| a.0.total_cmp(&b.0));
        let improved = full
            .first()
            .is_some_and(|(s, _)| best.as_ref().is_none_or(|(bs, _)| *s < *bs));
        if improved && let Some((s, b)) = full.first() {
            best = Some((*s, b.clone()));
        }
        // A depth that improves on nothing ends the search (longer sequences only add moves),
        // unless the best so far leaves a marker sunk: climbing can take more hops than one.
        let sunk = best.as_ref().is_some_and(|(s, _)| *s >= SUNK);
        if !improved && best.is_some() && !sunk {
            break;
        }
        beam = full.into_iter().take(BEAM).map(|(_, b)| b).collect();
        if beam.is_empty() {
            break;
        }
    }
    // The start's score costs a simulation: only when someone listens.
    if tracing::enabled!(tracing::Level::DEBUG) {
        tracing::debug!(
            "cluster {:?}.. ({} slots) markers {:?}: start {:?}, best {:?}",
            c.slots.first(),
            c.slots.len(),
            w.markers,
            simulate(w, &w.markers, f64::INFINITY),
            best.as_ref().map(|(s, b)| (*s, b.hops.clone()))
        );
    }
    let mut out = Vec::new();
    if let Some((_, b)) = best {
        for h in &b.hops {
            w.apply(h);
            out.push(*h);
        }
    }
    let stations = w.markers.clone();
    let (rest, _) = finish(w, c)?;
    out.extend(rest);
    Ok((out, stations))
}
