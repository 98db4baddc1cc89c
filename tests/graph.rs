//! Whole-graph tests: the real services as real processes over iceoryx2, on the simulated world.
//!
//! - the loop's accuracy and the honesty of its covariance;
//! - swapping a service by editing only the graph file (the camera for a replay of recorded
//!   frames, the detector for one that reads the simulator's ground truth);
//! - SIGKILL of each service while the loop runs: restarted, the loop back within 2 s, the
//!   marker map unchanged;
//! - bad input (frames of the wrong size, a calibration for another camera) named in the log
//!   while the other services keep running.
//!
//! The tests share the machine's two cores with the services, so they run one at a time (a
//! lock), each in its own namespace and run directory, and each stops its graph even when it
//! fails. The service binaries must be built (`cargo build --workspace --bins`, which `make
//! test` does); a missing one fails the test naming it.

// A failed unwrap here is the test failing, which is what it should do.
#![allow(clippy::unwrap_used)]

use std::ops::Deref;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

use breadcrumb_interfaces::topics::{MARKER_MAP, MARKER_REQUESTS, POSE};
use breadcrumb_interfaces::{
    FusionStatus, MarkerOperation, MarkerReplyStatus, MarkerRequest, Namespace, monotonic_now_ns,
};
use breadcrumb_test_support::{Process, Sandbox, Up, signal};
use iceoryx2_bb_container::string::String as _;
use iceoryx2_bb_container::vector::Vector;
use serde_json::Value;

/// One whole graph at a time: two would not fit on two cores.
static ONE_GRAPH: Mutex<()> = Mutex::new(());

fn one_graph() -> MutexGuard<'static, ()> {
    ONE_GRAPH
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

const SERVICES: [&str; 11] = [
    "breadcrumb-sim",
    "breadcrumb-mavlink",
    "breadcrumb-recorder",
    "breadcrumb-live",
    "breadcrumb-replay",
    "breadcrumb-camera",
    "breadcrumb-detector",
    "breadcrumb-detector-truth",
    "breadcrumb-noise",
    "breadcrumb-fusion",
    "breadcrumb-bookkeeping",
];

fn bin_dir() -> PathBuf {
    let dir = Path::new(env!("CARGO_BIN_EXE_breadcrumb"))
        .parent()
        .unwrap()
        .to_path_buf();
    for s in SERVICES {
        assert!(
            dir.join(s).exists(),
            "{s} is not built in {}: run `cargo build --workspace --bins` first (make test does)",
            dir.display()
        );
    }
    dir
}

/// The built-in localization graph with edits.
fn graph(edits: &[(&str, &str)]) -> String {
    let mut text =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("graphs/localize.toml"))
            .unwrap();
    for (from, to) in edits {
        assert!(text.contains(from), "the graph has {from:?}");
        text = text.replace(from, to);
    }
    text
}

/// A test's namespace and directories (the harness's [`Sandbox`]) and the `breadcrumb` binary.
struct Setup(Sandbox);

impl Deref for Setup {
    type Target = Sandbox;

    fn deref(&self) -> &Sandbox {
        &self.0
    }
}

impl Setup {
    fn new(test: &str) -> Self {
        bin_dir();
        Self(Sandbox::new("g", test))
    }

    fn command(&self, args: &[&str]) -> Command {
        let mut cmd = self.0.command(env!("CARGO_BIN_EXE_breadcrumb"));
        cmd.args(args);
        cmd
    }

    /// Runs `breadcrumb ARGS`, which must succeed; its JSON output.
    fn json(&self, args: &[&str]) -> Value {
        self.0.json(env!("CARGO_BIN_EXE_breadcrumb"), args)
    }

    /// `breadcrumb up GRAPH EXTRA...` in the test's sandbox, once every service is ready (as
    /// long as the supervisor takes: each service has its own ready timeout); stopped and
    /// reaped when dropped.
    fn up(&self, graph: &Path, extra: &[&str]) -> Up {
        Up::start(
            &self.0,
            env!("CARGO_BIN_EXE_breadcrumb"),
            graph,
            extra,
            Duration::from_secs(600),
        )
    }

    /// `breadcrumb localize` on `graph` for `seconds`: its JSON summary.
    /// Runs `breadcrumb localize` until `frames` poses have arrived (or two minutes, so a slow
    /// machine measures as many frames as a fast one and a dead loop still ends).
    fn localize(&self, graph: &Path, frames: usize, ns: &str) -> Value {
        let out = self
            .command(&[
                "localize",
                "--graph",
                graph.to_str().unwrap(),
                "--frames",
                &frames.to_string(),
                "--seconds",
                "120",
                "--namespace",
                ns,
                "--quiet",
            ])
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "localize failed: {stderr}");
        serde_json::from_slice(&out.stdout)
            .unwrap_or_else(|e| panic!("{e}: {}\n{stderr}", String::from_utf8_lossy(&out.stdout)))
    }
}

fn f(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} is not a number in {v}"))
}

#[test]
fn the_loop_localizes_within_a_centimetre_with_an_honest_covariance() {
    let _one = one_graph();
    let s = Setup::new("loop");
    let g = s.write("localize.toml", &graph(&[]));
    // 120 poses: the 99 % below is a fraction, and of 60 it allowed no frame outside at all (one
    // in 59 failed a loaded CI runner at 10 Hz).
    let summary = s.localize(&g, 120, &s.ns);
    assert!(f(&summary, "frames") >= 120.0, "{summary}");
    assert!(f(&summary, "frames_with_two_markers") >= 0.9, "{summary}");
    assert!(f(&summary, "pose_rmse_two_markers_m") < 0.01, "{summary}");
    // Honest: the truth inside the 3-sigma ellipsoid in at least 99 % of frames.
    assert!(f(&summary, "within_3_sigma") >= 0.99, "{summary}");
    // Neither overconfident nor uselessly loose (NEES 3 is exact; 0.3 would be a covariance ten
    // times too large).
    assert!(f(&summary, "nees_mean") < 14.0, "{summary}");
    assert!(f(&summary, "nees_mean") > 0.5, "{summary}");
    assert_eq!(summary["restarts"], 0, "{summary}");
    // Where the time went: every stage said when it ran, in order, on every pose; no piece is
    // longer than the whole, and the detector's work is more than noise prediction, fusion or
    // any hop between processes. (`to_detector` is the frame's age from its exposure stamp
    // here, which includes the simulator's rendering.)
    let stages = &summary["loop_stages_ms"];
    assert_eq!(stages["out_of_order"], 0, "{summary}");
    assert_eq!(stages["poses"], summary["frames"], "{summary}");
    let whole = f(&summary["loop_latency_ms"], "p99");
    for piece in [
        "to_detector",
        "detector",
        "to_noise",
        "noise",
        "to_fusion",
        "fusion",
        "to_receiver",
    ] {
        let p50 = f(&stages[piece], "p50");
        assert!((0.0..=whole).contains(&p50), "{piece}: {summary}");
    }
    let detector = f(&stages["detector"], "p50");
    for other in ["to_noise", "noise", "to_fusion", "fusion", "to_receiver"] {
        assert!(detector > f(&stages[other], "p50"), "{other}: {summary}");
    }
}

/// The shipped BlueROV2 graph: a pinhole camera 20 cm ahead of the vehicle's origin and 10 cm
/// below it, its own shipped noise calibration; the poses are the vehicle's origin.
#[test]
fn the_bluerov2_camera_on_its_mount_localizes_the_vehicle_with_an_honest_covariance() {
    let _one = one_graph();
    let s = Setup::new("bluerov2");
    let g = Path::new(env!("CARGO_MANIFEST_DIR")).join("graphs/bluerov2.toml");
    let summary = s.localize(&g, 200, &s.ns);
    let frames = f(&summary, "frames");
    assert!(frames >= 200.0, "{summary}");
    assert!(
        f(&summary, "frames_localized") >= 0.95 * frames,
        "{summary}"
    );
    assert!(f(&summary, "pose_rmse_m") <= 0.01, "{summary}");
    assert!(f(&summary, "within_3_sigma") >= 0.99, "{summary}");
    // Conservative, not blind: the shipped calibration's corner noise (0.15 px, as the tank
    // camera's, and what a real port and video compression give) is above the 0.065 px of
    // these rendered frames, so the NEES sits near 0.15 (measured 0.14 to 0.17).
    let nees = f(&summary, "nees_mean");
    assert!(nees > 0.05 && nees < 3.0, "{summary}");
    assert_eq!(summary["restarts"], 0, "{summary}");
}

#[test]
fn the_camera_swaps_for_a_replay_of_recorded_frames() {
    let _one = one_graph();
    let s = Setup::new("replay");
    let frames = s.dir.path().join("frames");
    // Record: the vehicle hovers (so the live AHRS attitude is the recorded one when replayed).
    let hover = (
        "\"--path\", \"lawnmower\"",
        "\"--path\", \"hover:1.6,1.0,1.0\"",
    );
    let record = graph(&[
        hover,
        (
            "args = [\"--source\", \"sim\", \"--rate-hz\", \"15\"]",
            &format!(
                "args = [\"--source\", \"sim\", \"--rate-hz\", \"5\", \"--record\", \"{}\"]",
                frames.display()
            ),
        ),
    ]);
    let g = s.write("record.toml", &record);
    s.localize(&g, 10, &format!("{}-rec", s.ns));
    let recorded = std::fs::read_dir(&frames)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .is_ok_and(|e| e.path().extension().is_some_and(|x| x == "png"))
        })
        .count();
    assert!(recorded >= 5, "{recorded} frames recorded");
    // Replay: only the camera's line of the graph changes.
    let replay = graph(&[
        hover,
        (
            "args = [\"--source\", \"sim\", \"--rate-hz\", \"15\"]",
            &format!(
                "args = [\"--source\", \"images:{}\", \"--rate-hz\", \"10\"]",
                frames.display()
            ),
        ),
    ]);
    let g = s.write("replay.toml", &replay);
    let summary = s.localize(&g, 24, &format!("{}-play", s.ns));
    assert!(f(&summary, "frames") >= 20.0, "{summary}");
    assert!(f(&summary, "frames_localized") >= 20.0, "{summary}");
    assert!(f(&summary, "pose_rmse_m") < 0.01, "{summary}");
}

/// The camera's OpenCV source on a video file OpenCV wrote (`--record-video`, Motion-JPEG):
/// the loop runs on it, every pose is located from two markers or more, and the frames'
/// stamps are on this machine's clock (the latency from them is real and small).
#[test]
fn the_camera_swaps_for_a_video_file_read_through_opencv() {
    let _one = one_graph();
    let s = Setup::new("video");
    let video = s.dir.path().join("flight.avi");
    let hover = (
        "\"--path\", \"lawnmower\"",
        "\"--path\", \"hover:1.6,1.0,1.0\"",
    );
    let sim_camera = "args = [\"--source\", \"sim\", \"--rate-hz\", \"15\"]";
    let record = graph(&[
        hover,
        (
            sim_camera,
            &format!(
                "args = [\"--source\", \"sim\", \"--rate-hz\", \"5\", \"--record-video\", \"{}\"]",
                video.display()
            ),
        ),
    ]);
    let g = s.write("record.toml", &record);
    s.localize(&g, 40, &format!("{}-rec", s.ns));
    assert!(
        std::fs::metadata(&video).is_ok_and(|m| m.len() > 100_000),
        "{} was written",
        video.display()
    );
    let replay = graph(&[
        hover,
        (
            sim_camera,
            &format!(
                "args = [\"--source\", \"opencv:{}\", \"--rate-hz\", \"10\"]",
                video.display()
            ),
        ),
    ]);
    let g = s.write("replay.toml", &replay);
    let summary = s.localize(&g, 30, &format!("{}-play", s.ns));
    assert!(f(&summary, "frames") >= 30.0, "{summary}");
    assert!(f(&summary, "frames_with_two_markers") >= 0.95, "{summary}");
    assert_eq!(summary["loop_stages_ms"]["out_of_order"], 0, "{summary}");
    let latency = f(&summary["loop_latency_ms"], "p50");
    assert!(latency > 0.0 && latency < 1000.0, "{summary}");
}

#[test]
fn the_detector_swaps_for_one_reading_the_ground_truth() {
    let _one = one_graph();
    let s = Setup::new("truth");
    let g = s.write(
        "truth.toml",
        &graph(&[(
            "binary = \"breadcrumb-detector\"\nargs = [\"--decimate\", \"1\", \"--threads\", \"2\"]",
            "binary = \"breadcrumb-detector-truth\"",
        )]),
    );
    let summary = s.localize(&g, 40, &s.ns);
    assert!(f(&summary, "frames") >= 40.0, "{summary}");
    assert!(f(&summary, "frames_with_two_markers") >= 0.9, "{summary}");
    // Exact observations and an exact attitude: the rest of the loop adds no error.
    assert!(f(&summary, "pose_rmse_m") < 1e-6, "{summary}");
}

fn sigkill(pid: u32) {
    signal(pid, rustix::process::Signal::KILL);
}

#[test]
fn a_stopped_and_continued_service_goes_on_without_exit_or_restart() {
    let _one = one_graph();
    let s = Setup::new("stop");
    let g = s.write("localize.toml", &graph(&[]));
    // One service's log raised to debug, the others at the default info.
    let up = s.up(&g, &["--log", "fusion=debug"]);
    let node =
        breadcrumb_interfaces::process::node(&format!("test-{}", std::process::id())).unwrap();
    let ns = Namespace::new(&s.ns).unwrap();
    let poses = POSE.subscriber(&node, &ns).unwrap();
    let located_after = |after_ns: u64, limit: Duration| -> bool {
        let t0 = Instant::now();
        while t0.elapsed() < limit {
            while let Some(p) = poses
                .receive()
                .unwrap()
                .map(|d| d.valid().expect("a valid sample"))
            {
                if p.status == FusionStatus::Ok && p.source_stamp_ns > after_ns {
                    return true;
                }
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        false
    };
    assert!(
        located_after(0, Duration::from_secs(20)),
        "never located:\n{}",
        up.log()
    );
    let services = [
        "camera",
        "detector",
        "noise",
        "fusion",
        "bookkeeping",
        "sim",
    ];
    let pids: Vec<u32> = services.iter().map(|s| up.pid(s).unwrap()).collect();
    // `status` shows every node's health from its heartbeat.
    let status = s.json(&["status", "--namespace", &s.ns, "--seconds", "1.5"]);
    let nodes = status["nodes"].as_array().unwrap();
    for (service, &pid) in services.iter().zip(&pids) {
        let n = nodes
            .iter()
            .find(|n| n["service"] == *service && n["pid"] == pid)
            .unwrap_or_else(|| panic!("no health of {service} ({pid}) in {status}"));
        assert_eq!(n["state"], "running", "{n}");
        assert!(f(n, "heartbeat_age_ms") < 2500.0, "{n}");
    }
    let fusion = nodes.iter().find(|n| n["service"] == "fusion").unwrap();
    let covariances = fusion["inputs"]
        .as_array()
        .unwrap()
        .iter()
        .find(|i| i["topic"] == "noise/covariances")
        .unwrap_or_else(|| panic!("{fusion}"));
    assert!(covariances["received"].as_u64().unwrap() > 0, "{fusion}");
    assert!(fusion["published"].as_u64().unwrap() > 0, "{fusion}");
    // Each service's log in the run directory, every line `<UTC time> <LEVEL> <service>: ...`.
    let log_of = |service: &str| {
        std::fs::read_to_string(up.run_dir().join("logs").join(format!("{service}.log")))
            .unwrap_or_else(|e| panic!("{service}.log: {e}"))
    };
    let fusion_log = log_of("fusion");
    assert!(fusion_log.contains(" DEBUG fusion: ready"), "{fusion_log}");
    for service in services {
        let text = log_of(service);
        assert!(!text.is_empty(), "{service}.log is empty");
        for line in text.lines() {
            let mut words = line.split_whitespace();
            let time = words.next().unwrap_or_default();
            let level = words.next().unwrap_or_default();
            assert!(
                time.ends_with('Z') && time.contains('T'),
                "{service}: {line}"
            );
            assert!(
                ["ERROR", "WARN", "INFO", "DEBUG", "TRACE"].contains(&level),
                "{service}: {line}"
            );
            assert_eq!(words.next(), Some(format!("{service}:").as_str()), "{line}");
        }
        if service != "fusion" {
            assert!(
                !text.contains(" DEBUG "),
                "{service} logged at debug:\n{text}"
            );
        }
    }
    for (service, &pid) in services.iter().zip(&pids) {
        signal(pid, rustix::process::Signal::STOP);
        std::thread::sleep(Duration::from_millis(300));
        signal(pid, rustix::process::Signal::CONT);
        let resumed_ns = monotonic_now_ns();
        assert!(
            located_after(resumed_ns, Duration::from_secs(5)),
            "after SIGSTOP / SIGCONT of {service}, no located pose:\n{}",
            up.log()
        );
    }
    // Stopped for longer than three heartbeats, a service is `stalled` in `status`, not
    // `ready`; resumed, it is ready again and nothing was restarted. (A watch of 3.2 s: a
    // stopped process hands no heartbeat to a new subscriber, so only a watch longer than three
    // periods can tell.)
    let state_of = |service: &str| -> String {
        let st = s.json(&["status", "--namespace", &s.ns, "--seconds", "3.2"]);
        let entry = st["services"]
            .as_array()
            .unwrap()
            .iter()
            .find(|x| x["name"] == service)
            .cloned()
            .unwrap_or_else(|| panic!("{service} in {st}"));
        entry["state"].as_str().unwrap_or_default().to_owned()
    };
    for (service, &pid) in services.iter().zip(&pids) {
        signal(pid, rustix::process::Signal::STOP);
        // The watch itself outlasts three heartbeats.
        let stopped = state_of(service);
        signal(pid, rustix::process::Signal::CONT);
        assert_eq!(stopped, "stalled", "{service} while stopped:\n{}", up.log());
        let t0 = Instant::now();
        while state_of(service) != "ready" {
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "{service} not ready again after SIGCONT:\n{}",
                up.log()
            );
            std::thread::sleep(Duration::from_millis(200));
        }
    }
    // The same processes, none restarted.
    for (service, &pid) in services.iter().zip(&pids) {
        assert_eq!(up.pid(service), Some(pid), "{service}:\n{}", up.log());
    }
    let restarts: u64 = up
        .services()
        .iter()
        .map(|s| s["restarts"].as_u64().unwrap())
        .sum();
    assert_eq!(restarts, 0, "{:?}\n{}", up.services(), up.log());
}

#[test]
fn a_killed_service_is_restarted_and_the_loop_recovers_within_two_seconds() {
    let _one = one_graph();
    let s = Setup::new("kill");
    let g = s.write("localize.toml", &graph(&[]));
    let up = s.up(&g, &[]);
    let node =
        breadcrumb_interfaces::process::node(&format!("test-{}", std::process::id())).unwrap();
    let ns = Namespace::new(&s.ns).unwrap();
    let poses = POSE.subscriber(&node, &ns).unwrap();
    let maps = MARKER_MAP.subscriber(&node, &ns).unwrap();
    // A located pose from a frame taken after `after_ns`, within `limit`.
    let located_after = |after_ns: u64, limit: Duration| -> Option<Duration> {
        let t0 = Instant::now();
        while t0.elapsed() < limit {
            while let Some(p) = poses
                .receive()
                .unwrap()
                .map(|d| d.valid().expect("a valid sample"))
            {
                if p.status == FusionStatus::Ok && p.source_stamp_ns > after_ns {
                    return Some(t0.elapsed());
                }
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        None
    };
    assert!(
        located_after(0, Duration::from_secs(20)).is_some(),
        "the loop never located the vehicle:\n{}",
        up.log()
    );
    let map_now = || {
        let t0 = Instant::now();
        let mut last = None;
        while t0.elapsed() < Duration::from_secs(3) {
            while let Some(m) = maps
                .receive()
                .unwrap()
                .map(|d| d.valid().expect("a valid sample"))
            {
                last = Some((m.version, m.markers.as_slice().to_vec()));
            }
            if last.is_some() {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        last.expect("the marker map is published")
    };
    // Change the map first (a pick-up and a put-down of marker 0 where it lies), so its store
    // holds something the initial map does not: the version must survive the kills.
    let (version0, markers0) = map_now();
    let client = MARKER_REQUESTS.client(&node, &ns).unwrap();
    let m0 = markers0.iter().find(|m| m.id == 0).unwrap().pose;
    for (id, operation) in [
        (7001, MarkerOperation::PickUp),
        (7002, MarkerOperation::PutDown),
    ] {
        let pending = client
            .request(MarkerRequest {
                request_id: id,
                operation: operation.into(),
                marker_id: 0,
                pose: m0,
            })
            .unwrap();
        let reply = client.wait_reply(&pending, Duration::from_secs(3)).unwrap();
        assert_eq!(reply.status, MarkerReplyStatus::Accepted, "{reply:?}");
    }
    let t0 = Instant::now();
    let mut before = map_now();
    while before.0 < version0 + 2 && t0.elapsed() < Duration::from_secs(3) {
        std::thread::sleep(Duration::from_millis(50));
        before = map_now();
    }
    assert_eq!(before.0, version0 + 2, "both changes published");
    for service in [
        "camera",
        "detector",
        "noise",
        "fusion",
        "bookkeeping",
        "sim",
    ] {
        let pid = up.pid(service).unwrap();
        let killed_ns = monotonic_now_ns();
        sigkill(pid);
        let back = located_after(killed_ns, Duration::from_secs(2));
        assert!(
            back.is_some(),
            "after SIGKILL of {service}, no located pose within 2 s:\n{}",
            up.log()
        );
        // Restarted under a new pid (the supervisor's status is written on every change).
        let t0 = Instant::now();
        while up.pid(service).is_none_or(|p| p == pid) && t0.elapsed() < Duration::from_secs(2) {
            std::thread::sleep(Duration::from_millis(20));
        }
        assert!(
            up.pid(service).is_some_and(|p| p != pid),
            "{service} restarted"
        );
    }
    let after = map_now();
    assert_eq!(after, before, "the marker map is unchanged by the kills");
    let restarts: u64 = up
        .services()
        .iter()
        .map(|s| s["restarts"].as_u64().unwrap())
        .sum();
    assert_eq!(restarts, 6, "{:?}", up.services());
}

#[test]
fn bad_frames_and_a_mismatched_calibration_are_named_while_the_rest_runs() {
    let _one = one_graph();
    let s = Setup::new("bad");
    // A camera file for a 640 x 480 camera: the camera renders small frames, the detector (for
    // the 1440 x 1080 camera) refuses them, the noise service has no calibration for it.
    let small = breadcrumb_camera_model::DEFAULT_CAMERA_YAML
        .replace("image_height: 1080", "image_height: 480")
        .replace("image_width: 1440", "image_width: 640")
        .replace(
            "- [443.461445,-0.768603,729.970964,0.000000,442.918447,536.589714,",
            "- [197.094,-0.341601,324.432,0.000000,196.853,238.484,",
        );
    let small = s.write("small.yaml", &small);
    let g = s.write(
        "bad.toml",
        &graph(&[
            (
                "args = [\"--source\", \"sim\", \"--rate-hz\", \"15\"]",
                &format!(
                    "args = [\"--source\", \"sim\", \"--rate-hz\", \"15\", \"--camera\", \"{}\"]",
                    small.display()
                ),
            ),
            (
                "binary = \"breadcrumb-noise\"",
                &format!(
                    "binary = \"breadcrumb-noise\"\nargs = [\"--camera\", \"{}\"]\nready_timeout_s = 5",
                    small.display()
                ),
            ),
        ]),
    );
    // The noise service refuses its calibration (already when `up` asks for its ports, before
    // anything starts): `up` names it.
    let out = s
        .command(&["up", g.to_str().unwrap(), "--namespace", &s.ns])
        .output()
        .unwrap();
    let log = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{log}");
    assert!(log.contains("noise"), "{log}");
    assert!(
        log.contains("no calibration ships for this camera (640 x 480")
            && log.contains("breadcrumb calibrate --camera"),
        "the mismatch is named: {log}"
    );

    // Without the noise service's mismatch, the graph runs: the detector keeps refusing the
    // frames by name and keeps running.
    let g = s.write(
        "bad-frames.toml",
        &graph(&[(
            "args = [\"--source\", \"sim\", \"--rate-hz\", \"15\"]",
            &format!(
                "args = [\"--source\", \"sim\", \"--rate-hz\", \"15\", \"--camera\", \"{}\"]",
                small.display()
            ),
        )]),
    );
    let up = s.up(&g, &[]);
    let detector = up.pid("detector").unwrap();
    std::thread::sleep(Duration::from_secs(3));
    assert_eq!(
        up.pid("detector"),
        Some(detector),
        "the detector kept running"
    );
    assert!(
        up.services().iter().all(|s| s["state"] == "ready"),
        "{:?}",
        up.services()
    );
    assert!(
        up.log().contains("640 x 480, expected 1440 x 1080"),
        "{}",
        up.log()
    );
}

// ---------------------------------------------------------------------------------------------
// The whole build (issue 6): `breadcrumb demo` drives the build graph.

/// A running `breadcrumb demo` (the harness's process: stopped and reaped on drop).
struct Demo {
    process: Process,
    run_dir: PathBuf,
    state_dir: PathBuf,
    report: PathBuf,
}

impl Demo {
    fn start(s: &Setup, structure: &str) -> Self {
        Self::start_graph(s, structure, None)
    }

    /// The demo on `graph` (the built-in build graph if `None`).
    fn start_graph(s: &Setup, structure: &str, graph: Option<&Path>) -> Self {
        Self::start_with(s, structure, graph, &[])
    }

    /// `pyramid:3,1` built through the MAVLink link to the simulated autopilot, not recorded.
    fn over_mavlink(s: &Setup) -> Self {
        Self::start_with(
            s,
            "pyramid:3,1",
            None,
            &["--vehicle", "mavlink", "--no-record"],
        )
    }

    /// The demo on `graph` with `extra` arguments.
    fn start_with(s: &Setup, structure: &str, graph: Option<&Path>, extra: &[&str]) -> Self {
        let report = s.path().join("report.json");
        let mut args = vec![
            "demo",
            "--structure",
            structure,
            "--quiet",
            "--namespace",
            &s.ns,
            "--timeout",
            "240",
            "--report",
            report.to_str().unwrap(),
        ];
        if let Some(g) = graph {
            args.extend(["--graph", g.to_str().unwrap()]);
        }
        args.extend(extra);
        let process = Process::spawn(&mut s.command(&args));
        Self {
            process,
            run_dir: s.run_dir(),
            state_dir: s.state_dir(),
            report,
        }
    }

    /// The mission's saved progress: (next action, actions).
    fn progress(&self) -> Option<(u64, u64)> {
        let text = std::fs::read_to_string(self.state_dir.join("mission.json")).ok()?;
        let v: Value = serde_json::from_str(&text).ok()?;
        Some((
            v["next_action"].as_u64()?,
            v["actions"].as_array()?.len() as u64,
        ))
    }

    fn wait_for_action(&self, at_least: u64) {
        let t0 = Instant::now();
        while self.progress().is_none_or(|(n, _)| n < at_least) {
            assert!(
                t0.elapsed() < Duration::from_secs(120),
                "the build never reached action {at_least}:\n{}",
                self.log()
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// The supervisor's services, from its status file.
    fn services(&self) -> Vec<Value> {
        let text = std::fs::read_to_string(self.run_dir.join("status.json")).unwrap();
        let v: Value = serde_json::from_str(&text).unwrap();
        v["services"].as_array().unwrap().clone()
    }

    fn pid(&self, service: &str) -> u32 {
        let s = self
            .services()
            .into_iter()
            .find(|s| s["name"] == service)
            .unwrap();
        u32::try_from(s["pid"].as_u64().unwrap()).unwrap()
    }

    fn log(&self) -> String {
        self.process.stderr()
    }

    /// Waits for the end; the report.
    fn finish(self) -> (Value, String) {
        let (status, report, log) = self.end();
        assert!(status.success(), "the demo failed: {status}\n{log}");
        (report, log)
    }

    /// Waits for the end, success or not: its exit status, the report and the log.
    fn end(mut self) -> (std::process::ExitStatus, Value, String) {
        let t0 = Instant::now();
        let status = loop {
            if let Some(st) = self.process.try_wait() {
                break st;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(300),
                "the demo did not finish:\n{}",
                self.log()
            );
            std::thread::sleep(Duration::from_millis(100));
        };
        // Let the stderr reader take the last lines.
        std::thread::sleep(Duration::from_millis(200));
        let log = self.log();
        let text = std::fs::read_to_string(&self.report)
            .unwrap_or_else(|e| panic!("no report ({e}): {status}\n{log}"));
        (status, serde_json::from_str(&text).unwrap(), log)
    }
}

/// The manipulator's acts as the simulator logged them (operation, marker, slot, command id) of
/// every act actually done (not the ones answered "already done"): one line per physical act.
/// The supervisor prefixes the service's lines with `[sim] `; the node runtime writes
/// `<time> <LEVEL> sim: <message>`.
fn acts_done(log: &str) -> Vec<String> {
    log.lines()
        .filter_map(|l| l.split_once("[sim] ").map(|(_, rest)| rest))
        .filter_map(|l| l.split_once(" sim: ").map(|(_, rest)| rest))
        .filter(|rest| rest.ends_with(": Done"))
        .map(str::to_owned)
        .collect()
}

fn assert_built(report: &Value, log: &str) {
    assert_eq!(report["blocks_placed"], report["blocks_total"], "{report}");
    assert_eq!(report["structure_matches_truth"], true, "{report}");
    assert_eq!(report["marker_map_matches_truth"], true, "{report}");
    let acts = acts_done(log);
    // Every act done exactly once (a command id is one step of one action): no repeat, and the
    // counts below: none skipped.
    let mut unique = acts.clone();
    unique.sort();
    unique.dedup();
    assert_eq!(unique.len(), acts.len(), "an act was repeated: {acts:?}");
    let blocks = acts.iter().filter(|a| a.starts_with("PlaceBlock")).count();
    let pick = acts
        .iter()
        .filter(|a| a.starts_with("PickUpMarker"))
        .count();
    let put = acts
        .iter()
        .filter(|a| a.starts_with("PutDownMarker"))
        .count();
    assert_eq!(
        blocks as u64,
        report["blocks_total"].as_u64().unwrap(),
        "{acts:?}"
    );
    assert_eq!(
        pick as u64,
        report["marker_moves"].as_u64().unwrap(),
        "{acts:?}"
    );
    assert_eq!(put, pick, "{acts:?}");
}

/// The report's prediction against flight (issue 15, point 8): one entry per action of the plan
/// the planner wrote, each step's predicted certainty that of `breadcrumb check` on that plan
/// file, and the loop's poses given to the steps with finite errors.
fn assert_prediction_against_flight(s: &Setup, run_dir: &Path, report: &Value, log: &str) {
    let pvf = &report["prediction_vs_flight"];
    let per_step = pvf["per_step"]
        .as_array()
        .unwrap_or_else(|| panic!("no prediction_vs_flight.per_step in {report}"));
    let plan = run_dir.join(format!("plan-{}.json", report["plan_id"]));
    let plan_file: Value = serde_json::from_str(&std::fs::read_to_string(&plan).unwrap()).unwrap();
    let actions = plan_file["actions"].as_array().unwrap().len();
    assert_eq!(per_step.len(), actions, "{pvf}");
    let check = s.json(&["check", "--per-step", plan.to_str().unwrap()]);
    let expected = check["per_step"].as_array().unwrap();
    assert_eq!(expected.len(), actions, "{check}");
    for (i, (got, want)) in per_step.iter().zip(expected).enumerate() {
        assert_eq!(got["step"], i, "{got}");
        let c = f(got, "predicted_certainty");
        assert!((0.0..=1.0).contains(&c), "{got}");
        assert!((c - f(want, "certainty")).abs() <= 1e-12, "{got} vs {want}");
    }
    let flown: Vec<&Value> = per_step
        .iter()
        .filter(|st| st["poses"].as_u64().unwrap() > 0)
        .collect();
    assert!(
        flown.len() * 5 >= per_step.len() * 4,
        "poses for only {} of {} steps: {pvf}\n{log}",
        flown.len(),
        per_step.len()
    );
    for st in flown {
        let (mean, max) = (f(st, "error_mean_m"), f(st, "error_max_m"));
        assert!(mean.is_finite() && max.is_finite(), "{st}");
        assert!(0.0 <= mean && mean <= max, "{st}");
    }
    let summary = &pvf["summary"];
    assert!(
        summary["poses_attributed"].as_u64().unwrap() > 0,
        "{summary}"
    );
    for key in [
        "mean_predicted_certainty",
        "fraction_poses_within_alpha",
        "fraction_steps_max_error_within_alpha",
    ] {
        assert!((0.0..=1.0).contains(&f(summary, key)), "{key}: {summary}");
    }
    assert!(log.contains("demo: prediction vs flight: "), "{log}");
}

#[test]
fn a_small_structure_is_built_to_completion() {
    let _one = one_graph();
    let s = Setup::new("build");
    let demo = Demo::start(&s, "pyramid:3,1");
    let run_dir = demo.run_dir.clone();
    let (report, log) = demo.finish();
    assert_built(&report, &log);
    assert!(report["marker_moves"].as_u64().unwrap() >= 2, "{report}");
    assert!(f(&report, "min_certainty") >= 0.92, "{report}");
    assert!(f(&report, "pose_rmse_m") < 0.01, "{report}");
    assert_eq!(report["restarts"], 0, "{report}");
    assert_prediction_against_flight(&s, &run_dir, &report, &log);
    // The demo recorded itself, into the user's recordings directory (the sandbox's), finished.
    let recording = report["recording"]
        .as_str()
        .unwrap_or_else(|| panic!("{report}"));
    assert!(
        Path::new(recording).starts_with(s.state_home()),
        "{recording}"
    );
    assert!(
        log.contains(&format!("demo: recorded in {recording}")),
        "{log}"
    );
    let contents = s.json(&["record", "--recover", recording]);
    assert_eq!(contents["complete"], true, "{contents}");
    let topics: Vec<&str> = contents["channels"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|c| c["topic"].as_str())
        .collect();
    for t in [
        "camera/frames",
        "fusion/pose",
        "mission/status",
        "planner/plan",
    ] {
        assert!(topics.contains(&t), "{t} not recorded: {contents}");
    }
    assert!(f(&report, "recording_mb") > 0.0, "{report}");
    assert_journaled(Path::new(recording), &report);
}

#[test]
fn a_small_structure_is_built_through_the_mavlink_link_to_the_simulated_autopilot() {
    let _one = one_graph();
    let s = Setup::new("build-mavlink");
    let demo = Demo::over_mavlink(&s);
    let (report, log) = demo.finish();
    assert_built(&report, &log);
    assert_eq!(report["vehicle"], "mavlink", "{report}");
    assert_eq!(report["restarts"], 0, "{report}");
    assert!(f(&report, "pose_rmse_m") < 0.01, "{report}");
    // The messages each way: the link's heartbeats, fixes, targets and commands; the
    // autopilot's heartbeats, attitude at 100 Hz and acknowledgements.
    let link = &report["mavlink"];
    let seconds = f(&report, "build_seconds");
    assert!(f(link, "sent_to_autopilot") >= seconds, "{report}");
    assert!(
        f(link, "received_from_autopilot") >= 50.0 * seconds,
        "{report}"
    );
    assert_eq!(link["mode"], 4, "GUIDED: {report}");
    // As ArduSub, the simulator opens none of the vehicle's topics: only its truth.
    let out = Command::new(bin_dir().join("breadcrumb-sim"))
        .args([
            "--describe",
            "--path",
            "setpoint",
            "--autopilot",
            "udpout:127.0.0.1:9",
        ])
        .output()
        .unwrap();
    let ports: Value = serde_json::from_slice(&out.stdout).unwrap();
    let topics: Vec<&str> = ["inputs", "outputs", "servers", "clients"]
        .iter()
        .flat_map(|k| ports[*k].as_array().unwrap())
        .filter_map(|p| p["topic"].as_str())
        .collect();
    assert_eq!(topics, vec!["sim/world"], "{ports}");
}

/// The mission's states (and reasons) as they come, on a thread of the test.
struct States {
    seen: std::sync::Arc<Mutex<Vec<(breadcrumb_interfaces::MissionState, String, Instant)>>>,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

impl States {
    fn watch(s: &Setup) -> Self {
        let seen = std::sync::Arc::new(Mutex::new(Vec::new()));
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (ns, seen2, stop2) = (s.ns.clone(), seen.clone(), stop.clone());
        std::thread::spawn(move || {
            let node =
                breadcrumb_interfaces::process::node(&format!("states-{}", std::process::id()))
                    .unwrap();
            let status = breadcrumb_interfaces::topics::MISSION_STATUS
                .subscriber(&node, &Namespace::new(&ns).unwrap())
                .unwrap();
            while !stop2.load(std::sync::atomic::Ordering::Relaxed) {
                while let Some(m) = status.receive().unwrap().and_then(|d| d.ok()) {
                    let mut v = seen2.lock().unwrap();
                    let state = m.state.get().unwrap();
                    if v.last()
                        .is_none_or(|(st, r, _)| *st != state || r != m.reason.as_str())
                    {
                        v.push((state, m.reason.as_str().to_owned(), Instant::now()));
                    }
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        });
        Self { seen, stop }
    }

    /// The first state `want` after `after` whose reason holds `text`, waiting up to `within`.
    fn wait(
        &self,
        want: breadcrumb_interfaces::MissionState,
        text: &str,
        after: Instant,
        within: Duration,
    ) -> Option<String> {
        let t0 = Instant::now();
        while t0.elapsed() < within {
            if let Some((_, r, _)) = self
                .seen
                .lock()
                .unwrap()
                .iter()
                .find(|(st, r, t)| *st == want && r.contains(text) && *t >= after)
            {
                return Some(r.clone());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }

    fn all(&self) -> String {
        format!(
            "{:?}",
            self.seen
                .lock()
                .unwrap()
                .iter()
                .map(|(s, r, _)| (s, r))
                .collect::<Vec<_>>()
        )
    }
}

impl Drop for States {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
    }
}

fn signal_pid(pid: u32, sig: rustix::process::Signal) {
    let pid = rustix::process::Pid::from_raw(i32::try_from(pid).unwrap()).unwrap();
    rustix::process::kill_process(pid, sig).unwrap();
}

#[test]
fn over_mavlink_a_lost_heartbeat_and_a_killed_fusion_hold_the_mission_which_then_goes_on() {
    use breadcrumb_interfaces::MissionState;
    let _one = one_graph();
    let s = Setup::new("mavlink-faults");
    let demo = Demo::over_mavlink(&s);
    let states = States::watch(&s);
    demo.wait_for_action(2);
    // The autopilot stops for 3 s (its heartbeat with it): the mission holds, saying why.
    let stopped = Instant::now();
    signal_pid(demo.pid("sim"), rustix::process::Signal::STOP);
    let held = states.wait(
        MissionState::HoldingVehicle,
        "heartbeat",
        stopped,
        Duration::from_secs(3),
    );
    signal_pid(demo.pid("sim"), rustix::process::Signal::CONT);
    let held = held.unwrap_or_else(|| {
        panic!(
            "no hold for the heartbeat: {}\n{}",
            states.all(),
            demo.log()
        )
    });
    assert!(held.contains("no heartbeat from the autopilot"), "{held}");
    let resumed = Instant::now();
    assert!(
        states
            .wait(MissionState::Flying, "", resumed, Duration::from_secs(20))
            .is_some()
            || states
                .wait(MissionState::Acting, "", resumed, Duration::from_secs(1))
                .is_some(),
        "never went on: {}",
        states.all()
    );
    // Fusion hangs, then dies: no fresh pose, the mission holds; the supervisor restarts it,
    // and the build goes on. (Killed outright, it is back before a pose is half a second old.)
    demo.wait_for_action(4);
    let hung = Instant::now();
    let fusion = demo.pid("fusion");
    signal_pid(fusion, rustix::process::Signal::STOP);
    let stale = states.wait(
        MissionState::HoldingStalePose,
        "old",
        hung,
        Duration::from_secs(5),
    );
    sigkill(fusion);
    assert!(
        stale.is_some(),
        "no hold on the hung fusion: {}",
        states.all()
    );
    let (report, log) = demo.finish();
    assert_built(&report, &log);
    assert_eq!(report["vehicle"], "mavlink");
    assert!(
        report["restarts"].as_u64().unwrap() >= 1,
        "fusion restarted: {report}"
    );
}

#[test]
fn pause_resume_and_abort_are_acknowledged_and_after_abort_the_map_names_every_marker() {
    use breadcrumb_interfaces::MissionState;
    let _one = one_graph();
    let s = Setup::new("mavlink-operator");
    let demo = Demo::over_mavlink(&s);
    let states = States::watch(&s);
    demo.wait_for_action(2);
    let say = |command: &str| s.json(&["mission", command, "--namespace", &s.ns]);
    let paused = say("pause");
    assert_eq!(paused["acknowledged"], true, "{paused}");
    assert_eq!(paused["state"], "Paused", "{paused}");
    // Acknowledged, the mission is between steps: nothing more is done, and the vehicle holds
    // where it was (the simulator's truth; its control noise is a few millimetres).
    let at = demo.progress().unwrap().0;
    let node =
        breadcrumb_interfaces::process::node(&format!("test-{}", std::process::id())).unwrap();
    let worlds = breadcrumb_interfaces::topics::SIM_WORLD
        .subscriber(&node, &Namespace::new(&s.ns).unwrap())
        .unwrap();
    let vehicle_at = || {
        std::thread::sleep(Duration::from_millis(100));
        let mut newest = None;
        while let Some(w) = worlds.receive().unwrap().and_then(|d| d.ok()) {
            newest = Some(w.vehicle.position_m);
        }
        newest.expect("the simulator's world")
    };
    std::thread::sleep(Duration::from_millis(1500));
    let first = vehicle_at();
    std::thread::sleep(Duration::from_secs(2));
    let then = vehicle_at();
    let moved = (0..3)
        .map(|k| (then[k] - first[k]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(moved < 0.03, "the vehicle moved {moved} m while paused");
    assert_eq!(demo.progress().unwrap().0, at, "it went on while paused");
    let resumed = say("resume");
    assert_eq!(resumed["acknowledged"], true, "{resumed}");
    assert_ne!(resumed["state"], "Paused", "{resumed}");
    demo.wait_for_action(at + 2);
    let aborted = say("abort");
    assert_eq!(aborted["acknowledged"], true, "{aborted}");
    assert_eq!(aborted["state"], "Aborted", "{aborted}");
    assert!(
        states
            .wait(
                MissionState::Aborted,
                "operator",
                Instant::now() - Duration::from_secs(10),
                Duration::from_secs(1)
            )
            .is_some(),
        "{}",
        states.all()
    );
    // The demo ends on the abort, its report saying so, and the marker map matches the world:
    // every marker where the map says (on the ground, or in the gripper).
    let (status, report, log) = demo.end();
    assert!(!status.success(), "{log}");
    assert!(
        report["aborted"].as_str().unwrap().contains("operator"),
        "{report}"
    );
    assert_eq!(report["marker_map_matches_truth"], true, "{report}");
    assert!(log.contains("the mission was aborted"), "{log}");
    // A command with no mission to answer it is named.
    let out = s.output(
        env!("CARGO_BIN_EXE_breadcrumb"),
        &[
            "mission",
            "pause",
            "--namespace",
            "nobody-here",
            "--timeout",
            "0.5",
        ],
    );
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("not acknowledged") && err.contains("no mission status"),
        "{err}"
    );
}

/// The request-response traffic of a build, through the journal its servers publish: the
/// planner's, bookkeeping's and the manipulator's requests each with its reply (paired by
/// sequence), a marker request and a put-down per marker move, each payload its type's.
fn assert_journaled(recording: &Path, report: &Value) {
    use breadcrumb_interfaces::topics::JOURNAL;
    use breadcrumb_interfaces::wire::checked_from_bytes;
    use breadcrumb_interfaces::{JournalHeader, JournalKind};
    let bytes = std::fs::read(recording).unwrap();
    let n = size_of::<JournalHeader>();
    let mut entries: Vec<(JournalHeader, Vec<u8>)> = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic == JOURNAL.name {
            let header: JournalHeader = checked_from_bytes(&m.data[..n]).unwrap();
            assert_eq!(header.payload_len as usize, m.data.len() - n);
            entries.push((header, m.data[n..].to_vec()));
        }
    }
    let of = |topic: &str, kind: JournalKind| -> Vec<&(JournalHeader, Vec<u8>)> {
        entries
            .iter()
            .filter(|(h, _)| h.topic.as_str() == topic && h.kind == kind)
            .collect()
    };
    for topic in [
        "planner/requests",
        "bookkeeping/marker_requests",
        "vehicle/manipulator",
    ] {
        let (requests, replies) = (
            of(topic, JournalKind::Request),
            of(topic, JournalKind::Reply),
        );
        assert!(!requests.is_empty(), "{topic}: nothing journaled");
        assert_eq!(
            requests.len(),
            replies.len(),
            "{topic}: a request without its reply"
        );
        for (reply, _) in &replies {
            assert!(
                requests.iter().any(|(q, _)| q.service == reply.service
                    && q.sequence == reply.request_sequence
                    && q.stamp_ns <= reply.stamp_ns),
                "{topic}: a reply to no request: {reply:?}"
            );
        }
    }
    let marker_requests = of("bookkeeping/marker_requests", JournalKind::Request);
    let moves = report["marker_moves"].as_u64().unwrap() as usize;
    // A pick-up and a put-down per move.
    assert!(
        marker_requests.len() >= 2 * moves,
        "{} for {moves} moves",
        marker_requests.len()
    );
    let (header, payload) = marker_requests[0];
    let (request_type, _) = MARKER_REQUESTS
        .type_name()
        .split_once(" -> ")
        .map(|(q, r)| (q.to_owned(), r.to_owned()))
        .unwrap();
    assert_eq!(header.type_name.as_str(), request_type);
    checked_from_bytes::<breadcrumb_interfaces::MarkerRequest>(payload).unwrap();
}

#[test]
fn a_killed_mission_resumes_without_repeating_or_skipping_an_action() {
    let _one = one_graph();
    let s = Setup::new("mkill");
    let demo = Demo::start(&s, "pyramid:3,1");
    demo.wait_for_action(4);
    sigkill(demo.pid("mission"));
    demo.wait_for_action(8);
    sigkill(demo.pid("mission"));
    let (report, log) = demo.finish();
    assert_built(&report, &log);
    assert_eq!(report["restarts"], 2, "{report}");
    assert!(log.contains("mission: resuming plan"), "{log}");
}

#[test]
fn a_starved_camera_makes_the_mission_hold_and_say_why() {
    let _one = one_graph();
    let s = Setup::new("starve");
    let demo = Demo::start(&s, "pyramid:3,1");
    demo.wait_for_action(3);
    let node =
        breadcrumb_interfaces::process::node(&format!("test-{}", std::process::id())).unwrap();
    let ns = Namespace::new(&s.ns).unwrap();
    let status = breadcrumb_interfaces::topics::MISSION_STATUS
        .subscriber(&node, &ns)
        .unwrap();
    let camera =
        rustix::process::Pid::from_raw(i32::try_from(demo.pid("camera")).unwrap()).unwrap();
    rustix::process::kill_process(camera, rustix::process::Signal::STOP).unwrap();
    let before = demo.progress().unwrap().0;
    let mut held = None;
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(4) {
        while let Some(m) = status
            .receive()
            .unwrap()
            .map(|d| d.valid().expect("a valid sample"))
        {
            if m.state == breadcrumb_interfaces::MissionState::HoldingStalePose {
                held = Some(m.reason.as_str().to_owned());
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    // No frames: nothing may be done (at most the step under way when the camera stopped).
    let during = demo.progress().unwrap().0;
    rustix::process::kill_process(camera, rustix::process::Signal::CONT).unwrap();
    let reason = held.unwrap_or_else(|| panic!("the mission never held:\n{}", demo.log()));
    assert!(reason.contains("old"), "{reason}");
    assert!(during <= before + 1, "acted blind: {before} -> {during}");
    let (report, log) = demo.finish();
    assert_built(&report, &log);
    assert!(f(&report, "held_for_certainty_s") >= 3.0, "{report}");
}

#[test]
fn every_service_on_the_runtime_describes_the_ports_it_opens() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("map.json");
    let initial = dir.path().join("initial.json");
    std::fs::write(&initial, r#"{"markers":[]}"#).unwrap();
    let progress = dir.path().join("mission.json");
    let plans = dir.path().join("plans");
    let (store, initial) = (store.to_str().unwrap(), initial.to_str().unwrap());
    let (progress, plans) = (progress.to_str().unwrap(), plans.to_str().unwrap());
    let cases: [(&str, Vec<&str>); 11] = [
        ("breadcrumb-noise", vec![]),
        ("breadcrumb-fusion", vec![]),
        // A constant attitude: no attitude topic read.
        ("breadcrumb-fusion", vec!["--attitude", "constant:1,0,0,0"]),
        ("breadcrumb-detector", vec![]),
        ("breadcrumb-detector-truth", vec![]),
        ("breadcrumb-camera", vec!["--source", "sim"]),
        ("breadcrumb-sim", vec![]),
        (
            "breadcrumb-bookkeeping",
            vec!["--store", store, "--initial", initial],
        ),
        ("breadcrumb-planner", vec!["--out-dir", plans]),
        ("breadcrumb-mission", vec!["--progress", progress]),
        (
            "breadcrumb-mavlink",
            vec!["--endpoint", "udpin:127.0.0.1:0"],
        ),
    ];
    for (binary, args) in cases {
        let ns = format!("test-describe-{}/{binary}", std::process::id());
        breadcrumb_node::testing::check_describe(&bin_dir().join(binary), &args, &[], &ns)
            .unwrap_or_else(|e| panic!("{binary}: {e}"));
    }
}

#[test]
fn the_shipped_graphs_pass_the_check_and_build_toml_draws_the_real_flow() {
    let s = Setup::new("shipped");
    let graphs = Path::new(env!("CARGO_MANIFEST_DIR")).join("graphs");
    for name in [
        "localize.toml",
        "build.toml",
        "perception.toml",
        "replay.toml",
    ] {
        let path = graphs.join(name);
        let out = s
            .command(&["graph", "check", path.to_str().unwrap()])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{name}: {}",
            String::from_utf8_lossy(&out.stdout)
        );
        assert!(out.stdout.is_empty(), "{name}");
    }
    let build = graphs.join("build.toml");
    let out = s
        .command(&["graph", "dot", build.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    let dot = String::from_utf8(out.stdout).unwrap();
    assert!(dot.starts_with("digraph \"build.toml\" {"), "{dot}");
    for line in [
        // Services are boxes, topics ellipses (requests dashed).
        r#""camera" [shape=box];"#,
        r#""camera/frames" [shape=ellipse, label="camera/frames"];"#,
        r#""bookkeeping/marker_requests" [shape=ellipse, label="bookkeeping/marker_requests", style=dashed];"#,
        // A frame's way to a pose, from the ports the binaries describe.
        r#""sim" -> "sim/world";"#,
        r#""sim/world" -> "camera";"#,
        r#""camera" -> "camera/frames";"#,
        r#""camera/frames" -> "detector";"#,
        r#""bookkeeping/marker_map" -> "detector";"#,
        r#""detector/observations" -> "noise";"#,
        r#""noise/covariances" -> "fusion";"#,
        r#""vehicle/attitude" -> "fusion";"#,
        r#""fusion" -> "fusion/pose";"#,
        // The mission flies on the pose, asks bookkeeping and the vehicle, steers the sim.
        r#""fusion/pose" -> "mission";"#,
        r#""planner/plan" -> "mission";"#,
        r#""mission" -> "bookkeeping/marker_requests" [style=dashed];"#,
        r#""bookkeeping/marker_requests" -> "bookkeeping" [style=dashed];"#,
        r#""mission" -> "vehicle/manipulator" [style=dashed];"#,
        r#""vehicle/manipulator" -> "sim" [style=dashed];"#,
        r#""mission" -> "vehicle/setpoint";"#,
        r#""vehicle/setpoint" -> "sim";"#,
    ] {
        assert!(dot.lines().any(|l| l.trim() == line), "{line} in\n{dot}");
    }
    // localize.toml's simulator flies its own path: it reads no setpoints there.
    let out = s
        .command(&[
            "graph",
            "dot",
            graphs.join("localize.toml").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let dot = String::from_utf8(out.stdout).unwrap();
    assert!(!dot.contains("vehicle/setpoint"), "{dot}");
}

// ---------------------------------------------------------------------------------------------
// A hostile peer on every topic (issue 17).

/// The input `topic` of `service` in `status` (its newest process's health).
fn input_of<'a>(status: &'a Value, service: &str, topic: &str) -> &'a Value {
    let node = status["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|n| n["service"] == service)
        .max_by_key(|n| n["heartbeats"].as_u64())
        .unwrap_or_else(|| panic!("no health of {service} in {status}"));
    node["inputs"]
        .as_array()
        .unwrap()
        .iter()
        .find(|i| i["topic"] == topic)
        .unwrap_or_else(|| panic!("{service} has no input {topic}: {status}"))
}

/// How many samples `service` refused as invalid on its input `topic`, from `status`.
fn refused_in(status: &Value, service: &str, topic: &str) -> u64 {
    input_of(status, service, topic)["invalid"]
        .as_u64()
        .unwrap_or_else(|| panic!("{service} on {topic}: no count in {status}"))
}

/// A foreign same-user peer in a test's namespace: it sends what breaks each registered
/// topic's types ([`breadcrumb_interfaces::registry::TopicInfo::hostile`]).
struct Peer {
    node: iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>,
    ns: Namespace,
    registry: Vec<breadcrumb_interfaces::registry::TopicInfo>,
}

impl Peer {
    fn new(s: &Setup) -> Self {
        Self {
            node: breadcrumb_interfaces::process::node(&format!("hostile-{}", std::process::id()))
                .unwrap(),
            ns: Namespace::new(&s.ns).unwrap(),
            registry: breadcrumb_interfaces::registry::registry(),
        }
    }

    /// Sends `topic`'s hostile samples (or requests); asserts there was something to break.
    fn attack(&self, topic: &str) {
        let info = self
            .registry
            .iter()
            .find(|t| t.name == topic)
            .unwrap_or_else(|| panic!("{topic} is not registered"));
        let sent = (info.hostile)(&self.node, &self.ns).unwrap_or_else(|e| panic!("{topic}: {e}"));
        assert!(sent > 0, "{topic}: nothing to break");
    }
}

/// Waits until `service` is stopped in the supervisor's `services` (after its SIGTERM).
fn wait_stopped(service: &str, services: impl Fn() -> Vec<Value>) {
    let t0 = Instant::now();
    while services()
        .iter()
        .any(|x| x["name"] == service && x["state"] != "stopped")
    {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "{service} did not stop"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The graph at `path` as the supervisor reads it.
fn parsed(path: &Path) -> breadcrumb_runtime::graph::Graph {
    let search = breadcrumb_runtime::graph::BinarySearch {
        dirs: vec![bin_dir()],
    };
    breadcrumb_runtime::graph::Graph::parse(&std::fs::read_to_string(path).unwrap(), path, &search)
        .unwrap()
}

/// `service` of `graph` started by the test as the supervisor starts it (its arguments with
/// `edit` applied to them), once it is ready.
fn respawn(
    s: &Setup,
    graph: &breadcrumb_runtime::graph::Graph,
    service: &str,
    edit: impl FnOnce(&mut Vec<String>),
) -> Process {
    let spec = graph.services.iter().find(|x| x.name == service).unwrap();
    let dirs = breadcrumb_runtime::graph::Placeholders {
        graph_dir: &graph.dir,
        run_dir: &s.run_dir(),
        state_dir: &s.state_dir(),
    };
    let mut args = spec.expanded_args(&dirs);
    edit(&mut args);
    let mut cmd = s.0.command(&spec.binary);
    cmd.args(args).envs(spec.expanded_env(&dirs));
    let again = Process::spawn(&mut cmd);
    again.expect_ready(Duration::from_secs(60));
    again
}

/// The built-in graph `name` with every service's restart `on-failure`, written into the test's
/// directory (with `localize.toml`, which the others extend): a service the test stops (SIGTERM:
/// exit 0) stays stopped, so the peer can take its topics.
fn stopped_stays_stopped(s: &Setup, name: &str) -> PathBuf {
    let on_failure = [("restart = \"always\"", "restart = \"on-failure\"")];
    let path = s.write("localize.toml", &graph(&on_failure));
    if name == "localize.toml" {
        return path;
    }
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("graphs")
        .join(name);
    s.write(name, &std::fs::read_to_string(shipped).unwrap())
}

#[test]
fn a_hostile_peer_on_every_topic_crashes_nothing_and_each_refusal_is_counted() {
    let _one = one_graph();
    let s = Setup::new("hostile");
    let path = stopped_stays_stopped(&s, "localize.toml");
    let up = s.up(&path, &[]);
    let graph = parsed(&path);
    let peer = Peer::new(&s);
    // Each producer in turn, its consumers' counters kept: a service is attacked on its inputs
    // only after it was restarted itself.
    let producers: [(&str, &[&str]); 6] = [
        ("fusion", &["fusion/pose"]),
        ("noise", &["noise/covariances"]),
        ("detector", &["detector/observations"]),
        ("bookkeeping", &["bookkeeping/marker_map"]),
        ("camera", &["camera/frames", "camera/frame_truth"]),
        ("sim", &["sim/world", "vehicle/attitude"]),
    ];
    let mut covered: Vec<&str> = Vec::new();
    let mut replacements = Vec::new();
    for (service, topics) in producers {
        signal(up.pid(service).unwrap(), rustix::process::Signal::TERM);
        wait_stopped(service, || up.services());
        for topic in topics {
            peer.attack(topic);
            covered.push(topic);
        }
        std::thread::sleep(Duration::from_millis(300));
        // The real producer again, as the graph starts it.
        replacements.push(respawn(&s, &graph, service, |_| {}));
    }
    // Request services get hostile clients beside the real ones; the health topic, which every
    // node publishes, a hostile publisher beside them; the topics of the build graph's services
    // a hostile publisher with nobody to take its place from (their consumers are attacked in
    // the build graph, the next test).
    for info in &peer.registry {
        if !covered.contains(&info.name) {
            peer.attack(info.name);
            covered.push(info.name);
        }
    }
    assert_eq!(covered.len(), peer.registry.len(), "every registered topic");

    // Nothing crashed: every service of the graph is up (the supervisor's or the test's), none
    // restarted, every one the test stopped ended by its SIGTERM (exit 0).
    for x in up.services() {
        let name = x["name"].as_str().unwrap();
        assert_eq!(x["restarts"], 0, "{name} was restarted:\n{}", up.log());
        assert!(
            x["last_exit"].is_null() || x["last_exit"] == "exit status 0",
            "{name}: {}\n{}",
            x["last_exit"],
            up.log()
        );
        let by_test = producers.iter().any(|(p, _)| *p == name);
        assert!(
            by_test || x["state"] == "ready",
            "{name} is {}:\n{}",
            x["state"],
            up.log()
        );
    }
    for p in &mut replacements {
        assert!(
            p.try_wait().is_none(),
            "a restarted producer exited: {}",
            p.stderr()
        );
    }
    // Each consumer names what it refused, and the loop localizes at the camera's rate (once
    // the simulator, started again last, has the camera rendering again).
    std::thread::sleep(Duration::from_secs(3));
    let status = s.json(&["status", "--namespace", &s.ns, "--seconds", "5"]);
    // What the peer sent that breaks the boundary's checks (codes, counts) is refused there;
    // NaN passes the boundary (a number is a number) and is the stages' to refuse.
    for (service, topic) in [
        ("camera", "sim/world"),
        ("detector", "camera/frames"),
        ("detector", "bookkeeping/marker_map"),
        ("noise", "detector/observations"),
        ("fusion", "detector/observations"),
        ("fusion", "noise/covariances"),
        ("fusion", "bookkeeping/marker_map"),
        ("fusion", "vehicle/attitude"),
        ("bookkeeping", "bookkeeping/marker_requests"),
        ("sim", "vehicle/manipulator"),
    ] {
        assert!(
            refused_in(&status, service, topic) >= 1,
            "{service} on {topic}: {status}"
        );
    }
    let rate = |topic: &str| {
        status["topics"]
            .as_array()
            .unwrap()
            .iter()
            .find(|t| t["name"] == topic)
            .map(|t| f(t, "rate_hz"))
            .unwrap()
    };
    // Every frame the camera renders becomes a pose: 15 Hz on a quiet machine (15.65 measured),
    // less where the debug binaries share two busy cores, so the rate asked of the camera here
    // only says the loop runs at all; that it keeps up with the camera is the test.
    let (frames, poses) = (rate("camera/frames"), rate("fusion/pose"));
    // The figure itself, for a release run of this test (`cargo test --release`) to quote.
    eprintln!("after the attack: camera/frames at {frames:.2} Hz, fusion/pose at {poses:.2} Hz");
    assert!(
        frames >= 5.0 && poses >= 0.9 * frames,
        "after the attack: frames at {frames} Hz, poses at {poses} Hz: {status}"
    );
    drop(replacements);
    drop(up);
}

/// The consumers only the build graph runs, attacked while a structure is built: the mission on
/// the pose (while it flies) and on the plan (while it waits for one), the simulator on the
/// setpoints, the planner on its requests. Each refuses and counts, and the build still ends
/// with every block placed once and the world matching the plan.
#[test]
fn a_hostile_peer_in_the_build_graph_crashes_no_consumer_and_the_build_completes() {
    let _one = one_graph();
    let s = Setup::new("hostile-build");
    let path = stopped_stays_stopped(&s, "build.toml");
    let graph = parsed(&path);
    let demo = Demo::start_graph(&s, "pyramid:3,1", Some(&path));
    let peer = Peer::new(&s);
    let status = || s.json(&["status", "--namespace", &s.ns, "--seconds", "1"]);
    let stop = |service: &str| {
        signal(demo.pid(service), rustix::process::Signal::TERM);
        wait_stopped(service, || demo.services());
    };
    demo.wait_for_action(2);

    // The pose, while the mission flies (it holds without one).
    stop("fusion");
    peer.attack("fusion/pose");
    std::thread::sleep(Duration::from_millis(500));
    let fusion = respawn(&s, &graph, "fusion", |_| {});
    let after = status();
    assert!(
        refused_in(&after, "mission", "fusion/pose") >= 1,
        "the mission on fusion/pose: {after}"
    );

    // The setpoints, with the mission stopped (the vehicle holds on its last one).
    stop("mission");
    peer.attack("vehicle/setpoint");
    std::thread::sleep(Duration::from_millis(500));
    let after = status();
    let sim = input_of(&after, "sim", "vehicle/setpoint");
    assert!(
        sim["invalid"].as_u64().unwrap() >= 1
            && sim["last_invalid"]
                .as_str()
                .unwrap()
                .contains("refused by the service"),
        "the simulator on vehicle/setpoint: {after}"
    );

    // The plan, with the planner stopped, to a mission waiting for one (its own progress file,
    // so it does not resume the build's): refused, not flown, not saved.
    stop("planner");
    let fresh = s.path().join("fresh-mission.json");
    let waiting = respawn(&s, &graph, "mission", |args| {
        let i = args.iter().position(|a| a == "--progress").unwrap();
        args[i + 1] = fresh.display().to_string();
    });
    peer.attack("planner/plan");
    std::thread::sleep(Duration::from_millis(500));
    let after = status();
    let plans = input_of(&after, "mission", "planner/plan");
    assert!(
        plans["invalid"].as_u64().unwrap() >= 2
            && plans["last_invalid"]
                .as_str()
                .unwrap()
                .contains("refused by the service"),
        "the waiting mission on planner/plan (codes at the boundary, NaN by the mission): {after}"
    );
    assert!(
        !fresh.exists(),
        "a hostile plan was taken:\n{}",
        waiting.stderr()
    );
    assert!(waiting.terminate(Duration::from_secs(10)).success());

    // The planner's requests, from hostile clients beside the demo's.
    let planner = respawn(&s, &graph, "planner", |_| {});
    peer.attack("planner/requests");
    std::thread::sleep(Duration::from_millis(500));
    let after = status();
    assert!(
        refused_in(&after, "planner", "planner/requests") >= 1,
        "the planner on planner/requests: {after}"
    );

    // The build goes on from the saved progress and ends as a clean build does.
    let mut mission = respawn(&s, &graph, "mission", |_| {});
    let services = demo.services();
    let (report, log) = demo.finish();
    assert_built(&report, &log);
    assert_eq!(report["restarts"], 0, "{report}");
    for x in services {
        let name = x["name"].as_str().unwrap();
        assert!(
            x["last_exit"].is_null() || x["last_exit"] == "exit status 0",
            "{name}: {}\n{log}",
            x["last_exit"]
        );
    }
    for mut p in [fusion, planner] {
        assert!(p.try_wait().is_none(), "{}", p.stderr());
    }
    assert!(mission.try_wait().is_none(), "{}", mission.stderr());
    assert!(
        mission.stderr().contains("resuming plan"),
        "{}",
        mission.stderr()
    );
}

// ---------------------------------------------------------------------------------------------
// The recorder (issue 18).

/// The offset of the top-level `u64` field `name` of the struct `type_name`, from a recorded
/// schema's layouts: the file decoded with what it says of itself.
fn offset_in_schema(schema: &Value, type_name: &str, name: &str) -> Option<usize> {
    let layout = schema["layouts"]
        .as_array()?
        .iter()
        .find(|l| l["type_name"] == type_name)?;
    let field = layout["fields"]
        .as_array()?
        .iter()
        .find(|f| f["name"] == name && f["type"]["name"] == "u64")?;
    usize::try_from(field["offset"].as_u64()?).ok()
}

/// Counts the poses on `fusion/pose` in `s`'s namespace (located ones only if `located`) from
/// frames stamped after `after_ns`: for at least `min`, then on until `poses` have come or
/// `limit` has passed. A slow machine so runs as many frames as a fast one, and a dead loop
/// still ends (with the count the test then asserts on).
fn count_poses(
    s: &Setup,
    after_ns: u64,
    located: bool,
    (min, poses, limit): (Duration, u64, Duration),
) -> u64 {
    let node =
        breadcrumb_interfaces::process::node(&format!("test-{}", std::process::id())).unwrap();
    let subscriber = POSE
        .subscriber(&node, &Namespace::new(&s.ns).unwrap())
        .unwrap();
    let t0 = Instant::now();
    let mut n = 0;
    while t0.elapsed() < min || (n < poses && t0.elapsed() < limit) {
        while let Some(p) = subscriber
            .receive()
            .unwrap()
            .map(|d| d.valid().expect("a valid pose"))
        {
            if p.source_stamp_ns > after_ns && (!located || p.status == FusionStatus::Ok) {
                n += 1;
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    n
}

/// The localization graph with a recorder (its graph file attached), run once every service
/// is ready for `seconds` and on until `poses` poses have come (two minutes at most), then
/// stopped: the recording, the graph's text and the run's log.
fn record_localize(s: &Setup, seconds: u64, poses: u64) -> (PathBuf, String, String) {
    let out = s.path().join("run.mcap");
    let mut text = graph(&[]);
    let attached = s.path().join("localize.toml");
    text.push_str(&format!(
        // At the scheduler's default priority: the whole-graph tests share two CPUs with the
        // other tests, and a recorder at its default `nice 10` yields to them until a frame
        // goes by (the bench measures the default's cost).
        "\n[[service]]\nname = \"recorder\"\nbinary = \"breadcrumb-recorder\"\nargs = [\"--out\", \"{}\", \"--attach\", \"{}\", \"--nice\", \"0\"]\n",
        out.display(),
        attached.display()
    ));
    let path = s.write("localize.toml", &text);
    let up = s.up(&path, &[]);
    wait_all_ready(s, &up);
    let run = (
        Duration::from_secs(seconds),
        poses,
        Duration::from_secs(120),
    );
    count_poses(s, 0, false, run);
    let log = up.log();
    drop(up); // SIGTERM: the recorder writes its summary
    (out, text, log)
}

/// Until every service of `up` is ready (a minute at most).
fn wait_all_ready(s: &Setup, up: &Up) {
    let t0 = Instant::now();
    while s.status_file_json().is_none_or(|v| {
        v["services"]
            .as_array()
            .is_none_or(|a| a.iter().any(|x| x["state"] != "ready"))
    }) {
        assert!(t0.elapsed() < Duration::from_secs(60), "{}", up.log());
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn a_recorded_localize_run_reads_back_with_every_flowing_topic_whole_and_in_order() {
    let _one = one_graph();
    let s = Setup::new("record");
    let (out, text, log) = record_localize(&s, 6, 75);
    let bytes = std::fs::read(&out).unwrap_or_else(|e| panic!("{}: {e}\n{log}", out.display()));

    // Read with the mcap crate's reader (not the recorder's code): a summary, a channel per
    // registered stream, the graph attached.
    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .unwrap_or_else(|| panic!("no summary: the recorder did not finish\n{log}"));
    let registry = breadcrumb_interfaces::registry::registry();
    let streams: Vec<_> = registry.iter().filter(|t| t.tap.is_some()).collect();
    let views = breadcrumb_view::channels();
    assert_eq!(
        summary.channels.len(),
        streams.len() + views.len(),
        "{:?}",
        summary.channels
    );
    assert_eq!(summary.attachment_indexes.len(), 1);
    let attachment = mcap::read::attachment(&bytes, &summary.attachment_indexes[0]).unwrap();
    assert_eq!(attachment.data.as_ref(), text.as_bytes());
    let mut per_topic: std::collections::BTreeMap<String, Vec<(u64, Vec<u8>)>> =
        std::collections::BTreeMap::new();
    let mut sequences: std::collections::BTreeMap<String, Vec<u32>> = Default::default();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        sequences
            .entry(m.channel.topic.clone())
            .or_default()
            .push(m.sequence);
        per_topic
            .entry(m.channel.topic.clone())
            .or_default()
            .push((m.log_time, m.data.into_owned()));
    }
    // Every stream of the loop flowed and was recorded whole: the frame sequence numbers each
    // carries (read at the offset its recorded schema gives) follow one another without a gap
    // where the producer sends every frame (the camera), and only rise where a stage may skip
    // a frame it fell behind on; its log times (the messages' own stamps) never go back.
    for (topic, seq_field, every) in [
        ("camera/frames", "seq", true),
        ("camera/frame_truth", "frame_seq", true),
        ("detector/observations", "frame_seq", false),
        ("noise/covariances", "frame_seq", false),
        ("fusion/pose", "frame_seq", false),
    ] {
        let messages = per_topic
            .get(topic)
            .unwrap_or_else(|| panic!("nothing recorded on {topic}: {:?}", per_topic.keys()));
        assert!(messages.len() >= 20, "{topic}: {} messages", messages.len());
        let channel = summary
            .channels
            .values()
            .find(|c| c.topic == topic)
            .unwrap();
        let schema_record = channel.schema.as_ref().unwrap();
        let schema: Value = serde_json::from_slice(&schema_record.data).unwrap();
        // A slice topic's message starts with its header: the second layout.
        let type_name = schema["layouts"]
            .as_array()
            .unwrap()
            .iter()
            .rev()
            .find_map(|l| l["type_name"].as_str())
            .unwrap()
            .to_owned();
        let at = offset_in_schema(&schema, &type_name, seq_field)
            .unwrap_or_else(|| panic!("{topic}: no {seq_field} in {schema}"));
        let seqs: Vec<u64> = messages
            .iter()
            .map(|(_, d)| u64::from_le_bytes(d[at..at + 8].try_into().unwrap()))
            .collect();
        assert!(
            seqs.windows(2)
                .all(|w| if every { w[1] == w[0] + 1 } else { w[1] > w[0] }),
            "{topic}: a gap in {seqs:?}"
        );
        assert!(
            messages.windows(2).all(|w| w[0].0 <= w[1].0),
            "{topic}: log times go back"
        );
    }
    for topic in [
        "vehicle/attitude",
        "sim/world",
        "bookkeeping/marker_map",
        "node/health",
    ] {
        assert!(per_topic.contains_key(topic), "nothing recorded on {topic}");
    }

    // Recorded plus missing equals sent. The recorder's counts (its `recorder` metadata
    // record) say what it wrote of each stream, which is what the file holds; on a topic
    // whose messages count what their publisher sent, the numbers between the first and the
    // last message recorded are all there: none missing, none dropped.
    let index = summary
        .metadata_indexes
        .iter()
        .find(|m| m.name == "recorder")
        .unwrap_or_else(|| panic!("no counts\n{log}"));
    let counts = mcap::read::metadata(&bytes, index).unwrap().metadata;
    for info in &streams {
        let c: Value = serde_json::from_str(&counts[info.name]).unwrap();
        let in_file = per_topic.get(info.name).map_or(0, Vec::len);
        assert_eq!(
            c["recorded"].as_u64(),
            Some(in_file as u64),
            "{}: {c}",
            info.name
        );
        assert_eq!(c["refused"], 0, "{}: {c}", info.name);
        assert_eq!(c["missing"], 0, "{}: {c}", info.name);
    }
    // On a value topic of one publisher a message's sequence is its publisher's count of what
    // it sent (its header's): from the first recorded on, every one is in the file.
    let mut counted = 0;
    for info in &streams {
        let one = info.qos.is_some_and(|q| q.max_publishers == 1);
        let Some(seqs) = sequences.get(info.name) else {
            continue;
        };
        if !one || info.kind != breadcrumb_interfaces::registry::TopicKind::PublishSubscribe {
            continue;
        }
        assert!(
            seqs.windows(2).all(|w| w[1] == w[0] + 1),
            "{}: its publisher sent messages the file lacks: {seqs:?}",
            info.name
        );
        // Its log times (its own stamps, or when they were taken) never go back either.
        let messages = &per_topic[info.name];
        assert!(
            messages.windows(2).all(|w| w[0].0 <= w[1].0),
            "{}: log times go back",
            info.name
        );
        counted += 1;
    }
    assert!(counted >= 6, "{:?}", sequences.keys());
    // Every stream's log times never go back, a channel of several publishers too.
    for (topic, messages) in &per_topic {
        assert!(
            messages.windows(2).all(|w| w[0].0 <= w[1].0),
            "{topic}: log times go back"
        );
    }
    // Each node's heartbeats, by their own sequence: every one from the first recorded on.
    let mut beats: std::collections::BTreeMap<String, Vec<u64>> = Default::default();
    for (_, data) in &per_topic["node/health"] {
        let h: breadcrumb_interfaces::NodeHealth =
            breadcrumb_interfaces::wire::checked_from_bytes(data).unwrap();
        beats
            .entry(h.service.to_string())
            .or_default()
            .push(h.sequence);
    }
    assert!(beats.len() >= 6, "{beats:?}");
    for (service, seqs) in &beats {
        assert!(
            seqs.windows(2).all(|w| w[1] == w[0] + 1),
            "{service}: heartbeats missing in {seqs:?}"
        );
    }

    // The view channels: Foxglove's schemas (protobuf, a FileDescriptorSet that names the
    // type) for the pictures, JSON for the plot values; their messages decode with Foxglove's
    // own types, and their log times never go back either.
    let schema_of = |topic: &str| {
        let c = summary
            .channels
            .values()
            .find(|c| c.topic == topic)
            .unwrap_or_else(|| panic!("no channel {topic}"));
        let s = c.schema.as_ref().unwrap();
        (
            s.name.clone(),
            s.encoding.clone(),
            s.data.to_vec(),
            c.message_encoding.clone(),
        )
    };
    for (topic, name) in [
        (breadcrumb_view::CAMERA, "foxglove.CompressedImage"),
        (breadcrumb_view::TAGS, "foxglove.ImageAnnotations"),
        (breadcrumb_view::SCENE, "foxglove.SceneUpdate"),
        (breadcrumb_view::VEHICLE, "foxglove.SceneUpdate"),
        (breadcrumb_view::TF, "foxglove.FrameTransforms"),
    ] {
        let (schema, encoding, data, message_encoding) = schema_of(topic);
        assert_eq!(
            (
                schema.as_str(),
                encoding.as_str(),
                message_encoding.as_str()
            ),
            (name, "protobuf", "protobuf")
        );
        let short = name.trim_start_matches("foxglove.");
        assert!(
            data.windows(short.len()).any(|w| w == short.as_bytes()),
            "{topic}: the descriptor set does not name {short}"
        );
    }
    let (_, encoding, _, message_encoding) = schema_of(breadcrumb_view::LOOP);
    assert_eq!(
        (encoding.as_str(), message_encoding.as_str()),
        ("jsonschema", "json")
    );
    let on = |topic: &str| {
        per_topic
            .get(topic)
            .unwrap_or_else(|| panic!("nothing on {topic}: {:?}", per_topic.keys()))
    };
    use foxglove::Decode as _;
    let images = on(breadcrumb_view::CAMERA);
    // Five images a second (the recorder's default) of 6 s of frames.
    assert!(images.len() >= 20, "{} images", images.len());
    let image = foxglove::schemas::CompressedImage::decode(&images[0].1[..]).unwrap();
    assert_eq!(image.format, "jpeg");
    assert_eq!(&image.data[..2], &[0xFF, 0xD8]);
    let tags = on(breadcrumb_view::TAGS);
    assert!(tags.iter().any(|(_, d)| {
        !foxglove::schemas::ImageAnnotations::decode(&d[..])
            .unwrap()
            .points
            .is_empty()
    }));
    let scene =
        foxglove::schemas::SceneUpdate::decode(&on(breadcrumb_view::SCENE).last().unwrap().1[..])
            .unwrap();
    let markers = scene.entities.iter().find(|e| e.id == "markers").unwrap();
    assert_eq!(markers.texts.len(), 12, "the field's 12 markers");
    let vehicle =
        foxglove::schemas::SceneUpdate::decode(&on(breadcrumb_view::VEHICLE)[0].1[..]).unwrap();
    assert_eq!(
        vehicle.entities[0].spheres.len(),
        1,
        "the covariance ellipsoid"
    );
    foxglove::schemas::FrameTransforms::decode(&on(breadcrumb_view::TF)[0].1[..]).unwrap();
    let values: Value =
        serde_json::from_slice(&on(breadcrumb_view::LOOP).last().unwrap().1).unwrap();
    assert_eq!(values["status"], "Ok", "{values}");
    assert!(values["certainty"].as_f64().unwrap() > 0.0, "{values}");
    // (The localize graph has no mission: `/view/mission` stays empty.)
    for c in &views {
        let m = per_topic.get(c.topic).map_or(&[][..], Vec::as_slice);
        assert!(
            m.windows(2).all(|w| w[0].0 <= w[1].0),
            "{}: log times go back",
            c.topic
        );
    }
}

#[test]
fn a_recorder_at_a_full_disk_stops_saying_why_and_the_loop_goes_on() {
    let _one = one_graph();
    let s = Setup::new("full");
    let out = s.path().join("full.mcap");
    let mut text = graph(&[]);
    // A file-size limit (util-linux's prlimit) stands in for a full disk: writing past it fails
    // (EFBIG) as writing to a full disk does (ENOSPC). Every frame: 4 MB last about a second.
    text.push_str(&format!(
        "\n[[service]]\nname = \"recorder\"\nbinary = \"/usr/bin/prlimit\"\nargs = [\"--fsize=4000000\", \"{}\", \"--out\", \"{}\"]\nrestart = \"never\"\n",
        bin_dir().join("breadcrumb-recorder").display(),
        out.display()
    ));
    let path = s.write("localize.toml", &text);
    let up = s.up(&path, &[]);
    let t0 = Instant::now();
    while !up.log().contains("writing failed") {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the recorder never failed\n{}",
            up.log()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let log = up.log();
    let line = log.lines().find(|l| l.contains("writing failed")).unwrap();
    assert!(
        line.contains("full.mcap") && line.contains("File too large"),
        "{line}"
    );
    assert!(line.contains("recorded before it: "), "{line}");
    // The loop goes on without it: located poses from frames after the failure, no service
    // restarted, the recorder failed and left alone.
    let after = (Duration::ZERO, 15, Duration::from_secs(60));
    let located = count_poses(&s, monotonic_now_ns(), true, after);
    assert!(
        located >= 15,
        "{located} poses after the recorder failed\n{}",
        up.log()
    );
    let services = up.services();
    let recorder = services.iter().find(|x| x["name"] == "recorder").unwrap();
    assert_eq!(recorder["state"], "failed", "{services:?}");
    assert!(
        services
            .iter()
            .filter(|x| x["name"] != "recorder")
            .all(|x| x["state"] == "ready" && x["restarts"] == 0),
        "{services:?}"
    );
    // The file keeps what was flushed before the failure.
    let contents = breadcrumb_recorder::contents::inspect(&out).unwrap();
    assert!(!contents.complete);
    assert!(contents.messages > 0, "{contents:?}");
}

/// The port the live view logged it listens on, once it has.
fn live_port(up: &Up) -> u16 {
    let t0 = Instant::now();
    loop {
        let log = up.log();
        if let Some(at) = log.find("live view on ws://127.0.0.1:") {
            let rest = &log[at + "live view on ws://127.0.0.1:".len()..];
            let digits: String = rest.chars().take_while(char::is_ascii_digit).collect();
            return digits.parse().unwrap();
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "no live view line\n{log}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn a_websocket_client_subscribes_to_two_live_channels_and_decodes_their_messages() {
    use foxglove::Decode as _;
    use tungstenite::Message;
    use tungstenite::client::IntoClientRequest as _;
    let _one = one_graph();
    let s = Setup::new("live");
    let mut text = graph(&[]);
    // Any free port, on loopback (the default address).
    text.push_str("\n[[service]]\nname = \"live\"\nbinary = \"breadcrumb-live\"\nargs = [\"--port\", \"0\"]\n");
    let path = s.write("localize.toml", &text);
    let up = s.up(&path, &[]);
    wait_all_ready(&s, &up);
    let port = live_port(&up);

    // A client of the Foxglove WebSocket protocol of its own: tungstenite, the subprotocol,
    // the advertisement, a subscription, the binary message frames.
    let stream = std::net::TcpStream::connect(("127.0.0.1", port)).unwrap();
    stream
        .set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let mut request = format!("ws://127.0.0.1:{port}")
        .into_client_request()
        .unwrap();
    request
        .headers_mut()
        .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    let (mut ws, response) = tungstenite::client::client(request, stream).unwrap();
    assert_eq!(
        response.headers()["Sec-WebSocket-Protocol"],
        "foxglove.sdk.v1"
    );
    let mut channels: std::collections::BTreeMap<String, (u64, String)> = Default::default();
    let t0 = Instant::now();
    while !(channels.contains_key(breadcrumb_view::CAMERA)
        && channels.contains_key(breadcrumb_view::LOOP))
    {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "no advertisement: {channels:?}\n{}",
            up.log()
        );
        if let Message::Text(t) = ws.read().unwrap() {
            let v: Value = serde_json::from_str(&t).unwrap();
            if v["op"] == "advertise" {
                for c in v["channels"].as_array().unwrap() {
                    channels.insert(
                        c["topic"].as_str().unwrap().to_owned(),
                        (
                            c["id"].as_u64().unwrap(),
                            c["schemaName"].as_str().unwrap().to_owned(),
                        ),
                    );
                }
            }
        }
    }
    assert_eq!(
        channels.len(),
        breadcrumb_view::channels().len(),
        "{channels:?}"
    );
    assert_eq!(
        channels[breadcrumb_view::CAMERA].1,
        "foxglove.CompressedImage"
    );
    let subscribe = serde_json::json!({"op": "subscribe", "subscriptions": [
        {"id": 1, "channelId": channels[breadcrumb_view::CAMERA].0},
        {"id": 2, "channelId": channels[breadcrumb_view::LOOP].0},
    ]});
    ws.send(Message::Text(subscribe.to_string().into()))
        .unwrap();
    let (mut images, mut values) = (0, 0);
    let t0 = Instant::now();
    while images < 3 || values < 10 {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "{images} images, {values} values\n{}",
            up.log()
        );
        let Message::Binary(b) = ws.read().unwrap() else {
            continue;
        };
        // Message data: op 1, the subscription id, the log time, the payload.
        assert_eq!(b[0], 1);
        let subscription = u32::from_le_bytes(b[1..5].try_into().unwrap());
        let log_time = u64::from_le_bytes(b[5..13].try_into().unwrap());
        assert!(log_time > 0);
        let payload = &b[13..];
        match subscription {
            1 => {
                let image = foxglove::schemas::CompressedImage::decode(payload).unwrap();
                assert_eq!(image.format, "jpeg");
                assert_eq!(&image.data[..2], &[0xFF, 0xD8]);
                images += 1;
            }
            2 => {
                let v: Value = serde_json::from_slice(payload).unwrap();
                assert!(v["status"].is_string(), "{v}");
                values += 1;
            }
            other => panic!("a message for subscription {other}"),
        }
    }
    let _ = ws.close(None);
}

/// The same binaries on the same bytes: the same poses, to the bit where both have one, but
/// for the first frames of the recording. Fusion waits for the attitude sample after a frame's
/// stamp and the detector's full passes fall on frame numbers, so a pose depends on the frames
/// and samples, not on when they came. What remains: the detector's tracking windows follow the
/// frames it took, so where one run skipped a frame (a detector that fell behind takes the
/// newest) the passes differ until the next full one, and its corners agree with a full pass's
/// to a thousandth of a pixel, not to the bit; and the recording may begin after the attitude
/// sample before its first frames, which fusion had and the re-run has not. A pose's status may
/// differ only where the marker map had not reached fusion yet (the first frames too).
fn assert_rerun_to_the_bit(rerun: &Value) {
    let frames = rerun["replay"]["replayed"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["topic"] == "camera/frames")
        .unwrap_or_else(|| panic!("no frames replayed: {rerun}"))["sent"]
        .as_u64()
        .unwrap();
    let every_frame_taken = rerun["recorded_poses"] == frames && rerun["rerun_poses"] == frames;
    if every_frame_taken {
        let first = rerun["first_recorded_frame"].as_u64().unwrap();
        let differing = rerun["differing_first_8"].as_array().unwrap();
        assert!(
            differing.iter().all(|k| k.as_u64().unwrap() < first + 3),
            "{rerun}"
        );
        assert!(rerun["differing_frames"].as_u64().unwrap() <= 3, "{rerun}");
    }
    // And where they differ, by far less than a pose's own uncertainty (half a millimetre).
    assert!(f(rerun, "max_position_diff_m") <= 1e-4, "{rerun}");
    assert!(f(rerun, "max_covariance_diff_m2") <= 1e-10, "{rerun}");
    assert!(f(rerun, "max_certainty_diff") <= 1e-6, "{rerun}");
    let changes = rerun["status_changes"].as_object().unwrap();
    assert!(
        changes.keys().all(|k| k.contains("NoUsableMarkers")),
        "{rerun}"
    );
    assert!(rerun["status_differs"].as_u64().unwrap() <= 3, "{rerun}");
}

#[test]
fn a_replayed_recording_runs_detection_noise_and_fusion_again_to_the_recorded_poses() {
    let _one = one_graph();
    let s = Setup::new("replay");
    let (out, _, log) = record_localize(&s, 8, 60);
    let rerun = s.json(&["replay", out.to_str().unwrap(), "--rerun"]);
    let recorded = rerun["recorded_poses"].as_u64().unwrap();
    let matched = rerun["matched_frames"].as_u64().unwrap();
    assert!(recorded >= 40, "{rerun}\n{log}");
    // The re-run stages take the newest frame when they fall behind, as the recorded ones
    // did; most frames are the same ones.
    assert!(matched * 10 >= recorded * 8, "{rerun}");
    assert_eq!(rerun["restarts"], 0, "{rerun}");
    assert_eq!(rerun["refused_rerun_poses"], 0, "{rerun}");
    assert_eq!(rerun["non_finite_frames"], 0, "{rerun}");
    assert_rerun_to_the_bit(&rerun);
}

#[test]
fn a_replay_at_max_rate_waits_for_the_loop_so_every_frame_is_run_again() {
    let _one = one_graph();
    let s = Setup::new("replay-max");
    let (out, _, log) = record_localize(&s, 6, 45);
    let rerun = s.json(&["replay", out.to_str().unwrap(), "--rerun", "--rate", "max"]);
    let recorded = rerun["recorded_poses"].as_u64().unwrap();
    let matched = rerun["matched_frames"].as_u64().unwrap();
    assert!(recorded >= 30, "{rerun}\n{log}");
    // Sent without waiting, the frames would flood a detector that takes the newest; paced
    // by the poses, each frame is taken, and every recorded pose has its re-run twin.
    assert!(
        rerun["rerun_poses"].as_u64().unwrap() + 2 >= recorded,
        "{rerun}"
    );
    assert!(matched + 3 >= recorded, "{rerun}");
    assert_rerun_to_the_bit(&rerun);
    let paced = &rerun["replay"]["paced"];
    assert_eq!(paced["after"], "fusion/pose", "{rerun}");
    assert!(paced["timed_out"].as_u64().unwrap() <= 2, "{rerun}");
    assert!(paced["stopped"].is_null(), "{rerun}");
}

/// A recording with one channel the replay knows (`fusion/pose`, two good messages and one of
/// the wrong size) and two it must skip (a topic it does not have, a type name it does not
/// read), unchunked so that a cut keeps the messages before it.
fn small_recording(s: &Setup) -> PathBuf {
    use breadcrumb_interfaces::layout::defined_bytes;
    let path = s.path().join("small.mcap");
    let file = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
    let mut w = mcap::WriteOptions::new()
        .use_chunks(false)
        .profile(breadcrumb_recorder::PROFILE)
        .create(file)
        .unwrap();
    let registry = breadcrumb_interfaces::registry::registry();
    let pose_info = registry.iter().find(|t| t.name == "fusion/pose").unwrap();
    let schema = serde_json::to_vec(&breadcrumb_recorder::schema_of(pose_info)).unwrap();
    let encoding = breadcrumb_recorder::MESSAGE_ENCODING;
    let layout = breadcrumb_recorder::SCHEMA_ENCODING;
    let good = w.add_schema(&pose_info.type_name, layout, &schema).unwrap();
    let old = w
        .add_schema("breadcrumb.VehicleAttitude.v0", layout, b"{}")
        .unwrap();
    let no_map = std::collections::BTreeMap::new();
    let poses = w
        .add_channel(good, "fusion/pose", encoding, &no_map)
        .unwrap();
    let unknown = w
        .add_channel(good, "fusion/old_pose", encoding, &no_map)
        .unwrap();
    let attitude = w
        .add_channel(old, "vehicle/attitude", encoding, &no_map)
        .unwrap();
    let mut bytes = Vec::new();
    let message = |channel_id, k: u64| mcap::records::MessageHeader {
        channel_id,
        sequence: u32::try_from(k).unwrap(),
        log_time: k,
        publish_time: k,
    };
    for k in 0..2u64 {
        let pose = breadcrumb_interfaces::PoseEstimate {
            frame_seq: k,
            ..Default::default()
        };
        defined_bytes(&pose, &mut bytes);
        w.write_to_known_channel(&message(poses, k), &bytes)
            .unwrap();
        w.write_to_known_channel(&message(unknown, k), &bytes)
            .unwrap();
        w.write_to_known_channel(&message(attitude, k), &[0; 8])
            .unwrap();
    }
    w.write_to_known_channel(&message(poses, 2), &bytes[..10])
        .unwrap();
    w.finish().unwrap();
    path
}

#[test]
fn replay_names_a_foreign_or_cut_file_and_what_it_skips_or_refuses() {
    let s = Setup::new("replay-bad");
    let run = |file: &Path| {
        let out = s
            .command(&["replay", file.to_str().unwrap(), "--rate", "max"])
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(!stderr.contains("panicked"), "{stderr}");
        (out.status.code(), stderr)
    };
    // Not MCAP: one error line naming the file and the problem, nothing sent.
    let foreign = s.write("notes.mcap", "these are notes, not a recording\n");
    let (code, stderr) = run(&foreign);
    assert_eq!(code, Some(1), "{stderr}");
    let errors: Vec<&str> = stderr.lines().filter(|l| l.contains("ERROR")).collect();
    assert_eq!(errors.len(), 1, "{stderr}");
    assert!(errors[0].contains("notes.mcap") && errors[0].contains("not an MCAP file"));

    // Channels it does not know are skipped and named with the reason; a message of the wrong
    // size is counted and not sent; the rest is replayed.
    let small = small_recording(&s);
    let (code, stderr) = run(&small);
    assert_eq!(code, Some(0), "{stderr}");
    assert!(
        stderr.contains("channel fusion/old_pose: no such topic"),
        "{stderr}"
    );
    assert!(
        stderr.contains("channel vehicle/attitude: recorded as breadcrumb.VehicleAttitude.v0"),
        "{stderr}"
    );
    assert!(
        stderr.contains("fusion/pose: 10 bytes are no sample of it"),
        "{stderr}"
    );
    assert!(
        stderr.contains("replayed 2 messages on 1 topics (1 refused, 2 channels skipped)"),
        "{stderr}"
    );

    // Cut short: what is before the cut is replayed, and the cut is named.
    let whole = std::fs::read(&small).unwrap();
    let cut = s.path().join("cut.mcap");
    std::fs::write(&cut, &whole[..whole.len() * 2 / 3]).unwrap();
    let (code, stderr) = run(&cut);
    assert_eq!(code, Some(0), "{stderr}");
    assert!(stderr.contains("the file ends early"), "{stderr}");

    // And --rerun of a file with nothing to compare: one line, exit 2.
    let out = s
        .command(&["replay", foreign.to_str().unwrap(), "--rerun"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.contains("not an MCAP file"), "{stderr}");
}

#[test]
fn a_recorder_killed_mid_run_leaves_a_file_with_every_message_but_the_last_second() {
    let _one = one_graph();
    let s = Setup::new("record-kill");
    let out = s.path().join("killed.mcap");
    let mut text = graph(&[]);
    // Not restarted: a new recorder would refuse to write over the file. At the scheduler's
    // default priority, as in `record_localize`.
    text.push_str(&format!(
        "\n[[service]]\nname = \"recorder\"\nbinary = \"breadcrumb-recorder\"\nargs = [\"--out\", \"{}\", \"--nice\", \"0\"]\nrestart = \"never\"\n",
        out.display()
    ));
    let path = s.write("localize.toml", &text);
    let up = s.up(&path, &[]);
    wait_all_ready(&s, &up);
    let run = (Duration::from_secs(5), 60, Duration::from_secs(120));
    count_poses(&s, 0, false, run);
    let killed_at = breadcrumb_interfaces::monotonic_now_ns();
    sigkill(up.pid("recorder").expect("the recorder runs"));
    std::thread::sleep(Duration::from_millis(500));
    let log = up.log();
    drop(up);

    // What the reader says was kept: not finished, cut inside the open chunk.
    let contents = s.json(&["record", "--recover", out.to_str().unwrap()]);
    assert_eq!(contents["complete"], false, "{contents}\n{log}");
    let cut = contents["cut_short"].as_str().unwrap();
    assert!(cut.contains("ends early"), "{cut}");
    let frames = contents["channels"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["topic"] == "camera/frames")
        .unwrap_or_else(|| panic!("no frames kept: {contents}"));
    // Every frame received more than a second before the kill is in a closed chunk; a frame's
    // own stamp is its exposure, which its rendering and the hop put up to half a second before
    // it is received.
    let last = frames["last_log_time_ns"].as_u64().unwrap();
    assert!(
        last + 1_500_000_000 >= killed_at,
        "the last frame kept is {} ms before the kill",
        (killed_at - last) / 1_000_000
    );
    // And none is missing before it: the frames kept follow one another (read with the mcap
    // crate's stream reader, which stops at the cut).
    let file = std::io::BufReader::new(std::fs::File::open(&out).unwrap());
    let mut seqs = Vec::new();
    for m in mcap::io::MessageReader::new(file) {
        let Ok(m) = m else { break };
        if m.channel.topic == "camera/frames" {
            let schema: Value =
                serde_json::from_slice(&m.channel.schema.as_ref().unwrap().data).unwrap();
            let at = offset_in_schema(&schema, "breadcrumb.FrameHeader.v1", "seq").unwrap();
            seqs.push(u64::from_le_bytes(m.data[at..at + 8].try_into().unwrap()));
        }
    }
    assert_eq!(seqs.len() as u64, frames["messages"].as_u64().unwrap());
    assert!(seqs.len() >= 30, "{} frames", seqs.len());
    assert!(
        seqs.windows(2).all(|w| w[1] == w[0] + 1),
        "a gap in {seqs:?}"
    );
}
