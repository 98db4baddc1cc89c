//! The supervisor of the service graph: starts a [`Graph`]'s services in dependency order, waits
//! for each to be ready, restarts a crashed one with backoff and stops them all in reverse order.
//!
//! The contract with a service process is [`breadcrumb_interfaces::process`]: the namespace in
//! [`NAMESPACE_ENV`], [`READY_LINE`] on standard output once the service can work, a clean exit
//! on SIGTERM. The supervisor forwards a service's other output to its own standard error, each
//! line prefixed with `[name] `, and keeps the last lines of its standard error for the message
//! of a failed start.
//!
//! Threads, not polling: each service has a worker thread that spawns the process and sleeps on
//! a condition variable until the process becomes ready, exits, overstays a timeout or is asked
//! to stop. A waiter thread blocks in `wait()` and two reader threads block on the process's
//! pipes; they wake the worker. Signals go through a pidfd where the kernel has them, so a pid
//! reused after the process was reaped is never signalled.
//!
//! ```
//! use breadcrumb_interfaces::Namespace;
//! use breadcrumb_runtime::graph::{BinarySearch, Graph};
//! use breadcrumb_runtime::supervisor::{self, ServiceState, SupervisorOptions};
//!
//! // A stand-in service: ready at once, then asleep until it is stopped. It cannot describe
//! // itself, so its (no) ports are declared.
//! let text = r#"
//! [[service]]
//! name = "idle"
//! binary = "/bin/sh"
//! args = ["-c", "echo BREADCRUMB_READY; exec sleep 60"]
//! ports = {}
//! "#;
//! let graph = Graph::parse(text, "graph.toml".as_ref(), &BinarySearch::default())?;
//! let dir = tempfile::tempdir()?; // private (0700), as the run and state directories must be
//! let options = SupervisorOptions {
//!     namespace: Namespace::new(&format!("doc-supervisor-{}", std::process::id()))?,
//!     run_dir: dir.path().join("run"),
//!     state_dir: dir.path().join("state"),
//!     status_file: None,
//!     cancel: None,
//!     log_filters: Default::default(),
//! };
//! let running = supervisor::start(&graph, &options)?; // checked, then every service ready
//! for s in running.services() {
//!     eprintln!("{} {:?} pid {:?}", s.name, s.state, s.pid);
//!     assert_eq!(s.state, ServiceState::Ready);
//! }
//! let final_states = running.shutdown(); // reverse order: SIGTERM, then SIGKILL
//! assert_eq!(final_states[0].state, ServiceState::Stopped);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::collections::{BTreeMap, VecDeque};
use std::io::{BufRead, BufReader, Read, Write};
use std::os::fd::OwnedFd;
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime};

use breadcrumb_interfaces::Namespace;
use breadcrumb_interfaces::process::{NAMESPACE_ENV, READY_LINE};
use breadcrumb_node::cpu::CpuLatencyRequest;
use iceoryx2::prelude::{CallbackProgression, Node, NodeState, ipc};
use rustix::process::{Pid, PidfdFlags, Signal};

use crate::flow::{self, CheckError};
use crate::graph::{Graph, LOG_ENV, Placeholders, ServiceSpec};
use crate::reaper::Reaper;
use crate::status::{self, StatusFile};
pub use crate::status::{ServiceState, ServiceStatus};

/// A service that stayed up this long is healthy again: its next crash restarts after
/// `backoff_initial_ms`, not after the grown delay.
pub const BACKOFF_RESET_S: f64 = 10.0;

/// Lines of a service's standard error kept for the message of a failed start.
const STDERR_TAIL_LINES: usize = 5;

/// Longest line read from a service at once, bytes; a longer one is forwarded in pieces.
const MAX_LINE_BYTES: u64 = 64 * 1024;

/// How often a waiting [`start`] looks at its cancel flag.
const CANCEL_POLL: Duration = Duration::from_millis(100);

/// How long, after a process exited, its readers may take to forward what is left in its pipes
/// (a grandchild holding them open must not hold up a restart).
const PIPE_DRAIN: Duration = Duration::from_millis(200);

/// How often the status file is rewritten when nothing changes.
const STATUS_PERIOD: Duration = Duration::from_secs(1);

/// Grace, beyond `stop_timeout_s`, for a SIGKILLed process to be reaped before shutdown gives
/// up on it.
const KILL_GRACE: Duration = Duration::from_secs(5);

/// How [`start`] runs a graph.
#[derive(Debug, Clone)]
pub struct SupervisorOptions {
    /// The namespace of every service (given to them in [`NAMESPACE_ENV`]).
    pub namespace: Namespace,
    /// The namespace's run directory (`{run_dir}` in the graph): made private if missing,
    /// refused if it is not ([`breadcrumb_interfaces::private`]).
    pub run_dir: PathBuf,
    /// The namespace's state directory (`{state_dir}` in the graph), held to the same rule.
    pub state_dir: PathBuf,
    /// Where the status file is kept up to date, if anywhere (`breadcrumb status` reads it).
    pub status_file: Option<PathBuf>,
    /// When set (by a signal handler), a [`start`] in progress stops what it started and
    /// returns [`SupervisorError::Cancelled`].
    pub cancel: Option<Arc<AtomicBool>>,
    /// Log filters by service, over the graph's (`breadcrumb up --log SERVICE=FILTER`).
    pub log_filters: BTreeMap<String, String>,
}

impl SupervisorOptions {
    /// The namespace's run and state directories ([`status::run_dir`], [`status::state_dir`])
    /// with the status file in the run directory, no cancel flag.
    ///
    /// # Errors
    /// [`SupervisorError::RunDir`] if the namespace makes no directory, or one is not private.
    pub fn for_namespace(namespace: Namespace) -> Result<Self, SupervisorError> {
        let run_dir = status::run_dir(&namespace).map_err(SupervisorError::from_status)?;
        let state_dir = status::state_dir(&namespace).map_err(SupervisorError::from_status)?;
        Ok(Self::in_dirs(namespace, run_dir, state_dir))
    }

    /// As [`SupervisorOptions::for_namespace`], with the state directory inside the run
    /// directory: for an experiment in a namespace of its own (`breadcrumb demo`, `localize`,
    /// `bench`), whose state need not survive a reboot and should not pile up in the state base.
    ///
    /// # Errors
    /// As [`SupervisorOptions::for_namespace`].
    pub fn ephemeral(namespace: Namespace) -> Result<Self, SupervisorError> {
        let run_dir = status::run_dir(&namespace).map_err(SupervisorError::from_status)?;
        let state_dir = run_dir.join("state");
        Ok(Self::in_dirs(namespace, run_dir, state_dir))
    }

    /// The status file in `run_dir`, no cancel flag, no log filters.
    fn in_dirs(namespace: Namespace, run_dir: PathBuf, state_dir: PathBuf) -> Self {
        Self {
            status_file: Some(status::status_file_in(&run_dir)),
            run_dir,
            state_dir,
            namespace,
            cancel: None,
            log_filters: BTreeMap::new(),
        }
    }
}

impl SupervisorError {
    fn from_status(e: status::StatusError) -> Self {
        match e {
            status::StatusError::Private(p) => Self::NotPrivate(p.to_string()),
            other => Self::RunDir(other.to_string()),
        }
    }
}

/// A graph that could not be started; nothing it started is left running.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SupervisorError {
    /// The graph's flow is wrong, or a service could not describe its ports: nothing started.
    #[error("{0}")]
    Check(CheckError),
    /// The namespace makes no run directory.
    #[error("run directory: {0}")]
    RunDir(String),
    /// A run or state directory is not private to this user (or cannot be made): one line
    /// naming it.
    #[error("{0}")]
    NotPrivate(String),
    /// Another live supervisor runs a graph in this namespace.
    #[error(
        "namespace {namespace} already has a running graph (supervisor pid {pid}, status file {status_file})"
    )]
    AlreadyRunning {
        /// The namespace.
        namespace: String,
        /// The other supervisor's pid.
        pid: u32,
        /// Its status file.
        status_file: String,
    },
    /// A service exited, or overstayed its ready timeout, before it was first ready.
    #[error(
        "service {service} did not become ready: {reason}{}",
        if stderr_tail.is_empty() { String::new() } else { format!("; last stderr: {}", stderr_tail.join(" | ")) }
    )]
    NotReady {
        /// The service.
        service: String,
        /// How it ended (`exit status 1`, `not ready within 30 s`, `cannot start: ...`).
        reason: String,
        /// Its last lines of standard error.
        stderr_tail: Vec<String>,
    },
    /// The cancel flag was raised before every service was ready.
    #[error("stopped by a signal before every service was ready")]
    Cancelled,
    /// A supervisor thread could not be started.
    #[error("cannot start a supervisor thread: {0}")]
    Thread(String),
    /// iceoryx2's node list cannot be read (stale resources are then left in place).
    #[error("cannot list the iceoryx2 nodes: {0}")]
    NodeList(String),
}

/// How many dead iceoryx2 nodes had their stale resources removed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StaleCleanup {
    /// Dead nodes whose resources were removed.
    pub removed: usize,
    /// Dead nodes whose resources could not be removed (another user's, or busy).
    pub failed: usize,
}

/// Removes the stale iceoryx2 resources (shared memory, ports) of every dead node on the
/// machine, e.g. those of a SIGKILLed service, so that its replacement can take its place
/// (a topic with one publisher would otherwise still count the dead one).
///
/// # Errors
/// [`SupervisorError::NodeList`].
pub fn remove_stale_nodes() -> Result<StaleCleanup, SupervisorError> {
    let mut cleanup = StaleCleanup::default();
    let config = breadcrumb_interfaces::private::ipc_config().map_err(SupervisorError::NodeList)?;
    Node::<ipc::Service>::list(config, |node| {
        if let NodeState::Dead(view) = node {
            match view.try_remove_stale_resources() {
                Ok(()) => cleanup.removed += 1,
                Err(_) => cleanup.failed += 1,
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| SupervisorError::NodeList(format!("{e:?}")))?;
    Ok(cleanup)
}

/// `dir` made (mode 0700, with its missing parents) and checked private: a directory of this
/// user's that group and others cannot enter.
fn make_private(dir: &Path) -> Result<(), breadcrumb_interfaces::private::PrivateDirError> {
    use std::os::unix::fs::DirBuilderExt;
    // An error here (say, a parent that is a file) is named by the check below.
    let _ = std::fs::DirBuilder::new()
        .recursive(true)
        .mode(0o700)
        .create(dir);
    breadcrumb_interfaces::private::check_private_dir(dir)
}

/// One line on the supervisor's standard error; a closed stderr is not worth a panic.
fn log(line: &str) {
    let mut err = std::io::stderr().lock();
    let _ = writeln!(err, "{line}");
}

/// Seconds since the Unix epoch, millisecond resolution.
pub(crate) fn unix_s(t: SystemTime) -> f64 {
    let s = t
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64());
    (s * 1000.0).round() / 1000.0
}

/// The name of a common signal.
fn signal_name(sig: i32) -> Option<&'static str> {
    Some(match sig {
        1 => "SIGHUP",
        2 => "SIGINT",
        3 => "SIGQUIT",
        4 => "SIGILL",
        6 => "SIGABRT",
        7 => "SIGBUS",
        8 => "SIGFPE",
        9 => "SIGKILL",
        11 => "SIGSEGV",
        13 => "SIGPIPE",
        15 => "SIGTERM",
        _ => return None,
    })
}

/// `exit status N` or `signal N (SIGNAME)`.
fn describe(status: ExitStatus) -> String {
    if let Some(code) = status.code() {
        format!("exit status {code}")
    } else if let Some(sig) = status.signal() {
        match signal_name(sig) {
            Some(name) => format!("signal {sig} ({name})"),
            None => format!("signal {sig}"),
        }
    } else {
        status.to_string()
    }
}

/// Delay before restart number `crashes_in_a_row` (1-based): the initial delay doubled per
/// crash, capped.
fn backoff_ms(initial_ms: u64, max_ms: u64, crashes_in_a_row: u32) -> u64 {
    let doublings = crashes_in_a_row.saturating_sub(1).min(63);
    initial_ms
        .saturating_mul(1u64 << doublings.min(32))
        .min(max_ms)
}

/// The process behind a service, for signalling.
#[derive(Debug)]
struct ChildHandle {
    pid: u32,
    /// A pidfd, where the kernel has them (Linux 5.3): signals then never reach a reused pid.
    pidfd: Option<OwnedFd>,
}

impl ChildHandle {
    /// Signals the process and its process group (helpers it started). Called only while the
    /// process is not reaped, so its pid, which is also the group's id, is not reused.
    fn signal(&self, sig: Signal) {
        // Failures mean the process is already gone, which is what a signal asks for anyway.
        if let Some(fd) = &self.pidfd {
            let _ = rustix::process::pidfd_send_signal(fd, sig);
        }
        if let Some(pid) = pid_of(self.pid) {
            if self.pidfd.is_none() {
                let _ = rustix::process::kill_process(pid, sig);
            }
            let _ = rustix::process::kill_process_group(pid, sig);
        }
    }
}

fn pid_of(pid: u32) -> Option<Pid> {
    i32::try_from(pid).ok().and_then(Pid::from_raw)
}

/// Kills what is left of the process group of a service's process that exited: helpers it
/// started that outlived it. While any member is alive the group's id cannot be reused, so
/// this reaches no other process. Returns whether there was anything to kill.
fn kill_leftovers(pid: u32) -> bool {
    pid_of(pid).is_some_and(|pid| rustix::process::kill_process_group(pid, Signal::KILL).is_ok())
}

/// The supervisor's view of one service.
#[derive(Debug)]
struct Slot {
    name: String,
    state: ServiceState,
    pid: Option<u32>,
    restarts: u32,
    last_exit: Option<String>,
    since: SystemTime,
    /// Bumped for every process, so threads of an earlier one do not touch a later one.
    generation: u64,
    child: Option<ChildHandle>,
    /// How the current process ended, once it did (set by its waiter thread).
    exit: Option<ExitStatus>,
    /// The current process printed its ready line.
    ready_seen: bool,
    /// Pipes of the current process its readers have not seen closed yet.
    open_pipes: u32,
    /// The supervisor asked the service to stop.
    stop: bool,
    stderr_tail: VecDeque<String>,
    /// A worker thread runs it (or ran it).
    launched: bool,
    /// Its worker thread has finished: no process and no restart to come.
    done: bool,
}

impl Slot {
    fn status(&self) -> ServiceStatus {
        ServiceStatus {
            name: self.name.clone(),
            pid: self.pid,
            state: self.state,
            restarts: self.restarts,
            last_exit: self.last_exit.clone(),
            since_unix_s: unix_s(self.since),
        }
    }

    fn enter(&mut self, state: ServiceState) {
        self.state = state;
        self.since = SystemTime::now();
    }
}

#[derive(Debug)]
struct Inner {
    slots: Vec<Slot>,
    /// Bumped on every change the status file shows.
    version: u64,
    /// The last version the status writer wrote (or failed to write).
    written: Option<u64>,
    /// The status writer should finish.
    closing: bool,
}

#[derive(Debug)]
struct Shared {
    inner: Mutex<Inner>,
    changed: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Inner> {
        // A panicking thread leaves consistent data behind: every update is a few assignments.
        self.inner.lock().unwrap_or_else(PoisonError::into_inner)
    }

    fn wait<'a>(&self, guard: MutexGuard<'a, Inner>) -> MutexGuard<'a, Inner> {
        self.changed
            .wait(guard)
            .unwrap_or_else(PoisonError::into_inner)
    }

    fn wait_for<'a>(
        &self,
        guard: MutexGuard<'a, Inner>,
        timeout: Duration,
    ) -> MutexGuard<'a, Inner> {
        self.changed
            .wait_timeout(guard, timeout)
            .unwrap_or_else(PoisonError::into_inner)
            .0
    }

    /// Records a change: the status file is rewritten and every waiter looks again.
    fn changed(&self, inner: &mut Inner) {
        inner.version += 1;
        self.changed.notify_all();
    }
}

/// What a worker needs to run one service.
#[derive(Debug, Clone)]
struct Job {
    spec: ServiceSpec,
    args: Vec<String>,
    env: Vec<(String, String)>,
    namespace: String,
    supervisor_pid: Pid,
    /// `<run dir>/logs/<service>.log`: every line of its standard error, across restarts.
    log_file: Option<Arc<Mutex<std::fs::File>>>,
    /// Told each process group as it starts and once it is gone.
    reaper: Option<Arc<Reaper>>,
}

/// A graph whose services were all ready once; a monitor restarts the ones that exit. Stops
/// everything on [`RunningGraph::shutdown`] or when dropped.
#[derive(Debug)]
pub struct RunningGraph {
    shared: Arc<Shared>,
    /// Each service's worker thread, in start order (the graph's order).
    workers: Vec<Option<JoinHandle<()>>>,
    writer: Option<JoinHandle<()>>,
    namespace: Namespace,
    run_dir: PathBuf,
    status_file: Option<PathBuf>,
    stop_timeouts: Vec<Duration>,
    stopped: bool,
    /// The graph's CPU latency request, held until the graph is stopped.
    cpu_latency: Option<CpuLatencyRequest>,
    /// Kills the services' process groups if the supervisor dies without stopping them.
    reaper: Option<Arc<Reaper>>,
}

/// Starts `graph`: checks its flow ([`flow::check`]: every service's ports, described or
/// declared; nothing starts if a problem is found), removes the stale resources of dead iceoryx2
/// nodes, then launches each service once the services it starts `after` (written or derived)
/// are ready, and returns when all are ready.
///
/// # Errors
/// [`SupervisorError`]; everything started is stopped again first.
pub fn start(graph: &Graph, options: &SupervisorOptions) -> Result<RunningGraph, SupervisorError> {
    if let Some(file) = &options.status_file
        && let Ok(existing) = status::read_status_file(file)
        && existing.supervisor_pid != std::process::id()
        && status::process_alive(existing.supervisor_pid)
    {
        return Err(SupervisorError::AlreadyRunning {
            namespace: options.namespace.as_str().to_owned(),
            pid: existing.supervisor_pid,
            status_file: file.display().to_string(),
        });
    }
    let checked = flow::check(graph).map_err(SupervisorError::Check)?;
    let graph = &checked.graph;
    for dir in [&options.run_dir, &options.state_dir] {
        make_private(dir).map_err(|e| SupervisorError::NotPrivate(e.to_string()))?;
    }
    match remove_stale_nodes() {
        Ok(c) if c.failed == 0 => log(&format!(
            "[supervisor] removed the stale iceoryx2 resources of {} dead node(s)",
            c.removed
        )),
        Ok(c) => log(&format!(
            "[supervisor] removed the stale iceoryx2 resources of {} dead node(s); {} could not be removed",
            c.removed, c.failed
        )),
        Err(e) => log(&format!("[supervisor] warning: {e}")),
    }
    // Asked for by the graph, but not a reason to refuse to run: the services work without
    // it, only their wake-ups across CPUs are slower.
    let cpu_latency = graph
        .cpu_latency_us
        .and_then(|us| match CpuLatencyRequest::hold(us) {
            Ok(r) => {
                log(&format!(
                    "[supervisor] holding a CPU latency request of {us} µs while the graph runs"
                ));
                Some(r)
            }
            Err(e) => {
                log(&format!(
                    "[supervisor] warning: cpu_latency_us = {us} not in force: {e}"
                ));
                None
            }
        });

    let now = SystemTime::now();
    let slots = graph
        .services
        .iter()
        .map(|s| Slot {
            name: s.name.clone(),
            state: ServiceState::Starting,
            pid: None,
            restarts: 0,
            last_exit: None,
            since: now,
            generation: 0,
            child: None,
            exit: None,
            ready_seen: false,
            open_pipes: 0,
            stop: false,
            stderr_tail: VecDeque::new(),
            launched: false,
            done: false,
        })
        .collect();
    let shared = Arc::new(Shared {
        inner: Mutex::new(Inner {
            slots,
            version: 0,
            written: None,
            closing: false,
        }),
        changed: Condvar::new(),
    });
    let mut running = RunningGraph {
        shared: Arc::clone(&shared),
        workers: graph.services.iter().map(|_| None).collect(),
        writer: None,
        namespace: options.namespace.clone(),
        run_dir: options.run_dir.clone(),
        status_file: options.status_file.clone(),
        stop_timeouts: graph
            .services
            .iter()
            .map(|s| Duration::from_secs_f64(s.stop_timeout_s))
            .collect(),
        stopped: false,
        cpu_latency,
        reaper: match Reaper::start() {
            Ok(r) => Some(Arc::new(r)),
            Err(e) => {
                log(&format!(
                    "[supervisor] cannot start the reaper (/bin/sh: {e}): helpers of the services would outlive a killed supervisor"
                ));
                None
            }
        },
    };
    if let Some(file) = &options.status_file {
        let writer = StatusWriter {
            shared: Arc::clone(&shared),
            file: file.clone(),
            namespace: options.namespace.as_str().to_owned(),
            started_unix_s: unix_s(now),
        };
        let handle = std::thread::Builder::new()
            .name("status-writer".to_owned())
            .spawn(move || writer.run())
            .map_err(|e| SupervisorError::Thread(e.to_string()))?;
        running.writer = Some(handle);
    }

    let deps: Vec<Vec<usize>> = graph
        .services
        .iter()
        .map(|s| {
            s.after
                .iter()
                .filter_map(|a| graph.services.iter().position(|o| &o.name == a))
                .collect()
        })
        .collect();
    let supervisor_pid = rustix::process::getpid();
    let outcome =
        loop {
            let mut g = shared.lock();
            let mut failure = None;
            for (i, after) in deps.iter().enumerate() {
                if !g.slots[i].launched
                    && after
                        .iter()
                        .all(|&d| g.slots[d].state == ServiceState::Ready)
                {
                    let spec = &graph.services[i];
                    let dirs = Placeholders {
                        graph_dir: &graph.dir,
                        run_dir: &options.run_dir,
                        state_dir: &options.state_dir,
                    };
                    let mut env = spec.expanded_env(&dirs);
                    if let Some(filter) = options.log_filters.get(&spec.name) {
                        env.retain(|(k, _)| k != LOG_ENV);
                        env.push((LOG_ENV.to_owned(), filter.clone()));
                    }
                    let job = Job {
                        spec: spec.clone(),
                        args: spec.expanded_args(&dirs),
                        env,
                        namespace: options.namespace.as_str().to_owned(),
                        supervisor_pid,
                        log_file: open_log(&options.run_dir, &spec.name),
                        reaper: running.reaper.clone(),
                    };
                    let worker_shared = Arc::clone(&shared);
                    match std::thread::Builder::new()
                        .name(format!("svc-{}", spec.name))
                        .spawn(move || Worker::new(worker_shared, i, job).run())
                    {
                        Ok(handle) => {
                            g.slots[i].launched = true;
                            running.workers[i] = Some(handle);
                        }
                        Err(e) => {
                            failure = Some(SupervisorError::Thread(e.to_string()));
                            break;
                        }
                    }
                }
            }
            if let Some(e) = failure {
                break Err(e);
            }
            if g.slots.iter().all(|s| s.state == ServiceState::Ready) {
                break Ok(());
            }
            if let Some(s) = g.slots.iter().find(|s| {
                s.launched && matches!(s.state, ServiceState::Failed | ServiceState::Stopped)
            }) {
                break Err(SupervisorError::NotReady {
                    service: s.name.clone(),
                    reason: s.last_exit.clone().unwrap_or_else(|| "exited".to_owned()),
                    stderr_tail: s.stderr_tail.iter().cloned().collect(),
                });
            }
            if options
                .cancel
                .as_ref()
                .is_some_and(|c| c.load(Ordering::SeqCst))
            {
                break Err(SupervisorError::Cancelled);
            }
            let g = shared.wait_for(g, CANCEL_POLL);
            drop(g);
        };
    match outcome {
        Ok(()) => {
            // Return once the status file shows every service ready, so a reader of the file
            // who learns of the start (the ready line of `breadcrumb up`) finds them there.
            if running.writer.is_some() {
                let deadline = Instant::now() + 2 * STATUS_PERIOD;
                let mut g = shared.lock();
                let ready_version = g.version;
                while g.written.is_none_or(|w| w < ready_version) && Instant::now() < deadline {
                    g = shared.wait_for(g, deadline.saturating_duration_since(Instant::now()));
                }
            }
            Ok(running)
        }
        Err(e) => {
            running.stop_all();
            Err(e)
        }
    }
}

impl RunningGraph {
    /// The namespace the services run in.
    #[must_use]
    pub fn namespace(&self) -> &Namespace {
        &self.namespace
    }

    /// The CPU latency request the graph asked for, microseconds, if it is in force.
    #[must_use]
    pub fn cpu_latency_us(&self) -> Option<u32> {
        self.cpu_latency.as_ref().map(CpuLatencyRequest::us)
    }

    /// The run directory (`{run_dir}`).
    #[must_use]
    pub fn run_dir(&self) -> &Path {
        &self.run_dir
    }

    /// The status file, if one is kept.
    #[must_use]
    pub fn status_file(&self) -> Option<&Path> {
        self.status_file.as_deref()
    }

    /// Every service's state, in start order.
    #[must_use]
    pub fn services(&self) -> Vec<ServiceStatus> {
        self.shared.lock().slots.iter().map(Slot::status).collect()
    }

    /// Stops every service in reverse start order (SIGTERM, then SIGKILL after its
    /// `stop_timeout_s`), removes the status file and returns the final states.
    #[must_use = "the final states tell which services had to be killed"]
    pub fn shutdown(mut self) -> Vec<ServiceStatus> {
        self.stop_all();
        self.services()
    }

    fn stop_all(&mut self) {
        if self.stopped {
            return;
        }
        self.stopped = true;
        let mut all_stopped = true;
        for i in (0..self.workers.len()).rev() {
            let mut g = self.shared.lock();
            g.slots[i].stop = true;
            if !g.slots[i].launched {
                g.slots[i].enter(ServiceState::Stopped);
                self.shared.changed(&mut g);
                continue;
            }
            self.shared.changed(&mut g);
            let deadline = Instant::now() + self.stop_timeouts[i] + KILL_GRACE;
            while !g.slots[i].done {
                let now = Instant::now();
                if now >= deadline {
                    log(&format!(
                        "[supervisor] {} did not stop; giving up on it (the reaper kills its process group)",
                        g.slots[i].name
                    ));
                    all_stopped = false;
                    break;
                }
                g = self.shared.wait_for(g, deadline - now);
            }
            let finished = g.slots[i].done;
            drop(g);
            if finished && let Some(handle) = self.workers[i].take() {
                let _ = handle.join();
            }
        }
        {
            let mut g = self.shared.lock();
            g.closing = true;
            self.shared.changed(&mut g);
        }
        if let Some(handle) = self.writer.take() {
            let _ = handle.join();
        }
        if let Some(file) = &self.status_file {
            let _ = std::fs::remove_file(file);
        }
        // The services are gone: their wake-ups no longer need it, nor they the reaper.
        self.cpu_latency = None;
        if let Some(reaper) = self.reaper.take() {
            reaper.release(all_stopped);
        }
    }
}

impl Drop for RunningGraph {
    fn drop(&mut self) {
        self.stop_all();
    }
}

/// Rewrites the status file on every change and once a second.
struct StatusWriter {
    shared: Arc<Shared>,
    file: PathBuf,
    namespace: String,
    started_unix_s: f64,
}

impl StatusWriter {
    fn run(self) {
        let mut written = None;
        let mut warned = false;
        loop {
            let mut g = self.shared.lock();
            let deadline = Instant::now() + STATUS_PERIOD;
            while Some(g.version) == written && !g.closing {
                let now = Instant::now();
                if now >= deadline {
                    break;
                }
                g = self.shared.wait_for(g, deadline - now);
            }
            if g.closing {
                return;
            }
            written = Some(g.version);
            let snapshot = StatusFile {
                namespace: self.namespace.clone(),
                supervisor_pid: std::process::id(),
                started_unix_s: self.started_unix_s,
                services: g.slots.iter().map(Slot::status).collect(),
            };
            drop(g);
            if let Err(e) = status::write_status_file(&self.file, &snapshot) {
                if !warned {
                    log(&format!("[supervisor] warning: {e}"));
                }
                warned = true;
            }
            let mut g = self.shared.lock();
            g.written = written;
            // Not a change of the status (no version bump): wakes a start waiting for the file.
            self.shared.changed.notify_all();
        }
    }
}

/// Marks a service's worker finished however it returns.
struct DoneGuard<'a> {
    shared: &'a Shared,
    index: usize,
}

impl Drop for DoneGuard<'_> {
    fn drop(&mut self) {
        let mut g = self.shared.lock();
        g.slots[self.index].done = true;
        self.shared.changed(&mut g);
    }
}

/// How one process of a service ended.
enum Ended {
    /// It exited (`timed_out`: it was killed for not getting ready in time).
    Exited { status: ExitStatus, timed_out: bool },
    /// It could not be started.
    NotStarted(String),
}

/// Runs one service: spawn, wait, restart per policy, until stopped or given up.
struct Worker {
    shared: Arc<Shared>,
    index: usize,
    job: Job,
}

impl Worker {
    fn new(shared: Arc<Shared>, index: usize, job: Job) -> Self {
        Self { shared, index, job }
    }

    fn run(self) {
        let _done = DoneGuard {
            shared: &self.shared,
            index: self.index,
        };
        let name = self.job.spec.name.clone();
        let mut ever_ready = false;
        let mut crashes_in_a_row: u32 = 0;
        loop {
            let spawned_at = Instant::now();
            let ended = self.run_once();
            let mut g = self.shared.lock();
            let slot = &mut g.slots[self.index];
            ever_ready |= slot.ready_seen;
            let pid = slot.pid.take();
            slot.child = None;
            if matches!(ended, Ended::Exited { .. })
                && let Some(pid) = pid
                && kill_leftovers(pid)
            {
                log(&format!(
                    "[supervisor] killed the processes {name} (pid {pid}) left behind"
                ));
            }
            if let (Some(reaper), Some(pid)) = (&self.job.reaper, pid) {
                reaper.forget(pid);
            }
            let (description, clean) = match &ended {
                Ended::Exited {
                    timed_out: true, ..
                } => (
                    format!(
                        "not ready within {} s (killed)",
                        self.job.spec.ready_timeout_s
                    ),
                    false,
                ),
                Ended::Exited { status, .. } => (describe(*status), status.success()),
                Ended::NotStarted(why) => (format!("cannot start: {why}"), false),
            };
            slot.last_exit = Some(description.clone());
            let who = match pid {
                Some(pid) => format!("{name} (pid {pid})"),
                None => name.clone(),
            };
            if slot.stop {
                slot.enter(ServiceState::Stopped);
                self.shared.changed(&mut g);
                log(&format!("[supervisor] stopped {who}: {description}"));
                return;
            }
            if !ever_ready {
                slot.enter(ServiceState::Failed);
                self.shared.changed(&mut g);
                log(&format!(
                    "[supervisor] {who} failed before it was ready: {description}"
                ));
                return;
            }
            if !self.job.spec.restart.restarts_after(clean) {
                slot.enter(if clean {
                    ServiceState::Stopped
                } else {
                    ServiceState::Failed
                });
                self.shared.changed(&mut g);
                log(&format!(
                    "[supervisor] {who} exited: {description}; not restarted (restart policy)"
                ));
                return;
            }
            if spawned_at.elapsed().as_secs_f64() >= BACKOFF_RESET_S {
                crashes_in_a_row = 0;
            }
            crashes_in_a_row = crashes_in_a_row.saturating_add(1);
            let delay_ms = backoff_ms(
                self.job.spec.backoff_initial_ms,
                self.job.spec.backoff_max_ms,
                crashes_in_a_row,
            );
            slot.enter(ServiceState::Restarting);
            self.shared.changed(&mut g);
            log(&format!(
                "[supervisor] {who} exited: {description}; restarting in {delay_ms} ms"
            ));
            let until = Instant::now() + Duration::from_millis(delay_ms);
            loop {
                if g.slots[self.index].stop {
                    g.slots[self.index].enter(ServiceState::Stopped);
                    self.shared.changed(&mut g);
                    return;
                }
                let now = Instant::now();
                if now >= until {
                    break;
                }
                g = self.shared.wait_for(g, until - now);
            }
            drop(g);
            // The process just reaped left its iceoryx2 node behind; its replacement may need
            // the ports (a one-publisher topic) that node still holds.
            match remove_stale_nodes() {
                Ok(c) if c.removed > 0 => log(&format!(
                    "[supervisor] removed the stale iceoryx2 resources of {} dead node(s)",
                    c.removed
                )),
                Ok(_) => {}
                Err(e) => log(&format!("[supervisor] warning: {e}")),
            }
            let mut g = self.shared.lock();
            if g.slots[self.index].stop {
                g.slots[self.index].enter(ServiceState::Stopped);
                self.shared.changed(&mut g);
                return;
            }
            g.slots[self.index].restarts += 1;
        }
    }

    fn command(&self) -> Command {
        let mut cmd = Command::new(&self.job.spec.binary);
        cmd.args(&self.job.args)
            .envs(self.job.env.iter().map(|(k, v)| (k, v)))
            .env(NAMESPACE_ENV, &self.job.namespace)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            // Its own process group: a Ctrl-C in the terminal reaches the supervisor only, which
            // then stops the services in order.
            .process_group(0);
        let parent = self.job.supervisor_pid;
        // SAFETY: the closure runs between fork and exec and only makes two system calls
        // (prctl, getppid), both async-signal-safe; it allocates nothing.
        unsafe {
            cmd.pre_exec(move || {
                // A supervisor that dies (even by SIGKILL) takes its services with it. The
                // signal follows the forking thread, the service's worker, which lives as long
                // as the process.
                rustix::process::set_parent_process_death_signal(Some(Signal::TERM))?;
                if rustix::process::getppid() != Some(parent) {
                    return Err(std::io::Error::other("the supervisor is gone"));
                }
                Ok(())
            });
        }
        cmd
    }

    /// Starts one process of the service and waits until it ended.
    fn run_once(&self) -> Ended {
        let name = &self.job.spec.name;
        let mut child = match self.command().spawn() {
            Ok(child) => child,
            Err(e) => return Ended::NotStarted(e.to_string()),
        };
        let pid = child.id();
        if let Some(reaper) = &self.job.reaper {
            reaper.watch(pid); // its process group's id
        }
        let pidfd = rustix::process::pidfd_open(Pid::from_child(&child), PidfdFlags::empty()).ok();
        let generation = {
            let mut g = self.shared.lock();
            let slot = &mut g.slots[self.index];
            slot.generation += 1;
            slot.exit = None;
            slot.ready_seen = false;
            slot.open_pipes = 2;
            slot.stderr_tail.clear();
            slot.pid = Some(pid);
            slot.child = Some(ChildHandle { pid, pidfd });
            slot.enter(ServiceState::Starting);
            let generation = slot.generation;
            self.shared.changed(&mut g);
            generation
        };
        log(&format!(
            "[supervisor] started {name} (pid {pid}): {}",
            self.job.spec.binary_as_written
        ));
        match child.stdout.take() {
            Some(out) => self.spawn_reader(out, generation, Stream::Stdout),
            None => pipe_closed(&self.shared, self.index, generation),
        }
        match child.stderr.take() {
            Some(err) => self.spawn_reader(err, generation, Stream::Stderr),
            None => pipe_closed(&self.shared, self.index, generation),
        }
        self.spawn_waiter(child, generation);
        self.wait_until_ended()
    }

    /// Sleeps until the current process has exited, killing it if it overstays its ready
    /// timeout or a stop request.
    fn wait_until_ended(&self) -> Ended {
        let spec = &self.job.spec;
        let ready_deadline = Instant::now() + Duration::from_secs_f64(spec.ready_timeout_s);
        let stop_timeout = Duration::from_secs_f64(spec.stop_timeout_s);
        let mut term_sent_at: Option<Instant> = None;
        let mut killed = false;
        let mut timed_out = false;
        let mut exited_at: Option<Instant> = None;
        let mut g = self.shared.lock();
        loop {
            let slot = &g.slots[self.index];
            let now = Instant::now();
            if let Some(status) = slot.exit {
                // Its last words (the reason of a failed start) may still be in the pipes.
                let drained_by = *exited_at.get_or_insert(now) + PIPE_DRAIN;
                if slot.open_pipes == 0 || now >= drained_by {
                    return Ended::Exited { status, timed_out };
                }
                g = self.shared.wait_for(g, drained_by - now);
                continue;
            }
            let mut wake: Option<Instant> = None;
            if slot.stop {
                match term_sent_at {
                    None => {
                        if let Some(c) = &slot.child {
                            c.signal(Signal::TERM);
                        }
                        term_sent_at = Some(now);
                        wake = Some(now + stop_timeout);
                    }
                    Some(t) if !killed && now >= t + stop_timeout => {
                        if let Some(c) = &slot.child {
                            c.signal(Signal::KILL);
                        }
                        killed = true;
                        log(&format!(
                            "[supervisor] {} did not stop within {} s of SIGTERM: killed",
                            spec.name, spec.stop_timeout_s
                        ));
                    }
                    Some(t) if !killed => wake = Some(t + stop_timeout),
                    Some(_) => {}
                }
            } else if !slot.ready_seen && !timed_out {
                if now >= ready_deadline {
                    if let Some(c) = &slot.child {
                        c.signal(Signal::KILL);
                    }
                    timed_out = true;
                    log(&format!(
                        "[supervisor] {} not ready within {} s: killed",
                        spec.name, spec.ready_timeout_s
                    ));
                } else {
                    wake = Some(ready_deadline);
                }
            }
            g = match wake {
                Some(at) => self.shared.wait_for(g, at.saturating_duration_since(now)),
                None => self.shared.wait(g),
            };
        }
    }

    fn spawn_waiter(&self, mut child: Child, generation: u64) {
        let shared = Arc::clone(&self.shared);
        let index = self.index;
        let record = move |shared: &Shared, status: ExitStatus| {
            let mut g = shared.lock();
            if slot_generation(&g, index) == generation {
                g.slots[index].exit = Some(status);
                shared.changed(&mut g);
            }
        };
        let (tx, rx) = std::sync::mpsc::channel::<Child>();
        let spawned = std::thread::Builder::new()
            .name(format!("wait-{}", self.job.spec.name))
            .spawn(move || {
                let Ok(mut child) = rx.recv() else {
                    return;
                };
                // The only error of `wait` is having no child to wait for, which a reaped
                // process is not; record it as killed to be safe.
                let status = child
                    .wait()
                    .unwrap_or_else(|_| ExitStatus::from_raw(Signal::KILL.as_raw()));
                record(&shared, status);
            });
        match spawned {
            Ok(_) => {
                if let Err(std::sync::mpsc::SendError(mut child)) = tx.send(child) {
                    let _ = child.kill();
                    let _ = child.wait();
                }
            }
            Err(e) => {
                log(&format!(
                    "[supervisor] cannot watch {}: {e}; killing it",
                    self.job.spec.name
                ));
                let _ = child.kill();
                let status = child
                    .wait()
                    .unwrap_or_else(|_| ExitStatus::from_raw(Signal::KILL.as_raw()));
                let mut g = self.shared.lock();
                if slot_generation(&g, index) == generation {
                    g.slots[index].exit = Some(status);
                    self.shared.changed(&mut g);
                }
            }
        }
    }

    fn spawn_reader(&self, pipe: impl Read + Send + 'static, generation: u64, stream: Stream) {
        let shared = Arc::clone(&self.shared);
        let index = self.index;
        let name = self.job.spec.name.clone();
        let file = match stream {
            Stream::Stderr => self.job.log_file.clone(),
            Stream::Stdout => None,
        };
        let spawned = std::thread::Builder::new()
            .name(format!("{}-{}", stream.label(), self.job.spec.name))
            .spawn(move || {
                read_lines(
                    &shared,
                    index,
                    generation,
                    &name,
                    pipe,
                    stream,
                    file.as_deref(),
                )
            });
        if let Err(e) = spawned {
            // The pipe is dropped with the closure: the service sees a closed output.
            pipe_closed(&self.shared, self.index, generation);
            log(&format!(
                "[supervisor] cannot read the {} of {}: {e}",
                stream.label(),
                self.job.spec.name
            ));
        }
    }
}

fn slot_generation(g: &Inner, index: usize) -> u64 {
    g.slots[index].generation
}

/// `<run dir>/logs/<service>.log`, opened for appending (created private to the user); `None`,
/// with a warning, if it cannot be.
fn open_log(run_dir: &Path, service: &str) -> Option<Arc<Mutex<std::fs::File>>> {
    use std::os::unix::fs::{DirBuilderExt, OpenOptionsExt};
    let dir = run_dir.join(LOG_DIR);
    let opened = std::fs::DirBuilder::new()
        .recursive(true)
        .mode(0o700)
        .create(&dir)
        .and_then(|()| {
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .mode(0o600)
                .custom_flags(rustix::fs::OFlags::NOFOLLOW.bits() as i32)
                .open(dir.join(format!("{service}.log")))
        });
    match opened {
        Ok(f) => Some(Arc::new(Mutex::new(f))),
        Err(e) => {
            log(&format!(
                "[supervisor] warning: no log file for {service} in {}: {e}",
                dir.display()
            ));
            None
        }
    }
}

/// The folder of the run directory that holds each service's log.
pub const LOG_DIR: &str = "logs";

/// A reader of process `generation` is done with its pipe.
fn pipe_closed(shared: &Shared, index: usize, generation: u64) {
    let mut g = shared.lock();
    let slot = &mut g.slots[index];
    if slot.generation == generation {
        slot.open_pipes = slot.open_pipes.saturating_sub(1);
        shared.changed(&mut g);
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stream {
    Stdout,
    Stderr,
}

impl Stream {
    fn label(self) -> &'static str {
        match self {
            Stream::Stdout => "stdout",
            Stream::Stderr => "stderr",
        }
    }
}

/// Forwards a service's output line by line to the supervisor's stderr; on stdout, the ready
/// line marks the service ready instead, on stderr the last lines are kept.
fn read_lines(
    shared: &Shared,
    index: usize,
    generation: u64,
    name: &str,
    pipe: impl Read,
    stream: Stream,
    file: Option<&Mutex<std::fs::File>>,
) {
    let mut reader = BufReader::new(pipe);
    let mut buf = Vec::new();
    loop {
        buf.clear();
        match reader
            .by_ref()
            .take(MAX_LINE_BYTES)
            .read_until(b'\n', &mut buf)
        {
            Ok(0) | Err(_) => {
                pipe_closed(shared, index, generation);
                return;
            }
            Ok(_) => {}
        }
        let text = String::from_utf8_lossy(&buf);
        let line = text.trim_end_matches(['\n', '\r']);
        if stream == Stream::Stdout && line.trim() == READY_LINE {
            let mut g = shared.lock();
            let slot = &mut g.slots[index];
            if slot.generation == generation && slot.exit.is_none() && !slot.ready_seen {
                slot.ready_seen = true;
                if slot.state == ServiceState::Starting && !slot.stop {
                    slot.enter(ServiceState::Ready);
                }
                let pid = slot.pid;
                shared.changed(&mut g);
                drop(g);
                match pid {
                    Some(pid) => log(&format!("[supervisor] {name} ready (pid {pid})")),
                    None => log(&format!("[supervisor] {name} ready")),
                }
            }
            continue;
        }
        log(&format!("[{name}] {line}"));
        if let Some(f) = file
            && let Ok(mut f) = f.lock()
        {
            // A full disk must not stop the service's output reaching the console.
            let _ = writeln!(f, "{line}");
        }
        if stream == Stream::Stderr {
            let mut g = shared.lock();
            let slot = &mut g.slots[index];
            if slot.generation == generation {
                if slot.stderr_tail.len() == STDERR_TAIL_LINES {
                    slot.stderr_tail.pop_front();
                }
                slot.stderr_tail.push_back(line.to_owned());
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backoff_doubles_up_to_its_cap() {
        let delays: Vec<u64> = (1..=8).map(|n| backoff_ms(100, 5000, n)).collect();
        assert_eq!(delays, [100, 200, 400, 800, 1600, 3200, 5000, 5000]);
        assert_eq!(backoff_ms(100, 5000, u32::MAX), 5000);
        assert_eq!(backoff_ms(0, 5000, 3), 0);
    }

    #[test]
    fn exits_are_described_with_their_signal() {
        assert_eq!(describe(ExitStatus::from_raw(0)), "exit status 0");
        assert_eq!(describe(ExitStatus::from_raw(3 << 8)), "exit status 3");
        assert_eq!(describe(ExitStatus::from_raw(9)), "signal 9 (SIGKILL)");
        assert_eq!(describe(ExitStatus::from_raw(15)), "signal 15 (SIGTERM)");
    }

    #[test]
    fn the_not_ready_error_is_one_line_with_the_stderr_tail() {
        let e = SupervisorError::NotReady {
            service: "cam".to_owned(),
            reason: "exit status 1".to_owned(),
            stderr_tail: vec!["no device".to_owned(), "bye".to_owned()],
        }
        .to_string();
        assert_eq!(
            e,
            "service cam did not become ready: exit status 1; last stderr: no device | bye"
        );
    }
}
