//! The one harness of the tests that start real processes (the whole-graph tests in `tests/`,
//! the service binaries' tests, the example node's): each starts its processes in a world of
//! its own and leaves nothing behind, even when it fails.
//!
//! - [`Sandbox`]: a temporary directory, a namespace named after the test and this process, and
//!   `XDG_RUNTIME_DIR` and `XDG_STATE_HOME` inside the directory, so the namespace's run
//!   directory (status file, logs) and its state (stores, progress) are the test's own too;
//!   removed when dropped. Its processes join the test process's iceoryx2 domain
//!   (`BREADCRUMB_IPC_CONFIG`), so the test's own ports reach them.
//! - [`Process`]: a child whose standard output is read line by line and whose standard error
//!   is kept; when dropped it gets SIGTERM, then SIGKILL if it has not exited within
//!   [`STOP_GRACE`], and is always reaped. A test that panics prints the child's standard error.
//! - [`Up`]: `breadcrumb up` of a graph file in a sandbox, once its ready line is in.
//!
//! ```
//! use std::process::Command;
//! use std::time::Duration;
//!
//! use breadcrumb_test_support::{Process, Sandbox};
//!
//! let sandbox = Sandbox::new("doc", "echo");
//! let mut cmd = sandbox.command("/bin/sh");
//! cmd.args(["-c", "echo BREADCRUMB_READY; echo $BREADCRUMB_NAMESPACE; exec sleep 60"]);
//! let process = Process::spawn(&mut cmd);
//! process.expect_ready(Duration::from_secs(10));
//! assert_eq!(process.next_line(Duration::from_secs(10)).unwrap(), sandbox.ns);
//! // Dropped: SIGTERM, reaped; the sandbox's directory is removed.
//! ```

// A failed unwrap here is the test failing, which is what it should do.
#![allow(clippy::unwrap_used)]

use std::ffi::OsStr;
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use breadcrumb_interfaces::process::{NAMESPACE_ENV, READY_LINE};
use serde_json::Value;
use tempfile::TempDir;

/// How long a dropped [`Process`] has to exit after SIGTERM before it is killed.
pub const STOP_GRACE: Duration = Duration::from_secs(10);

/// A test's private world: a directory, a namespace, a run directory, an iceoryx2 domain.
///
/// Dropped, it removes the directory and the shared-memory segments of its iceoryx2 domain
/// (iceoryx2 keeps one, a node counter, after its last process), so a test run leaves nothing
/// in `/dev/shm`.
#[derive(Debug)]
pub struct Sandbox {
    /// The temporary directory (removed when the sandbox is dropped).
    pub dir: TempDir,
    /// The namespace: `<prefix>-<test>-<pid>`.
    pub ns: String,
}

impl Drop for Sandbox {
    fn drop(&mut self) {
        let config = self
            .runtime_dir()
            .join("breadcrumb-run")
            .join(breadcrumb_interfaces::private::IPC_CONFIG_NAME);
        let Ok(text) = std::fs::read_to_string(config) else {
            return;
        };
        let Some(prefix) = text
            .lines()
            .find_map(|l| l.strip_prefix("prefix = \""))
            .and_then(|l| l.strip_suffix('"'))
        else {
            return;
        };
        if let Ok(entries) = std::fs::read_dir("/dev/shm") {
            for e in entries.flatten() {
                if e.file_name().to_string_lossy().starts_with(prefix) {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
    }
}

impl Sandbox {
    /// A sandbox for `test`, its namespace `<prefix>-<test>-<pid of this process>`.
    #[must_use]
    pub fn new(prefix: &str, test: &str) -> Self {
        Self {
            dir: tempfile::tempdir().unwrap(),
            ns: format!("{prefix}-{test}-{}", std::process::id()),
        }
    }

    /// The sandbox's directory.
    #[must_use]
    pub fn path(&self) -> &Path {
        self.dir.path()
    }

    /// `XDG_RUNTIME_DIR` of the processes started here.
    #[must_use]
    pub fn runtime_dir(&self) -> PathBuf {
        self.path().join("runtime")
    }

    /// `XDG_STATE_HOME` of the processes started here.
    #[must_use]
    pub fn state_home(&self) -> PathBuf {
        self.path().join("state-home")
    }

    /// The state directory of the sandbox's namespace (as `breadcrumb_runtime::status::state_dir`
    /// makes it under [`Sandbox::state_home`]).
    #[must_use]
    pub fn state_dir(&self) -> PathBuf {
        self.state_home().join("breadcrumb").join(&self.ns)
    }

    /// The run directory of the sandbox's namespace (as `breadcrumb_runtime::status::run_dir`
    /// makes it under [`Sandbox::runtime_dir`]).
    #[must_use]
    pub fn run_dir(&self) -> PathBuf {
        self.run_dir_of(&self.ns)
    }

    /// The run directory of namespace `ns` started from this sandbox.
    #[must_use]
    pub fn run_dir_of(&self, ns: &str) -> PathBuf {
        self.runtime_dir().join("breadcrumb-run").join(ns)
    }

    /// The status file of the sandbox's namespace.
    #[must_use]
    pub fn status_file(&self) -> PathBuf {
        self.run_dir().join("status.json")
    }

    /// Writes `text` to `name` in the sandbox's directory; its path.
    pub fn write(&self, name: &str, text: &str) -> PathBuf {
        let path = self.path().join(name);
        std::fs::write(&path, text).unwrap();
        path
    }

    /// `program` to run in the sandbox: `XDG_RUNTIME_DIR` and `XDG_STATE_HOME` the sandbox's
    /// (created), the namespace the sandbox's ([`NAMESPACE_ENV`], for a service binary).
    #[must_use]
    pub fn command(&self, program: impl AsRef<OsStr>) -> Command {
        std::fs::create_dir_all(self.runtime_dir()).unwrap();
        std::fs::create_dir_all(self.state_home()).unwrap();
        let mut cmd = Command::new(program);
        cmd.env("XDG_RUNTIME_DIR", self.runtime_dir())
            .env("XDG_STATE_HOME", self.state_home())
            .env(NAMESPACE_ENV, &self.ns);
        // The test's own iceoryx2 domain, so the test's ports reach the sandbox's processes.
        if let Ok(config) = breadcrumb_interfaces::private::ipc_config_file() {
            cmd.env(breadcrumb_interfaces::private::IPC_CONFIG_ENV, config);
        }
        cmd
    }

    /// Runs `program args` in the sandbox to its end.
    #[must_use]
    pub fn output(&self, program: impl AsRef<OsStr>, args: &[&str]) -> Output {
        self.command(program)
            .args(args)
            .stdin(Stdio::null())
            .output()
            .unwrap()
    }

    /// Runs `program args`, which must succeed; its standard output as JSON.
    #[must_use]
    pub fn json(&self, program: impl AsRef<OsStr>, args: &[&str]) -> Value {
        let out = self.output(program, args);
        assert!(
            out.status.success(),
            "{args:?} failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice(&out.stdout).unwrap()
    }

    /// The status file's content, if there is one.
    #[must_use]
    pub fn status_file_json(&self) -> Option<Value> {
        let text = std::fs::read_to_string(self.status_file()).ok()?;
        Some(serde_json::from_str(&text).unwrap())
    }
}

/// A child process, stopped and reaped when dropped.
#[derive(Debug)]
pub struct Process {
    child: Child,
    lines: Receiver<String>,
    stderr: Arc<Mutex<String>>,
}

/// Reads `pipe` line by line into a channel.
fn lines_of(pipe: impl Read + Send + 'static) -> Receiver<String> {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(pipe).lines() {
            let Ok(line) = line else { break };
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    rx
}

impl Process {
    /// Starts `command` (standard input closed, output and error piped).
    ///
    /// # Panics
    /// If it cannot be started.
    pub fn spawn(command: &mut Command) -> Self {
        let mut child = command
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("{command:?} does not start: {e}"));
        let lines = lines_of(child.stdout.take().unwrap());
        let stderr = Arc::new(Mutex::new(String::new()));
        let mut pipe = child.stderr.take().unwrap();
        let sink = Arc::clone(&stderr);
        std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            while let Ok(n) = pipe.read(&mut buf) {
                if n == 0 {
                    break;
                }
                sink.lock()
                    .unwrap()
                    .push_str(&String::from_utf8_lossy(&buf[..n]));
            }
        });
        Self {
            child,
            lines,
            stderr,
        }
    }

    /// Its process id.
    #[must_use]
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Its standard error so far.
    #[must_use]
    pub fn stderr(&self) -> String {
        self.stderr.lock().unwrap().clone()
    }

    /// The next line of its standard output.
    ///
    /// # Errors
    /// None within `timeout`, or the output closed.
    pub fn next_line(&self, timeout: Duration) -> Result<String, RecvTimeoutError> {
        self.lines.recv_timeout(timeout)
    }

    /// Waits for the node contract's ready line, which must be the first line of its output.
    ///
    /// # Panics
    /// Another line, or none within `timeout`.
    pub fn expect_ready(&self, timeout: Duration) {
        // Everything but the ready line goes to stderr, so the first line must be it.
        match self.next_line(timeout) {
            Ok(line) if line == READY_LINE => {}
            Ok(line) => panic!("unexpected line on stdout: {line:?}"),
            Err(e) => panic!(
                "no {READY_LINE} within {timeout:?}: {e}; stderr:\n{}",
                self.stderr()
            ),
        }
    }

    /// Sends `sig`.
    ///
    /// # Panics
    /// If the signal cannot be sent.
    pub fn signal(&self, sig: rustix::process::Signal) {
        let pid = rustix::process::Pid::from_child(&self.child);
        rustix::process::kill_process(pid, sig).unwrap();
    }

    /// Its exit status, if it has exited.
    pub fn try_wait(&mut self) -> Option<ExitStatus> {
        self.child.try_wait().unwrap()
    }

    /// Waits up to `timeout` for it to exit.
    pub fn wait_exit(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(status) = self.try_wait() {
                return Some(status);
            }
            if Instant::now() >= deadline {
                return None;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// SIGTERM, then its exit status.
    ///
    /// # Panics
    /// If it does not exit within `timeout`.
    pub fn terminate(mut self, timeout: Duration) -> ExitStatus {
        self.signal(rustix::process::Signal::TERM);
        self.wait_exit(timeout)
            .unwrap_or_else(|| panic!("no exit within {timeout:?} of SIGTERM"))
    }

    /// SIGKILL, reaped: a crash, nothing runs on the way out.
    pub fn crash(mut self) {
        self.child.kill().unwrap();
        self.child.wait().unwrap();
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let pid = rustix::process::Pid::from_child(&self.child);
            let _ = rustix::process::kill_process(pid, rustix::process::Signal::TERM);
            let deadline = Instant::now() + STOP_GRACE;
            let mut exited = false;
            while Instant::now() < deadline {
                if let Ok(Some(_)) = self.child.try_wait() {
                    exited = true;
                    break;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            if !exited {
                let _ = self.child.kill();
                let _ = self.child.wait();
            }
        }
        if std::thread::panicking() {
            eprintln!(
                "--- stderr of {:?} (pid {}):\n{}",
                self.child,
                self.child.id(),
                self.stderr()
            );
        }
    }
}

/// A running `breadcrumb up` (the `breadcrumb` binary given) of a graph file in a sandbox, its
/// ready line read; stopped and reaped when dropped.
#[derive(Debug)]
pub struct Up {
    /// The supervisor's process.
    pub process: Process,
    /// Its ready line.
    pub ready: Value,
}

impl Up {
    /// `breadcrumb up GRAPH --namespace NS EXTRA...` in `sandbox`, once it printed its ready line.
    ///
    /// # Panics
    /// No ready line within `timeout` (the supervisor's stderr in the message), or one that is
    /// not the ready JSON.
    pub fn start(
        sandbox: &Sandbox,
        breadcrumb: &str,
        graph: &Path,
        extra: &[&str],
        timeout: Duration,
    ) -> Self {
        let mut cmd = sandbox.command(breadcrumb);
        cmd.args(["up", graph.to_str().unwrap(), "--namespace", &sandbox.ns])
            .args(extra);
        let process = Process::spawn(&mut cmd);
        let ready = match process.next_line(timeout) {
            Ok(line) => serde_json::from_str(&line)
                .unwrap_or_else(|e| panic!("{e}: {line:?}\n{}", process.stderr())),
            Err(e) => panic!("no ready line ({e:?}); stderr:\n{}", process.stderr()),
        };
        Self { process, ready }
    }

    /// The status file the ready line names.
    #[must_use]
    pub fn status_file(&self) -> PathBuf {
        PathBuf::from(self.ready["status_file"].as_str().unwrap())
    }

    /// The run directory the ready line names.
    #[must_use]
    pub fn run_dir(&self) -> PathBuf {
        PathBuf::from(self.ready["run_dir"].as_str().unwrap())
    }

    /// The services of the status file.
    #[must_use]
    pub fn services(&self) -> Vec<Value> {
        let text = std::fs::read_to_string(self.status_file()).unwrap();
        let v: Value = serde_json::from_str(&text).unwrap();
        v["services"].as_array().unwrap().clone()
    }

    /// The service's pid (`None` while it is being restarted).
    ///
    /// # Panics
    /// No such service.
    #[must_use]
    pub fn pid(&self, name: &str) -> Option<u32> {
        let services = self.services();
        let s = services
            .iter()
            .find(|s| s["name"] == name)
            .unwrap_or_else(|| panic!("{name} in {services:?}"));
        s["pid"].as_u64().map(|p| u32::try_from(p).unwrap())
    }

    /// The supervisor's standard error so far (its log and the services').
    #[must_use]
    pub fn log(&self) -> String {
        self.process.stderr()
    }

    /// The supervisor's standard error so far (as [`Up::log`]).
    #[must_use]
    pub fn stderr(&self) -> String {
        self.process.stderr()
    }

    /// The next line of the supervisor's output (after the ready line: its summary at exit).
    ///
    /// # Errors
    /// None within `timeout`.
    pub fn next_line(&self, timeout: Duration) -> Result<String, RecvTimeoutError> {
        self.process.next_line(timeout)
    }

    /// Sends `sig` to the supervisor.
    pub fn signal(&self, sig: rustix::process::Signal) {
        self.process.signal(sig);
    }

    /// Waits for the supervisor to exit.
    ///
    /// # Panics
    /// If it does not within `timeout` (its stderr in the message).
    pub fn wait_exit(&mut self, timeout: Duration) -> ExitStatus {
        let status = self.process.wait_exit(timeout);
        status.unwrap_or_else(|| {
            panic!(
                "the supervisor did not exit; stderr:\n{}",
                self.process.stderr()
            )
        })
    }
}

/// Whether the process runs: a zombie (exited, not yet reaped by whoever inherited it) does not.
#[must_use]
pub fn alive(pid: u64) -> bool {
    let raw = rustix::process::Pid::from_raw(i32::try_from(pid).unwrap()).unwrap();
    if rustix::process::test_kill_process(raw).is_err() {
        return false;
    }
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let state = stat
        .rsplit_once(')')
        .and_then(|(_, rest)| rest.split_whitespace().next())
        .unwrap_or("");
    state != "Z" && state != "X"
}

/// Sends `sig` to `pid`.
///
/// # Panics
/// If it cannot be sent.
pub fn signal(pid: u32, sig: rustix::process::Signal) {
    let pid = rustix::process::Pid::from_raw(i32::try_from(pid).unwrap()).unwrap();
    rustix::process::kill_process(pid, sig).unwrap();
}

/// Polls `done` every 10 ms for up to `timeout`; whether it became true.
pub fn wait_until(timeout: Duration, mut done: impl FnMut() -> bool) -> bool {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if done() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    done()
}
