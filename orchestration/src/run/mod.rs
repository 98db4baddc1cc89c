//! Running a graph and looking at it: `breadcrumb up`, `status`, `graph check` / `graph dot`,
//! `topics`, over the runtime library (`breadcrumb-runtime`).

pub(crate) mod graph;
pub(crate) mod live;
pub(crate) mod mission;
pub(crate) mod record;
pub(crate) mod status;
pub(crate) mod topics;
pub(crate) mod up;

use std::ffi::OsString;

use breadcrumb_interfaces::Namespace;
use breadcrumb_interfaces::process::NAMESPACE_ENV;
use breadcrumb_runtime::graph::BinarySearch;

use crate::failure::Failure;

/// The service `binary` beside `breadcrumb`, else on `PATH` (absolute directories only: a
/// relative PATH entry would run whatever the current directory holds under that name).
pub(crate) fn service_binary(binary: &str) -> Option<std::path::PathBuf> {
    BinarySearch::from_env()
        .dirs
        .iter()
        .filter(|d| d.is_absolute())
        .map(|d| d.join(binary))
        .find(|p| p.is_file())
}

/// Runs the service `binary` (found beside `breadcrumb`, else on `PATH`) with `args` in this
/// process's place, in namespace `ns` if given (else the one of the environment): its lines and
/// its exit status are the command's. Returns only if it cannot be run.
pub(crate) fn exec_service(binary: &str, args: &[OsString], ns: Option<&str>) -> Failure {
    let Some(path) = service_binary(binary) else {
        return Failure::Run(format!("{binary} not found beside breadcrumb or on PATH"));
    };
    let mut command = std::process::Command::new(path);
    command.args(args);
    if let Some(ns) = ns {
        if let Err(e) = Namespace::new(ns) {
            return Failure::bad("--namespace", e);
        }
        command.env(NAMESPACE_ENV, ns);
    }
    let e = std::os::unix::process::CommandExt::exec(&mut command);
    Failure::Run(format!("cannot run {binary}: {e}"))
}
