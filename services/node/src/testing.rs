//! Test support for services on the runtime: hold a binary's `--describe` to the iceoryx2
//! services the running process really opens ([`check_describe`]), and run a node's wiring on a
//! thread of the test over `local::Service` ([`InProcess`]).

use std::collections::BTreeSet;
use std::io::{BufRead as _, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use breadcrumb_interfaces::process::{NAMESPACE_ENV, READY_LINE};
use breadcrumb_interfaces::topics::HEALTH;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;

use anyhow::anyhow;
use breadcrumb_interfaces::Namespace;
use breadcrumb_interfaces::process::node_of;
use iceoryx2::prelude::{CallbackProgression, ipc, local};
use iceoryx2::service::Service as _;

/// Runs `binary args --describe`, then `binary args` in a namespace of its own until it is
/// ready, and compares the topics described with the services of that namespace (the health
/// topic included); stops it with SIGTERM and expects exit 0. `extra_env` is passed to both.
///
/// # Errors
/// What differs, or why the binary could not be run, as one message.
pub fn check_describe(
    binary: &Path,
    args: &[&str],
    extra_env: &[(&str, &str)],
    namespace: &str,
) -> Result<(), String> {
    let out = Command::new(binary)
        .args(args)
        .arg(crate::DESCRIBE_FLAG)
        .envs(extra_env.iter().copied())
        .output()
        .map_err(|e| format!("{}: {e}", binary.display()))?;
    if !out.status.success() {
        return Err(format!(
            "--describe exited {}: {}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let described: serde_json::Value = serde_json::from_str(text.trim())
        .map_err(|e| format!("--describe printed no JSON ({e}): {text}"))?;
    let mut want = BTreeSet::new();
    for kind in ["inputs", "outputs", "servers", "clients"] {
        for p in described[kind]
            .as_array()
            .ok_or(format!("no {kind} in {described}"))?
        {
            want.insert(p["topic"].as_str().unwrap_or_default().to_owned());
        }
    }
    want.insert(HEALTH.name.to_owned());

    let mut child = Command::new(binary)
        .args(args)
        .envs(extra_env.iter().copied())
        .env(NAMESPACE_ENV, namespace)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .map_err(|e| format!("{}: {e}", binary.display()))?;
    let mut line = String::new();
    let stdout = child.stdout.take().ok_or("no stdout")?;
    let ready = BufReader::new(stdout).read_line(&mut line).is_ok() && line.trim() == READY_LINE;
    let mut opened = BTreeSet::new();
    let prefix = format!("{namespace}/");
    if ready {
        let config = breadcrumb_interfaces::private::ipc_config()?;
        let listed = ipc::Service::list(config, |s| {
            let name = s.static_details.name().to_string();
            if let Some(topic) = name.strip_prefix(&prefix) {
                // A request-response service's replies wake the clients on `<topic>/replies`.
                let topic = topic.strip_suffix("/replies").unwrap_or(topic);
                opened.insert(topic.to_owned());
            }
            CallbackProgression::Continue
        });
        if let Err(e) = listed {
            return Err(format!("cannot list the iceoryx2 services: {e:?}"));
        }
    }
    let pid = rustix::process::Pid::from_child(&child);
    let _ = rustix::process::kill_process(pid, rustix::process::Signal::TERM);
    let deadline = Instant::now() + Duration::from_secs(10);
    let status = loop {
        if let Ok(Some(s)) = child.try_wait() {
            break Some(s);
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            break None;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    if !ready {
        return Err(format!("never ready (stdout {line:?})"));
    }
    if status.is_none_or(|s| !s.success()) {
        return Err(format!("did not exit 0 on SIGTERM: {status:?}"));
    }
    if opened != want {
        return Err(format!(
            "--describe says {want:?}, the process opened {opened:?}"
        ));
    }
    Ok(())
}

/// How long [`InProcess::start`] waits for the wiring to announce ready.
const READY_WITHIN: Duration = Duration::from_secs(20);

/// A node's wiring (what a service binary hands [`crate::main`]) running on a thread of the
/// test, over `local::Service`, in a namespace of its own: the same code as the process, with
/// no process, no shared memory and no supervisor. The test talks to it through a
/// [`InProcess::peer`] node. Dropping it stops the node and waits for its thread.
#[derive(Debug)]
pub struct InProcess {
    namespace: Namespace,
    stop: crate::StopHandle,
    thread: Option<JoinHandle<anyhow::Result<()>>>,
}

impl InProcess {
    /// Starts `wiring(args, node)` on a new thread with a fresh `Node<local::Service>` named
    /// `service`, and returns once it is ready (every port open).
    ///
    /// # Errors
    /// The wiring's error if it returned before it was ready, or a timeout.
    pub fn start<A: Send + 'static>(
        service: &'static str,
        args: A,
        wiring: impl FnOnce(A, &mut crate::Node<local::Service>) -> anyhow::Result<()> + Send + 'static,
    ) -> anyhow::Result<Self> {
        static NEXT: AtomicU64 = AtomicU64::new(0);
        let n = NEXT.fetch_add(1, Ordering::Relaxed);
        let namespace = Namespace::new(&format!("inproc-{}-{n}-{service}", std::process::id()))?;
        let (ready_tx, ready_rx) = mpsc::channel();
        let (stop_tx, stop_rx) = mpsc::channel();
        let ns = namespace.clone();
        let thread = std::thread::Builder::new()
            .name(format!("node {service}"))
            .spawn(move || {
                let mut node = crate::Node::<local::Service>::open_in(service, ns, false)?;
                node.announce_ready_to(ready_tx);
                // The test is waiting for this before it waits for ready.
                let _ = stop_tx.send(node.stop_handle());
                wiring(args, &mut node)
            })?;
        let failed = |thread: JoinHandle<anyhow::Result<()>>| match thread.join() {
            Ok(Ok(())) => anyhow!("{service} returned before it was ready"),
            Ok(Err(e)) => e.context(format!("{service} before it was ready")),
            Err(_) => anyhow!("{service} panicked before it was ready"),
        };
        let Ok(stop) = stop_rx.recv() else {
            return Err(failed(thread));
        };
        match ready_rx.recv_timeout(READY_WITHIN) {
            Ok(()) => Ok(Self {
                namespace,
                stop,
                thread: Some(thread),
            }),
            Err(mpsc::RecvTimeoutError::Disconnected) => Err(failed(thread)),
            Err(mpsc::RecvTimeoutError::Timeout) => {
                stop.stop();
                Err(anyhow!("{service} not ready within {READY_WITHIN:?}"))
            }
        }
    }

    /// The namespace the node's ports are in.
    #[must_use]
    pub fn namespace(&self) -> &Namespace {
        &self.namespace
    }

    /// A node of the test's own, to open the other ends of the ports on (in
    /// [`InProcess::namespace`]).
    ///
    /// # Errors
    /// iceoryx2 refusing the node.
    pub fn peer(&self) -> anyhow::Result<iceoryx2::node::Node<local::Service>> {
        Ok(node_of::<local::Service>("test-peer")?)
    }

    /// Whether the wiring is still running (it has not returned or panicked).
    #[must_use]
    pub fn is_running(&self) -> bool {
        self.thread.as_ref().is_some_and(|t| !t.is_finished())
    }

    /// Stops the node as SIGTERM would and returns what the wiring returned.
    ///
    /// # Errors
    /// The wiring's error, or its panic as an error.
    pub fn stop(mut self) -> anyhow::Result<()> {
        self.stop.stop();
        match self.thread.take().map(JoinHandle::join) {
            None | Some(Ok(Ok(()))) => Ok(()),
            Some(Ok(Err(e))) => Err(e),
            Some(Err(_)) => Err(anyhow!("the node's thread panicked")),
        }
    }
}

impl Drop for InProcess {
    fn drop(&mut self) {
        self.stop.stop();
        if let Some(t) = self.thread.take() {
            // Its outcome is the test's business only through stop().
            let _ = t.join();
        }
    }
}

/// Waits up to `within` for `poll` to give a value, polling every 10 ms (a test waiting for the
/// node's answer on a peer port).
///
/// # Errors
/// `poll`'s error, or a timeout naming `what`.
pub fn wait_for<T>(
    what: &str,
    within: Duration,
    mut poll: impl FnMut() -> anyhow::Result<Option<T>>,
) -> anyhow::Result<T> {
    let deadline = Instant::now() + within;
    loop {
        if let Some(v) = poll()? {
            return Ok(v);
        }
        if Instant::now() > deadline {
            return Err(anyhow!("no {what} within {within:?}"));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}
