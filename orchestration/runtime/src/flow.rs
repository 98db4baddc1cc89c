//! The data flow of a graph: every service's ports, the checks made on them before anything
//! starts, the start order derived from them, and a drawing of them (Graphviz).
//!
//! **Ports.** A service whose graph entry declares no `ports` is asked for them: the supervisor
//! runs `BINARY ARGS --describe`, its arguments and `env` expanded with `{run_dir}` a fresh
//! temporary directory (the describe must not need the run's files), without the graph's
//! namespace. The node runtime's answer is one JSON object `{"service", "inputs", "outputs",
//! "servers", "clients"}`, each a list of `{"topic", "type_name"}`, and exit 0. A describe that
//! exits otherwise, prints something else, or takes longer than the service's `ready_timeout_s`
//! is a problem naming the service and its binary.
//!
//! **Edges.** Service Y *feeds* service X when X subscribes to a topic Y publishes, or X asks a
//! request topic Y serves (a client waits on its server). X *depends on* Y when a chain of such
//! edges leads from Y to X.
//!
//! **Checks** ([`Flow::problems`]; each problem names the service and the topic):
//! - every port's topic is in the registry ([`breadcrumb_interfaces::registry`]), used as its kind
//!   says (inputs and outputs publish-subscribe, servers and clients request-response), with the
//!   registry's type name where the service described it;
//! - an input that no service publishes, unless the service lists it in `optional_inputs` or
//!   it is fed from outside the graph ([`FROM_OUTSIDE`], the operator's commands); a
//!   client of a request topic that no service serves;
//! - more publishers of a topic than its QoS allows (`max_publishers`: one for most, many for
//!   the health topic), more than [`REQUEST_MAX_SERVERS`] server of a request topic, more
//!   subscribers or clients than allowed;
//! - a written `after` that contradicts the flow: A is `after` B although B consumes something
//!   A produces (reads a topic A publishes, or asks one A serves) and A does not depend on B,
//!   directly or through others: A would wait for its own consumer. In a cycle either order is
//!   allowed; where B does not consume A's topics, `after` may say what the flow cannot (A reads
//!   a file B writes, as bookkeeping reads the simulator's initial map);
//! - an `optional_inputs` entry that is not one of the service's inputs.
//!
//! **Derived `after`** ([`Flow::start_after`]). A service whose entry leaves `after` out starts
//! after each service that feeds it, except one in a cycle with it that comes later in the
//! graph's order (the file's, each service moved after its written `after`s): in a cycle, that
//! order is the start order, so the simulator, listed first, does not wait for the mission whose
//! setpoints it follows. Written `after`s win: a derived edge that would close a cycle with them
//! and the derived edges before it (services in the graph's order, each one's feeders in that
//! order) is left out. The services then start in the graph's order, each after its `after`s.
//!
//! ```
//! use breadcrumb_runtime::flow::{Flow, Port, PortKind, ServicePorts};
//!
//! let flow = Flow::new(vec![
//!     ServicePorts::declared("camera", &[(PortKind::Output, "camera/frames")]),
//!     ServicePorts::declared("detector", &[(PortKind::Input, "camera/frames")]),
//! ]);
//! let dot = flow.dot("example");
//! assert!(dot.contains("\"camera\" -> \"camera/frames\""));
//! assert!(dot.contains("\"camera/frames\" -> \"detector\""));
//! ```

use std::collections::{BTreeMap, VecDeque};
use std::fmt::Write as _;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use breadcrumb_interfaces::process::NAMESPACE_ENV;
use breadcrumb_interfaces::registry::{TopicInfo, TopicKind, registry};
use breadcrumb_interfaces::topics::{REQUEST_MAX_CLIENTS, REQUEST_MAX_SERVERS};
use serde_json::Value;

use crate::graph::{DeclaredPorts, Graph, Placeholders, ServiceSpec};

/// The argument that asks a service on the node runtime for its ports.
pub const DESCRIBE_FLAG: &str = "--describe";

/// Lines of a failed describe's standard error kept for its message.
const STDERR_TAIL_LINES: usize = 5;

/// What a port does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum PortKind {
    /// Subscribes to a publish-subscribe topic.
    Input,
    /// Publishes on a publish-subscribe topic.
    Output,
    /// Answers a request topic.
    Server,
    /// Asks a request topic.
    Client,
}

impl PortKind {
    /// Every kind, in the order `--describe` lists them.
    pub const ALL: [Self; 4] = [Self::Input, Self::Output, Self::Server, Self::Client];

    /// The key of its list in `--describe`'s JSON and in a graph file's `ports`.
    #[must_use]
    pub const fn key(self) -> &'static str {
        match self {
            Self::Input => "inputs",
            Self::Output => "outputs",
            Self::Server => "servers",
            Self::Client => "clients",
        }
    }

    /// The kind of port in a message (`input`, `client of`, ...).
    #[must_use]
    pub const fn label(self) -> &'static str {
        match self {
            Self::Input => "input",
            Self::Output => "output",
            Self::Server => "server of",
            Self::Client => "client of",
        }
    }

    fn is_request(self) -> bool {
        matches!(self, Self::Server | Self::Client)
    }
}

/// One port of a service.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Port {
    /// What it does.
    pub kind: PortKind,
    /// The topic inside the namespace.
    pub topic: String,
    /// The payload's versioned type name, when the service described it.
    pub type_name: Option<String>,
}

/// Where a service's ports came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PortSource {
    /// The binary's `--describe`.
    Described,
    /// The graph file's `ports`.
    Declared,
}

/// A service's ports.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServicePorts {
    /// The service's name in the graph.
    pub service: String,
    /// Its ports.
    pub ports: Vec<Port>,
    /// Where they came from.
    pub source: PortSource,
    /// Inputs it works without (the graph file's `optional_inputs`).
    pub optional_inputs: Vec<String>,
}

impl ServicePorts {
    /// Ports declared by hand: (kind, topic) pairs, no type names.
    #[must_use]
    pub fn declared(service: &str, ports: &[(PortKind, &str)]) -> Self {
        Self {
            service: service.to_owned(),
            ports: ports
                .iter()
                .map(|&(kind, topic)| Port {
                    kind,
                    topic: topic.to_owned(),
                    type_name: None,
                })
                .collect(),
            source: PortSource::Declared,
            optional_inputs: Vec::new(),
        }
    }

    /// The ports a graph file declares.
    #[must_use]
    pub fn from_declared(service: &str, declared: &DeclaredPorts) -> Self {
        let lists = [
            (PortKind::Input, &declared.inputs),
            (PortKind::Output, &declared.outputs),
            (PortKind::Server, &declared.servers),
            (PortKind::Client, &declared.clients),
        ];
        let ports = lists
            .iter()
            .flat_map(|(kind, topics)| {
                topics.iter().map(|t| Port {
                    kind: *kind,
                    topic: t.clone(),
                    type_name: None,
                })
            })
            .collect();
        Self {
            service: service.to_owned(),
            ports,
            source: PortSource::Declared,
            optional_inputs: Vec::new(),
        }
    }

    /// The ports of a `--describe` answer (`text`, its standard output).
    ///
    /// # Errors
    /// What is wrong with the answer, as a phrase.
    pub fn from_description(service: &str, text: &str) -> Result<Self, String> {
        let v: Value = serde_json::from_str(text.trim()).map_err(|e| {
            let shown: String = text.trim().chars().take(80).collect();
            format!("printed no JSON description ({e}): {shown:?}")
        })?;
        let mut ports = Vec::new();
        for kind in PortKind::ALL {
            let list = v
                .get(kind.key())
                .and_then(Value::as_array)
                .ok_or_else(|| format!("printed a description without a {:?} list", kind.key()))?;
            for p in list {
                let topic = p.get("topic").and_then(Value::as_str).ok_or_else(|| {
                    format!("printed a description with a port without a topic: {p}")
                })?;
                ports.push(Port {
                    kind,
                    topic: topic.to_owned(),
                    type_name: p
                        .get("type_name")
                        .and_then(Value::as_str)
                        .map(str::to_owned),
                });
            }
        }
        Ok(Self {
            service: service.to_owned(),
            ports,
            source: PortSource::Described,
            optional_inputs: Vec::new(),
        })
    }

    /// The topics of its ports of `kind`.
    pub fn topics(&self, kind: PortKind) -> impl Iterator<Item = &str> {
        self.ports
            .iter()
            .filter(move |p| p.kind == kind)
            .map(|p| p.topic.as_str())
    }

    fn has(&self, kind: PortKind, topic: &str) -> bool {
        self.topics(kind).any(|t| t == topic)
    }
}

/// Topics fed from outside the graph by design: the operator's commands (`breadcrumb mission
/// pause|resume|abort`). An input on one is never unfed.
pub const FROM_OUTSIDE: [&str; 1] = [breadcrumb_interfaces::topics::MISSION_CONTROL.name];

/// Something wrong with a graph's flow; each names the service or the topic, and both where
/// there are both.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Problem {
    /// `BINARY ARGS --describe` did not give the ports.
    #[error("service {service}: {binary} {DESCRIBE_FLAG} {detail}")]
    Describe {
        /// The service.
        service: String,
        /// The binary as written in the graph file.
        binary: String,
        /// What went wrong (`exited with exit status 1: ...`).
        detail: String,
    },
    /// A port's topic is not in the registry.
    #[error("service {service}: {} {topic}: no such topic in the registry", kind.label())]
    UnknownTopic {
        /// The service.
        service: String,
        /// The port's kind.
        kind: PortKind,
        /// The topic.
        topic: String,
    },
    /// A port whose kind the topic does not have (an input on a request topic, say).
    #[error("service {service}: {} {topic}: the topic is {}", kind.label(), topic_kind.name())]
    WrongKind {
        /// The service.
        service: String,
        /// The port's kind.
        kind: PortKind,
        /// The topic.
        topic: String,
        /// The topic's kind in the registry.
        topic_kind: TopicKind,
    },
    /// A described port's type is not the registry's.
    #[error("service {service}: {} {topic}: type {described}, the registry's is {registered}", kind.label())]
    TypeMismatch {
        /// The service.
        service: String,
        /// The port's kind.
        kind: PortKind,
        /// The topic.
        topic: String,
        /// The type the service described.
        described: String,
        /// The registry's.
        registered: String,
    },
    /// An input that no service of the graph publishes.
    #[error("service {service}: input {topic}: no service of the graph publishes it")]
    Unfed {
        /// The service.
        service: String,
        /// The topic.
        topic: String,
    },
    /// A client of a request topic that no service of the graph serves.
    #[error("service {service}: client of {topic}: no service of the graph serves it")]
    NoServer {
        /// The service.
        service: String,
        /// The topic.
        topic: String,
    },
    /// More ports of one role on a topic than it allows.
    #[error("topic {topic}: {} {role} ({}), it allows {max}", services.len(), services.join(", "))]
    TooMany {
        /// The topic.
        topic: String,
        /// `publishers`, `subscribers`, `servers` or `clients`.
        role: &'static str,
        /// The services in that role.
        services: Vec<String>,
        /// How many the topic allows.
        max: usize,
    },
    /// A written `after` against the flow.
    #[error(
        "service {service}: after {after:?} contradicts the flow: {after} consumes {service}'s {topic} and {service} depends on nothing of {after}'s"
    )]
    AfterContradicts {
        /// The service whose `after` it is.
        service: String,
        /// The service it names.
        after: String,
        /// A topic `service` produces (publishes or serves) that `after` consumes.
        topic: String,
    },
    /// An `optional_inputs` entry that is not an input.
    #[error("service {service}: optional input {topic} is not one of its inputs")]
    OptionalNotInput {
        /// The service.
        service: String,
        /// The topic.
        topic: String,
    },
}

/// The ports of every service of a graph, in the graph's order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Flow {
    /// Each service's ports.
    pub services: Vec<ServicePorts>,
}

/// One `--describe` under way.
struct Describing {
    index: usize,
    child: Child,
    stdout: std::thread::JoinHandle<String>,
    stderr: std::thread::JoinHandle<String>,
    deadline: Instant,
}

/// How a process ended: `exit status 1`, `signal 9`.
fn exit_text(status: std::process::ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt as _;
    match (status.code(), status.signal()) {
        (Some(code), _) => format!("exit status {code}"),
        (None, Some(signal)) => format!("signal {signal}"),
        (None, None) => status.to_string(),
    }
}

fn read_all(mut pipe: impl std::io::Read + Send + 'static) -> std::thread::JoinHandle<String> {
    std::thread::spawn(move || {
        let mut bytes = Vec::new();
        let _ = pipe.read_to_end(&mut bytes);
        String::from_utf8_lossy(&bytes).into_owned()
    })
}

/// `text` without terminal escape sequences, its last lines joined on one line.
fn tail(text: &str) -> String {
    let mut plain = String::with_capacity(text.len());
    let mut chars = text.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            // CSI: ESC [ parameters final-byte.
            if chars.next() == Some('[') {
                for c in chars.by_ref() {
                    if ('@'..='~').contains(&c) {
                        break;
                    }
                }
            }
        } else {
            plain.push(c);
        }
    }
    let lines: Vec<&str> = plain
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect();
    lines[lines.len().saturating_sub(STDERR_TAIL_LINES)..].join(" | ")
}

impl Flow {
    /// A flow from ports given by hand (tests, tools).
    #[must_use]
    pub fn new(services: Vec<ServicePorts>) -> Self {
        Self { services }
    }

    /// Every service's ports: the graph file's where it declares them, else the binary's
    /// answer to `--describe` (every binary asked at once, each given its `ready_timeout_s`).
    ///
    /// # Errors
    /// A [`Problem::Describe`] for each service that did not answer.
    pub fn of(graph: &Graph) -> Result<Self, Vec<Problem>> {
        let run_dir = tempfile::Builder::new()
            .prefix("breadcrumb-describe-")
            .tempdir()
            .map_err(|e| {
                graph
                    .services
                    .iter()
                    .filter(|s| s.ports.is_none())
                    .map(|s| describe_problem(s, format!("needs a temporary run directory: {e}")))
                    .collect::<Vec<_>>()
            })?;
        let mut found: Vec<Option<ServicePorts>> = vec![None; graph.services.len()];
        let mut problems = Vec::new();
        let mut running = Vec::new();
        for (index, spec) in graph.services.iter().enumerate() {
            if let Some(declared) = &spec.ports {
                found[index] = Some(ServicePorts::from_declared(&spec.name, declared));
                continue;
            }
            match start_describe(graph, spec, run_dir.path()) {
                Ok((child, stdout, stderr)) => running.push(Describing {
                    index,
                    child,
                    stdout,
                    stderr,
                    deadline: Instant::now() + Duration::from_secs_f64(spec.ready_timeout_s),
                }),
                Err(detail) => problems.push(describe_problem(spec, detail)),
            }
        }
        for mut d in running {
            let spec = &graph.services[d.index];
            let status = loop {
                match d.child.try_wait() {
                    Ok(Some(status)) => break Ok(status),
                    Ok(None) if Instant::now() < d.deadline => {
                        std::thread::sleep(Duration::from_millis(5));
                    }
                    Ok(None) => {
                        let _ = d.child.kill();
                        let _ = d.child.wait();
                        break Err(format!(
                            "gave no answer within {} s (ready_timeout_s)",
                            spec.ready_timeout_s
                        ));
                    }
                    Err(e) => break Err(format!("cannot be waited for: {e}")),
                }
            };
            let stdout = d.stdout.join().unwrap_or_default();
            let stderr = d.stderr.join().unwrap_or_default();
            let answer = status.and_then(|status| {
                if status.success() {
                    ServicePorts::from_description(&spec.name, &stdout)
                } else {
                    let why = tail(&stderr);
                    let status = exit_text(status);
                    Err(if why.is_empty() {
                        format!("exited with {status}")
                    } else {
                        format!("exited with {status}: {why}")
                    })
                }
            });
            match answer {
                Ok(ports) => found[d.index] = Some(ports),
                Err(detail) => problems.push(describe_problem(spec, detail)),
            }
        }
        if !problems.is_empty() {
            return Err(problems);
        }
        let services = found
            .into_iter()
            .zip(&graph.services)
            .map(|(ports, spec)| {
                let mut ports = ports.unwrap_or_else(|| ServicePorts::declared(&spec.name, &[]));
                ports.optional_inputs.clone_from(&spec.optional_inputs);
                ports
            })
            .collect();
        Ok(Self { services })
    }

    fn index(&self, service: &str) -> Option<usize> {
        self.services.iter().position(|s| s.service == service)
    }

    /// The services with a port of `kind` on `topic`.
    fn with(&self, kind: PortKind, topic: &str) -> Vec<usize> {
        (0..self.services.len())
            .filter(|&i| self.services[i].has(kind, topic))
            .collect()
    }

    /// How many topics the ports name.
    #[must_use]
    pub fn topic_count(&self) -> usize {
        self.topics().len()
    }

    /// Every topic some port names, sorted.
    fn topics(&self) -> Vec<&str> {
        let mut topics: Vec<&str> = self
            .services
            .iter()
            .flat_map(|s| s.ports.iter().map(|p| p.topic.as_str()))
            .collect();
        topics.sort_unstable();
        topics.dedup();
        topics
    }

    /// For each service, the services that feed it (in the flow's order) with the first topic
    /// through which each does.
    fn feeders(&self) -> Vec<Vec<(usize, String)>> {
        self.services
            .iter()
            .enumerate()
            .map(|(x, s)| {
                let mut fed: BTreeMap<usize, String> = BTreeMap::new();
                for p in &s.ports {
                    let from = match p.kind {
                        PortKind::Input => PortKind::Output,
                        PortKind::Client => PortKind::Server,
                        PortKind::Output | PortKind::Server => continue,
                    };
                    for y in self.with(from, &p.topic) {
                        if y != x {
                            fed.entry(y).or_insert_with(|| p.topic.clone());
                        }
                    }
                }
                fed.into_iter().collect()
            })
            .collect()
    }

    /// `reach[y][x]`: x depends on y (a chain of feeding edges leads from y to x).
    fn reach(&self) -> Vec<Vec<bool>> {
        let feeders = self.feeders();
        let n = self.services.len();
        let mut fed_by_me: Vec<Vec<usize>> = vec![Vec::new(); n];
        for (x, f) in feeders.iter().enumerate() {
            for (y, _) in f {
                fed_by_me[*y].push(x);
            }
        }
        (0..n)
            .map(|from| {
                let mut seen = vec![false; n];
                let mut queue: VecDeque<usize> = fed_by_me[from].iter().copied().collect();
                while let Some(x) = queue.pop_front() {
                    if !seen[x] {
                        seen[x] = true;
                        queue.extend(fed_by_me[x].iter().copied());
                    }
                }
                seen
            })
            .collect()
    }

    /// Everything wrong with the flow of `graph` (whose services are this flow's, in its order),
    /// in a stable order: ports first, then topics, then `after`s.
    #[must_use]
    pub fn problems(&self, graph: &Graph) -> Vec<Problem> {
        let registry = registry();
        let mut problems = Vec::new();
        for s in &self.services {
            for p in &s.ports {
                if let Some(problem) = port_problem(&registry, s, p) {
                    problems.push(problem);
                }
            }
            for topic in &s.optional_inputs {
                if !s.has(PortKind::Input, topic) {
                    problems.push(Problem::OptionalNotInput {
                        service: s.service.clone(),
                        topic: topic.clone(),
                    });
                }
            }
        }
        for s in &self.services {
            for p in &s.ports {
                let unfed = match p.kind {
                    PortKind::Input => {
                        self.with(PortKind::Output, &p.topic).is_empty()
                            && !s.optional_inputs.contains(&p.topic)
                            && !FROM_OUTSIDE.contains(&p.topic.as_str())
                    }
                    PortKind::Client => self.with(PortKind::Server, &p.topic).is_empty(),
                    PortKind::Output | PortKind::Server => false,
                };
                if !unfed {
                    continue;
                }
                let (service, topic) = (s.service.clone(), p.topic.clone());
                problems.push(if p.kind == PortKind::Input {
                    Problem::Unfed { service, topic }
                } else {
                    Problem::NoServer { service, topic }
                });
            }
        }
        for topic in self.topics() {
            let Some(info) = registry.iter().find(|t| t.name == topic) else {
                continue;
            };
            let limits: [(PortKind, &'static str, usize); 2] = match info.qos {
                Some(q) => [
                    (PortKind::Output, "publishers", q.max_publishers),
                    (PortKind::Input, "subscribers", q.max_subscribers),
                ],
                None => [
                    (PortKind::Server, "servers", REQUEST_MAX_SERVERS),
                    (PortKind::Client, "clients", REQUEST_MAX_CLIENTS),
                ],
            };
            for (kind, role, max) in limits {
                let with = self.with(kind, topic);
                if with.len() > max {
                    problems.push(Problem::TooMany {
                        topic: topic.to_owned(),
                        role,
                        services: with
                            .iter()
                            .map(|&i| self.services[i].service.clone())
                            .collect(),
                        max,
                    });
                }
            }
        }
        let reach = self.reach();
        let feeders = self.feeders();
        for spec in graph.services.iter().filter(|s| s.after_written) {
            let Some(a) = self.index(&spec.name) else {
                continue;
            };
            for after in &spec.after {
                let Some(b) = self.index(after) else {
                    continue;
                };
                let fed = feeders[b].iter().find(|(y, _)| *y == a);
                if let Some((_, topic)) = fed
                    && !reach[b][a]
                {
                    problems.push(Problem::AfterContradicts {
                        service: spec.name.clone(),
                        after: after.clone(),
                        topic: topic.clone(),
                    });
                }
            }
        }
        problems
    }

    /// Each service's `after` (in `graph`'s order, whose services are this flow's): the written
    /// one, or, where the file leaves it out, the one derived from the flow (see the module's
    /// documentation). Sorted names.
    #[must_use]
    pub fn start_after(&self, graph: &Graph) -> Vec<Vec<String>> {
        let n = graph.services.len();
        let position = |name: &str| graph.services.iter().position(|s| s.name == name);
        // waits[x]: the services x starts after, as indices of `graph.services`.
        let mut waits: Vec<Vec<usize>> = graph
            .services
            .iter()
            .map(|s| s.after.iter().filter_map(|a| position(a)).collect())
            .collect();
        let reach = self.reach();
        let feeders = self.feeders();
        for x in 0..n {
            let spec = &graph.services[x];
            if spec.after_written {
                continue;
            }
            let Some(fx) = self.index(&spec.name) else {
                continue;
            };
            for (fy, _) in &feeders[fx] {
                let Some(y) = position(&self.services[*fy].service) else {
                    continue;
                };
                let in_cycle = reach[fx][*fy] && reach[*fy][fx];
                if (in_cycle && y > x) || waits[x].contains(&y) || waits_on(&waits, y, x) {
                    continue;
                }
                waits[x].push(y);
            }
        }
        waits
            .iter()
            .map(|w| {
                let mut names: Vec<String> =
                    w.iter().map(|&i| graph.services[i].name.clone()).collect();
                names.sort();
                names.dedup();
                names
            })
            .collect()
    }

    /// The flow as a Graphviz `digraph` named `title`: services as boxes, topics as ellipses
    /// (request topics dashed), edges publisher -> topic -> subscriber and client -> topic ->
    /// server. A topic whose name is also a service's is drawn as `topic:NAME`.
    #[must_use]
    pub fn dot(&self, title: &str) -> String {
        let quote = |s: &str| format!("\"{}\"", s.replace('\\', "\\\\").replace('"', "\\\""));
        let topic_id = |t: &str| {
            if self.services.iter().any(|s| s.service == t) {
                quote(&format!("topic:{t}"))
            } else {
                quote(t)
            }
        };
        let registry = registry();
        let is_request = |t: &str| {
            registry.iter().find(|i| i.name == t).map_or_else(
                || {
                    self.services
                        .iter()
                        .flat_map(|s| &s.ports)
                        .any(|p| p.topic == t && p.kind.is_request())
                },
                |i| i.kind == TopicKind::RequestResponse,
            )
        };
        let mut out = format!(
            "digraph {} {{\n  rankdir=LR;\n  node [fontname=\"sans-serif\"];\n",
            quote(title)
        );
        for s in &self.services {
            let _ = writeln!(out, "  {} [shape=box];", quote(&s.service));
        }
        for t in self.topics() {
            let style = if is_request(t) { ", style=dashed" } else { "" };
            let _ = writeln!(
                out,
                "  {} [shape=ellipse, label={}{style}];",
                topic_id(t),
                quote(t)
            );
        }
        for s in &self.services {
            for p in &s.ports {
                let (service, topic) = (quote(&s.service), topic_id(&p.topic));
                let _ = match p.kind {
                    PortKind::Output => writeln!(out, "  {service} -> {topic};"),
                    PortKind::Input => writeln!(out, "  {topic} -> {service};"),
                    PortKind::Client => writeln!(out, "  {service} -> {topic} [style=dashed];"),
                    PortKind::Server => writeln!(out, "  {topic} -> {service} [style=dashed];"),
                };
            }
        }
        out.push_str("}\n");
        out
    }
}

/// Whether `from` waits, directly or through others, on `on`.
fn waits_on(waits: &[Vec<usize>], from: usize, on: usize) -> bool {
    let mut seen = vec![false; waits.len()];
    let mut stack = vec![from];
    while let Some(at) = stack.pop() {
        if at == on {
            return true;
        }
        if !std::mem::replace(&mut seen[at], true) {
            stack.extend(waits[at].iter().copied());
        }
    }
    false
}

fn port_problem(registry: &[TopicInfo], s: &ServicePorts, p: &Port) -> Option<Problem> {
    let (service, kind, topic) = (s.service.clone(), p.kind, p.topic.clone());
    let Some(info) = registry.iter().find(|t| t.name == p.topic) else {
        return Some(Problem::UnknownTopic {
            service,
            kind,
            topic,
        });
    };
    if (info.kind == TopicKind::RequestResponse) != kind.is_request() {
        return Some(Problem::WrongKind {
            service,
            kind,
            topic,
            topic_kind: info.kind,
        });
    }
    match &p.type_name {
        Some(described) if *described != info.type_name => Some(Problem::TypeMismatch {
            service,
            kind,
            topic,
            described: described.clone(),
            registered: info.type_name.clone(),
        }),
        _ => None,
    }
}

fn describe_problem(spec: &ServiceSpec, detail: String) -> Problem {
    Problem::Describe {
        service: spec.name.clone(),
        binary: spec.binary_as_written.clone(),
        detail,
    }
}

type Started = (
    Child,
    std::thread::JoinHandle<String>,
    std::thread::JoinHandle<String>,
);

fn start_describe(graph: &Graph, spec: &ServiceSpec, temp: &Path) -> Result<Started, String> {
    // A service asked to describe itself opens nothing; its directories are a fresh one.
    let dirs = Placeholders {
        graph_dir: &graph.dir,
        run_dir: temp,
        state_dir: temp,
    };
    let mut child = Command::new(&spec.binary)
        .args(spec.expanded_args(&dirs))
        .arg(DESCRIBE_FLAG)
        .envs(spec.expanded_env(&dirs))
        .env_remove(NAMESPACE_ENV)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| format!("cannot be started: {e}"))?;
    let stdout = child.stdout.take().map(read_all);
    let stderr = child.stderr.take().map(read_all);
    match (stdout, stderr) {
        (Some(out), Some(err)) => Ok((child, out, err)),
        _ => {
            let _ = child.kill();
            let _ = child.wait();
            Err("has no pipes".to_owned())
        }
    }
}

/// A graph checked against its flow: its services in start order, each with its `after`
/// (written or derived), and the flow it was checked against.
#[derive(Debug, Clone)]
pub struct Checked {
    /// The graph as it starts.
    pub graph: Graph,
    /// Its flow.
    pub flow: Flow,
}

/// Why a graph was refused by [`check`]: the graph file and each problem.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CheckError {
    /// The graph file, as shown.
    pub path: String,
    /// What is wrong, one entry a problem.
    pub problems: Vec<Problem>,
}

impl CheckError {
    /// Whether only describes failed (a binary's fault, not the graph's).
    #[must_use]
    pub fn is_describe(&self) -> bool {
        self.problems
            .iter()
            .all(|p| matches!(p, Problem::Describe { .. }))
    }

    /// One line a problem, each starting with the graph file.
    #[must_use]
    pub fn lines(&self) -> Vec<String> {
        self.problems
            .iter()
            .map(|p| format!("{}: {p}", self.path))
            .collect()
    }
}

impl std::fmt::Display for CheckError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let what: Vec<String> = self.problems.iter().map(ToString::to_string).collect();
        write!(f, "{}: {}", self.path, what.join("; "))
    }
}

impl std::error::Error for CheckError {}

/// Describes and checks `graph` ([`Flow::of`], [`Flow::problems`]) and puts its services in
/// start order with their `after`s derived where the file leaves them out.
///
/// # Errors
/// [`CheckError`] with every problem (only the describes' when some fail: the rest would be
/// guesses).
pub fn check(graph: &Graph) -> Result<Checked, CheckError> {
    let path = graph.path.display().to_string();
    let flow = Flow::of(graph).map_err(|problems| CheckError {
        path: path.clone(),
        problems,
    })?;
    let problems = flow.problems(graph);
    if !problems.is_empty() {
        return Err(CheckError { path, problems });
    }
    let afters = flow.start_after(graph);
    let mut services: Vec<ServiceSpec> = graph.services.clone();
    for (s, after) in services.iter_mut().zip(afters) {
        s.after = after;
    }
    // Kahn's algorithm, ties in the graph's order; the afters are acyclic by construction.
    let mut order: Vec<usize> = Vec::with_capacity(services.len());
    while order.len() < services.len() {
        let next = (0..services.len()).find(|&i| {
            !order.contains(&i)
                && services[i]
                    .after
                    .iter()
                    .all(|a| order.iter().any(|&placed| services[placed].name == *a))
        });
        match next {
            Some(i) => order.push(i),
            // Cannot happen (written afters are acyclic, derived ones never close a cycle);
            // keep the remaining services in the graph's order rather than lose them.
            None => {
                let rest: Vec<usize> = (0..services.len()).filter(|i| !order.contains(i)).collect();
                order.extend(rest);
            }
        }
    }
    let flow_services = order.iter().map(|&i| flow.services[i].clone()).collect();
    let services = order.iter().map(|&i| services[i].clone()).collect();
    Ok(Checked {
        graph: Graph {
            services,
            ..graph.clone()
        },
        flow: Flow::new(flow_services),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::BinarySearch;
    use PortKind::{Client, Input, Output, Server};

    fn graph(text: &str) -> Graph {
        let search = BinarySearch {
            dirs: vec!["/bin".into(), "/usr/bin".into()],
        };
        Graph::parse(text, Path::new("/tmp/g/graph.toml"), &search).unwrap()
    }

    /// A graph of `sh` services, `after` as given (None: left out), and their flow.
    /// A service of a test case: name, `after` (None: left out), ports.
    type Case<'a> = (&'a str, Option<&'a [&'a str]>, &'a [(PortKind, &'a str)]);

    fn case(services: &[Case<'_>]) -> (Graph, Flow) {
        let mut text = String::new();
        for (name, after, _) in services {
            let _ = write!(text, "[[service]]\nname = \"{name}\"\nbinary = \"sh\"\n");
            if let Some(after) = after {
                let quoted: Vec<String> = after.iter().map(|a| format!("\"{a}\"")).collect();
                let _ = writeln!(text, "after = [{}]", quoted.join(", "));
            }
        }
        let g = graph(&text);
        let flow = Flow::new(
            g.services
                .iter()
                .map(|s| {
                    let (_, _, ports) = services.iter().find(|(n, ..)| *n == s.name).unwrap();
                    ServicePorts::declared(&s.name, ports)
                })
                .collect(),
        );
        (g, flow)
    }

    fn messages(g: &Graph, f: &Flow) -> Vec<String> {
        f.problems(g).iter().map(ToString::to_string).collect()
    }

    #[test]
    fn an_input_nobody_publishes_and_a_client_nobody_serves_are_named() {
        let (g, f) = case(&[
            ("fusion", None, &[(Input, "detector/observations")]),
            ("mission", None, &[(Client, "bookkeeping/marker_requests")]),
        ]);
        assert_eq!(
            messages(&g, &f),
            [
                "service fusion: input detector/observations: no service of the graph publishes it",
                "service mission: client of bookkeeping/marker_requests: no service of the graph serves it",
            ]
        );
    }

    #[test]
    fn an_optional_input_may_go_unfed_but_must_be_an_input() {
        let (g, mut f) = case(&[(
            "detector",
            None,
            &[
                (Input, "bookkeeping/marker_map"),
                (Output, "detector/observations"),
            ],
        )]);
        f.services[0].optional_inputs = vec!["bookkeeping/marker_map".to_owned()];
        assert!(f.problems(&g).is_empty());
        f.services[0].optional_inputs = vec!["fusion/pose".to_owned()];
        assert_eq!(
            messages(&g, &f),
            [
                "service detector: optional input fusion/pose is not one of its inputs",
                "service detector: input bookkeeping/marker_map: no service of the graph publishes it",
            ]
        );
    }

    #[test]
    fn producers_beyond_the_topics_qos_are_refused_the_health_topic_takes_many() {
        let (g, f) = case(&[
            ("a", None, &[(Output, "sim/world"), (Output, "node/health")]),
            ("b", None, &[(Output, "sim/world"), (Output, "node/health")]),
            ("p", None, &[(Server, "planner/requests")]),
            ("q", None, &[(Server, "planner/requests")]),
        ]);
        assert_eq!(
            messages(&g, &f),
            [
                "topic planner/requests: 2 servers (p, q), it allows 1",
                "topic sim/world: 2 publishers (a, b), it allows 1",
            ]
        );
    }

    #[test]
    fn unknown_topics_wrong_kinds_and_wrong_types_are_named() {
        let (g, mut f) = case(&[(
            "x",
            None,
            &[
                (Output, "camera/frame"),
                (Input, "planner/requests"),
                (Output, "fusion/pose"),
            ],
        )]);
        f.services[0].ports[2].type_name = Some("breadcrumb.PoseEstimate.v1".to_owned());
        assert_eq!(
            messages(&g, &f),
            [
                "service x: output camera/frame: no such topic in the registry",
                "service x: input planner/requests: the topic is request_response",
                "service x: output fusion/pose: type breadcrumb.PoseEstimate.v1, the registry's is breadcrumb.PoseEstimate.v2",
                "service x: input planner/requests: no service of the graph publishes it",
            ]
        );
    }

    #[test]
    fn an_after_against_the_flow_is_refused_one_in_a_cycle_or_beside_it_is_not() {
        let chain: [Case<'_>; 3] = [
            ("camera", None, &[(Output, "camera/frames")]),
            (
                "detector",
                Some(&["noise"]),
                &[(Input, "camera/frames"), (Output, "detector/observations")],
            ),
            ("noise", None, &[(Input, "detector/observations")]),
        ];
        let (g, f) = case(&chain);
        assert_eq!(
            messages(&g, &f),
            [
                "service detector: after \"noise\" contradicts the flow: noise consumes detector's \
              detector/observations and detector depends on nothing of noise's"
            ]
        );
        // In a cycle (the mission's setpoints drive the simulator) either order is fine.
        let (g, f) = case(&[
            (
                "sim",
                Some(&["mission"]),
                &[(Output, "sim/world"), (Input, "vehicle/setpoint")],
            ),
            (
                "mission",
                None,
                &[(Input, "sim/world"), (Output, "vehicle/setpoint")],
            ),
        ]);
        assert!(f.problems(&g).is_empty(), "{:?}", f.problems(&g));
        // The simulator does not consume bookkeeping's topics (only, through the mission, what
        // comes of them): `after` says what the flow cannot (a file).
        let (g, f) = case(&[
            (
                "sim",
                None,
                &[(Output, "sim/world"), (Input, "vehicle/setpoint")],
            ),
            (
                "bookkeeping",
                Some(&["sim"]),
                &[(Server, "bookkeeping/marker_requests")],
            ),
            (
                "mission",
                None,
                &[
                    (Client, "bookkeeping/marker_requests"),
                    (Output, "vehicle/setpoint"),
                ],
            ),
        ]);
        assert!(f.problems(&g).is_empty(), "{:?}", f.problems(&g));
    }

    #[test]
    fn after_is_derived_from_the_flow_breaking_cycles_in_the_graphs_order() {
        let (g, f) = case(&[
            (
                "sim",
                None,
                &[
                    (Output, "sim/world"),
                    (Input, "vehicle/setpoint"),
                    (Server, "vehicle/manipulator"),
                ],
            ),
            (
                "bookkeeping",
                Some(&["sim"]),
                &[(Output, "bookkeeping/marker_map")],
            ),
            (
                "camera",
                None,
                &[(Input, "sim/world"), (Output, "camera/frames")],
            ),
            (
                "mission",
                None,
                &[
                    (Input, "camera/frames"),
                    (Input, "bookkeeping/marker_map"),
                    (Output, "vehicle/setpoint"),
                    (Client, "vehicle/manipulator"),
                ],
            ),
            ("free", Some(&[]), &[(Input, "camera/frames")]),
        ]);
        assert!(f.problems(&g).is_empty());
        assert_eq!(
            f.start_after(&g),
            [
                vec![],
                vec!["sim".to_owned()],
                vec!["sim".to_owned()],
                vec![
                    "bookkeeping".to_owned(),
                    "camera".to_owned(),
                    "sim".to_owned()
                ],
                vec![],
            ]
        );
    }

    #[test]
    fn in_a_cycle_the_graphs_order_follows_the_written_afters() {
        // a is written after b, so b comes first: b does not wait for a, its feeder in a cycle.
        let (g, f) = case(&[
            (
                "a",
                Some(&["b"]),
                &[(Output, "sim/world"), (Input, "camera/frames")],
            ),
            (
                "b",
                None,
                &[(Input, "sim/world"), (Output, "camera/frames")],
            ),
        ]);
        assert!(f.problems(&g).is_empty());
        assert_eq!(
            g.services
                .iter()
                .map(|s| s.name.as_str())
                .collect::<Vec<_>>(),
            ["b", "a"]
        );
        assert_eq!(f.start_after(&g), [vec![], vec!["b".to_owned()]]);
    }

    #[test]
    fn a_description_is_read_and_a_bad_one_named() {
        let text = r#"{"service":"noise","inputs":[{"topic":"detector/observations","type_name":"breadcrumb.MarkerObservations.v2"}],"outputs":[],"servers":[],"clients":[]}"#;
        let ports = ServicePorts::from_description("noise", text).unwrap();
        assert_eq!(
            ports.topics(Input).collect::<Vec<_>>(),
            ["detector/observations"]
        );
        assert_eq!(ports.source, PortSource::Described);
        let e = ServicePorts::from_description("x", "hello").unwrap_err();
        assert!(e.contains("no JSON") && e.contains("hello"), "{e}");
        let e = ServicePorts::from_description("x", r#"{"inputs":[]}"#).unwrap_err();
        assert!(e.contains("\"outputs\""), "{e}");
    }

    #[test]
    fn a_service_that_cannot_describe_itself_is_named_with_its_binary() {
        let g = graph(
            "[[service]]\nname = \"stand-in\"\nbinary = \"sh\"\nargs = [\"-c\", \"echo broken >&2; exit 3\"]\n\
             [[service]]\nname = \"chatty\"\nbinary = \"sh\"\nargs = [\"-c\", \"echo hello\"]\n\
             [[service]]\nname = \"declared\"\nbinary = \"sh\"\nports = { outputs = [\"sim/world\"] }\n",
        );
        let problems: Vec<String> = Flow::of(&g)
            .unwrap_err()
            .iter()
            .map(ToString::to_string)
            .collect();
        assert_eq!(problems.len(), 2, "{problems:?}");
        assert_eq!(
            problems[0],
            "service stand-in: sh --describe exited with exit status 3: broken"
        );
        assert!(
            problems[1].starts_with("service chatty: sh --describe printed no JSON"),
            "{}",
            problems[1]
        );
    }

    #[test]
    fn the_drawing_has_every_edge() {
        let (_, f) = case(&[
            ("camera", None, &[(Output, "camera/frames")]),
            ("detector", None, &[(Input, "camera/frames")]),
            ("mission", None, &[(Client, "bookkeeping/marker_requests")]),
            (
                "bookkeeping",
                None,
                &[(Server, "bookkeeping/marker_requests")],
            ),
        ]);
        let dot = f.dot("t");
        for line in [
            "digraph \"t\" {",
            "  \"camera\" [shape=box];",
            "  \"camera/frames\" [shape=ellipse, label=\"camera/frames\"];",
            "  \"bookkeeping/marker_requests\" [shape=ellipse, label=\"bookkeeping/marker_requests\", style=dashed];",
            "  \"camera\" -> \"camera/frames\";",
            "  \"camera/frames\" -> \"detector\";",
            "  \"mission\" -> \"bookkeeping/marker_requests\" [style=dashed];",
            "  \"bookkeeping/marker_requests\" -> \"bookkeeping\" [style=dashed];",
        ] {
            assert!(dot.lines().any(|l| l == line), "{line:?} in\n{dot}");
        }
        assert!(dot.ends_with("}\n"));
    }
}
