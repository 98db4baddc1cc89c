//! The link against an independent MAVLink implementation: `tests/fake_ardusub.py` (pymavlink)
//! plays ArduSub over UDP and over a serial pseudo-terminal. It checks what the link sends (the
//! ids, the frames, the covariance's layout, the heartbeat's rate) and answers with attitude,
//! acknowledgements and gripper results; the link's outputs to the graph (attitude, status,
//! manipulator replies) are checked here.
//!
//! The Python comes from `.venv-test` (`make test-venv`, which `make test` runs) or
//! `BREADCRUMB_TEST_PYTHON`.

use std::io::{BufRead, BufReader, Write};
use std::path::PathBuf;
use std::process::{Child, ChildStdout, Command, Stdio};
use std::time::{Duration, Instant};

use breadcrumb_interfaces::topics::{
    ATTITUDE, Delivery, MANIPULATOR, POSE, SETPOINT, VEHICLE_STATUS,
};
use breadcrumb_interfaces::{
    FusionStatus, ManipulatorCommand, ManipulatorOperation, ManipulatorStatus, PoseEstimate,
    VehicleLink, VehicleSetpoint, monotonic_now_ns,
};
use breadcrumb_mavlink::link::{Endpoint, Gripper};
use breadcrumb_node::testing::{InProcess, wait_for};
use iceoryx2_bb_container::string::String as _;
use nalgebra::{UnitQuaternion, Vector3};
use serde_json::Value;

use super::{Args, wiring};

const WITHIN: Duration = Duration::from_secs(15);

fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("BREADCRUMB_TEST_PYTHON") {
        return PathBuf::from(p);
    }
    let venv = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../.venv-test/bin/python");
    assert!(
        venv.exists(),
        "{}: no test venv with pymavlink; run `make test-venv` (or set BREADCRUMB_TEST_PYTHON)",
        venv.display()
    );
    venv
}

/// The fake autopilot, running.
struct Autopilot {
    child: Child,
    out: BufReader<ChildStdout>,
}

impl Autopilot {
    fn start(transport: &[&str], extra: &[&str]) -> Self {
        let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fake_ardusub.py");
        let mut child = Command::new(python())
            .arg(script)
            .args(transport)
            .args(extra)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .expect("the fake autopilot starts");
        let out = BufReader::new(child.stdout.take().expect("its stdout"));
        Self { child, out }
    }

    /// The first line it prints (`PTY <path>` with `--pty`).
    fn line(&mut self) -> String {
        let mut l = String::new();
        self.out.read_line(&mut l).expect("a line");
        l.trim().to_owned()
    }

    /// Asks it to stop; its report.
    fn finish(mut self) -> Value {
        let _ = writeln!(self.child.stdin.as_mut().expect("its stdin"), "quit");
        loop {
            let l = self.line();
            assert!(!l.is_empty(), "the fake autopilot ended without a report");
            if let Some(json) = l.strip_prefix("REPORT ") {
                let _ = self.child.wait();
                return serde_json::from_str(json).expect("its report");
            }
        }
    }
}

impl Drop for Autopilot {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn args(endpoint: &str) -> Args {
    Args {
        endpoint: Endpoint::parse(endpoint).expect("an endpoint"),
        system_id: 1,
        component_id: 197,
        target_system: 1,
        target_component: 1,
        world_heading_deg: 90.0,
        gripper: Gripper::Gripper,
        heartbeat_timeout_ms: 2000,
        command_timeout_ms: 500,
        command_attempts: 3,
        ekf_origin: Some([47.5, 8.25, -0.5]),
        engage: true,
    }
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

/// The whole exchange over one endpoint.
fn exchange(endpoint: &str, mut autopilot: Option<Autopilot>) -> anyhow::Result<()> {
    let started = Instant::now();
    let node = InProcess::start("mavlink", args(endpoint), wiring)?;
    let peer = node.peer()?;
    let ns = node.namespace();
    let status = VEHICLE_STATUS.subscriber(&peer, ns)?;
    let attitude = ATTITUDE.subscriber(&peer, ns)?;
    let poses = POSE.publisher(&peer, ns)?;
    let setpoints = SETPOINT.publisher(&peer, ns)?;
    let manipulator = MANIPULATOR.client(&peer, ns)?;

    // The link arms the vehicle and takes GUIDED (--engage), then drives.
    let driving = wait_for("the link driving the vehicle", WITHIN, || {
        let mut last = None;
        while let Some(s) = status.receive()? {
            last = Some(Delivery::valid(s)?);
        }
        Ok(last.filter(|s| {
            s.link == VehicleLink::Up
                && s.armed.get() == Ok(true)
                && s.guided.get() == Ok(true)
                && s.reason.is_empty()
        }))
    })?;
    assert_eq!(driving.mode, 4);
    assert!(driving.received > 0 && driving.sent > 0, "{driving:?}");
    // The depth ArduSub reports (VFR_HUD's altitude, −2.5 m), and the frames the noise on the
    // line cost (both transports carry it): counted as lost, the exchange unharmed.
    let depth = wait_for("the depth and a lost frame", WITHIN, || {
        while let Some(s) = status.receive()? {
            let s = Delivery::valid(s)?;
            if s.depth_m.is_finite() && s.lost > 0 {
                return Ok(Some(s));
            }
        }
        Ok(None)
    })?;
    assert!((depth.depth_m - 2.5).abs() < 1e-6, "{depth:?}");

    // The autopilot's attitude (roll 5°, pitch −3°, yaw 30° in NED / FRD) in the world (ENU)
    // and body (FLU) frames: the nose 30° east of north, so 60° from world x; the left side
    // (FLU y) raised by the roll to the right.
    let sample = wait_for("an attitude", WITHIN, || {
        Ok(attitude.receive()?.map(Delivery::valid).transpose()?)
    })?;
    let [w, x, y, z] = sample.world_from_vehicle;
    let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
    let nose = q * Vector3::x();
    let heading = nose.y.atan2(nose.x).to_degrees();
    assert!(
        (heading - 60.0).abs() < 0.01,
        "the nose at {heading}° from world x"
    );
    assert!(
        ((nose.z).asin().to_degrees() - -3.0).abs() < 0.01,
        "the nose {}° up",
        nose.z.asin().to_degrees()
    );
    let left = q * Vector3::y();
    assert!(
        ((left.z).asin().to_degrees() - 5.0).abs() < 0.01,
        "the left side {left}"
    );
    assert!(sample.stamp_ns <= monotonic_now_ns());

    // Six poses: five located, one the loop marked unusable (not sent).
    let mut want = Vec::new();
    for k in 0..6u32 {
        let stamp = monotonic_now_ns() - 10_000_000;
        let position = [1.0 + f64::from(k) * 0.1, 2.0, 0.5];
        let status = if k == 3 {
            FusionStatus::NoUsableMarkers
        } else {
            FusionStatus::Ok
        };
        poses.publish(PoseEstimate {
            frame_seq: u64::from(k),
            source_stamp_ns: stamp,
            status: status.into(),
            position_world_m: position,
            // Long along world x (east), x-y correlated.
            covariance_world_m2: [[4e-6, 5e-7, 0.0], [5e-7, 1e-6, 0.0], [0.0, 0.0, 9e-6]],
            certainty: 0.9,
            ..PoseEstimate::default()
        })?;
        if k != 3 {
            want.push((stamp / 1000, position));
        }
        std::thread::sleep(Duration::from_millis(60));
    }
    // A setpoint 1 m east, 2 m north, 1 m down, heading north (world yaw 90°).
    setpoints.publish(VehicleSetpoint {
        stamp_ns: monotonic_now_ns(),
        position_m: [1.0, 2.0, -1.0],
        yaw_rad: std::f64::consts::FRAC_PI_2,
        max_speed_m_s: 0.2,
    })?;
    // The gripper: grab (accepted), the same id again (done before), release (denied by the
    // autopilot: the second gripper command it gets).
    let ask =
        |command_id: u64, operation: ManipulatorOperation| -> anyhow::Result<ManipulatorStatus> {
            let pending = manipulator.request(ManipulatorCommand {
                command_id,
                operation: operation.into(),
                marker_id: 3,
                slot: [1, 2, 0],
            })?;
            let reply = manipulator.wait_reply(&pending, WITHIN)?;
            assert_eq!(reply.command_id, command_id);
            Ok(reply.status.get()?)
        };
    assert_eq!(
        ask(42, ManipulatorOperation::PickUpMarker)?,
        ManipulatorStatus::Done
    );
    assert_eq!(
        ask(42, ManipulatorOperation::PickUpMarker)?,
        ManipulatorStatus::AlreadyDone
    );
    assert_eq!(
        ask(43, ManipulatorOperation::PutDownMarker)?,
        ManipulatorStatus::Refused
    );
    // A few more heartbeats.
    std::thread::sleep(Duration::from_millis(2500));
    let elapsed = started.elapsed().as_secs_f64();
    let report = autopilot_finish(&mut autopilot);
    node.stop()?;

    // What the autopilot got. The link's heartbeat: HEARTBEAT (id 0), a second apart.
    let seen = &report["seen"];
    let hb = &seen["HEARTBEAT"];
    assert_eq!(hb["id"], 0);
    let beats = hb["count"].as_u64().unwrap();
    let span = f(&hb["last_s"]) - f(&hb["first_s"]);
    let rate = (beats - 1) as f64 / span;
    assert!(
        (0.8..=1.25).contains(&rate),
        "{beats} heartbeats in {span} s: {report}"
    );
    assert!(
        beats as f64 >= elapsed - 4.0,
        "{beats} heartbeats in {elapsed} s"
    );
    let first = &report["kept"]["HEARTBEAT"][0];
    assert_eq!(first["type"], 18, "MAV_TYPE_ONBOARD_CONTROLLER: {first}");
    assert_eq!(first["autopilot"], 8, "MAV_AUTOPILOT_INVALID: {first}");

    // The fixes: VISION_POSITION_ESTIMATE (id 102), one per located pose, in NED.
    assert_eq!(seen["VISION_POSITION_ESTIMATE"]["id"], 102);
    let fixes = report["kept"]["VISION_POSITION_ESTIMATE"]
        .as_array()
        .unwrap();
    assert_eq!(fixes.len(), want.len(), "{fixes:?}");
    for (fix, (usec, p)) in fixes.iter().zip(&want) {
        assert_eq!(fix["usec"].as_u64().unwrap(), *usec);
        // East, north, up -> north, east, down.
        let ned = [p[1], p[0], -p[2]];
        for (axis, v) in ["x", "y", "z"].iter().zip(ned) {
            assert!((f(&fix[*axis]) - v).abs() < 1e-6, "{axis}: {fix}");
        }
        // The attitude the autopilot sent, back in its own frame.
        let a = &report["attitude"];
        for name in ["roll", "pitch", "yaw"] {
            assert!((f(&fix[name]) - f(&a[name])).abs() < 1e-5, "{name}: {fix}");
        }
        // The covariance's upper triangle: north-north 1e-6 at 0, north-east 5e-7 at 1,
        // east-east 4e-6 at 6, down-down 9e-6 at 11; the attitude's π² at 15, 18 and 20.
        let c: Vec<f64> = fix["covariance"]
            .as_array()
            .unwrap()
            .iter()
            .map(f)
            .collect();
        assert_eq!(c.len(), 21);
        let pi2 = std::f64::consts::PI * std::f64::consts::PI;
        for (i, v) in [
            (0, 1e-6),
            (1, 5e-7),
            (6, 4e-6),
            (11, 9e-6),
            (15, pi2),
            (18, pi2),
            (20, pi2),
        ] {
            assert!(
                (c[i] - v).abs() <= 1e-6 * v.abs(),
                "covariance[{i}] = {} not {v}",
                c[i]
            );
        }
        let others = c
            .iter()
            .enumerate()
            .filter(|(i, _)| ![0, 1, 6, 11, 15, 18, 20].contains(i))
            .all(|(_, v)| v.abs() < 1e-20);
        assert!(others, "{c:?}");
    }

    // The setpoint: SET_POSITION_TARGET_LOCAL_NED (id 84) in MAV_FRAME_LOCAL_NED, position and
    // yaw only (type mask 2552), to the autopilot.
    // Sent again once a second while the link drives (a datagram may be lost; ArduSub's
    // guided mode starts from where the vehicle is), each the same.
    let targets = report["kept"]["SET_POSITION_TARGET_LOCAL_NED"]
        .as_array()
        .unwrap();
    assert!(targets.len() >= 2, "{targets:?}");
    for w in targets.windows(2) {
        let gap = f(&w[1]["at_s"]) - f(&w[0]["at_s"]);
        assert!(
            (0.8..1.5).contains(&gap),
            "{gap} s between targets: {targets:?}"
        );
        for k in ["x", "y", "z", "yaw"] {
            assert_eq!(w[0][k], w[1][k], "{targets:?}");
        }
    }
    let t = &targets[0];
    assert_eq!(seen["SET_POSITION_TARGET_LOCAL_NED"]["id"], 84);
    assert_eq!(
        (t["coordinate_frame"].as_u64(), t["type_mask"].as_u64()),
        (Some(1), Some(2552)),
        "{t}"
    );
    assert_eq!(
        (t["target_system"].as_u64(), t["target_component"].as_u64()),
        (Some(1), Some(1))
    );
    for (axis, v) in [("x", 2.0), ("y", 1.0), ("z", 1.0), ("yaw", 0.0)] {
        assert!((f(&t[axis]) - v).abs() < 1e-6, "{axis}: {t}");
    }

    // The EKF's origin, once, in degrees e7 and millimetres.
    let origins = report["kept"]["SET_GPS_GLOBAL_ORIGIN"].as_array().unwrap();
    assert_eq!(origins.len(), 1, "{origins:?}");
    let o = &origins[0];
    assert_eq!(
        (
            o["latitude"].as_i64(),
            o["longitude"].as_i64(),
            o["altitude"].as_i64()
        ),
        (Some(475_000_000), Some(82_500_000), Some(-500)),
        "{o}"
    );
    // The commands: arm, GUIDED, grab, release (the repeated grab answered by the link).
    let commands: Vec<u64> = report["kept"]["COMMAND_LONG"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["command"].as_u64().unwrap())
        .collect();
    assert_eq!(commands, vec![400, 176, 211, 211], "{report}");
    let grab = &report["kept"]["COMMAND_LONG"][2];
    assert_eq!(
        (f(&grab["param2"]), grab["target_system"].as_u64()),
        (1.0, Some(1))
    );
    assert_eq!(report["state"]["armed"], true);
    assert_eq!(report["state"]["mode"], 4);
    Ok(())
}

fn autopilot_finish(a: &mut Option<Autopilot>) -> Value {
    a.take().expect("the autopilot").finish()
}

fn free_udp_port() -> u16 {
    let s = std::net::UdpSocket::bind("127.0.0.1:0").expect("a port");
    s.local_addr().expect("its address").port()
}

#[test]
fn over_udp_the_fake_ardusub_gets_fixes_targets_and_gripper_commands_through_line_noise()
-> anyhow::Result<()> {
    let port = free_udp_port();
    // With line noise and a frame of no dialect between the messages, as on the serial line.
    let autopilot = Autopilot::start(
        &["--udp", &port.to_string()],
        &["--deny-gripper-after", "1", "--garbage"],
    );
    exchange(&format!("udpin:127.0.0.1:{port}"), Some(autopilot))
}

#[test]
fn over_a_serial_pseudo_terminal_the_same_exchange_holds() -> anyhow::Result<()> {
    // With line noise on it: random bytes and a frame of no dialect between the messages; the
    // attitude as a quaternion the script makes itself from the angles.
    let mut autopilot = Autopilot::start(
        &["--pty"],
        &["--deny-gripper-after", "1", "--garbage", "--quaternion"],
    );
    let line = autopilot.line();
    let path = line
        .strip_prefix("PTY ")
        .unwrap_or_else(|| panic!("no pty: {line:?}"))
        .to_owned();
    exchange(&format!("serial:{path}:115200"), Some(autopilot))
}

#[test]
fn an_unreachable_endpoint_is_named_and_tried_again() -> anyhow::Result<()> {
    // A TCP port nobody listens on.
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let endpoint = format!("tcpout:127.0.0.1:{port}");
    let node = InProcess::start("mavlink", args(&endpoint), wiring)?;
    let peer = node.peer()?;
    let status = VEHICLE_STATUS.subscriber(&peer, node.namespace())?;
    let failed = wait_for("a failed link", WITHIN, || {
        while let Some(s) = status.receive()? {
            let s = Delivery::valid(s)?;
            if s.link == VehicleLink::Failed {
                return Ok(Some(s));
            }
        }
        Ok(None)
    })?;
    let why = failed.reason.as_str().to_owned();
    assert!(why.contains(&format!("cannot open {endpoint}")), "{why}");
    assert!(node.is_running(), "the link goes on trying");
    node.stop()
}

#[test]
fn a_refused_arm_is_named_and_the_link_does_not_drive() -> anyhow::Result<()> {
    let port = free_udp_port();
    let autopilot = Autopilot::start(&["--udp", &port.to_string()], &["--deny-arm"]);
    let node = InProcess::start("mavlink", args(&format!("udpin:127.0.0.1:{port}")), wiring)?;
    let peer = node.peer()?;
    let status = VEHICLE_STATUS.subscriber(&peer, node.namespace())?;
    let refused = wait_for("the refusal in the status", WITHIN, || {
        while let Some(s) = status.receive()? {
            let s = Delivery::valid(s)?;
            if s.reason.as_str().to_owned().contains("refused") {
                return Ok(Some(s));
            }
        }
        Ok(None)
    })?;
    let why = refused.reason.as_str().to_owned();
    assert!(
        why.contains("MAV_CMD_COMPONENT_ARM_DISARM") && why.contains("DENIED"),
        "{why}"
    );
    assert_eq!(refused.link, VehicleLink::Up);
    assert_eq!(refused.armed.get(), Ok(false));
    drop(autopilot);
    node.stop()
}

#[test]
fn a_peer_that_is_not_ardusub_is_named_and_never_engaged() -> anyhow::Result<()> {
    let port = free_udp_port();
    let mut autopilot = Some(Autopilot::start(
        &["--udp", &port.to_string()],
        &["--foreign"],
    ));
    let node = InProcess::start("mavlink", args(&format!("udpin:127.0.0.1:{port}")), wiring)?;
    let peer = node.peer()?;
    let status = VEHICLE_STATUS.subscriber(&peer, node.namespace())?;
    let named = wait_for("the foreign peer named", WITHIN, || {
        while let Some(s) = status.receive()? {
            let s = Delivery::valid(s)?;
            if s.reason.as_str().to_owned().contains("not ArduSub") {
                return Ok(Some(s));
            }
        }
        Ok(None)
    })?;
    let why = named.reason.as_str().to_owned();
    assert!(
        why.contains("MAV_AUTOPILOT_PX4") && why.contains("MAV_TYPE_QUADROTOR"),
        "{why}"
    );
    assert_eq!(named.link, VehicleLink::Up);
    // A gripper command is refused, naming why, and never reaches the peer.
    let manipulator = MANIPULATOR.client(&peer, node.namespace())?;
    let pending = manipulator.request(ManipulatorCommand {
        command_id: 7,
        operation: ManipulatorOperation::PickUpMarker.into(),
        marker_id: 1,
        slot: [0, 0, 0],
    })?;
    let reply = manipulator.wait_reply(&pending, WITHIN)?;
    assert_eq!(reply.status.get()?, ManipulatorStatus::Refused);
    std::thread::sleep(Duration::from_secs(2));
    // --engage asked nothing of it: no arming, no mode.
    let report = autopilot_finish(&mut autopilot);
    let kept = &report["kept"];
    let commands = kept["COMMAND_LONG"]
        .as_array()
        .expect("the commands list")
        .len();
    assert_eq!(commands, 0, "{report}");
    let heartbeats = kept["HEARTBEAT"]
        .as_array()
        .expect("the heartbeats list")
        .len();
    assert!(heartbeats >= 2, "the link spoke: {report}");
    node.stop()
}
