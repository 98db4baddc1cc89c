//! Views: what a person looks at while the vehicle builds, made from the loop's own messages in
//! Foxglove's well-known schemas, so a recording opens as a picture in Foxglove (or any MCAP
//! reader that knows them) and the live server ([`breadcrumb-live`](../breadcrumb_live)) shows
//! the same.
//!
//! [`Views::take`] is fed each message of the graph as the recorder's taps hand it out (its
//! bytes as they lie in shared memory, already checked at the boundary) and returns the view
//! messages it makes of it, each for one of [`channels`]:
//!
//! | channel | schema | made from |
//! | --- | --- | --- |
//! | [`CAMERA`] | `foxglove.CompressedImage` (JPEG, [`image`]) | `camera/frames`, at most one per [`Settings::image_period_ns`] |
//! | [`TAGS`] | `foxglove.ImageAnnotations` | `detector/observations`: each tag's outline and id |
//! | [`SCENE`] | `foxglove.SceneUpdate` | the marker map, the plan and the mission's progress (or the simulator's world): foundation, placed blocks, markers, the plan's next steps |
//! | [`VEHICLE`] | `foxglove.SceneUpdate` | `fusion/pose` with the attitude: the vehicle and the fused position's 3-sigma covariance ellipsoid |
//! | [`TF`] | `foxglove.FrameTransforms` | `fusion/pose` (`world` to `vehicle`, `vehicle` to `camera`), `camera/frame_truth` (`world` to `camera_truth`) |
//! | [`LOOP`] | JSON ([`LOOP_SCHEMA`]) | `fusion/pose`: C*, markers in view and fused, the loop's latency |
//! | [`MISSION`] | JSON ([`MISSION_SCHEMA`]) | `mission/status`: the step, the state, C* against the required |
//!
//! Plot values are JSON because Foxglove has no well-known schema for a number; its Plot
//! panel reads any field of a JSON message (`/view/loop.certainty`).
//!
//! Times: a view message's `timestamp` is its source message's own monotonic stamp, as every
//! channel of a recording's (the file's `clock` metadata maps them to wall-clock time), so views
//! and raw channels line up on one timeline. Its log time is that stamp too, except that a
//! channel's log times never go back: a view made of a message older than the channel's latest
//! is logged at the latest's time.

pub mod image;
mod scene;
pub mod worker;

use std::borrow::Cow;

use breadcrumb_interfaces::messages::{
    FrameHeader, FrameTruth, FusionStatus, MarkerMap, MarkerObservations, MissionStatus,
    PlanAction, PlanHeader, PoseEstimate, SimWorld, VehicleAttitude,
};
use breadcrumb_interfaces::wire::{Invalid, Validate, checked_from_bytes};
use breadcrumb_interfaces::{monotonic_now_ns, topics};
use foxglove::Encode;
use foxglove::schemas::{
    Color, CompressedImage, FrameTransform, FrameTransforms, ImageAnnotations, Point2,
    PointsAnnotation, Quaternion, SceneUpdate, TextAnnotation, Timestamp, Vector3,
};
use iceoryx2::prelude::ZeroCopySend;
use iceoryx2_bb_container::string::String as _;
use iceoryx2_bb_container::vector::Vector as _;
use serde_json::json;

/// The camera frame, compressed.
pub const CAMERA: &str = "/view/camera";
/// The detected tags, drawn over [`CAMERA`].
pub const TAGS: &str = "/view/tags";
/// The structure, the markers and the plan's next steps, in the `world` frame.
pub const SCENE: &str = "/view/scene";
/// The vehicle and its fused position's covariance ellipsoid, in the `world` frame.
pub const VEHICLE: &str = "/view/vehicle";
/// The frame transforms.
pub const TF: &str = "/view/tf";
/// The loop's plot values, one message a pose.
pub const LOOP: &str = "/view/loop";
/// The mission's plot values, one message a status.
pub const MISSION: &str = "/view/mission";

/// The name of [`LOOP`]'s JSON schema.
pub const LOOP_SCHEMA: &str = "breadcrumb.view.Loop";
/// The name of [`MISSION`]'s JSON schema.
pub const MISSION_SCHEMA: &str = "breadcrumb.view.Mission";

/// The fixed frame every scene entity and transform hangs from.
pub const WORLD_FRAME: &str = "world";

/// One view channel: its topic and how its messages are written.
#[derive(Debug, Clone)]
pub struct ViewChannel {
    /// The topic ([`CAMERA`], ...).
    pub topic: &'static str,
    /// The schema's name (`foxglove.CompressedImage`).
    pub schema_name: String,
    /// How the schema is written: `protobuf` (a `FileDescriptorSet`) or `jsonschema`.
    pub schema_encoding: String,
    /// The schema.
    pub schema_data: Cow<'static, [u8]>,
    /// How a message is written: `protobuf` or `json`.
    pub message_encoding: &'static str,
}

fn protobuf<T: Encode>(topic: &'static str) -> ViewChannel {
    let schema = T::get_schema().expect("Foxglove's well-known types have a schema");
    ViewChannel {
        topic,
        schema_name: schema.name,
        schema_encoding: schema.encoding,
        schema_data: schema.data,
        message_encoding: "protobuf",
    }
}

fn json_schema(topic: &'static str, name: &str, properties: &serde_json::Value) -> ViewChannel {
    let schema = json!({"title": name, "type": "object", "properties": properties});
    ViewChannel {
        topic,
        schema_name: name.to_owned(),
        schema_encoding: "jsonschema".to_owned(),
        schema_data: Cow::Owned(schema.to_string().into_bytes()),
        message_encoding: "json",
    }
}

/// Every view channel; a [`ViewMessage::channel`] is an index into it.
#[must_use]
pub fn channels() -> Vec<ViewChannel> {
    let number = json!({"type": ["number", "null"]});
    let count = json!({"type": "integer"});
    let text = json!({"type": "string"});
    vec![
        protobuf::<CompressedImage>(CAMERA),
        protobuf::<ImageAnnotations>(TAGS),
        protobuf::<SceneUpdate>(SCENE),
        protobuf::<SceneUpdate>(VEHICLE),
        protobuf::<FrameTransforms>(TF),
        json_schema(
            LOOP,
            LOOP_SCHEMA,
            &json!({
                "frame_seq": count, "status": text,
                "certainty": number, "markers_in_view": count, "markers_fused": count,
                "latency_ms": number, "sigma_mm": number,
            }),
        ),
        json_schema(
            MISSION,
            MISSION_SCHEMA,
            &json!({
                "state": text, "step": count, "steps": count, "blocks_placed": count,
                "markers_moved": count, "certainty": number, "required_certainty": number,
                "reason": text,
            }),
        ),
    ]
}

/// The index of `topic` in [`channels`].
fn index_of(topic: &str) -> usize {
    const ORDER: [&str; 7] = [CAMERA, TAGS, SCENE, VEHICLE, TF, LOOP, MISSION];
    ORDER
        .iter()
        .position(|t| *t == topic)
        .expect("a view channel")
}

/// One view message.
#[derive(Debug, Clone)]
pub struct ViewMessage {
    /// Its channel, an index into [`channels`].
    pub channel: usize,
    /// Its log time: the source message's monotonic stamp, ns.
    pub log_time_ns: u64,
    /// Its bytes, in the channel's message encoding.
    pub data: Vec<u8>,
}

/// How the views are made.
#[derive(Debug, Clone, Copy)]
pub struct Settings {
    /// At most one [`CAMERA`] image in this long (by this machine's clock, not the frames'
    /// stamps, which a peer sets), ns: encoding is the views' one real cost.
    pub image_period_ns: u64,
    /// JPEG quality, 0 to 100.
    pub jpeg_quality: i32,
    /// At most one [`SCENE`] in this long, ns: a change within it is drawn when it is up (a
    /// scene holds up to thousands of blocks).
    pub scene_period_ns: u64,
    /// Where the camera sits on the vehicle (the `vehicle` to `camera` transform).
    pub mount: breadcrumb_camera_model::CameraMount,
}

impl Default for Settings {
    /// Five images a second at quality 80, ten scenes, the downward mount.
    fn default() -> Self {
        Self {
            image_period_ns: 200_000_000,
            jpeg_quality: image::JPEG_QUALITY,
            scene_period_ns: 100_000_000,
            mount: breadcrumb_camera_model::CameraMount::downward(),
        }
    }
}

/// Why a message gave no view.
#[derive(Debug, thiserror::Error)]
pub enum ViewError {
    /// Its bytes are not a message of the topic's type (the boundary should have refused it).
    #[error("{topic}: not a message of its type: {why}")]
    Decode {
        /// The topic.
        topic: String,
        /// What is wrong.
        why: String,
    },
    /// The frame could not be encoded.
    #[error(transparent)]
    Image(#[from] image::EncodeError),
}

/// What the encoder of [`CAMERA`] images has cost so far.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ImageCost {
    /// Images encoded.
    pub images: u64,
    /// Time spent encoding them, s.
    pub seconds: f64,
    /// Their bytes, and the frames' bytes.
    pub jpeg_bytes: u64,
    /// The frames' pixel bytes.
    pub raw_bytes: u64,
}

/// The views' state: the latest of each message a view is made of.
#[derive(Default)]
pub struct Views {
    settings: Settings,
    attitude: Option<VehicleAttitude>,
    in_view: Option<(u64, usize)>,
    scene: scene::Scene,
    cost: ImageCost,
    /// Each channel's latest log time.
    last_log: [u64; 7],
    /// When the last image was encoded (or failed to be), this machine's clock.
    last_image_at: Option<u64>,
    /// The newest stamp of a change the scene has not drawn yet.
    scene_pending: Option<u64>,
    /// When the last scene was drawn, this machine's clock.
    last_scene_at: Option<u64>,
}

fn decode<P: ZeroCopySend + Validate>(topic: &str, bytes: &[u8]) -> Result<P, ViewError> {
    checked_from_bytes::<P>(bytes).map_err(|e| decode_error(topic, &e))
}

fn decode_error(topic: &str, e: &Invalid) -> ViewError {
    ViewError::Decode {
        topic: topic.to_owned(),
        why: e.to_string(),
    }
}

/// A slice message's header and the bytes after it.
fn split<'a, H: ZeroCopySend + Validate>(
    topic: &str,
    bytes: &'a [u8],
) -> Result<(H, &'a [u8]), ViewError> {
    let n = size_of::<H>();
    if bytes.len() < n {
        return Err(ViewError::Decode {
            topic: topic.to_owned(),
            why: format!("{} bytes, shorter than its header's {n}", bytes.len()),
        });
    }
    Ok((decode::<H>(topic, &bytes[..n])?, &bytes[n..]))
}

/// A protobuf message's bytes.
fn encoded(m: &impl Encode) -> Vec<u8> {
    let mut out = Vec::new();
    m.encode(&mut out)
        .expect("a Vec grows to whatever a message needs");
    out
}

/// `ns` of the monotonic clock as a protobuf timestamp.
#[must_use]
pub fn timestamp(ns: u64) -> Timestamp {
    Timestamp::new(
        u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX),
        u32::try_from(ns % 1_000_000_000).unwrap_or(0),
    )
}

/// A `[w, x, y, z]` unit quaternion in Foxglove's order.
#[must_use]
pub fn quaternion(q: [f64; 4]) -> Quaternion {
    Quaternion {
        x: q[1],
        y: q[2],
        z: q[3],
        w: q[0],
    }
}

/// An RGBA colour.
pub(crate) const fn color(r: f64, g: f64, b: f64, a: f64) -> Color {
    Color { r, g, b, a }
}

impl Views {
    /// Views made with `settings`.
    #[must_use]
    pub fn new(settings: Settings) -> Self {
        Self {
            settings,
            ..Self::default()
        }
    }

    /// Draws the whole scene again with the next message (a recording's new part starts with
    /// it).
    pub fn redraw(&mut self) {
        let scene = index_of(SCENE);
        if self.last_log[scene] > 0 {
            self.scene_pending = Some(self.last_log[scene]);
            self.last_scene_at = None;
        }
    }

    /// What the images have cost so far.
    #[must_use]
    pub fn image_cost(&self) -> ImageCost {
        self.cost
    }

    /// The topics a view is made from (a live server subscribes to these only).
    #[must_use]
    pub fn sources() -> [&'static str; 9] {
        [
            topics::FRAMES.name,
            topics::OBSERVATIONS.name,
            topics::POSE.name,
            topics::ATTITUDE.name,
            topics::FRAME_TRUTH.name,
            topics::MARKER_MAP.name,
            topics::PLAN.name,
            topics::MISSION_STATUS.name,
            topics::SIM_WORLD.name,
        ]
    }

    /// The view messages made of one message of `topic` (its bytes as a tap hands them out);
    /// none for a topic no view is made from.
    ///
    /// # Errors
    /// [`ViewError`]: the bytes are not of the topic's type, or a frame would not encode.
    pub fn take(&mut self, topic: &str, bytes: &[u8]) -> Result<Vec<ViewMessage>, ViewError> {
        let mut out = Vec::new();
        if topic == topics::FRAMES.name {
            let (header, pixels) = split::<FrameHeader>(topic, bytes)?;
            self.frame(&header, pixels, &mut out)?;
        } else if topic == topics::OBSERVATIONS.name {
            let o = decode::<MarkerObservations>(topic, bytes)?;
            self.in_view = Some((o.frame_seq, o.observations.len()));
            out.push(tags(&o));
        } else if topic == topics::POSE.name {
            let pose = decode::<PoseEstimate>(topic, bytes)?;
            self.pose(&pose, &mut out);
        } else if topic == topics::ATTITUDE.name {
            self.attitude = Some(decode::<VehicleAttitude>(topic, bytes)?);
        } else if topic == topics::FRAME_TRUTH.name {
            let truth = decode::<FrameTruth>(topic, bytes)?;
            out.push(transforms(
                truth.source_stamp_ns,
                vec![transform(
                    truth.source_stamp_ns,
                    WORLD_FRAME,
                    "camera_truth",
                    truth.camera.position_m,
                    truth.camera.orientation,
                )],
            ));
        } else if topic == topics::MARKER_MAP.name {
            let map = decode::<MarkerMap>(topic, bytes)?;
            self.scene_pending = Some(map.stamp_ns);
            self.scene.map = Some(map);
        } else if topic == topics::PLAN.name {
            let (header, rest) = split::<PlanHeader>(topic, bytes)?;
            let actions = rest
                .chunks_exact(size_of::<PlanAction>())
                .map(|c| decode::<PlanAction>(topic, c))
                .collect::<Result<Vec<_>, _>>()?;
            self.scene_pending = Some(header.stamp_ns);
            self.scene.plan = Some((header, actions));
        } else if topic == topics::MISSION_STATUS.name {
            let status = decode::<MissionStatus>(topic, bytes)?;
            out.push(mission_values(&status));
            self.scene_pending = Some(status.stamp_ns);
            self.scene.mission = Some(status);
        } else if topic == topics::SIM_WORLD.name {
            let world = decode::<SimWorld>(topic, bytes)?;
            // The simulator publishes as the vehicle moves; the scene changes with its version.
            let changed = self
                .scene
                .world
                .as_ref()
                .is_none_or(|w| w.version != world.version);
            if changed {
                self.scene_pending = Some(world.stamp_ns);
            }
            self.scene.world = Some(Box::new(world));
        }
        let now = monotonic_now_ns();
        if let Some(stamp) = self.scene_pending {
            let due = self
                .last_scene_at
                .is_none_or(|t| now.saturating_sub(t) >= self.settings.scene_period_ns);
            if due {
                out.push(self.scene.update(stamp));
                self.scene_pending = None;
                self.last_scene_at = Some(now);
            }
        }
        // A channel's log times never go back, though its sources' stamps may (a transform
        // of a pose arrives after the truth of a later frame; the marker map's stamp is when
        // its version was made): a view made of a late message is logged when the channel's
        // latest one was. The `timestamp` inside stays the source's own.
        // A stamp from the future (a peer's clock) is logged now: one cannot pin a channel.
        for m in &mut out {
            let last = &mut self.last_log[m.channel];
            m.log_time_ns = m.log_time_ns.min(now).max(*last);
            *last = m.log_time_ns;
        }
        Ok(out)
    }

    fn frame(
        &mut self,
        header: &FrameHeader,
        pixels: &[u8],
        out: &mut Vec<ViewMessage>,
    ) -> Result<(), ViewError> {
        let stamp = header.stamp_ns;
        let now = monotonic_now_ns();
        if self
            .last_image_at
            .is_some_and(|t| now.saturating_sub(t) < self.settings.image_period_ns)
        {
            return Ok(());
        }
        // A frame that fails to encode waits its period too.
        self.last_image_at = Some(now);
        let t0 = std::time::Instant::now();
        let jpeg = image::jpeg(header, pixels, self.settings.jpeg_quality)?;
        self.cost.images += 1;
        self.cost.seconds += t0.elapsed().as_secs_f64();
        self.cost.jpeg_bytes += jpeg.len() as u64;
        self.cost.raw_bytes += header.payload_len() as u64;
        out.push(ViewMessage {
            channel: index_of(CAMERA),
            log_time_ns: stamp,
            data: encoded(&CompressedImage {
                timestamp: Some(timestamp(stamp)),
                frame_id: "camera".to_owned(),
                data: jpeg.into(),
                format: "jpeg".to_owned(),
            }),
        });
        Ok(())
    }

    fn pose(&mut self, pose: &PoseEstimate, out: &mut Vec<ViewMessage>) {
        let stamp = pose.source_stamp_ns;
        let status = pose.status.get().ok();
        let ok = status == Some(FusionStatus::Ok);
        let in_view = self
            .in_view
            .filter(|(seq, _)| *seq == pose.frame_seq)
            .map(|(_, n)| n);
        let c = &pose.covariance_world_m2;
        let trace = c[0][0] + c[1][1] + c[2][2];
        let done = pose.trace.fusion.done_ns;
        out.push(ViewMessage {
            channel: index_of(LOOP),
            log_time_ns: stamp,
            data: json!({
                "frame_seq": pose.frame_seq,
                "status": status.map_or_else(|| "invalid".to_owned(), |s| format!("{s:?}")),
                "certainty": ok.then_some(pose.certainty),
                "markers_in_view": in_view,
                "markers_fused": pose.marker_ids.len(),
                "latency_ms": (done >= stamp && stamp > 0).then(|| (done - stamp) as f64 / 1e6),
                "sigma_mm": (ok && trace >= 0.0).then(|| trace.sqrt() * 1e3),
            })
            .to_string()
            .into_bytes(),
        });
        if !ok {
            return;
        }
        let attitude = self
            .attitude
            .map_or([1.0, 0.0, 0.0, 0.0], |a| a.world_from_vehicle);
        out.push(ViewMessage {
            channel: index_of(VEHICLE),
            log_time_ns: stamp,
            data: encoded(&scene::vehicle(stamp, pose, attitude)),
        });
        let mount = &self.settings.mount;
        let rotation = nalgebra::UnitQuaternion::from_rotation_matrix(&mount.vehicle_from_camera);
        out.push(transforms(
            stamp,
            vec![
                transform(
                    stamp,
                    WORLD_FRAME,
                    "vehicle",
                    pose.position_world_m,
                    attitude,
                ),
                transform(
                    stamp,
                    "vehicle",
                    "camera",
                    mount.position_m.into(),
                    [rotation.w, rotation.i, rotation.j, rotation.k],
                ),
            ],
        ));
    }
}

fn transform(stamp: u64, parent: &str, child: &str, t: [f64; 3], q: [f64; 4]) -> FrameTransform {
    FrameTransform {
        timestamp: Some(timestamp(stamp)),
        parent_frame_id: parent.to_owned(),
        child_frame_id: child.to_owned(),
        translation: Some(Vector3 {
            x: t[0],
            y: t[1],
            z: t[2],
        }),
        rotation: Some(quaternion(q)),
    }
}

/// The transforms whose numbers are all finite (a non-finite one would poison a viewer's whole
/// transform tree).
fn transforms(stamp: u64, mut transforms: Vec<FrameTransform>) -> ViewMessage {
    transforms.retain(|t| {
        let (v, q) = (
            t.translation.unwrap_or_default(),
            t.rotation.unwrap_or_default(),
        );
        [v.x, v.y, v.z, q.x, q.y, q.z, q.w]
            .iter()
            .all(|x| x.is_finite())
    });
    ViewMessage {
        channel: index_of(TF),
        log_time_ns: stamp,
        data: encoded(&FrameTransforms { transforms }),
    }
}

/// Each tag's outline (its four corners, in the distorted image's pixels) and id.
fn tags(o: &MarkerObservations) -> ViewMessage {
    let stamp = o.source_stamp_ns;
    let green = color(0.1, 0.9, 0.2, 1.0);
    let mut annotations = ImageAnnotations::default();
    for m in o.observations.as_slice() {
        let points: Vec<Point2> = m
            .corners_px
            .iter()
            .map(|c| Point2 { x: c[0], y: c[1] })
            .collect();
        let centre = Point2 {
            x: m.corners_px.iter().map(|c| c[0]).sum::<f64>() / 4.0,
            y: m.corners_px.iter().map(|c| c[1]).sum::<f64>() / 4.0,
        };
        annotations.points.push(PointsAnnotation {
            timestamp: Some(timestamp(stamp)),
            r#type: 2, // LINE_LOOP
            points,
            outline_color: Some(green),
            thickness: 3.0,
            ..PointsAnnotation::default()
        });
        annotations.texts.push(TextAnnotation {
            timestamp: Some(timestamp(stamp)),
            position: Some(centre),
            text: m.id.to_string(),
            font_size: 24.0,
            text_color: Some(green),
            background_color: Some(color(0.0, 0.0, 0.0, 0.6)),
            metadata: Vec::new(),
        });
    }
    ViewMessage {
        channel: index_of(TAGS),
        log_time_ns: stamp,
        data: encoded(&annotations),
    }
}

fn mission_values(s: &MissionStatus) -> ViewMessage {
    ViewMessage {
        channel: index_of(MISSION),
        log_time_ns: s.stamp_ns,
        data: json!({
            "state": s.state.get().map_or_else(|_| "invalid".to_owned(), |m| format!("{m:?}")),
            "step": s.next_action,
            "steps": s.actions_total,
            "blocks_placed": s.blocks_placed,
            "markers_moved": s.markers_moved,
            "certainty": s.certainty,
            "required_certainty": s.required_certainty,
            "reason": s.reason.as_str(),
        })
        .to_string()
        .into_bytes(),
    }
}

#[cfg(test)]
mod tests;
