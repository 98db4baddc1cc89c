//! The status of a running graph: the status file the supervisor keeps in the namespace's run
//! directory, and `breadcrumb status`, which reads it and measures every topic's rate.
//!
//! The run directory of namespace `NS` is `$XDG_RUNTIME_DIR/breadcrumb-run/NS/` (or
//! `/tmp/breadcrumb-run/NS/` without `XDG_RUNTIME_DIR`); the status file is `status.json` in it,
//! replaced atomically (written beside it, then renamed) on every change and once a second:
//!
//! ```json
//! {"namespace":"breadcrumb","supervisor_pid":4242,"started_unix_s":1767225600.0,
//!  "services":[{"name":"camera","pid":4250,"state":"ready","restarts":0,"last_exit":null,
//!               "since_unix_s":1767225600.2}]}
//! ```

use core::fmt::Debug;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use breadcrumb_interfaces::topics::{
    ATTITUDE, COVARIANCES, FRAME_TRUTH, FRAMES, HEALTH, MARKER_MAP, MISSION_STATUS, OBSERVATIONS,
    PLAN, POSE, SETPOINT, SIM_WORLD, Topic,
};
use breadcrumb_interfaces::{Namespace, NodeHealth, NodeState, TransportError, monotonic_now_ns};
use iceoryx2::node::Node;
use iceoryx2::prelude::{NodeBuilder, NodeName, ZeroCopySend, ipc};
use iceoryx2::service::Service;
use iceoryx2_bb_container::string::String as _;
use iceoryx2_bb_container::vector::Vector as _;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use crate::Failure;
use crate::supervisor::ServiceStatus;

/// Name of the status file inside the run directory.
pub const STATUS_FILE_NAME: &str = "status.json";

/// Longest measurement of `breadcrumb status`, seconds.
const MAX_SECONDS: f64 = 3600.0;

/// How often the topic counters drain their subscribers: well inside the smallest subscriber
/// buffer (2 samples) at the graph's rates.
const DRAIN_PERIOD: Duration = Duration::from_millis(10);

/// A failure around the status file or the rate measurement.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum StatusError {
    /// The namespace does not make a run directory path.
    #[error(
        "namespace {namespace:?} makes no run directory: '.', '..' and empty parts are refused"
    )]
    RunDir {
        /// The namespace.
        namespace: String,
    },
    /// The status file cannot be written.
    #[error("cannot write the status file {path}: {detail}")]
    Write {
        /// The file.
        path: String,
        /// The operating system's error.
        detail: String,
    },
    /// There is no status file.
    #[error("no status file {path}")]
    Missing {
        /// The file.
        path: String,
    },
    /// The status file cannot be read or parsed.
    #[error("cannot read the status file {path}: {detail}")]
    Read {
        /// The file.
        path: String,
        /// Why.
        detail: String,
    },
    /// The measuring node cannot be created.
    #[error("cannot create the iceoryx2 node {name}: {detail}")]
    Node {
        /// The node's name.
        name: String,
        /// iceoryx2's error.
        detail: String,
    },
    /// SIGINT or SIGTERM during the measurement.
    #[error("interrupted")]
    Interrupted,
}

/// The status file's content.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StatusFile {
    /// The graph's namespace.
    pub namespace: String,
    /// Process id of the supervisor.
    pub supervisor_pid: u32,
    /// When the supervisor started the graph, seconds since the Unix epoch.
    pub started_unix_s: f64,
    /// Every service, in start order.
    pub services: Vec<ServiceStatus>,
}

/// The run directory of `namespace`: `$XDG_RUNTIME_DIR/breadcrumb-run/<namespace>/`, or under
/// `/tmp` when `XDG_RUNTIME_DIR` is unset or not absolute. A `/` in the namespace nests.
///
/// # Errors
/// [`StatusError::RunDir`] for a namespace with `.`, `..` or empty parts.
pub fn run_dir(namespace: &Namespace) -> Result<PathBuf, StatusError> {
    let base = std::env::var_os("XDG_RUNTIME_DIR")
        .map(PathBuf::from)
        .filter(|p| p.is_absolute())
        .unwrap_or_else(std::env::temp_dir);
    let mut dir = base.join("breadcrumb-run");
    for part in namespace.as_str().split('/') {
        if part.is_empty() || part == "." || part == ".." {
            return Err(StatusError::RunDir {
                namespace: namespace.as_str().to_owned(),
            });
        }
        dir.push(part);
    }
    Ok(dir)
}

/// The status file of a run directory.
#[must_use]
pub fn status_file_in(run_dir: &Path) -> PathBuf {
    run_dir.join(STATUS_FILE_NAME)
}

/// Replaces the status file atomically: written beside it, then renamed over it, so a reader
/// never sees half a file.
///
/// # Errors
/// [`StatusError::Write`].
pub fn write_status_file(path: &Path, status: &StatusFile) -> Result<(), StatusError> {
    let err = |e: &dyn std::fmt::Display| StatusError::Write {
        path: path.display().to_string(),
        detail: e.to_string(),
    };
    let mut text = serde_json::to_string(status).map_err(|e| err(&e))?;
    text.push('\n');
    let tmp = path.with_file_name(format!(".{STATUS_FILE_NAME}.{}.tmp", std::process::id()));
    std::fs::write(&tmp, text).map_err(|e| err(&e))?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        err(&e)
    })
}

/// Reads a status file.
///
/// # Errors
/// [`StatusError::Missing`] or [`StatusError::Read`].
pub fn read_status_file(path: &Path) -> Result<StatusFile, StatusError> {
    let shown = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| {
        if e.kind() == std::io::ErrorKind::NotFound {
            StatusError::Missing {
                path: shown.clone(),
            }
        } else {
            StatusError::Read {
                path: shown.clone(),
                detail: e.to_string(),
            }
        }
    })?;
    serde_json::from_str(&text).map_err(|e| StatusError::Read {
        path: shown,
        detail: e.to_string(),
    })
}

/// Whether a process with this pid runs (one we may not signal counts; a zombie, dead but
/// not yet reaped by its parent, does not).
#[must_use]
pub fn process_alive(pid: u32) -> bool {
    let Some(raw) = i32::try_from(pid)
        .ok()
        .and_then(rustix::process::Pid::from_raw)
    else {
        return false;
    };
    let exists = match rustix::process::test_kill_process(raw) {
        Ok(()) => true,
        Err(e) => e == rustix::io::Errno::PERM,
    };
    exists && !is_zombie(pid)
}

/// Whether `/proc` shows the process as a zombie (state `Z` or `X`, after the parenthesised
/// command name, which may itself hold spaces and parentheses).
fn is_zombie(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|stat| {
        stat.rsplit_once(')')
            .and_then(|(_, rest)| rest.split_whitespace().next())
            .is_some_and(|state| state == "Z" || state == "X")
    })
}

/// Samples received on one topic during a measurement.
#[derive(Debug, Clone, PartialEq)]
pub struct TopicRate {
    /// The topic's name inside the namespace.
    pub name: &'static str,
    /// Samples published during the window and received.
    pub samples: u64,
    /// Why the topic could not be watched, if it could not.
    pub error: Option<String>,
}

type Drain = Box<dyn FnMut() -> Result<u64, TransportError>>;

struct Probe {
    name: &'static str,
    drain: Option<Drain>,
    samples: u64,
    error: Option<String>,
}

impl Probe {
    fn failed(name: &'static str, error: &TransportError) -> Self {
        Self {
            name,
            drain: None,
            samples: 0,
            error: Some(error.to_string()),
        }
    }

    fn watching(name: &'static str, drain: Drain) -> Self {
        Self {
            name,
            drain: Some(drain),
            samples: 0,
            error: None,
        }
    }
}

/// Counts the samples of every topic of [`ALL_TOPIC_NAMES`](breadcrumb_interfaces::topics::ALL_TOPIC_NAMES)
/// through one subscriber each (opened, or created with the topic's own QoS if no service has it
/// yet).
///
/// A topic with history hands a new subscriber its last samples; those were published before
/// the window, so the first `history_size` samples count only if their stamp is not older than
/// the moment the counter was opened.
pub struct RateCounter {
    probes: Vec<Probe>,
}

impl Debug for RateCounter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RateCounter")
            .field(
                "topics",
                &self.probes.iter().map(|p| p.name).collect::<Vec<_>>(),
            )
            .finish()
    }
}

fn sized_probe<S: Service + 'static, P: Debug + ZeroCopySend + 'static>(
    topic: Topic<P>,
    node: &Node<S>,
    ns: &Namespace,
    since_ns: u64,
    stamp_ns: fn(&P) -> u64,
) -> Probe {
    match topic.subscriber(node, ns) {
        Ok(sub) => {
            let mut maybe_history = topic.qos.history_size;
            Probe::watching(
                topic.name,
                Box::new(move || {
                    sub.drain_notifications()?;
                    let mut n = 0;
                    while let Some(sample) = sub.receive()? {
                        if maybe_history > 0 {
                            maybe_history -= 1;
                            if stamp_ns(sample.payload()) < since_ns {
                                continue;
                            }
                        }
                        n += 1;
                    }
                    Ok(n)
                }),
            )
        }
        Err(e) => Probe::failed(topic.name, &e),
    }
}

fn slice_probe<
    S: Service + 'static,
    T: Debug + ZeroCopySend + 'static,
    H: Debug + ZeroCopySend + Default + 'static,
>(
    topic: Topic<[T], H>,
    node: &Node<S>,
    ns: &Namespace,
    since_ns: u64,
    stamp_ns: fn(&H) -> u64,
) -> Probe {
    match topic.subscriber(node, ns) {
        Ok(sub) => {
            let mut maybe_history = topic.qos.history_size;
            Probe::watching(
                topic.name,
                Box::new(move || {
                    sub.drain_notifications()?;
                    let mut n = 0;
                    while let Some(sample) = sub.receive()? {
                        if maybe_history > 0 {
                            maybe_history -= 1;
                            if stamp_ns(sample.user_header()) < since_ns {
                                continue;
                            }
                        }
                        n += 1;
                    }
                    Ok(n)
                }),
            )
        }
        Err(e) => Probe::failed(topic.name, &e),
    }
}

impl RateCounter {
    /// Subscribes to every topic of namespace `ns`. A topic that cannot be opened (a service of
    /// that name with another type or QoS) is reported with its error, not counted.
    pub fn open<S: Service + 'static>(node: &Node<S>, ns: &Namespace) -> Self {
        let since = monotonic_now_ns();
        // In the order of ALL_TOPIC_NAMES (a unit test holds the two together).
        let probes = vec![
            slice_probe(FRAMES, node, ns, since, |h| h.stamp_ns),
            sized_probe(FRAME_TRUTH, node, ns, since, |p| p.source_stamp_ns),
            sized_probe(OBSERVATIONS, node, ns, since, |p| p.source_stamp_ns),
            sized_probe(COVARIANCES, node, ns, since, |p| p.source_stamp_ns),
            sized_probe(POSE, node, ns, since, |p| p.source_stamp_ns),
            sized_probe(MARKER_MAP, node, ns, since, |p| p.stamp_ns),
            sized_probe(ATTITUDE, node, ns, since, |p| p.stamp_ns),
            sized_probe(SIM_WORLD, node, ns, since, |p| p.stamp_ns),
            slice_probe(PLAN, node, ns, since, |h| h.stamp_ns),
            sized_probe(MISSION_STATUS, node, ns, since, |p| p.stamp_ns),
            sized_probe(SETPOINT, node, ns, since, |p| p.stamp_ns),
        ];
        Self { probes }
    }

    /// Receives everything buffered; a topic whose receive fails stops being counted.
    pub fn drain(&mut self) {
        for p in &mut self.probes {
            if let Some(drain) = &mut p.drain {
                match drain() {
                    Ok(n) => p.samples += n,
                    Err(e) => {
                        p.error = Some(e.to_string());
                        p.drain = None;
                    }
                }
            }
        }
    }

    /// The counts so far.
    #[must_use]
    pub fn rates(&self) -> Vec<TopicRate> {
        self.probes
            .iter()
            .map(|p| TopicRate {
                name: p.name,
                samples: p.samples,
                error: p.error.clone(),
            })
            .collect()
    }

    /// Counts for `window`, sleeping between drains in `node.wait`, which returns early on
    /// SIGINT and SIGTERM.
    ///
    /// # Errors
    /// [`StatusError::Interrupted`].
    pub fn measure<S: Service>(
        &mut self,
        node: &Node<S>,
        window: Duration,
    ) -> Result<Duration, StatusError> {
        let start = Instant::now();
        loop {
            self.drain();
            let elapsed = start.elapsed();
            if elapsed >= window {
                return Ok(elapsed);
            }
            node.wait(DRAIN_PERIOD.min(window - elapsed))
                .map_err(|_| StatusError::Interrupted)?;
        }
    }
}

fn namespace_arg(s: &str) -> Result<Namespace, String> {
    Namespace::new(s).map_err(|e| e.to_string())
}

fn seconds_arg(s: &str) -> Result<f64, String> {
    let v = crate::args::positive(s)?;
    if v > MAX_SECONDS {
        return Err(format!("must be at most {MAX_SECONDS}, got {v}"));
    }
    Ok(v)
}

/// `breadcrumb status`: the services of a running graph and the rate of every topic.
#[derive(Debug, clap::Args)]
pub(crate) struct StatusArgs {
    /// The graph's namespace.
    #[arg(long, value_name = "NS", default_value = "breadcrumb", value_parser = namespace_arg)]
    namespace: Namespace,
    /// How long to count each topic's samples, seconds.
    #[arg(long, value_name = "S", default_value_t = 1.0, value_parser = seconds_arg)]
    seconds: f64,
}

/// Runs `breadcrumb status`.
pub(crate) fn run(args: &StatusArgs) -> Result<Value, Failure> {
    // iceoryx2's warnings (no config file: defaults used) are noise here; IOX2_LOG_LEVEL wins.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let ns = &args.namespace;
    let dir = run_dir(ns).map_err(|e| Failure::bad("--namespace", e))?;
    let path = status_file_in(&dir);
    let status = match read_status_file(&path) {
        Ok(s) => s,
        Err(StatusError::Missing { path }) => {
            return Err(Failure::Run(format!(
                "no graph is running in namespace {} (no status file {path})",
                ns.as_str()
            )));
        }
        Err(e) => return Err(Failure::Run(e.to_string())),
    };
    if !process_alive(status.supervisor_pid) {
        return Err(Failure::Run(format!(
            "the graph in namespace {} is not running: its supervisor (pid {}) is gone; stale status file {}",
            ns.as_str(),
            status.supervisor_pid,
            path.display()
        )));
    }

    let node_name = format!("status-{}", std::process::id());
    let node = NodeName::new(&node_name)
        .map_err(|e| format!("{e:?}"))
        .and_then(|name| {
            NodeBuilder::new()
                .name(&name)
                .create::<ipc::Service>()
                .map_err(|e| format!("{e:?}"))
        })
        .map_err(|detail| {
            Failure::Run(
                StatusError::Node {
                    name: node_name.clone(),
                    detail,
                }
                .to_string(),
            )
        })?;
    // Every node's heartbeat (history gives each node's last one at once).
    let health = HEALTH
        .subscriber(&node, ns)
        .map_err(|e| Failure::Run(e.to_string()))?;
    let mut counter = RateCounter::open(&node, ns);
    let elapsed = counter
        .measure(&node, Duration::from_secs_f64(args.seconds))
        .map_err(|e| Failure::Run(e.to_string()))?;
    let elapsed_s = elapsed.as_secs_f64().max(f64::MIN_POSITIVE);
    let topics: Vec<Value> = counter
        .rates()
        .into_iter()
        .map(|r| {
            let rate_hz = (r.samples as f64 / elapsed_s * 1000.0).round() / 1000.0;
            let mut t = json!({"name": r.name, "rate_hz": rate_hz, "samples": r.samples});
            if let (Some(e), Some(obj)) = (r.error, t.as_object_mut()) {
                obj.insert("error".to_owned(), Value::from(e));
            }
            t
        })
        .collect();
    drop(counter);
    let mut latest: std::collections::BTreeMap<(String, u32), NodeHealth> = Default::default();
    while let Some(h) = health.receive().map_err(|e| Failure::Run(e.to_string()))? {
        let key = (h.service.as_str().to_owned(), h.pid);
        if latest
            .get(&key)
            .is_none_or(|old| h.sequence >= old.sequence)
        {
            latest.insert(key, (*h).clone());
        }
    }
    let now = monotonic_now_ns();
    let nodes: Vec<Value> = latest.values().map(|h| health_json(h, now)).collect();
    Ok(json!({
        "namespace": status.namespace,
        "services": serde_json::to_value(&status.services)
            .map_err(|e| Failure::Run(format!("status: {e}")))?,
        "topics": topics,
        "nodes": nodes,
    }))
}

/// One node's heartbeat as `status` prints it, ages from `now_ns`. Every field from shared
/// memory is checked: an unknown state code is shown as such, text as the bytes allow.
fn health_json(h: &NodeHealth, now_ns: u64) -> Value {
    let age_ms = |t: u64| {
        if t == 0 {
            Value::Null
        } else {
            Value::from(now_ns.saturating_sub(t) as f64 / 1e6)
        }
    };
    let state = NodeState::from_code(h.state).map_or_else(
        || format!("unknown code {}", h.state),
        |s| s.name().to_owned(),
    );
    let inputs: Vec<Value> = h
        .inputs
        .as_slice()
        .iter()
        .map(|i| {
            json!({
                "topic": i.topic.as_str(),
                "received": i.received,
                "dropped": i.dropped,
                "last_age_ms": age_ms(i.last_ns),
            })
        })
        .collect();
    json!({
        "service": h.service.as_str(),
        "pid": h.pid,
        "state": state,
        "reason": h.reason.as_str(),
        "heartbeat_age_ms": age_ms(h.stamp_ns),
        "heartbeats": h.sequence + 1,
        "wakeups": h.wakeups,
        "published": h.published,
        "warnings": h.warnings,
        "inputs": inputs,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn health_is_shown_with_checked_codes_and_ages() {
        let mut h = NodeHealth {
            stamp_ns: 1_000_000,
            service: breadcrumb_interfaces::wire_text("fusion"),
            pid: 7,
            state: NodeState::Holding.code(),
            reason: breadcrumb_interfaces::wire_text("no attitude"),
            sequence: 4,
            ..NodeHealth::default()
        };
        let _ = h.inputs.push(breadcrumb_interfaces::InputHealth {
            topic: breadcrumb_interfaces::wire_text("noise/covariances"),
            received: 10,
            dropped: 2,
            last_ns: 0,
        });
        let v = health_json(&h, 3_000_000);
        assert_eq!(v["state"], "holding");
        assert_eq!(v["reason"], "no attitude");
        assert_eq!(v["heartbeat_age_ms"], 2.0);
        assert_eq!(v["heartbeats"], 5);
        assert_eq!(v["inputs"][0]["dropped"], 2);
        assert!(v["inputs"][0]["last_age_ms"].is_null());
        h.state = 99;
        assert_eq!(health_json(&h, 0)["state"], "unknown code 99");
    }
    use breadcrumb_interfaces::PoseEstimate;
    use breadcrumb_interfaces::topics::ALL_TOPIC_NAMES;
    use iceoryx2::prelude::local;

    fn local_node() -> Node<local::Service> {
        NodeBuilder::new().create::<local::Service>().unwrap()
    }

    fn unique_ns(test: &str) -> Namespace {
        Namespace::new(&format!("status-test-{test}-{}", std::process::id())).unwrap()
    }

    #[test]
    fn every_topic_is_counted_in_the_order_of_the_topic_list() {
        let node = local_node();
        let counter = RateCounter::open(&node, &unique_ns("all"));
        let rates = counter.rates();
        let names: Vec<&str> = rates.iter().map(|r| r.name).collect();
        assert_eq!(names, ALL_TOPIC_NAMES);
        assert!(rates.iter().all(|r| r.error.is_none()), "{rates:?}");
    }

    #[test]
    fn samples_are_counted_and_old_history_is_not() {
        let node = local_node();
        let ns = unique_ns("pose");
        let publisher = POSE.publisher(&node, &ns).unwrap();
        // Published before the counter opened: history the counter must not count.
        publisher
            .publish(PoseEstimate {
                source_stamp_ns: monotonic_now_ns(),
                ..PoseEstimate::default()
            })
            .unwrap();
        let mut counter = RateCounter::open(&node, &ns);
        for _ in 0..3 {
            publisher
                .publish(PoseEstimate {
                    source_stamp_ns: monotonic_now_ns(),
                    ..PoseEstimate::default()
                })
                .unwrap();
        }
        counter.drain();
        let pose = counter
            .rates()
            .into_iter()
            .find(|r| r.name == POSE.name)
            .unwrap();
        assert_eq!(pose.samples, 3);
    }

    #[test]
    fn the_status_file_is_replaced_whole() {
        let dir = tempfile::tempdir().unwrap();
        let path = status_file_in(dir.path());
        assert!(matches!(
            read_status_file(&path),
            Err(StatusError::Missing { .. })
        ));
        let status = StatusFile {
            namespace: "ns".to_owned(),
            supervisor_pid: 7,
            started_unix_s: 1.5,
            services: vec![ServiceStatus {
                name: "a".to_owned(),
                pid: Some(9),
                state: crate::supervisor::ServiceState::Ready,
                restarts: 2,
                last_exit: Some("signal 9 (SIGKILL)".to_owned()),
                since_unix_s: 2.0,
            }],
        };
        write_status_file(&path, &status).unwrap();
        assert_eq!(read_status_file(&path).unwrap(), status);
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, [STATUS_FILE_NAME], "no temporary file left");
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.contains(r#""state":"ready""#), "{text}");
    }

    #[test]
    fn run_dirs_nest_by_namespace_and_refuse_dot_parts() {
        let d = run_dir(&Namespace::new("a/b").unwrap()).unwrap();
        assert!(d.ends_with("breadcrumb-run/a/b"), "{}", d.display());
        assert!(run_dir(&Namespace::new("a/../b").unwrap()).is_err());
        assert!(run_dir(&Namespace::new("a//b").unwrap()).is_err());
    }

    #[test]
    fn liveness() {
        assert!(process_alive(std::process::id()));
        assert!(!process_alive(0));
        assert!(!process_alive(u32::MAX));
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let pid = child.id();
        // Exited but not reaped yet: a zombie, not a running process.
        let deadline = std::time::Instant::now() + Duration::from_secs(5);
        while !is_zombie(pid) && std::time::Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(5));
        }
        assert!(!process_alive(pid));
        child.wait().unwrap();
        assert!(!process_alive(pid));
    }
}
