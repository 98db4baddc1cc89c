//! The planner service's logic, apart from its ports: a [`PlanRequest`] from the wire validated
//! and planned, the plan as [`PlanAction`]s, plan ids and the plan file. The binary
//! (`src/bin/planner.rs`) wires [`Planner::answer`] to the request server and the plan topic.
//!
//! The plan on the wire, one [`PlanAction`] per action of the plan, in order:
//! - `MoveMarker`: `marker_id` is the marker's index in the request's `markers` (the plan's
//!   marker ids), `from` and `to` its rest slots before and after.
//! - `PlaceBlock`: `to` is the slot filled; `from` repeats it and `marker_id` is [`NO_MARKER`]
//!   (`u32::MAX`; 0 would name a real marker).
//!
//! `plan_id` is the wall clock (ns since the Unix epoch) when the plan was made, raised if need
//! be to one more than the previous id of this process, so ids increase within a run and, as
//! long as the wall clock does not step back by the length of a run, never repeat across
//! restarts or reboots (a `CLOCK_MONOTONIC` id would start over at every boot).

use std::path::{Path, PathBuf};
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use breadcrumb_interfaces::{
    PlanAction, PlanActionKind, PlanHeader, PlanReply, PlanReplyStatus, PlanRequest,
    monotonic_now_ns, wire_text,
};
use iceoryx2_bb_container::string::StaticString;
use iceoryx2_bb_container::vector::Vector as _;

use crate::assemble::MAX_RADIUS_M;
use crate::plan::{MAX_BOX_CELLS, MAX_COORD};
use crate::{Action, AssembleError, Plan, PlanOptions, Slot, Structure};

/// `marker_id` of a `PlaceBlock` action: no marker.
pub const NO_MARKER: u32 = u32::MAX;

/// Most cells the coverage radius may span. The planner searches windows of about `r / c`
/// cells around the markers, so a tiny cell under a large radius would make it run for ever
/// (or overflow its slot arithmetic).
pub const MAX_RADIUS_CELLS: f64 = 100.0;

/// Why a request got no plan: the reply's status and reason.
#[derive(Debug, Clone, PartialEq)]
pub struct Refusal {
    /// `Invalid` (the request is wrong) or `Unplannable` (no plan could be made or sent).
    pub status: PlanReplyStatus,
    /// Why, in words naming the field or the cause.
    pub reason: String,
}

impl Refusal {
    fn invalid(reason: String) -> Self {
        Self {
            status: PlanReplyStatus::Invalid,
            reason,
        }
    }

    fn unplannable(reason: String) -> Self {
        Self {
            status: PlanReplyStatus::Unplannable,
            reason,
        }
    }

    /// The reply to request `request_id`.
    #[must_use]
    pub fn reply(&self, request_id: u64) -> PlanReply {
        PlanReply {
            request_id,
            status: self.status.into(),
            plan_id: 0,
            action_count: 0,
            reason: wire_text(&self.reason),
        }
    }
}

pub use crate::certainty::Judge;

/// Validates `request` and plans it (Algorithm 2 with the request's radius, seed and `refine`),
/// each step's certainty judged by `judge`.
///
/// # Errors
/// `Invalid` naming the field for a bad number or slot, `Unplannable` when the planner finds no
/// plan.
pub fn plan_request(request: &PlanRequest, judge: &Judge) -> Result<Plan, Refusal> {
    let cell = request.cell_size_m;
    let radius = request.coverage_radius_m;
    if !(cell.is_finite() && cell > 0.0) {
        return Err(Refusal::invalid(format!(
            "cell_size_m is {cell}: it must be a finite positive length in metres"
        )));
    }
    if !(radius.is_finite() && radius > 0.0 && radius <= MAX_RADIUS_M) {
        return Err(Refusal::invalid(format!(
            "coverage_radius_m is {radius}: it must be positive and at most {MAX_RADIUS_M} m"
        )));
    }
    if radius / cell > MAX_RADIUS_CELLS {
        return Err(Refusal::invalid(format!(
            "coverage_radius_m {radius} m spans {:.0} cells of cell_size_m {cell} m: at most {MAX_RADIUS_CELLS} are planned",
            radius / cell
        )));
    }
    let blocks = request.blocks.as_slice();
    let markers = request.markers.as_slice();
    check_slots(blocks, markers)?;
    let origin = format!("request {}", request.request_id);
    let structure = Structure::new(&origin, cell, blocks.to_vec(), markers.to_vec())
        .map_err(|e| Refusal::invalid(e.to_string()))?;
    let options = PlanOptions {
        radius_m: radius,
        seed: request.seed,
        refine: request.refine == true,
        ..PlanOptions::new(radius)
    };
    let cert = judge.step_certainty(options.standoff_m, options.required_certainty, cell);
    match crate::plan_with(&structure, options, &cert) {
        Ok(planned) => Ok(planned.plan),
        Err(e @ AssembleError::Invalid(_)) => {
            tracing::error!("{origin}: BUG in the planner, its plan is withheld: {e}");
            Err(Refusal::unplannable(e.to_string()))
        }
        Err(e) => Err(Refusal::unplannable(e.to_string())),
    }
}

/// Refuses slots the plan file could not hold (and the planner's slot arithmetic could
/// overflow on): coordinates beyond [`MAX_COORD`], a box of more than [`MAX_BOX_CELLS`].
fn check_slots(blocks: &[Slot], markers: &[Slot]) -> Result<(), Refusal> {
    let named = blocks
        .iter()
        .map(|s| ("blocks", s))
        .chain(markers.iter().map(|s| ("markers", s)));
    for (field, s) in named {
        let bound = MAX_COORD.unsigned_abs();
        if s.iter().any(|c| c.unsigned_abs() > bound) {
            return Err(Refusal::invalid(format!(
                "{field} has slot {s:?}: coordinates must lie within +/-{MAX_COORD}"
            )));
        }
    }
    let span = |axis: usize| {
        let (lo, hi) = blocks.iter().fold((i32::MAX, i32::MIN), |(lo, hi), s| {
            (lo.min(s[axis]), hi.max(s[axis]))
        });
        // Coordinates are bounded above, so this neither overflows nor goes negative.
        u64::try_from(i64::from(hi) - i64::from(lo) + 1).unwrap_or(0)
    };
    let volume = span(0) * span(1) * span(2);
    if volume > MAX_BOX_CELLS {
        return Err(Refusal::invalid(format!(
            "blocks span a box of {volume} cells: at most {MAX_BOX_CELLS}"
        )));
    }
    Ok(())
}

/// One action on the wire (see the module's documentation for the conventions).
#[must_use]
pub fn to_message(index: u32, action: &Action) -> PlanAction {
    match *action {
        Action::MoveMarker { marker, from, to } => PlanAction {
            index,
            kind: PlanActionKind::MoveMarker.into(),
            marker_id: marker,
            from,
            to,
        },
        Action::PlaceBlock { slot } => PlanAction {
            index,
            kind: PlanActionKind::PlaceBlock.into(),
            marker_id: NO_MARKER,
            from: slot,
            to: slot,
        },
    }
}

/// A plan file that could not be written.
#[derive(Debug, thiserror::Error)]
#[error("cannot write {}: {source}", path.display())]
pub struct PlanFileError {
    /// The file.
    pub path: PathBuf,
    /// Why.
    pub source: std::io::Error,
}

/// Writes `plan` as `dir/plan-<plan_id>.json`, atomically: a reader sees the whole file or none.
///
/// # Errors
/// The file and the I/O error.
pub fn write_plan(dir: &Path, plan_id: u64, plan: &Plan) -> Result<PathBuf, PlanFileError> {
    use breadcrumb_node::files::{Access, write_atomic};
    let path = dir.join(format!("plan-{plan_id}.json"));
    let mut text = plan.to_json();
    text.push('\n');
    match write_atomic(&path, text.as_bytes(), Access::Private) {
        Ok(()) => Ok(path),
        Err(source) => Err(PlanFileError { path, source }),
    }
}

/// Makes plan ids: the wall clock in ns, strictly increasing within the process.
#[derive(Debug, Default)]
pub struct PlanIds {
    last: u64,
}

impl PlanIds {
    /// The next id.
    pub fn next_id(&mut self) -> u64 {
        let now = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX));
        self.last = now.max(self.last.saturating_add(1));
        self.last
    }
}

/// The service's state: where plan files go and the ids made so far.
#[derive(Debug, Default)]
pub struct Planner {
    /// Also write every plan as `DIR/plan-<plan_id>.json`.
    pub out_dir: Option<PathBuf>,
    /// What steps are judged with.
    pub judge: Judge,
    ids: PlanIds,
}

impl Planner {
    /// A planner writing plan files to `out_dir`, if any, judging steps with `judge`.
    #[must_use]
    pub fn new(out_dir: Option<PathBuf>, judge: Judge) -> Self {
        Self {
            out_dir,
            judge,
            ids: PlanIds::default(),
        }
    }

    /// Plans `request`, hands the plan to `publish` (header and actions) and makes the reply:
    /// `Planned` with the plan's id once published, otherwise the refusal. The plan file, if
    /// asked for, is written before publishing; it is a copy for people and tools, so a file that
    /// cannot be written does not withhold the plan.
    pub fn answer<E: std::fmt::Display>(
        &mut self,
        request: &PlanRequest,
        publish: impl FnOnce(PlanHeader, &[PlanAction]) -> Result<(), E>,
    ) -> PlanReply {
        let id = request.request_id;
        tracing::info!(
            "request {id}: {} blocks, {} markers, cell {} m, r {} m, seed {}{}",
            request.blocks.len(),
            request.markers.len(),
            request.cell_size_m,
            request.coverage_radius_m,
            request.seed,
            if request.refine == true {
                ", refined"
            } else {
                ""
            }
        );
        let started = Instant::now();
        let plan = match plan_request(request, &self.judge) {
            Ok(plan) => plan,
            Err(refusal) => {
                tracing::warn!("request {id}: {:?}: {}", refusal.status, refusal.reason);
                return refusal.reply(id);
            }
        };
        let seconds = started.elapsed().as_secs_f64();
        let Ok(action_count) = u32::try_from(plan.actions.len()) else {
            return Refusal::unplannable(format!(
                "the plan has {} actions, more than a plan message counts",
                plan.actions.len()
            ))
            .reply(id);
        };
        let plan_id = self.ids.next_id();
        if let Some(dir) = &self.out_dir {
            match write_plan(dir, plan_id, &plan) {
                Ok(path) => tracing::info!("plan {plan_id}: wrote {}", path.display()),
                Err(e) => tracing::warn!("plan {plan_id}: {e}"),
            }
        }
        let header = PlanHeader {
            plan_id,
            stamp_ns: monotonic_now_ns(),
            cell_size_m: request.cell_size_m,
            coverage_radius_m: request.coverage_radius_m,
            action_count,
        };
        let actions: Vec<PlanAction> = plan
            .actions
            .iter()
            .zip(0_u32..)
            .map(|(action, index)| to_message(index, action))
            .collect();
        if let Err(e) = publish(header, &actions) {
            // Not fatal: nothing the planner holds would be republished by a restart, and the
            // client is told why it gets no plan.
            tracing::warn!("request {id}: plan {plan_id} was not published: {e}");
            return Refusal::unplannable(format!("the plan was made but not published: {e}"))
                .reply(id);
        }
        tracing::info!(
            "request {id}: plan {plan_id}: {action_count} actions ({} marker moves) in {seconds:.2} s",
            plan.marker_moves()
        );
        PlanReply {
            request_id: id,
            status: PlanReplyStatus::Planned.into(),
            plan_id,
            action_count,
            reason: StaticString::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn place_block_names_no_marker() {
        let a = to_message(3, &Action::PlaceBlock { slot: [1, 2, 0] });
        assert_eq!(
            (a.index, a.kind, a.marker_id, a.from, a.to),
            (
                3,
                PlanActionKind::PlaceBlock.into(),
                NO_MARKER,
                [1, 2, 0],
                [1, 2, 0]
            )
        );
        let m = to_message(
            4,
            &Action::MoveMarker {
                marker: 1,
                from: [0, -1, 0],
                to: [0, 0, 1],
            },
        );
        assert_eq!(
            (m.kind, m.marker_id, m.from, m.to),
            (PlanActionKind::MoveMarker.into(), 1, [0, -1, 0], [0, 0, 1])
        );
    }

    #[test]
    fn plan_ids_increase() {
        let mut ids = PlanIds::default();
        let a = ids.next_id();
        let b = ids.next_id();
        assert!(b > a && a > 1_600_000_000_000_000_000, "{a} {b}");
    }

    #[test]
    fn bad_numbers_and_slots_are_invalid_and_named() {
        let mut request = PlanRequest {
            cell_size_m: 0.4,
            coverage_radius_m: f64::NAN,
            ..PlanRequest::default()
        };
        let e = plan_request(&request, &Judge::default()).unwrap_err();
        assert_eq!(e.status, PlanReplyStatus::Invalid);
        assert!(e.reason.contains("coverage_radius_m"), "{}", e.reason);
        request.coverage_radius_m = 1.5;
        request.cell_size_m = -1.0;
        let e = plan_request(&request, &Judge::default()).unwrap_err();
        assert!(e.reason.contains("cell_size_m"), "{}", e.reason);
        request.cell_size_m = 1e-6;
        let e = plan_request(&request, &Judge::default()).unwrap_err();
        assert!(e.reason.contains("cells"), "{}", e.reason);
        request.cell_size_m = 0.4;
        request.blocks.push([i32::MIN, 0, 0]).unwrap();
        let e = plan_request(&request, &Judge::default()).unwrap_err();
        assert_eq!(e.status, PlanReplyStatus::Invalid);
        assert!(e.reason.contains("blocks has slot"), "{}", e.reason);
    }

    fn small_request() -> PlanRequest {
        let mut request = PlanRequest {
            request_id: 7,
            cell_size_m: 0.4,
            coverage_radius_m: 1.5,
            ..PlanRequest::default()
        };
        for x in 0..3 {
            request.blocks.push([x, 0, 0]).unwrap();
        }
        request.markers.push([-1, 0, 0]).unwrap();
        request.markers.push([-1, 1, 0]).unwrap();
        request
    }

    #[test]
    fn an_answer_publishes_the_plan_then_replies_with_its_id_and_writes_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let mut planner = Planner::new(Some(dir.path().to_owned()), Judge::default());
        let mut seen = None;
        let reply = planner.answer(&small_request(), |header, actions| {
            seen = Some((header, actions.to_vec()));
            Ok::<(), String>(())
        });
        let (header, actions) = seen.expect("published");
        assert_eq!(reply.status, PlanReplyStatus::Planned, "{}", reply.reason);
        assert_eq!((reply.request_id, reply.plan_id), (7, header.plan_id));
        assert_eq!(reply.action_count as usize, actions.len());
        assert_eq!(header.action_count as usize, actions.len());
        let placed = actions
            .iter()
            .filter(|a| a.kind == PlanActionKind::PlaceBlock)
            .count();
        assert_eq!(placed, 3);
        assert!(actions.iter().zip(0..).all(|(a, i)| a.index == i));
        let file = dir.path().join(format!("plan-{}.json", header.plan_id));
        assert!(file.is_file(), "{} missing", file.display());
    }

    #[test]
    fn a_plan_that_cannot_be_published_is_refused_with_the_cause() {
        let mut planner = Planner::new(None, Judge::default());
        let reply = planner.answer(&small_request(), |_, _| Err("no loan"));
        assert_eq!(reply.status, PlanReplyStatus::Unplannable);
        assert!(
            reply.reason.to_string().contains("no loan"),
            "{}",
            reply.reason
        );
        let mut bad = small_request();
        bad.cell_size_m = f64::INFINITY;
        let reply = planner.answer(&bad, |_, _| -> Result<(), String> {
            panic!("an invalid request is not published")
        });
        assert_eq!(reply.status, PlanReplyStatus::Invalid);
        assert!(reply.reason.to_string().contains("cell_size_m"));
    }
}
