//! The `breadcrumb-bookkeeping` process over `ipc::Service`: requests, the published map, a
//! SIGKILL and a restart on the same store, SIGTERM.

use std::process::Command;
use std::time::{Duration, Instant};

use breadcrumb_interfaces::process::NAMESPACE_ENV;
use breadcrumb_interfaces::topics::{Client, MARKER_MAP, MARKER_REQUESTS, Subscriber};
use breadcrumb_interfaces::{
    MarkerMap, MarkerOperation, MarkerPose, MarkerReply, MarkerReplyStatus, MarkerRequest,
    Namespace,
};
use breadcrumb_test_support::Process;
use iceoryx2::node::Node;
use iceoryx2::prelude::ipc;

const BINARY: &str = env!("CARGO_BIN_EXE_breadcrumb-bookkeeping");
const TIMEOUT: Duration = Duration::from_secs(20);

const INITIAL: &str = r#"{"markers": [
    {"id": 0, "pose": {"x_m": 0.2, "y_m": 0.2, "z_m": 0.0, "yaw_rad": 0.0}},
    {"id": 1, "pose": {"x_m": 0.6, "y_m": 0.2, "z_m": 0.0, "yaw_rad": 0.0}}
]}"#;

/// Starts the binary in `namespace` and waits for its ready line; the harness's process, stopped
/// and reaped when dropped, so a failing test leaves no process behind.
fn start(namespace: &str, args: &[&dyn AsRef<std::ffi::OsStr>]) -> Process {
    let mut command = Command::new(BINARY);
    for arg in args {
        command.arg(arg);
    }
    let running = Process::spawn(command.env(NAMESPACE_ENV, namespace));
    running.expect_ready(TIMEOUT);
    running
}

/// The newest map with `version`, waiting for it (history reaches a new subscriber within the
/// service's refresh interval).
fn map_version(
    subscriber: &Subscriber<ipc::Service, MarkerMap, breadcrumb_interfaces::topics::MessageHeader>,
    version: u64,
) -> MarkerMap {
    let deadline = Instant::now() + TIMEOUT;
    let mut newest = None;
    loop {
        if let Some(sample) = subscriber.latest().expect("receive") {
            let map = sample.valid().expect("a valid map");
            if map.version == version {
                return map;
            }
            newest = Some(map.version);
        }
        assert!(
            Instant::now() < deadline,
            "no map version {version} within {TIMEOUT:?} (newest: {newest:?})"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn ask(
    client: &Client<ipc::Service, MarkerRequest, MarkerReply>,
    request: MarkerRequest,
) -> MarkerReply {
    let pending = client.request(request).expect("request sent");
    client.wait_reply(&pending, TIMEOUT).expect("a reply")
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

fn reply(request_id: u64, status: MarkerReplyStatus, map_version: u64) -> MarkerReply {
    MarkerReply {
        request_id,
        status: status.into(),
        map_version,
    }
}

fn node() -> Node<ipc::Service> {
    // The user's iceoryx2 domain, as the service's.
    breadcrumb_interfaces::process::node(&format!("test-{}", std::process::id()))
        .expect("a test node")
}

#[test]
fn without_a_store_or_an_initial_map_it_names_the_problem() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("map.json");
    let output = Command::new(BINARY)
        .arg("--store")
        .arg(&store)
        .env(
            NAMESPACE_ENV,
            format!("test-bookkeeping-{}/none", std::process::id()),
        )
        .output()
        .unwrap();
    assert!(!output.status.success());
    assert!(output.stdout.is_empty(), "never ready");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("map.json") && stderr.contains("--initial"),
        "{stderr}"
    );
    assert_eq!(stderr.trim_end().lines().count(), 1, "one line: {stderr}");
}

#[test]
fn requests_change_the_map_and_survive_a_crash() {
    let dir = tempfile::tempdir().unwrap();
    let initial = dir.path().join("initial.json");
    std::fs::write(&initial, INITIAL).unwrap();
    let store = dir.path().join("map.json");
    let namespace = format!("test-bookkeeping-{}/crash", std::process::id());
    let ns = Namespace::new(&namespace).unwrap();
    let node = node();

    let service = start(
        &namespace,
        &[
            &"--store",
            &store,
            &"--initial",
            &initial,
            &"--min-separation",
            &"0.3",
        ],
    );
    let map_sub = MARKER_MAP.subscriber(&node, &ns).unwrap();
    let map = map_version(&map_sub, 1);
    assert_eq!(map.markers.len(), 2);
    assert!(map.landmark(0).is_some() && map.landmark(1).is_some());

    let client = MARKER_REQUESTS.client(&node, &ns).unwrap();
    assert_eq!(
        ask(&client, pick_up(100, 0)),
        reply(100, MarkerReplyStatus::Accepted, 2)
    );
    let map = map_version(&map_sub, 2);
    assert!(map.get(0).unwrap().in_gripper.is_true() && map.landmark(0).is_none());

    let target = MarkerPose {
        x_m: 1.4,
        y_m: 0.2,
        z_m: 0.0,
        yaw_rad: 0.5,
    };
    // 0.25 m from marker 1: free with the default separation, occupied with --min-separation 0.3.
    let crowded = MarkerPose {
        x_m: 0.85,
        ..target
    };
    assert_eq!(
        ask(&client, put_down(101, 0, crowded)),
        reply(101, MarkerReplyStatus::PlaceOccupied, 2)
    );
    assert_eq!(
        ask(&client, put_down(102, 0, target)),
        reply(102, MarkerReplyStatus::Accepted, 3)
    );
    let map = map_version(&map_sub, 3);
    assert_eq!(map.landmark(0).unwrap().pose, target);
    assert_eq!(
        ask(&client, put_down(103, 1, target)),
        reply(103, MarkerReplyStatus::NotInGripper, 3)
    );
    // A retry is answered as before and applied once.
    assert_eq!(
        ask(&client, put_down(102, 0, target)),
        reply(102, MarkerReplyStatus::Accepted, 3)
    );

    service.crash();
    drop(client);
    drop(map_sub);

    // Restarted without the initial map: everything acknowledged is there.
    let service = start(&namespace, &[&"--store", &store]);
    let map_sub = MARKER_MAP.subscriber(&node, &ns).unwrap();
    let map = map_version(&map_sub, 3);
    assert_eq!(map.landmark(0).unwrap().pose, target);
    assert_eq!(map.landmark(1).unwrap().pose.x_m, 0.6);
    let client = MARKER_REQUESTS.client(&node, &ns).unwrap();
    assert_eq!(
        ask(&client, put_down(102, 0, target)),
        reply(102, MarkerReplyStatus::Accepted, 3),
        "the retry of a client that lost its reply in the crash"
    );
    assert_eq!(
        ask(&client, pick_up(104, 1)),
        reply(104, MarkerReplyStatus::Accepted, 4)
    );
    assert!(
        map_version(&map_sub, 4)
            .get(1)
            .unwrap()
            .in_gripper
            .is_true()
    );

    let status = service.terminate(TIMEOUT);
    assert!(status.success(), "SIGTERM is a clean stop: {status:?}");
}
