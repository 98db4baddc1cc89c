//! `breadcrumb record`: the recorder (`breadcrumb-recorder`) on a running graph's namespace
//! until SIGINT; `--recover FILE` says what a recording holds, finished or not.

use std::ffi::OsString;
use std::path::PathBuf;

use serde_json::Value;

use crate::failure::Failure;

/// `breadcrumb record`: record a running graph.
#[derive(Debug, clap::Args)]
pub(crate) struct RecordArgs {
    /// The MCAP file to write (it must not exist), or a directory to write
    /// `<namespace>-<unix seconds>.mcap` in [default: the user's recordings directory,
    /// `$XDG_STATE_HOME/breadcrumb/recordings` or `~/.local/state/breadcrumb/recordings`].
    #[arg(long, value_name = "FILE|DIR")]
    out: Option<PathBuf>,
    /// Record only this topic (repeatable; default: every registered stream).
    #[arg(long = "topic", value_name = "NAME")]
    topics: Vec<String>,
    /// Close a file once it holds this many megabytes and go on in a new part (the recorder's
    /// default: 2000; 0: no cap).
    #[arg(long, value_name = "MB")]
    max_mb: Option<u64>,
    /// Keep at most this many parts on disk, removing the oldest (default: every part).
    #[arg(long, value_name = "N")]
    keep_parts: Option<u64>,
    /// Keep this file in the recording as an attachment (repeatable).
    #[arg(long = "attach", value_name = "FILE")]
    attach: Vec<PathBuf>,
    /// The graph's namespace [default: `BREADCRUMB_NAMESPACE`, else `breadcrumb`].
    #[arg(long, value_name = "NS")]
    namespace: Option<String>,
    /// Record nothing: say what the recording FILE holds (JSON: per channel the messages and
    /// the log times they span; whether it was finished, or where it was cut short, as a
    /// recorder that was killed leaves it). A file cut short is read up to its last whole chunk.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["out", "topics", "attach", "max_mb", "keep_parts"])]
    recover: Option<PathBuf>,
}

/// Runs `breadcrumb record`.
pub(crate) fn run(a: &RecordArgs) -> Result<Value, Failure> {
    if let Some(file) = &a.recover {
        let contents = breadcrumb_recorder::contents::inspect(file)
            .map_err(|e| Failure::bad("--recover", e))?;
        let mut out = serde_json::to_value(&contents)
            .map_err(|e| Failure::Run(format!("cannot print the contents: {e}")))?;
        out["file"] = Value::from(file.display().to_string());
        return Ok(out);
    }
    let mut args: Vec<OsString> = Vec::new();
    if let Some(out) = &a.out {
        args.extend(["--out".into(), out.into()]);
    }
    for t in &a.topics {
        args.extend(["--topic".into(), t.into()]);
    }
    for f in &a.attach {
        args.extend(["--attach".into(), f.into()]);
    }
    if let Some(mb) = a.max_mb {
        args.extend(["--max-mb".into(), mb.to_string().into()]);
    }
    if let Some(n) = a.keep_parts {
        args.extend(["--keep-parts".into(), n.to_string().into()]);
    }
    Err(super::exec_service(
        "breadcrumb-recorder",
        &args,
        a.namespace.as_deref(),
    ))
}
