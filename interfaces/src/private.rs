//! The user's private directories, and the iceoryx2 domain every process of the user's graphs
//! shares: part of the contract between the supervisor and its services, because both must
//! find the same ones without being told.
//!
//! - The **run base** holds what lives as long as a graph runs: each namespace's run directory
//!   (status file, logs, files a service hands to another) and iceoryx2's own files. It is
//!   `$XDG_RUNTIME_DIR/breadcrumb-run` (the login's private runtime directory), or, without
//!   `XDG_RUNTIME_DIR`, `breadcrumb-run-<uid>` in the shared temporary directory (`$TMPDIR`
//!   or `/tmp`).
//! - The **state base** holds what must survive a reboot (the marker map's store, the
//!   mission's progress): `$XDG_STATE_HOME/breadcrumb`, or `~/.local/state/breadcrumb`.
//!
//! Every directory from the base down is made with mode 0700 and, when it already exists,
//! refused unless it is a real directory (not a symlink) owned by this user with no access for
//! group or others ([`ensure_private_dir`]). Another local user who creates
//! `/tmp/breadcrumb-run-0` first gets a refusal naming it, never a root process writing
//! through their symlinks.
//!
//! The iceoryx2 domain ([`ipc_config`]): iceoryx2's root path is `<run base>/iceoryx2` (its
//! default, `/tmp/iceoryx2`, is a path any user can create first) and its file prefix, which
//! names every shared-memory segment in `/dev/shm`, is drawn at random once and kept in
//! `<run base>/iceoryx2.toml` (mode 0600, an iceoryx2 configuration file), so another user
//! cannot know it before the domain's first segment exists. The names are visible in
//! `/dev/shm` from then on, so every node refuses the domain if a segment under its prefix
//! belongs to another user ([`hold_segments`]). iceoryx2 makes its data segments 0600; its one
//! world-writable segment (a node counter) is narrowed to 0600 by the same call.

use std::io::{Read, Write};
use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use iceoryx2::config::Config;

/// The run base's name under `XDG_RUNTIME_DIR` (`breadcrumb-run-<uid>` in a shared temp dir).
pub const RUN_BASE_NAME: &str = "breadcrumb-run";

/// The state base's name under `XDG_STATE_HOME`.
pub const STATE_BASE_NAME: &str = "breadcrumb";

/// The iceoryx2 configuration file in the run base.
pub const IPC_CONFIG_NAME: &str = "iceoryx2.toml";

/// Names another iceoryx2 configuration file of this user's to join instead of the run
/// base's: a test harness gives its graphs the test's own domain this way (the file and its
/// root path must be private all the same).
pub const IPC_CONFIG_ENV: &str = "BREADCRUMB_IPC_CONFIG";

/// The largest iceoryx2 configuration file read (it is a few lines).
const IPC_CONFIG_MAX_BYTES: u64 = 64 * 1024;

/// A directory that is not private, or could not be made.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{path}: {why}; refusing to use it{hint}")]
pub struct PrivateDirError {
    /// The directory.
    pub path: String,
    /// What is wrong with it.
    pub why: String,
    /// What the operator can do, with its leading separator.
    hint: &'static str,
}

impl PrivateDirError {
    fn new(path: &Path, why: impl Into<String>) -> Self {
        Self {
            path: path.display().to_string(),
            why: why.into(),
            hint: " (remove it if it is not yours, or point XDG_RUNTIME_DIR / XDG_STATE_HOME at a directory of yours)",
        }
    }
}

/// This process's effective user id.
#[must_use]
pub fn uid() -> u32 {
    rustix::process::geteuid().as_raw()
}

/// The run base (see the module's documentation), made private if missing.
///
/// # Errors
/// [`PrivateDirError`] naming the directory that is not private or could not be made.
pub fn run_base() -> Result<PathBuf, PrivateDirError> {
    let (parent, name) = match std::env::var_os("XDG_RUNTIME_DIR")
        .map(PathBuf::from)
        .filter(|p| p.is_absolute())
    {
        Some(runtime) => (runtime, RUN_BASE_NAME.to_owned()),
        None => (std::env::temp_dir(), format!("{RUN_BASE_NAME}-{}", uid())),
    };
    ensure_private_dir(&parent, Path::new(&name))
}

/// The state base (see the module's documentation), made private if missing.
///
/// # Errors
/// [`PrivateDirError`] when neither `XDG_STATE_HOME` nor `HOME` is an absolute path, or naming
/// the directory that is not private or could not be made.
pub fn state_base() -> Result<PathBuf, PrivateDirError> {
    let absolute = |var: &str| {
        std::env::var_os(var)
            .map(PathBuf::from)
            .filter(|p| p.is_absolute())
    };
    let parent = absolute("XDG_STATE_HOME")
        .or_else(|| absolute("HOME").map(|home| home.join(".local").join("state")))
        .ok_or_else(|| {
            PrivateDirError::new(
                Path::new("$XDG_STATE_HOME"),
                "neither XDG_STATE_HOME nor HOME is an absolute path",
            )
        })?;
    // The parents (`~/.local/state`) are the user's ordinary directories: made if missing,
    // with the user's umask, and not held to the private rule.
    std::fs::create_dir_all(&parent)
        .map_err(|e| PrivateDirError::new(&parent, format!("cannot create it: {e}")))?;
    ensure_private_dir(&parent, Path::new(STATE_BASE_NAME))
}

/// `base/below`, every directory of `below` made with mode 0700 where missing and checked
/// where present: a directory (not a symlink), owned by this user, no access for group or
/// others. `base` itself (a login's runtime directory, `/tmp`) must be absolute, owned by this
/// user or root, and writable by others only if sticky (as `/tmp` is): otherwise whoever may
/// write in it could swap the directories below for links after they were checked.
///
/// # Errors
/// [`PrivateDirError`] naming the first directory that fails, or `below` with a `..`, a root
/// or an absolute part.
pub fn ensure_private_dir(base: &Path, below: &Path) -> Result<PathBuf, PrivateDirError> {
    check_base(base)?;
    let mut dir = base.to_path_buf();
    for part in below.components() {
        let std::path::Component::Normal(part) = part else {
            return Err(PrivateDirError::new(
                &base.join(below),
                "only plain names may follow the base directory",
            ));
        };
        dir.push(part);
        match std::fs::DirBuilder::new().mode(0o700).create(&dir) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
            Err(e) => {
                return Err(PrivateDirError::new(&dir, format!("cannot create it: {e}")));
            }
        }
        check_private_dir(&dir)?;
    }
    Ok(dir)
}

/// Whether `base` may hold private directories (see [`ensure_private_dir`]).
fn check_base(base: &Path) -> Result<(), PrivateDirError> {
    if !base.is_absolute() {
        return Err(PrivateDirError::new(base, "it is not an absolute path"));
    }
    let meta = std::fs::metadata(base)
        .map_err(|e| PrivateDirError::new(base, format!("cannot read it: {e}")))?;
    let (me, owner, mode) = (uid(), meta.uid(), meta.mode());
    if owner != me && owner != 0 {
        return Err(PrivateDirError::new(
            base,
            format!("it is owned by uid {owner}, neither this user (uid {me}) nor root"),
        ));
    }
    let sticky = mode & 0o1000 != 0;
    if mode & 0o022 != 0 && !(sticky && owner == 0) {
        return Err(PrivateDirError::new(
            base,
            format!(
                "its mode is {:04o}: others may write in it and it is not a sticky directory of root's",
                mode & 0o7777
            ),
        ));
    }
    Ok(())
}

/// Whether `dir` is a private directory of this user (see [`ensure_private_dir`]).
///
/// # Errors
/// [`PrivateDirError`] saying what is wrong.
pub fn check_private_dir(dir: &Path) -> Result<(), PrivateDirError> {
    let meta = std::fs::symlink_metadata(dir)
        .map_err(|e| PrivateDirError::new(dir, format!("cannot read it: {e}")))?;
    if meta.file_type().is_symlink() {
        return Err(PrivateDirError::new(dir, "it is a symbolic link"));
    }
    if !meta.is_dir() {
        return Err(PrivateDirError::new(dir, "it is not a directory"));
    }
    let me = uid();
    if meta.uid() != me {
        return Err(PrivateDirError::new(
            dir,
            format!(
                "it is owned by uid {}, not by this user (uid {me})",
                meta.uid()
            ),
        ));
    }
    let mode = meta.mode() & 0o7777;
    if mode & 0o077 != 0 {
        return Err(PrivateDirError::new(
            dir,
            format!("its mode is {mode:04o}: group or others may enter it (0700 expected)"),
        ));
    }
    Ok(())
}

/// The iceoryx2 configuration of every breadcrumb process of this user: iceoryx2's root path
/// inside the run base and a file prefix drawn once (see the module's documentation). Made on
/// first use in a process and cached.
///
/// # Errors
/// A line naming the directory or the configuration file at fault.
pub fn ipc_config() -> Result<&'static Config, String> {
    domain().map(|(config, _)| config)
}

/// The domain's configuration and the file it was read from, made once a process.
fn domain() -> Result<&'static (Config, PathBuf), String> {
    static DOMAIN: OnceLock<Result<(Config, PathBuf), String>> = OnceLock::new();
    DOMAIN
        .get_or_init(load_or_make_ipc_config)
        .as_ref()
        .map_err(Clone::clone)
}

/// The iceoryx2 configuration file of this user's graphs (`<run base>/iceoryx2.toml`), made if
/// missing: what a node written elsewhere (the Python bindings, `iox2`) loads to join them.
///
/// # Errors
/// As [`ipc_config`].
pub fn ipc_config_file() -> Result<PathBuf, String> {
    domain().map(|(_, file)| file.clone())
}

fn load_or_make_ipc_config() -> Result<(Config, PathBuf), String> {
    if let Some(file) = std::env::var_os(IPC_CONFIG_ENV).filter(|f| !f.is_empty()) {
        let file = PathBuf::from(file);
        return load_given_ipc_config(&file).map(|config| (config, file));
    }
    let base = run_base().map_err(|e| e.to_string())?;
    let root = ensure_private_dir(&base, Path::new("iceoryx2")).map_err(|e| e.to_string())?;
    let file = base.join(IPC_CONFIG_NAME);
    let text = match read_private_file(&file) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => make_ipc_config(&file, &root)?,
        Err(e) => return Err(format!("{}: {e}", file.display())),
    };
    let config: Config = toml::from_str(&text).map_err(|e| {
        format!(
            "{}: not an iceoryx2 configuration ({e}); remove it to have a new one made",
            file.display()
        )
    })?;
    let want = format!("{}/", root.display());
    if config.global.root_path().to_string() != want {
        return Err(format!(
            "{}: its root-path is {} rather than {want}; remove it to have a new one made",
            file.display(),
            config.global.root_path()
        ));
    }
    Ok((config, file))
}

/// The configuration of [`IPC_CONFIG_ENV`]: a private file whose root path is a private
/// directory.
fn load_given_ipc_config(file: &Path) -> Result<Config, String> {
    let named = |why: &dyn std::fmt::Display| format!("{IPC_CONFIG_ENV}={}: {why}", file.display());
    if !file.is_absolute() {
        return Err(named(&"not an absolute path"));
    }
    let text = read_private_file(file).map_err(|e| named(&e))?;
    let config: Config = toml::from_str(&text)
        .map_err(|e| named(&format!("not an iceoryx2 configuration ({e})")))?;
    let root = config.global.root_path().to_string();
    check_private_dir(Path::new(root.trim_end_matches('/'))).map_err(|e| named(&e))?;
    Ok(config)
}

/// Writes a new configuration file (exclusively: a sibling process that made one first wins,
/// and its file is read instead); its text.
fn make_ipc_config(file: &Path, root: &Path) -> Result<String, String> {
    let fail = |e: &dyn std::fmt::Display| format!("{}: cannot write it: {e}", file.display());
    let mut random = [0_u8; 6];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut random))
        .map_err(|e| fail(&format!("no random bytes from /dev/urandom: {e}")))?;
    let prefix: String = random.iter().map(|b| format!("{b:02x}")).collect();
    let text = format!(
        "# The iceoryx2 domain of this user's breadcrumb graphs (written once, read by every \
         node;\n# remove it while no graph runs to draw a new prefix).\n[global]\n\
         root-path = \"{}/\"\nprefix = \"bc{prefix}_\"\n",
        root.display()
    );
    let dir = file.parent().unwrap_or(Path::new("."));
    let mut temp = tempfile::NamedTempFile::new_in(dir).map_err(|e| fail(&e))?;
    temp.write_all(text.as_bytes()).map_err(|e| fail(&e))?;
    match temp.persist_noclobber(file) {
        Ok(_) => Ok(text),
        Err(e) if e.error.kind() == std::io::ErrorKind::AlreadyExists => {
            read_private_file(file).map_err(|e| format!("{}: {e}", file.display()))
        }
        Err(e) => Err(fail(&e.error)),
    }
}

/// Reads a small file of this user ([`crate::files::read_limited_if`]): a regular file owned by
/// this user that group and others cannot write.
fn read_private_file(path: &Path) -> std::io::Result<String> {
    crate::files::read_limited_if(path, IPC_CONFIG_MAX_BYTES, |meta| {
        let mode = meta.permissions().mode() & 0o7777;
        if meta.uid() != uid() || mode & 0o022 != 0 {
            return Err(format!(
                "owned by uid {} with mode {mode:04o}: not a private file of this user",
                meta.uid()
            ));
        }
        Ok(())
    })
}

/// Holds the domain's shared-memory segments to this user: any entry of `/dev/shm` under the
/// domain's prefix owned by another user is refused (the names are visible to everyone in
/// `/dev/shm`, so another user could make a segment of a service before it exists, or, after
/// a reboot that kept the run base, the domain's node counter), and the one segment iceoryx2
/// makes writable by everyone (the node counter) is narrowed to the owner. Called before and
/// after a node is made.
///
/// # Errors
/// A line naming the foreign segment and its owner.
pub fn hold_segments(config: &Config) -> Result<(), String> {
    let prefix = config.global.prefix.to_string();
    let Ok(entries) = std::fs::read_dir("/dev/shm") else {
        return Ok(()); // no POSIX shared memory directory: nothing to check
    };
    let me = uid();
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(name) = name.to_str() else { continue };
        if !name.starts_with(&prefix) {
            continue;
        }
        let path = entry.path();
        let Ok(meta) = std::fs::symlink_metadata(&path) else {
            continue; // gone meanwhile
        };
        if meta.uid() != me || !meta.is_file() {
            return Err(format!(
                "{}: a shared-memory segment of this user's iceoryx2 domain owned by uid {} (not by this user, uid {me}), or not a file: refusing the domain (remove it, or the domain's configuration {IPC_CONFIG_NAME} to draw a new prefix)",
                path.display(),
                meta.uid()
            ));
        }
        if meta.mode() & 0o077 != 0 {
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600))
                .map_err(|e| format!("{}: cannot make it private: {e}", path.display()))?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_new_directory_is_made_private() {
        let base = tempfile::tempdir().unwrap();
        let dir = ensure_private_dir(base.path(), Path::new("a/b")).unwrap();
        for d in [base.path().join("a"), dir.clone()] {
            let mode = std::fs::metadata(&d).unwrap().mode() & 0o777;
            assert_eq!(mode, 0o700, "{}", d.display());
        }
        // Present and private: accepted again.
        assert_eq!(
            ensure_private_dir(base.path(), Path::new("a/b")).unwrap(),
            dir
        );
    }

    #[test]
    fn a_wider_mode_or_a_symlink_is_refused_naming_the_directory() {
        let base = tempfile::tempdir().unwrap();
        let open = base.path().join("open");
        std::fs::create_dir(&open).unwrap();
        std::fs::set_permissions(&open, std::fs::Permissions::from_mode(0o777)).unwrap();
        let e = ensure_private_dir(base.path(), Path::new("open/ns")).unwrap_err();
        assert_eq!(e.path, open.display().to_string());
        assert!(e.to_string().contains("mode is 0777"), "{e}");
        assert!(
            !open.join("ns").exists(),
            "nothing is made below a refused directory"
        );

        let link = base.path().join("link");
        std::os::unix::fs::symlink(base.path(), &link).unwrap();
        let e = ensure_private_dir(base.path(), Path::new("link")).unwrap_err();
        assert!(e.to_string().contains("symbolic link"), "{e}");

        let e = ensure_private_dir(base.path(), Path::new("../x")).unwrap_err();
        assert!(e.to_string().contains("plain names"), "{e}");
    }
}
