//! The recording a run makes of itself (`breadcrumb demo` records by default): a recorder added
//! to the graph, writing a new file in the user's recordings directory, and what it cost.

use std::path::{Path, PathBuf};

use breadcrumb_runtime::graph::{Graph, RestartPolicy, ServiceSpec};
use breadcrumb_runtime::status::ServiceStatus;
use serde_json::{Value, json};

use crate::failure::Failure;

/// One frame in this many is recorded by a demo's own recording: one a second.
pub(crate) const DEMO_FRAMES_EVERY: u64 = 15;

/// The recorder's service name in a graph it is added to.
pub(crate) const RECORDER: &str = "recorder";

/// `/proc/<pid>/stat` counts CPU time in USER_HZ ticks: 100 a second on every Linux
/// architecture the project runs on (x86-64, arm64).
const TICKS_PER_SECOND: f64 = 100.0;

/// A new file for a run of `namespace` in the user's recordings directory.
///
/// # Errors
/// The recordings directory cannot be made.
pub(crate) fn new_file(namespace: &str) -> Result<PathBuf, Failure> {
    breadcrumb_recorder::place::output_path(None, namespace)
        .map_err(|e| Failure::Run(e.to_string()))
}

/// Adds a recorder of every stream to `graph`, writing `path` (one camera frame in
/// `frames_every`) with `attach` kept in it, and the recorder's arguments `extra`. It is never restarted (a recorder that stops, at a
/// full disk say, leaves the loop alone and its file as it was).
///
/// # Errors
/// `breadcrumb-recorder` is not found, or the graph is empty.
pub(crate) fn add_recorder(
    graph: &mut Graph,
    path: &Path,
    frames_every: u64,
    attach: &[PathBuf],
    extra: &[&str],
) -> Result<(), Failure> {
    let mut args: Vec<String> = extra.iter().map(|a| (*a).to_owned()).collect();
    args.extend([
        "--out".to_owned(),
        path.display().to_string(),
        "--every".to_owned(),
        format!("camera/frames={frames_every}"),
    ]);
    for f in attach {
        args.extend(["--attach".to_owned(), f.display().to_string()]);
    }
    add_watcher(graph, RECORDER, "breadcrumb-recorder", args, "--no-record")
}

/// The live view's service name in a graph it is added to.
pub(crate) const LIVE: &str = "live";

/// Adds the live view (`breadcrumb-live`) to `graph`, serving on loopback's `port`. Never
/// restarted either: a viewer that fails leaves the loop alone.
///
/// # Errors
/// `breadcrumb-live` is not found, or the graph is empty.
pub(crate) fn add_live(graph: &mut Graph, port: u16) -> Result<(), Failure> {
    let args = vec!["--port".to_owned(), port.to_string()];
    add_watcher(graph, LIVE, "breadcrumb-live", args, "without --live")
}

/// Adds `binary` with `args` to `graph` as service `name`, a watcher of the graph's topics
/// (taps, no declared ports) that is never restarted; `without` says how to run without it.
fn add_watcher(
    graph: &mut Graph,
    name: &str,
    binary: &str,
    args: Vec<String>,
    without: &str,
) -> Result<(), Failure> {
    let found = crate::run::service_binary(binary).ok_or_else(|| {
        Failure::Run(format!(
            "{binary} not found beside breadcrumb ({without} runs without it)"
        ))
    })?;
    let template = graph
        .services
        .first()
        .cloned()
        .ok_or_else(|| Failure::Run("the graph has no service".to_owned()))?;
    graph.services.push(ServiceSpec {
        name: name.to_owned(),
        binary: found,
        binary_as_written: binary.to_owned(),
        args,
        after: Vec::new(),
        after_written: false,
        ports: None,
        optional_inputs: Vec::new(),
        env: std::collections::BTreeMap::new(),
        restart: RestartPolicy::Never,
        ..template
    });
    Ok(())
}

/// The CPU seconds the recorder of `services` has used so far, if it runs.
pub(crate) fn recorder_cpu_seconds(services: &[ServiceStatus]) -> Option<f64> {
    services
        .iter()
        .find(|s| s.name == RECORDER)
        .and_then(|s| s.pid)
        .and_then(cpu_seconds)
}

/// CPU seconds process `pid` has used so far (user and system), if `/proc` says.
fn cpu_seconds(pid: u32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The fields after the command name, which is in parentheses and may hold spaces.
    let rest = stat.get(stat.rfind(')')? + 2..)?;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of the line, 12 and 13 after the name and state.
    let ticks = fields.get(11)?.parse::<u64>().ok()? + fields.get(12)?.parse::<u64>().ok()?;
    Some(ticks as f64 / TICKS_PER_SECOND)
}

/// The report's lines on the recording at `path`, made over `seconds` by a recorder that used
/// `cpu_s` CPU seconds.
pub(crate) fn report(path: &Path, seconds: f64, cpu_s: Option<f64>) -> Value {
    let bytes = std::fs::metadata(path).map(|m| m.len()).ok();
    let mb = bytes.map(|b| b as f64 / 1e6);
    json!({
        "recording": path.display().to_string(),
        "recording_mb": mb,
        "recording_mb_per_min": mb.filter(|_| seconds > 0.0).map(|mb| mb * 60.0 / seconds),
        // Of one CPU: 0.5 is half a core.
        "recorder_cpu_share": cpu_s.filter(|_| seconds > 0.0).map(|c| c / seconds),
    })
}
