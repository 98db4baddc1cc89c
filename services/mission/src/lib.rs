//! Mission execution: the assembly plan carried out action by action on the live fused pose.
//!
//! For each action the mission flies to the site (the camera at the standoff above the slot
//! worked on), waits for a pose that is fresh (its frame younger than an age limit), certain
//! (`C*` at least the requirement) and at the site, then acts: places the block, or picks the
//! marker up / puts it down and tells bookkeeping. On a stale pose it holds position, below the
//! required certainty it holds where it is; either way it says why in its status and never acts
//! blind.
//!
//! Everything outside the mission's logic is a trait, so a real vehicle's driver, another
//! localization or bookkeeping replaces the simulated ones without touching this code:
//! [`Vehicle`] (position setpoints and the manipulator), [`Localization`] (the newest fused
//! pose) and [`Bookkeeping`] (marker pick-up / put-down requests).
//!
//! Progress is persisted ([`ProgressStore`]) after every completed step, with the plan itself, so
//! a restarted mission resumes at the next step. Every physical act and every bookkeeping
//! request carries an id derived from the plan and the step ([`step_id`]); the vehicle and
//! bookkeeping answer an id they have seen as done without acting again, so a step interrupted
//! between the act and the persist is completed, not repeated.

pub mod ports;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use breadcrumb_interfaces::{
    FusionStatus, ManipulatorCommand, ManipulatorOperation, ManipulatorStatus, MarkerOperation,
    MarkerPose, MarkerReply, MarkerReplyStatus, MarkerRequest, MissionState, PlanAction,
    PlanActionKind, PoseEstimate, Slot, monotonic_now_ns,
};
use serde::{Deserialize, Serialize};

/// Where the vehicle should be to work on a slot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Site {
    /// Position, world frame, metres.
    pub position_m: [f64; 3],
    /// Heading, radians.
    pub yaw_rad: f64,
}

/// The vehicle as the mission sees it.
pub trait Vehicle {
    /// Commands the position controller to `site` at most `speed_m_s` fast.
    ///
    /// # Errors
    /// [`MissionError::Vehicle`] if the command cannot be sent.
    fn go_to(&mut self, site: &Site, speed_m_s: f64) -> Result<(), MissionError>;

    /// Carries out a manipulator command and waits for its outcome. Commands are idempotent by
    /// `command_id` (a repeated id is answered `AlreadyDone`).
    ///
    /// # Errors
    /// [`MissionError::Vehicle`] if the manipulator does not answer.
    fn manipulate(
        &mut self,
        command: ManipulatorCommand,
    ) -> Result<ManipulatorStatus, MissionError>;
}

/// The fused pose.
pub trait Localization {
    /// The newest pose received, waiting at most `timeout` for one newer than the last returned;
    /// `None` if none came.
    ///
    /// # Errors
    /// [`MissionError::Localization`] on a transport failure.
    fn next_pose(&mut self, timeout: Duration) -> Result<Option<PoseEstimate>, MissionError>;
}

/// The marker map's keeper.
pub trait Bookkeeping {
    /// Sends `request` and waits for the reply (requests are idempotent by `request_id`).
    ///
    /// # Errors
    /// [`MissionError::Bookkeeping`] if bookkeeping does not answer.
    fn request(&mut self, request: MarkerRequest) -> Result<MarkerReply, MissionError>;
}

/// Why the mission stopped.
#[derive(Debug, thiserror::Error)]
pub enum MissionError {
    /// The vehicle failed.
    #[error("vehicle: {0}")]
    Vehicle(String),
    /// The manipulator refused an act (the world is not as the plan says).
    #[error("action {index} ({what}): the manipulator answered {status:?}")]
    Refused {
        /// The plan's action.
        index: u32,
        /// What was attempted.
        what: String,
        /// The answer.
        status: ManipulatorStatus,
    },
    /// Bookkeeping refused a change.
    #[error("action {index}: bookkeeping answered {status:?} to {what}")]
    BookRefused {
        /// The plan's action.
        index: u32,
        /// What was asked.
        what: String,
        /// The answer.
        status: breadcrumb_interfaces::Code<MarkerReplyStatus>,
    },
    /// Localization failed.
    #[error("localization: {0}")]
    Localization(String),
    /// Bookkeeping failed.
    #[error("bookkeeping: {0}")]
    Bookkeeping(String),
    /// The progress file.
    #[error("progress file {path}: {detail}")]
    Progress {
        /// The file.
        path: String,
        /// What is wrong.
        detail: String,
    },
    /// The marker store is not the one the build ran against, and markers have moved since:
    /// the new store does not know where they are.
    #[error(
        "the marker store was replaced (its epoch is {found:016x}, the progress was made against {recorded:016x}, 0: no store recorded) after {moved} marker move(s): the new store does not know where the moved markers are. Restore the store, or, once the markers are where the new store says, start the mission with --accept-store-reset"
    )]
    StoreReplaced {
        /// The epoch the progress records.
        recorded: u64,
        /// The epoch of the map now published.
        found: u64,
        /// Marker moves done (a half-done one counts).
        moved: u32,
    },
    /// Asked to stop (SIGINT / SIGTERM).
    #[error("stopped on request")]
    Stopped,
    /// Ended by the operator or the safe action; progress is saved, every marker's place is in
    /// the marker map (acts and their bookkeeping are never split by an abort).
    #[error("aborted: {0}")]
    Aborted(String),
}

/// The mission's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MissionConfig {
    /// Grid cell, metres.
    pub cell_size_m: f64,
    /// Camera height above the surface worked on, metres.
    pub standoff_m: f64,
    /// Certainty a step needs.
    pub required_certainty: f64,
    /// Oldest usable pose (its frame's age), milliseconds.
    pub max_pose_age_ms: u64,
    /// How close (horizontally) the fused pose must be to the site to act, metres.
    pub arrive_tolerance_m: f64,
    /// Flying speed, m/s.
    pub speed_m_s: f64,
    /// A hold (no certain pose, no vehicle link) longer than this ends in [`Self::safe_action`],
    /// seconds.
    pub safe_after_s: f64,
    /// What a hold longer than [`Self::safe_after_s`] ends in.
    pub safe_action: SafeAction,
}

/// What a long hold ends in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SafeAction {
    /// Go on holding (and say so): the operator decides.
    #[default]
    Hold,
    /// End the mission where it stands ([`MissionState::Aborted`]).
    Abort,
}

impl SafeAction {
    /// Parses `hold` or `abort`.
    ///
    /// # Errors
    /// Anything else, named.
    pub fn parse(s: &str) -> Result<Self, String> {
        match s {
            "hold" => Ok(Self::Hold),
            "abort" => Ok(Self::Abort),
            _ => Err(format!("{s:?}: expected hold or abort")),
        }
    }
}

impl Default for MissionConfig {
    fn default() -> Self {
        Self {
            cell_size_m: 0.4,
            standoff_m: 1.0,
            required_certainty: 0.92,
            max_pose_age_ms: 500,
            arrive_tolerance_m: 0.05,
            speed_m_s: 0.5,
            safe_after_s: 60.0,
            safe_action: SafeAction::Hold,
        }
    }
}

/// What the mission's guard says before each of its steps: the operator's commands and the
/// vehicle's link, which the mission does not see through its own ports.
#[derive(Debug, Clone, PartialEq)]
pub enum Guard {
    /// Fly on.
    Go,
    /// Hold position (at the last good pose) in `state`, saying `reason`.
    Hold {
        /// [`MissionState::Paused`] or [`MissionState::HoldingVehicle`].
        state: MissionState,
        /// Why.
        reason: String,
    },
    /// End the mission where it stands.
    Abort(String),
}

/// How far ahead of now a pose's source stamp may be: further, and it would pass for fresh
/// for as long as the clock takes to reach it.
pub const MAX_POSE_LEAD_NS: u64 = 1_000_000_000;

/// Why the mission cannot fly on `pose`, taken at `now_ns`, if it cannot: a certainty that is no
/// probability, a position (or covariance) claimed valid that is not a number, or a source stamp
/// more than [`MAX_POSE_LEAD_NS`] in the future. Fusion sends none of these; a pose it sends
/// without a position (status other than `Ok`) carries whatever its fields hold and is held on
/// anyway.
#[must_use]
pub fn pose_fault(pose: &PoseEstimate, now_ns: u64) -> Option<String> {
    if !(0.0..=1.0).contains(&pose.certainty) {
        return Some(format!("certainty {} is no probability", pose.certainty));
    }
    if pose.source_stamp_ns > now_ns.saturating_add(MAX_POSE_LEAD_NS) {
        return Some(format!(
            "source stamp {} ns is {} ms ahead of now",
            pose.source_stamp_ns,
            (pose.source_stamp_ns - now_ns) / 1_000_000
        ));
    }
    let finite = pose.position_world_m.iter().all(|x| x.is_finite())
        && pose
            .covariance_world_m2
            .iter()
            .flatten()
            .all(|x| x.is_finite());
    if pose.status == FusionStatus::Ok && !finite {
        return Some("a valid pose whose position or covariance is not finite".to_owned());
    }
    None
}

/// The site for working on `slot`: the camera `standoff_m` above the centre of its bottom face.
#[must_use]
pub fn site_above(slot: Slot, cell_size_m: f64, standoff_m: f64) -> Site {
    Site {
        position_m: [
            (f64::from(slot[0]) + 0.5) * cell_size_m,
            (f64::from(slot[1]) + 0.5) * cell_size_m,
            f64::from(slot[2]) * cell_size_m + standoff_m,
        ],
        yaw_rad: 0.0,
    }
}

/// The id of one step of one action of one plan: the same for a retry, distinct otherwise.
/// `phase`: 0 pick-up, 1 put-down, 2 block placement (bookkeeping requests add 4).
#[must_use]
pub fn step_id(plan_id: u64, index: u32, phase: u8) -> u64 {
    plan_id.wrapping_mul(0x9E37_79B9_7F4A_7C15).rotate_left(17)
        ^ (u64::from(index) << 4 | u64::from(phase))
}

/// The id of attempt `attempt` of a step (0: the step's own id, as before retries existed):
/// the attempt in the bits above the index's.
#[must_use]
pub fn attempt_id(step: u64, attempt: u32) -> u64 {
    step ^ (u64::from(attempt) << 40)
}

/// How long a refused act waits before it is asked again.
pub const REFUSAL_RETRY: Duration = Duration::from_secs(1);

/// Where the mission stands; persisted after every completed step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Progress {
    /// Schema of the file.
    pub schema: String,
    /// The plan's id.
    pub plan_id: u64,
    /// Grid cell of the plan, metres.
    pub cell_size_m: f64,
    /// The plan.
    pub actions: Vec<StoredAction>,
    /// The next action to carry out.
    pub next_action: u32,
    /// For a marker move: the pick-up is done, the put-down is next.
    pub picked_up: bool,
    /// Refused attempts of the current step so far (each attempt's ids differ).
    #[serde(default)]
    pub attempt: u32,
    /// Blocks placed so far.
    pub blocks_placed: u32,
    /// Marker moves completed so far.
    pub markers_moved: u32,
    /// Time spent holding for certainty or a fresh pose, seconds.
    pub held_for_certainty_s: f64,
    /// Smallest certainty a step was carried out at.
    pub min_certainty: Option<f64>,
    /// The epoch of the marker store the build runs against ([`MarkerMap::epoch`]), recorded
    /// from the first map the mission sees (absent in a file of an older build).
    ///
    /// [`MarkerMap::epoch`]: breadcrumb_interfaces::MarkerMap::epoch
    #[serde(default)]
    pub store_epoch: Option<u64>,
}

impl Progress {
    /// The invariants a resumed flight relies on, re-checked on load (the file may have been
    /// edited, or written by something else): the cell size, every slot within
    /// [`MAX_STORED_SLOT`], the next action within the plan, a half-done pick-up only before a
    /// move, the counters within what the done actions allow.
    ///
    /// # Errors
    /// The first broken one, naming the field.
    pub fn check(&self) -> Result<(), String> {
        if !(self.cell_size_m.is_finite() && self.cell_size_m > 0.0) {
            return Err(format!(
                "cell_size_m {} is not a positive length",
                self.cell_size_m
            ));
        }
        for (i, a) in self.actions.iter().enumerate() {
            let slots: &[Slot] = match a.kind {
                StoredKind::MoveMarker => &[a.from, a.to],
                StoredKind::PlaceBlock => &[a.to],
            };
            if let Some(s) = slots
                .iter()
                .find(|s| s.iter().any(|c| c.abs() > MAX_STORED_SLOT))
            {
                return Err(format!(
                    "actions[{i}]: slot {s:?} is beyond ±{MAX_STORED_SLOT}"
                ));
            }
            if a.kind == StoredKind::MoveMarker && a.from == a.to {
                return Err(format!("actions[{i}]: a move from {:?} to itself", a.from));
            }
        }
        let next = self.next_action as usize;
        if next > self.actions.len() {
            return Err(format!(
                "next_action {next} is past the plan's {} actions",
                self.actions.len()
            ));
        }
        if self.picked_up
            && self
                .actions
                .get(next)
                .is_none_or(|a| a.kind != StoredKind::MoveMarker)
        {
            return Err(format!(
                "picked_up is true but action {next} is no marker move"
            ));
        }
        let done = &self.actions[..next];
        let placed = done
            .iter()
            .filter(|a| a.kind == StoredKind::PlaceBlock)
            .count();
        let moved = done.len() - placed;
        if self.blocks_placed as usize != placed || self.markers_moved as usize != moved {
            return Err(format!(
                "blocks_placed {} and markers_moved {} disagree with the {next} actions done ({placed} placements, {moved} moves)",
                self.blocks_placed, self.markers_moved
            ));
        }
        if !(self.held_for_certainty_s.is_finite() && self.held_for_certainty_s >= 0.0) {
            return Err(format!(
                "held_for_certainty_s {} is not a duration",
                self.held_for_certainty_s
            ));
        }
        if let Some(c) = self.min_certainty
            && !(0.0..=1.0).contains(&c)
        {
            return Err(format!("min_certainty {c} is not a certainty"));
        }
        Ok(())
    }
}

/// The schema of the progress file.
pub const PROGRESS_SCHEMA: &str = "breadcrumb.mission_progress.v1";

/// What a stored action does (`move_marker`, `place_block`; any other word is refused on load).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StoredKind {
    /// Pick the marker up at `from`, put it down at `to`.
    MoveMarker,
    /// Place a block into `to`.
    PlaceBlock,
}

/// Largest grid coordinate a stored slot may have (a crafted file's slot would send the vehicle
/// there).
pub const MAX_STORED_SLOT: i32 = 10_000;

/// One plan action, as stored.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StoredAction {
    /// `move_marker` or `place_block`.
    pub kind: StoredKind,
    /// The marker moved.
    pub marker: u32,
    /// From (a move).
    pub from: Slot,
    /// To (a move), or the block's slot.
    pub to: Slot,
}

impl StoredAction {
    /// From a plan action.
    #[must_use]
    pub fn from_plan(a: &PlanAction) -> Self {
        Self {
            // A plan's actions passed the boundary's check: the kind is one of the two.
            kind: if a.kind == PlanActionKind::PlaceBlock {
                StoredKind::PlaceBlock
            } else {
                StoredKind::MoveMarker
            },
            marker: a.marker_id,
            from: a.from,
            to: a.to,
        }
    }
}

impl Progress {
    /// One line for the log: the plan, where it stands, and whether a marker is held.
    #[must_use]
    pub fn summary(&self) -> String {
        let picked = if self.picked_up {
            " (marker picked up)"
        } else {
            ""
        };
        format!(
            "plan {} at action {} of {}{picked}",
            self.plan_id,
            self.next_action,
            self.actions.len()
        )
    }

    /// The start of a plan.
    #[must_use]
    pub fn start(plan_id: u64, cell_size_m: f64, actions: &[PlanAction]) -> Self {
        Self {
            schema: PROGRESS_SCHEMA.to_owned(),
            plan_id,
            cell_size_m,
            actions: actions.iter().map(StoredAction::from_plan).collect(),
            next_action: 0,
            picked_up: false,
            attempt: 0,
            blocks_placed: 0,
            markers_moved: 0,
            held_for_certainty_s: 0.0,
            min_certainty: None,
            store_epoch: None,
        }
    }

    /// Holds the build to the marker store of `epoch` (the map bookkeeping publishes): the
    /// first store seen is recorded; the same store again is fine; another store is taken only
    /// while no marker has moved (the markers are still where any store made from the initial
    /// layout says), or when the operator accepts the reset. Whether the progress changed (and
    /// is to be saved).
    ///
    /// # Errors
    /// [`MissionError::StoreReplaced`].
    pub fn follow_store(&mut self, epoch: u64, accept_reset: bool) -> Result<bool, MissionError> {
        let moved = self.markers_moved + u32::from(self.picked_up);
        match self.store_epoch {
            Some(recorded) if recorded == epoch => Ok(false),
            // A progress file of an older build records no store: once markers have moved, the
            // store cannot be known to be the one the build ran against either.
            recorded if moved > 0 && !accept_reset => Err(MissionError::StoreReplaced {
                recorded: recorded.unwrap_or(0),
                found: epoch,
                moved,
            }),
            _ => {
                self.store_epoch = Some(epoch);
                Ok(true)
            }
        }
    }

    /// True when every action is done.
    #[must_use]
    pub fn done(&self) -> bool {
        self.next_action as usize >= self.actions.len()
    }
}

/// The progress file: written atomically (temp file, fsync, rename, directory fsync).
#[derive(Debug, Clone)]
pub struct ProgressStore {
    path: PathBuf,
}

/// The largest progress file read: a plan of 100 000 actions is about 20 MB.
pub const MAX_PROGRESS_BYTES: u64 = breadcrumb_node::files::MAX_DOCUMENT_BYTES;

impl ProgressStore {
    /// A store at `path`.
    #[must_use]
    pub fn new(path: impl Into<PathBuf>) -> Self {
        Self { path: path.into() }
    }

    fn err(&self, detail: impl std::fmt::Display) -> MissionError {
        MissionError::Progress {
            path: self.path.display().to_string(),
            detail: detail.to_string(),
        }
    }

    /// The saved progress, `None` if there is none yet.
    ///
    /// # Errors
    /// [`MissionError::Progress`] for an unreadable or malformed file (naming the field).
    pub fn load(&self) -> Result<Option<Progress>, MissionError> {
        let text = match breadcrumb_node::files::read_limited(&self.path, MAX_PROGRESS_BYTES) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(self.err(e)),
        };
        let de = &mut serde_json::Deserializer::from_str(&text);
        let p: Progress = serde_path_to_error::deserialize(de)
            .map_err(|e| self.err(format!("at {}: {}", e.path(), e.inner())))?;
        if p.schema != PROGRESS_SCHEMA {
            return Err(self.err(format!("schema {:?}, expected {PROGRESS_SCHEMA}", p.schema)));
        }
        p.check().map_err(|why| self.err(why))?;
        Ok(Some(p))
    }

    /// Saves `progress`.
    ///
    /// # Errors
    /// [`MissionError::Progress`] if it cannot be written durably.
    pub fn save(&self, progress: &Progress) -> Result<(), MissionError> {
        let text = serde_json::to_string_pretty(progress).map_err(|e| self.err(e))?;
        breadcrumb_node::files::write_atomic(
            &self.path,
            text.as_bytes(),
            breadcrumb_node::files::Access::Private,
        )
        .map_err(|e| self.err(e))
    }
}

/// What the mission reports as it goes (published as `MissionStatus`).
#[derive(Debug, Clone, PartialEq)]
pub struct Report {
    /// State.
    pub state: MissionState,
    /// The action being carried out.
    pub next_action: u32,
    /// Actions in the plan.
    pub actions_total: u32,
    /// Blocks placed.
    pub blocks_placed: u32,
    /// Marker moves done.
    pub markers_moved: u32,
    /// Certainty of the newest pose.
    pub certainty: f64,
    /// Why it holds (or what it does).
    pub reason: String,
}

impl Report {
    /// Idle, with no plan: `reason` says what it waits for.
    #[must_use]
    pub fn idle(reason: String) -> Self {
        Self {
            state: MissionState::Idle,
            next_action: 0,
            actions_total: 0,
            blocks_placed: 0,
            markers_moved: 0,
            certainty: 0.0,
            reason,
        }
    }
}

/// The mission.
pub struct Mission<'a, V: Vehicle, L: Localization, B: Bookkeeping> {
    /// The vehicle.
    pub vehicle: V,
    /// The pose source.
    pub localization: L,
    /// Bookkeeping.
    pub bookkeeping: B,
    /// Settings.
    pub config: MissionConfig,
    /// Where progress is saved.
    pub store: ProgressStore,
    /// Called with every status (rate limited by the caller if it wishes).
    pub report: &'a mut dyn FnMut(&Report),
    /// Polled often: true asks the mission to stop.
    pub stop: &'a dyn Fn() -> bool,
    /// Polled before every step of a flight ([`Guard`]).
    pub guard: &'a mut dyn FnMut() -> Result<Guard, MissionError>,
}

impl<V: Vehicle, L: Localization, B: Bookkeeping> Mission<'_, V, L, B> {
    /// Carries out `progress`'s plan from where it stands to the end.
    ///
    /// # Errors
    /// [`MissionError`]: a refused act, a dead peer that does not come back, or a stop request.
    /// Progress up to the failure is saved.
    pub fn run(&mut self, progress: &mut Progress) -> Result<(), MissionError> {
        let mut last_pose: Option<PoseEstimate> = None;
        while !progress.done() {
            let index = progress.next_action;
            let a = progress.actions[index as usize].clone();
            let plan_id = progress.plan_id;
            let mut refused_since = None;
            if a.kind == StoredKind::PlaceBlock {
                let c = loop {
                    let c = self.wait_at(a.to, progress, &mut last_pose, "place the block")?;
                    let id = attempt_id(step_id(plan_id, index, 2), progress.attempt);
                    match self.act(index, ManipulatorOperation::PlaceBlock, 0, a.to, id) {
                        Ok(()) => break c,
                        Err(e) => self.after_refusal(progress, &mut refused_since, e)?,
                    }
                };
                progress.blocks_placed += 1;
                note_certainty(progress, c);
                progress.next_action += 1;
                progress.attempt = 0;
                self.store.save(progress)?;
            } else {
                if !progress.picked_up {
                    // The map first: the marker stops being a landmark before it moves, so no
                    // frame fuses a carried marker at the place it left (a wrong pose, not a
                    // missing one).
                    let mut booked = false;
                    let c = loop {
                        let c =
                            self.wait_at(a.from, progress, &mut last_pose, "pick up the marker")?;
                        let id =
                            |phase| attempt_id(step_id(plan_id, index, phase), progress.attempt);
                        let (book, act, undo) = (id(4), id(0), id(6));
                        if !booked {
                            self.book_pick_up(index, a.marker, a.from, book)?;
                            booked = true;
                        }
                        match self.act(
                            index,
                            ManipulatorOperation::PickUpMarker,
                            a.marker,
                            a.from,
                            act,
                        ) {
                            Ok(()) => break c,
                            // The manipulator said it did not pick the marker up: it is still
                            // there, and the map says so again before anything else. The next
                            // attempt is saved first, so a restart never repeats this attempt's
                            // ids. (No answer says nothing of where the marker is: the map
                            // keeps it out, and the act alone is asked again.)
                            Err(
                                e @ MissionError::Refused {
                                    status: ManipulatorStatus::Refused,
                                    ..
                                },
                            ) => {
                                self.next_attempt(progress)?;
                                self.book(index, MarkerOperation::PutDown, a.marker, a.from, undo)?;
                                booked = false;
                                self.hold_after_refusal(progress, &mut refused_since, &e)?;
                            }
                            Err(e) => self.after_refusal(progress, &mut refused_since, e)?,
                        }
                    };
                    note_certainty(progress, c);
                    progress.picked_up = true;
                    progress.attempt = 0;
                    self.store.save(progress)?;
                }
                let c = loop {
                    let c = self.wait_at(a.to, progress, &mut last_pose, "put the marker down")?;
                    let id = attempt_id(step_id(plan_id, index, 1), progress.attempt);
                    match self.act(
                        index,
                        ManipulatorOperation::PutDownMarker,
                        a.marker,
                        a.to,
                        id,
                    ) {
                        Ok(()) => break c,
                        Err(e) => self.after_refusal(progress, &mut refused_since, e)?,
                    }
                };
                let id = attempt_id(step_id(plan_id, index, 5), progress.attempt);
                self.book(index, MarkerOperation::PutDown, a.marker, a.to, id)?;
                note_certainty(progress, c);
                progress.picked_up = false;
                progress.markers_moved += 1;
                progress.next_action += 1;
                progress.attempt = 0;
                self.store.save(progress)?;
            }
        }
        self.say(
            progress,
            MissionState::Done,
            0.0,
            "every action done".to_owned(),
        );
        Ok(())
    }

    fn say(&mut self, p: &Progress, state: MissionState, certainty: f64, reason: String) {
        (self.report)(&Report {
            state,
            next_action: p.next_action,
            actions_total: p.actions.len() as u32,
            blocks_placed: p.blocks_placed,
            markers_moved: p.markers_moved,
            certainty,
            reason,
        });
    }

    /// Flies to the site of `slot` and waits there for a fresh, certain pose; returns its
    /// certainty.
    fn wait_at(
        &mut self,
        slot: Slot,
        progress: &mut Progress,
        last: &mut Option<PoseEstimate>,
        what: &str,
    ) -> Result<f64, MissionError> {
        let site = site_above(slot, self.config.cell_size_m, self.config.standoff_m);
        let limit_ns = self.config.max_pose_age_ms.saturating_mul(1_000_000);
        let mut holding_since: Option<Instant> = None;
        let mut target = site;
        // The guard first: a pause or an abort that came during the last act sends the vehicle
        // nowhere new.
        let mut started = false;
        // The guard's hold: its state, since when, and whether its point is latched (the last
        // good pose when it began, not every pose since: a hold that followed the estimate
        // would drift with it).
        let mut guarded: Option<(MissionState, Instant, bool)> = None;
        loop {
            if (self.stop)() {
                return Err(MissionError::Stopped);
            }
            if let Some(p) = self.localization.next_pose(Duration::from_millis(100))? {
                *last = Some(p);
            }
            match (self.guard)()? {
                Guard::Go => {
                    guarded = None;
                    if !started {
                        started = true;
                        target = site;
                        self.vehicle.go_to(&target, self.config.speed_m_s)?;
                    }
                }
                Guard::Abort(reason) => {
                    // Stop where the last good pose put the vehicle.
                    self.hold_at_last_good(last.as_ref(), site.yaw_rad, &mut target)?;
                    let c = last.as_ref().map_or(0.0, |p| p.certainty);
                    self.say(progress, MissionState::Aborted, c, reason.clone());
                    return Err(MissionError::Aborted(reason));
                }
                Guard::Hold { state, reason } => {
                    // A hold for the guard is not one for certainty.
                    if let Some(t) = holding_since.take() {
                        progress.held_for_certainty_s += t.elapsed().as_secs_f64();
                    }
                    let (_, since, latched) = match &mut guarded {
                        Some(g) if g.0 == state => g,
                        g => g.insert((state, Instant::now(), false)),
                    };
                    if !*latched {
                        *latched =
                            self.hold_at_last_good(last.as_ref(), site.yaw_rad, &mut target)?;
                        // Flying on after a hold, the site is sent again.
                        started = false;
                    }
                    let since = *since;
                    if state == MissionState::HoldingVehicle
                        && let Some(r) = self.safe_action(progress, since, &reason)?
                    {
                        self.say(progress, state, 0.0, r);
                        continue;
                    }
                    let c = last.as_ref().map_or(0.0, |p| p.certainty);
                    self.say(progress, state, c, reason);
                    continue;
                }
            }
            let now = monotonic_now_ns();
            let (state, certainty, reason) = match last.as_ref() {
                None => (
                    MissionState::HoldingStalePose,
                    0.0,
                    "no pose yet".to_owned(),
                ),
                Some(p) if now.saturating_sub(p.source_stamp_ns) > limit_ns => (
                    MissionState::HoldingStalePose,
                    p.certainty,
                    format!(
                        "pose is {} ms old (limit {} ms): camera or fusion not delivering",
                        now.saturating_sub(p.source_stamp_ns) / 1_000_000,
                        self.config.max_pose_age_ms
                    ),
                ),
                Some(p) if p.status != FusionStatus::Ok => (
                    MissionState::HoldingLowCertainty,
                    0.0,
                    format!("no position from the last frame ({:?})", p.status),
                ),
                Some(p) if p.certainty < self.config.required_certainty => (
                    MissionState::HoldingLowCertainty,
                    p.certainty,
                    format!(
                        "C* {:.4} below the required {} ({} markers in view)",
                        p.certainty,
                        self.config.required_certainty,
                        p.marker_ids.len()
                    ),
                ),
                Some(p) => {
                    let d = (p.position_world_m[0] - site.position_m[0])
                        .hypot(p.position_world_m[1] - site.position_m[1]);
                    let dz = (p.position_world_m[2] - site.position_m[2]).abs();
                    if d <= self.config.arrive_tolerance_m
                        && dz <= 2.0 * self.config.arrive_tolerance_m
                    {
                        if let Some(t) = holding_since.take() {
                            progress.held_for_certainty_s += t.elapsed().as_secs_f64();
                        }
                        self.say(
                            progress,
                            MissionState::Acting,
                            p.certainty,
                            format!("{what} at {slot:?}"),
                        );
                        return Ok(p.certainty);
                    }
                    (
                        MissionState::Flying,
                        p.certainty,
                        format!("to {slot:?} ({d:.3} m away) to {what}"),
                    )
                }
            };
            match state {
                MissionState::HoldingStalePose | MissionState::HoldingLowCertainty => {
                    let since = *holding_since.get_or_insert_with(Instant::now);
                    if let Some(r) = self.safe_action(progress, since, &reason)? {
                        self.say(progress, state, certainty, r);
                        continue;
                    }
                    // Hold where the last good pose put the vehicle, rather than fly on blind.
                    let held = state == MissionState::HoldingStalePose
                        && self.hold_at_last_good(last.as_ref(), site.yaw_rad, &mut target)?;
                    if !held && target != site {
                        target = site;
                        self.vehicle.go_to(&target, self.config.speed_m_s)?;
                    }
                }
                _ => {
                    if let Some(t) = holding_since.take() {
                        progress.held_for_certainty_s += t.elapsed().as_secs_f64();
                    }
                    if target != site {
                        target = site;
                        self.vehicle.go_to(&target, self.config.speed_m_s)?;
                    }
                }
            }
            self.say(progress, state, certainty, reason);
        }
    }

    /// Sends the vehicle to where the last good pose of `last` put it (heading `yaw_rad`), if
    /// there is one and it is not the `target` already; whether there was one.
    fn hold_at_last_good(
        &mut self,
        last: Option<&PoseEstimate>,
        yaw_rad: f64,
        target: &mut Site,
    ) -> Result<bool, MissionError> {
        let Some(p) = last.filter(|p| p.status == FusionStatus::Ok) else {
            return Ok(false);
        };
        let hold = Site {
            position_m: p.position_world_m,
            yaw_rad,
        };
        if hold != *target {
            *target = hold;
            self.vehicle.go_to(target, self.config.speed_m_s)?;
        }
        Ok(true)
    }

    /// A hold since `since` for `reason`: nothing (`None`) until it has lasted
    /// `--safe-after-s`, then the configured safe action. Holding on: the reason to say;
    /// aborting: the error.
    fn safe_action(
        &mut self,
        progress: &Progress,
        since: Instant,
        reason: &str,
    ) -> Result<Option<String>, MissionError> {
        if since.elapsed() <= Duration::from_secs_f64(self.config.safe_after_s.max(0.0)) {
            return Ok(None);
        }
        let held = since.elapsed().as_secs_f64();
        match self.config.safe_action {
            SafeAction::Hold => Ok(Some(format!(
                "{reason}; held {held:.0} s (over {} s: the safe action holds on)",
                self.config.safe_after_s
            ))),
            SafeAction::Abort => {
                let why = format!(
                    "{reason} for {held:.0} s (over {} s): the safe action aborts",
                    self.config.safe_after_s
                );
                self.say(progress, MissionState::Aborted, 0.0, why.clone());
                Err(MissionError::Aborted(why))
            }
        }
    }

    /// After a refused act (`e`): a manipulator that said `Refused` (the autopilot denied the
    /// gripper, or the pilot has the vehicle) or did not answer is asked again in a second,
    /// the attempt counted and saved first (each attempt has its own ids, so no answer of an
    /// earlier one is taken for it), the mission holding and saying why; past `--safe-after-s`
    /// the safe action. Any other answer is the mission's error.
    fn after_refusal(
        &mut self,
        progress: &mut Progress,
        since: &mut Option<Instant>,
        e: MissionError,
    ) -> Result<(), MissionError> {
        if !matches!(
            e,
            MissionError::Refused {
                status: ManipulatorStatus::Refused | ManipulatorStatus::NoAnswer,
                ..
            }
        ) {
            return Err(e);
        }
        self.next_attempt(progress)?;
        self.hold_after_refusal(progress, since, &e)
    }

    /// Counts and saves the next attempt of the current step.
    fn next_attempt(&mut self, progress: &mut Progress) -> Result<(), MissionError> {
        progress.attempt = progress.attempt.saturating_add(1);
        self.store.save(progress)
    }

    /// Holds a second after refusal `e`, saying why; the safe action once the refusals have
    /// lasted `--safe-after-s`.
    fn hold_after_refusal(
        &mut self,
        progress: &Progress,
        since: &mut Option<Instant>,
        e: &MissionError,
    ) -> Result<(), MissionError> {
        let since = *since.get_or_insert_with(Instant::now);
        let mut reason = format!("{e}; asking again (attempt {})", progress.attempt + 1);
        if let Some(r) = self.safe_action(progress, since, &reason)? {
            reason = r;
        }
        self.say(progress, MissionState::HoldingVehicle, 0.0, reason);
        let until = Instant::now() + REFUSAL_RETRY;
        while Instant::now() < until {
            if (self.stop)() {
                return Err(MissionError::Stopped);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        Ok(())
    }

    /// Books the pick-up of `marker` at `slot`; a marker the map already has in the gripper
    /// counts as booked (an earlier attempt's pick-up, before a restart).
    fn book_pick_up(
        &mut self,
        index: u32,
        marker: u32,
        slot: Slot,
        request_id: u64,
    ) -> Result<(), MissionError> {
        match self.book(index, MarkerOperation::PickUp, marker, slot, request_id) {
            Err(MissionError::BookRefused { status, .. })
                if status == MarkerReplyStatus::AlreadyInGripper =>
            {
                Ok(())
            }
            other => other,
        }
    }

    fn act(
        &mut self,
        index: u32,
        operation: ManipulatorOperation,
        marker: u32,
        slot: Slot,
        command_id: u64,
    ) -> Result<(), MissionError> {
        let command = ManipulatorCommand {
            command_id,
            operation: operation.into(),
            marker_id: marker,
            slot,
        };
        match self.vehicle.manipulate(command)? {
            ManipulatorStatus::Done | ManipulatorStatus::AlreadyDone => Ok(()),
            status => Err(MissionError::Refused {
                index,
                what: format!("{operation:?} marker {marker} at {slot:?}"),
                status,
            }),
        }
    }

    fn book(
        &mut self,
        index: u32,
        operation: MarkerOperation,
        marker: u32,
        slot: Slot,
        request_id: u64,
    ) -> Result<(), MissionError> {
        let c = self.config.cell_size_m;
        let pose = MarkerPose {
            x_m: (f64::from(slot[0]) + 0.5) * c,
            y_m: (f64::from(slot[1]) + 0.5) * c,
            z_m: f64::from(slot[2]) * c,
            yaw_rad: 0.0,
        };
        let reply = self.bookkeeping.request(MarkerRequest {
            request_id,
            operation: operation.into(),
            marker_id: marker,
            pose,
        })?;
        if reply.status == MarkerReplyStatus::Accepted {
            Ok(())
        } else {
            Err(MissionError::BookRefused {
                index,
                what: format!("{operation:?} marker {marker} at {slot:?}"),
                status: reply.status,
            })
        }
    }
}

fn note_certainty(p: &mut Progress, c: f64) {
    p.min_certainty = Some(p.min_certainty.map_or(c, |m| m.min(c)));
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::RefCell;
    use std::collections::HashSet;
    use std::rc::Rc;

    #[test]
    fn a_pose_no_fusion_sends_is_named_and_a_real_one_passes() {
        let now = 5_000_000_000;
        let mut good = PoseEstimate {
            source_stamp_ns: now - 30_000_000,
            position_world_m: [1.0, 2.0, 1.0],
            certainty: 0.97,
            ..PoseEstimate::default()
        };
        good.status = FusionStatus::Ok.into();
        assert_eq!(pose_fault(&good, now), None);
        let broken = |edit: &dyn Fn(&mut PoseEstimate)| {
            let mut p = good.clone();
            edit(&mut p);
            pose_fault(&p, now)
        };
        for (edit, says) in [
            (
                &(|p: &mut PoseEstimate| p.certainty = f64::NAN) as &dyn Fn(&mut PoseEstimate),
                "certainty NaN",
            ),
            (&|p: &mut PoseEstimate| p.certainty = 1.5, "certainty 1.5"),
            (
                &|p: &mut PoseEstimate| p.position_world_m[2] = f64::NAN,
                "not finite",
            ),
            (
                &|p: &mut PoseEstimate| p.covariance_world_m2[1][1] = f64::INFINITY,
                "not finite",
            ),
            (
                &|p: &mut PoseEstimate| p.source_stamp_ns = now + 2_000_000_000,
                "2000 ms ahead",
            ),
        ] {
            let why = broken(edit).expect("refused");
            assert!(why.contains(says), "{why}");
        }
        // Without a position, the position is not read: held on, not refused.
        assert_eq!(
            broken(&|p: &mut PoseEstimate| {
                p.status = FusionStatus::NoUsableMarkers.into();
                p.position_world_m = [f64::NAN; 3];
            }),
            None
        );
    }

    #[derive(Default)]
    struct World {
        at: [f64; 3],
        done: HashSet<u64>,
        acts: Vec<(ManipulatorOperation, Slot)>,
        book: Vec<(u64, MarkerOperation)>,
        stale_polls: usize,
        /// Acts and bookings in the order they came.
        order: Vec<String>,
        /// The first manipulator commands are answered these (an autopilot that denies the
        /// gripper, or does not answer).
        refuse: Vec<ManipulatorStatus>,
    }

    struct FakeVehicle(Rc<RefCell<World>>);
    struct FakeLocalization(Rc<RefCell<World>>);
    struct FakeBook(Rc<RefCell<World>>);

    impl Vehicle for FakeVehicle {
        fn go_to(&mut self, site: &Site, _: f64) -> Result<(), MissionError> {
            self.0.borrow_mut().at = site.position_m;
            Ok(())
        }
        fn manipulate(&mut self, c: ManipulatorCommand) -> Result<ManipulatorStatus, MissionError> {
            let mut w = self.0.borrow_mut();
            if !w.refuse.is_empty() {
                let answer = w.refuse.remove(0);
                w.order.push(format!("{answer:?} {:?}", c.operation));
                return Ok(answer);
            }
            if !w.done.insert(c.command_id) {
                return Ok(ManipulatorStatus::AlreadyDone);
            }
            w.acts
                .push((c.operation.get().expect("a valid operation"), c.slot));
            w.order.push(format!("{:?}", c.operation));
            Ok(ManipulatorStatus::Done)
        }
    }

    impl Localization for FakeLocalization {
        fn next_pose(&mut self, _: Duration) -> Result<Option<PoseEstimate>, MissionError> {
            let mut w = self.0.borrow_mut();
            let stale = w.stale_polls > 0;
            w.stale_polls = w.stale_polls.saturating_sub(1);
            let mut p = PoseEstimate {
                source_stamp_ns: if stale { 1 } else { monotonic_now_ns() },
                position_world_m: w.at,
                certainty: 0.99,
                ..PoseEstimate::default()
            };
            p.status = FusionStatus::Ok.into();
            Ok(Some(p))
        }
    }

    impl Bookkeeping for FakeBook {
        fn request(&mut self, r: MarkerRequest) -> Result<MarkerReply, MissionError> {
            self.0
                .borrow_mut()
                .book
                .push((r.request_id, r.operation.get().expect("a valid operation")));
            self.0
                .borrow_mut()
                .order
                .push(format!("book {:?}", r.operation));
            Ok(MarkerReply {
                request_id: r.request_id,
                status: MarkerReplyStatus::Accepted.into(),
                map_version: 1,
            })
        }
    }

    fn plan() -> Vec<PlanAction> {
        vec![
            PlanAction {
                index: 0,
                kind: PlanActionKind::MoveMarker.into(),
                marker_id: 0,
                from: [0, 0, 0],
                to: [2, 0, 0],
            },
            PlanAction {
                index: 1,
                kind: PlanActionKind::PlaceBlock.into(),
                marker_id: 0,
                from: [0, 0, 0],
                to: [0, 0, 0],
            },
        ]
    }

    fn run(w: &Rc<RefCell<World>>, store: &ProgressStore, progress: &mut Progress) -> Vec<Report> {
        run_with(w, store, progress, MissionConfig::default())
    }

    fn run_with(
        w: &Rc<RefCell<World>>,
        store: &ProgressStore,
        progress: &mut Progress,
        config: MissionConfig,
    ) -> Vec<Report> {
        let mut reports = Vec::new();
        let mut report = |r: &Report| reports.push(r.clone());
        let stop = || false;
        let mut go = || Ok(Guard::Go);
        let mut m = Mission {
            vehicle: FakeVehicle(Rc::clone(w)),
            localization: FakeLocalization(Rc::clone(w)),
            bookkeeping: FakeBook(Rc::clone(w)),
            config,
            store: store.clone(),
            report: &mut report,
            stop: &stop,
            guard: &mut go,
        };
        m.run(progress).expect("runs");
        reports
    }

    #[test]
    fn the_plan_is_carried_out_in_order_and_holds_on_a_stale_pose() {
        let dir = tempfile::tempdir().expect("tmp");
        let store = ProgressStore::new(dir.path().join("progress.json"));
        let w = Rc::new(RefCell::new(World {
            stale_polls: 3,
            ..World::default()
        }));
        let mut p = Progress::start(42, 0.4, &plan());
        let reports = run(&w, &store, &mut p);
        let acts = w.borrow().acts.clone();
        assert_eq!(
            acts,
            vec![
                (ManipulatorOperation::PickUpMarker, [0, 0, 0]),
                (ManipulatorOperation::PutDownMarker, [2, 0, 0]),
                (ManipulatorOperation::PlaceBlock, [0, 0, 0]),
            ]
        );
        assert_eq!(w.borrow().book.len(), 2);
        // A marker leaves the map before it leaves its place, and comes back after it is down.
        assert_eq!(
            w.borrow().order[..4],
            [
                "book PickUp",
                "PickUpMarker",
                "PutDownMarker",
                "book PutDown"
            ]
        );
        assert!(
            reports
                .iter()
                .any(|r| r.state == MissionState::HoldingStalePose && r.reason.contains("old"))
        );
        assert_eq!(reports.last().map(|r| r.state), Some(MissionState::Done));
        assert!(p.held_for_certainty_s > 0.0);
        let saved = store.load().expect("loads").expect("saved");
        assert_eq!(saved, p);
        assert!(saved.done() && saved.blocks_placed == 1 && saved.markers_moved == 1);
    }

    /// The autopilot denies the gripper twice: the mission puts the marker back in the map
    /// where it still is each time, holds saying why, asks again with new ids, and the build
    /// goes on; the map's last word on the marker is where it was put down. The safe action
    /// (abort here) waits for `--safe-after-s`, not for the first refusal.
    #[test]
    fn a_refused_pick_up_is_undone_in_the_map_and_asked_again() {
        let dir = tempfile::tempdir().expect("tmp");
        let store = ProgressStore::new(dir.path().join("progress.json"));
        let w = Rc::new(RefCell::new(World {
            refuse: vec![ManipulatorStatus::Refused; 2],
            ..World::default()
        }));
        let mut p = Progress::start(42, 0.4, &plan());
        let config = MissionConfig {
            safe_action: SafeAction::Abort,
            ..MissionConfig::default()
        };
        let reports = run_with(&w, &store, &mut p, config);
        assert_eq!(
            w.borrow().order[..8],
            [
                "book PickUp",
                "Refused PickUpMarker",
                "book PutDown",
                "book PickUp",
                "Refused PickUpMarker",
                "book PutDown",
                "book PickUp",
                "PickUpMarker",
            ],
        );
        // Every booking has its own id: none is taken for a repeat of an earlier one.
        let ids: HashSet<u64> = w.borrow().book.iter().map(|(id, _)| *id).collect();
        assert_eq!(ids.len(), w.borrow().book.len());
        assert_eq!(
            w.borrow().book.last().map(|b| b.1),
            Some(MarkerOperation::PutDown)
        );
        let held: Vec<&Report> = reports
            .iter()
            .filter(|r| r.state == MissionState::HoldingVehicle)
            .collect();
        assert_eq!(held.len(), 2, "{reports:?}");
        assert!(held[0].reason.contains("Refused") && held[0].reason.contains("attempt 2"));
        assert!(
            !held[0].reason.contains("safe action"),
            "{}",
            held[0].reason
        );
        assert!(p.done() && p.attempt == 0 && p.markers_moved == 1);
    }

    /// No answer says nothing of where the marker is: the map keeps it out (no undo), and only
    /// the act is asked again, with a new id.
    #[test]
    fn an_unanswered_pick_up_is_asked_again_without_touching_the_map() {
        let dir = tempfile::tempdir().expect("tmp");
        let store = ProgressStore::new(dir.path().join("progress.json"));
        let w = Rc::new(RefCell::new(World {
            refuse: vec![ManipulatorStatus::NoAnswer],
            ..World::default()
        }));
        let mut p = Progress::start(42, 0.4, &plan());
        run(&w, &store, &mut p);
        assert_eq!(
            w.borrow().order[..4],
            [
                "book PickUp",
                "NoAnswer PickUpMarker",
                "PickUpMarker",
                "PutDownMarker"
            ],
        );
        assert!(p.done());
    }

    #[test]
    fn a_restart_resumes_without_repeating_an_act() {
        let dir = tempfile::tempdir().expect("tmp");
        let store = ProgressStore::new(dir.path().join("progress.json"));
        let w = Rc::new(RefCell::new(World::default()));
        // The pick-up was done and saved; the put-down was done but the crash came before the
        // save: on restart the put-down is re-sent with the same id, answered AlreadyDone.
        let mut p = Progress::start(42, 0.4, &plan());
        p.picked_up = true;
        w.borrow_mut().done.insert(step_id(42, 0, 1));
        run(&w, &store, &mut p);
        assert_eq!(
            w.borrow().acts,
            vec![(ManipulatorOperation::PlaceBlock, [0, 0, 0])],
            "only the block was placed anew"
        );
        assert!(p.done());
    }

    #[test]
    fn malformed_progress_files_are_named() {
        let dir = tempfile::tempdir().expect("tmp");
        let path = dir.path().join("progress.json");
        std::fs::write(
            &path,
            r#"{"schema":"breadcrumb.mission_progress.v1","plan_id":"x"}"#,
        )
        .expect("write");
        let err = ProgressStore::new(&path).load().expect_err("malformed");
        assert!(err.to_string().contains("plan_id"), "{err}");
    }

    #[test]
    fn resumed_progress_is_checked_again() {
        let dir = tempfile::tempdir().expect("tmp");
        let store = ProgressStore::new(dir.path().join("progress.json"));
        let good = || {
            let mut p = Progress::start(1, 0.4, &[]);
            p.actions = vec![
                StoredAction {
                    kind: StoredKind::PlaceBlock,
                    marker: 0,
                    from: [1, 1, 0],
                    to: [1, 1, 0],
                },
                StoredAction {
                    kind: StoredKind::MoveMarker,
                    marker: 1,
                    from: [0, -1, 0],
                    to: [1, 1, 1],
                },
            ];
            p.next_action = 1;
            p.blocks_placed = 1;
            p
        };
        store.save(&good()).expect("save");
        assert_eq!(store.load().expect("a sound file"), Some(good()));
        let load_edited = |edit: &dyn Fn(&mut serde_json::Value)| {
            let mut v = serde_json::to_value(good()).expect("json");
            edit(&mut v);
            std::fs::write(dir.path().join("progress.json"), v.to_string()).expect("write");
            store.load().expect_err("refused").to_string()
        };
        // An action kind the mission does not know (before, it was flown as a marker move).
        let e = load_edited(&|v| v["actions"][1]["kind"] = "teleport".into());
        assert!(
            e.contains("actions[1].kind") && e.contains("teleport"),
            "{e}"
        );
        let e = load_edited(&|v| v["actions"][1]["to"] = serde_json::json!([1, 99_999, 0]));
        assert!(e.contains("actions[1]") && e.contains("beyond"), "{e}");
        let e = load_edited(&|v| v["cell_size_m"] = serde_json::json!(-0.4));
        assert!(e.contains("cell_size_m"), "{e}");
        let e = load_edited(&|v| v["blocks_placed"] = serde_json::json!(0));
        assert!(e.contains("blocks_placed"), "{e}");
        let e = load_edited(&|v| {
            v["next_action"] = serde_json::json!(0);
            v["blocks_placed"] = serde_json::json!(0);
            v["picked_up"] = serde_json::json!(true);
        });
        assert!(e.contains("picked_up"), "{e}");
    }

    #[test]
    fn a_build_keeps_to_its_marker_store_once_a_marker_has_moved() {
        let mut p = Progress::start(42, 0.4, &plan());
        // The first store seen is recorded; the same one again changes nothing.
        assert!(p.follow_store(7, false).expect("first"));
        assert!(!p.follow_store(7, false).expect("same"));
        // No marker has moved yet: a new store (made from the initial layout) is taken.
        assert!(p.follow_store(8, false).expect("nothing moved"));
        assert_eq!(p.store_epoch, Some(8));
        // A pick-up done: the marker is in the gripper, which a new store does not know.
        p.picked_up = true;
        let e = p.follow_store(9, false).expect_err("refused");
        assert!(
            matches!(
                e,
                MissionError::StoreReplaced {
                    recorded: 8,
                    found: 9,
                    moved: 1
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("--accept-store-reset"), "{e}");
        assert_eq!(p.store_epoch, Some(8), "unchanged by a refusal");
        // The operator's reset is taken.
        assert!(p.follow_store(9, true).expect("accepted"));
        assert_eq!(p.store_epoch, Some(9));
    }
}
