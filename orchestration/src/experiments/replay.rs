//! `breadcrumb replay FILE`: a recording published again (`breadcrumb-replay`), into a running
//! graph's namespace; with `--rerun`, into a graph of its own that runs detection, noise
//! prediction and fusion again on the recorded frames (`orchestration/graphs/replay.toml`), and
//! the poses that come out compared with the recorded ones, frame by frame.

use std::collections::BTreeMap;
use std::ffi::OsString;
use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde_json::{Value, json};

use crate::failure::Failure;
use breadcrumb_interfaces::process::node;
use breadcrumb_interfaces::topics::{Delivery, POSE};
use breadcrumb_interfaces::wire::checked_from_bytes;
use breadcrumb_interfaces::{FusionStatus, Namespace, PoseEstimate};
use breadcrumb_recorder::replay::{Rate, describe, known, reader};
use breadcrumb_runtime::graph::{BinarySearch, Graph, RUN_DIR_PLACEHOLDER};
use breadcrumb_runtime::status::ServiceState;
use breadcrumb_runtime::supervisor::{self, SupervisorOptions};

/// The replay's binary, beside `breadcrumb`.
const REPLAY_BINARY: &str = "breadcrumb-replay";

/// The topics the re-run stages publish: compared, never replayed into the re-run.
const RERUN_OUTPUTS: [&str; 3] = ["detector/observations", "noise/covariances", "fusion/pose"];

/// The replay's summary in the re-run's directory (`breadcrumb-replay --summary`).
const REPLAY_SUMMARY: &str = "replay-summary.json";

/// How long the graph may take to be up before the replay starts.
const READY_WAIT: Duration = Duration::from_secs(60);

/// How long the re-run stages get, after the replay is done, to finish the last frames.
const DRAIN: Duration = Duration::from_secs(2);

/// `breadcrumb replay`: publish a recording again.
#[derive(Debug, clap::Args)]
pub(crate) struct ReplayArgs {
    /// The MCAP file a recorder wrote.
    file: PathBuf,
    /// The pace: a factor of the recorded one (1: as recorded), or `max`: as fast as the loop
    /// takes the frames (each one once `--after` has answered the one before).
    #[arg(long, default_value = "1")]
    rate: Rate,
    /// At `--rate max`, send a frame only once this topic (the loop's last stage) has answered
    /// the one before, or half a second later; `none`: send every message at once [default:
    /// `fusion/pose`].
    #[arg(long, value_name = "TOPIC|none")]
    after: Option<String>,
    /// Replay only this topic (repeatable; default: every channel; with `--rerun`: the re-run
    /// stages' inputs).
    #[arg(long = "topic", value_name = "NAME")]
    topics: Vec<String>,
    /// The namespace to publish into [default: `BREADCRUMB_NAMESPACE`, else `breadcrumb`;
    /// with `--rerun`: replay-PID, a graph of its own].
    #[arg(long, value_name = "NS")]
    namespace: Option<String>,
    /// Run detection, noise prediction and fusion again on the recorded frames and compare
    /// the poses with the recorded ones: a JSON report.
    #[arg(long)]
    rerun: bool,
    /// With `--rerun`: the graph to run [default: the built-in `replay.toml`]; its service
    /// `replay` is given the file.
    #[arg(long, value_name = "FILE", requires = "rerun")]
    graph: Option<PathBuf>,
}

/// Runs `breadcrumb replay`.
pub(crate) fn run(a: &ReplayArgs) -> Result<Value, Failure> {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    if a.rerun {
        return rerun(a);
    }
    let mut args: Vec<OsString> = vec!["--rate".into()];
    args.push(rate_text(a.rate).into());
    if let Some(after) = &a.after {
        args.extend(["--after".into(), after.into()]);
    }
    for t in &a.topics {
        args.extend(["--topic".into(), t.into()]);
    }
    // The file last, after `--`: a name that starts with `-` is still a file.
    args.extend(["--".into(), a.file.clone().into()]);
    Err(crate::run::exec_service(
        REPLAY_BINARY,
        &args,
        a.namespace.as_deref(),
    ))
}

fn rate_text(rate: Rate) -> String {
    match rate {
        Rate::Max => "max".to_owned(),
        Rate::Times(x) => x.to_string(),
    }
}

/// The re-run: the graph with the file, the poses it makes, and the comparison.
fn rerun(a: &ReplayArgs) -> Result<Value, Failure> {
    let recorded = recorded_poses(&a.file)?;
    let mut graph = match &a.graph {
        Some(path) => Graph::load(path).map_err(|e| Failure::bad("--graph", e))?,
        None => Graph::embedded(
            "replay.toml",
            crate::experiments::built_in::GRAPHS,
            &BinarySearch::from_env(),
        )
        .map_err(|e| Failure::Run(format!("the built-in graph: {e}")))?,
    };
    let file = std::path::absolute(&a.file)
        .map_err(|e| Failure::bad("FILE", format!("{}: {e}", a.file.display())))?;
    let replay = graph
        .services
        .iter_mut()
        .find(|s| s.name == "replay")
        .ok_or_else(|| Failure::bad("--graph", "it has no service named replay"))?;
    replay.args.insert(0, file.display().to_string());
    // Paused until every stage is up (below), so the re-run starts at the recording's start.
    replay.args.extend([
        "--paused".to_owned(),
        "--rate".to_owned(),
        rate_text(a.rate),
    ]);
    if let Some(after) = &a.after {
        replay.args.extend(["--after".to_owned(), after.clone()]);
    }
    replay.args.extend([
        "--summary".to_owned(),
        format!("{RUN_DIR_PLACEHOLDER}/{REPLAY_SUMMARY}"),
    ]);
    if !a.topics.is_empty() {
        // The topics given replace the graph's; never one the re-run itself makes.
        if let Some(t) = a
            .topics
            .iter()
            .find(|t| RERUN_OUTPUTS.contains(&t.as_str()))
        {
            return Err(Failure::bad(
                "--topic",
                format!("{t} is made by the re-run stages, not replayed into them"),
            ));
        }
        let mut kept = Vec::new();
        let mut args = replay.args.iter();
        while let Some(arg) = args.next() {
            if arg == "--topic" {
                args.next();
            } else {
                kept.push(arg.clone());
            }
        }
        replay.args = kept;
        for t in &a.topics {
            replay.args.extend(["--topic".to_owned(), t.clone()]);
        }
    }
    let ns_text = a
        .namespace
        .clone()
        .unwrap_or_else(|| format!("replay-{}", std::process::id()));
    let ns = Namespace::new(&ns_text).map_err(|e| Failure::bad("--namespace", e))?;
    let mut options =
        SupervisorOptions::ephemeral(ns.clone()).map_err(|e| Failure::bad("--namespace", e))?;
    let cancel = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&cancel))
            .map_err(|e| Failure::Run(format!("cannot handle SIGINT and SIGTERM: {e}")))?;
    }
    options.cancel = Some(Arc::clone(&cancel));
    // Subscribed before anything starts, so no re-run pose is missed.
    let iox = node(&format!("replay-cli-{}", std::process::id()))
        .map_err(|e| Failure::Run(e.to_string()))?;
    let poses = POSE
        .subscriber(&iox, &ns)
        .map_err(|e| Failure::Run(e.to_string()))?;
    let running = supervisor::start(&graph, &options).map_err(|e| Failure::Run(e.to_string()))?;
    let run_dir = running.run_dir().to_path_buf();
    // A summary an earlier run of the namespace left is not this replay's.
    let _ = std::fs::remove_file(run_dir.join(REPLAY_SUMMARY));
    start_when_up(&running, &cancel)?;
    let mut rerun: BTreeMap<u64, PoseEstimate> = BTreeMap::new();
    let mut refused = 0u64;
    let mut done: Option<Instant> = None;
    let mut replay_exit = None;
    while !cancel.load(Ordering::Relaxed) && done.is_none_or(|t| t.elapsed() < DRAIN) {
        // Woken by each pose (its buffer is shallow, and at `--rate max` they come fast).
        let _ = poses
            .listener()
            .timed_wait(|_| {}, Duration::from_millis(20));
        loop {
            match poses.receive() {
                Ok(Some(Delivery::Valid(p))) => {
                    rerun.insert(p.frame_seq, p);
                }
                Ok(Some(Delivery::Refused(_))) => refused += 1,
                Ok(None) => break,
                Err(e) => return Err(Failure::Run(e.to_string())),
            }
        }
        if done.is_none()
            && let Some(s) = running.services().into_iter().find(|s| s.name == "replay")
            && matches!(s.state, ServiceState::Stopped | ServiceState::Failed)
        {
            replay_exit = s.last_exit;
            done = Some(Instant::now());
        }
    }
    let states = running.shutdown();
    let restarts: u64 = states.iter().map(|s| u64::from(s.restarts)).sum();
    let replay_state = states.iter().find(|s| s.name == "replay").map(|s| s.state);
    if replay_state == Some(ServiceState::Failed) {
        return Err(Failure::Run(format!(
            "the replay failed ({}); its log is {}",
            replay_exit.unwrap_or_else(|| "no exit status".to_owned()),
            run_dir.join("logs").join("replay.log").display()
        )));
    }
    let mut report = compare(&recorded, &rerun);
    // What the replay sent, skipped and how the loop paced it (`--rate max`).
    report["replay"] = std::fs::read(run_dir.join(REPLAY_SUMMARY))
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .unwrap_or(Value::Null);
    report["namespace"] = Value::from(ns_text);
    report["refused_rerun_poses"] = Value::from(refused);
    report["restarts"] = Value::from(restarts);
    if report["matched_frames"] == 0 {
        // Nothing compared is no agreement.
        return Err(Failure::Report {
            value: report,
            why: format!(
                "no re-run pose matched a recorded frame ({} recorded, {} re-run); the logs are in {}",
                recorded.len(),
                rerun.len(),
                run_dir.join("logs").display()
            ),
        });
    }
    Ok(report)
}

/// Sends the paused replay SIGUSR1 once every service of the graph is ready (a minute at
/// most).
fn start_when_up(running: &supervisor::RunningGraph, cancel: &AtomicBool) -> Result<(), Failure> {
    let t0 = Instant::now();
    loop {
        let services = running.services();
        if let Some(s) = services.iter().find(|s| s.state == ServiceState::Failed) {
            return Err(Failure::Run(format!(
                "{} failed before the replay started ({}); its log is {}",
                s.name,
                s.last_exit.as_deref().unwrap_or("no exit status"),
                running
                    .run_dir()
                    .join("logs")
                    .join(format!("{}.log", s.name))
                    .display()
            )));
        }
        if services.iter().all(|s| s.state == ServiceState::Ready) {
            let pid = services
                .iter()
                .find(|s| s.name == "replay")
                .and_then(|s| s.pid)
                .and_then(|p| rustix::process::Pid::from_raw(i32::try_from(p).ok()?))
                .ok_or_else(|| Failure::Run("the replay has no process".to_owned()))?;
            return rustix::process::kill_process(pid, rustix::process::Signal::USR1)
                .map_err(|e| Failure::Run(format!("cannot start the replay: {e}")));
        }
        if cancel.load(Ordering::Relaxed) || t0.elapsed() > READY_WAIT {
            return Err(Failure::Run(format!(
                "the graph was not up after {} s",
                READY_WAIT.as_secs()
            )));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The poses of the recording's `fusion/pose` channel, by frame; read with the `mcap` crate.
fn recorded_poses(path: &Path) -> Result<BTreeMap<u64, PoseEstimate>, Failure> {
    let file =
        File::open(path).map_err(|e| Failure::bad("FILE", format!("{}: {e}", path.display())))?;
    let mut poses = BTreeMap::new();
    let mut channel = None;
    for message in reader(BufReader::new(file)) {
        let message = match message {
            Ok(m) => m,
            // A file cut short: the poses before the cut (the replay says where it was cut).
            Err(mcap::McapError::UnexpectedEof | mcap::McapError::UnexpectedEoc)
                if !poses.is_empty() =>
            {
                break;
            }
            Err(e) => {
                let why = describe(&e, poses.len() as u64);
                return Err(Failure::bad("FILE", format!("{}: {why}", path.display())));
            }
        };
        if message.channel.topic != POSE.name {
            continue;
        }
        // One channel of poses, recorded as this build writes them.
        match channel {
            None => {
                known(&message.channel).map_err(|why| {
                    Failure::bad(
                        "FILE",
                        format!("{}: its {}: {why}", path.display(), POSE.name),
                    )
                })?;
                channel = Some(message.channel.id);
            }
            Some(id) if id != message.channel.id => {
                return Err(Failure::bad(
                    "FILE",
                    format!("{}: more than one channel of {}", path.display(), POSE.name),
                ));
            }
            Some(_) => {}
        }
        let pose: PoseEstimate = checked_from_bytes(&message.data).map_err(|e| {
            Failure::bad(
                "FILE",
                format!("{}: a recorded pose is refused: {e}", path.display()),
            )
        })?;
        poses.insert(pose.frame_seq, pose);
    }
    if poses.is_empty() {
        return Err(Failure::bad(
            "FILE",
            format!(
                "{}: no recorded {} to compare with (record it, or replay without --rerun)",
                path.display(),
                POSE.name
            ),
        ));
    }
    Ok(poses)
}

/// The largest differences between the recorded and the re-run pose of each frame both have.
fn compare(recorded: &BTreeMap<u64, PoseEstimate>, rerun: &BTreeMap<u64, PoseEstimate>) -> Value {
    let (mut matched, mut status_differs, mut non_finite) = (0usize, 0usize, 0usize);
    let (mut position, mut covariance, mut certainty) = (0.0f64, 0.0f64, 0.0f64);
    let mut worst_frame = None;
    let mut differing = Vec::new();
    let mut changed: BTreeMap<String, usize> = BTreeMap::new();
    for (seq, r) in recorded {
        let Some(p) = rerun.get(seq) else { continue };
        matched += 1;
        if r.status != p.status {
            status_differs += 1;
            *changed
                .entry(format!("{} -> {}", status_name(r), status_name(p)))
                .or_insert(0usize) += 1;
            continue;
        }
        if r.status != FusionStatus::Ok {
            continue;
        }
        // A NaN would hide from the largest differences below: counted apart.
        let numbers = |e: &PoseEstimate| {
            e.position_world_m
                .iter()
                .chain(e.covariance_world_m2.iter().flatten())
                .chain([&e.certainty])
                .all(|x| x.is_finite())
        };
        if !(numbers(r) && numbers(p)) {
            non_finite += 1;
            continue;
        }
        let d = (0..3)
            .map(|i| (r.position_world_m[i] - p.position_world_m[i]).abs())
            .fold(0.0, f64::max);
        if d > position {
            position = d;
            worst_frame = Some(*seq);
        }
        let c = r
            .covariance_world_m2
            .iter()
            .flatten()
            .zip(p.covariance_world_m2.iter().flatten())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        covariance = covariance.max(c);
        let k = (r.certainty - p.certainty).abs();
        certainty = certainty.max(k);
        if d > 0.0 || c > 0.0 || k > 0.0 || r.marker_ids != p.marker_ids {
            differing.push(*seq);
        }
    }
    json!({
        "recorded_poses": recorded.len(),
        "rerun_poses": rerun.len(),
        "matched_frames": matched,
        "status_differs": status_differs,
        "non_finite_frames": non_finite,
        "status_changes": changed,
        "max_position_diff_m": position,
        "max_covariance_diff_m2": covariance,
        "max_certainty_diff": certainty,
        "worst_frame": worst_frame,
        "differing_frames": differing.len(),
        "first_recorded_frame": recorded.keys().next(),
        "differing_first_8": differing.iter().take(8).collect::<Vec<_>>(),
    })
}

fn status_name(p: &PoseEstimate) -> String {
    p.status
        .get()
        .map_or_else(|e| format!("{e}"), |s| format!("{s:?}"))
}
