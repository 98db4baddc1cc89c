//! The `breadcrumb-planner` process over `ipc::Service`: a request planned, published and
//! written, invalid and unplannable requests refused with their reasons, a late subscriber
//! handed the latest plan, SIGTERM; bad arguments refused in one line.

use std::collections::HashMap;
use std::process::{Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use breadcrumb_interfaces::process::NAMESPACE_ENV;
use breadcrumb_interfaces::topics::{Client, PLAN, PLAN_REQUESTS, Subscriber};
use breadcrumb_interfaces::{
    Namespace, PlanAction, PlanActionKind, PlanHeader, PlanReply, PlanReplyStatus, PlanRequest,
    Slot,
};
use breadcrumb_planner::{Action, Plan};
use breadcrumb_test_support::Process;
use iceoryx2::node::Node;
use iceoryx2::prelude::ipc;
use iceoryx2_bb_container::vector::Vector;

const BINARY: &str = env!("CARGO_BIN_EXE_breadcrumb-planner");
const TIMEOUT: Duration = Duration::from_secs(30);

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

type PlanSubscriber = Subscriber<ipc::Service, [PlanAction], PlanHeader>;

/// The plan `plan_id` from `subscriber`, waiting for it (history reaches a new subscriber within
/// the service's refresh interval).
fn plan(subscriber: &PlanSubscriber, plan_id: u64) -> (PlanHeader, Vec<PlanAction>) {
    let deadline = Instant::now() + TIMEOUT;
    let mut seen = Vec::new();
    loop {
        while let Some(d) = subscriber.receive().expect("receive") {
            let sample = d.valid().expect("a valid plan");
            let header = *sample.user_header();
            if header.plan_id == plan_id {
                return (header, sample.payload().to_vec());
            }
            seen.push(header.plan_id);
        }
        assert!(
            Instant::now() < deadline,
            "no plan {plan_id} within {TIMEOUT:?} (seen: {seen:?})"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn ask(client: &Client<ipc::Service, PlanRequest, PlanReply>, request: PlanRequest) -> PlanReply {
    let id = request.request_id;
    let pending = client.request(request).expect("request sent");
    let reply = client
        .wait_reply_cloned(&pending, TIMEOUT)
        .expect("a reply");
    assert_eq!(reply.request_id, id);
    reply
}

fn request(request_id: u64, blocks: &[Slot], markers: &[Slot]) -> PlanRequest {
    let mut r = PlanRequest {
        request_id,
        cell_size_m: 0.4,
        coverage_radius_m: 1.5,
        seed: 7,
        refine: false.into(),
        ..PlanRequest::default()
    };
    for &b in blocks {
        r.blocks.push(b).expect("room for the blocks");
    }
    for &m in markers {
        r.markers.push(m).expect("room for the markers");
    }
    r
}

/// A 3 x 3 layer on the foundation and one block on its centre.
fn square_with_top() -> Vec<Slot> {
    let mut blocks: Vec<Slot> = (0..3)
        .flat_map(|j| (0..3).map(move |i| [i, j, 0]))
        .collect();
    blocks.push([1, 1, 1]);
    blocks
}

const MARKERS: [Slot; 3] = [[0, -1, 0], [1, -1, 0], [2, -1, 0]];

fn namespace(test: &str) -> String {
    format!("test-planner-{}/{test}", std::process::id())
}

fn reason(reply: &PlanReply) -> String {
    reply.reason.to_string()
}

#[test]
fn plans_are_published_answered_and_written_and_bad_requests_refused() {
    let ns_name = namespace("service");
    let out = tempfile::tempdir().expect("a temporary directory");
    let out_dir = out.path().join("plans");
    let running = start(&ns_name, &[&"--out-dir", &out_dir]);

    // The user's iceoryx2 domain, as the service's.
    let node: Node<ipc::Service> =
        breadcrumb_interfaces::process::node(&format!("test-{}", std::process::id()))
            .expect("a node");
    let ns = Namespace::new(&ns_name).expect("a namespace");
    let subscriber = PLAN.subscriber(&node, &ns).expect("plan subscriber");
    let client = PLAN_REQUESTS.client(&node, &ns).expect("plan client");

    // A plannable structure.
    let blocks = square_with_top();
    let reply = ask(&client, request(1, &blocks, &MARKERS));
    assert_eq!(reply.status, PlanReplyStatus::Planned, "{}", reason(&reply));
    assert!(reply.plan_id > 0 && reply.action_count > 0, "{reply:?}");

    let (header, actions) = plan(&subscriber, reply.plan_id);
    assert_eq!(header.action_count, reply.action_count);
    assert_eq!(actions.len(), reply.action_count as usize);
    assert_eq!((header.cell_size_m, header.coverage_radius_m), (0.4, 1.5));
    assert!(header.stamp_ns > 0);
    let mut placed: HashMap<Slot, usize> = HashMap::new();
    let mut moves = 0;
    for (i, a) in actions.iter().enumerate() {
        assert_eq!(a.index as usize, i, "indices in order");
        match a.kind.get().expect("a kind") {
            PlanActionKind::PlaceBlock => {
                assert_eq!((a.marker_id, a.from), (u32::MAX, a.to), "{a:?}");
                *placed.entry(a.to).or_default() += 1;
            }
            PlanActionKind::MoveMarker => {
                assert!((a.marker_id as usize) < MARKERS.len(), "{a:?}");
                moves += 1;
            }
        }
    }
    assert_eq!(placed.len(), blocks.len(), "{placed:?}");
    assert!(
        blocks.iter().all(|b| placed.get(b) == Some(&1)),
        "one placement per slot: {placed:?}"
    );
    assert!(moves >= 1, "the markers move onto the layer");

    // The file holds the same plan.
    let file = out_dir.join(format!("plan-{}.json", reply.plan_id));
    let written = Plan::from_file(&file).expect("the plan file reads back");
    assert_eq!(written.actions.len(), actions.len());
    for (w, a) in written.actions.iter().zip(&actions) {
        let (kind, to) = match *w {
            Action::MoveMarker { marker, from, to } => {
                assert_eq!((marker, from), (a.marker_id, a.from));
                (PlanActionKind::MoveMarker, to)
            }
            Action::PlaceBlock { slot } => (PlanActionKind::PlaceBlock, slot),
        };
        assert_eq!((kind, to), (a.kind.get().expect("a kind"), a.to));
    }
    let litter: Vec<_> = std::fs::read_dir(&out_dir)
        .expect("the out dir")
        .map(|e| e.expect("an entry").file_name())
        .collect();
    assert_eq!(litter.len(), 1, "only the plan file: {litter:?}");

    // A subscriber that joins later is handed the latest plan.
    let late = PLAN.subscriber(&node, &ns).expect("late subscriber");
    let (late_header, late_actions) = plan(&late, reply.plan_id);
    assert_eq!((late_header, late_actions), (header, actions));

    // A block with nothing under it: invalid, the slot named.
    let reply = ask(&client, request(2, &[[0, 0, 0], [5, 5, 1]], &MARKERS));
    assert_eq!(reply.status, PlanReplyStatus::Invalid, "{reply:?}");
    assert!(
        reason(&reply).contains("[5, 5, 1]") && reason(&reply).contains("request 2"),
        "{}",
        reason(&reply)
    );

    // A radius that is not a number: invalid, the field named.
    let mut nan = request(3, &blocks, &MARKERS);
    nan.coverage_radius_m = f64::NAN;
    let reply = ask(&client, nan);
    assert_eq!(reply.status, PlanReplyStatus::Invalid, "{reply:?}");
    assert!(
        reason(&reply).contains("coverage_radius_m"),
        "{}",
        reason(&reply)
    );

    // One marker cannot be moved while another localizes: unplannable.
    let reply = ask(&client, request(4, &blocks, &MARKERS[..1]));
    assert_eq!(reply.status, PlanReplyStatus::Unplannable, "{reply:?}");
    assert!(reason(&reply).contains("marker"), "{}", reason(&reply));

    // The service still plans after refusals, with a new id.
    let again = ask(&client, request(5, &blocks, &MARKERS));
    assert_eq!(again.status, PlanReplyStatus::Planned, "{}", reason(&again));
    assert!(again.plan_id > header.plan_id, "{again:?}");
    assert_eq!(
        again.action_count, header.action_count,
        "same seed, same plan"
    );
    plan(&subscriber, again.plan_id);

    let status = running.terminate(TIMEOUT);
    assert_eq!(status.code(), Some(0), "clean exit on SIGTERM: {status:?}");
}

/// Runs the binary to its exit and returns the status and standard error.
fn run_to_exit(namespace: &str, args: &[&dyn AsRef<std::ffi::OsStr>]) -> (ExitStatus, String) {
    let mut command = Command::new(BINARY);
    for arg in args {
        command.arg(arg);
    }
    let output = command
        .env(NAMESPACE_ENV, namespace)
        .stdin(Stdio::null())
        .output()
        .expect("the binary runs");
    (
        output.status,
        String::from_utf8_lossy(&output.stderr).into_owned(),
    )
}

#[test]
fn bad_arguments_are_refused_in_one_line() {
    let ns = namespace("args");
    let (status, stderr) = run_to_exit(&ns, &[&"--bogus"]);
    assert!(!status.success(), "{status:?}");
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.contains("--bogus"), "{stderr}");

    let file = tempfile::NamedTempFile::new().expect("a temporary file");
    let (status, stderr) = run_to_exit(&ns, &[&"--out-dir", &file.path()]);
    assert!(!status.success(), "{status:?}");
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.contains("--out-dir"), "{stderr}");

    let (status, stderr) = run_to_exit("/not a namespace", &[]);
    assert!(!status.success(), "{status:?}");
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.contains("not a namespace"), "{stderr}");
}
