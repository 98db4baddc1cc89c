//! The example node, built and run: it prints the poses published on `fusion/pose`, holds in its
//! health while `C*` is low and says why, describes the ports it opens, and stops with exit 0 on
//! SIGTERM.

use std::process::Command;
use std::time::{Duration, Instant};

use breadcrumb_interfaces::process::{NAMESPACE_ENV, READY_LINE, node};
use breadcrumb_interfaces::topics::{Delivery, HEALTH, POSE};
use breadcrumb_interfaces::{FusionStatus, Namespace, NodeState, PoseEstimate};
use breadcrumb_test_support::Process;

const BINARY: &str = env!("CARGO_BIN_EXE_breadcrumb-pose-watch");
const TIMEOUT: Duration = Duration::from_secs(20);

fn pose(frame_seq: u64, certainty: f64) -> PoseEstimate {
    PoseEstimate {
        frame_seq,
        status: FusionStatus::Ok.into(),
        position_world_m: [1.0, 2.0, 0.5],
        certainty,
        ..PoseEstimate::default()
    }
}

#[test]
fn the_example_prints_poses_and_holds_while_the_certainty_is_low() {
    let ns_name = format!("test-pose-watch-{}", std::process::id());
    let ns = Namespace::new(&ns_name).unwrap();
    // The harness's process: stopped and reaped when dropped, so a failing test leaves nothing.
    let mut running = Process::spawn(Command::new(BINARY).env(NAMESPACE_ENV, &ns_name));
    let first = running.next_line(TIMEOUT).expect("a ready line");
    assert_eq!(first, READY_LINE);

    let test_node = node(&format!("test-{}", std::process::id())).unwrap();
    let publisher = POSE.publisher(&test_node, &ns).unwrap();
    let health = HEALTH.subscriber(&test_node, &ns).unwrap();

    // A certain pose: printed, no hold.
    let line = publish_until_printed(&publisher, &running, &pose(7, 0.97));
    assert_eq!(line, "7 1.0000 2.0000 0.5000 0.9700");
    // An uncertain one: printed, and the health holds with the reason.
    let line = publish_until_printed(&publisher, &running, &pose(8, 0.5));
    assert_eq!(line, "8 1.0000 2.0000 0.5000 0.5000");
    let deadline = Instant::now() + TIMEOUT;
    let held = loop {
        assert!(
            Instant::now() < deadline,
            "no Holding heartbeat within {TIMEOUT:?}"
        );
        if let Some(h) = health.receive().unwrap().and_then(Delivery::ok)
            && h.service == "pose-watch"
            && h.state == NodeState::Holding
        {
            break h.reason.to_string();
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    assert_eq!(held, "C* 0.500 is below 0.92");

    running.signal(rustix::process::Signal::TERM);
    let deadline = Instant::now() + TIMEOUT;
    let status = loop {
        if let Some(s) = running.try_wait() {
            break s;
        }
        assert!(
            Instant::now() < deadline,
            "no exit within {TIMEOUT:?} of SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    assert_eq!(status.code(), Some(0), "{status:?}");
}

/// Publishes `p` every 50 ms until the example prints a line for it; returns the line.
fn publish_until_printed(
    publisher: &breadcrumb_interfaces::topics::Publisher<
        iceoryx2::prelude::ipc::Service,
        PoseEstimate,
        breadcrumb_interfaces::topics::MessageHeader,
    >,
    running: &Process,
    p: &PoseEstimate,
) -> String {
    let deadline = Instant::now() + TIMEOUT;
    let prefix = format!("{} ", p.frame_seq);
    loop {
        assert!(
            Instant::now() < deadline,
            "frame {} never printed",
            p.frame_seq
        );
        publisher.publish(p.clone()).expect("a pose published");
        while let Ok(line) = running.next_line(Duration::from_millis(50)) {
            if line.starts_with(&prefix) {
                return line;
            }
        }
    }
}

#[test]
fn the_example_describes_the_ports_it_opens() {
    let ns = format!("test-pose-watch-describe-{}", std::process::id());
    breadcrumb_node::testing::check_describe(BINARY.as_ref(), &[], &[], &ns).unwrap();
}
