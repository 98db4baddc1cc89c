//! The plan file `breadcrumb.plan.v1` and its replay.
//!
//! A plan is the structure's slots, the markers' start slots and the actions in order:
//! `move_marker` (pick a marker up at `from`, put it down at `to`) and `place_block`. [`Replay`]
//! applies actions one by one and refuses any that breaks the plan's invariants:
//!
//! - each slot placed exactly once, only slots of the structure;
//! - a block at `k > 0` only on a placed block;
//! - no block into a slot where a marker rests;
//! - markers rest only on the foundation or on placed blocks, one per slot;
//! - a move starts where its marker is;
//! - every block placement and every marker pick-up and put-down within the coverage radius of
//!   another resting marker ([`covers`]: horizontal distance at most `r`, levels at most one cell
//!   apart).
//!
//! The last invariant is the planner's model of coverage (a radius). The plan checker asks the
//! calibrated noise model instead and reports uncovered steps as infeasible rather than refusing
//! the plan, so [`Replay::apply`] checks occupancy and reports coverage separately.

use std::collections::{HashMap, HashSet};
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::structure::Slot;

/// The schema tag of a plan file.
pub const SCHEMA: &str = "breadcrumb.plan.v1";

/// Slack on distance comparisons, metres: grid distances are exact multiples of the cell, but
/// their square roots are not.
const EPS_M: f64 = 1e-9;

/// Largest |i|, |j| and k of a slot in a plan file (a bound against garbage coordinates).
pub const MAX_COORD: i32 = 100_000;

/// Largest bounding box of a plan's slots, in cells (the checker keeps a dense grid of it).
pub const MAX_BOX_CELLS: u64 = 200_000_000;

/// A marker and where it starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct MarkerStart {
    /// Marker id, also its index in the plan's list.
    pub id: u32,
    /// Start slot.
    pub slot: Slot,
}

/// One action of a plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Action {
    /// Pick marker `marker` up at `from`, put it down at `to`.
    MoveMarker {
        /// Marker id.
        marker: u32,
        /// Where it rests before.
        from: Slot,
        /// Where it rests after.
        to: Slot,
    },
    /// Place a block into `slot`.
    PlaceBlock {
        /// The slot.
        slot: Slot,
    },
}

/// A plan, as written to and read from a `breadcrumb.plan.v1` file. Extra fields in a file are
/// kept in `extra` and written back.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    /// Always [`SCHEMA`].
    pub schema: String,
    /// Cell side, metres.
    pub cell_size: f64,
    /// Coverage radius the plan was made for, metres.
    pub coverage_radius: f64,
    /// The markers and their start slots.
    pub markers: Vec<MarkerStart>,
    /// The structure's slots.
    pub slots: Vec<Slot>,
    /// The actions, in order.
    pub actions: Vec<Action>,
    /// Fields this version does not know (the planner writes provenance here).
    #[serde(flatten)]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

/// Why a plan file or a plan was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// The file could not be read or written.
    #[error("{origin}: {detail}")]
    Io {
        /// The file.
        origin: String,
        /// The OS error.
        detail: String,
    },
    /// Not a plan of this schema, or a field of the wrong shape.
    #[error("{origin}: {detail}")]
    Parse {
        /// The file.
        origin: String,
        /// The problem, with the field's path.
        detail: String,
    },
    /// A field with an unusable value.
    #[error("{origin}: `{field}` {problem}")]
    Field {
        /// The file.
        origin: String,
        /// The field.
        field: &'static str,
        /// What is wrong.
        problem: String,
    },
    /// An action breaks an invariant.
    #[error("action {index} ({action}): {violation}")]
    Violation {
        /// Index of the action in `actions`.
        index: usize,
        /// The action, for the message.
        action: String,
        /// What it breaks.
        violation: Violation,
    },
    /// The plan ends with slots never placed.
    #[error(
        "the plan ends with {} of {total} slots unplaced, first {first:?}",
        missing
    )]
    Incomplete {
        /// Slots never placed.
        missing: usize,
        /// Slots in the structure.
        total: usize,
        /// The first (in the structure's order).
        first: Slot,
    },
}

/// An invariant an action breaks.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Violation {
    /// The slot is not one of the structure's.
    #[error("slot {0:?} is not in the structure")]
    NotInStructure(Slot),
    /// The slot already holds a block.
    #[error("slot {0:?} is already placed")]
    AlreadyPlaced(Slot),
    /// Nothing under the block.
    #[error("block {slot:?} has no placed block under it at {below:?}")]
    Unsupported {
        /// The block.
        slot: Slot,
        /// The slot under it.
        below: Slot,
    },
    /// A marker rests in the slot.
    #[error("marker {marker} rests in slot {slot:?}")]
    MarkerInSlot {
        /// The marker.
        marker: u32,
        /// The slot.
        slot: Slot,
    },
    /// The marker id is not in the plan.
    #[error("no marker {0}")]
    UnknownMarker(u32),
    /// The move does not start where the marker is.
    #[error("marker {marker} rests at {at:?}, not at {from:?}")]
    WrongStart {
        /// The marker.
        marker: u32,
        /// Where it is.
        at: Slot,
        /// Where the move says.
        from: Slot,
    },
    /// A marker put down where it cannot rest.
    #[error("marker {marker} cannot rest at {slot:?}: {why}")]
    CannotRest {
        /// The marker.
        marker: u32,
        /// The slot.
        slot: Slot,
        /// Why.
        why: &'static str,
    },
    /// Another marker already rests there.
    #[error("marker {other} already rests at {slot:?}")]
    SlotTaken {
        /// The marker there.
        other: u32,
        /// The slot.
        slot: Slot,
    },
    /// No other resting marker within the coverage radius.
    #[error("{what} at {slot:?} is not within {radius_m} m of another resting marker")]
    Uncovered {
        /// `block placement`, `pick-up` or `put-down`.
        what: &'static str,
        /// Where.
        slot: Slot,
        /// The radius.
        radius_m: f64,
    },
}

/// The point a marker at `slot` rests on: the centre of the cube's bottom face, metres.
#[must_use]
pub fn rest_point_m(slot: Slot, cell_size_m: f64) -> [f64; 3] {
    [
        (f64::from(slot[0]) + 0.5) * cell_size_m,
        (f64::from(slot[1]) + 0.5) * cell_size_m,
        f64::from(slot[2]) * cell_size_m,
    ]
}

/// The planner's coverage: a marker resting at `marker` covers work at `point` when their
/// horizontal distance is at most `radius_m` and their levels differ by at most one cell.
#[must_use]
pub fn covers(marker: Slot, point: Slot, cell_size_m: f64, radius_m: f64) -> bool {
    let di = f64::from(marker[0]) - f64::from(point[0]);
    let dj = f64::from(marker[1]) - f64::from(point[1]);
    let reach = radius_m + EPS_M;
    (f64::from(marker[2]) - f64::from(point[2])).abs() <= 1.0
        && (di * di + dj * dj) * cell_size_m * cell_size_m <= reach * reach
}

impl Plan {
    /// Reads and validates a plan file (schema first, then shape with the field's path, then
    /// values; the actions are not replayed here: see [`Plan::validate`]).
    ///
    /// # Errors
    /// [`PlanError`].
    pub fn from_file(path: &Path) -> Result<Self, PlanError> {
        let origin = path.display().to_string();
        let text =
            breadcrumb_node::files::read_limited(path, breadcrumb_node::files::MAX_DOCUMENT_BYTES)
                .map_err(|e| PlanError::Io {
                    origin: origin.clone(),
                    detail: format!("cannot read: {e}"),
                })?;
        Self::from_json_str(&text, &origin)
    }

    /// As [`Plan::from_file`], from text; `origin` names it in messages.
    ///
    /// # Errors
    /// [`PlanError`].
    pub fn from_json_str(text: &str, origin: &str) -> Result<Self, PlanError> {
        let parse = |detail: String| PlanError::Parse {
            origin: origin.to_owned(),
            detail,
        };
        let value: serde_json::Value =
            serde_json::from_str(text).map_err(|e| parse(format!("not JSON: {e}")))?;
        match value.get("schema").and_then(serde_json::Value::as_str) {
            Some(SCHEMA) => {}
            Some(other) => {
                return Err(parse(format!(
                    "schema is {other:?}, this program reads {SCHEMA:?}"
                )));
            }
            None => return Err(parse(format!("no \"schema\": {SCHEMA:?} field"))),
        }
        let plan: Self = serde_path_to_error::deserialize(value)
            .map_err(|e| parse(format!("at `{}`: {}", e.path(), e.inner())))?;
        plan.check_fields(origin)?;
        Ok(plan)
    }

    fn check_fields(&self, origin: &str) -> Result<(), PlanError> {
        let field = |field: &'static str, problem: String| PlanError::Field {
            origin: origin.to_owned(),
            field,
            problem,
        };
        if !(self.cell_size.is_finite() && self.cell_size > 0.0) {
            return Err(field(
                "cell_size",
                format!("is {}, must be positive", self.cell_size),
            ));
        }
        if !(self.coverage_radius.is_finite() && self.coverage_radius > 0.0) {
            return Err(field(
                "coverage_radius",
                format!("is {}, must be positive", self.coverage_radius),
            ));
        }
        for (index, m) in self.markers.iter().enumerate() {
            if m.id as usize != index {
                return Err(field(
                    "markers",
                    format!(
                        "entry {index} has id {}; ids must be 0, 1, 2, ... in order",
                        m.id
                    ),
                ));
            }
        }
        if self.slots.is_empty() {
            return Err(field("slots", "is empty".to_owned()));
        }
        let mut seen = HashSet::with_capacity(self.slots.len());
        let starts = self.markers.iter().map(|m| &m.slot);
        for (name, s) in self
            .slots
            .iter()
            .map(|s| ("slots", s))
            .chain(starts.map(|s| ("markers", s)))
        {
            if s[0].unsigned_abs() > MAX_COORD.unsigned_abs()
                || s[1].unsigned_abs() > MAX_COORD.unsigned_abs()
                || !(0..=MAX_COORD).contains(&s[2])
            {
                return Err(field(
                    name,
                    format!(
                        "has slot {s:?}: i and j must lie within ±{MAX_COORD}, k within 0..={MAX_COORD}"
                    ),
                ));
            }
        }
        for s in &self.slots {
            if !seen.insert(*s) {
                return Err(field("slots", format!("lists {s:?} twice")));
            }
        }
        let span = |a: usize| {
            let (lo, hi) = self.slots.iter().fold((i32::MAX, i32::MIN), |(lo, hi), s| {
                (lo.min(s[a]), hi.max(s[a]))
            });
            (i64::from(hi) - i64::from(lo) + 1) as u64
        };
        let volume = span(0) * span(1) * span(2);
        if volume > MAX_BOX_CELLS {
            return Err(field(
                "slots",
                format!("span a box of {volume} cells; at most {MAX_BOX_CELLS} are checked"),
            ));
        }
        Ok(())
    }

    /// The plan as pretty JSON.
    ///
    /// # Panics
    /// Never: a plan is plain data.
    #[must_use]
    pub fn to_json(&self) -> String {
        #[allow(clippy::expect_used)]
        serde_json::to_string_pretty(self).expect("a plan serializes")
    }

    /// Replays every action, refusing the first that breaks an invariant, coverage included,
    /// and checks that every slot ends placed. The planner runs this on every plan it emits.
    ///
    /// # Errors
    /// [`PlanError::Violation`] naming the action, or [`PlanError::Incomplete`].
    pub fn validate(&self) -> Result<(), PlanError> {
        let mut replay = Replay::new(self)?;
        for (index, action) in self.actions.iter().enumerate() {
            let fail = |violation| PlanError::Violation {
                index,
                action: describe(action),
                violation,
            };
            if let Some(v) = replay.uncovered(action) {
                return Err(fail(v));
            }
            replay.apply(action).map_err(fail)?;
        }
        replay.finish()
    }

    /// Number of `place_block` actions.
    #[must_use]
    pub fn block_placements(&self) -> usize {
        self.actions
            .iter()
            .filter(|a| matches!(a, Action::PlaceBlock { .. }))
            .count()
    }

    /// Number of `move_marker` actions.
    #[must_use]
    pub fn marker_moves(&self) -> usize {
        self.actions.len() - self.block_placements()
    }
}

/// One line naming an action, for messages.
#[must_use]
pub fn describe(action: &Action) -> String {
    match action {
        Action::MoveMarker { marker, from, to } => {
            format!("move marker {marker} from {from:?} to {to:?}")
        }
        Action::PlaceBlock { slot } => format!("place block {slot:?}"),
    }
}

/// The state of a plan being replayed: placed blocks, column heights, marker slots.
#[derive(Debug, Clone)]
pub struct Replay {
    cell_size_m: f64,
    radius_m: f64,
    slots: HashSet<Slot>,
    placed: HashSet<Slot>,
    /// Placed blocks per column: blocks in a column are contiguous from `k = 0` (each one is on
    /// the one below), so this is also the level a marker rests at on the column.
    heights: HashMap<[i32; 2], i32>,
    markers: Vec<Slot>,
    marker_at: HashMap<Slot, u32>,
}

impl Replay {
    /// The start of `plan`: nothing placed, markers at their start slots.
    ///
    /// # Errors
    /// [`PlanError::Violation`] (index 0) when a start slot is off the foundation or shared.
    pub fn new(plan: &Plan) -> Result<Self, PlanError> {
        let mut replay = Self {
            cell_size_m: plan.cell_size,
            radius_m: plan.coverage_radius,
            slots: plan.slots.iter().copied().collect(),
            placed: HashSet::with_capacity(plan.slots.len()),
            heights: HashMap::new(),
            markers: Vec::with_capacity(plan.markers.len()),
            marker_at: HashMap::new(),
        };
        for m in &plan.markers {
            let start = |violation| PlanError::Violation {
                index: 0,
                action: format!("start of marker {}", m.id),
                violation,
            };
            if m.slot[2] != 0 {
                return Err(start(Violation::CannotRest {
                    marker: m.id,
                    slot: m.slot,
                    why: "markers start on the foundation",
                }));
            }
            if let Some(&other) = replay.marker_at.get(&m.slot) {
                return Err(start(Violation::SlotTaken {
                    other,
                    slot: m.slot,
                }));
            }
            replay.marker_at.insert(m.slot, m.id);
            replay.markers.push(m.slot);
        }
        Ok(replay)
    }

    /// Where each marker rests, by id.
    #[must_use]
    pub fn markers(&self) -> &[Slot] {
        &self.markers
    }

    /// True when `slot` holds a placed block.
    #[must_use]
    pub fn is_placed(&self, slot: Slot) -> bool {
        self.placed.contains(&slot)
    }

    /// The placed blocks.
    pub fn placed(&self) -> impl Iterator<Item = &Slot> {
        self.placed.iter()
    }

    /// The slot a marker would rest in on column `(i, j)`: on its top block, or the foundation.
    #[must_use]
    pub fn top(&self, column: [i32; 2]) -> Slot {
        [
            column[0],
            column[1],
            self.heights.get(&column).copied().unwrap_or(0),
        ]
    }

    /// The marker resting at `slot`, if any.
    #[must_use]
    pub fn marker_at(&self, slot: Slot) -> Option<u32> {
        self.marker_at.get(&slot).copied()
    }

    /// True when some resting marker other than `except` covers `point` ([`covers`]).
    #[must_use]
    pub fn covered(&self, point: Slot, except: Option<u32>) -> bool {
        self.markers.iter().enumerate().any(|(id, &m)| {
            Some(id as u32) != except && covers(m, point, self.cell_size_m, self.radius_m)
        })
    }

    /// The coverage invariant of `action` in the current state: `None` when covered.
    #[must_use]
    pub fn uncovered(&self, action: &Action) -> Option<Violation> {
        let radius_m = self.radius_m;
        match *action {
            Action::PlaceBlock { slot } => {
                (!self.covered(slot, None)).then_some(Violation::Uncovered {
                    what: "block placement",
                    slot,
                    radius_m,
                })
            }
            Action::MoveMarker { marker, from, to } => {
                if !self.covered(from, Some(marker)) {
                    Some(Violation::Uncovered {
                        what: "pick-up",
                        slot: from,
                        radius_m,
                    })
                } else if !self.covered(to, Some(marker)) {
                    Some(Violation::Uncovered {
                        what: "put-down",
                        slot: to,
                        radius_m,
                    })
                } else {
                    None
                }
            }
        }
    }

    /// Why a marker could not rest at `slot` now (ignoring the marker `moving`), if it could not.
    #[must_use]
    pub fn rest_problem(&self, slot: Slot, moving: u32) -> Option<Violation> {
        let cannot = |why| {
            Some(Violation::CannotRest {
                marker: moving,
                slot,
                why,
            })
        };
        if self.placed.contains(&slot) {
            return cannot("a block is placed there");
        }
        if slot[2] < 0 {
            return cannot("it is below the foundation");
        }
        if slot[2] > 0 && !self.placed.contains(&[slot[0], slot[1], slot[2] - 1]) {
            return cannot("there is no placed block under it");
        }
        match self.marker_at.get(&slot) {
            Some(&other) if other != moving => Some(Violation::SlotTaken { other, slot }),
            _ => None,
        }
    }

    /// Applies `action`, checking every invariant except coverage (see [`Replay::uncovered`]).
    ///
    /// # Errors
    /// The [`Violation`]; the state is unchanged then.
    pub fn apply(&mut self, action: &Action) -> Result<(), Violation> {
        match *action {
            Action::PlaceBlock { slot } => {
                if !self.slots.contains(&slot) {
                    return Err(Violation::NotInStructure(slot));
                }
                if self.placed.contains(&slot) {
                    return Err(Violation::AlreadyPlaced(slot));
                }
                let below = [slot[0], slot[1], slot[2] - 1];
                if slot[2] > 0 && !self.placed.contains(&below) {
                    return Err(Violation::Unsupported { slot, below });
                }
                if let Some(&marker) = self.marker_at.get(&slot) {
                    return Err(Violation::MarkerInSlot { marker, slot });
                }
                self.placed.insert(slot);
                *self.heights.entry([slot[0], slot[1]]).or_insert(0) += 1;
                Ok(())
            }
            Action::MoveMarker { marker, from, to } => {
                let at = *self
                    .markers
                    .get(marker as usize)
                    .ok_or(Violation::UnknownMarker(marker))?;
                if at != from {
                    return Err(Violation::WrongStart { marker, at, from });
                }
                if let Some(v) = self.rest_problem(to, marker) {
                    return Err(v);
                }
                self.marker_at.remove(&from);
                self.marker_at.insert(to, marker);
                self.markers[marker as usize] = to;
                Ok(())
            }
        }
    }

    /// Checks that every slot is placed.
    ///
    /// # Errors
    /// [`PlanError::Incomplete`].
    pub fn finish(&self) -> Result<(), PlanError> {
        if self.placed.len() == self.slots.len() {
            return Ok(());
        }
        let mut missing: Vec<Slot> = self
            .slots
            .iter()
            .filter(|s| !self.placed.contains(*s))
            .copied()
            .collect();
        missing.sort_by_key(|s| (s[2], s[1], s[0]));
        Err(PlanError::Incomplete {
            missing: missing.len(),
            total: self.slots.len(),
            first: missing[0],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(slots: &str, markers: &str) -> String {
        format!(
            r#"{{"schema":"breadcrumb.plan.v1","cell_size":0.4,"coverage_radius":1.5,"markers":{markers},"slots":{slots},"actions":[]}}"#
        )
    }

    #[test]
    fn garbage_coordinates_are_refused_by_field() {
        let m = r#"[{"id":0,"slot":[0,0,0]}]"#;
        for (slots, markers, names) in [
            ("[[0,0,-1]]", m, "slots"),
            ("[[2147483647,0,0]]", m, "slots"),
            (
                "[[0,0,0]]",
                r#"[{"id":0,"slot":[-2147483648,0,0]}]"#,
                "markers",
            ),
            ("[[0,0,0],[100000,100000,0]]", m, "box of"),
            ("[[0,0,0]]", r#"[{"id":1,"slot":[0,1,0]}]"#, "ids must be"),
        ] {
            let e = Plan::from_json_str(&file(slots, markers), "p.json")
                .unwrap_err()
                .to_string();
            assert!(e.contains(names), "{slots} {markers}: {e}");
        }
        // An empty plan of one slot is well formed but incomplete.
        let p =
            Plan::from_json_str(&file("[[0,0,0]]", m), "p.json").unwrap_or_else(|e| panic!("{e}"));
        assert!(matches!(
            p.validate(),
            Err(PlanError::Incomplete { missing: 1, .. })
        ));
    }
}
