//! The marker map and the rules by which a pick-up or a put-down changes it.

use std::collections::{BTreeMap, VecDeque};

use breadcrumb_interfaces::{
    MAX_MAP_MARKERS, MarkerMap, MarkerMapEntry, MarkerOperation, MarkerPose, MarkerReply,
    MarkerReplyStatus, MarkerRequest,
};

use crate::BookError;

/// Half of a 0.4 m grid cell: the default [`Rules::min_separation_m`], metres.
pub const DEFAULT_MIN_SEPARATION_M: f64 = 0.2;
/// Default [`Rules::vertical_separation_m`], metres: half a 0.4 m cell, so a marker one layer up
/// does not occupy the place below it.
pub const DEFAULT_VERTICAL_SEPARATION_M: f64 = 0.2;
/// Largest `|x|`, `|y|` or `|z|` of a marker pose, metres; anything further is garbage.
pub const MAX_COORDINATE_M: f64 = 1e4;
/// How many accepted requests the book remembers, so that a retry is answered again instead of
/// being applied twice.
pub const APPLIED_MEMORY: usize = 256;
/// The version of the first map made from an initial map file. Starting at 1 leaves 0 to a
/// defaulted [`MarkerMap`] that no bookkeeping service made.
pub const INITIAL_VERSION: u64 = 1;

/// Configuration of the put-down check.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rules {
    /// A put-down closer than this horizontally (metres) to another resting marker, and within
    /// [`Rules::vertical_separation_m`] of it vertically, is refused as
    /// [`MarkerReplyStatus::PlaceOccupied`].
    pub min_separation_m: f64,
    /// Vertical extent of the occupied place, metres.
    pub vertical_separation_m: f64,
}

impl Default for Rules {
    fn default() -> Self {
        Self {
            min_separation_m: DEFAULT_MIN_SEPARATION_M,
            vertical_separation_m: DEFAULT_VERTICAL_SEPARATION_M,
        }
    }
}

impl Rules {
    /// The default rules with a horizontal separation of `min_separation_m` metres.
    ///
    /// # Errors
    /// [`BookError::InvalidRule`] if the separation is negative or not finite.
    pub fn with_min_separation(min_separation_m: f64) -> Result<Self, BookError> {
        if !(min_separation_m.is_finite() && min_separation_m >= 0.0) {
            return Err(BookError::InvalidRule {
                name: "min_separation_m",
                value: min_separation_m,
            });
        }
        Ok(Self {
            min_separation_m,
            ..Self::default()
        })
    }
}

/// An accepted request the book remembers, with the version of the map that holds it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AppliedRequest {
    /// The request as it was received.
    pub request: MarkerRequest,
    /// [`MarkerReply::map_version`] of its reply.
    pub map_version: u64,
}

impl AppliedRequest {
    /// The reply it was given (always [`MarkerReplyStatus::Accepted`]).
    #[must_use]
    pub fn reply(&self) -> MarkerReply {
        MarkerReply {
            request_id: self.request.request_id,
            status: MarkerReplyStatus::Accepted.into(),
            map_version: self.map_version,
        }
    }
}

/// What [`MarkerBook::apply`] did with a request.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Outcome {
    /// The map changed; the reply is [`MarkerReplyStatus::Accepted`] with the new version.
    Applied(MarkerReply),
    /// The request broke a rule; nothing changed.
    Refused(MarkerReply),
    /// The same request (same id and content) was accepted before: this is its reply again and
    /// nothing changed.
    Repeated(MarkerReply),
}

impl Outcome {
    /// The reply to send.
    #[must_use]
    pub const fn reply(&self) -> MarkerReply {
        match *self {
            Outcome::Applied(r) | Outcome::Refused(r) | Outcome::Repeated(r) => r,
        }
    }

    /// True if the map changed (and must be persisted and published).
    #[must_use]
    pub const fn changed(&self) -> bool {
        matches!(self, Outcome::Applied(_))
    }
}

/// Which store a book lives in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Identity {
    /// Drawn at random when the store is made ([`MarkerMap::epoch`]).
    pub epoch: u64,
    /// [`MarkerBook::layout_digest`] of the initial layout the store was made from.
    pub layout: u64,
}

/// The marker map: where every marker is, which one the gripper holds, and the version that
/// counts the accepted changes; plus the memory of recently accepted requests.
///
/// Invariants (checked by [`MarkerBook::new`], kept by [`MarkerBook::apply`]): at most
/// [`MAX_MAP_MARKERS`] markers, finite poses within [`MAX_COORDINATE_M`], at most one marker in
/// the gripper, at most [`APPLIED_MEMORY`] remembered requests, none newer than the map.
#[derive(Debug, Clone, PartialEq)]
pub struct MarkerBook {
    markers: BTreeMap<u32, MarkerMapEntry>,
    identity: Identity,
    version: u64,
    applied: VecDeque<AppliedRequest>,
}

impl MarkerBook {
    /// A book holding `markers` at `version`, remembering `applied` (oldest first; only the
    /// newest [`APPLIED_MEMORY`] are kept).
    ///
    /// # Errors
    /// [`BookError::TooManyMarkers`], [`BookError::InvalidMarker`] (duplicate id, pose not
    /// finite or out of range), [`BookError::TwoInGripper`] or
    /// [`BookError::InvalidAppliedRequest`] (a request newer than the map).
    pub fn new(
        markers: impl IntoIterator<Item = MarkerMapEntry>,
        version: u64,
        applied: impl IntoIterator<Item = AppliedRequest>,
    ) -> Result<Self, BookError> {
        let markers: Vec<MarkerMapEntry> = markers.into_iter().collect();
        if markers.len() > MAX_MAP_MARKERS {
            return Err(BookError::TooManyMarkers {
                count: markers.len(),
                max: MAX_MAP_MARKERS,
            });
        }
        let mut by_id = BTreeMap::new();
        let mut holder: Option<u32> = None;
        for entry in markers {
            if let Some(problem) = pose_problem(&entry.pose) {
                return Err(BookError::InvalidMarker {
                    id: entry.id,
                    problem,
                });
            }
            if entry.in_gripper.is_true() {
                if let Some(first) = holder {
                    return Err(BookError::TwoInGripper {
                        first,
                        second: entry.id,
                    });
                }
                holder = Some(entry.id);
            }
            if by_id.insert(entry.id, entry).is_some() {
                return Err(BookError::InvalidMarker {
                    id: entry.id,
                    problem: "the id appears twice".to_owned(),
                });
            }
        }
        let mut book = Self {
            markers: by_id,
            identity: Identity::default(),
            version,
            applied: VecDeque::with_capacity(APPLIED_MEMORY),
        };
        for entry in applied {
            if entry.map_version > version {
                return Err(BookError::InvalidAppliedRequest {
                    request_id: entry.request.request_id,
                    problem: format!(
                        "accepted into map version {}, newer than the map's {version}",
                        entry.map_version
                    ),
                });
            }
            book.remember(entry);
        }
        Ok(book)
    }

    /// Version of the map: incremented by every accepted change.
    #[must_use]
    pub const fn version(&self) -> u64 {
        self.version
    }

    /// The identity of the store this book lives in; zeros until a store gives it one
    /// ([`MarkerBook::with_identity`]).
    #[must_use]
    pub const fn identity(&self) -> Identity {
        self.identity
    }

    /// The book in the store of `identity`.
    #[must_use]
    pub const fn with_identity(mut self, identity: Identity) -> Self {
        self.identity = identity;
        self
    }

    /// A digest of the markers (ids, in-gripper flags and poses, bit for bit): the `layout` of
    /// a store made from this book (FNV-1a, 64 bits, stable across builds and machines).
    #[must_use]
    pub fn layout_digest(&self) -> u64 {
        let mut digest: u64 = 0xcbf2_9ce4_8422_2325;
        let mut eat = |bytes: &[u8]| {
            for &b in bytes {
                digest = (digest ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3);
            }
        };
        for m in self.markers.values() {
            eat(&m.id.to_le_bytes());
            eat(&[u8::from(m.in_gripper.is_true())]);
            for v in [m.pose.x_m, m.pose.y_m, m.pose.z_m, m.pose.yaw_rad] {
                eat(&v.to_bits().to_le_bytes());
            }
        }
        digest
    }

    /// The markers, by increasing id.
    pub fn markers(&self) -> impl ExactSizeIterator<Item = &MarkerMapEntry> {
        self.markers.values()
    }

    /// The entry of marker `id`, if the map knows it.
    #[must_use]
    pub fn get(&self, id: u32) -> Option<&MarkerMapEntry> {
        self.markers.get(&id)
    }

    /// The id of the marker in the gripper, if one is.
    #[must_use]
    pub fn in_gripper(&self) -> Option<u32> {
        self.markers
            .values()
            .find(|m| m.in_gripper.is_true())
            .map(|m| m.id)
    }

    /// The remembered accepted requests, oldest first.
    pub fn applied(&self) -> impl ExactSizeIterator<Item = &AppliedRequest> {
        self.applied.iter()
    }

    /// Decides `request` and, if it is accepted, applies it (version + 1).
    ///
    /// A request whose id and content match a remembered accepted one is answered with that
    /// reply again and changes nothing, so a client that retries (it lost the reply, or it
    /// restarted) cannot move a marker twice. A refused request is not remembered: it changed
    /// nothing, so deciding it again is harmless. A reused id with different content is a new
    /// request; its outcome replaces the remembered one.
    ///
    /// Rules, in this order: an unknown marker is [`MarkerReplyStatus::UnknownMarker`]. A
    /// pick-up of the marker in the gripper is [`MarkerReplyStatus::AlreadyInGripper`], of
    /// another while one is held [`MarkerReplyStatus::GripperBusy`]; it keeps the last resting
    /// pose. A put-down of a marker not in the gripper is [`MarkerReplyStatus::NotInGripper`], at
    /// a pose not finite or beyond [`MAX_COORDINATE_M`] [`MarkerReplyStatus::InvalidPose`],
    /// within [`Rules`] of another resting marker [`MarkerReplyStatus::PlaceOccupied`].
    pub fn apply(&mut self, request: &MarkerRequest, rules: &Rules) -> Outcome {
        if let Some(previous) = self.remembered(request) {
            return Outcome::Repeated(previous.reply());
        }
        let refuse = |status| {
            Outcome::Refused(MarkerReply {
                request_id: request.request_id,
                status,
                map_version: self.version,
            })
        };
        let Some(entry) = self.markers.get(&request.marker_id) else {
            return refuse(MarkerReplyStatus::UnknownMarker.into());
        };
        let Ok(operation) = request.operation.get() else {
            return refuse(MarkerReplyStatus::InvalidRequest.into());
        };
        let changed = match operation {
            MarkerOperation::PickUp => {
                if entry.in_gripper.is_true() {
                    return refuse(MarkerReplyStatus::AlreadyInGripper.into());
                }
                if self.in_gripper().is_some() {
                    return refuse(MarkerReplyStatus::GripperBusy.into());
                }
                MarkerMapEntry {
                    in_gripper: true.into(),
                    ..*entry
                }
            }
            MarkerOperation::PutDown => {
                if !entry.in_gripper.is_true() {
                    return refuse(MarkerReplyStatus::NotInGripper.into());
                }
                if pose_problem(&request.pose).is_some() {
                    return refuse(MarkerReplyStatus::InvalidPose.into());
                }
                if self
                    .occupant(request.marker_id, &request.pose, rules)
                    .is_some()
                {
                    return refuse(MarkerReplyStatus::PlaceOccupied.into());
                }
                MarkerMapEntry {
                    in_gripper: false.into(),
                    pose: request.pose,
                    ..*entry
                }
            }
        };
        let Some(next) = self.version.checked_add(1) else {
            // Never in practice (a change a microsecond for half a million years); a store at
            // the end of its count takes no change rather than wrapping to an old version.
            return Outcome::Refused(MarkerReply {
                request_id: request.request_id,
                status: MarkerReplyStatus::InvalidRequest.into(),
                map_version: self.version,
            });
        };
        self.markers.insert(changed.id, changed);
        self.version = next;
        let applied = AppliedRequest {
            request: *request,
            map_version: self.version,
        };
        self.remember(applied);
        Outcome::Applied(applied.reply())
    }

    /// The resting marker other than `moving` that occupies the place of `pose`, if any.
    #[must_use]
    pub fn occupant(&self, moving: u32, pose: &MarkerPose, rules: &Rules) -> Option<u32> {
        self.markers
            .values()
            .filter(|m| m.id != moving && !m.in_gripper.is_true())
            .find(|m| {
                let horizontal = (m.pose.x_m - pose.x_m).hypot(m.pose.y_m - pose.y_m);
                horizontal < rules.min_separation_m
                    && (m.pose.z_m - pose.z_m).abs() < rules.vertical_separation_m
            })
            .map(|m| m.id)
    }

    /// The map as the message published on
    /// [`MARKER_MAP`](breadcrumb_interfaces::topics::MARKER_MAP), markers by increasing id.
    #[must_use]
    pub fn to_message(&self, stamp_ns: u64) -> MarkerMap {
        let markers: Vec<MarkerMapEntry> = self.markers.values().copied().collect();
        MarkerMap {
            epoch: self.identity.epoch,
            version: self.version,
            stamp_ns,
            markers: markers
                .as_slice()
                .try_into()
                .expect("a book holds at most MAX_MAP_MARKERS markers (checked by new)"),
        }
    }

    /// [`MarkerBook::to_message`] stamped now.
    #[must_use]
    pub fn message_now(&self) -> MarkerMap {
        self.to_message(breadcrumb_interfaces::monotonic_now_ns())
    }

    fn remembered(&self, request: &MarkerRequest) -> Option<&AppliedRequest> {
        self.applied
            .iter()
            .rev()
            .find(|a| a.request.request_id == request.request_id)
            .filter(|a| same_request(&a.request, request))
    }

    fn remember(&mut self, applied: AppliedRequest) {
        let id = applied.request.request_id;
        self.applied.retain(|a| a.request.request_id != id);
        if self.applied.len() == APPLIED_MEMORY {
            self.applied.pop_front();
        }
        self.applied.push_back(applied);
    }
}

/// Same operation on the same marker (and, for a put-down, bit for bit the same pose).
fn same_request(a: &MarkerRequest, b: &MarkerRequest) -> bool {
    let bits = |p: &MarkerPose| {
        [
            p.x_m.to_bits(),
            p.y_m.to_bits(),
            p.z_m.to_bits(),
            p.yaw_rad.to_bits(),
        ]
    };
    a.request_id == b.request_id
        && a.operation == b.operation
        && a.marker_id == b.marker_id
        && (a.operation == MarkerOperation::PickUp || bits(&a.pose) == bits(&b.pose))
}

/// Why `pose` cannot be a marker's pose, if it cannot.
fn pose_problem(pose: &MarkerPose) -> Option<String> {
    let fields = [
        ("x_m", pose.x_m),
        ("y_m", pose.y_m),
        ("z_m", pose.z_m),
        ("yaw_rad", pose.yaw_rad),
    ];
    for (name, value) in fields {
        if !value.is_finite() {
            return Some(format!("pose.{name} is {value}, not a finite number"));
        }
        if name != "yaw_rad" && value.abs() > MAX_COORDINATE_M {
            return Some(format!(
                "pose.{name} = {value} m is beyond ±{MAX_COORDINATE_M} m"
            ));
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use breadcrumb_interfaces::Code;

    fn pose(x_m: f64, y_m: f64, z_m: f64) -> MarkerPose {
        MarkerPose {
            x_m,
            y_m,
            z_m,
            yaw_rad: 0.25,
        }
    }

    fn resting(id: u32, x_m: f64, y_m: f64) -> MarkerMapEntry {
        MarkerMapEntry {
            id,
            in_gripper: false.into(),
            pose: pose(x_m, y_m, 0.0),
        }
    }

    /// Markers 0, 1, 2 at x = 0, 0.4, 0.8 on the foundation.
    fn book() -> MarkerBook {
        MarkerBook::new(
            [
                resting(0, 0.0, 0.0),
                resting(1, 0.4, 0.0),
                resting(2, 0.8, 0.0),
            ],
            INITIAL_VERSION,
            [],
        )
        .unwrap()
    }

    fn pick_up(request_id: u64, marker_id: u32) -> MarkerRequest {
        MarkerRequest {
            request_id,
            operation: MarkerOperation::PickUp.into(),
            marker_id,
            pose: MarkerPose::default(),
        }
    }

    fn put_down(request_id: u64, marker_id: u32, pose: MarkerPose) -> MarkerRequest {
        MarkerRequest {
            request_id,
            operation: MarkerOperation::PutDown.into(),
            marker_id,
            pose,
        }
    }

    fn status(outcome: Outcome) -> Code<MarkerReplyStatus> {
        outcome.reply().status
    }

    /// Applies `request`, expecting a refusal with `expected` that changes nothing.
    fn assert_refused(book: &mut MarkerBook, request: &MarkerRequest, expected: MarkerReplyStatus) {
        let before = book.clone();
        let outcome = book.apply(request, &Rules::default());
        assert_eq!(
            outcome,
            Outcome::Refused(MarkerReply {
                request_id: request.request_id,
                status: expected.into(),
                map_version: before.version(),
            })
        );
        assert_eq!(*book, before, "a refused request changes nothing");
    }

    #[test]
    fn pick_up_keeps_the_resting_pose_and_bumps_the_version() {
        let mut book = book();
        let outcome = book.apply(&pick_up(1, 1), &Rules::default());
        assert_eq!(
            outcome,
            Outcome::Applied(MarkerReply {
                request_id: 1,
                status: MarkerReplyStatus::Accepted.into(),
                map_version: 2,
            })
        );
        assert_eq!(book.version(), 2);
        assert_eq!(book.in_gripper(), Some(1));
        let entry = book.get(1).unwrap();
        assert!(entry.in_gripper.is_true());
        assert_eq!(entry.pose, pose(0.4, 0.0, 0.0));
    }

    #[test]
    fn put_down_sets_the_pose_and_frees_the_gripper() {
        let mut book = book();
        book.apply(&pick_up(1, 1), &Rules::default());
        let target = MarkerPose {
            yaw_rad: -1.5,
            ..pose(2.0, 1.2, 0.4)
        };
        let outcome = book.apply(&put_down(2, 1, target), &Rules::default());
        assert!(outcome.changed());
        assert_eq!(outcome.reply().map_version, 3);
        assert_eq!(book.in_gripper(), None);
        assert_eq!(
            *book.get(1).unwrap(),
            MarkerMapEntry {
                id: 1,
                in_gripper: false.into(),
                pose: target
            }
        );
    }

    #[test]
    fn unknown_markers_are_refused() {
        let mut book = book();
        assert_refused(&mut book, &pick_up(1, 7), MarkerReplyStatus::UnknownMarker);
        assert_refused(
            &mut book,
            &put_down(2, 7, pose(3.0, 3.0, 0.0)),
            MarkerReplyStatus::UnknownMarker,
        );
    }

    #[test]
    fn picking_up_the_held_marker_is_already_in_gripper() {
        let mut book = book();
        book.apply(&pick_up(1, 0), &Rules::default());
        assert_refused(
            &mut book,
            &pick_up(2, 0),
            MarkerReplyStatus::AlreadyInGripper,
        );
    }

    #[test]
    fn one_gripper_one_marker() {
        let mut book = book();
        book.apply(&pick_up(1, 0), &Rules::default());
        assert_refused(&mut book, &pick_up(2, 2), MarkerReplyStatus::GripperBusy);
    }

    #[test]
    fn putting_down_a_marker_not_held_is_refused() {
        let mut book = book();
        assert_refused(
            &mut book,
            &put_down(1, 2, pose(3.0, 0.0, 0.0)),
            MarkerReplyStatus::NotInGripper,
        );
        // Holding another marker does not make this one put-downable.
        book.apply(&pick_up(2, 0), &Rules::default());
        assert_refused(
            &mut book,
            &put_down(3, 2, pose(3.0, 0.0, 0.0)),
            MarkerReplyStatus::NotInGripper,
        );
    }

    #[test]
    fn garbage_poses_are_invalid() {
        let mut book = book();
        book.apply(&pick_up(1, 0), &Rules::default());
        let bad = [
            pose(f64::NAN, 0.0, 0.0),
            pose(0.0, f64::INFINITY, 0.0),
            pose(0.0, 0.0, f64::NEG_INFINITY),
            MarkerPose {
                yaw_rad: f64::NAN,
                ..pose(3.0, 0.0, 0.0)
            },
            pose(1.0e4 + 1.0, 0.0, 0.0),
            pose(0.0, -2.0e4, 0.0),
            pose(0.0, 0.0, 1.0e5),
        ];
        for (i, p) in bad.into_iter().enumerate() {
            assert_refused(
                &mut book,
                &put_down(10 + i as u64, 0, p),
                MarkerReplyStatus::InvalidPose,
            );
        }
        // The bound itself is allowed.
        let edge = book.apply(
            &put_down(20, 0, pose(1.0e4, -1.0e4, 0.0)),
            &Rules::default(),
        );
        assert!(edge.changed(), "{edge:?}");
    }

    #[test]
    fn a_place_another_marker_rests_on_is_occupied() {
        let mut book = book();
        book.apply(&pick_up(1, 0), &Rules::default());
        // Marker 1 rests at (0.4, 0, 0).
        for (i, p) in [
            pose(0.4, 0.0, 0.0),
            pose(0.55, 0.0, 0.1),
            pose(0.4, 0.19, -0.19),
            pose(0.3, 0.1, 0.0),
        ]
        .into_iter()
        .enumerate()
        {
            assert_refused(
                &mut book,
                &put_down(10 + i as u64, 0, p),
                MarkerReplyStatus::PlaceOccupied,
            );
        }
        // One layer up (0.4 m) is free, and so is the neighbouring cell's centre.
        let mut up = book.clone();
        assert!(
            up.apply(&put_down(20, 0, pose(0.4, 0.0, 0.4)), &Rules::default())
                .changed()
        );
        let mut beside = book.clone();
        assert!(
            beside
                .apply(&put_down(21, 0, pose(0.4, 0.4, 0.0)), &Rules::default())
                .changed()
        );
    }

    #[test]
    fn a_marker_may_return_to_its_own_place() {
        let mut book = book();
        book.apply(&pick_up(1, 1), &Rules::default());
        let back = book.apply(&put_down(2, 1, pose(0.4, 0.0, 0.0)), &Rules::default());
        assert!(back.changed(), "{back:?}");
    }

    #[test]
    fn the_separation_is_configurable() {
        let mut book = book();
        book.apply(&pick_up(1, 0), &Rules::default());
        // 0.3 m from marker 1: free with the default 0.2 m, occupied with 0.35 m.
        let request = put_down(2, 0, pose(0.4, 0.3, 0.0));
        let wide = Rules::with_min_separation(0.35).unwrap();
        let mut strict = book.clone();
        assert_eq!(
            status(strict.apply(&request, &wide)),
            MarkerReplyStatus::PlaceOccupied
        );
        assert_eq!(strict, book);
        assert!(book.apply(&request, &Rules::default()).changed());
        assert!(Rules::with_min_separation(-0.1).is_err());
        assert!(Rules::with_min_separation(f64::NAN).is_err());
    }

    #[test]
    fn a_retry_is_answered_again_and_not_applied_twice() {
        let mut book = book();
        let first = book.apply(&pick_up(41, 2), &Rules::default());
        let target = pose(3.0, 3.0, 0.0);
        let put = book.apply(&put_down(42, 2, target), &Rules::default());
        assert_eq!(book.version(), 3);
        let after = book.clone();

        // The put-down again: once more it would be NotInGripper; a retry gets Accepted again.
        let again = book.apply(&put_down(42, 2, target), &Rules::default());
        assert_eq!(again, Outcome::Repeated(put.reply()));
        // Even the older pick-up, after the put-down, is answered as it was and not re-applied.
        let again = book.apply(&pick_up(41, 2), &Rules::default());
        assert_eq!(again, Outcome::Repeated(first.reply()));
        assert_eq!(again.reply().map_version, 2);
        assert!(!again.changed());
        assert_eq!(book, after);
    }

    #[test]
    fn a_reused_id_with_other_content_is_a_new_request() {
        let mut book = book();
        book.apply(&pick_up(7, 2), &Rules::default());
        let put = book.apply(&put_down(7, 2, pose(3.0, 3.0, 0.0)), &Rules::default());
        assert!(put.changed(), "{put:?}");
        assert_eq!(book.get(2).unwrap().pose, pose(3.0, 3.0, 0.0));
        assert_eq!(
            book.applied().count(),
            1,
            "the newer request replaces the older"
        );
    }

    #[test]
    fn refusals_are_decided_again() {
        let mut book = book();
        assert_refused(&mut book, &pick_up(5, 9), MarkerReplyStatus::UnknownMarker);
        book.apply(&pick_up(6, 0), &Rules::default());
        assert_refused(&mut book, &pick_up(7, 1), MarkerReplyStatus::GripperBusy);
        book.apply(&put_down(8, 0, pose(5.0, 0.0, 0.0)), &Rules::default());
        assert!(book.apply(&pick_up(7, 1), &Rules::default()).changed());
    }

    #[test]
    fn the_memory_is_bounded_and_forgets_the_oldest() {
        let mut book = book();
        let n = APPLIED_MEMORY as u64 + 10;
        for i in 0..n {
            let id = 2 * i;
            book.apply(&pick_up(id, 0), &Rules::default());
            book.apply(
                &put_down(id + 1, 0, pose(5.0 + i as f64, 0.0, 0.0)),
                &Rules::default(),
            );
        }
        assert_eq!(book.applied().len(), APPLIED_MEMORY);
        assert_eq!(book.version(), INITIAL_VERSION + 2 * n);
        let newest = book.applied().last().unwrap();
        assert_eq!(newest.request.request_id, 2 * n - 1);
        // The very first pick-up is forgotten: decided again (the marker rests: accepted).
        assert!(book.apply(&pick_up(0, 0), &Rules::default()).changed());
    }

    #[test]
    fn the_message_lists_the_markers_by_id() {
        let book = MarkerBook::new(
            [
                resting(5, 0.0, 0.0),
                resting(1, 1.0, 0.0),
                resting(3, 2.0, 0.0),
            ],
            9,
            [],
        )
        .unwrap();
        let message = book.to_message(123);
        assert_eq!(message.version, 9);
        assert_eq!(message.stamp_ns, 123);
        let ids: Vec<u32> = message.markers.iter().map(|m| m.id).collect();
        assert_eq!(ids, [1, 3, 5]);
        assert_eq!(message.get(3).unwrap().pose, pose(2.0, 0.0, 0.0));
        assert!(book.message_now().stamp_ns > 0);
    }

    #[test]
    fn a_full_map_fits_the_message() {
        let markers = (0..MAX_MAP_MARKERS as u32).map(|i| resting(i, f64::from(i), 0.0));
        let book = MarkerBook::new(markers, 1, []).unwrap();
        assert_eq!(book.to_message(0).markers.len(), MAX_MAP_MARKERS);
    }

    #[test]
    fn invalid_books_are_refused_naming_the_marker() {
        let too_many = (0..=MAX_MAP_MARKERS as u32).map(|i| resting(i, f64::from(i), 0.0));
        let err = MarkerBook::new(too_many, 1, []).unwrap_err().to_string();
        assert!(err.contains("65 markers") && err.contains("64"), "{err}");

        let err = MarkerBook::new([resting(3, 0.0, 0.0), resting(3, 1.0, 0.0)], 1, [])
            .unwrap_err()
            .to_string();
        assert!(err.contains("marker 3") && err.contains("twice"), "{err}");

        let err = MarkerBook::new([resting(4, f64::NAN, 0.0)], 1, [])
            .unwrap_err()
            .to_string();
        assert!(err.contains("marker 4") && err.contains("x_m"), "{err}");

        let held = |id| MarkerMapEntry {
            in_gripper: true.into(),
            ..resting(id, f64::from(id), 0.0)
        };
        let err = MarkerBook::new([held(1), held(2)], 1, [])
            .unwrap_err()
            .to_string();
        assert!(err.contains("markers 1 and 2"), "{err}");

        let future = AppliedRequest {
            request: pick_up(17, 1),
            map_version: 5,
        };
        let err = MarkerBook::new([resting(1, 0.0, 0.0)], 4, [future])
            .unwrap_err()
            .to_string();
        assert!(err.contains("request 17") && err.contains('5'), "{err}");
    }
}
