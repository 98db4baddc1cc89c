//! The wiring of `main.rs` on a thread of the test, over `local::Service`: the same ports and
//! loop as the process, without one (`tests/service.rs` runs the process).

use std::time::Duration;

use breadcrumb_interfaces::topics::{Delivery, MARKER_MAP, MARKER_REQUESTS};
use breadcrumb_interfaces::{MarkerOperation, MarkerPose, MarkerReplyStatus, MarkerRequest};
use breadcrumb_node::testing::{InProcess, wait_for};

use super::{Args, wiring};

const WITHIN: Duration = Duration::from_secs(10);

const INITIAL: &str = r#"{"markers": [
    {"id": 0, "pose": {"x_m": 0.2, "y_m": 0.2, "z_m": 0.0, "yaw_rad": 0.0}},
    {"id": 1, "pose": {"x_m": 0.6, "y_m": 0.2, "z_m": 0.0, "yaw_rad": 0.0}}
]}"#;

fn request(request_id: u64, operation: MarkerOperation, marker_id: u32) -> MarkerRequest {
    MarkerRequest {
        request_id,
        operation: operation.into(),
        marker_id,
        pose: MarkerPose {
            x_m: 1.4,
            y_m: 0.2,
            z_m: 0.0,
            yaw_rad: 0.5,
        },
    }
}

#[test]
fn requests_are_answered_after_the_new_map_is_published_and_stored() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let (initial, store) = (dir.path().join("initial.json"), dir.path().join("map.json"));
    std::fs::write(&initial, INITIAL)?;
    let args = Args {
        store: store.clone(),
        initial: Some(initial),
        min_separation: 0.3,
        reset: false,
    };
    let node = InProcess::start("bookkeeping", args, wiring)?;
    let peer = node.peer()?;
    let maps = MARKER_MAP.subscriber(&peer, node.namespace())?;
    let client = MARKER_REQUESTS.client(&peer, node.namespace())?;
    // The first map reaches a late subscriber through the topic's history.
    let first = wait_for("the first map", WITHIN, || {
        Ok(maps.latest()?.map(Delivery::valid).transpose()?)
    })?;
    assert_eq!((first.version, first.markers.len()), (1, 2));

    let pending = client.request(request(7, MarkerOperation::PickUp, 0))?;
    let reply = client.wait_reply(&pending, WITHIN)?;
    assert_eq!(reply.status, MarkerReplyStatus::Accepted);
    assert_eq!((reply.request_id, reply.map_version), (7, 2));
    // Published before the reply: the map holding the change is already there.
    let map = maps
        .latest()?
        .expect("map version 2 before the reply")
        .valid()?;
    assert_eq!(map.version, 2);
    assert!(map.get(0).is_some_and(|m| m.in_gripper.is_true()));

    let pending = client.request(request(8, MarkerOperation::PickUp, 1))?;
    let reply = client.wait_reply(&pending, WITHIN)?;
    assert_eq!(reply.status, MarkerReplyStatus::GripperBusy);
    assert_eq!(reply.map_version, 2);

    node.stop()?;
    // Persisted: a restart on the store alone finds marker 0 in the gripper.
    let restarted = breadcrumb_bookkeeping::Bookkeeper::start(&store, None, 0.3, false)?;
    assert_eq!(restarted.book().in_gripper(), Some(0));
    Ok(())
}

#[test]
fn without_a_store_or_an_initial_map_it_stops_before_ready_naming_the_store() {
    let dir = tempfile::tempdir().expect("a temporary directory");
    let args = Args {
        store: dir.path().join("map.json"),
        initial: None,
        min_separation: 0.3,
        reset: false,
    };
    let err = InProcess::start("bookkeeping", args, wiring).expect_err("no map to start from");
    let text = format!("{err:#}");
    assert!(
        text.contains("map.json") && text.contains("--initial"),
        "{text}"
    );
}

#[test]
fn a_request_with_an_unknown_operation_code_is_refused_unanswered_and_counted() -> anyhow::Result<()>
{
    use breadcrumb_interfaces::Code;
    use breadcrumb_interfaces::topics::HEALTH;
    let dir = tempfile::tempdir()?;
    let initial = dir.path().join("initial.json");
    std::fs::write(&initial, INITIAL)?;
    let args = Args {
        store: dir.path().join("map.json"),
        initial: Some(initial),
        min_separation: 0.3,
        reset: false,
    };
    let node = InProcess::start("bookkeeping", args, wiring)?;
    let peer = node.peer()?;
    let client = MARKER_REQUESTS.client(&peer, node.namespace())?;
    let health = HEALTH.subscriber(&peer, node.namespace())?;

    // Code 7 names no operation (before, it took the put-down path).
    let hostile = MarkerRequest {
        operation: Code::from_raw(7),
        ..request(9, MarkerOperation::PickUp, 0)
    };
    let pending = client.request(hostile)?;
    assert!(
        client
            .wait_reply(&pending, Duration::from_millis(500))
            .is_err(),
        "no answer to a request whose fields cannot be trusted"
    );
    let pending = client.request(request(10, MarkerOperation::PickUp, 0))?;
    let reply = client.wait_reply(&pending, WITHIN)?;
    assert_eq!(
        (reply.request_id, reply.status),
        (10, MarkerReplyStatus::Accepted.into())
    );

    let counted = wait_for("a heartbeat counting the refused request", WITHIN, || {
        while let Some(h) = health.receive()? {
            let h = h.valid()?;
            let requests = h
                .inputs
                .iter()
                .find(|i| i.topic.as_bytes_const() == MARKER_REQUESTS.name.as_bytes());
            if let Some(i) = requests
                && i.invalid > 0
                && i.received >= 2
            {
                return Ok(Some((i.received, i.invalid, i.last_invalid.to_string())));
            }
        }
        Ok(None)
    })?;
    assert_eq!((counted.0, counted.1), (2, 1));
    assert!(
        counted
            .2
            .contains("operation: 7 is no MarkerOperation code"),
        "{}",
        counted.2
    );
    node.stop()
}
