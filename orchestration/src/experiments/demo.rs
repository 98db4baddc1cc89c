//! `breadcrumb demo`: the whole build in the simulated world. It starts the build graph
//! (`orchestration/graphs/build.toml`: the localization loop, the planner and mission services),
//! asks the planner service for the plan, shows the mission's progress live, checks the built
//! structure and the marker map against the simulator's truth, and writes a report (JSON) and
//! an SVG of the built structure with the markers' paths.
//!
//! The report's `prediction_vs_flight` checks the planner's prediction against the simulated
//! world: per plan step, the certainty `C*` the plan checker predicts (`breadcrumb check` with
//! the shipped calibration, standoff 1 m, required certainty 0.92) beside the position error the
//! loop had while the mission did the step (see [`crate::experiments::flight`]).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use breadcrumb_interfaces::process::node;
use breadcrumb_interfaces::topics::{
    Delivery, MARKER_MAP, MISSION_STATUS, PLAN, PLAN_REQUESTS, SIM_WORLD,
};
use breadcrumb_interfaces::{
    MissionState, Namespace, PlanAction, PlanActionKind, PlanReplyStatus, PlanRequest, Slot,
};
use breadcrumb_noise::{Calibration, DEFAULT_REQUIRED_CERTAINTY, DEFAULT_STANDOFF_M, NoiseModel};
use breadcrumb_planner::plan::{MarkerStart, SCHEMA};
use breadcrumb_planner::{Action, CheckOptions, Plan, Structure};
use iceoryx2_bb_container::string::String as _;
use iceoryx2_bb_container::vector::Vector;
use serde_json::{Value, json};

use crate::experiments::flight::{self, Step};
use crate::experiments::recording;
use crate::failure::Failure;
use breadcrumb_runtime::graph::{BinarySearch, Graph};
use breadcrumb_runtime::supervisor::{self, SupervisorOptions};

/// `breadcrumb demo`.
#[derive(Debug, clap::Args)]
pub(crate) struct DemoArgs {
    /// The structure: a file in the authors' JSON format or a generator.
    #[arg(long, value_name = "FILE|GENERATOR", default_value = "pyramid:5,3,1")]
    structure: String,
    /// Markers.
    #[arg(long, value_name = "M", default_value_t = 3, value_parser = clap::value_parser!(u32).range(2..=64))]
    markers: u32,
    /// Coverage radius r, metres.
    #[arg(long, value_name = "R", default_value_t = 1.5)]
    radius: f64,
    /// Refine the marker destinations (the planner's cone program).
    #[arg(long)]
    refine: bool,
    /// Where to write the report (JSON); the SVG goes beside it [default: demo-report.json].
    #[arg(long, value_name = "FILE", default_value = "demo-report.json")]
    report: PathBuf,
    /// The graph to run [default: the built-in build graph].
    #[arg(long, value_name = "FILE")]
    graph: Option<PathBuf>,
    /// Namespace of the run [default: demo-PID, this process's id].
    #[arg(long, value_name = "NS")]
    namespace: Option<String>,
    /// Give up after this long, seconds (at most a week).
    #[arg(long, default_value_t = 600.0, allow_hyphen_values = true, value_parser = crate::args::duration_s)]
    timeout: f64,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
    /// Do not record the run (by default every stream goes into a new MCAP file in the user's
    /// recordings directory, `$XDG_STATE_HOME/breadcrumb/recordings` or
    /// `~/.local/state/breadcrumb/recordings`; the report names it).
    #[arg(long)]
    no_record: bool,
    /// Serve the run live to Foxglove on loopback's PORT [default 8765] (`breadcrumb-live`:
    /// the camera with its tags, the 3D scene, the plot values); open `ws://127.0.0.1:PORT`.
    #[arg(long, value_name = "PORT", num_args = 0..=1, default_missing_value = "8765")]
    live: Option<u16>,
    /// The vehicle: `sim` (the simulator serves the vehicle's topics) or `mavlink` (the
    /// simulator speaks MAVLink as ArduSub and `breadcrumb-mavlink` links it to the graph on
    /// loopback, as it would a real vehicle).
    #[arg(long, default_value = "sim", value_parser = ["sim", "mavlink"])]
    vehicle: String,
}

/// The graph with its vehicle over MAVLink: the simulator as ArduSub on a free loopback UDP
/// port, and `breadcrumb-mavlink` right after it, listening there (it arms the vehicle and
/// takes GUIDED once, `--engage`).
fn over_mavlink(graph: &mut Graph) -> Result<(), Failure> {
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .map_err(|e| {
            Failure::Run(format!(
                "no free loopback UDP port for the MAVLink link: {e}"
            ))
        })?
        .port();
    let at = graph
        .services
        .iter()
        .position(|s| s.name == "sim")
        .ok_or_else(|| Failure::Run("the graph has no service named sim".to_owned()))?;
    let sim = &mut graph.services[at];
    sim.args
        .extend(["--autopilot".to_owned(), format!("udpout:127.0.0.1:{port}")]);
    let binary = crate::run::service_binary("breadcrumb-mavlink")
        .ok_or_else(|| Failure::Run("breadcrumb-mavlink not found beside breadcrumb".to_owned()))?;
    let link = breadcrumb_runtime::graph::ServiceSpec {
        name: "mavlink".to_owned(),
        binary,
        binary_as_written: "breadcrumb-mavlink".to_owned(),
        args: vec![
            "--endpoint".to_owned(),
            format!("udpin:127.0.0.1:{port}"),
            "--engage".to_owned(),
        ],
        after: Vec::new(),
        after_written: false,
        ports: None,
        optional_inputs: Vec::new(),
        ..graph.services[at].clone()
    };
    graph.services.insert(at + 1, link);
    let mission = graph
        .services
        .iter_mut()
        .find(|s| s.name == "mission")
        .ok_or_else(|| Failure::Run("the graph has no service named mission".to_owned()))?;
    mission
        .args
        .extend(["--vehicle".to_owned(), "mavlink".to_owned()]);
    Ok(())
}

fn world_file(structure: &Structure) -> String {
    let markers: Vec<Value> = structure
        .marker_starts
        .iter()
        .enumerate()
        .map(|(id, s)| json!({"id": id, "slot": s}))
        .collect();
    json!({"cell_size_m": structure.cell_size_m, "markers": markers}).to_string()
}

fn request(structure: &Structure, radius: f64, refine: bool) -> Result<PlanRequest, Failure> {
    let mut r = PlanRequest {
        request_id: 1,
        cell_size_m: structure.cell_size_m,
        coverage_radius_m: radius,
        seed: 0,
        refine: refine.into(),
        ..PlanRequest::default()
    };
    for b in &structure.blocks {
        r.blocks.push(*b).map_err(|_| {
            Failure::bad(
                "--structure",
                format!(
                    "{} blocks: the simulator carries at most {}",
                    structure.blocks.len(),
                    breadcrumb_interfaces::MAX_SIM_BLOCKS
                ),
            )
        })?;
    }
    for m in &structure.marker_starts {
        r.markers
            .push(*m)
            .map_err(|_| Failure::bad("--markers", "more markers than a plan request carries"))?;
    }
    Ok(r)
}

/// The plan as flown: the request's structure and markers, the actions from the plan topic.
fn flown_plan(request: &PlanRequest, actions: &[PlanAction]) -> Plan {
    Plan {
        schema: SCHEMA.to_owned(),
        cell_size: request.cell_size_m,
        coverage_radius: request.coverage_radius_m,
        markers: request
            .markers
            .as_slice()
            .iter()
            .zip(0_u32..)
            .map(|(&slot, id)| MarkerStart { id, slot })
            .collect(),
        slots: request.blocks.as_slice().to_vec(),
        actions: actions
            .iter()
            .map(|a| {
                // The plan's actions passed the boundary's check: a kind is one of the two.
                if a.kind == PlanActionKind::PlaceBlock {
                    Action::PlaceBlock { slot: a.to }
                } else {
                    Action::MoveMarker {
                        marker: a.marker_id,
                        from: a.from,
                        to: a.to,
                    }
                }
            })
            .collect(),
        extra: serde_json::Map::new(),
    }
}

/// Each action of `plan` in words with the certainty `C*` `breadcrumb check` predicts for it
/// (the shipped calibration, its α, standoff [`DEFAULT_STANDOFF_M`], required certainty
/// [`DEFAULT_REQUIRED_CERTAINTY`]); no certainties if the checker refuses the plan (why, then).
/// Also the acceptance radius α.
fn predicted_steps(plan: &Plan) -> (Vec<Step>, f64, Option<String>) {
    let calibration = Calibration::shipped();
    let model = NoiseModel::new(calibration.predictor());
    let options =
        CheckOptions::for_calibration(&calibration, DEFAULT_STANDOFF_M, DEFAULT_REQUIRED_CERTAINTY);
    let checked = breadcrumb_planner::check(plan, &model, &calibration.camera, options);
    let certainty = |i: usize| {
        checked
            .as_ref()
            .ok()
            .and_then(|r| r.per_step.get(i))
            .map(|s| s.certainty)
    };
    let steps = plan
        .actions
        .iter()
        .enumerate()
        .map(|(i, a)| Step {
            action: breadcrumb_planner::plan::describe(a),
            predicted: certainty(i),
        })
        .collect();
    (
        steps,
        calibration.alpha_m,
        checked.err().map(|e| e.to_string()),
    )
}

/// Runs `breadcrumb demo`.
#[allow(clippy::too_many_lines)]
pub(crate) fn run(a: &DemoArgs) -> Result<Value, Failure> {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    if !(a.radius.is_finite() && a.radius > 0.0) {
        return Err(Failure::bad(
            "--radius",
            format!("{} must be positive", a.radius),
        ));
    }
    crate::files::check_writable(&a.report).map_err(|e| Failure::bad("--report", e))?;
    let structure = Structure::from_arg(&a.structure)
        .and_then(|s| s.with_markers(a.markers as usize))
        .map_err(|e| Failure::bad("--structure", e))?;
    let mut graph = match &a.graph {
        Some(path) => Graph::load(path).map_err(|e| Failure::bad("--graph", e))?,
        None => Graph::embedded(
            "build.toml",
            crate::experiments::built_in::GRAPHS,
            &BinarySearch::from_env(),
        )
        .map_err(|e| Failure::Run(format!("the built-in graph: {e}")))?,
    };
    let ns_text = a
        .namespace
        .clone()
        .unwrap_or_else(|| format!("demo-{}", std::process::id()));
    let ns = Namespace::new(&ns_text).map_err(|e| Failure::bad("--namespace", e))?;
    // A namespace of its own keeps its state in its run directory; a given one is the user's.
    let options = if a.namespace.is_some() {
        SupervisorOptions::for_namespace(ns.clone())
    } else {
        SupervisorOptions::ephemeral(ns.clone())
    };
    let mut options = options.map_err(|e| Failure::bad("--namespace", e))?;
    let (run_dir, state_dir) = (options.run_dir.clone(), options.state_dir.clone());
    // A fresh build: the world at its start, no marker map, no progress. The namespace is the
    // demo's own, so is its state: removed once the report is written.
    let _ = std::fs::remove_file(run_dir.join("initial_markers.json"));
    for stale in ["mission.json", "marker_map.json"] {
        let _ = std::fs::remove_file(state_dir.join(stale));
    }
    breadcrumb_node::files::write_atomic(
        &run_dir.join("world.json"),
        world_file(&structure).as_bytes(),
        breadcrumb_node::files::Access::Private,
    )
    .map_err(|e| Failure::Run(format!("cannot write the world file: {e}")))?;
    let request = request(&structure, a.radius, a.refine)?;
    let mavlink = a.vehicle == "mavlink";
    if mavlink {
        over_mavlink(&mut graph)?;
    }
    let recording = if a.no_record {
        None
    } else {
        let mut attach = vec![run_dir.join("world.json")];
        attach.extend(a.graph.clone());
        let path = recording::new_file(&ns_text)?;
        // A frame a second: the file stays tens of MB a minute.
        recording::add_recorder(
            &mut graph,
            &path,
            recording::DEMO_FRAMES_EVERY,
            &attach,
            &[],
        )?;
        Some(path)
    };
    if let Some(port) = a.live {
        recording::add_live(&mut graph, port)?;
        eprintln!(
            "demo: live view on ws://127.0.0.1:{port} (Foxglove: open a Foxglove WebSocket connection)"
        );
    }

    let cancel = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&cancel))
            .map_err(|e| Failure::Run(format!("cannot handle SIGINT and SIGTERM: {e}")))?;
    }
    options.cancel = Some(Arc::clone(&cancel));
    let started = Instant::now();
    let running = supervisor::start(&graph, &options).map_err(|e| Failure::Run(e.to_string()))?;

    // The loop's accuracy and latency, watched for the whole build.
    let watch_stop = Arc::new(AtomicBool::new(false));
    let watcher = {
        let (ns, stop) = (ns.clone(), Arc::clone(&watch_stop));
        std::thread::spawn(move || {
            crate::experiments::localize::watch(&ns, f64::INFINITY, usize::MAX, false, &stop)
        })
    };
    // Every pose's error and the mission's progress, to hold the plan's prediction to.
    let recorder = {
        let (ns, stop) = (ns.clone(), Arc::clone(&watch_stop));
        std::thread::spawn(move || flight::record(&ns, &stop))
    };
    let outcome = build(a, &ns, &request, &cancel, started);
    // The link's counts, from its last status (MAVLink messages each way).
    let link_counts = mavlink.then(|| link_status(&ns));
    watch_stop.store(true, Ordering::Relaxed);
    let summary = watcher
        .join()
        .map_err(|_| Failure::Run("the pose watcher panicked".to_owned()))?;
    let recorded = recorder
        .join()
        .map_err(|_| Failure::Run("the flight recorder panicked".to_owned()))?;
    let recorder_cpu_s = recording::recorder_cpu_seconds(&running.services());
    let states = running.shutdown();
    let run_seconds = started.elapsed().as_secs_f64();
    let built = outcome?;
    let summary = summary.map_err(Failure::Run)?;
    let recorded = recorded.map_err(Failure::Run)?;
    let (steps, alpha_m, refused) = predicted_steps(&flown_plan(&request, &built.actions));
    let mut prediction = flight::compare(&steps, &recorded, built.plan_id, alpha_m);
    if let Some(why) = refused {
        prediction["summary"]["check_error"] = Value::String(why);
    }
    let progress: Value = std::fs::read_to_string(state_dir.join("mission.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(Value::Null);
    let report = json!({
        "structure": structure.origin,
        "blocks_total": structure.blocks.len(),
        "blocks_placed": progress["blocks_placed"],
        "marker_moves": progress["markers_moved"],
        "min_certainty": progress["min_certainty"],
        "held_for_certainty_s": progress["held_for_certainty_s"],
        "pose_rmse_m": summary.pose_rmse_m,
        "loop_latency_ms": summary.loop_latency_ms,
        "frames": summary.frames,
        "build_seconds": built.seconds,
        "structure_matches_truth": built.structure_matches,
        "marker_map_matches_truth": built.map_matches,
        "restarts": states.iter().map(|s| u64::from(s.restarts)).sum::<u64>(),
        "namespace": ns_text,
        "plan_id": built.plan_id,
        "prediction_vs_flight": prediction,
        "aborted": built.aborted,
    });
    let mut report = report;
    report["vehicle"] = Value::String(a.vehicle.clone());
    if let Some(counts) = link_counts {
        report["mavlink"] = counts;
    }
    if let (Some(path), Value::Object(map)) = (&recording, &mut report) {
        if let Value::Object(lines) = recording::report(path, run_seconds, recorder_cpu_s) {
            map.extend(lines);
        }
        eprintln!("demo: recorded in {}", path.display());
    }
    let text = serde_json::to_string_pretty(&report)
        .map_err(|e| Failure::Run(format!("cannot write the report: {e}")))?;
    crate::files::write_atomic(&a.report, &text)
        .map_err(|e| Failure::Run(format!("cannot write {}: {e}", a.report.display())))?;
    let svg = a.report.with_extension("svg");
    draw(&built.blocks, &built.actions, structure.cell_size_m, &svg)
        .map_err(|e| Failure::Run(format!("cannot draw {}: {e}", svg.display())))?;
    eprintln!(
        "demo: {}",
        flight::summary_line(&report["prediction_vs_flight"]["summary"])
    );
    if let Some(why) = &built.aborted {
        return Err(Failure::Run(format!(
            "the mission was aborted ({why}); the marker map {} the world; report in {}",
            if built.map_matches {
                "matches"
            } else {
                "does not match"
            },
            a.report.display()
        )));
    }
    if !(built.structure_matches && built.map_matches) {
        return Err(Failure::Run(format!(
            "the build finished but the world disagrees (structure {}, marker map {}); report in {}",
            built.structure_matches,
            built.map_matches,
            a.report.display()
        )));
    }
    let mut out = report;
    out["report"] = Value::String(a.report.display().to_string());
    out["svg"] = Value::String(svg.display().to_string());
    Ok(out)
}

/// The MAVLink link's last status: messages sent to the autopilot and received from it.
fn link_status(ns: &Namespace) -> Value {
    let status = node(&format!("demo-link-{}", std::process::id())).and_then(|n| {
        breadcrumb_interfaces::topics::VEHICLE_STATUS
            .subscriber(&n, ns)
            .map(|s| (n, s))
    });
    let Ok((_node, status)) = status else {
        return json!({"error": "cannot read vehicle/status"});
    };
    let mut newest = None;
    let t0 = Instant::now();
    while newest.is_none() && t0.elapsed() < Duration::from_secs(3) {
        while let Ok(Some(s)) = status.receive() {
            newest = s.ok().or(newest);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    newest.map_or_else(
        || json!({"error": "no vehicle/status within 3 s"}),
        |s| json!({"sent_to_autopilot": s.sent, "received_from_autopilot": s.received, "link": format!("{:?}", s.link), "mode": s.mode}),
    )
}

struct Built {
    plan_id: u64,
    seconds: f64,
    structure_matches: bool,
    map_matches: bool,
    blocks: Vec<Slot>,
    actions: Vec<PlanAction>,
    /// Why the mission was aborted, if it was.
    aborted: Option<String>,
}

fn build(
    a: &DemoArgs,
    ns: &Namespace,
    request: &PlanRequest,
    cancel: &AtomicBool,
    started: Instant,
) -> Result<Built, Failure> {
    let run = |e: String| Failure::Run(e);
    let node = node(&format!("demo-{}", std::process::id())).map_err(|e| run(e.to_string()))?;
    let plans = PLAN.subscriber(&node, ns).map_err(|e| run(e.to_string()))?;
    let status = MISSION_STATUS
        .subscriber(&node, ns)
        .map_err(|e| run(e.to_string()))?;
    let worlds = SIM_WORLD
        .subscriber(&node, ns)
        .map_err(|e| run(e.to_string()))?;
    let maps = MARKER_MAP
        .subscriber(&node, ns)
        .map_err(|e| run(e.to_string()))?;
    let client = PLAN_REQUESTS
        .client(&node, ns)
        .map_err(|e| run(e.to_string()))?;
    let pending = client
        .request(request.clone())
        .map_err(|e| run(e.to_string()))?;
    let reply = client
        .wait_reply_cloned(&pending, Duration::from_secs(120))
        .map_err(|e| run(format!("the planner service: {e}")))?;
    if reply.status != PlanReplyStatus::Planned {
        return Err(Failure::Run(format!(
            "the planner refused the structure ({:?}): {}",
            reply.status,
            reply.reason.as_str()
        )));
    }
    // The plan itself, for the drawing.
    let mut actions = Vec::new();
    let t0 = Instant::now();
    while actions.is_empty() && t0.elapsed() < Duration::from_secs(10) {
        while let Some(s) = plans.receive().map_err(|e| run(e.to_string()))? {
            let Some(s) = s.ok() else { continue };
            if s.user_header().plan_id == reply.plan_id {
                actions = s.payload().to_vec();
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let mut aborted = None;
    let bar = if a.quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(u64::from(reply.action_count))
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} actions  {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    let deadline = Duration::from_secs_f64(a.timeout.max(1.0));
    loop {
        if cancel.load(Ordering::Relaxed) {
            bar.abandon_with_message("stopped");
            return Err(Failure::Run(
                "stopped on a signal before the build finished".to_owned(),
            ));
        }
        if started.elapsed() > deadline {
            bar.abandon_with_message("timed out");
            return Err(Failure::Run(format!(
                "the build did not finish in {} s",
                a.timeout
            )));
        }
        let mut newest = None;
        while let Some(s) = status.receive().map_err(|e| run(e.to_string()))? {
            newest = s.ok().or(newest);
        }
        if let Some(s) = newest.filter(|s| s.plan_id == reply.plan_id) {
            bar.set_position(u64::from(s.next_action));
            bar.set_message(format!(
                "blocks {}  markers moved {}  C* {:.4}  {:?}: {}",
                s.blocks_placed,
                s.markers_moved,
                s.certainty,
                s.state,
                s.reason.as_str()
            ));
            if s.state == MissionState::Done {
                bar.finish();
                break;
            }
            if s.state == MissionState::Aborted {
                bar.abandon();
                aborted = Some(s.reason.as_str().to_owned());
                break;
            }
            if s.state == MissionState::Failed {
                bar.abandon();
                return Err(Failure::Run(format!(
                    "the mission failed: {}",
                    s.reason.as_str()
                )));
            }
        }
        let _ = status
            .listener()
            .timed_wait(|_| {}, Duration::from_millis(200));
    }
    let seconds = started.elapsed().as_secs_f64();
    // The world as built, and the map, against the plan.
    std::thread::sleep(Duration::from_millis(300));
    let world = worlds
        .latest()
        .map_err(|e| run(e.to_string()))?
        .and_then(Delivery::ok)
        .ok_or_else(|| run("no sim/world received".to_owned()))?;
    let mut built: Vec<Slot> = world.blocks.as_slice().to_vec();
    built.sort_unstable();
    let mut wanted: Vec<Slot> = request.blocks.as_slice().to_vec();
    wanted.sort_unstable();
    let mut map = None;
    let t0 = Instant::now();
    while map.is_none() && t0.elapsed() < Duration::from_secs(3) {
        map = maps
            .latest()
            .map_err(|e| run(e.to_string()))?
            .and_then(Delivery::ok);
        std::thread::sleep(Duration::from_millis(50));
    }
    let map_matches = map.is_some_and(|m| {
        world.markers.as_slice().iter().all(|t| {
            m.get(t.id).is_some_and(|e| {
                e.in_gripper == t.in_gripper
                    && (0..3)
                        .all(|k| (e.pose.position_m()[k] - t.pose.position_m()[k]).abs() < 1e-6)
            })
        }) && m.markers.len() == world.markers.len()
    });
    Ok(Built {
        plan_id: reply.plan_id,
        seconds,
        structure_matches: built == wanted,
        map_matches,
        blocks: built,
        actions,
        aborted,
    })
}

/// Top view of the built structure (columns shaded by height) and the markers' hops.
fn draw(
    blocks: &[Slot],
    actions: &[PlanAction],
    cell: f64,
    path: &Path,
) -> Result<(), Box<dyn std::error::Error>> {
    use plotters::prelude::*;
    let mut heights: std::collections::HashMap<(i32, i32), i32> = std::collections::HashMap::new();
    for b in blocks {
        let h = heights.entry((b[0], b[1])).or_insert(0);
        *h = (*h).max(b[2] + 1);
    }
    let mut pts: Vec<(i32, i32)> = heights.keys().copied().collect();
    for a in actions {
        pts.push((a.from[0], a.from[1]));
        pts.push((a.to[0], a.to[1]));
    }
    let lo = (
        pts.iter().map(|p| p.0).min().unwrap_or(0) - 1,
        pts.iter().map(|p| p.1).min().unwrap_or(0) - 1,
    );
    let hi = (
        pts.iter().map(|p| p.0).max().unwrap_or(0) + 2,
        pts.iter().map(|p| p.1).max().unwrap_or(0) + 2,
    );
    let top = heights.values().copied().max().unwrap_or(1).max(1);
    let root = SVGBackend::new(path, (640, 640)).into_drawing_area();
    root.fill(&WHITE)?;
    let x = (f64::from(lo.0) * cell)..(f64::from(hi.0) * cell);
    let y = (f64::from(lo.1) * cell)..(f64::from(hi.1) * cell);
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "built structure (grey: height) and marker hops",
            ("sans-serif", 18),
        )
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(40)
        .build_cartesian_2d(x, y)?;
    chart
        .configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .draw()?;
    for (&(i, j), &h) in &heights {
        let shade = 220 - (150 * h / top) as u8;
        let c = RGBColor(shade, shade, shade);
        chart.draw_series(std::iter::once(Rectangle::new(
            [
                (f64::from(i) * cell, f64::from(j) * cell),
                (f64::from(i + 1) * cell, f64::from(j + 1) * cell),
            ],
            c.filled(),
        )))?;
    }
    let palette = [RED, BLUE, GREEN, MAGENTA, CYAN, BLACK];
    for a in actions
        .iter()
        .filter(|a| a.kind == PlanActionKind::MoveMarker)
    {
        let colour = palette[a.marker_id as usize % palette.len()];
        let p = |s: Slot| {
            (
                (f64::from(s[0]) + 0.5) * cell,
                (f64::from(s[1]) + 0.5) * cell,
            )
        };
        chart.draw_series(LineSeries::new(
            [p(a.from), p(a.to)],
            colour.stroke_width(2),
        ))?;
        chart.draw_series(std::iter::once(Circle::new(p(a.to), 3, colour.filled())))?;
    }
    root.present()?;
    Ok(())
}
