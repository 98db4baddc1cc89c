//! `breadcrumb up` and `breadcrumb status` against stand-in services: shell one-liners that
//! follow the process contract (print `BREADCRUMB_READY`, stop on SIGTERM).
//!
//! Every test has its own namespace and its own run directory (`XDG_RUNTIME_DIR` points into a
//! temporary directory), and the harness (`breadcrumb-test-support`) stops its supervisor even
//! when the test fails.

// A failed unwrap here is the test failing, which is what it should do.
#![allow(clippy::unwrap_used)]

use std::ops::Deref;
use std::path::PathBuf;
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use breadcrumb_test_support::{Sandbox, Up, alive, wait_until};
use serde_json::Value;

/// Generous: a loaded CI machine may be slow to fork.
const START_TIMEOUT: Duration = Duration::from_secs(30);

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
        Self(Sandbox::new("sup", test))
    }

    fn command(&self, args: &[&str]) -> Command {
        let mut cmd = self.0.command(env!("CARGO_BIN_EXE_breadcrumb"));
        cmd.args(args);
        cmd
    }

    fn write_graph(&self, text: &str) -> PathBuf {
        self.write("graph.toml", text)
    }

    /// Runs `breadcrumb up` on a graph that must be refused; returns its output.
    fn up_output(&self, graph: &str) -> Output {
        let path = self.write_graph(graph);
        self.0.output(
            env!("CARGO_BIN_EXE_breadcrumb"),
            &["up", path.to_str().unwrap(), "--namespace", &self.ns],
        )
    }

    /// Starts `breadcrumb up` and waits for its ready line.
    fn up(&self, graph: &str) -> Up {
        let path = self.write_graph(graph);
        let up = Up::start(
            &self.0,
            env!("CARGO_BIN_EXE_breadcrumb"),
            &path,
            &[],
            START_TIMEOUT,
        );
        assert!(up.ready["services"].is_array(), "{}", up.ready);
        up
    }

    fn status_json(&self) -> Value {
        self.json(
            env!("CARGO_BIN_EXE_breadcrumb"),
            &["status", "--namespace", &self.ns, "--seconds", "0.2"],
        )
    }

    /// The status file's entry for `service`.
    fn service_status(&self, service: &str) -> Option<Value> {
        let status = self.status_file_json()?;
        status["services"]
            .as_array()
            .unwrap()
            .iter()
            .find(|s| s["name"] == service)
            .cloned()
    }

    fn read_run_file(&self, name: &str) -> String {
        std::fs::read_to_string(self.run_dir().join(name))
            .unwrap()
            .trim()
            .to_owned()
    }
}

/// The ports a stand-in declares (it cannot describe itself): `a`, `b` and `c` pass data down
/// a chain (`a` publishes `sim/world`, `b` reads it and publishes `camera/frames`, `c` reads
/// that); any other has none.
fn ports(name: &str) -> &'static str {
    match name {
        "a" => r#"ports = { outputs = ["sim/world"] }"#,
        "b" => r#"ports = { inputs = ["sim/world"], outputs = ["camera/frames"] }"#,
        "c" => r#"ports = { inputs = ["camera/frames"] }"#,
        _ => "ports = {}",
    }
}

/// A `[[service]]` running `sh -c script` with `ports` (a `ports = ...` line); `after` left out
/// when `None`.
fn entry(name: &str, after: Option<&[&str]>, script: &str, ports: &str, extra: &str) -> String {
    let after = after.map_or_else(String::new, |after| {
        let after: Vec<String> = after.iter().map(|a| format!("\"{a}\"")).collect();
        format!("after = [{}]\n", after.join(", "))
    });
    format!(
        "[[service]]\nname = \"{name}\"\nbinary = \"/bin/sh\"\nargs = [\"-c\", '{script}']\n{after}{ports}\n{extra}\n"
    )
}

/// A `[[service]]` running `sh -c script`, with its [`ports`].
fn service(name: &str, after: &[&str], script: &str, extra: &str) -> String {
    entry(name, Some(after), script, ports(name), extra)
}

/// The script of a stand-in service: records its pid and namespace in the run directory,
/// checks the services `waits_for` are ready, announces itself ready and sleeps until signalled.
fn stand_in_script(name: &str, waits_for: &[&str]) -> String {
    let checks: String = waits_for
        .iter()
        .map(|a| format!("test -f \"{{run_dir}}/{a}.ready\" || exit 3; "))
        .collect();
    format!(
        "{checks}echo $$ > \"{{run_dir}}/{name}.pid\"; echo \"$BREADCRUMB_NAMESPACE\" > \"{{run_dir}}/{name}.ns\"; touch \"{{run_dir}}/{name}.ready\"; echo {name} starting >&2; echo BREADCRUMB_READY; exec sleep 1000"
    )
}

/// A stand-in service (see [`stand_in_script`]) started after `after`.
fn stand_in(name: &str, after: &[&str]) -> String {
    service(name, after, &stand_in_script(name, after), "")
}

/// Three stand-ins in a chain: a, then b, then c.
fn chain() -> String {
    format!(
        "[defaults]\nstop_timeout_s = 2\n{}{}{}",
        stand_in("c", &["b"]),
        stand_in("a", &[]),
        stand_in("b", &["a"])
    )
}

/// pid of each service, by name, from the status file.
fn pids(setup: &Setup) -> Vec<(String, u64)> {
    let status = setup.status_file_json().expect("a status file");
    status["services"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| {
            (
                s["name"].as_str().unwrap().to_owned(),
                s["pid"].as_u64().unwrap(),
            )
        })
        .collect()
}

/// A refused command: `code`, stderr one line naming every one of `names`, nothing on stdout.
fn assert_refused(out: &Output, code: i32, names: &[&str]) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(code), "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "one line: {stderr:?}");
    assert!(stderr.starts_with("error: "), "{stderr}");
    for name in names {
        assert!(stderr.contains(name), "{stderr:?} should name {name}");
    }
    assert!(out.stdout.is_empty(), "nothing on stdout");
}

#[test]
fn a_graph_starts_in_order_and_status_lists_every_service_ready() {
    let setup = Setup::new("start");
    let up = setup.up(&chain());
    let status = setup.status_json();
    assert_eq!(status["namespace"], setup.ns.as_str());
    let services = status["services"].as_array().unwrap();
    let names: Vec<&str> = services
        .iter()
        .map(|s| s["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["a", "b", "c"], "start order");
    for s in services {
        assert_eq!(s["state"], "ready", "{s}");
        assert_eq!(s["restarts"], 0, "{s}");
        assert!(alive(s["pid"].as_u64().unwrap()), "{s}");
    }
    let topics = status["topics"].as_array().unwrap();
    assert_eq!(
        topics.len(),
        breadcrumb_interfaces::topics::ALL_TOPIC_NAMES.len(),
        "{status}"
    );
    assert!(
        topics
            .iter()
            .any(|t| t["name"] == "camera/frames" && t["rate_hz"] == 0.0),
        "{status}"
    );
    // The namespace reaches every service, and `{run_dir}` is the namespace's run directory.
    for name in ["a", "b", "c"] {
        assert_eq!(setup.read_run_file(&format!("{name}.ns")), setup.ns);
    }
    let stderr = up.stderr();
    assert!(stderr.contains("[a] a starting"), "forwarded: {stderr}");
    assert!(stderr.contains("dead node(s)"), "{stderr}");

    // A bad graph, or a second graph in the namespace, leaves the running one alone.
    let before = pids(&setup);
    let cycle = format!("{}{}", stand_in("x", &["y"]), stand_in("y", &["x"]));
    assert_refused(&setup.up_output(&cycle), 2, &["dependency cycle"]);
    let again = setup.up_output(&chain());
    assert_eq!(again.status.code(), Some(1));
    let again_err = String::from_utf8_lossy(&again.stderr);
    assert!(
        again_err.contains("already has a running graph"),
        "{again_err}"
    );
    assert_eq!(pids(&setup), before);
    assert!(before.iter().all(|(_, pid)| alive(*pid)));
    drop(up);
}

#[test]
fn the_graphs_cpu_latency_request_is_in_force_while_it_runs_and_released_after() {
    use breadcrumb_node::cpu::cpu_latency_in_force_us;
    let setup = Setup::new("latency");
    let before = cpu_latency_in_force_us();
    let mut up = setup.up(&format!("cpu_latency_us = 0\n{}", stand_in("a", &[])));
    match before {
        // Where the device may be used (root): the kernel enforces it while the graph runs.
        Ok(before) => {
            assert_eq!(up.ready["cpu_latency_us"], 0, "{}", up.ready);
            assert_eq!(cpu_latency_in_force_us().unwrap(), 0);
            up.signal(rustix::process::Signal::TERM);
            assert!(up.wait_exit(Duration::from_secs(15)).success());
            // Released, unless another process (a bench, tuned) holds 0 µs of its own.
            if before != 0 {
                assert_eq!(cpu_latency_in_force_us().unwrap(), before);
            }
        }
        // Elsewhere the graph runs without it and the log says why.
        Err(_) => {
            assert!(up.ready["cpu_latency_us"].is_null(), "{}", up.ready);
            let said = || {
                let log = up.stderr();
                log.contains("cpu_latency_us = 0 not in force")
                    && log.contains("/dev/cpu_dma_latency")
            };
            assert!(wait_until(Duration::from_secs(5), said), "{}", up.stderr());
        }
    }
}

#[test]
fn a_killed_service_is_restarted_within_two_seconds_and_the_others_keep_running() {
    let setup = Setup::new("restart");
    let up = setup.up(&chain());
    let before = pids(&setup);
    let old_b = before.iter().find(|(n, _)| n == "b").unwrap().1;
    let killed_at = Instant::now();
    let pid = rustix::process::Pid::from_raw(i32::try_from(old_b).unwrap()).unwrap();
    rustix::process::kill_process(pid, rustix::process::Signal::KILL).unwrap();
    let restarted = wait_until(Duration::from_secs(2), || {
        setup
            .service_status("b")
            .is_some_and(|s| s["state"] == "ready" && s["pid"].as_u64().is_some_and(|p| p != old_b))
    });
    let took = killed_at.elapsed();
    assert!(
        restarted,
        "b not ready again within 2 s: {:?}; stderr:\n{}",
        setup.status_file_json(),
        up.stderr()
    );
    let b = setup.service_status("b").unwrap();
    assert_eq!(b["restarts"], 1, "{b}");
    assert_eq!(b["last_exit"], "signal 9 (SIGKILL)", "{b}");
    for (name, pid) in &before {
        if name != "b" {
            let s = setup.service_status(name).unwrap();
            assert_eq!(s["pid"].as_u64(), Some(*pid), "{name} kept its process");
            assert_eq!(s["restarts"], 0, "{s}");
            assert!(alive(*pid));
        }
    }
    assert!(!alive(old_b));
    eprintln!("restarted in {took:?}");
}

#[test]
fn the_helpers_of_a_crashed_service_die_with_it() {
    let setup = Setup::new("helpers");
    let graph = service(
        "parent",
        &[],
        "sleep 1000 & echo $! > \"{run_dir}/helper.pid\"; echo BREADCRUMB_READY; wait",
        "",
    );
    let up = setup.up(&graph);
    let helper: u64 = setup.read_run_file("helper.pid").parse().unwrap();
    let parent = pids(&setup)[0].1;
    assert!(alive(helper));
    let pid = rustix::process::Pid::from_raw(i32::try_from(parent).unwrap()).unwrap();
    rustix::process::kill_process(pid, rustix::process::Signal::KILL).unwrap();
    assert!(
        wait_until(Duration::from_secs(2), || !alive(helper)),
        "the helper outlived its service; stderr:\n{}",
        up.stderr()
    );
    assert!(
        wait_until(Duration::from_secs(2), || {
            setup
                .service_status("parent")
                .is_some_and(|s| s["state"] == "ready" && s["restarts"] == 1)
        }),
        "{:?}",
        setup.status_file_json()
    );
}

#[test]
fn sigterm_stops_every_service_and_exits_0() {
    let setup = Setup::new("sigterm");
    // One service ignores SIGTERM: it is killed after its stop timeout.
    let stubborn = service(
        "stubborn",
        &[],
        "trap \"\" TERM; echo $$ > \"{run_dir}/stubborn.pid\"; echo BREADCRUMB_READY; while :; do sleep 0.1; done",
        "stop_timeout_s = 0.5",
    );
    let mut up = setup.up(&format!("{}{stubborn}", chain()));
    let before = pids(&setup);
    assert_eq!(before.len(), 4);
    up.signal(rustix::process::Signal::TERM);
    let status = up.wait_exit(Duration::from_secs(20));
    assert!(status.success(), "{status:?}; stderr:\n{}", up.stderr());
    for (name, pid) in &before {
        assert!(!alive(*pid), "{name} (pid {pid}) is still running");
    }
    assert!(!setup.status_file().exists(), "status file removed");
    let summary: Value =
        serde_json::from_str(&up.next_line(Duration::from_secs(5)).unwrap()).unwrap();
    assert_eq!(summary["stopped"], true);
    let stopped = summary["services"].as_array().unwrap();
    assert!(stopped.iter().all(|s| s["state"] == "stopped"), "{summary}");
    let last_exit =
        |name: &str| stopped.iter().find(|s| s["name"] == name).unwrap()["last_exit"].clone();
    assert_eq!(last_exit("stubborn"), "signal 9 (SIGKILL)", "{summary}");
    assert_eq!(last_exit("a"), "signal 15 (SIGTERM)", "{summary}");
    // Stopped in reverse start order: c before b before a.
    let stderr = up.stderr();
    let at = |needle: &str| stderr.find(needle).unwrap_or(usize::MAX);
    assert!(
        at("stopped c") < at("stopped b") && at("stopped b") < at("stopped a"),
        "{stderr}"
    );
}

#[test]
fn a_killed_supervisor_takes_its_services_with_it() {
    let setup = Setup::new("supkill");
    let mut up = setup.up(&chain());
    let before = pids(&setup);
    up.signal(rustix::process::Signal::KILL);
    up.wait_exit(Duration::from_secs(5));
    // The services get SIGTERM from the kernel (parent-death signal) and exit.
    for (name, pid) in &before {
        assert!(
            wait_until(Duration::from_secs(5), || !alive(*pid)),
            "{name} (pid {pid}) outlived its supervisor"
        );
    }
    // The status file it left behind is recognised as stale.
    let out = setup
        .command(&["status", "--namespace", &setup.ns])
        .output()
        .unwrap();
    assert_refused(&out, 1, &["not running"]);
    // And a new supervisor takes the namespace over.
    let again = setup.up(&chain());
    assert_eq!(setup.status_json()["services"][0]["state"], "ready");
    drop(again);
}

#[test]
fn a_killed_supervisor_takes_the_helpers_of_its_services_with_it() {
    let setup = Setup::new("supkill-helpers");
    // A service that starts a helper (its child: the supervisor's grandchild) and stays up.
    let script =
        "sleep 1000 & echo $! > \"{run_dir}/helper.pid\"; echo BREADCRUMB_READY; exec sleep 1000";
    let mut up = setup.up(&service("parent", &[], script, ""));
    let helper: u64 = std::fs::read_to_string(setup.run_dir().join("helper.pid"))
        .unwrap()
        .trim()
        .parse()
        .unwrap();
    assert!(alive(helper));
    up.signal(rustix::process::Signal::KILL);
    up.wait_exit(Duration::from_secs(5));
    // Reparented to init, out of the kernel's parent-death signal's reach: the reaper kills it.
    assert!(
        wait_until(Duration::from_secs(10), || !alive(helper)),
        "the helper (pid {helper}) outlived the supervisor"
    );
}

#[test]
fn status_without_a_running_graph_fails_with_one_line() {
    let setup = Setup::new("nostatus");
    let out = setup
        .command(&["status", "--namespace", &setup.ns])
        .output()
        .unwrap();
    assert_refused(&out, 1, &["no graph is running", &setup.ns]);
    // A status file left by a supervisor that is gone.
    let mut gone = Command::new("true").spawn().unwrap();
    let gone_pid = gone.id();
    gone.wait().unwrap();
    // Private, as breadcrumb makes it (a wider one is refused).
    std::os::unix::fs::DirBuilderExt::mode(std::fs::DirBuilder::new().recursive(true), 0o700)
        .create(setup.run_dir())
        .unwrap();
    std::fs::write(
        setup.status_file(),
        format!(
            r#"{{"namespace":"{}","supervisor_pid":{gone_pid},"started_unix_s":0.0,"services":[]}}"#,
            setup.ns
        ),
    )
    .unwrap();
    let out = setup
        .command(&["status", "--namespace", &setup.ns])
        .output()
        .unwrap();
    assert_refused(&out, 1, &["not running", &gone_pid.to_string()]);
    let out = setup
        .command(&["status", "--seconds", "0"])
        .output()
        .unwrap();
    assert_refused(&out, 2, &["--seconds"]);
}

#[test]
fn a_cycle_is_refused_and_nothing_starts() {
    let setup = Setup::new("cycle");
    let graph = format!(
        "{}{}{}",
        stand_in("free", &[]),
        stand_in("a", &["b"]),
        stand_in("b", &["a"])
    );
    let out = setup.up_output(&graph);
    assert_refused(&out, 2, &["graph.toml", "dependency cycle: a -> b -> a"]);
    assert!(
        !setup.run_dir().join("free.pid").exists(),
        "nothing started"
    );
}

#[test]
fn a_missing_binary_is_refused_naming_the_service_and_the_binary() {
    let setup = Setup::new("missing");
    let graph = format!(
        "{}[[service]]\nname = \"camera\"\nbinary = \"breadcrumb-no-such-camera\"\n",
        stand_in("free", &[])
    );
    let out = setup.up_output(&graph);
    assert_refused(
        &out,
        2,
        &["camera", "breadcrumb-no-such-camera", "not found"],
    );
    assert!(
        !setup.run_dir().join("free.pid").exists(),
        "nothing started"
    );
    let out = setup.up_output("[[service]]\nname = \"x\"\nbinary = \"./bin/x\"\n");
    assert_refused(&out, 2, &["service x", "./bin/x"]);
    let graph = setup.write_graph(&stand_in("free", &[]));
    let out = setup
        .command(&["up", graph.to_str().unwrap(), "--namespace", "/bad"])
        .output()
        .unwrap();
    assert_refused(&out, 2, &["--namespace"]);
}

#[test]
fn an_unknown_field_is_refused_naming_it() {
    let setup = Setup::new("field");
    let graph = format!("{}restrat = \"always\"\n", stand_in("cam", &[]));
    assert_refused(&setup.up_output(&graph), 2, &["service cam", "restrat"]);
    let graph = format!("colour = \"blue\"\n{}", stand_in("cam", &[]));
    assert_refused(&setup.up_output(&graph), 2, &["colour"]);
    let out = setup
        .command(&["up", "/no/such/graph.toml"])
        .output()
        .unwrap();
    assert_refused(&out, 2, &["/no/such/graph.toml"]);
}

#[test]
fn a_service_that_never_becomes_ready_fails_the_start_and_stops_the_others() {
    let setup = Setup::new("neverready");
    let graph = format!(
        "{}{}",
        stand_in("first", &[]),
        service(
            "mute",
            &["first"],
            "echo $$ > \"{run_dir}/mute.pid\"; echo waiting for a camera >&2; exec sleep 1000",
            "ready_timeout_s = 0.5",
        )
    );
    let started = Instant::now();
    let out = setup.up_output(&graph);
    let took = started.elapsed();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(out.stdout.is_empty(), "no ready line");
    let last = stderr.lines().last().unwrap();
    assert!(
        last.starts_with("error: service mute did not become ready: not ready within 0.5 s")
            && last.contains("waiting for a camera"),
        "{last}"
    );
    assert!(took < Duration::from_secs(10), "{took:?}");
    for name in ["first", "mute"] {
        let pid: u64 = setup.read_run_file(&format!("{name}.pid")).parse().unwrap();
        assert!(!alive(pid), "{name} was stopped");
    }
    assert!(!setup.status_file().exists());
}

#[test]
fn a_service_that_exits_before_it_is_ready_fails_the_start() {
    let setup = Setup::new("exits");
    let graph = service("broken", &[], "echo no config file >&2; exit 4", "");
    let out = setup.up_output(&graph);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    let last = stderr.lines().last().unwrap();
    assert_eq!(
        last,
        "error: service broken did not become ready: exit status 4; last stderr: no config file"
    );
}

// ---------------------------------------------------------------------------------------------
// The graph's data flow: `breadcrumb graph check` and the same checks in `breadcrumb up`.

/// `breadcrumb graph check` on `graph`: its exit code and the lines of its stdout.
fn graph_check(setup: &Setup, graph: &str) -> (Option<i32>, Vec<String>, String) {
    let path = setup.write_graph(graph);
    let out = setup
        .command(&["graph", "check", path.to_str().unwrap()])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    (
        out.status.code(),
        stdout.lines().map(str::to_owned).collect(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// `graph check` refuses `graph` with exactly one problem line naming every one of `names`;
/// `up` refuses it before anything starts (exit `up_code`, one line naming them).
fn assert_flow_refused(setup: &Setup, graph: &str, names: &[&str], up_code: i32) {
    let (code, lines, stderr) = graph_check(setup, graph);
    assert_eq!(code, Some(1), "{lines:?} {stderr}");
    assert_eq!(lines.len(), 1, "one problem: {lines:?}");
    assert!(lines[0].starts_with(&format!("{}: ", setup.write_graph(graph).display())));
    for name in names {
        assert!(lines[0].contains(name), "{:?} should name {name}", lines[0]);
    }
    assert_refused(&setup.up_output(graph), up_code, names);
    assert!(
        !setup.run_dir().join("free.pid").exists(),
        "nothing started"
    );
}

#[test]
fn graph_check_passes_a_sound_graph_quietly() {
    let setup = Setup::new("checkok");
    let (code, lines, stderr) = graph_check(&setup, &chain());
    assert_eq!(code, Some(0), "{lines:?} {stderr}");
    assert!(lines.is_empty(), "{lines:?}");
    assert!(
        stderr.trim_end().ends_with(": ok, 3 services, 2 topics"),
        "{stderr}"
    );
}

#[test]
fn an_input_nobody_produces_is_refused_naming_the_service_and_the_topic() {
    let setup = Setup::new("unfed");
    let graph = format!(
        "{}{}",
        stand_in("free", &[]),
        entry(
            "fusion",
            Some(&[]),
            &stand_in_script("fusion", &[]),
            r#"ports = { inputs = ["detector/observations"] }"#,
            "",
        )
    );
    assert_flow_refused(
        &setup,
        &graph,
        &[
            "service fusion",
            "input detector/observations",
            "no service of the graph publishes it",
        ],
        2,
    );
    // A client without a server is the same, on the request side.
    let graph = format!(
        "{}{}",
        stand_in("free", &[]),
        entry(
            "mission",
            Some(&[]),
            &stand_in_script("mission", &[]),
            r#"ports = { clients = ["bookkeeping/marker_requests"] }"#,
            "",
        )
    );
    assert_flow_refused(
        &setup,
        &graph,
        &[
            "service mission",
            "bookkeeping/marker_requests",
            "serves it",
        ],
        2,
    );
}

#[test]
fn two_producers_of_a_topic_with_one_publisher_are_refused() {
    let setup = Setup::new("twoprod");
    // `a2` publishes sim/world beside `a`; both publish the health topic, which allows many.
    let a2 = entry(
        "a2",
        Some(&[]),
        &stand_in_script("a2", &[]),
        r#"ports = { outputs = ["sim/world", "node/health"] }"#,
        "",
    );
    let graph = format!("{}{}", chain(), a2).replace(
        r#"ports = { outputs = ["sim/world"] }"#,
        r#"ports = { outputs = ["sim/world", "node/health"] }"#,
    );
    assert_flow_refused(
        &setup,
        &graph,
        &["topic sim/world", "2 publishers (a, a2)", "it allows 1"],
        2,
    );
}

#[test]
fn an_after_against_the_flow_is_refused() {
    let setup = Setup::new("against");
    // b waits for c, which reads b's camera/frames; b reads nothing of c's.
    let graph = format!(
        "{}{}{}",
        stand_in("a", &[]),
        stand_in("b", &["a", "c"]),
        stand_in("c", &[]),
    );
    assert_flow_refused(
        &setup,
        &graph,
        &[
            "service b",
            "after \"c\" contradicts the flow",
            "camera/frames",
        ],
        2,
    );
}

#[test]
fn an_include_cycle_is_refused() {
    let setup = Setup::new("include");
    std::fs::write(
        setup.dir.path().join("other.toml"),
        "extends = \"graph.toml\"\n",
    )
    .unwrap();
    let graph = format!("extends = \"other.toml\"\n{}", stand_in("free", &[]));
    let (code, lines, _) = graph_check(&setup, &graph);
    assert_eq!(code, Some(1), "{lines:?}");
    assert_eq!(lines.len(), 1, "{lines:?}");
    assert!(
        lines[0].contains("include cycle") && lines[0].contains("other.toml"),
        "{lines:?}"
    );
    assert_refused(&setup.up_output(&graph), 2, &["include cycle"]);
}

#[test]
fn a_service_that_cannot_describe_itself_is_named_with_its_binary() {
    let setup = Setup::new("nodescribe");
    // No declared ports: the supervisor asks `/bin/sh -c SCRIPT --describe`, which fails.
    let graph = format!(
        "{}[[service]]\nname = \"mute\"\nbinary = \"/bin/sh\"\nargs = [\"-c\", \"echo what describe >&2; exit 3\"]\n",
        stand_in("free", &[])
    );
    let (code, lines, _) = graph_check(&setup, &graph);
    assert_eq!(code, Some(1), "{lines:?}");
    assert_eq!(lines.len(), 1, "{lines:?}");
    assert!(
        lines[0]
            .contains("service mute: /bin/sh --describe exited with exit status 3: what describe"),
        "{lines:?}"
    );
    // A broken binary is a failure of the run (1), not bad input.
    assert_refused(&setup.up_output(&graph), 1, &["service mute", "/bin/sh"]);
    assert!(
        !setup.run_dir().join("free.pid").exists(),
        "nothing started"
    );
}

#[test]
fn after_left_out_is_derived_from_the_ports() {
    let setup = Setup::new("derived");
    // Listed backwards, no `after`: each starts once the one feeding it is ready.
    let graph = format!(
        "[defaults]\nstop_timeout_s = 2\n{}{}{}",
        entry("c", None, &stand_in_script("c", &["b"]), ports("c"), ""),
        entry("b", None, &stand_in_script("b", &["a"]), ports("b"), ""),
        entry("a", None, &stand_in_script("a", &[]), ports("a"), ""),
    );
    let _up = setup.up(&graph);
    let status = setup.status_json();
    let services = status["services"].as_array().unwrap();
    let names: Vec<&str> = services
        .iter()
        .map(|s| s["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["a", "b", "c"], "start order");
    assert!(services.iter().all(|s| s["state"] == "ready"), "{status}");
}
