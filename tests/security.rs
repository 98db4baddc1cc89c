//! Trust nothing from the run directory, the state directory or another user (issue 17): the
//! run directory another user planted is refused, another user cannot reach a running graph's
//! topics, and a marker store lost mid-build is refused until the operator resets it.
//!
//! The tests that play another user run as root only (they need `setpriv` to become uid 65534);
//! as any other user they say so and pass, since they cannot be made to mean anything.

// A failed unwrap here is the test failing, which is what it should do.
#![allow(clippy::unwrap_used)]

use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use breadcrumb_test_support::{Process, Sandbox, wait_until};
use serde_json::{Value, json};

const TIMEOUT: Duration = Duration::from_secs(30);

fn bin(name: &str) -> PathBuf {
    let path = Path::new(env!("CARGO_BIN_EXE_breadcrumb"))
        .parent()
        .unwrap()
        .join(name);
    assert!(
        path.exists(),
        "{name} is not built: run `cargo build --workspace --bins` first (make test does)"
    );
    path
}

const INITIAL: &str = r#"{"markers": [
    {"id": 0, "pose": {"x_m": 0.2, "y_m": 0.2, "z_m": 0.0, "yaw_rad": 0.0}},
    {"id": 1, "pose": {"x_m": 0.6, "y_m": 0.2, "z_m": 0.0, "yaw_rad": 0.0}}
]}"#;

/// A mission's progress, one marker moved, made against the store of `epoch`.
fn progress_one_marker_moved(epoch: u64) -> String {
    json!({
        "schema": "breadcrumb.mission_progress.v1",
        "plan_id": 1,
        "cell_size_m": 0.4,
        "actions": [
            {"kind": "move_marker", "marker": 0, "from": [0, 0, 0], "to": [2, 0, 0]},
            {"kind": "place_block", "marker": 0, "from": [0, 0, 0], "to": [0, 0, 0]}
        ],
        "next_action": 1,
        "picked_up": false,
        "blocks_placed": 0,
        "markers_moved": 1,
        "held_for_certainty_s": 0.0,
        "min_certainty": null,
        "store_epoch": epoch
    })
    .to_string()
}

fn store_epoch(store: &Path) -> u64 {
    let v: Value = serde_json::from_str(&std::fs::read_to_string(store).unwrap()).unwrap();
    v["epoch"].as_u64().unwrap()
}

#[test]
fn a_marker_store_lost_mid_build_is_refused_until_the_operator_resets() {
    let sandbox = Sandbox::new("sec", "store-lost");
    let initial = sandbox.write("initial.json", INITIAL);
    let store = sandbox.path().join("state").join("marker_map.json");
    std::fs::create_dir_all(store.parent().unwrap()).unwrap();
    let progress = sandbox.path().join("state").join("mission.json");
    let bookkeeping = |extra: &[&str]| {
        let mut cmd = sandbox.command(bin("breadcrumb-bookkeeping"));
        cmd.arg("--store")
            .arg(&store)
            .arg("--initial")
            .arg(&initial)
            .args(extra);
        let p = Process::spawn(&mut cmd);
        p.expect_ready(TIMEOUT);
        p
    };
    let mission = |extra: &[&str]| {
        let mut cmd = sandbox.command(bin("breadcrumb-mission"));
        cmd.arg("--progress").arg(&progress).args(extra);
        let p = Process::spawn(&mut cmd);
        p.expect_ready(TIMEOUT);
        p
    };

    // The first run on a fresh machine needs no flag: the store is made from the initial map.
    let keeper = bookkeeping(&[]);
    let first = store_epoch(&store);
    std::fs::write(&progress, progress_one_marker_moved(first)).unwrap();
    let mut flying = mission(&[]);
    // Its own store: the mission goes on (waiting for a pose that never comes in this test).
    std::thread::sleep(Duration::from_secs(2));
    assert!(flying.try_wait().is_none(), "{}", flying.stderr());
    // SIGTERM while it waits for a pose is a stop: exit 0.
    let stopped = flying.terminate(TIMEOUT);
    assert!(stopped.success(), "{stopped}");
    drop(keeper);

    // The store is lost; bookkeeping makes a new one from the initial map (a new epoch) ...
    std::fs::remove_file(&store).unwrap();
    let keeper = bookkeeping(&[]);
    let second = store_epoch(&store);
    assert_ne!(first, second, "a new store has a new epoch");
    // ... and the mission, whose progress says a marker has moved, refuses to fly on it.
    let mut refused = mission(&[]);
    let status = refused.wait_exit(TIMEOUT).expect("the mission exits");
    assert_eq!(status.code(), Some(1), "{}", refused.stderr());
    let stderr = refused.stderr();
    assert!(
        stderr.contains("marker store was replaced") && stderr.contains("--accept-store-reset"),
        "{stderr}"
    );
    let kept: Value = serde_json::from_str(&std::fs::read_to_string(&progress).unwrap()).unwrap();
    assert_eq!(kept["store_epoch"], json!(first), "nothing done is lost");

    // The operator accepts the new store: the mission goes on and records it.
    let mut flying = mission(&["--accept-store-reset"]);
    assert!(
        wait_until(TIMEOUT, || {
            std::fs::read_to_string(&progress)
                .ok()
                .and_then(|t| serde_json::from_str::<Value>(&t).ok())
                .is_some_and(|v| v["store_epoch"] == json!(second))
        }),
        "the progress records the new store: {}",
        flying.stderr()
    );
    assert!(flying.try_wait().is_none(), "{}", flying.stderr());
    drop(flying);
    drop(keeper);

    // A store of another layout (another world) is refused by bookkeeping, naming both files;
    // --reset begins a new store and keeps the old one beside it.
    std::fs::write(&initial, INITIAL.replace("0.6", "0.9")).unwrap();
    let mut cmd = sandbox.command(bin("breadcrumb-bookkeeping"));
    cmd.arg("--store")
        .arg(&store)
        .arg("--initial")
        .arg(&initial);
    let out = cmd.output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("another initial layout") && stderr.contains("--reset"),
        "{stderr}"
    );
    assert_eq!(store_epoch(&store), second, "the store is untouched");
    let keeper = bookkeeping(&["--reset"]);
    assert_ne!(store_epoch(&store), second);
    let aside = store.with_file_name(format!("marker_map.json.{second:016x}.replaced"));
    assert!(aside.exists(), "{} is kept", aside.display());
    assert_eq!(store_epoch(&aside), second, "the old store is kept");
    drop(keeper);
}

/// Whether this test process may play another user (root, with `setpriv` at hand).
fn can_play_another_user() -> bool {
    let root = rustix::process::geteuid().is_root();
    let setpriv = Command::new("setpriv").arg("--version").output().is_ok();
    if !(root && setpriv) {
        eprintln!("skipped: playing another user needs root and setpriv");
    }
    root && setpriv
}

/// `sh -c SCRIPT` as uid / gid 65534 (nobody), with `env`.
fn as_nobody(script: &str, env: &[(&str, &Path)]) -> std::process::Output {
    let mut cmd = Command::new("setpriv");
    cmd.args([
        "--reuid=65534",
        "--regid=65534",
        "--clear-groups",
        "sh",
        "-c",
        script,
    ]);
    for (k, v) in env {
        cmd.env(k, v);
    }
    cmd.output().unwrap()
}

#[test]
fn a_run_directory_planted_by_another_user_is_refused_naming_it() {
    if !can_play_another_user() {
        return;
    }
    // A shared temporary directory (sticky, world-writable, as /tmp) and no XDG_RUNTIME_DIR.
    let sandbox = Sandbox::new("sec", "planted");
    let shared = sandbox.path().join("tmp");
    std::fs::create_dir(&shared).unwrap();
    std::fs::set_permissions(&shared, std::fs::Permissions::from_mode(0o1777)).unwrap();
    std::fs::set_permissions(sandbox.path(), std::fs::Permissions::from_mode(0o755)).unwrap();
    let victim = sandbox.path().join("victim");
    std::fs::write(&victim, "precious").unwrap();
    let me = rustix::process::geteuid().as_raw();
    let planted = shared.join(format!("breadcrumb-run-{me}"));
    // The attack of the review: the other user makes the run directory, open to all, with the
    // store's temporary file a link to the victim.
    let out = as_nobody(
        &format!(
            "mkdir -m 777 {p} {p}/x && ln -s {v} {p}/x/marker_map.json.tmp && ln -s {v} {p}/x/status.json",
            p = planted.display(),
            v = victim.display()
        ),
        &[],
    );
    assert!(out.status.success(), "{out:?}");

    let graph = Path::new(env!("CARGO_MANIFEST_DIR")).join("graphs/localize.toml");
    let out = Command::new(env!("CARGO_BIN_EXE_breadcrumb"))
        .args(["up", graph.to_str().unwrap(), "--namespace", "x"])
        .env_remove("XDG_RUNTIME_DIR")
        .env("TMPDIR", &shared)
        .env("XDG_STATE_HOME", sandbox.path().join("state"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    let lines: Vec<&str> = stderr.lines().collect();
    assert_eq!(lines.len(), 1, "one line: {stderr}");
    assert!(
        lines[0].contains(&planted.display().to_string()) && lines[0].contains("uid 65534"),
        "names the directory and its owner: {stderr}"
    );
    assert_eq!(std::fs::read_to_string(&victim).unwrap(), "precious");
    assert_eq!(std::fs::metadata(&victim).unwrap().uid(), me);
}

#[test]
fn another_user_can_neither_open_nor_take_over_a_topic_of_a_running_graph() {
    if !can_play_another_user() {
        return;
    }
    let sandbox = Sandbox::new("sec", "other-uid");
    std::fs::set_permissions(sandbox.path(), std::fs::Permissions::from_mode(0o755)).unwrap();
    let keeper = {
        let initial = sandbox.write("initial.json", INITIAL);
        let mut cmd = sandbox.command(bin("breadcrumb-bookkeeping"));
        // A domain of the sandbox's own, made in its run base as a user's first graph makes it.
        cmd.env_remove(breadcrumb_interfaces::private::IPC_CONFIG_ENV)
            .arg("--store")
            .arg(sandbox.path().join("map.json"))
            .arg("--initial")
            .arg(&initial);
        let p = Process::spawn(&mut cmd);
        p.expect_ready(TIMEOUT);
        p
    };
    let me = rustix::process::geteuid().as_raw();
    let base = sandbox.runtime_dir().join("breadcrumb-run");
    // The iceoryx2 files: the domain's directory and its configuration private to the user ...
    for (path, mode) in [
        (base.clone(), 0o700),
        (base.join("iceoryx2"), 0o700),
        (base.join("iceoryx2.toml"), 0o600),
    ] {
        let meta = std::fs::metadata(&path).unwrap();
        assert_eq!(
            (meta.uid(), meta.mode() & 0o777),
            (me, mode),
            "{}",
            path.display()
        );
    }
    // ... and every shared-memory segment of the domain the user's alone.
    let config = std::fs::read_to_string(base.join("iceoryx2.toml")).unwrap();
    let prefix = config
        .lines()
        .find_map(|l| l.strip_prefix("prefix = \""))
        .and_then(|l| l.strip_suffix('"'))
        .unwrap()
        .to_owned();
    let segments: Vec<PathBuf> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with(&prefix)
        })
        .collect();
    assert!(
        !segments.is_empty(),
        "the graph's segments carry its prefix"
    );
    for s in &segments {
        let meta = std::fs::metadata(s).unwrap();
        assert_eq!(
            (meta.uid(), meta.mode() & 0o077),
            (me, 0),
            "{} is private",
            s.display()
        );
    }
    // The other user, with the same environment, reaches none of it: the run base is refused
    // (not theirs), the segments cannot be opened.
    let script = format!(
        "cat {cfg} 2>&1; ls {base}/iceoryx2 2>&1; for s in {segs}; do cat $s > /dev/null 2>&1 && echo OPENED $s; true >> $s 2>/dev/null && echo WROTE $s; done; {status} status --namespace {ns} 2>&1; true",
        cfg = base.join("iceoryx2.toml").display(),
        base = base.display(),
        segs = segments
            .iter()
            .map(|s| s.display().to_string())
            .collect::<Vec<_>>()
            .join(" "),
        status = env!("CARGO_BIN_EXE_breadcrumb"),
        ns = sandbox.ns,
    );
    let out = as_nobody(&script, &[("XDG_RUNTIME_DIR", &sandbox.runtime_dir())]);
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        !text.contains("OPENED") && !text.contains("WROTE"),
        "{text}"
    );
    assert!(
        !text.contains("prefix ="),
        "the configuration is unreadable: {text}"
    );
    assert!(text.contains("Permission denied"), "{text}");
    assert!(
        text.contains(&base.display().to_string()) && text.contains("not by this user"),
        "breadcrumb refuses the run base that is not theirs: {text}"
    );
    drop(keeper);
}
