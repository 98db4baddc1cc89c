//! `breadcrumb-planner`: the assembly planner service.
//!
//! Serves [`PLAN_REQUESTS`]: each [`PlanRequest`] (a structure, the markers' start slots, the
//! cell and the coverage radius) is validated, planned by Algorithm 2
//! ([`breadcrumb_planner::plan`]), published on [`PLAN`] and then answered, so a client holding
//! `Planned` finds its `plan_id` on the plan topic. With `--out-dir DIR` every plan is also
//! written as `DIR/plan-<plan_id>.json` (the `breadcrumb.plan.v1` file) before it is published.
//!
//! The plan on the wire, one [`PlanAction`] per action of the plan, in order:
//! - `MoveMarker`: `marker_id` is the marker's index in the request's `markers` (the plan's
//!   marker ids), `from` and `to` its rest slots before and after.
//! - `PlaceBlock`: `to` is the slot filled; `from` repeats it and `marker_id` is [`NO_MARKER`]
//!   (`u32::MAX`; 0 would name a real marker).
//!
//! `plan_id` is the wall clock (ns since the Unix epoch) when the plan was made, raised if need
//! be to one more than the previous id of this process, so ids increase within a run and, as
//! long as the wall clock does not step back by the length of a run, never repeat across
//! restarts or reboots (a `CLOCK_MONOTONIC` id would start over at every boot).
//!
//! Planning runs in the server's thread and can take seconds for a large structure; requests
//! that arrive meanwhile wait in iceoryx2's queue and are answered in order. Blocks in a WaitSet on the request listener; SIGINT
//! and SIGTERM stop it with exit status 0 (a signal during planning takes effect once that plan
//! is answered).
//!
//! iceoryx2 hands a late subscriber the topic's history only when the publisher updates its
//! connections, which it does by itself only when it sends. Plans are rare, so the WaitSet also
//! ticks every [`HISTORY_REFRESH`] to update them: a subscriber that joins gets the latest plan
//! within that time.

use core::time::Duration;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use anyhow::Context as _;
use breadcrumb_interfaces::topics::{PLAN, PLAN_REQUESTS, Publisher, Server};
use breadcrumb_interfaces::{
    PLAN_ERROR_CAPACITY, PlanAction, PlanActionKind, PlanHeader, PlanReply, PlanReplyStatus,
    PlanRequest, monotonic_now_ns, process,
};
use breadcrumb_planner::assemble::MAX_RADIUS_M;
use breadcrumb_planner::plan::{MAX_BOX_CELLS, MAX_COORD};
use breadcrumb_planner::{Action, AssembleError, Plan, PlanOptions, Slot, Structure};
use clap::Parser;
use iceoryx2::port::update_connections::UpdateConnections as _;
use iceoryx2::prelude::{CallbackProgression, WaitSetBuilder, ipc};
use iceoryx2::waitset::WaitSetRunResult;
use iceoryx2_bb_container::string::StaticString;
use iceoryx2_bb_container::vector::Vector as _;

/// The assembly planner service of breadcrumb.
#[derive(Debug, Parser)]
#[command(name = "breadcrumb-planner", version, about)]
struct Args {
    /// Also write every plan as DIR/plan-<plan_id>.json (created if missing).
    #[arg(long, value_name = "DIR")]
    out_dir: Option<PathBuf>,
}

/// `marker_id` of a `PlaceBlock` action: no marker.
const NO_MARKER: u32 = u32::MAX;

/// How often the plan publisher looks for new subscribers to hand the latest plan to.
const HISTORY_REFRESH: Duration = Duration::from_millis(100);

/// Actions the plan publisher's first loan holds; larger plans grow it by powers of two.
const INITIAL_MAX_ACTIONS: usize = 1024;

/// Most cells the coverage radius may span. The planner searches windows of about `r / c`
/// cells around the markers, so a tiny cell under a large radius would make it run for ever
/// (or overflow its slot arithmetic).
const MAX_RADIUS_CELLS: f64 = 100.0;

type PlanPublisher = Publisher<ipc::Service, [PlanAction], PlanHeader>;
type RequestServer = Server<ipc::Service, PlanRequest, PlanReply>;

fn main() -> ExitCode {
    let args = match Args::try_parse() {
        Ok(args) => args,
        // --help and --version print and exit 0.
        Err(e) if !e.use_stderr() => e.exit(),
        Err(e) => {
            let text = e.render().to_string();
            let first = text.lines().next().unwrap_or_default();
            let first = first.strip_prefix("error: ").unwrap_or(first);
            eprintln!("breadcrumb-planner: {first} (see --help)");
            return ExitCode::from(2);
        }
    };
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("breadcrumb-planner: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(args: &Args) -> anyhow::Result<()> {
    // The directory first: a bad --out-dir is reported before any shared memory is touched.
    if let Some(dir) = &args.out_dir {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("--out-dir {}: cannot create it", dir.display()))?;
    }
    let namespace = process::namespace_from_env()?;
    let node = process::node("planner")?;
    // Installs iceoryx2's SIGINT/SIGTERM handlers now (the WaitSet would only on its first wait),
    // so a stop during start-up is a clean exit rather than death by the default disposition.
    // Its only failures are those signals.
    if node.wait(Duration::ZERO).is_err() {
        return Ok(());
    }
    let publisher = PLAN.publisher(&node, &namespace, INITIAL_MAX_ACTIONS)?;
    let server = PLAN_REQUESTS.server(&node, &namespace)?;

    let waitset = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("cannot create the WaitSet: {e}"))?;
    let requests = waitset
        .attach_notification(server.listener())
        .map_err(|e| anyhow::anyhow!("cannot attach {} to the WaitSet: {e}", PLAN_REQUESTS.name))?;
    let refresh = waitset
        .attach_interval(HISTORY_REFRESH)
        .map_err(|e| anyhow::anyhow!("cannot attach an interval to the WaitSet: {e}"))?;
    let mut service = Service {
        server: &server,
        publisher: &publisher,
        out_dir: args.out_dir.as_deref(),
        ids: PlanIds::default(),
    };
    // Requests sent before the listener existed woke nobody.
    service.serve()?;
    process::announce_ready();
    eprintln!(
        "planner: serving {} on {}",
        namespace.qualify(PLAN_REQUESTS.name),
        publisher.topic()
    );

    let mut failure = None;
    let mut refresh_failing = false;
    let result = waitset
        .wait_and_process(|id| {
            let result = if id.has_event_from(&requests) {
                service.serve()
            } else if id.has_event_from(&refresh) {
                refresh_connections(&publisher, &mut refresh_failing);
                Ok(())
            } else {
                Ok(())
            };
            match result {
                Ok(()) => CallbackProgression::Continue,
                Err(e) => {
                    failure = Some(e);
                    CallbackProgression::Stop
                }
            }
        })
        .map_err(|e| anyhow::anyhow!("waiting for requests: {e}"))?;
    if let Some(e) = failure {
        return Err(e);
    }
    match result {
        WaitSetRunResult::Interrupt | WaitSetRunResult::TerminationRequest => {
            eprintln!("planner: stopping on a signal");
        }
        WaitSetRunResult::StopRequest | WaitSetRunResult::AllEventsHandled => {}
    }
    Ok(())
}

/// Lets the publisher hand the latest plan to subscribers that joined since the last call. Not
/// fatal: a failure only delays the plan for a subscriber iceoryx2 cannot reach yet. Logged when
/// it starts and stops failing, not ten times a second.
fn refresh_connections(publisher: &PlanPublisher, failing: &mut bool) {
    match publisher.port().update_connections() {
        Ok(()) if *failing => {
            eprintln!("planner: {}: connections updated again", publisher.topic());
            *failing = false;
        }
        Err(e) if !*failing => {
            eprintln!(
                "planner: {}: cannot update connections: {e}",
                publisher.topic()
            );
            *failing = true;
        }
        _ => {}
    }
}

/// The ports and state of the running service.
struct Service<'a> {
    server: &'a RequestServer,
    publisher: &'a PlanPublisher,
    out_dir: Option<&'a Path>,
    ids: PlanIds,
}

impl Service<'_> {
    /// Answers every pending request. Only a failure of the request port itself is fatal; a
    /// reply that cannot be sent (the client is gone) is logged.
    fn serve(&mut self) -> anyhow::Result<()> {
        // Drained before receiving, so a request arriving meanwhile wakes the WaitSet again.
        self.server.drain_notifications()?;
        while let Some(active) = self.server.receive()? {
            let request = active.payload();
            let reply = self.answer(request);
            if let Err(e) = self.server.reply(&active, reply) {
                eprintln!(
                    "planner: request {}: the reply was not sent: {e}",
                    request.request_id
                );
            }
        }
        Ok(())
    }

    /// Plans `request`, publishes the plan and makes the reply.
    fn answer(&mut self, request: &PlanRequest) -> PlanReply {
        let id = request.request_id;
        eprintln!(
            "planner: request {id}: {} blocks, {} markers, cell {} m, r {} m, seed {}{}",
            request.blocks.len(),
            request.markers.len(),
            request.cell_size_m,
            request.coverage_radius_m,
            request.seed,
            if request.refine { ", refined" } else { "" }
        );
        let started = Instant::now();
        let plan = match plan_request(request) {
            Ok(plan) => plan,
            Err(refusal) => {
                eprintln!(
                    "planner: request {id}: {:?}: {}",
                    refusal.status, refusal.reason
                );
                return refusal.reply(id);
            }
        };
        let seconds = started.elapsed().as_secs_f64();
        let Ok(action_count) = u32::try_from(plan.actions.len()) else {
            return Refusal::unplannable(format!(
                "the plan has {} actions, more than a plan message counts",
                plan.actions.len()
            ))
            .reply(id);
        };
        let plan_id = self.ids.next();
        if let Some(dir) = self.out_dir {
            // The file is a copy for people and tools; the plan topic is the service's output,
            // so a file that cannot be written does not withhold the plan.
            match write_plan(dir, plan_id, &plan) {
                Ok(path) => eprintln!("planner: plan {plan_id}: wrote {}", path.display()),
                Err(e) => eprintln!("planner: plan {plan_id}: {e:#}"),
            }
        }
        let header = PlanHeader {
            plan_id,
            stamp_ns: monotonic_now_ns(),
            cell_size_m: request.cell_size_m,
            coverage_radius_m: request.coverage_radius_m,
            action_count,
        };
        let actions: Vec<PlanAction> = plan
            .actions
            .iter()
            .zip(0_u32..)
            .map(|(action, index)| to_message(index, action))
            .collect();
        if let Err(e) = self.publisher.publish_slice(header, &actions) {
            // Not fatal: nothing the planner holds would be republished by a restart, and the
            // client is told why it gets no plan.
            eprintln!("planner: request {id}: plan {plan_id} was not published: {e}");
            return Refusal::unplannable(format!("the plan was made but not published: {e}"))
                .reply(id);
        }
        eprintln!(
            "planner: request {id}: plan {plan_id}: {action_count} actions ({} marker moves) in {seconds:.2} s",
            plan.marker_moves()
        );
        PlanReply {
            request_id: id,
            status: PlanReplyStatus::Planned,
            plan_id,
            action_count,
            reason: StaticString::new(),
        }
    }
}

/// Why a request got no plan: the reply's status and reason.
#[derive(Debug)]
struct Refusal {
    status: PlanReplyStatus,
    reason: String,
}

impl Refusal {
    fn invalid(reason: String) -> Self {
        Self {
            status: PlanReplyStatus::Invalid,
            reason,
        }
    }

    fn unplannable(reason: String) -> Self {
        Self {
            status: PlanReplyStatus::Unplannable,
            reason,
        }
    }

    fn reply(&self, request_id: u64) -> PlanReply {
        PlanReply {
            request_id,
            status: self.status,
            plan_id: 0,
            action_count: 0,
            reason: reason_text(&self.reason),
        }
    }
}

/// Validates `request` and plans it.
fn plan_request(request: &PlanRequest) -> Result<Plan, Refusal> {
    let cell = request.cell_size_m;
    let radius = request.coverage_radius_m;
    if !(cell.is_finite() && cell > 0.0) {
        return Err(Refusal::invalid(format!(
            "cell_size_m is {cell}: it must be a finite positive length in metres"
        )));
    }
    if !(radius.is_finite() && radius > 0.0 && radius <= MAX_RADIUS_M) {
        return Err(Refusal::invalid(format!(
            "coverage_radius_m is {radius}: it must be positive and at most {MAX_RADIUS_M} m"
        )));
    }
    if radius / cell > MAX_RADIUS_CELLS {
        return Err(Refusal::invalid(format!(
            "coverage_radius_m {radius} m spans {:.0} cells of cell_size_m {cell} m: at most {MAX_RADIUS_CELLS} are planned",
            radius / cell
        )));
    }
    let blocks = request.blocks.as_slice();
    let markers = request.markers.as_slice();
    check_slots(blocks, markers)?;
    let origin = format!("request {}", request.request_id);
    let structure = Structure::new(&origin, cell, blocks.to_vec(), markers.to_vec())
        .map_err(|e| Refusal::invalid(e.to_string()))?;
    let options = PlanOptions {
        radius_m: radius,
        seed: request.seed,
        refine: request.refine,
        ..PlanOptions::new(radius)
    };
    match breadcrumb_planner::plan(&structure, options) {
        Ok(planned) => Ok(planned.plan),
        Err(e @ AssembleError::Invalid(_)) => {
            eprintln!("planner: {origin}: BUG in the planner, its plan is withheld: {e}");
            Err(Refusal::unplannable(e.to_string()))
        }
        Err(e) => Err(Refusal::unplannable(e.to_string())),
    }
}

/// Refuses slots the plan file could not hold (and the planner's slot arithmetic could
/// overflow on): coordinates beyond [`MAX_COORD`], a box of more than [`MAX_BOX_CELLS`].
fn check_slots(blocks: &[Slot], markers: &[Slot]) -> Result<(), Refusal> {
    let named = blocks
        .iter()
        .map(|s| ("blocks", s))
        .chain(markers.iter().map(|s| ("markers", s)));
    for (field, s) in named {
        let bound = MAX_COORD.unsigned_abs();
        if s.iter().any(|c| c.unsigned_abs() > bound) {
            return Err(Refusal::invalid(format!(
                "{field} has slot {s:?}: coordinates must lie within +/-{MAX_COORD}"
            )));
        }
    }
    let span = |axis: usize| {
        let (lo, hi) = blocks.iter().fold((i32::MAX, i32::MIN), |(lo, hi), s| {
            (lo.min(s[axis]), hi.max(s[axis]))
        });
        // Coordinates are bounded above, so this neither overflows nor goes negative.
        u64::try_from(i64::from(hi) - i64::from(lo) + 1).unwrap_or(0)
    };
    let volume = span(0) * span(1) * span(2);
    if volume > MAX_BOX_CELLS {
        return Err(Refusal::invalid(format!(
            "blocks span a box of {volume} cells: at most {MAX_BOX_CELLS}"
        )));
    }
    Ok(())
}

/// One action on the wire (see the module's documentation for the conventions).
fn to_message(index: u32, action: &Action) -> PlanAction {
    match *action {
        Action::MoveMarker { marker, from, to } => PlanAction {
            index,
            kind: PlanActionKind::MoveMarker,
            marker_id: marker,
            from,
            to,
        },
        Action::PlaceBlock { slot } => PlanAction {
            index,
            kind: PlanActionKind::PlaceBlock,
            marker_id: NO_MARKER,
            from: slot,
            to: slot,
        },
    }
}

/// `text` as a reply's reason: iceoryx2's strings hold ASCII only, so other characters are
/// spelled in ASCII (or replaced by `?`), and a text longer than [`PLAN_ERROR_CAPACITY`] is cut,
/// ending in `...`.
fn reason_text(text: &str) -> StaticString<PLAN_ERROR_CAPACITY> {
    let mut ascii = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '\0' => ascii.push(' '),
            c if c.is_ascii() => ascii.push(c),
            '±' => ascii.push_str("+/-"),
            '≤' => ascii.push_str("<="),
            '≥' => ascii.push_str(">="),
            '×' => ascii.push('x'),
            '²' => ascii.push_str("^2"),
            '…' => ascii.push_str("..."),
            '–' | '—' | '−' => ascii.push('-'),
            _ => ascii.push('?'),
        }
    }
    if ascii.len() > PLAN_ERROR_CAPACITY {
        // All ASCII now, so every byte index is a char boundary.
        ascii.truncate(PLAN_ERROR_CAPACITY - 3);
        ascii.push_str("...");
    }
    StaticString::try_from(ascii.as_str())
        .expect("ASCII without NUL, at most the capacity, is a valid StaticString")
}

/// Writes `plan` as `dir/plan-<plan_id>.json`, atomically: a reader sees the whole file or none.
fn write_plan(dir: &Path, plan_id: u64, plan: &Plan) -> anyhow::Result<PathBuf> {
    use std::io::Write as _;
    let path = dir.join(format!("plan-{plan_id}.json"));
    let temp = dir.join(format!(".plan-{plan_id}.json.tmp"));
    let write = || -> std::io::Result<()> {
        let mut file = std::fs::File::create(&temp)?;
        file.write_all(plan.to_json().as_bytes())?;
        file.write_all(b"\n")?;
        file.sync_all()?;
        std::fs::rename(&temp, &path)
    };
    if let Err(e) = write() {
        // Best effort: the temporary file is only litter.
        let _ = std::fs::remove_file(&temp);
        return Err(e).with_context(|| format!("cannot write {}", path.display()));
    }
    Ok(path)
}

/// Makes plan ids: the wall clock in ns, strictly increasing within the process.
#[derive(Debug, Default)]
struct PlanIds {
    last: u64,
}

impl PlanIds {
    fn next(&mut self) -> u64 {
        let now = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX));
        self.last = now.max(self.last.saturating_add(1));
        self.last
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reasons_are_ascii_and_cut_to_the_capacity() {
        let r = reason_text("slot within ±5, k ≥ 0 — ok").to_string();
        assert_eq!(r, "slot within +/-5, k >= 0 - ok");
        let long = "é".repeat(PLAN_ERROR_CAPACITY) + "tail";
        let r = reason_text(&long).to_string();
        assert_eq!(r.len(), PLAN_ERROR_CAPACITY);
        assert!(r.ends_with("...") && r.starts_with("???"), "{r}");
        assert_eq!(reason_text("a\0b").to_string(), "a b");
    }

    #[test]
    fn place_block_names_no_marker() {
        let a = to_message(3, &Action::PlaceBlock { slot: [1, 2, 0] });
        assert_eq!(
            (a.index, a.kind, a.marker_id, a.from, a.to),
            (
                3,
                PlanActionKind::PlaceBlock,
                NO_MARKER,
                [1, 2, 0],
                [1, 2, 0]
            )
        );
        let m = to_message(
            4,
            &Action::MoveMarker {
                marker: 1,
                from: [0, -1, 0],
                to: [0, 0, 1],
            },
        );
        assert_eq!(
            (m.kind, m.marker_id, m.from, m.to),
            (PlanActionKind::MoveMarker, 1, [0, -1, 0], [0, 0, 1])
        );
    }

    #[test]
    fn plan_ids_increase() {
        let mut ids = PlanIds::default();
        let a = ids.next();
        let b = ids.next();
        assert!(b > a && a > 1_600_000_000_000_000_000, "{a} {b}");
    }

    #[test]
    fn bad_numbers_and_slots_are_invalid_and_named() {
        let mut request = PlanRequest {
            cell_size_m: 0.4,
            coverage_radius_m: f64::NAN,
            ..PlanRequest::default()
        };
        let e = plan_request(&request).unwrap_err();
        assert_eq!(e.status, PlanReplyStatus::Invalid);
        assert!(e.reason.contains("coverage_radius_m"), "{}", e.reason);
        request.coverage_radius_m = 1.5;
        request.cell_size_m = -1.0;
        let e = plan_request(&request).unwrap_err();
        assert!(e.reason.contains("cell_size_m"), "{}", e.reason);
        request.cell_size_m = 1e-6;
        let e = plan_request(&request).unwrap_err();
        assert!(e.reason.contains("cells"), "{}", e.reason);
        request.cell_size_m = 0.4;
        request.blocks.push([i32::MIN, 0, 0]).unwrap();
        let e = plan_request(&request).unwrap_err();
        assert_eq!(e.status, PlanReplyStatus::Invalid);
        assert!(e.reason.contains("blocks has slot"), "{}", e.reason);
    }
}
