//! Message types of the graph. All are `#[repr(C)]`, fixed size and free of pointers.

use iceoryx2::prelude::ZeroCopySend;

pub use crate::wire::Code;
use iceoryx2_bb_container::string::{StaticString, String as _};
use iceoryx2_bb_container::vector::{StaticVec, Vector};

/// Most markers one frame can report (observations, covariances, ids used in a fusion).
pub const MAX_OBSERVATIONS: usize = 32;
/// Most markers the marker map holds.
pub const MAX_MAP_MARKERS: usize = 64;
/// Capacity in bytes of the free-text `reason` of a [`MissionStatus`].
pub const REASON_CAPACITY: usize = 128;
/// Capacity of a planning error message, bytes.
pub const PLAN_ERROR_CAPACITY: usize = 512;

/// A row-major 3 x 3 matrix of `f64`.
pub type Mat3 = [[f64; 3]; 3];

// ---------------------------------------------------------------------------------------------
// Camera frames

crate::wire_enum! {
    /// Pixel layout of a camera frame.
    #[derive(Default)]
    pub enum PixelFormat {
        /// 8-bit grey, one byte a pixel: what the detector consumes.
        #[default]
        Mono8 = 0,
        /// 16-bit grey, little endian.
        Mono16 = 1,
        /// 8-bit red, green, blue.
        Rgb8 = 2,
        /// 8-bit blue, green, red (OpenCV's order).
        Bgr8 = 3,
    }
}

impl PixelFormat {
    /// Bytes one pixel takes.
    #[must_use]
    pub const fn bytes_per_pixel(self) -> usize {
        match self {
            PixelFormat::Mono8 => 1,
            PixelFormat::Mono16 => 2,
            PixelFormat::Rgb8 | PixelFormat::Bgr8 => 3,
        }
    }
}

/// The user header of a camera frame; the pixels travel as the sample's `[u8]` payload.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("breadcrumb.FrameHeader.v1")]
pub struct FrameHeader {
    /// Frame counter of the camera service, from 0, without gaps unless frames were dropped.
    pub seq: u64,
    /// Exposure time of the frame, ns of `CLOCK_MONOTONIC`.
    pub stamp_ns: u64,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Bytes from the start of one row to the start of the next (at least `width` x bytes a pixel).
    pub stride_bytes: u32,
    /// Layout of a pixel.
    pub pixel_format: Code<PixelFormat>,
}

/// What is wrong with a frame whose header does not describe its payload.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// Width or height is zero.
    #[error("frame {seq}: empty image ({width} x {height})")]
    Empty {
        /// Frame counter.
        seq: u64,
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
    },
    /// The pixel format's code names no format.
    #[error("frame {seq}: pixel format code {code} names no format")]
    UnknownPixelFormat {
        /// Frame counter.
        seq: u64,
        /// The code found.
        code: u32,
    },
    /// A row is shorter than its pixels.
    #[error("frame {seq}: stride of {stride} bytes is shorter than a row of {row} bytes")]
    StrideTooShort {
        /// Frame counter.
        seq: u64,
        /// Stride in bytes.
        stride: usize,
        /// Bytes a row of pixels needs.
        row: usize,
    },
    /// The payload is smaller than the header says.
    #[error("frame {seq}: payload of {actual} bytes, the header needs {expected}")]
    PayloadTooShort {
        /// Frame counter.
        seq: u64,
        /// Bytes received.
        actual: usize,
        /// Bytes `stride x height` needs.
        expected: usize,
    },
    /// The frame is not of the size a consumer was configured for.
    #[error("frame {seq}: {width} x {height}, expected {expected_width} x {expected_height}")]
    WrongSize {
        /// Frame counter.
        seq: u64,
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
        /// Configured width.
        expected_width: u32,
        /// Configured height.
        expected_height: u32,
    },
}

impl FrameHeader {
    /// A tightly packed mono8 frame.
    #[must_use]
    pub fn mono8(seq: u64, stamp_ns: u64, width: u32, height: u32) -> Self {
        Self {
            seq,
            stamp_ns,
            width,
            height,
            stride_bytes: width,
            pixel_format: PixelFormat::Mono8.into(),
        }
    }

    /// Bytes the payload must hold: `stride x height`.
    #[must_use]
    pub const fn payload_len(&self) -> usize {
        self.stride_bytes as usize * self.height as usize
    }

    /// Checks that the header describes a payload of `payload_len` bytes.
    ///
    /// # Errors
    /// [`FrameError`] naming the inconsistency.
    pub fn validate(&self, payload_len: usize) -> Result<(), FrameError> {
        let seq = self.seq;
        if self.width == 0 || self.height == 0 {
            return Err(FrameError::Empty {
                seq,
                width: self.width,
                height: self.height,
            });
        }
        let format = self
            .pixel_format
            .get()
            .map_err(|_| FrameError::UnknownPixelFormat {
                seq,
                code: self.pixel_format.raw(),
            })?;
        let row = self.width as usize * format.bytes_per_pixel();
        let stride = self.stride_bytes as usize;
        if stride < row {
            return Err(FrameError::StrideTooShort { seq, stride, row });
        }
        if payload_len < self.payload_len() {
            return Err(FrameError::PayloadTooShort {
                seq,
                actual: payload_len,
                expected: self.payload_len(),
            });
        }
        Ok(())
    }

    /// Checks the frame's size against the size a consumer was configured for.
    ///
    /// # Errors
    /// [`FrameError::WrongSize`].
    pub fn expect_size(&self, width: u32, height: u32) -> Result<(), FrameError> {
        if self.width == width && self.height == height {
            Ok(())
        } else {
            Err(FrameError::WrongSize {
                seq: self.seq,
                width: self.width,
                height: self.height,
                expected_width: width,
                expected_height: height,
            })
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Detection

/// One fiducial marker seen in one frame.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("breadcrumb.MarkerObservation.v1")]
pub struct MarkerObservation {
    /// Marker id in its family.
    pub id: u32,
    /// The detector's decision margin (AprilTag: mean difference of the bits from the threshold);
    /// higher is more trustworthy.
    pub decision_margin: f32,
    /// The four corners in distorted image pixels, in the detector's order.
    pub corners_px: [[f64; 2]; 4],
    /// Position of the marker's centre in the camera frame, metres: the paper's `p`.
    pub position_camera_m: [f64; 3],
    /// Orientation of the marker in the camera frame, unit quaternion `[w, x, y, z]`
    /// (`camera_from_marker`).
    pub orientation_camera: [f64; 4],
}

/// When one stage of the loop took its input and when its output was complete, just before it
/// was published: nanoseconds of [`crate::monotonic_now_ns`]. Zeros: the stage has not run, or
/// its producer does not say.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("breadcrumb.StageSpan.v1")]
pub struct StageSpan {
    /// The stage took its input (received it; the detector: borrowed the newest frame). Taken
    /// as the input is read rather than at the wake-up, so that an input that arrives while
    /// the stage is busy with another does not start before it was published.
    pub received_ns: u64,
    /// The output was complete.
    pub done_ns: u64,
}

impl StageSpan {
    /// A span that began at `received_ns` and ends now.
    #[must_use]
    pub fn since(received_ns: u64) -> Self {
        Self {
            received_ns,
            done_ns: crate::monotonic_now_ns(),
        }
    }

    /// Whether the stage said when it ran.
    #[must_use]
    pub fn is_set(&self) -> bool {
        self.received_ns != 0 && self.done_ns >= self.received_ns
    }
}

/// Where a frame's time went in the localization loop: each stage's span, filled in as the
/// frame's data passes through detection, noise prediction and fusion, and carried on by each
/// message, so the receiver of a pose can tell the stages' work from the hops between them.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("breadcrumb.LoopTrace.v1")]
pub struct LoopTrace {
    /// Fiducial detection and PnP (`detector/observations`).
    pub detector: StageSpan,
    /// Noise prediction (`noise/covariances`).
    pub noise: StageSpan,
    /// Fusion (`fusion/pose`).
    pub fusion: StageSpan,
}

/// Every marker seen in one frame: the detector's output.
#[repr(C)]
#[derive(Debug, Clone, PartialEq, Default, ZeroCopySend)]
#[type_name("breadcrumb.MarkerObservations.v2")]
pub struct MarkerObservations {
    /// `seq` of the source frame.
    pub frame_seq: u64,
    /// `stamp_ns` of the source frame.
    pub source_stamp_ns: u64,
    /// When the detector ran on the frame (its span; the others are zeros).
    pub trace: LoopTrace,
    /// The markers, at most [`MAX_OBSERVATIONS`].
    pub observations: StaticVec<MarkerObservation, MAX_OBSERVATIONS>,
}

// ---------------------------------------------------------------------------------------------
// Noise prediction

crate::wire_enum! {
    /// Whether a predicted covariance may be fused.
    #[derive(Default)]
    pub enum Usability {
        /// Inside the noise model's domain: fuse it.
        #[default]
        Usable = 0,
        /// Outside the domain the noise model was fitted on: the prediction would be an
        /// extrapolation, so the marker is unusable.
        OutOfDomain = 1,
        /// The reading is not finite or lies behind the camera.
        InvalidReading = 2,
    }
}

/// The predicted covariance of one observation (Algorithm 3 of the paper).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("breadcrumb.PredictedCovariance.v1")]
pub struct PredictedCovariance {
    /// Marker id, equal to that of the observation at the same index.
    pub id: u32,
    /// Whether the prediction may be fused.
    pub usability: Code<Usability>,
    /// Largest eigenvalue `λ*`, m².
    pub lambda_max_m2: f64,
    /// `Σ(p)` in the camera frame, m² (row-major).
    pub covariance_camera_m2: Mat3,
    /// `C*(Σ)` of this marker alone (Eq. 1).
    pub certainty: f64,
}

/// Predicted covariances of every observation of one frame, in the observations' order.
#[repr(C)]
#[derive(Debug, Clone, PartialEq, Default, ZeroCopySend)]
#[type_name("breadcrumb.ObservationCovariances.v2")]
pub struct ObservationCovariances {
    /// `seq` of the source frame.
    pub frame_seq: u64,
    /// `stamp_ns` of the source frame.
    pub source_stamp_ns: u64,
    /// The observations' trace with the noise prediction's span added.
    pub trace: LoopTrace,
    /// One entry per observation, same order.
    pub entries: StaticVec<PredictedCovariance, MAX_OBSERVATIONS>,
}

// ---------------------------------------------------------------------------------------------
// Fusion

crate::wire_enum! {
    /// Outcome of one fusion.
    #[derive(Default)]
    pub enum FusionStatus {
        /// The estimate is valid.
        #[default]
        Ok = 0,
        /// No usable marker known to the map was in view: the estimate is empty.
        NoUsableMarkers = 1,
        /// An input covariance (or the fused one) was not symmetric positive definite.
        NotPositiveDefinite = 2,
        /// An input was NaN or infinite.
        NonFinite = 3,
        /// No vehicle attitude fresh enough to rotate the readings into the world frame.
        NoAttitude = 4,
    }
}

/// The fused position of the camera in the world: the fusion service's output.
#[repr(C)]
#[derive(Debug, Clone, PartialEq, Default, ZeroCopySend)]
#[type_name("breadcrumb.PoseEstimate.v2")]
pub struct PoseEstimate {
    /// `seq` of the source frame.
    pub frame_seq: u64,
    /// `stamp_ns` of the source frame.
    pub source_stamp_ns: u64,
    /// The covariances' trace with the fusion's span added.
    pub trace: LoopTrace,
    /// Whether the rest of the message is valid.
    pub status: Code<FusionStatus>,
    /// Camera position in the world frame, metres.
    pub position_world_m: [f64; 3],
    /// Its covariance in the world frame, m² (row-major).
    pub covariance_world_m2: Mat3,
    /// `C*` of the fused covariance (Eq. 1), with the configured α.
    pub certainty: f64,
    /// The markers fused.
    pub marker_ids: StaticVec<u32, MAX_OBSERVATIONS>,
}

// ---------------------------------------------------------------------------------------------
// Marker bookkeeping

/// World pose of a marker: the centre of its face, and its heading about the world z axis.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("breadcrumb.MarkerPose.v1")]
pub struct MarkerPose {
    /// World x, metres.
    pub x_m: f64,
    /// World y, metres.
    pub y_m: f64,
    /// World z (up), metres.
    pub z_m: f64,
    /// Heading about world z, radians.
    pub yaw_rad: f64,
}

impl MarkerPose {
    /// The position `[x, y, z]`, metres.
    #[must_use]
    pub const fn position_m(&self) -> [f64; 3] {
        [self.x_m, self.y_m, self.z_m]
    }
}

/// One marker of the map.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("breadcrumb.MarkerMapEntry.v2")]
pub struct MarkerMapEntry {
    /// Marker id.
    pub id: u32,
    /// True while the vehicle carries the marker: its pose is then not a landmark.
    pub in_gripper: Code<bool>,
    /// Last resting pose (where it will be again only after a put-down).
    pub pose: MarkerPose,
}

/// Where every marker is: the bookkeeping service's state, published on every change.
#[repr(C)]
#[derive(Debug, Clone, PartialEq, Default, ZeroCopySend)]
#[type_name("breadcrumb.MarkerMap.v3")]
pub struct MarkerMap {
    /// The store's identity, drawn when the store was made: a map of another epoch comes from
    /// a new store (reset, or recreated from the initial layout), whatever its version.
    pub epoch: u64,
    /// Incremented on every accepted change of the store; within one epoch a consumer compares
    /// it to refuse an old map.
    pub version: u64,
    /// When this version was made, ns of `CLOCK_MONOTONIC`.
    pub stamp_ns: u64,
    /// The markers, at most [`MAX_MAP_MARKERS`], ids unique.
    pub markers: StaticVec<MarkerMapEntry, MAX_MAP_MARKERS>,
}

impl MarkerMap {
    /// Whether a consumer holding `held` takes this map instead: when it holds none; within one
    /// store (epoch) when it is as new or newer; from another store when it was made as late or
    /// later (a reset store starts again at version 1, so a version seen before never pins the
    /// consumer, and an old store's map arriving late does not take the new one's place).
    #[must_use]
    pub fn supersedes(&self, held: Option<&Self>) -> bool {
        held.is_none_or(|old| {
            if self.epoch == old.epoch {
                self.version >= old.version
            } else {
                self.stamp_ns >= old.stamp_ns
            }
        })
    }

    /// The entry of marker `id`, if the map knows it.
    #[must_use]
    pub fn get(&self, id: u32) -> Option<&MarkerMapEntry> {
        self.markers.as_slice().iter().find(|m| m.id == id)
    }

    /// The entry of marker `id` usable as a landmark: known and not in the gripper.
    #[must_use]
    pub fn landmark(&self, id: u32) -> Option<&MarkerMapEntry> {
        self.get(id).filter(|m| m.in_gripper == false)
    }
}

crate::wire_enum! {
    /// What a [`MarkerRequest`] asks for.
    #[derive(Default)]
    pub enum MarkerOperation {
        /// The vehicle has taken the marker into its gripper.
        #[default]
        PickUp = 0,
        /// The vehicle has put the marker down at `pose`.
        PutDown = 1,
    }
}

/// A request to the bookkeeping service to change the marker map.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("breadcrumb.MarkerRequest.v1")]
pub struct MarkerRequest {
    /// Chosen by the client, echoed in the reply; a repeated id is answered from the journal
    /// without changing the map twice.
    pub request_id: u64,
    /// Pick-up or put-down.
    pub operation: Code<MarkerOperation>,
    /// The marker.
    pub marker_id: u32,
    /// Where it was put down (ignored for a pick-up).
    pub pose: MarkerPose,
}

crate::wire_enum! {
    /// How the bookkeeping service answered a [`MarkerRequest`].
    #[derive(Default)]
    pub enum MarkerReplyStatus {
        /// Done and persisted: `map_version` is the map that holds the change.
        #[default]
        Accepted = 0,
        /// The map has no marker of that id.
        UnknownMarker = 1,
        /// Pick-up of a marker already in the gripper.
        AlreadyInGripper = 2,
        /// Put-down of a marker not in the gripper.
        NotInGripper = 3,
        /// Pick-up while another marker is in the gripper.
        GripperBusy = 4,
        /// Put-down onto a place another marker rests on.
        PlaceOccupied = 5,
        /// Put-down pose not finite.
        InvalidPose = 6,
        /// The change could not be persisted, so it was not made.
        PersistFailed = 7,
        /// The request's operation code names no operation (a request that bypassed the
        /// boundary's check; the service refuses such requests before they reach the map).
        InvalidRequest = 8,
    }
}

/// The bookkeeping service's answer to a [`MarkerRequest`].
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("breadcrumb.MarkerReply.v1")]
pub struct MarkerReply {
    /// The request's id.
    pub request_id: u64,
    /// Outcome.
    pub status: Code<MarkerReplyStatus>,
    /// Version of the map after the request (unchanged unless accepted).
    pub map_version: u64,
}

// ---------------------------------------------------------------------------------------------
// Vehicle

/// The vehicle's attitude, from its AHRS (or the simulator's).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("breadcrumb.VehicleAttitude.v1")]
pub struct VehicleAttitude {
    /// Time of the measurement, ns of `CLOCK_MONOTONIC`.
    pub stamp_ns: u64,
    /// `world_from_vehicle` rotation, unit quaternion `[w, x, y, z]`.
    pub world_from_vehicle: [f64; 4],
}

impl Default for VehicleAttitude {
    fn default() -> Self {
        Self {
            stamp_ns: 0,
            world_from_vehicle: [1.0, 0.0, 0.0, 0.0],
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The simulated world

/// Most placed blocks a [`SimWorld`] carries.
pub const MAX_SIM_BLOCKS: usize = 4096;

/// A rigid pose in the world: position and `world_from_body` rotation.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("breadcrumb.WorldPose.v1")]
pub struct WorldPose {
    /// Position, world frame, metres.
    pub position_m: [f64; 3],
    /// `world_from_body`, unit quaternion `[w, x, y, z]`.
    pub orientation: [f64; 4],
}

impl Default for WorldPose {
    fn default() -> Self {
        Self {
            position_m: [0.0; 3],
            orientation: [1.0, 0.0, 0.0, 0.0],
        }
    }
}

/// The simulated world's ground truth: the vehicle, the markers as they really lie (or ride in
/// the gripper), and the placed blocks. Published by the simulator; the `sim` camera renders
/// from it, and tests and reports compare estimates against it.
#[repr(C)]
#[derive(Debug, Clone, PartialEq, Default, ZeroCopySend)]
#[type_name("breadcrumb.SimWorld.v2")]
pub struct SimWorld {
    /// When this state held, ns of `CLOCK_MONOTONIC`.
    pub stamp_ns: u64,
    /// Incremented whenever a marker or block changes (not when only the vehicle moves).
    pub version: u64,
    /// The vehicle (its body frame is the camera's mount: see the camera configuration).
    pub vehicle: WorldPose,
    /// Grid cell of the foundation and the blocks, metres.
    pub cell_size_m: f64,
    /// Side of the markers' black square, metres.
    pub marker_side_m: f64,
    /// Every marker: true pose; `in_gripper` while the vehicle carries it.
    pub markers: StaticVec<MarkerMapEntry, MAX_MAP_MARKERS>,
    /// Placed blocks, at most [`MAX_SIM_BLOCKS`].
    pub blocks: StaticVec<Slot, MAX_SIM_BLOCKS>,
}

/// The ground truth of one camera frame: the pose the `sim` camera rendered it from.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("breadcrumb.FrameTruth.v1")]
pub struct FrameTruth {
    /// The frame's sequence number.
    pub frame_seq: u64,
    /// The frame's stamp, ns of `CLOCK_MONOTONIC`.
    pub source_stamp_ns: u64,
    /// The camera's pose in the world when the frame was taken (`world_from_camera`).
    pub camera: WorldPose,
    /// The vehicle's pose then.
    pub vehicle: WorldPose,
    /// The [`SimWorld::version`] rendered.
    pub world_version: u64,
}

// ---------------------------------------------------------------------------------------------
// Vehicle control and manipulation

/// Where the vehicle's position controller should take it.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("breadcrumb.VehicleSetpoint.v1")]
pub struct VehicleSetpoint {
    /// When it was commanded, ns of `CLOCK_MONOTONIC`.
    pub stamp_ns: u64,
    /// Target position, world frame, metres.
    pub position_m: [f64; 3],
    /// Target heading about world z, radians.
    pub yaw_rad: f64,
    /// Speed limit on the way, m/s.
    pub max_speed_m_s: f64,
}

crate::wire_enum! {
    /// The link to the vehicle's autopilot ([`VehicleStatus::link`]).
    #[derive(Default)]
    pub enum VehicleLink {
        /// No heartbeat from the autopilot yet.
        #[default]
        Waiting = 0,
        /// The autopilot's heartbeats arrive.
        Up = 1,
        /// Its heartbeat stopped: none for longer than the link's limit.
        Lost = 2,
        /// The endpoint failed (`reason` names it); the link tries it again.
        Failed = 3,
    }
}

/// The vehicle as its driver sees it (the MAVLink link, `breadcrumb-mavlink`): published on
/// every change and once a second.
#[repr(C)]
#[derive(Debug, Clone, PartialEq, Default, ZeroCopySend)]
#[type_name("breadcrumb.VehicleStatus.v2")]
pub struct VehicleStatus {
    /// ns of `CLOCK_MONOTONIC`.
    pub stamp_ns: u64,
    /// The link's state.
    pub link: Code<VehicleLink>,
    /// The autopilot is armed.
    pub armed: Code<bool>,
    /// The autopilot is in the mode the link drives it in (ArduSub's GUIDED).
    pub guided: Code<bool>,
    /// The pilot took over: a mode change the link did not ask for, or an RC override. The
    /// mission pauses and nothing takes the vehicle back by itself.
    pub pilot_override: Code<bool>,
    /// The autopilot's custom mode (ArduSub's mode number).
    pub mode: u32,
    /// Age of the autopilot's last heartbeat, ms (`u64::MAX`: none yet).
    pub heartbeat_age_ms: u64,
    /// MAVLink messages sent to the autopilot so far.
    pub sent: u64,
    /// MAVLink messages received from it so far.
    pub received: u64,
    /// Frames from the autopilot lost so far: missing from its sequence numbers (a checksum
    /// that failed on a noisy line, a saturated link) or refused by the parser.
    pub lost: u64,
    /// The vehicle's depth below the surface the autopilot reports, metres, positive down
    /// (ArduSub's `VFR_HUD.alt`, negated); NaN before the first report.
    pub depth_m: f64,
    /// What is wrong, empty otherwise.
    pub reason: StaticString<REASON_CAPACITY>,
}

crate::wire_enum! {
    /// What the manipulator is asked to do.
    #[derive(Default)]
    pub enum ManipulatorOperation {
        /// Pick up the marker resting at `slot`.
        #[default]
        PickUpMarker = 0,
        /// Put the carried marker down at `slot` (on the foundation or a block top).
        PutDownMarker = 1,
        /// Place a block into `slot`.
        PlaceBlock = 2,
    }
}

/// A manipulator command. Commands are idempotent by `command_id`: the same id sent again
/// (after a restart) is answered [`ManipulatorStatus::AlreadyDone`] and not done twice.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("breadcrumb.ManipulatorCommand.v1")]
pub struct ManipulatorCommand {
    /// Unique per physical act (the mission derives it from the plan and the action).
    pub command_id: u64,
    /// What to do.
    pub operation: Code<ManipulatorOperation>,
    /// The marker (marker operations).
    pub marker_id: u32,
    /// Where.
    pub slot: Slot,
}

crate::wire_enum! {
    /// Outcome of a [`ManipulatorCommand`].
    #[derive(Default)]
    pub enum ManipulatorStatus {
        /// Done.
        #[default]
        Done = 0,
        /// This command id was done before; nothing was done now.
        AlreadyDone = 1,
        /// The vehicle is not over the slot (farther than half a cell, or not above it).
        OutOfReach = 2,
        /// No such marker at the slot.
        NothingThere = 3,
        /// The slot is taken (a block, or a marker where a block goes).
        Occupied = 4,
        /// The slot has nothing under it.
        Unsupported = 5,
        /// Already carrying a marker.
        GripperBusy = 6,
        /// Not carrying that marker.
        GripperEmpty = 7,
        /// The vehicle refused it: it did not act (its driver says why: an autopilot's
        /// COMMAND_ACK other than accepted, or a pilot who has the vehicle).
        Refused = 8,
        /// The vehicle did not answer (no acknowledgement after the driver's attempts):
        /// whether it acted is not known.
        NoAnswer = 9,
    }
}

/// Reply to a [`ManipulatorCommand`].
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("breadcrumb.ManipulatorReply.v3")]
pub struct ManipulatorReply {
    /// The command answered.
    pub command_id: u64,
    /// Its outcome.
    pub status: Code<ManipulatorStatus>,
}

// ---------------------------------------------------------------------------------------------
// Plans and missions

/// A grid slot `[i, j, k]`: the cube `[i c, (i+1) c] x [j c, (j+1) c] x [k c, (k+1) c]` for a
/// cell size `c`; `k` is the layer, 0 on the foundation.
pub type Slot = [i32; 3];

crate::wire_enum! {
    /// Kind of a [`PlanAction`].
    #[derive(Default)]
    pub enum PlanActionKind {
        /// Pick `marker` up at `from` and put it down at `to`.
        #[default]
        MoveMarker = 0,
        /// Place a block into `to`.
        PlaceBlock = 1,
    }
}

/// One step of an assembly plan (the paper's `MoveMarker` and `PlaceBlock`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("breadcrumb.PlanAction.v1")]
pub struct PlanAction {
    /// Position in the plan, from 0.
    pub index: u32,
    /// What to do.
    pub kind: Code<PlanActionKind>,
    /// The marker moved (`MoveMarker` only).
    pub marker_id: u32,
    /// Where the marker rests before the move (`MoveMarker` only).
    pub from: Slot,
    /// Where the marker goes, or the slot the block fills.
    pub to: Slot,
}

/// The user header of a plan; its actions travel as the sample's `[PlanAction]` payload.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("breadcrumb.PlanHeader.v1")]
pub struct PlanHeader {
    /// Identifies the plan; progress is persisted against it.
    pub plan_id: u64,
    /// When the plan was made, ns of `CLOCK_MONOTONIC`.
    pub stamp_ns: u64,
    /// Grid cell side, metres.
    pub cell_size_m: f64,
    /// Coverage radius the plan was made for, metres.
    pub coverage_radius_m: f64,
    /// Number of actions in the payload.
    pub action_count: u32,
}

crate::wire_enum! {
    /// What the mission service is doing.
    #[derive(Default)]
    pub enum MissionState {
        /// No plan.
        #[default]
        Idle = 0,
        /// Flying to the site of the next action.
        Flying = 1,
        /// Holding position: the pose is older than the age limit (or there is none).
        HoldingStalePose = 2,
        /// Holding position: the pose's certainty is below the requirement.
        HoldingLowCertainty = 3,
        /// Placing a block or moving a marker.
        Acting = 4,
        /// Every action done.
        Done = 5,
        /// Stopped on an error named in `reason`.
        Failed = 6,
        /// Paused by the operator (`breadcrumb mission pause`) or because the pilot took over
        /// the vehicle; holding position until `resume`.
        Paused = 7,
        /// Holding: the vehicle's link is not there (no heartbeat) or does not drive the vehicle
        /// (`reason` says why).
        HoldingVehicle = 8,
        /// Ended by the operator (`breadcrumb mission abort`) or by the safe action after a long
        /// hold; the marker map says where every marker is.
        Aborted = 9,
    }
}

crate::wire_enum! {
    /// An operator's command to the mission.
    #[derive(Default)]
    pub enum MissionCommand {
        /// Hold position until `Resume`.
        #[default]
        Pause = 0,
        /// Go on (after a pause, or hand the vehicle back to the link after the pilot took it).
        Resume = 1,
        /// End the mission where it stands.
        Abort = 2,
    }
}

/// An operator's command (`breadcrumb mission pause|resume|abort`), acknowledged by the
/// mission's status ([`MissionStatus::acknowledged`]).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("breadcrumb.MissionControl.v1")]
pub struct MissionControl {
    /// Unique per command; the status echoes it once it is carried out.
    pub command_id: u64,
    /// ns of `CLOCK_MONOTONIC` when it was given.
    pub stamp_ns: u64,
    /// What to do.
    pub command: Code<MissionCommand>,
}

/// Progress of the mission, published on every change.
#[repr(C)]
#[derive(Debug, Clone, PartialEq, Default, ZeroCopySend)]
#[type_name("breadcrumb.MissionStatus.v2")]
pub struct MissionStatus {
    /// ns of `CLOCK_MONOTONIC`.
    pub stamp_ns: u64,
    /// The plan being executed.
    pub plan_id: u64,
    /// Current state.
    pub state: Code<MissionState>,
    /// Index of the next action to execute.
    pub next_action: u32,
    /// Actions in the plan.
    pub actions_total: u32,
    /// Blocks placed so far.
    pub blocks_placed: u32,
    /// Marker moves done so far.
    pub markers_moved: u32,
    /// `C*` of the latest pose used.
    pub certainty: f64,
    /// `C*` the next action needs.
    pub required_certainty: f64,
    /// Why the mission holds or failed, empty otherwise.
    pub reason: StaticString<REASON_CAPACITY>,
    /// The last operator command carried out ([`MissionControl::command_id`]; 0: none).
    pub acknowledged: u64,
}

/// A request to the planner service: a structure (its blocks and the markers' start slots) and
/// the planning parameters.
#[repr(C)]
#[derive(Debug, Clone, PartialEq, Default, ZeroCopySend)]
#[type_name("breadcrumb.PlanRequest.v2")]
pub struct PlanRequest {
    /// Echoed in the reply.
    pub request_id: u64,
    /// Grid cell, metres.
    pub cell_size_m: f64,
    /// Coverage radius `r`, metres.
    pub coverage_radius_m: f64,
    /// Seed of k-means.
    pub seed: u64,
    /// Refine the marker destinations by the cone program.
    pub refine: Code<bool>,
    /// The structure's slots, at most [`MAX_SIM_BLOCKS`].
    pub blocks: StaticVec<Slot, MAX_SIM_BLOCKS>,
    /// The markers' start slots (marker `i` starts at `markers[i]`).
    pub markers: StaticVec<Slot, MAX_MAP_MARKERS>,
}

crate::wire_enum! {
    /// Outcome of a [`PlanRequest`].
    #[derive(Default)]
    pub enum PlanReplyStatus {
        /// Planned: the plan is on the plan topic with this `plan_id`.
        #[default]
        Planned = 0,
        /// The structure or parameters are invalid (see `reason`).
        Invalid = 1,
        /// No plan exists (see `reason`: stranded markers, starts too far apart, ...).
        Unplannable = 2,
    }
}

/// Reply to a [`PlanRequest`].
#[repr(C)]
#[derive(Debug, Clone, PartialEq, Default, ZeroCopySend)]
#[type_name("breadcrumb.PlanReply.v1")]
pub struct PlanReply {
    /// The request answered.
    pub request_id: u64,
    /// Outcome.
    pub status: Code<PlanReplyStatus>,
    /// The plan's id on the plan topic (when planned).
    pub plan_id: u64,
    /// Actions of the plan.
    pub action_count: u32,
    /// Why not, when not planned.
    pub reason: StaticString<PLAN_ERROR_CAPACITY>,
}

// ---------------------------------------------------------------------------------------------
// Node health (every node, through the runtime)

/// Most inputs a [`NodeHealth`] reports on.
pub const MAX_HEALTH_INPUTS: usize = 8;
/// Capacity of a service or topic name in a [`NodeHealth`], bytes.
pub const NAME_CAPACITY: usize = 64;

crate::wire_enum! {
    /// What a node is doing ([`NodeHealth::state`]).
    #[derive(Default)]
    pub enum NodeState {
        /// Ports open, working.
        #[default]
        Running = 0,
        /// Working but holding back on purpose (the reason says why: a stale input, say).
        Holding = 1,
        /// Stopping on an error (the reason names it); the last health sample before the exit.
        Failed = 2,
        /// Stopping on SIGINT / SIGTERM.
        Stopping = 3,
    }
}

impl NodeState {
    /// Lower-case name, as `breadcrumb status` prints it.
    #[must_use]
    pub const fn name(self) -> &'static str {
        match self {
            Self::Running => "running",
            Self::Holding => "holding",
            Self::Failed => "failed",
            Self::Stopping => "stopping",
        }
    }
}

/// One input's counters in a [`NodeHealth`].
#[repr(C)]
#[derive(Debug, Clone, PartialEq, Default, ZeroCopySend)]
#[type_name("breadcrumb.InputHealth.v2")]
pub struct InputHealth {
    /// The topic, inside the namespace (`detector/observations`).
    pub topic: StaticString<NAME_CAPACITY>,
    /// Samples taken from it since the start.
    pub received: u64,
    /// Samples the node did not use: skipped by a latest-only input, refused by the service
    /// (stale, out of order), or invalid.
    pub dropped: u64,
    /// Of those, samples refused at the boundary as invalid ([`crate::wire::Validate`]).
    pub invalid: u64,
    /// Why the last invalid one was refused, with the peer that sent it; empty before the first.
    pub last_invalid: StaticString<REASON_CAPACITY>,
    /// `CLOCK_MONOTONIC` ns of the last sample taken, 0 before the first.
    pub last_ns: u64,
}

/// A node's heartbeat, published by the runtime once a second and on every change of state.
#[repr(C)]
#[derive(Debug, Clone, PartialEq, Default, ZeroCopySend)]
#[type_name("breadcrumb.NodeHealth.v2")]
pub struct NodeHealth {
    /// ns of `CLOCK_MONOTONIC`.
    pub stamp_ns: u64,
    /// The service (its iceoryx2 node name).
    pub service: StaticString<NAME_CAPACITY>,
    /// Its process id.
    pub pid: u32,
    /// What it is doing.
    pub state: Code<NodeState>,
    /// Heartbeats sent before this one.
    pub sequence: u64,
    /// Wake-ups handled since the start.
    pub wakeups: u64,
    /// Samples published since the start, every output together.
    pub published: u64,
    /// Warnings logged since the start (throttled ones included).
    pub warnings: u64,
    /// Why it holds or failed; empty while running.
    pub reason: StaticString<REASON_CAPACITY>,
    /// Its inputs, in the order declared (at most [`MAX_HEALTH_INPUTS`]).
    pub inputs: StaticVec<InputHealth, MAX_HEALTH_INPUTS>,
}

// ---------------------------------------------------------------------------------------------
// The journal of request-response traffic (every server, through the runtime)

crate::wire_enum! {
    /// What a [`JournalHeader`]'s entry holds.
    #[derive(Default)]
    pub enum JournalKind {
        /// A request the server took (it passed the checks).
        #[default]
        Request = 0,
        /// The reply the server sent to one.
        Reply = 1,
    }
}

/// The user header of a journal entry: one request a server took or one reply it sent, the
/// payload's bytes (as they lay in shared memory, padding zeroed) the sample's `[u8]`. A third
/// process (a recorder) cannot see a request-response service; the node runtime publishes its
/// servers' traffic here.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("breadcrumb.JournalHeader.v1")]
pub struct JournalHeader {
    /// When the server took the request or sent the reply, ns of `CLOCK_MONOTONIC`.
    pub stamp_ns: u64,
    /// Entries this node journaled before this one.
    pub sequence: u64,
    /// A reply's request: that request's `sequence` (a request's own).
    pub request_sequence: u64,
    /// The serving node.
    pub service: StaticString<NAME_CAPACITY>,
    /// The request-response topic, inside the namespace (`bookkeeping/marker_requests`).
    pub topic: StaticString<NAME_CAPACITY>,
    /// The payload's versioned type name (the request's or the reply's).
    pub type_name: StaticString<NAME_CAPACITY>,
    /// Request or reply.
    pub kind: Code<JournalKind>,
    /// Bytes of the payload.
    pub payload_len: u32,
}

/// `text` as a [`StaticString`] of capacity `N`: the one rule by which every service puts free
/// text on the wire. iceoryx2's strings hold ASCII without NUL only, so a few common symbols are
/// spelled in ASCII (`±` as `+/-`, `≤` as `<=`, `—` as `-`, ...), any other character becomes
/// `?` and NUL a space; a text longer than `N` is cut, ending in `...`.
#[must_use]
pub fn wire_text<const N: usize>(text: &str) -> StaticString<N> {
    let mut ascii = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '\0' => ascii.push(' '),
            c if c.is_ascii() => ascii.push(c),
            '±' => ascii.push_str("+/-"),
            '≤' => ascii.push_str("<="),
            '≥' => ascii.push_str(">="),
            '×' => ascii.push('x'),
            '²' => ascii.push_str("^2"),
            '…' => ascii.push_str("..."),
            '–' | '—' | '−' => ascii.push('-'),
            _ => ascii.push('?'),
        }
        if ascii.len() > N {
            break;
        }
    }
    if ascii.len() > N {
        // All ASCII, so every byte index is a character boundary.
        ascii.truncate(N.saturating_sub(3));
        ascii.push_str(&"..."[..N.min(3)]);
    }
    let mut out = StaticString::new();
    // ASCII without NUL, at most N bytes: always accepted.
    let pushed = out.push_bytes(ascii.as_bytes());
    debug_assert!(
        pushed.is_ok(),
        "wire_text made text iceoryx2 refuses: {ascii:?}"
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wire_text_is_ascii_and_cut_to_the_capacity() {
        const N: usize = PLAN_ERROR_CAPACITY;
        let r = wire_text::<N>("slot within ±5, k ≥ 0 — ok").to_string();
        assert_eq!(r, "slot within +/-5, k >= 0 - ok");
        let long = "é".repeat(N) + "tail";
        let r = wire_text::<N>(&long).to_string();
        assert_eq!(r.len(), N);
        assert!(r.ends_with("...") && r.starts_with("???"), "{r}");
        assert_eq!(wire_text::<N>("a\0b").to_string(), "a b");
        // Short non-ASCII text is kept (iceoryx2 would refuse it whole).
        assert_eq!(wire_text::<8>("10 µm").to_string(), "10 ?m");
        assert_eq!(wire_text::<4>("abcdef").to_string(), "a...");
    }
}
