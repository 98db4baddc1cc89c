//! Reading and writing the files a node keeps: the marker map's store, the mission's progress,
//! the files one service hands another in the run directory, the CLI's outputs. (Here, beside
//! [`crate::private`], rather than in the node runtime: the run directory's files are read by
//! other processes than the one writing them, and the domain's configuration is such a file.)
//!
//! - **Writes are atomic, durable and exclusive**: a new temporary file beside the target,
//!   created with `O_EXCL` (the `tempfile` crate: a name nobody can have planted), written,
//!   synced, renamed over the target, and the directory synced. A symlink planted at the target is replaced, never followed; a
//!   reader sees the old file or the new one, never half of one.
//! - **Reads do not follow a symlink** at the last component (`O_NOFOLLOW`), take a regular file
//!   only, and refuse one larger than a limit before reading it, so a planted link or a huge
//!   document is one error line naming the file instead of a read of somebody else's file or an
//!   allocation without end.

use std::io::{Read, Write};
use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
use std::path::Path;

/// The largest document a node reads by default (a marker map, a progress file, a plan): far
/// above any real one (the 1 800-block pyramid's plan is under 2 MB), far below harm.
pub const MAX_DOCUMENT_BYTES: u64 = 64 * 1024 * 1024;

/// Who may read a file written here.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// The user only (0600): the run and state directories' files.
    Private,
    /// As a new file of the user's would be (0666 less the umask): the CLI's outputs.
    Shared,
}

/// Writes `bytes` to `path` atomically (see the module's documentation).
///
/// # Errors
/// The operating system's error, in a message naming `path`.
pub fn write_atomic(path: &Path, bytes: &[u8], access: Access) -> std::io::Result<()> {
    let named = |e: std::io::Error| {
        std::io::Error::new(e.kind(), format!("cannot write {}: {e}", path.display()))
    };
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map_or_else(|| "file".into(), |n| n.to_string_lossy().into_owned());
    let mode = match access {
        Access::Private => 0o600,
        Access::Shared => 0o666,
    };
    let mut temp = tempfile::Builder::new()
        .prefix(&format!(".{name}."))
        .suffix(".tmp")
        .permissions(std::fs::Permissions::from_mode(mode))
        .tempfile_in(dir)
        .map_err(named)?;
    temp.write_all(bytes).map_err(named)?;
    temp.as_file().sync_all().map_err(named)?;
    // A temporary file that cannot be renamed is removed when `temp` drops.
    temp.persist(path).map_err(|e| named(e.error))?;
    // The rename is durable only once the directory entry is.
    std::fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(named)
}

/// Reads the text of `path` (see the module's documentation): at most `max_bytes`.
///
/// # Errors
/// [`std::io::ErrorKind::NotFound`] for a missing file (the caller may take that as "none
/// yet"); otherwise an error whose message names `path` and what is wrong with it (a symlink,
/// not a regular file, too large, not UTF-8).
pub fn read_limited(path: &Path, max_bytes: u64) -> std::io::Result<String> {
    read_limited_if(path, max_bytes, |_| Ok(()))
}

/// As [`read_limited`], the file also held to `check` on its metadata (its owner, its mode)
/// before it is read.
///
/// # Errors
/// As [`read_limited`], and `check`'s refusal, in a message naming `path`.
pub fn read_limited_if(
    path: &Path,
    max_bytes: u64,
    check: impl FnOnce(&std::fs::Metadata) -> Result<(), String>,
) -> std::io::Result<String> {
    let named = |kind: std::io::ErrorKind, why: &dyn std::fmt::Display| {
        std::io::Error::new(kind, format!("cannot read {}: {why}", path.display()))
    };
    let file = std::fs::OpenOptions::new()
        .read(true)
        // Not a FIFO's writer waited for: a FIFO is refused below as not a regular file.
        .custom_flags((rustix::fs::OFlags::NOFOLLOW | rustix::fs::OFlags::NONBLOCK).bits() as i32)
        .open(path)
        .map_err(|e| {
            // ELOOP: the last component is a symbolic link.
            if e.raw_os_error() == Some(rustix::io::Errno::LOOP.raw_os_error()) {
                named(e.kind(), &"it is a symbolic link, which is not followed")
            } else {
                named(e.kind(), &e)
            }
        })?;
    let meta = file
        .metadata()
        .map_err(|e| named(std::io::ErrorKind::Other, &e))?;
    if !meta.is_file() {
        return Err(named(
            std::io::ErrorKind::InvalidInput,
            &"not a regular file",
        ));
    }
    if let Err(why) = check(&meta) {
        return Err(named(std::io::ErrorKind::PermissionDenied, &why));
    }
    if meta.len() > max_bytes {
        return Err(named(
            std::io::ErrorKind::InvalidData,
            &format!("{} bytes, more than the {max_bytes} allowed", meta.len()),
        ));
    }
    let mut bytes = Vec::with_capacity(usize::try_from(meta.len()).unwrap_or(0));
    // A file that grows while it is read is still cut at the limit.
    file.take(max_bytes.saturating_add(1))
        .read_to_end(&mut bytes)
        .map_err(|e| named(e.kind(), &e))?;
    if bytes.len() as u64 > max_bytes {
        return Err(named(
            std::io::ErrorKind::InvalidData,
            &format!("more than the {max_bytes} bytes allowed"),
        ));
    }
    String::from_utf8(bytes).map_err(|e| named(std::io::ErrorKind::InvalidData, &e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_write_replaces_a_planted_symlink_instead_of_following_it() {
        let dir = tempfile::tempdir().unwrap();
        let victim = dir.path().join("victim");
        std::fs::write(&victim, "precious").unwrap();
        let target = dir.path().join("map.json");
        std::os::unix::fs::symlink(&victim, &target).unwrap();
        write_atomic(&target, b"{}", Access::Private).unwrap();
        assert_eq!(std::fs::read_to_string(&victim).unwrap(), "precious");
        let meta = std::fs::symlink_metadata(&target).unwrap();
        assert!(meta.is_file());
        assert_eq!(meta.permissions().mode() & 0o777, 0o600);
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(names.len(), 2, "no temporary file is left");
    }

    #[test]
    fn a_read_refuses_a_symlink_a_directory_and_a_document_over_the_limit() {
        let dir = tempfile::tempdir().unwrap();
        let real = dir.path().join("real");
        std::fs::write(&real, "12345").unwrap();
        assert_eq!(read_limited(&real, 5).unwrap(), "12345");
        let e = read_limited(&real, 4).unwrap_err();
        assert!(e.to_string().contains("5 bytes, more than the 4"), "{e}");
        let link = dir.path().join("link");
        std::os::unix::fs::symlink(&real, &link).unwrap();
        let e = read_limited(&link, 100).unwrap_err();
        assert!(e.to_string().contains("symbolic link"), "{e}");
        assert!(e.to_string().contains("link"), "{e}");
        let e = read_limited(dir.path(), 100).unwrap_err();
        assert!(e.to_string().contains("not a regular file"), "{e}");
        let missing = read_limited(&dir.path().join("none"), 100).unwrap_err();
        assert_eq!(missing.kind(), std::io::ErrorKind::NotFound);
    }
}
