//! Where a recording goes and what it takes: the per-user recordings directory, the file name
//! in a directory, the streams chosen by name.

use std::path::{Path, PathBuf};

use breadcrumb_interfaces::private::{ensure_private_dir, state_base};
use breadcrumb_interfaces::registry::{TopicInfo, TopicKind, registry};

use crate::{RecordError, unix_now_ns};

/// The recordings directory below the user's state base: kept across reboots, private to the
/// user, never the run directory (which goes with the graph).
pub const RECORDINGS_DIR_NAME: &str = "recordings";

/// The user's recordings directory (`$XDG_STATE_HOME/breadcrumb/recordings`, else
/// `~/.local/state/breadcrumb/recordings`), made private if missing.
///
/// # Errors
/// [`RecordError::Create`] naming the directory that cannot be made or is not private.
pub fn recordings_dir() -> Result<PathBuf, RecordError> {
    let fail = |path: PathBuf, why: String| RecordError::Create { path, why };
    let base = state_base().map_err(|e| fail(PathBuf::from(&e.path), e.to_string()))?;
    ensure_private_dir(&base, Path::new(RECORDINGS_DIR_NAME))
        .map_err(|e| fail(PathBuf::from(&e.path), e.to_string()))
}

/// The file to write: `out` itself if it is no directory; else, in `out` (or the recordings
/// directory when `out` is `None`), `<namespace>-<unix seconds>.mcap`.
///
/// # Errors
/// [`RecordError::Create`]: the recordings directory.
pub fn output_path(out: Option<&Path>, namespace: &str) -> Result<PathBuf, RecordError> {
    let dir = match out {
        Some(p) if !p.is_dir() => return Ok(p.to_owned()),
        Some(p) => p.to_owned(),
        None => recordings_dir()?,
    };
    let secs = unix_now_ns() / 1_000_000_000;
    Ok(dir.join(format!("{}-{secs}.mcap", namespace.replace('/', "_"))))
}

/// The streams named in `names`, or every registered stream if `names` is empty.
///
/// # Errors
/// A name that is no topic, or a request service (which a recorder cannot see), as one
/// sentence.
pub fn chosen_streams(names: &[String]) -> Result<Vec<TopicInfo>, String> {
    let registry = registry();
    for t in names {
        match registry.iter().find(|i| i.name == t) {
            None => {
                return Err(format!(
                    "--topic {t}: no such topic (see `breadcrumb topics`)"
                ));
            }
            Some(i) if i.kind == TopicKind::RequestResponse => {
                return Err(format!(
                    "--topic {t}: a request service, which a recorder cannot see"
                ));
            }
            Some(_) => {}
        }
    }
    Ok(registry
        .into_iter()
        .filter(|i| i.tap.is_some())
        .filter(|i| names.is_empty() || names.iter().any(|t| t == i.name))
        .collect())
}

/// The decimations `--every TOPIC=N` gives: each topic with the one sample in `N` it records.
///
/// # Errors
/// A spec that is not `TOPIC=N` with `N` a positive integer, or a topic given twice, as one
/// sentence.
pub fn decimations(specs: &[String]) -> Result<Vec<(String, u64)>, String> {
    let parsed: Vec<(String, u64)> = specs
        .iter()
        .map(|spec| {
            let bad = || {
                format!("--every {spec}: expected TOPIC=N, N a positive integer (camera/frames=15)")
            };
            let (topic, n) = spec.split_once('=').ok_or_else(bad)?;
            if !registry()
                .iter()
                .any(|i| i.name == topic && i.tap.is_some())
            {
                return Err(format!(
                    "--every {spec}: {topic} is no stream (see `breadcrumb topics`)"
                ));
            }
            match n.parse::<u64>() {
                Ok(n) if n > 0 => Ok((topic.to_owned(), n)),
                _ => Err(bad()),
            }
        })
        .collect::<Result<_, _>>()?;
    for (i, (topic, _)) in parsed.iter().enumerate() {
        if parsed[..i].iter().any(|(t, _)| t == topic) {
            return Err(format!("--every: {topic} is given twice"));
        }
    }
    Ok(parsed)
}
