//! The service graph as data: a TOML file naming the services, their binaries and arguments,
//! the ports of those that cannot describe themselves, the order they start in (`after`) and what
//! happens when one exits (`restart`).
//!
//! ```toml
//! namespace = "breadcrumb"          # optional; `breadcrumb up --namespace` overrides it
//! cpu_latency_us = 0                # optional: hold a CPU latency request while it runs
//! [defaults]                        # all optional, and each may be overridden per service
//! restart = "always"                # always | on-failure | never
//! backoff_initial_ms = 100
//! backoff_max_ms = 5000
//! ready_timeout_s = 30
//! stop_timeout_s = 3
//! [[service]]
//! name = "camera"
//! binary = "breadcrumb-camera"
//! args = ["--source", "sim", "--log", "{run_dir}/camera.log"]
//! after = ["sim"]                   # optional: derived from the data flow when left out
//! restart = "on-failure"
//! env = { RUST_LOG = "info" }
//! [[service]]
//! name = "driver"                   # a process that cannot describe itself: its ports here
//! binary = "./vehicle-driver.py"
//! ports = { outputs = ["vehicle/attitude"], inputs = ["vehicle/setpoint"] }
//! ```
//!
//! **Placeholders** in `args` and `env` ([`Placeholders`]): `{graph_dir}` the graph file's
//! directory, `{run_dir}` the namespace's run directory (what lives as long as the graph runs:
//! logs, files one service hands another), `{state_dir}` its state directory (what must survive
//! a reboot: the marker map's store, the mission's progress). Both are private to the user
//! ([`breadcrumb_interfaces::private`]).
//!
//! **A graph file is code**: it names programs that `breadcrumb up` runs as its user (and that
//! `breadcrumb graph check` runs once with `--describe`). Run only graph files you would run as
//! scripts (`docs/security.md`).
//!
//! **Ports.** A service on the node runtime describes its own ports: the supervisor runs
//! `BINARY ARGS --describe` ([`crate::flow`]). A service that cannot (a shell stand-in, a driver
//! from elsewhere, a node in another language) declares them instead, as topic names of the
//! registry: `ports = { inputs = [...], outputs = [...], servers = [...], clients = [...] }`
//! (each list optional; `ports = {}` is a service with no ports). A service whose ports are
//! declared is never asked to describe itself. `optional_inputs = ["TOPIC", ...]` names inputs
//! the service works without, so that nobody producing them in this graph is not a problem (the
//! detector reads the marker map only as a hint).
//!
//! **`after`.** A service starts once every service named in its `after` is ready. Left out,
//! `after` is derived from the data flow ([`crate::flow`] says how); `after = []` starts the
//! service without waiting. A written `after` that contradicts the flow is refused.
//!
//! **`extends`.** `extends = "base.toml"` (relative to the file) starts from another graph
//! file: its services in its order, then this file's. A `[[service]]` here whose `name` is one of
//! the base's changes that service: each field it gives replaces the base's (`args` as a whole),
//! the others stay. Any other `[[service]]` is added. `namespace` and `cpu_latency_us` given here
//! replace the base's; `[defaults]` is merged field by field, this file's winning, and applies to
//! the base's services too. A base may extend another; a cycle is refused. Relative binaries and
//! `{graph_dir}` are always relative to the file given to `breadcrumb` (the last in the chain).
//!
//! [`Graph::load`] parses and validates the whole file (and what it extends) before anything is
//! started: unknown fields, bad names, unknown or cyclic dependencies and binaries that do not
//! resolve to an executable file are all refused, each with an error naming the file and what is
//! wrong. The checks that need every service's ports are [`crate::flow`]'s.

use std::collections::{BTreeMap, HashMap};
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};

use breadcrumb_interfaces::Namespace;
use serde::Deserialize;

/// Placeholder in `args` and `env` values for the directory of the graph file.
pub const GRAPH_DIR_PLACEHOLDER: &str = "{graph_dir}";
/// Placeholder in `args` and `env` values for the namespace's run directory (what lives as long
/// as the graph runs: logs, files one service hands another).
pub const RUN_DIR_PLACEHOLDER: &str = "{run_dir}";
/// Placeholder in `args` and `env` values for the namespace's state directory (what must survive
/// a reboot: the marker map's store, the mission's progress).
pub const STATE_DIR_PLACEHOLDER: &str = "{state_dir}";

/// The directories the placeholders of a service's `args` and `env` stand for.
#[derive(Debug, Clone, Copy)]
pub struct Placeholders<'a> {
    /// `{graph_dir}`: the graph file's directory.
    pub graph_dir: &'a Path,
    /// `{run_dir}`: the namespace's run directory.
    pub run_dir: &'a Path,
    /// `{state_dir}`: the namespace's state directory.
    pub state_dir: &'a Path,
}

impl Placeholders<'_> {
    /// `text` with every placeholder replaced.
    #[must_use]
    pub fn expand(&self, text: &str) -> String {
        text.replace(GRAPH_DIR_PLACEHOLDER, &self.graph_dir.to_string_lossy())
            .replace(RUN_DIR_PLACEHOLDER, &self.run_dir.to_string_lossy())
            .replace(STATE_DIR_PLACEHOLDER, &self.state_dir.to_string_lossy())
    }
}

/// The largest graph file read (the shipped ones are under 3 KB).
pub const MAX_GRAPH_FILE_BYTES: u64 = 1024 * 1024;

/// Longest service name, bytes: well inside iceoryx2's node name limit, with room for a suffix.
const MAX_NAME_LEN: usize = 64;

/// What the supervisor does when a service exits on its own.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// Restart on every exit, clean or not.
    Always,
    /// Restart on a non-zero exit status or a signal; a clean exit (status 0) stays stopped.
    OnFailure,
    /// Never restart: a crash leaves the service failed.
    Never,
}

impl RestartPolicy {
    /// Whether an exit (clean: status 0) calls for a restart.
    #[must_use]
    pub fn restarts_after(self, clean_exit: bool) -> bool {
        match self {
            RestartPolicy::Always => true,
            RestartPolicy::OnFailure => !clean_exit,
            RestartPolicy::Never => false,
        }
    }
}

/// One service of a validated graph.
#[derive(Debug, Clone, PartialEq)]
pub struct ServiceSpec {
    /// Unique name: letters, digits, `-` and `_` (also the service's iceoryx2 node name).
    pub name: String,
    /// The executable, resolved to an absolute path of an existing executable file.
    pub binary: PathBuf,
    /// The binary as written in the graph file, for messages.
    pub binary_as_written: String,
    /// Arguments, with the placeholders ([`Placeholders`]) not yet expanded
    /// (the run directory depends on the namespace, known only at start).
    pub args: Vec<String>,
    /// Services that must be ready before this one starts: as written, or, when the file leaves
    /// `after` out, none until [`crate::flow::Flow::start_after`] derives them.
    pub after: Vec<String>,
    /// Whether the file wrote `after` (else it is derived from the data flow).
    pub after_written: bool,
    /// The ports the graph file declares for a binary that cannot describe itself; `None`: the
    /// binary describes them (`--describe`).
    pub ports: Option<DeclaredPorts>,
    /// Inputs the service works without: nobody producing them is not a problem.
    pub optional_inputs: Vec<String>,
    /// Extra environment, values with the same placeholders as `args`.
    pub env: BTreeMap<String, String>,
    /// What happens when the service exits.
    pub restart: RestartPolicy,
    /// First delay before a restart, milliseconds; doubled on each further crash in a row.
    pub backoff_initial_ms: u64,
    /// Longest delay before a restart, milliseconds.
    pub backoff_max_ms: u64,
    /// How long the service may take to print its ready line, seconds.
    pub ready_timeout_s: f64,
    /// How long the service may take to exit after SIGTERM before it is killed, seconds.
    pub stop_timeout_s: f64,
}

impl ServiceSpec {
    /// The arguments with the placeholders expanded.
    #[must_use]
    pub fn expanded_args(&self, dirs: &Placeholders<'_>) -> Vec<String> {
        self.args.iter().map(|a| dirs.expand(a)).collect()
    }

    /// The extra environment with the placeholders expanded.
    #[must_use]
    pub fn expanded_env(&self, dirs: &Placeholders<'_>) -> Vec<(String, String)> {
        self.env
            .iter()
            .map(|(k, v)| (k.clone(), dirs.expand(v)))
            .collect()
    }
}

/// A service's ports as the graph file declares them (`ports = { inputs = [...], ... }`): topic
/// names of the registry ([`breadcrumb_interfaces::registry`]).
#[derive(Debug, Clone, PartialEq, Eq, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeclaredPorts {
    /// Topics it subscribes to.
    #[serde(default)]
    pub inputs: Vec<String>,
    /// Topics it publishes.
    #[serde(default)]
    pub outputs: Vec<String>,
    /// Request topics it answers.
    #[serde(default)]
    pub servers: Vec<String>,
    /// Request topics it asks.
    #[serde(default)]
    pub clients: Vec<String>,
}

/// The variable carrying a service's log filter (the node runtime reads it): set by a service's
/// `log = "..."` in the graph file and by `breadcrumb up --log SERVICE=FILTER`.
pub const LOG_ENV: &str = "BREADCRUMB_LOG";

/// A validated graph: its services in start order (every service after the ones it names in
/// `after`; otherwise in file order).
#[derive(Debug, Clone, PartialEq)]
pub struct Graph {
    /// The graph file.
    pub path: PathBuf,
    /// Absolute directory of the graph file (`{graph_dir}`).
    pub dir: PathBuf,
    /// The file's namespace, if it names one.
    pub namespace: Option<Namespace>,
    /// The CPU wake-up latency the supervisor asks the kernel for while the graph runs,
    /// microseconds ([`breadcrumb_node::cpu::CpuLatencyRequest`]; 0: idle CPUs poll).
    /// Unset: the machine idles as it is configured to.
    pub cpu_latency_us: Option<u32>,
    /// The services in start order.
    pub services: Vec<ServiceSpec>,
}

/// A graph file that cannot be used; every variant names the file.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum GraphError {
    /// The file cannot be read.
    #[error("{path}: cannot read the graph file: {detail}")]
    Read {
        /// The graph file.
        path: String,
        /// The operating system's error.
        detail: String,
    },
    /// Not TOML, or a top-level field that is unknown or has the wrong type.
    #[error("{path}{}: {message}", line.map(|l| format!(":{l}")).unwrap_or_default())]
    Syntax {
        /// The graph file.
        path: String,
        /// 1-based line of the error, when known.
        line: Option<usize>,
        /// The parser's message (it names the field).
        message: String,
    },
    /// A `[[service]]` table with an unknown, missing or mistyped field.
    #[error("{path}: service {service}: {message}")]
    ServiceField {
        /// The graph file.
        path: String,
        /// The service's name, or `#N` (1-based) when it has none.
        service: String,
        /// The parser's message (it names the field).
        message: String,
    },
    /// A field's value is out of range.
    #[error("{path}: {context}: invalid value for '{field}': {why}")]
    Value {
        /// The graph file.
        path: String,
        /// `defaults` or `service NAME`.
        context: String,
        /// The field.
        field: &'static str,
        /// What is wrong.
        why: String,
    },
    /// No `[[service]]` at all.
    #[error("{path}: the graph has no [[service]]")]
    Empty {
        /// The graph file.
        path: String,
    },
    /// A service name that is empty or not a valid node name.
    #[error(
        "{path}: invalid service name {name:?}: use 1 to {MAX_NAME_LEN} letters, digits, '-' and '_'"
    )]
    InvalidName {
        /// The graph file.
        path: String,
        /// The name.
        name: String,
    },
    /// Two services with one name.
    #[error("{path}: two services are named {name:?}")]
    DuplicateName {
        /// The graph file.
        path: String,
        /// The name.
        name: String,
    },
    /// The namespace is not a valid iceoryx2 service name prefix.
    #[error("{path}: invalid value for 'namespace': {detail}")]
    Namespace {
        /// The graph file.
        path: String,
        /// Why.
        detail: String,
    },
    /// `after` names a service the graph does not have.
    #[error("{path}: service {service}: 'after' names unknown service {after:?}")]
    UnknownDependency {
        /// The graph file.
        path: String,
        /// The service whose `after` is wrong.
        service: String,
        /// The unknown name.
        after: String,
    },
    /// `extends` names a file that cannot be read.
    #[error("{path}: extends {extends:?}: {detail}")]
    Extends {
        /// The file that extends it.
        path: String,
        /// The file as written.
        extends: String,
        /// Why it cannot be read.
        detail: String,
    },
    /// A chain of `extends` that comes back to a file already in it.
    #[error("{path}: include cycle: {}", cycle.join(" -> "))]
    IncludeCycle {
        /// The graph file given.
        path: String,
        /// The files of the cycle, the first repeated at the end.
        cycle: Vec<String>,
    },
    /// The `after` relation has a cycle.
    #[error("{path}: dependency cycle: {}", cycle.join(" -> "))]
    Cycle {
        /// The graph file.
        path: String,
        /// The services of the cycle, the first repeated at the end.
        cycle: Vec<String>,
    },
    /// A binary that does not resolve to an executable file.
    #[error("{path}: service {service}: binary {binary:?} {problem} (looked {looked_in})")]
    Binary {
        /// The graph file.
        path: String,
        /// The service.
        service: String,
        /// The binary as written.
        binary: String,
        /// `not found` or `is not an executable file`.
        problem: &'static str,
        /// Where it was looked for.
        looked_in: String,
    },
}

/// Where a bare binary name (no `/`) is looked for: the directory of the running `breadcrumb`
/// executable first (the services are built beside it), then `PATH`.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct BinarySearch {
    /// Directories, searched in order.
    pub dirs: Vec<PathBuf>,
}

impl BinarySearch {
    /// The running executable's directory, then the directories of `PATH`.
    #[must_use]
    pub fn from_env() -> Self {
        let mut dirs = Vec::new();
        if let Some(dir) = std::env::current_exe()
            .ok()
            .and_then(|exe| exe.parent().map(Path::to_path_buf))
        {
            dirs.push(dir);
        }
        if let Some(path) = std::env::var_os("PATH") {
            dirs.extend(std::env::split_paths(&path).filter(|d| !d.as_os_str().is_empty()));
        }
        Self { dirs }
    }
}

/// The `[defaults]` table and the per-service overrides share these fields.
#[derive(Debug, Clone, Copy, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct Timing {
    restart: Option<RestartPolicy>,
    backoff_initial_ms: Option<u64>,
    backoff_max_ms: Option<u64>,
    ready_timeout_s: Option<f64>,
    stop_timeout_s: Option<f64>,
}

impl Timing {
    /// These fields, else `base`'s.
    fn or(self, base: Self) -> Self {
        Self {
            restart: self.restart.or(base.restart),
            backoff_initial_ms: self.backoff_initial_ms.or(base.backoff_initial_ms),
            backoff_max_ms: self.backoff_max_ms.or(base.backoff_max_ms),
            ready_timeout_s: self.ready_timeout_s.or(base.ready_timeout_s),
            stop_timeout_s: self.stop_timeout_s.or(base.stop_timeout_s),
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct GraphFile {
    /// The graph file this one starts from, relative to it.
    extends: Option<String>,
    namespace: Option<String>,
    cpu_latency_us: Option<u32>,
    #[serde(default)]
    defaults: Timing,
    // Tables first, so that an error inside one names its service rather than only a line.
    #[serde(default)]
    service: Vec<toml::Table>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ServiceFile {
    name: String,
    binary: String,
    #[serde(default)]
    args: Vec<String>,
    /// Left out: derived from the data flow.
    after: Option<Vec<String>>,
    ports: Option<DeclaredPorts>,
    #[serde(default)]
    optional_inputs: Vec<String>,
    #[serde(default)]
    env: BTreeMap<String, String>,
    /// The service's log filter (`BREADCRUMB_LOG`, `tracing`'s `EnvFilter` syntax).
    log: Option<String>,
    restart: Option<RestartPolicy>,
    backoff_initial_ms: Option<u64>,
    backoff_max_ms: Option<u64>,
    ready_timeout_s: Option<f64>,
    stop_timeout_s: Option<f64>,
}

/// The timing and restart fields of a service, its own or else the defaults' or else these.
#[derive(Debug, Clone, Copy)]
struct Resolved {
    restart: RestartPolicy,
    backoff_initial_ms: u64,
    backoff_max_ms: u64,
    ready_timeout_s: f64,
    stop_timeout_s: f64,
}

const BUILTIN: Resolved = Resolved {
    restart: RestartPolicy::Always,
    backoff_initial_ms: 100,
    backoff_max_ms: 5000,
    ready_timeout_s: 30.0,
    stop_timeout_s: 3.0,
};

/// Longest accepted timeout, seconds (a day): beyond it a typo is likelier than intent.
const MAX_TIMEOUT_S: f64 = 86_400.0;

impl Resolved {
    fn over(self, t: &Timing) -> Self {
        Self {
            restart: t.restart.unwrap_or(self.restart),
            backoff_initial_ms: t.backoff_initial_ms.unwrap_or(self.backoff_initial_ms),
            backoff_max_ms: t.backoff_max_ms.unwrap_or(self.backoff_max_ms),
            ready_timeout_s: t.ready_timeout_s.unwrap_or(self.ready_timeout_s),
            stop_timeout_s: t.stop_timeout_s.unwrap_or(self.stop_timeout_s),
        }
    }

    fn check(&self, path: &str, context: &str) -> Result<(), GraphError> {
        let bad = |field: &'static str, why: String| GraphError::Value {
            path: path.to_owned(),
            context: context.to_owned(),
            field,
            why,
        };
        for (field, v) in [
            ("ready_timeout_s", self.ready_timeout_s),
            ("stop_timeout_s", self.stop_timeout_s),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= MAX_TIMEOUT_S) {
                return Err(bad(
                    field,
                    format!("must be > 0 and <= {MAX_TIMEOUT_S} seconds, got {v}"),
                ));
            }
        }
        let max_ms = (MAX_TIMEOUT_S * 1000.0) as u64;
        if self.backoff_max_ms > max_ms {
            return Err(bad(
                "backoff_max_ms",
                format!("must be <= {max_ms}, got {}", self.backoff_max_ms),
            ));
        }
        if self.backoff_initial_ms > self.backoff_max_ms {
            return Err(bad(
                "backoff_initial_ms",
                format!(
                    "{} exceeds backoff_max_ms {}",
                    self.backoff_initial_ms, self.backoff_max_ms
                ),
            ));
        }
        Ok(())
    }
}

/// 1-based line of byte `offset` in `text`.
fn line_of(text: &str, offset: usize) -> usize {
    text.as_bytes()
        .iter()
        .take(offset)
        .filter(|&&b| b == b'\n')
        .count()
        + 1
}

fn valid_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= MAX_NAME_LEN
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
}

fn is_executable_file(path: &Path) -> bool {
    path.metadata()
        .is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
}

/// Resolves a service's binary: absolute as is; with a `/` relative to the graph's directory;
/// else looked up in `search`.
fn resolve_binary(
    binary: &str,
    graph_dir: &Path,
    search: &BinarySearch,
) -> Result<PathBuf, (&'static str, String)> {
    const NOT_EXECUTABLE: &str = "is not an executable file";
    if binary.is_empty() {
        return Err(("is empty", "nowhere".to_owned()));
    }
    if binary.contains('/') {
        let path = graph_dir.join(binary);
        return if is_executable_file(&path) {
            Ok(path)
        } else if path.exists() {
            Err((NOT_EXECUTABLE, format!("at {}", path.display())))
        } else {
            Err(("not found", format!("at {}", path.display())))
        };
    }
    let mut found_not_executable = None;
    for dir in &search.dirs {
        let path = dir.join(binary);
        if is_executable_file(&path) {
            return Ok(path);
        }
        if found_not_executable.is_none() && path.exists() {
            found_not_executable = Some(path);
        }
    }
    let dirs: Vec<String> = search
        .dirs
        .iter()
        .map(|d| d.display().to_string())
        .collect();
    let looked_in = if dirs.is_empty() {
        "nowhere: no executable directory and no PATH".to_owned()
    } else {
        format!("in {}", dirs.join(":"))
    };
    match found_not_executable {
        Some(path) => Err((
            NOT_EXECUTABLE,
            format!("{looked_in}; found {}", path.display()),
        )),
        None => Err(("not found", looked_in)),
    }
}

/// How an embedded graph file's path is shown, before its name.
const EMBEDDED_PREFIX: &str = "built-in ";

/// Where a graph file and the files it extends are read from.
#[derive(Debug, Clone, Copy)]
enum Files<'a> {
    /// The file system; `extends` is relative to the extending file.
    Disk,
    /// Graph files compiled into the program (name, text); `extends` is one of their names.
    Embedded(&'a [(&'a str, &'a str)]),
}

impl Files<'_> {
    /// The path of the file `extends` names, from the file at `from`.
    fn resolve(self, from: &Path, extends: &str) -> PathBuf {
        match self {
            Files::Disk => from.parent().unwrap_or(Path::new("")).join(extends),
            Files::Embedded(_) => PathBuf::from(format!("{EMBEDDED_PREFIX}{extends}")),
        }
    }

    /// The file's identity in a chain of `extends` (two spellings of one file are one).
    fn key(self, path: &Path) -> PathBuf {
        match self {
            Files::Disk => path
                .canonicalize()
                .or_else(|_| std::path::absolute(path))
                .unwrap_or_else(|_| path.to_path_buf()),
            Files::Embedded(_) => path.to_path_buf(),
        }
    }

    fn read(self, path: &Path) -> Result<String, String> {
        match self {
            // A graph file is a few kilobytes; a path such as /dev/zero is not a file.
            Files::Disk => breadcrumb_node::files::read_limited(path, MAX_GRAPH_FILE_BYTES)
                .map_err(|e| e.to_string()),
            Files::Embedded(files) => {
                let name = path
                    .to_str()
                    .and_then(|p| p.strip_prefix(EMBEDDED_PREFIX))
                    .unwrap_or_default();
                files
                    .iter()
                    .find(|(n, _)| *n == name)
                    .map(|(_, text)| (*text).to_owned())
                    .ok_or_else(|| format!("no built-in graph file {name:?}"))
            }
        }
    }
}

/// The graph file `text`, read from `path`, over the files it extends: one file. `chain` holds
/// the files on the way here (their key and how they are shown), the given one first.
fn merged_file(
    text: &str,
    path: &Path,
    files: Files<'_>,
    chain: &mut Vec<(PathBuf, String)>,
) -> Result<GraphFile, GraphError> {
    let shown = path.display().to_string();
    let mut file: GraphFile = toml::from_str(text).map_err(|e| GraphError::Syntax {
        path: shown.clone(),
        line: e.span().map(|s| line_of(text, s.start)),
        message: e.message().trim().replace('\n', " "),
    })?;
    let Some(extends) = file.extends.take() else {
        return Ok(file);
    };
    let base_path = files.resolve(path, &extends);
    let key = files.key(&base_path);
    if let Some(at) = chain.iter().position(|(k, _)| *k == key) {
        let mut cycle: Vec<String> = chain[at..].iter().map(|(_, s)| s.clone()).collect();
        cycle.push(chain[at].1.clone());
        return Err(GraphError::IncludeCycle {
            path: chain[0].1.clone(),
            cycle,
        });
    }
    let base_text = files
        .read(&base_path)
        .map_err(|detail| GraphError::Extends {
            path: shown,
            extends,
            detail,
        })?;
    chain.push((key, base_path.display().to_string()));
    let base = merged_file(&base_text, &base_path, files, chain)?;
    Ok(merge(base, file))
}

fn table_name(table: &toml::Table) -> Option<&str> {
    table.get("name").and_then(toml::Value::as_str)
}

/// `child` over the graph file it extends, `base`: a base service that `child` names takes the
/// fields `child` gives it; the other services of `child` are added after the base's.
fn merge(mut base: GraphFile, child: GraphFile) -> GraphFile {
    let mut changed: Vec<String> = Vec::new();
    for table in child.service {
        let name = table_name(&table).map(str::to_owned);
        // A second table of one name in `child` is added, so that it is refused as a duplicate.
        let at = name
            .as_ref()
            .filter(|n| !changed.contains(n))
            .and_then(|n| {
                base.service
                    .iter()
                    .position(|t| table_name(t) == Some(n.as_str()))
            });
        match (at, name) {
            (Some(at), Some(name)) => {
                base.service[at].extend(table);
                changed.push(name);
            }
            _ => base.service.push(table),
        }
    }
    GraphFile {
        extends: None,
        namespace: child.namespace.or(base.namespace),
        cpu_latency_us: child.cpu_latency_us.or(base.cpu_latency_us),
        defaults: child.defaults.or(base.defaults),
        service: base.service,
    }
}

/// Services in start order (Kahn's algorithm, ties in file order), or the first cycle found.
fn start_order(services: &[ServiceFile]) -> Result<Vec<usize>, Vec<String>> {
    let index: HashMap<&str, usize> = services
        .iter()
        .enumerate()
        .map(|(i, s)| (s.name.as_str(), i))
        .collect();
    let deps: Vec<Vec<usize>> = services
        .iter()
        .map(|s| {
            let mut d: Vec<usize> = s
                .after
                .iter()
                .flatten()
                .map(|a| index[a.as_str()])
                .collect();
            d.sort_unstable();
            d.dedup();
            d
        })
        .collect();
    let mut placed = vec![false; services.len()];
    let mut order = Vec::with_capacity(services.len());
    while order.len() < services.len() {
        let next = (0..services.len()).find(|&i| !placed[i] && deps[i].iter().all(|&d| placed[d]));
        match next {
            Some(i) => {
                placed[i] = true;
                order.push(i);
            }
            None => return Err(find_cycle(services, &deps, &placed)),
        }
    }
    Ok(order)
}

/// A cycle among the services not yet placed: each of them waits on another one not placed,
/// so walking `after` from any of them must come back to a service already visited.
fn find_cycle(services: &[ServiceFile], deps: &[Vec<usize>], placed: &[bool]) -> Vec<String> {
    let Some(start) = (0..services.len()).find(|&i| !placed[i]) else {
        return Vec::new();
    };
    let mut path = vec![start];
    let mut at = start;
    loop {
        let Some(&next) = deps[at].iter().find(|&&d| !placed[d]) else {
            // Cannot happen: `at` was not placed because a dependency is not placed.
            return path.iter().map(|&i| services[i].name.clone()).collect();
        };
        if let Some(pos) = path.iter().position(|&p| p == next) {
            let mut cycle: Vec<String> = path[pos..]
                .iter()
                .map(|&i| services[i].name.clone())
                .collect();
            cycle.push(services[next].name.clone());
            return cycle;
        }
        path.push(next);
        at = next;
    }
}

impl Graph {
    /// Reads and validates the graph file at `path`; bare binary names are looked up by
    /// [`BinarySearch::from_env`].
    ///
    /// # Errors
    /// [`GraphError`] naming the file and what is wrong.
    pub fn load(path: &Path) -> Result<Self, GraphError> {
        let text =
            breadcrumb_node::files::read_limited(path, MAX_GRAPH_FILE_BYTES).map_err(|e| {
                GraphError::Read {
                    path: path.display().to_string(),
                    detail: e.to_string(),
                }
            })?;
        Self::parse(&text, path, &BinarySearch::from_env())
    }

    /// Validates the graph file `text`, read from `path` (binaries, `{graph_dir}` and `extends`
    /// are relative to its directory; the files it extends are read from disk).
    ///
    /// # Errors
    /// [`GraphError`] naming the file and what is wrong.
    pub fn parse(text: &str, path: &Path, search: &BinarySearch) -> Result<Self, GraphError> {
        let dir = path
            .parent()
            .map(|p| {
                if p.as_os_str().is_empty() {
                    Path::new(".")
                } else {
                    p
                }
            })
            .unwrap_or(Path::new("."));
        let dir = std::path::absolute(dir).unwrap_or_else(|_| dir.to_path_buf());
        Self::parse_from(text, path, dir, search, Files::Disk)
    }

    /// The graph file `name` of `files` (name, text), graph files compiled into the program, shown
    /// as `built-in NAME`; `extends` names another of `files`. `{graph_dir}` and relative
    /// binaries are relative to the working directory.
    ///
    /// ```
    /// use breadcrumb_runtime::graph::{BinarySearch, Graph};
    ///
    /// let files = [
    ///     ("base.toml", "[[service]]\nname = \"a\"\nbinary = \"/bin/sh\"\nargs = [\"-c\", \"x\"]\n"),
    ///     ("more.toml", "extends = \"base.toml\"\n[[service]]\nname = \"a\"\nargs = [\"-c\", \"y\"]\n"),
    /// ];
    /// let graph = Graph::embedded("more.toml", &files, &BinarySearch::default()).unwrap();
    /// assert_eq!(graph.path.display().to_string(), "built-in more.toml");
    /// assert_eq!(graph.services[0].args, ["-c", "y"]);
    /// ```
    ///
    /// # Errors
    /// [`GraphError`] naming the file and what is wrong.
    pub fn embedded(
        name: &str,
        files: &[(&str, &str)],
        search: &BinarySearch,
    ) -> Result<Self, GraphError> {
        let path = PathBuf::from(format!("{EMBEDDED_PREFIX}{name}"));
        let embedded = Files::Embedded(files);
        let text = embedded.read(&path).map_err(|detail| GraphError::Read {
            path: path.display().to_string(),
            detail,
        })?;
        let dir = std::path::absolute(".").unwrap_or_else(|_| PathBuf::from("."));
        Self::parse_from(&text, &path, dir, search, embedded)
    }

    fn parse_from(
        text: &str,
        path: &Path,
        dir: PathBuf,
        search: &BinarySearch,
        files: Files<'_>,
    ) -> Result<Self, GraphError> {
        let shown = path.display().to_string();
        let mut chain = vec![(files.key(path), shown.clone())];
        let file = merged_file(text, path, files, &mut chain)?;
        let namespace = file
            .namespace
            .as_deref()
            .map(Namespace::new)
            .transpose()
            .map_err(|e| GraphError::Namespace {
                path: shown.clone(),
                detail: e.to_string(),
            })?;
        if let Some(us) = file.cpu_latency_us
            && i32::try_from(us).is_err()
        {
            return Err(GraphError::Value {
                path: shown,
                context: "the graph".to_owned(),
                field: "cpu_latency_us",
                why: format!("must be at most {} microseconds, got {us}", i32::MAX),
            });
        }
        let defaults = BUILTIN.over(&file.defaults);
        defaults.check(&shown, "defaults")?;

        let mut services = Vec::with_capacity(file.service.len());
        for (i, table) in file.service.into_iter().enumerate() {
            let label = table
                .get("name")
                .and_then(toml::Value::as_str)
                .map_or_else(|| format!("#{}", i + 1), str::to_owned);
            let service: ServiceFile =
                toml::Value::Table(table)
                    .try_into()
                    .map_err(|e: toml::de::Error| GraphError::ServiceField {
                        path: shown.clone(),
                        service: label,
                        message: e.message().trim().replace('\n', " "),
                    })?;
            services.push(service);
        }
        if services.is_empty() {
            return Err(GraphError::Empty { path: shown });
        }
        for (i, s) in services.iter().enumerate() {
            if !valid_name(&s.name) {
                return Err(GraphError::InvalidName {
                    path: shown,
                    name: s.name.clone(),
                });
            }
            if services[..i].iter().any(|o| o.name == s.name) {
                return Err(GraphError::DuplicateName {
                    path: shown,
                    name: s.name.clone(),
                });
            }
        }
        for s in &services {
            if let Some(unknown) = s
                .after
                .iter()
                .flatten()
                .find(|a| !services.iter().any(|o| &o.name == *a))
            {
                return Err(GraphError::UnknownDependency {
                    path: shown,
                    service: s.name.clone(),
                    after: unknown.clone(),
                });
            }
        }
        let order = start_order(&services).map_err(|cycle| GraphError::Cycle {
            path: shown.clone(),
            cycle,
        })?;

        let mut slots: Vec<Option<ServiceFile>> = services.into_iter().map(Some).collect();
        let mut specs = Vec::with_capacity(slots.len());
        for i in order {
            let Some(s) = slots[i].take() else {
                continue;
            };
            let resolved = defaults.over(&Timing {
                restart: s.restart,
                backoff_initial_ms: s.backoff_initial_ms,
                backoff_max_ms: s.backoff_max_ms,
                ready_timeout_s: s.ready_timeout_s,
                stop_timeout_s: s.stop_timeout_s,
            });
            resolved.check(&shown, &format!("service {}", s.name))?;
            let binary = resolve_binary(&s.binary, &dir, search).map_err(|(problem, looked)| {
                GraphError::Binary {
                    path: shown.clone(),
                    service: s.name.clone(),
                    binary: s.binary.clone(),
                    problem,
                    looked_in: looked,
                }
            })?;
            let after_written = s.after.is_some();
            let mut after = s.after.unwrap_or_default();
            after.sort();
            after.dedup();
            let mut env = s.env;
            if let Some(filter) = s.log {
                env.insert(LOG_ENV.to_owned(), filter);
            }
            specs.push(ServiceSpec {
                name: s.name,
                binary,
                binary_as_written: s.binary,
                args: s.args,
                after,
                after_written,
                ports: s.ports,
                optional_inputs: s.optional_inputs,
                env,
                restart: resolved.restart,
                backoff_initial_ms: resolved.backoff_initial_ms,
                backoff_max_ms: resolved.backoff_max_ms,
                ready_timeout_s: resolved.ready_timeout_s,
                stop_timeout_s: resolved.stop_timeout_s,
            });
        }
        Ok(Self {
            path: path.to_path_buf(),
            dir,
            namespace,
            cpu_latency_us: file.cpu_latency_us,
            services: specs,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn search() -> BinarySearch {
        BinarySearch {
            dirs: vec![PathBuf::from("/bin"), PathBuf::from("/usr/bin")],
        }
    }

    impl Graph {
        fn service(&self, name: &str) -> Option<&ServiceSpec> {
            self.services.iter().find(|s| s.name == name)
        }
    }

    fn parse(text: &str) -> Result<Graph, GraphError> {
        Graph::parse(text, Path::new("/tmp/g/graph.toml"), &search())
    }

    fn err(text: &str) -> String {
        parse(text).unwrap_err().to_string()
    }

    const TWO: &str = r#"
namespace = "test-ns"
[defaults]
restart = "on-failure"
backoff_initial_ms = 50
[[service]]
name = "b"
binary = "sh"
args = ["-c", "echo {graph_dir} {run_dir} {state_dir}"]
after = ["a"]
env = { X = "{run_dir}/x", Y = "{state_dir}/y" }
ready_timeout_s = 2
[[service]]
name = "a"
binary = "/bin/sh"
restart = "never"
"#;

    #[test]
    fn a_cpu_latency_request_is_read_and_one_the_kernel_cannot_take_refused() {
        let one = "[[service]]\nname = \"a\"\nbinary = \"sh\"\n";
        assert_eq!(parse(one).unwrap().cpu_latency_us, None);
        let g = parse(&format!("cpu_latency_us = 0\n{one}")).unwrap();
        assert_eq!(g.cpu_latency_us, Some(0));
        let e = err(&format!("cpu_latency_us = 4000000000\n{one}"));
        assert!(
            e.contains("cpu_latency_us") && e.contains("4000000000"),
            "{e}"
        );
        let e = err(&format!("cpu_latency_us = -1\n{one}"));
        // serde names the line, not the field: the line is where the field is.
        assert!(e.contains("graph.toml:1:") && e.contains("-1"), "{e}");
    }

    #[test]
    fn a_valid_graph_is_ordered_by_its_dependencies_with_defaults_applied() {
        let g = parse(TWO).unwrap();
        assert_eq!(g.namespace.as_ref().map(Namespace::as_str), Some("test-ns"));
        assert_eq!(g.dir, PathBuf::from("/tmp/g"));
        let names: Vec<&str> = g.services.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["a", "b"]);
        let a = g.service("a").unwrap();
        let b = g.service("b").unwrap();
        assert_eq!(a.restart, RestartPolicy::Never);
        assert_eq!(b.restart, RestartPolicy::OnFailure);
        assert_eq!(b.backoff_initial_ms, 50);
        assert_eq!(b.backoff_max_ms, 5000);
        assert!((b.ready_timeout_s - 2.0).abs() < 1e-12);
        assert!((a.ready_timeout_s - 30.0).abs() < 1e-12);
        assert!(b.binary.is_absolute() && b.binary.ends_with("sh"));
        let dirs = Placeholders {
            graph_dir: Path::new("/g"),
            run_dir: Path::new("/r"),
            state_dir: Path::new("/s"),
        };
        assert_eq!(b.expanded_args(&dirs), ["-c", "echo /g /r /s"]);
        assert_eq!(
            b.expanded_env(&dirs),
            [
                ("X".to_owned(), "/r/x".to_owned()),
                ("Y".to_owned(), "/s/y".to_owned())
            ]
        );
    }

    #[test]
    fn file_order_is_kept_where_dependencies_allow() {
        let g = parse(
            r#"
[[service]]
name = "z"
binary = "sh"
[[service]]
name = "y"
binary = "sh"
after = ["x"]
[[service]]
name = "x"
binary = "sh"
"#,
        )
        .unwrap();
        let names: Vec<&str> = g.services.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["z", "x", "y"]);
    }

    #[test]
    fn a_cycle_is_named() {
        let e = err(r#"
[[service]]
name = "a"
binary = "sh"
after = ["b"]
[[service]]
name = "b"
binary = "sh"
after = ["a"]
[[service]]
name = "c"
binary = "sh"
"#);
        assert!(e.contains("dependency cycle: a -> b -> a"), "{e}");
        assert!(e.starts_with("/tmp/g/graph.toml: "), "{e}");
        let e = err("[[service]]\nname = \"s\"\nbinary = \"sh\"\nafter = [\"s\"]\n");
        assert!(e.contains("dependency cycle: s -> s"), "{e}");
    }

    #[test]
    fn a_cycle_behind_a_chain_is_named_without_the_chain() {
        let e = err(r#"
[[service]]
name = "head"
binary = "sh"
after = ["p"]
[[service]]
name = "p"
binary = "sh"
after = ["q"]
[[service]]
name = "q"
binary = "sh"
after = ["p"]
"#);
        assert!(e.contains("dependency cycle: p -> q -> p"), "{e}");
    }

    #[test]
    fn unknown_fields_are_named_with_their_service() {
        let e = err("[[service]]\nname = \"cam\"\nbinary = \"sh\"\nbogus = 1\n");
        assert!(e.contains("service cam") && e.contains("bogus"), "{e}");
        let e = err("colour = 1\n[[service]]\nname = \"cam\"\nbinary = \"sh\"\n");
        assert!(e.contains("colour") && e.contains("graph.toml:1"), "{e}");
        let e =
            err("[defaults]\nretsart = \"always\"\n[[service]]\nname = \"a\"\nbinary = \"sh\"\n");
        assert!(e.contains("retsart"), "{e}");
        let e = err("[[service]]\nname = \"cam\"\n");
        assert!(e.contains("service cam") && e.contains("binary"), "{e}");
        let e = err("[[service]]\nbinary = \"sh\"\n");
        assert!(e.contains("service #1") && e.contains("name"), "{e}");
        let e = err("[[service]]\nname = \"a\"\nbinary = \"sh\"\nrestart = \"sometimes\"\n");
        assert!(e.contains("service a") && e.contains("sometimes"), "{e}");
        assert!(!e.contains('\n'), "one line: {e:?}");
    }

    #[test]
    fn bad_names_and_dependencies_are_refused() {
        assert!(err("").contains("no [[service]]"));
        let e = err("[[service]]\nname = \"\"\nbinary = \"sh\"\n");
        assert!(e.contains("invalid service name \"\""), "{e}");
        let e = err("[[service]]\nname = \"a b\"\nbinary = \"sh\"\n");
        assert!(e.contains("invalid service name \"a b\""), "{e}");
        let e = err(
            "[[service]]\nname = \"a\"\nbinary = \"sh\"\n[[service]]\nname = \"a\"\nbinary = \"sh\"\n",
        );
        assert!(e.contains("two services are named \"a\""), "{e}");
        let e = err("[[service]]\nname = \"a\"\nbinary = \"sh\"\nafter = [\"ghost\"]\n");
        assert!(e.contains("service a") && e.contains("\"ghost\""), "{e}");
        let e = err("namespace = \"/x\"\n[[service]]\nname = \"a\"\nbinary = \"sh\"\n");
        assert!(e.contains("namespace"), "{e}");
    }

    #[test]
    fn bad_timings_are_refused() {
        let e =
            err("[defaults]\nready_timeout_s = 0\n[[service]]\nname = \"a\"\nbinary = \"sh\"\n");
        assert!(
            e.contains("defaults") && e.contains("ready_timeout_s"),
            "{e}"
        );
        let e = err("[[service]]\nname = \"a\"\nbinary = \"sh\"\nstop_timeout_s = -1.0\n");
        assert!(
            e.contains("service a") && e.contains("stop_timeout_s"),
            "{e}"
        );
        let e = err(
            "[[service]]\nname = \"a\"\nbinary = \"sh\"\nbackoff_initial_ms = 10\nbackoff_max_ms = 5\n",
        );
        assert!(e.contains("backoff_initial_ms"), "{e}");
    }

    #[test]
    fn a_missing_binary_is_named_with_where_it_was_looked_for() {
        let e = err("[[service]]\nname = \"cam\"\nbinary = \"no-such-binary-xyz\"\n");
        assert!(
            e.contains("service cam")
                && e.contains("\"no-such-binary-xyz\" not found")
                && e.contains("/bin:/usr/bin"),
            "{e}"
        );
        let e = err("[[service]]\nname = \"cam\"\nbinary = \"bin/cam\"\n");
        assert!(
            e.contains("not found") && e.contains("/tmp/g/bin/cam"),
            "{e}"
        );
    }

    #[test]
    fn binaries_resolve_relative_to_the_graph_and_must_be_executable() {
        let dir = tempfile::tempdir().unwrap();
        let graph = dir.path().join("graph.toml");
        let script = dir.path().join("svc.sh");
        std::fs::write(&script, "#!/bin/sh\n").unwrap();
        let text = "[[service]]\nname = \"s\"\nbinary = \"./svc.sh\"\n";
        let e = Graph::parse(text, &graph, &search())
            .unwrap_err()
            .to_string();
        assert!(e.contains("is not an executable file"), "{e}");
        std::fs::set_permissions(&script, std::fs::Permissions::from_mode(0o755)).unwrap();
        let g = Graph::parse(text, &graph, &search()).unwrap();
        assert_eq!(g.services[0].binary, dir.path().join("./svc.sh"));
        // A bare name is looked up in the search directories, in order.
        let search_here = BinarySearch {
            dirs: vec![dir.path().to_path_buf()],
        };
        let g = Graph::parse(
            "[[service]]\nname = \"s\"\nbinary = \"svc.sh\"\n",
            &graph,
            &search_here,
        )
        .unwrap();
        assert_eq!(g.services[0].binary, dir.path().join("svc.sh"));
    }

    /// Writes `files` (name, text) into a temporary directory; the directory.
    fn files(files: &[(&str, &str)]) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        for (name, text) in files {
            std::fs::write(dir.path().join(name), text).unwrap();
        }
        dir
    }

    const BASE: &str = r#"
namespace = "base-ns"
[defaults]
restart = "on-failure"
stop_timeout_s = 2
[[service]]
name = "sim"
binary = "sh"
args = ["-c", "sim"]
[[service]]
name = "camera"
binary = "sh"
args = ["-c", "camera"]
after = ["sim"]
"#;

    #[test]
    fn an_extending_file_changes_services_by_name_and_adds_others() {
        let dir = files(&[
            ("base.toml", BASE),
            (
                "more.toml",
                r#"
extends = "base.toml"
[defaults]
stop_timeout_s = 5
[[service]]
name = "sim"
args = ["-c", "other world"]
[[service]]
name = "mission"
binary = "sh"
ports = { inputs = ["fusion/pose"] }
"#,
            ),
        ]);
        let g = Graph::parse(
            &std::fs::read_to_string(dir.path().join("more.toml")).unwrap(),
            &dir.path().join("more.toml"),
            &search(),
        )
        .unwrap();
        let names: Vec<&str> = g.services.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["sim", "camera", "mission"]);
        let sim = g.service("sim").unwrap();
        assert_eq!(sim.args, ["-c", "other world"]);
        assert!(sim.binary.ends_with("sh"), "the base's binary stays");
        assert_eq!(g.service("camera").unwrap().after, ["sim"]);
        assert!(g.service("camera").unwrap().after_written);
        assert!(!sim.after_written);
        // The base's namespace and restart default, the extending file's stop timeout.
        assert_eq!(g.namespace.as_ref().map(Namespace::as_str), Some("base-ns"));
        assert!(
            g.services
                .iter()
                .all(|s| s.restart == RestartPolicy::OnFailure)
        );
        assert!(
            g.services
                .iter()
                .all(|s| (s.stop_timeout_s - 5.0).abs() < 1e-12)
        );
        let mission = g.service("mission").unwrap();
        assert_eq!(
            mission.ports.as_ref().map(|p| p.inputs.clone()),
            Some(vec!["fusion/pose".to_owned()])
        );
    }

    #[test]
    fn an_include_cycle_and_a_missing_base_are_named() {
        let dir = files(&[
            ("a.toml", "extends = \"b.toml\"\n"),
            ("b.toml", "extends = \"a.toml\"\n"),
            ("self.toml", "extends = \"self.toml\"\n"),
            ("lost.toml", "extends = \"nowhere.toml\"\n"),
        ]);
        let load = |name: &str| Graph::load(&dir.path().join(name)).unwrap_err().to_string();
        let (a, b) = (dir.path().join("a.toml"), dir.path().join("b.toml"));
        assert_eq!(
            load("a.toml"),
            format!(
                "{}: include cycle: {} -> {} -> {}",
                a.display(),
                a.display(),
                b.display(),
                a.display()
            )
        );
        assert!(
            load("self.toml").contains("include cycle"),
            "{}",
            load("self.toml")
        );
        let e = load("lost.toml");
        assert!(
            e.contains("extends \"nowhere.toml\"") && e.contains("cannot read"),
            "{e}"
        );
    }

    #[test]
    fn built_in_files_extend_each_other_by_name() {
        let more = "extends = \"base.toml\"\n[[service]]\nname = \"sim\"\nargs = []\n";
        let g = Graph::embedded(
            "more.toml",
            &[("base.toml", BASE), ("more.toml", more)],
            &search(),
        )
        .unwrap();
        assert_eq!(g.path, PathBuf::from("built-in more.toml"));
        assert!(g.service("sim").unwrap().args.is_empty());
        let e = Graph::embedded("more.toml", &[("more.toml", more)], &search())
            .unwrap_err()
            .to_string();
        assert!(e.contains("no built-in graph file \"base.toml\""), "{e}");
    }

    #[test]
    fn after_left_out_is_not_written_after_empty_is() {
        let g = parse(
            "[[service]]\nname = \"a\"\nbinary = \"sh\"\n[[service]]\nname = \"b\"\nbinary = \"sh\"\nafter = []\noptional_inputs = [\"bookkeeping/marker_map\"]\n",
        )
        .unwrap();
        assert!(!g.service("a").unwrap().after_written);
        let b = g.service("b").unwrap();
        assert!(b.after_written && b.after.is_empty());
        assert_eq!(b.optional_inputs, ["bookkeeping/marker_map"]);
        let e = err("[[service]]\nname = \"a\"\nbinary = \"sh\"\nports = { input = [] }\n");
        assert!(e.contains("service a") && e.contains("input"), "{e}");
    }

    #[test]
    fn restart_policies() {
        assert!(RestartPolicy::Always.restarts_after(true));
        assert!(!RestartPolicy::OnFailure.restarts_after(true));
        assert!(RestartPolicy::OnFailure.restarts_after(false));
        assert!(!RestartPolicy::Never.restarts_after(false));
    }
}
