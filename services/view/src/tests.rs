use breadcrumb_interfaces::layout::defined_bytes;
use breadcrumb_interfaces::messages::{
    MarkerMapEntry, MarkerObservation, MarkerPose, MissionState, PlanActionKind,
};
use foxglove::Decode;

use super::*;

fn bytes<P: breadcrumb_interfaces::layout::Layout>(p: &P) -> Vec<u8> {
    let mut out = Vec::new();
    defined_bytes(p, &mut out);
    out
}

fn on<'a>(out: &'a [ViewMessage], topic: &str) -> Vec<&'a ViewMessage> {
    out.iter()
        .filter(|m| m.channel == index_of(topic))
        .collect()
}

#[test]
fn every_channel_is_where_its_index_says_with_foxglove_schemas_for_the_pictures() {
    let all = channels();
    for (i, c) in all.iter().enumerate() {
        assert_eq!(index_of(c.topic), i);
    }
    let names: Vec<_> = all
        .iter()
        .map(|c| (c.topic, c.schema_name.as_str()))
        .collect();
    assert_eq!(
        names,
        [
            (CAMERA, "foxglove.CompressedImage"),
            (TAGS, "foxglove.ImageAnnotations"),
            (SCENE, "foxglove.SceneUpdate"),
            (VEHICLE, "foxglove.SceneUpdate"),
            (TF, "foxglove.FrameTransforms"),
            (LOOP, LOOP_SCHEMA),
            (MISSION, MISSION_SCHEMA),
        ]
    );
    for c in &all[..5] {
        assert_eq!(
            (c.schema_encoding.as_str(), c.message_encoding),
            ("protobuf", "protobuf")
        );
        assert!(!c.schema_data.is_empty());
    }
    for c in &all[5..] {
        let schema: serde_json::Value = serde_json::from_slice(&c.schema_data).unwrap();
        assert_eq!(schema["type"], "object", "{}", c.topic);
    }
}

fn frame(seq: u64, stamp_ns: u64) -> Vec<u8> {
    let header = FrameHeader::mono8(seq, stamp_ns, 32, 24);
    let mut b = bytes(&header);
    b.extend((0..32 * 24).map(|i| (i * 7 % 256) as u8));
    b
}

#[test]
fn frames_become_jpegs_no_more_often_than_the_period_and_tags_outline_each_marker() {
    let mut views = Views::new(Settings {
        image_period_ns: 40_000_000,
        ..Settings::default()
    });
    let first = views
        .take(topics::FRAMES.name, &frame(1, 1_000_000_000))
        .unwrap();
    let image = CompressedImage::decode(&first[0].data[..]).unwrap();
    assert_eq!(
        (image.format.as_str(), first[0].log_time_ns),
        ("jpeg", 1_000_000_000)
    );
    assert_eq!(image.timestamp, Some(timestamp(1_000_000_000)));
    // At once again, whatever its stamp says: inside the period (this machine's clock), no
    // image; once the period is up, one.
    assert!(
        views
            .take(topics::FRAMES.name, &frame(2, 9_000_000_000))
            .unwrap()
            .is_empty()
    );
    std::thread::sleep(std::time::Duration::from_millis(45));
    assert_eq!(
        views
            .take(topics::FRAMES.name, &frame(3, 1_200_000_000))
            .unwrap()
            .len(),
        1
    );
    assert_eq!(views.image_cost().images, 2);
    let short = frame(4, 2_000_000_000);
    std::thread::sleep(std::time::Duration::from_millis(45));
    let e = views
        .take(topics::FRAMES.name, &short[..100])
        .unwrap_err()
        .to_string();
    assert!(e.contains("frame 4"), "{e}");

    let mut o = MarkerObservations {
        frame_seq: 3,
        source_stamp_ns: 1_200_000_000,
        ..MarkerObservations::default()
    };
    for id in [5, 9] {
        o.observations
            .push(MarkerObservation {
                id,
                corners_px: [[1.0, 1.0], [9.0, 1.0], [9.0, 9.0], [1.0, 9.0]],
                ..MarkerObservation::default()
            })
            .unwrap();
    }
    let out = views.take(topics::OBSERVATIONS.name, &bytes(&o)).unwrap();
    let a = ImageAnnotations::decode(&on(&out, TAGS)[0].data[..]).unwrap();
    assert_eq!(a.points.len(), 2);
    assert_eq!(a.points[0].points.len(), 4);
    assert_eq!(
        a.texts.iter().map(|t| t.text.as_str()).collect::<Vec<_>>(),
        ["5", "9"]
    );
}

#[test]
fn a_pose_gives_the_loop_values_the_vehicle_and_its_transforms_and_a_lost_one_only_values() {
    let mut views = Views::default();
    let mut o = MarkerObservations {
        frame_seq: 8,
        ..MarkerObservations::default()
    };
    o.observations.push(MarkerObservation::default()).unwrap();
    views.take(topics::OBSERVATIONS.name, &bytes(&o)).unwrap();
    let mut pose = PoseEstimate {
        frame_seq: 8,
        source_stamp_ns: 5_000_000,
        position_world_m: [1.0, 2.0, 3.0],
        covariance_world_m2: [[1e-6, 0.0, 0.0], [0.0, 1e-6, 0.0], [0.0, 0.0, 2e-6]],
        certainty: 0.99,
        ..PoseEstimate::default()
    };
    pose.trace.fusion.done_ns = 45_000_000;
    pose.marker_ids.push(3).unwrap();
    let out = views.take(topics::POSE.name, &bytes(&pose)).unwrap();
    let values: serde_json::Value = serde_json::from_slice(&on(&out, LOOP)[0].data).unwrap();
    assert_eq!(values["markers_in_view"], 1);
    assert_eq!(values["markers_fused"], 1);
    assert_eq!(values["status"], "Ok");
    assert!((values["latency_ms"].as_f64().unwrap() - 40.0).abs() < 1e-9);
    assert!((values["sigma_mm"].as_f64().unwrap() - 2.0).abs() < 1e-9);
    let scene = SceneUpdate::decode(&on(&out, VEHICLE)[0].data[..]).unwrap();
    assert_eq!(
        scene.entities[0].spheres.len(),
        1,
        "the covariance ellipsoid"
    );
    let tf = FrameTransforms::decode(&on(&out, TF)[0].data[..]).unwrap();
    let pairs: Vec<_> = tf
        .transforms
        .iter()
        .map(|t| (t.parent_frame_id.as_str(), t.child_frame_id.as_str()))
        .collect();
    assert_eq!(pairs, [("world", "vehicle"), ("vehicle", "camera")]);

    pose.status = FusionStatus::NoUsableMarkers.into();
    pose.frame_seq = 9;
    let out = views.take(topics::POSE.name, &bytes(&pose)).unwrap();
    assert_eq!(out.len(), 1);
    let values: serde_json::Value = serde_json::from_slice(&out[0].data).unwrap();
    assert_eq!(values["certainty"], serde_json::Value::Null);
    assert_eq!(
        values["markers_in_view"],
        serde_json::Value::Null,
        "not this frame's"
    );
}

fn plan_bytes(plan_id: u64, actions: &[PlanAction]) -> Vec<u8> {
    let header = PlanHeader {
        plan_id,
        stamp_ns: 1,
        cell_size_m: 0.2,
        coverage_radius_m: 1.0,
        action_count: u32::try_from(actions.len()).unwrap(),
    };
    let mut b = bytes(&header);
    for a in actions {
        b.extend(bytes(a));
    }
    b
}

#[test]
fn the_scene_holds_the_blocks_the_mission_placed_the_markers_and_the_next_steps() {
    let mut views = Views::new(Settings {
        scene_period_ns: 0,
        ..Settings::default()
    });
    let actions: Vec<PlanAction> = (0..5)
        .map(|i| PlanAction {
            index: i,
            kind: if i == 1 {
                PlanActionKind::MoveMarker.into()
            } else {
                PlanActionKind::PlaceBlock.into()
            },
            marker_id: 4,
            from: [0, 0, 0],
            to: [i32::try_from(i).unwrap(), 0, 0],
        })
        .collect();
    views
        .take(topics::PLAN.name, &plan_bytes(7, &actions))
        .unwrap();
    let mut map = MarkerMap::default();
    map.markers
        .push(MarkerMapEntry {
            id: 4,
            in_gripper: true.into(),
            pose: MarkerPose::default(),
        })
        .unwrap();
    views.take(topics::MARKER_MAP.name, &bytes(&map)).unwrap();
    let status = MissionStatus {
        plan_id: 7,
        state: MissionState::Flying.into(),
        next_action: 3,
        actions_total: 5,
        ..MissionStatus::default()
    };
    let out = views
        .take(topics::MISSION_STATUS.name, &bytes(&status))
        .unwrap();
    let values: serde_json::Value = serde_json::from_slice(&on(&out, MISSION)[0].data).unwrap();
    assert_eq!(
        (values["step"].as_u64(), values["state"].as_str()),
        (Some(3), Some("Flying"))
    );
    let scene = SceneUpdate::decode(&on(&out, SCENE)[0].data[..]).unwrap();
    let by_id = |id: &str| scene.entities.iter().find(|e| e.id == id).unwrap();
    // The foundation and actions 0 and 2 (action 1 moved a marker).
    assert_eq!(by_id("structure").cubes.len(), 3);
    // Actions 3 and 4 are next.
    assert_eq!(by_id("next_steps").cubes.len(), 2);
    let markers = by_id("markers");
    assert_eq!(markers.texts[0].text, "4 (carried)");
    // A mission of another plan places nothing of this one.
    let other = MissionStatus {
        plan_id: 8,
        ..status
    };
    let out = views
        .take(topics::MISSION_STATUS.name, &bytes(&other))
        .unwrap();
    let scene = SceneUpdate::decode(&on(&out, SCENE)[0].data[..]).unwrap();
    let structure = scene.entities.iter().find(|e| e.id == "structure").unwrap();
    assert_eq!(structure.cubes.len(), 1, "the foundation only");
}

#[test]
fn bytes_of_the_wrong_size_are_named_with_their_topic() {
    let mut views = Views::default();
    let e = views
        .take(topics::POSE.name, &[0; 8])
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("fusion/pose: "), "{e}");
    assert!(views.take("no/such", &[0; 8]).unwrap().is_empty());
}

/// Every topic the shipped layout names, with the field a plot reads (`None` for a panel's
/// topic).
fn layout_topics(layout: &serde_json::Value) -> Vec<(String, Option<String>)> {
    let mut out = Vec::new();
    for (id, panel) in layout["configById"].as_object().unwrap() {
        if id.starts_with("Image!") {
            let mode = &panel["imageMode"];
            out.push((mode["imageTopic"].as_str().unwrap().to_owned(), None));
            for t in mode["annotations"].as_object().unwrap().keys() {
                out.push((t.clone(), None));
            }
        } else if id.starts_with("3D!") {
            for t in panel["topics"].as_object().unwrap().keys() {
                out.push((t.clone(), None));
            }
        } else if id.starts_with("Plot!") {
            for p in panel["paths"].as_array().unwrap() {
                let (topic, field) = p["value"].as_str().unwrap().split_once('.').unwrap();
                out.push((topic.to_owned(), Some(field.to_owned())));
            }
        } else {
            panic!("a panel the test does not read: {id}");
        }
    }
    out
}

#[test]
fn the_shipped_foxglove_layout_names_only_view_channels_and_fields_they_have() {
    let layout: serde_json::Value =
        serde_json::from_str(include_str!("../../../docs/foxglove-layout.json")).unwrap();
    let all = channels();
    let named = layout_topics(&layout);
    for (topic, field) in &named {
        let c = all
            .iter()
            .find(|c| c.topic == topic)
            .unwrap_or_else(|| panic!("the layout names {topic}, which no recording holds"));
        if let Some(field) = field {
            assert_eq!(
                c.message_encoding, "json",
                "{topic}: a plot of a JSON channel"
            );
            let schema: serde_json::Value = serde_json::from_slice(&c.schema_data).unwrap();
            assert!(
                schema["properties"].get(field).is_some(),
                "{topic}.{field}: no such field in {schema}"
            );
        }
    }
    // And every view channel is on show.
    for c in &all {
        assert!(
            named.iter().any(|(t, _)| t == c.topic),
            "{} is in no panel",
            c.topic
        );
    }
}

#[test]
fn a_channels_log_times_never_go_back_though_its_sources_stamps_do() {
    let mut views = Views::default();
    let mut truth = FrameTruth {
        frame_seq: 2,
        source_stamp_ns: 2_000,
        ..FrameTruth::default()
    };
    truth.camera.orientation = [1.0, 0.0, 0.0, 0.0];
    views
        .take(topics::FRAME_TRUTH.name, &bytes(&truth))
        .unwrap();
    // The pose of frame 1 comes after the truth of frame 2.
    let pose = PoseEstimate {
        frame_seq: 1,
        source_stamp_ns: 1_000,
        ..PoseEstimate::default()
    };
    let out = views.take(topics::POSE.name, &bytes(&pose)).unwrap();
    let tf = on(&out, TF)[0];
    assert_eq!(tf.log_time_ns, 2_000);
    let inside = FrameTransforms::decode(&tf.data[..]).unwrap();
    assert_eq!(
        inside.transforms[0].timestamp,
        Some(timestamp(1_000)),
        "its own stamp"
    );
}

#[test]
fn hostile_numbers_draw_a_bounded_scene_and_pin_no_clock() {
    let mut views = Views::new(Settings {
        scene_period_ns: 0,
        ..Settings::default()
    });
    // Slots at i32's ends, and more blocks than any world holds.
    let mut actions: Vec<PlanAction> = (0..10_000)
        .map(|i| PlanAction {
            index: i,
            kind: PlanActionKind::PlaceBlock.into(),
            to: [i32::MAX, i32::MIN, 0],
            ..PlanAction::default()
        })
        .collect();
    actions[0].to = [i32::MIN, i32::MAX, i32::MAX];
    views
        .take(topics::PLAN.name, &plan_bytes(1, &actions))
        .unwrap();
    let status = MissionStatus {
        plan_id: 1,
        next_action: u32::MAX,
        stamp_ns: u64::MAX, // from the future
        ..MissionStatus::default()
    };
    let out = views
        .take(topics::MISSION_STATUS.name, &bytes(&status))
        .unwrap();
    let scene = on(&out, SCENE)[0];
    assert!(scene.log_time_ns < u64::MAX, "a future stamp is logged now");
    let scene = SceneUpdate::decode(&scene.data[..]).unwrap();
    let structure = scene.entities.iter().find(|e| e.id == "structure").unwrap();
    assert_eq!(
        structure.cubes.len(),
        1 + breadcrumb_interfaces::messages::MAX_SIM_BLOCKS
    );
    // A NaN pose gives values, and no transform.
    let pose = PoseEstimate {
        position_world_m: [f64::NAN, 0.0, 0.0],
        ..PoseEstimate::default()
    };
    let out = views.take(topics::POSE.name, &bytes(&pose)).unwrap();
    let tf = FrameTransforms::decode(&on(&out, TF)[0].data[..]).unwrap();
    assert_eq!(tf.transforms.len(), 1, "only the mount");
}

#[test]
fn a_burst_of_changes_draws_the_scene_once_a_period_and_the_last_change_after_it() {
    let mut views = Views::new(Settings {
        scene_period_ns: 30_000_000,
        ..Settings::default()
    });
    let mut map = MarkerMap::default();
    let drawn = |out: &[ViewMessage]| on(out, SCENE).len();
    assert_eq!(
        drawn(&views.take(topics::MARKER_MAP.name, &bytes(&map)).unwrap()),
        1
    );
    map.version = 2;
    assert_eq!(
        drawn(&views.take(topics::MARKER_MAP.name, &bytes(&map)).unwrap()),
        0
    );
    std::thread::sleep(std::time::Duration::from_millis(35));
    // Any message after the period draws the pending change.
    let out = views
        .take(topics::ATTITUDE.name, &bytes(&VehicleAttitude::default()))
        .unwrap();
    assert_eq!(drawn(&out), 1);
}
