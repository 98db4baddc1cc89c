//! `breadcrumb`: the command line of the breadcrumb system.
//!
//! Every subcommand prints JSON on stdout (`sweep` prints a markdown table unless `--json`,
//! `graph dot` a Graphviz digraph, `graph check` nothing). On bad input it exits with status 2
//! and one line on stderr naming the bad argument; on a failure of the work itself (a walk that
//! cannot reach its target), status 1 and one line; `graph check` reports a graph's problems with
//! status 1 and one line each on stdout.

//!
//! The runtime (the graph file, its flow, the supervisor, the status of a running graph) is the
//! library `breadcrumb-runtime` (`orchestration/runtime/`); this crate is the command line over
//! it and the rest of the house, in three parts:
//! - [`run`]: running a graph and looking at it (`up`, `status`, `graph`, `topics`);
//! - [`experiments`]: the measured runs on the simulated world (`localize`, `demo`, `bench`);
//! - [`offline`]: the paper's computations, no process started (`walk`, `coverage`,
//!   `coverage-radius`, `simulate-noise`, `calibrate`, `calibration`, `structure`, `plan`, `check`,
//!   `sweep`).

mod args;
mod experiments;
mod failure;
mod files;
mod offline;
mod run;

use std::io::Write;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

use crate::experiments::{bench, demo, localize, replay};
use crate::failure::Failure;
use crate::offline::{coverage, noise, plan, structure, walk};
use crate::run::{graph, live, mission, record, status, topics, up};

/// Localization and assembly planning for an underwater vehicle that moves its own fiducial
/// markers.
#[derive(Debug, Parser)]
#[command(name = "breadcrumb", version, about)]
struct Cli {
    /// Indent the JSON output for reading (arrays of numbers stay on one line).
    #[arg(long, global = true)]
    pretty: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Hop markers (the paper's WalkToCoverage gait) until a target is covered.
    Walk(walk::WalkArgs),
    /// What a downward camera at a world position would see: each marker's predicted world
    /// covariance and certainty C*, and the fused result.
    Coverage(coverage::CoverageArgs),
    /// The coverage radius: how far sideways one marker still gives a required certainty.
    CoverageRadius(coverage::RadiusArgs),
    /// Simulate a marker's position readings through the fisheye: mean, covariance, eigen
    /// structure.
    SimulateNoise(noise::SimulateArgs),
    /// Calibrate the noise model: simulate the paper's grids, fit λ*(p) and λs(p), validate.
    Calibrate(noise::CalibrateArgs),
    /// Load and validate a structure to build; print its layers and the markers' start slots.
    Structure(structure::StructureArgs),
    /// Plan the assembly of a structure (Algorithm 2): write a `breadcrumb.plan.v1` file.
    Plan(plan::PlanArgs),
    /// Check a plan: occlusion, the fused predicted covariance at every step, P(success).
    Check(plan::CheckArgs),
    /// The paper's Table I for a structure: plan and check at several coverage radii.
    Sweep(plan::SweepArgs),
    /// Inspect a noise calibration file.
    #[command(subcommand)]
    Calibration(noise::CalibrationCommand),
    /// Start a graph of services (a TOML file) and supervise it until SIGINT or SIGTERM.
    Up(up::UpArgs),
    /// A graph file's data flow from the services' real ports: `check` it, or draw it (`dot`).
    #[command(subcommand)]
    Graph(graph::GraphCommand),
    /// The services of a running graph and the rate of every topic.
    Status(status::StatusArgs),
    /// An operator's command to the running mission, `pause`, `resume` or `abort`, and its
    /// acknowledgement.
    Mission(mission::MissionArgs),
    /// Every topic of the graph (the registry): a JSON array of `name`, `kind`, `type_name`,
    /// `qos`.
    Topics,
    /// Run the localization loop on the simulated world and measure it: a live line, then a
    /// JSON summary (rate, RMS error against the truth, NEES, frames with two markers, latency).
    Localize(localize::LocalizeArgs),
    /// Build a structure end to end in the simulated world: plan, start the whole graph, fly
    /// the mission with a live progress bar, write a report (JSON) and an SVG.
    Demo(demo::DemoArgs),
    /// Latency benchmarks of the loop: the transport hop against a socket, the stages, the whole
    /// loop across processes, the authors' Python pipeline; JSON (`--quick`: under a minute).
    Bench(bench::BenchArgs),
    /// Record a running graph's streams into one MCAP file until SIGINT; `--recover FILE` says
    /// what a recording holds, finished or cut short.
    Record(record::RecordArgs),
    /// Serve a running graph's views live to Foxglove (a WebSocket server on loopback unless
    /// `--bind` says otherwise): the camera with its tags, the 3D scene, the plot values.
    Live(live::LiveArgs),
    /// Publish a recording (MCAP) again at its recorded pace, into a graph's namespace; with
    /// `--rerun`, run detection, noise and fusion again on its frames and compare the poses.
    Replay(replay::ReplayArgs),
}

/// Indented JSON in which an array of scalars (a point, a matrix row) stays on one line.
fn pretty(value: &serde_json::Value, depth: usize, out: &mut String) {
    use serde_json::Value;
    let pad = |depth: usize| "  ".repeat(depth);
    match value {
        Value::Object(map) if !map.is_empty() => {
            out.push_str("{\n");
            for (i, (key, v)) in map.iter().enumerate() {
                out.push_str(&format!(
                    "{}{}: ",
                    pad(depth + 1),
                    Value::from(key.as_str())
                ));
                pretty(v, depth + 1, out);
                out.push_str(if i + 1 < map.len() { ",\n" } else { "\n" });
            }
            out.push_str(&format!("{}}}", pad(depth)));
        }
        Value::Array(items) if items.iter().any(|v| v.is_array() || v.is_object()) => {
            out.push_str("[\n");
            for (i, v) in items.iter().enumerate() {
                out.push_str(&pad(depth + 1));
                pretty(v, depth + 1, out);
                out.push_str(if i + 1 < items.len() { ",\n" } else { "\n" });
            }
            out.push_str(&format!("{}]", pad(depth)));
        }
        Value::Array(items) => {
            let parts: Vec<String> = items.iter().map(Value::to_string).collect();
            out.push_str(&format!("[{}]", parts.join(", ")));
        }
        scalar => out.push_str(&scalar.to_string()),
    }
}

/// Prints a command's result on stdout; false when stdout is gone.
fn print(value: &serde_json::Value, pretty_json: bool) -> bool {
    let text = if let serde_json::Value::String(text) = value {
        // A text report (`sweep`'s markdown table), printed as is.
        text.trim_end().to_owned()
    } else if pretty_json {
        let mut text = String::new();
        pretty(value, 0, &mut text);
        text
    } else {
        value.to_string()
    };
    writeln!(std::io::stdout().lock(), "{text}").is_ok()
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(err)
            if err.kind() == clap::error::ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand =>
        {
            eprintln!(
                "error: a subcommand is required: walk, coverage, coverage-radius, simulate-noise, calibrate, calibration, structure, plan, check, sweep, up, graph, status, mission, topics, localize, demo, bench, record, live or replay (see --help)"
            );
            return ExitCode::from(2);
        }
        Err(err) if !err.use_stderr() => {
            // --help and --version.
            let _ = err.print();
            return ExitCode::SUCCESS;
        }
        Err(err) => {
            eprintln!("error: {}", breadcrumb_node::one_line(&err));
            return ExitCode::from(2);
        }
    };
    let result = match &cli.command {
        Command::Walk(a) => walk::run(a),
        Command::Coverage(a) => coverage::run(a),
        Command::CoverageRadius(a) => coverage::run_radius(a),
        Command::SimulateNoise(a) => noise::run_simulate(a),
        Command::Calibrate(a) => noise::run_calibrate(a),
        Command::Calibration(c) => noise::run_calibration(c),
        Command::Structure(a) => structure::run(a),
        Command::Plan(a) => plan::run_plan(a),
        Command::Check(a) => plan::run_check(a),
        Command::Sweep(a) => plan::run_sweep(a),
        Command::Up(a) => up::run(a),
        Command::Graph(c) => graph::run(c),
        Command::Status(a) => status::run(a),
        Command::Mission(a) => mission::run(a),
        Command::Topics => Ok(topics::run()),
        Command::Localize(a) => localize::run(a),
        Command::Demo(a) => demo::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Record(a) => record::run(a),
        Command::Live(a) => live::run(a),
        Command::Replay(a) => replay::run(a),
    };
    match result {
        // Nothing to print (`graph check` of a sound graph).
        Ok(serde_json::Value::Null) => ExitCode::SUCCESS,
        Ok(value) => {
            if print(&value, cli.pretty) {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            }
        }
        Err(Failure::Report { value, why }) => {
            print(&value, cli.pretty);
            eprintln!("error: {why}");
            ExitCode::FAILURE
        }
        Err(Failure::Usage(msg)) => {
            eprintln!("error: {msg}");
            ExitCode::from(2)
        }
        Err(Failure::Run(msg)) => {
            eprintln!("error: {msg}");
            ExitCode::FAILURE
        }
        Err(Failure::Problems(lines)) => {
            let mut out = std::io::stdout().lock();
            for line in lines {
                let _ = writeln!(out, "{line}");
            }
            ExitCode::FAILURE
        }
    }
}
