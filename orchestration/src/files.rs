//! Files the CLI writes (calibrations, plans, reports, SVGs): checked for writability before the
//! work, then written atomically.

use std::path::Path;

use breadcrumb_node::files::Access;

/// Whether a file (a calibration, a plan, a report) can be written at `path`: not a directory, and its directory exists and
/// takes a new file.
pub(crate) fn check_writable(path: &Path) -> Result<(), String> {
    if path.is_dir() {
        return Err(format!("{} is a directory", path.display()));
    }
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    if !dir.is_dir() {
        return Err(format!("{}: no such directory", dir.display()));
    }
    // An exclusive probe (removed as it drops): nothing planted in `dir` is followed.
    tempfile::NamedTempFile::new_in(dir)
        .map(drop)
        .map_err(|e| format!("cannot write in {}: {e}", dir.display()))
}

/// Writes `text` to `path` atomically, as a new file of the user's would be
/// ([`breadcrumb_node::files::write_atomic`]).
pub(crate) fn write_atomic(path: &Path, text: &str) -> std::io::Result<()> {
    breadcrumb_node::files::write_atomic(path, text.as_bytes(), Access::Shared)
}
