//! `breadcrumb live`: the live view (`breadcrumb-live`, a Foxglove WebSocket server) on a
//! running graph's namespace until SIGINT.

use std::ffi::OsString;
use std::net::IpAddr;

use serde_json::Value;

use crate::failure::Failure;

/// `breadcrumb live`: serve a running graph's views to Foxglove.
#[derive(Debug, clap::Args)]
pub(crate) struct LiveArgs {
    /// The address to listen on [default: 127.0.0.1, this machine only]. Another one (the
    /// tether's, 0.0.0.0) serves whoever reaches it, without authentication.
    #[arg(long)]
    bind: Option<IpAddr>,
    /// The TCP port [default: 8765; 0: any free one, logged].
    #[arg(long)]
    port: Option<u16>,
    /// The graph's namespace [default: `BREADCRUMB_NAMESPACE`, else `breadcrumb`].
    #[arg(long, value_name = "NS")]
    namespace: Option<String>,
}

/// Runs `breadcrumb live`.
pub(crate) fn run(a: &LiveArgs) -> Result<Value, Failure> {
    let mut args: Vec<OsString> = Vec::new();
    if let Some(bind) = a.bind {
        args.extend(["--bind".into(), bind.to_string().into()]);
    }
    if let Some(port) = a.port {
        args.extend(["--port".into(), port.to_string().into()]);
    }
    Err(super::exec_service(
        "breadcrumb-live",
        &args,
        a.namespace.as_deref(),
    ))
}
