//! The whole localization loop across real processes: camera publish to pose received, p50 and
//! p99, and where the time goes (`loop_stages_ms`: each stage's work and each hop). Runs
//! `breadcrumb localize` on the shipped localize graph (`orchestration/graphs/localize.toml`)
//! with its frames stamped at the camera's publish, so the simulator's rendering is not counted,
//! and prints the latency part of its summary as JSON.
//!
//! Not a criterion bench: the loop's latency is a distribution with a tail (a full-frame pass
//! every 15 frames), and what is quoted is its percentiles over a run at the camera's rate, not
//! a mean per iteration. Like `breadcrumb bench` (which runs the same loop on a recorded flight,
//! beside the Python baseline) it holds a 0 µs CPU latency request where it may (root), and says
//! whether it did.
//!
//! Needs the release binaries: `cargo build --release --workspace --bins`, then
//! `cargo bench -p breadcrumb-benches --bench loop` (`BREADCRUMB_LOOP_SECONDS`, default 15).

use std::path::PathBuf;
use std::process::Command;

use breadcrumb_node::cpu::CpuLatencyRequest;
use serde_json::{Value, json};

/// The shipped graph, as the binaries built beside this bench run it.
const GRAPH: &str = include_str!("../orchestration/graphs/localize.toml");
const CAMERA_ARGS: &str = r#"args = ["--source", "sim", "--rate-hz", "15"]"#;

fn main() {
    // `cargo bench` passes `--bench`; a filter that does not name this bench skips it, as
    // criterion's benches do.
    let filters: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    if !filters.is_empty() && !filters.iter().any(|f| "loop".contains(f.as_str())) {
        return;
    }
    if let Err(e) = run() {
        eprintln!("loop bench: {e}");
        std::process::exit(1);
    }
}

fn run() -> Result<(), String> {
    let seconds: f64 = match std::env::var("BREADCRUMB_LOOP_SECONDS") {
        Ok(s) => s
            .parse()
            .ok()
            .filter(|v: &f64| v.is_finite() && *v > 0.0)
            .ok_or_else(|| format!("BREADCRUMB_LOOP_SECONDS={s:?} is not a positive number"))?,
        Err(_) => 15.0,
    };
    // target/release/deps/loop-<hash> -> target/release, where the service binaries are.
    let bin_dir = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent()?.parent().map(PathBuf::from))
        .ok_or("cannot tell where this bench was built")?;
    let breadcrumb = bin_dir.join("breadcrumb");
    if !breadcrumb.is_file() {
        return Err(format!(
            "{} is missing: build the binaries first (cargo build --release --workspace --bins)",
            breadcrumb.display()
        ));
    }
    if !GRAPH.contains(CAMERA_ARGS) {
        return Err(format!(
            "the shipped graph's camera no longer reads {CAMERA_ARGS}: update this bench"
        ));
    }
    let graph = GRAPH.replacen(
        CAMERA_ARGS,
        r#"args = ["--source", "sim", "--rate-hz", "15", "--stamp", "publish"]"#,
        1,
    );
    let dir = std::env::temp_dir().join(format!("breadcrumb-loop-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let path = dir.join("localize.toml");
    std::fs::write(&path, graph).map_err(|e| format!("cannot write {}: {e}", path.display()))?;

    let held = CpuLatencyRequest::hold(0);
    if let Err(e) = &held {
        eprintln!("loop bench: measuring without a CPU latency request: {e}");
    }
    let out = Command::new(&breadcrumb)
        .args(["localize", "--graph"])
        .arg(&path)
        .args(["--seconds", &seconds.to_string(), "--quiet"])
        .output()
        .map_err(|e| format!("cannot run {}: {e}", breadcrumb.display()))?;
    let _ = std::fs::remove_dir_all(&dir);
    if !out.status.success() {
        return Err(format!(
            "breadcrumb localize failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        ));
    }
    let summary: Value = serde_json::from_slice(&out.stdout)
        .map_err(|e| format!("breadcrumb localize printed no JSON summary: {e}"))?;
    let report = json!({
        "loop_ms": {
            "p50": summary["loop_latency_ms"]["p50"],
            "p99": summary["loop_latency_ms"]["p99"],
            "frames": summary["frames"],
            "rate_hz": summary["rate_hz"],
        },
        "loop_stages_ms": summary["loop_stages_ms"],
        "pose_rmse_m": summary["pose_rmse_m"],
        "cpu_latency_us": held.as_ref().ok().map(CpuLatencyRequest::us),
        "seconds": seconds,
    });
    println!(
        "{}",
        serde_json::to_string_pretty(&report).map_err(|e| e.to_string())?
    );
    Ok(())
}
