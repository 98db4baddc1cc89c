//! The status of a running graph: the status file the supervisor keeps in the namespace's run
//! directory (`breadcrumb status` reads it), and the run directory itself.
//!
//! The run directory of namespace `NS` is `$XDG_RUNTIME_DIR/breadcrumb-run/NS/` (or
//! `/tmp/breadcrumb-run-<uid>/NS/` without `XDG_RUNTIME_DIR`), private to the user
//! ([`breadcrumb_interfaces::private`]); its state directory, for what must survive a reboot,
//! is `$XDG_STATE_HOME/breadcrumb/NS/` ([`state_dir`]). The status file is `status.json` in the
//! run directory, replaced atomically on every change and once a second:
//!
//! ```json
//! {"namespace":"breadcrumb","supervisor_pid":4242,"started_unix_s":1767225600.0,
//!  "services":[{"name":"camera","pid":4250,"state":"ready","restarts":0,"last_exit":null,
//!               "since_unix_s":1767225600.2}]}
//! ```
//!
//! ```
//! use breadcrumb_runtime::status::{
//!     ServiceState, ServiceStatus, StatusFile, read_status_file, status_file_in, write_status_file,
//! };
//!
//! let dir = tempfile::tempdir()?;
//! let path = status_file_in(dir.path());
//! let status = StatusFile {
//!     namespace: "vehicle-1".to_owned(),
//!     supervisor_pid: std::process::id(),
//!     started_unix_s: 0.0,
//!     services: vec![ServiceStatus {
//!         name: "camera".to_owned(),
//!         pid: Some(4250),
//!         state: ServiceState::Ready,
//!         restarts: 0,
//!         last_exit: None,
//!         since_unix_s: 0.2,
//!     }],
//! };
//! write_status_file(&path, &status)?;
//! assert_eq!(read_status_file(&path)?, status);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::path::{Path, PathBuf};

use breadcrumb_interfaces::{Namespace, private};
use breadcrumb_node::files::Access;
use serde::{Deserialize, Serialize};

/// Name of the status file inside the run directory.
pub const STATUS_FILE_NAME: &str = "status.json";

/// The largest status file read (a graph of a hundred services writes about 20 KB).
const MAX_STATUS_BYTES: u64 = 4 * 1024 * 1024;

/// A failure around the status file or the run directory.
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
    /// A run or state directory is not private to this user.
    #[error(transparent)]
    Private(#[from] private::PrivateDirError),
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
}

/// The lifecycle state of one service.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ServiceState {
    /// Launched (or waiting for the services it starts after), not ready yet.
    Starting,
    /// Printed its ready line and is running.
    Ready,
    /// Exited; waiting out the backoff before it is started again.
    Restarting,
    /// Exited and will not be restarted (its policy, or it failed before it was first ready).
    Failed,
    /// Stopped by the supervisor, or exited cleanly under a policy that keeps it stopped.
    Stopped,
}

/// A snapshot of one service, as the supervisor lists it and the status file holds it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ServiceStatus {
    /// The service's name.
    pub name: String,
    /// Process id of the running process, if there is one.
    pub pid: Option<u32>,
    /// Its state.
    pub state: ServiceState,
    /// How many times it was restarted.
    pub restarts: u32,
    /// How its last process ended (`exit status 1`, `signal 9 (SIGKILL)`, ...), if one did.
    pub last_exit: Option<String>,
    /// When it entered its state, seconds since the Unix epoch.
    pub since_unix_s: f64,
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

/// The run directory of `namespace`: `<namespace>` (a `/` in it nests) in the user's run base
/// ([`breadcrumb_interfaces::private::run_base`]: `$XDG_RUNTIME_DIR/breadcrumb-run`, or
/// `breadcrumb-run-<uid>` in the shared temporary directory), made private if missing.
///
/// # Errors
/// [`StatusError::RunDir`] for a namespace with `.`, `..` or empty parts;
/// [`StatusError::Private`] naming a directory that is not private.
pub fn run_dir(namespace: &Namespace) -> Result<PathBuf, StatusError> {
    let below = below_base(namespace)?;
    let base = private::run_base()?;
    Ok(private::ensure_private_dir(&base, &below)?)
}

/// The state directory of `namespace`: `<namespace>` in the user's state base
/// ([`breadcrumb_interfaces::private::state_base`]: `$XDG_STATE_HOME/breadcrumb`, or
/// `~/.local/state/breadcrumb`), made private if missing.
///
/// # Errors
/// As [`run_dir`].
pub fn state_dir(namespace: &Namespace) -> Result<PathBuf, StatusError> {
    let below = below_base(namespace)?;
    let base = private::state_base()?;
    Ok(private::ensure_private_dir(&base, &below)?)
}

/// The namespace as a relative path, one directory per part.
fn below_base(namespace: &Namespace) -> Result<PathBuf, StatusError> {
    let mut below = PathBuf::new();
    for part in namespace.as_str().split('/') {
        if part.is_empty() || part == "." || part == ".." {
            return Err(StatusError::RunDir {
                namespace: namespace.as_str().to_owned(),
            });
        }
        below.push(part);
    }
    Ok(below)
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
    breadcrumb_node::files::write_atomic(path, text.as_bytes(), Access::Private)
        .map_err(|e| err(&e))
}

/// Reads a status file.
///
/// # Errors
/// [`StatusError::Missing`] or [`StatusError::Read`].
pub fn read_status_file(path: &Path) -> Result<StatusFile, StatusError> {
    let shown = path.display().to_string();
    let text = breadcrumb_node::files::read_limited(path, MAX_STATUS_BYTES).map_err(|e| {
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

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;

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
                state: ServiceState::Ready,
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
        assert!(d.ends_with("a/b"), "{}", d.display());
        let base = d.parent().and_then(Path::parent).unwrap();
        assert!(
            base.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("breadcrumb-run"),
            "{}",
            d.display()
        );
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
