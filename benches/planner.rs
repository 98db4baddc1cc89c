//! The assembly planner: plan + check of the paper's 1800-block pyramid (criterion), and how
//! planning time grows with the number of blocks up to 20 000 (timed once per size, printed:
//! the large sizes take seconds, not a criterion subject), with the process's peak memory.
//!
//! `cargo bench -p breadcrumb-benches --bench planner`

use std::hint::black_box;
use std::time::Instant;

use breadcrumb_noise::{Calibration, DEFAULT_REQUIRED_CERTAINTY, DEFAULT_STANDOFF_M, NoiseModel};
use breadcrumb_planner::{CheckOptions, PlanOptions, Structure, check, plan};
use criterion::{BenchmarkId, Criterion};

fn structure(spec: &str) -> Structure {
    Structure::from_arg(spec)
        .and_then(|s| s.with_markers(3))
        .expect("a valid generator")
}

/// Peak resident memory of this process so far, MiB (Linux `VmHWM`).
fn peak_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1).map(str::to_owned))
        })
        .and_then(|kb| kb.parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn main() {
    let calibration = Calibration::shipped();
    let model = NoiseModel::new(calibration.predictor());
    let options =
        CheckOptions::for_calibration(&calibration, DEFAULT_STANDOFF_M, DEFAULT_REQUIRED_CERTAINTY);
    let options_check = options;
    let pyramid = structure("pyramid:30,24,18");
    let mut c = Criterion::default().configure_from_args().sample_size(20);
    let mut group = c.benchmark_group("planner");
    group.bench_function(
        BenchmarkId::new("plan_and_check", "pyramid:30,24,18"),
        |b| {
            b.iter(|| {
                let p = plan(black_box(&pyramid), PlanOptions::new(1.5)).expect("plans");
                black_box(check(&p.plan, &model, &calibration.camera, options).expect("checks"))
            });
        },
    );
    group.bench_function(
        BenchmarkId::new("plan_refined_and_check", "pyramid:30,24,18"),
        |b| {
            b.iter(|| {
                let options = PlanOptions {
                    refine: true,
                    ..PlanOptions::new(1.5)
                };
                let p = plan(black_box(&pyramid), options).expect("plans");
                black_box(
                    check(&p.plan, &model, &calibration.camera, options_check).expect("checks"),
                )
            });
        },
    );
    group.finish();
    c.final_summary();

    println!("\nscaling (3 markers, default options: the seed search included; one run each):");
    println!(
        "| structure | r (m) | blocks | steps | P(success) | min C* | below 0.92 | seeds | plan s | check s | peak MiB |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for (spec, r) in [
        ("pyramid:10,8,6", 1.5),
        ("box:10,10,2", 1.5),
        ("pyramid:30,24,18", 1.5),
        ("box:40,40,2", 1.5),
        ("box:50,50,4", 1.5),
        ("box:50,50,8", 1.4),
    ] {
        let s = structure(spec);
        let t = Instant::now();
        let p = plan(&s, PlanOptions::new(r)).expect("plans");
        let plan_s = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let report = check(&p.plan, &model, &calibration.camera, options).expect("checks");
        let check_s = t.elapsed().as_secs_f64();
        let seeds = p.plan.extra["planner"]["seeds_tried"].as_u64().unwrap_or(1);
        println!(
            "| {spec} | {r} | {} | {} | {:.4} | {:.4} | {} | {seeds} | {plan_s:.3} | {check_s:.3} | {:.0} |",
            s.blocks.len(),
            report.steps,
            report.p_success,
            report.min_certainty,
            report.steps_below_required,
            peak_mib()
        );
    }
}
