//! The contract between a service process and the supervisor (`breadcrumb up`).
//!
//! - The graph's [`Namespace`] reaches a service in the environment variable [`NAMESPACE_ENV`]
//!   (default `breadcrumb`), so a service binary needs no flag it does not otherwise use.
//! - A service prints [`READY_LINE`] alone on a line of its standard output once its ports are
//!   open and it can do its work ([`announce_ready`]); the supervisor starts the services that
//!   depend on it only then. Everything else a service has to say goes to standard error.
//! - A service stops cleanly on SIGINT and SIGTERM (iceoryx2's WaitSet returns on them) and
//!   exits with status 0; a non-zero exit or a signal is a crash, restarted by policy.
//! - Each process opens one iceoryx2 node named after the service ([`node`]), so stale
//!   resources of a crashed one can be found and removed by the supervisor, in the user's
//!   private iceoryx2 domain ([`crate::private::ipc_config`]).

use std::io::Write;

use iceoryx2::node::Node;
use iceoryx2::prelude::{LogLevel, NodeBuilder, NodeName, ipc, set_log_level_from_env_or};
use iceoryx2::service::Service;

use crate::topics::{Namespace, TransportError};

/// Environment variable carrying the graph's namespace to every service.
pub const NAMESPACE_ENV: &str = "BREADCRUMB_NAMESPACE";

/// The line a service prints on standard output when it is ready.
pub const READY_LINE: &str = "BREADCRUMB_READY";

/// The namespace from [`NAMESPACE_ENV`], or the default `breadcrumb`.
///
/// # Errors
/// [`TransportError::InvalidName`] if the variable holds an invalid namespace.
pub fn namespace_from_env() -> Result<Namespace, TransportError> {
    match std::env::var(NAMESPACE_ENV) {
        Ok(ns) if !ns.is_empty() => Namespace::new(&ns),
        _ => Ok(Namespace::default()),
    }
}

/// An inter-process iceoryx2 node named `service` (shown by `iox2 node list` and used by the
/// supervisor to find a dead service's stale resources).
///
/// # Errors
/// [`TransportError::Open`] naming the node.
pub fn node(service: &str) -> Result<Node<ipc::Service>, TransportError> {
    node_of::<ipc::Service>(service)
}

/// An iceoryx2 node named `service` over the service type `S` (`local::Service` for a node
/// tested inside one process).
///
/// # Errors
/// [`TransportError::Open`] naming the node.
pub fn node_of<S: Service>(service: &str) -> Result<Node<S>, TransportError> {
    // iceoryx2's warnings are its own chatter; its errors still reach stderr
    // (`IOX2_LOG_LEVEL` overrides).
    set_log_level_from_env_or(LogLevel::Error);
    let name = NodeName::new(service).map_err(|e| TransportError::InvalidName {
        name: service.to_owned(),
        detail: format!("{e:?}"),
    })?;
    let config = crate::private::ipc_config().map_err(|detail| TransportError::Open {
        topic: format!("node {service}"),
        detail,
    })?;
    let refuse = |detail| TransportError::Open {
        topic: format!("node {service}"),
        detail,
    };
    crate::private::hold_segments(config).map_err(refuse)?;
    let node = NodeBuilder::new()
        .name(&name)
        .config(config)
        .create::<S>()
        .map_err(|e| TransportError::Open {
            topic: format!("node {service}"),
            detail: format!("{e:?}"),
        })?;
    crate::private::hold_segments(config).map_err(refuse)?;
    Ok(node)
}

/// Tells the supervisor this service is ready: [`READY_LINE`] on standard output, flushed.
pub fn announce_ready() {
    let mut out = std::io::stdout().lock();
    // A supervisor that is gone cannot be told; the service carries on either way.
    let _ = writeln!(out, "{READY_LINE}");
    let _ = out.flush();
}
