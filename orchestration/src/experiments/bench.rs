//! `breadcrumb bench`: what researchers quote about the localization loop, measured in one run
//! on this machine and printed as JSON: the transport hop over iceoryx2 against a Unix domain
//! socket (64 B to 4 MB), the stages (detection, undistortion + PnP, covariance prediction,
//! fusion), the whole loop across real processes (camera publish to pose received), the
//! authors' Python pipeline on the same frames, and the services' memory.

use std::hint::black_box;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use breadcrumb_benches::frames::frame_with_markers;
use breadcrumb_benches::transport::{
    PAYLOAD_SIZES, Placement, iceoryx2_hops, median, percentile, socket_hops,
};
use breadcrumb_detector::{
    DetectError, DetectorConfig, MarkerDetector, PoseStage, TrackingConfig, TrackingDetector,
    hints_from_map,
};
use breadcrumb_fusion::{Reading, fuse};
use breadcrumb_interfaces::{MarkerMap, MarkerMapEntry, Namespace};
use breadcrumb_node::cpu::{CpuLatencyRequest, cpu_latency_in_force_us};
use breadcrumb_noise::{Calibration, NoiseModel};
use iceoryx2_bb_container::vector::Vector;
use nalgebra::{Matrix3, Vector3};
use serde_json::{Map, Value, json};

use crate::failure::Failure;
use breadcrumb_runtime::graph::{BinarySearch, Graph};
use breadcrumb_runtime::supervisor::{self, SupervisorOptions};

/// `breadcrumb bench`.
#[derive(Debug, clap::Args)]
pub(crate) struct BenchArgs {
    /// Fewer samples and a short loop run: under a minute.
    #[arg(long)]
    quick: bool,
    /// Python with OpenCV (`cv2`) for the authors' baseline [default: `$BREADCRUMB_PYTHON`,
    /// then `.venv-bench/bin/python`, then `python3`].
    #[arg(long, value_name = "PYTHON")]
    python: Option<PathBuf>,
    /// Also draw hop latency against payload size for both transports (SVG).
    #[arg(long, value_name = "FILE")]
    svg: Option<PathBuf>,
    /// A CPU latency request held for the whole run, microseconds, so that every line is
    /// measured with the same idle behaviour (0: idle CPUs poll, and a wake-up on the other
    /// CPU costs no idle exit); `off` measures the machine as it idles by default. Holding it
    /// needs root; without, the run goes on and the JSON says it was not in force.
    #[arg(long, value_name = "US|off", default_value = "0", value_parser = parse_cpu_latency)]
    cpu_latency: CpuLatency,
}

/// `--cpu-latency`: microseconds, or `off`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum CpuLatency {
    /// No request: the machine's own idle behaviour.
    Off,
    /// A request of this many microseconds.
    Us(u32),
}

fn parse_cpu_latency(s: &str) -> Result<CpuLatency, String> {
    if s == "off" {
        return Ok(CpuLatency::Off);
    }
    let us = s
        .parse::<u32>()
        .map_err(|_| format!("{s:?} is neither a number of microseconds nor `off`"))?;
    // The kernel takes a signed 32-bit value: refused here, before anything is measured.
    i32::try_from(us).map_err(|_| {
        format!(
            "{us} µs is more than the kernel takes (at most {} µs)",
            i32::MAX
        )
    })?;
    Ok(CpuLatency::Us(us))
}

fn timed_ms(n: usize, mut f: impl FnMut()) -> f64 {
    let mut t: Vec<u64> = (0..n)
        .map(|_| {
            let t0 = Instant::now();
            f();
            t0.elapsed().as_nanos() as u64
        })
        .collect();
    median(&mut t) as f64 / 1e6
}

/// One placement's hop medians, µs by payload size: iceoryx2, then the socket.
type PlacedHops = (Placement, Map<String, Value>, Map<String, Value>);

/// Runs `breadcrumb bench`.
pub(crate) fn run(a: &BenchArgs) -> Result<Value, Failure> {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    if let Some(svg) = &a.svg {
        crate::files::check_writable(svg).map_err(|e| Failure::bad("--svg", e))?;
    }
    // Held until the run returns: the hops, the stages, the loop and the baseline all see it.
    // What is in force is recorded either way: another process (tuned, cyclictest) may hold a
    // request of its own.
    let (_cpu_latency, cpu_latency_json) = match a.cpu_latency {
        CpuLatency::Off => (
            None,
            json!({"requested_us": null, "in_force_us": cpu_latency_in_force_us().ok()}),
        ),
        CpuLatency::Us(us) => match CpuLatencyRequest::hold(us) {
            Ok(r) => {
                eprintln!(
                    "bench: holding a CPU latency request of {us} µs for the run (`--cpu-latency off` measures without)"
                );
                (
                    Some(r),
                    json!({"requested_us": us, "in_force_us": cpu_latency_in_force_us().ok()}),
                )
            }
            Err(e) => {
                eprintln!("bench: warning: {e}; measuring without it");
                (
                    None,
                    json!({"requested_us": us, "in_force_us": null, "error": e.to_string()}),
                )
            }
        },
    };
    let (hop_samples, stage_n, record_s, loop_s) = if a.quick {
        (200, 15, 3.0, 5.0)
    } else {
        (2000, 60, 8.0, 15.0)
    };
    // Warm up: the first hops of a process pay for page faults, thread placement and the CPU
    // leaving its idle states; they are not what a running graph sees.
    let _ = iceoryx2_hops(64, 500, 0, Placement::SameCore);
    let _ = socket_hops(64, 500, 0, Placement::SameCore);
    // Each placement on its own (see `breadcrumb_benches::placement`): same core is the headline
    // (`hop_us`), two cores is reported beside it where the machine has them.
    let mut hops = Vec::new();
    for placement in Placement::ALL {
        if placement.cpus().is_err() {
            continue;
        }
        let (mut hop, mut socket) = (Map::new(), Map::new());
        for size in PAYLOAD_SIZES {
            let mut l = iceoryx2_hops(size, hop_samples, 20, placement)
                .map_err(|e| Failure::Run(e.to_string()))?;
            hop.insert(size.to_string(), json!(median(&mut l) as f64 / 1e3));
            let mut l = socket_hops(size, hop_samples.min(500), 10, placement)
                .map_err(|e| Failure::Run(e.to_string()))?;
            socket.insert(size.to_string(), json!(median(&mut l) as f64 / 1e3));
        }
        hops.push((placement, hop, socket));
    }
    let f = |m: &Map<String, Value>, k: usize| m[&k.to_string()].as_f64().unwrap_or(f64::NAN);
    let mut hop_ratios = Map::new();
    for (placement, hop, socket) in &hops {
        let suffix = match placement {
            Placement::SameCore => String::new(),
            other => format!("_{}", other.name()),
        };
        hop_ratios.insert(
            format!("hop_4mb_over_64b{suffix}"),
            json!(f(hop, 4_194_304) / f(hop, 64)),
        );
        hop_ratios.insert(
            format!("socket_over_hop_at_1555200{suffix}"),
            json!(f(socket, 1_555_200) / f(hop, 1_555_200)),
        );
    }

    // Stages, on rendered frames.
    let mut stages = Map::new();
    for markers in [1u32, 2, 4] {
        let (frame, w, h) = frame_with_markers(markers);
        for threads in [1u8, 2] {
            let mut d = MarkerDetector::new(&DetectorConfig {
                threads,
                ..DetectorConfig::default()
            })
            .map_err(|e| Failure::Run(e.to_string()))?;
            let ms = timed_ms(stage_n, || {
                black_box(d.detect(&frame, w, h, w).map(|t| t.len()).unwrap_or(0));
            });
            stages.insert(
                format!("detection_{markers}_markers_{threads}_threads"),
                json!(ms),
            );
            let mut t = windows_only(threads)?;
            let ms = timed_ms(stage_n, || {
                black_box(t.detect(&frame, w, h, w).map(|d| d.tags.len()).unwrap_or(0));
            });
            stages.insert(
                format!("detection_windows_{markers}_markers_{threads}_threads"),
                json!(ms),
            );
        }
    }
    let camera = breadcrumb_camera_model::Camera::default_camera();
    let (frame, w, h) = frame_with_markers(1);
    let mut d =
        MarkerDetector::new(&DetectorConfig::default()).map_err(|e| Failure::Run(e.to_string()))?;
    let tag = d
        .detect(&frame, w, h, w)
        .ok()
        .and_then(|t| t.first().copied())
        .ok_or_else(|| Failure::Run("the rendered marker was not detected".to_owned()))?;
    let mut pose = PoseStage::new(&camera, 0.1143).map_err(|e| Failure::Run(e.to_string()))?;
    stages.insert(
        "undistort_pnp".to_owned(),
        json!(timed_ms(stage_n * 50, || {
            black_box(pose.observe(&tag).ok());
        })),
    );
    let model = NoiseModel::new(Calibration::shipped().predictor());
    let p = Vector3::new(0.3, -0.2, 1.0);
    stages.insert(
        "covariance".to_owned(),
        json!(timed_ms(stage_n * 50, || {
            black_box(model.covariance(black_box(&p)).ok());
        })),
    );
    let readings: Vec<Reading> = (0..4)
        .map(|i| Reading {
            position_m: Vector3::new(f64::from(i) * 0.01, 0.0, 1.0),
            covariance_m2: Matrix3::from_diagonal(&Vector3::new(4e-6, 1e-6, 1e-6)),
        })
        .collect();
    stages.insert(
        "fusion_4_readings".to_owned(),
        json!(timed_ms(stage_n * 50, || {
            black_box(fuse(black_box(&readings)).ok());
        })),
    );

    // The loop's frames: a recorded flight over the localization world, replayed by the camera
    // to the graph, run through the detector in-process (the detection time of those very
    // frames), and to the authors' pipeline.
    let flight = tempfile::tempdir().map_err(|e| Failure::Run(e.to_string()))?;
    record_flight(flight.path(), record_s)?;
    let sequence = sequence_detection(flight.path())?;
    // The whole loop, across real processes, stamped at the camera's publish: the detector as it
    // ships (windows between full passes), then with a full pass on every frame.
    let (loop_ms, memory) = run_loop(flight.path(), &[], loop_s, None)?;
    let (loop_full_ms, _) = run_loop(flight.path(), &["--full-frame-every", "1"], loop_s, None)?;
    // What recording costs the loop (issue 18's budget: 10 % at p50): the same loop without a
    // recorder, with one writing every stream, every frame, into MCAP as it ships (reading on
    // a timer, a frame once the loop's pose for it has come), and with one reading every
    // message as it comes (`--after none`, as it did before), in interleaved rounds.
    let recorder_cost = recorder_cost(flight.path(), loop_s, if a.quick { 2 } else { 4 })?;
    // Paced at the camera's 15 Hz, as the loop is timed and as the authors' node runs; and back
    // to back, which is faster (warm caches, no wake-ups) and is reported beside it.
    let repeat = if a.quick { 1 } else { 2 };
    let baseline_paced = baseline(a, flight.path(), repeat, Some(15.0));
    let baseline_back_to_back = baseline(a, flight.path(), repeat + 1, None);
    if let Some(svg) = &a.svg {
        draw(&hops, svg)
            .map_err(|e| Failure::Run(format!("cannot draw {}: {e}", svg.display())))?;
    }
    let p50 = |v: &Value| v["p50"].as_f64().unwrap_or(f64::NAN);
    let (loop_p50, loop_full_p50) = (p50(&loop_ms), p50(&loop_full_ms));
    let baseline_p50 = baseline_paced["p50"].as_f64();
    let back_to_back_p50 = baseline_back_to_back["p50"].as_f64();
    let mut out = Map::new();
    for (placement, hop, socket) in hops {
        let (h, k) = match placement {
            Placement::SameCore => ("hop_us".to_owned(), "socket_hop_us".to_owned()),
            other => (
                format!("hop_{}_us", other.name()),
                format!("socket_hop_{}_us", other.name()),
            ),
        };
        out.insert(h, Value::Object(hop));
        out.insert(k, Value::Object(socket));
    }
    let mut ratios = hop_ratios;
    ratios.insert(
        "loop_p50_minus_detection_ms".to_owned(),
        json!(loop_p50 - p50(&sequence["tracking"])),
    );
    ratios.insert(
        "loop_full_frame_p50_minus_detection_ms".to_owned(),
        json!(loop_full_p50 - p50(&sequence["full_frame"])),
    );
    ratios.insert(
        "baseline_over_loop_p50".to_owned(),
        json!(baseline_p50.map(|b| b / loop_p50)),
    );
    ratios.insert(
        "baseline_over_loop_full_frame_p50".to_owned(),
        json!(baseline_p50.map(|b| b / loop_full_p50)),
    );
    ratios.insert(
        "baseline_back_to_back_over_loop_p50".to_owned(),
        json!(back_to_back_p50.map(|b| b / loop_p50)),
    );
    stages.insert("detection_of_the_loop_frames".to_owned(), sequence);
    out.insert("loop_ms".to_owned(), loop_ms);
    out.insert("loop_full_frame_ms".to_owned(), loop_full_ms);
    out.insert("recorder_cost".to_owned(), recorder_cost);
    out.insert("stages_ms".to_owned(), Value::Object(stages));
    out.insert("baseline_ms".to_owned(), baseline_paced);
    out.insert("baseline_back_to_back_ms".to_owned(), baseline_back_to_back);
    out.insert("memory".to_owned(), memory);
    out.insert("ratios".to_owned(), Value::Object(ratios));
    let mut machine = machine();
    machine["cpu_latency"] = cpu_latency_json;
    out.insert("machine".to_owned(), machine);
    out.insert("quick".to_owned(), json!(a.quick));
    Ok(Value::Object(out))
}

/// The marker map of the bench graph's world (its simulator's `--world field:NX,NY,SPACING`)
/// and the markers' side, metres.
fn loop_map() -> Result<(MarkerMap, f64), Failure> {
    let graph = bench_graph(&[], &[])?;
    let spec = graph
        .services
        .iter()
        .find(|s| s.name == "sim")
        .and_then(|s| {
            s.args
                .windows(2)
                .find(|a| a[0] == "--world")
                .map(|a| a[1].clone())
        })
        .ok_or_else(|| Failure::Run("the bench graph's sim has no --world".to_owned()))?;
    let field: Vec<u32> = spec
        .strip_prefix("field:")
        .map(|r| r.split(',').filter_map(|v| v.trim().parse().ok()).collect())
        .unwrap_or_default();
    let [nx, ny, spacing] = field[..] else {
        return Err(Failure::Run(format!(
            "the bench graph's world {spec:?} is not field:NX,NY,SPACING"
        )));
    };
    let world = breadcrumb_sim::World::marker_field(nx, ny, spacing as i32);
    let mut map = MarkerMap::default();
    for m in &world.markers {
        let entry = MarkerMapEntry {
            id: m.id,
            in_gripper: false.into(),
            pose: m.pose,
        };
        if map.markers.push(entry).is_err() {
            break;
        }
    }
    Ok((map, world.marker_side_m))
}

/// A tracking detector that never makes a periodic full pass (the windows' cost alone).
fn windows_only(threads: u8) -> Result<TrackingDetector, Failure> {
    TrackingDetector::new(
        &DetectorConfig {
            threads,
            ..DetectorConfig::default()
        },
        TrackingConfig {
            full_frame_every: u32::MAX,
            ..TrackingConfig::default()
        },
    )
    .map_err(|e| Failure::Run(e.to_string()))
}

/// The localization graph as the bench runs it: frames stamped at the camera's publish, the
/// camera's source and the detector's extra arguments as given.
fn bench_graph(camera_args: &[&str], detector_args: &[&str]) -> Result<Graph, Failure> {
    let mut graph = Graph::embedded(
        "localize.toml",
        crate::experiments::built_in::GRAPHS,
        &BinarySearch::from_env(),
    )
    .map_err(|e| Failure::Run(format!("the bench graph: {e}")))?;
    // The run's request is the bench's own (`--cpu-latency`), whatever the graph file asks.
    graph.cpu_latency_us = None;
    for s in &mut graph.services {
        let extra = match s.name.as_str() {
            "camera" => {
                s.args = vec![];
                camera_args
            }
            "detector" => detector_args,
            _ => continue,
        };
        s.args.extend(extra.iter().map(|a| (*a).to_owned()));
    }
    Ok(graph)
}

/// Records `seconds` of the localization graph's flight (frames and truth) into `dir`.
fn record_flight(dir: &Path, seconds: f64) -> Result<(), Failure> {
    let dir_arg = dir.display().to_string();
    let graph = bench_graph(
        &["--source", "sim", "--rate-hz", "15", "--record", &dir_arg],
        &[],
    )?;
    let ns = Namespace::new(&format!("bench-rec-{}", std::process::id()))
        .map_err(|e| Failure::Run(e.to_string()))?;
    let options =
        SupervisorOptions::ephemeral(ns.clone()).map_err(|e| Failure::Run(e.to_string()))?;
    let running = supervisor::start(&graph, &options).map_err(|e| Failure::Run(e.to_string()))?;
    let summary = crate::experiments::localize::watch(
        &ns,
        seconds,
        usize::MAX,
        false,
        &AtomicBool::new(false),
    );
    let _states = running.shutdown();
    summary.map_err(Failure::Run)?;
    Ok(())
}

/// Detection of the recorded frames in order, per frame: the shipped tracking detector and a
/// full pass on every frame (milliseconds, median and p99), and the tags found.
fn sequence_detection(dir: &Path) -> Result<Value, Failure> {
    let map = loop_map()?;
    let camera = breadcrumb_camera_model::Camera::default_camera();
    let (w, h) = (camera.width as usize, camera.height as usize);
    let mut source = breadcrumb_camera::ImagesSource::open(dir)
        .map_err(|e| Failure::Run(format!("the recorded flight: {e}")))?;
    let mut frames = Vec::with_capacity(source.len());
    for _ in 0..source.len() {
        let mut f = vec![0u8; w * h];
        source
            .read(camera.width, camera.height, &mut f, w)
            .map_err(|e| Failure::Run(format!("the recorded flight: {e}")))?;
        frames.push(f);
    }
    let config = DetectorConfig::default();
    let mut tracker = TrackingDetector::new(&config, TrackingConfig::default())
        .map_err(|e| Failure::Run(e.to_string()))?;
    let mut full = MarkerDetector::new(&config).map_err(|e| Failure::Run(e.to_string()))?;
    let mut pose = PoseStage::new(&camera, map.1).map_err(|e| Failure::Run(e.to_string()))?;
    let run = |e: DetectError| Failure::Run(e.to_string());
    let (mut t_track, mut t_full) = (vec![], vec![]);
    let (mut tags, mut tags_full, mut windows) = (0usize, 0usize, 0usize);
    // The detector service's work per frame: detection, PnP of every tag and, when tracking,
    // the map's hints for the next frame.
    for f in &frames {
        let t0 = Instant::now();
        let d = tracker.detect(f, w, h, w).map_err(run)?;
        let seen: Vec<_> = d
            .tags
            .iter()
            .filter_map(|t| pose.observe(t).ok().flatten())
            .collect();
        tracker.expect(hints_from_map(&camera, map.1, &map.0, &seen));
        t_track.push(t0.elapsed().as_nanos() as u64);
        tags += d.tags.len();
        windows += usize::from(d.pass == breadcrumb_detector::Pass::Windows);
        let t0 = Instant::now();
        let all = full.detect(f, w, h, w).map_err(run)?;
        for t in &all {
            black_box(pose.observe(t).ok());
        }
        t_full.push(t0.elapsed().as_nanos() as u64);
        tags_full += all.len();
    }
    let summary = |mut v: Vec<u64>| json!({"p50": median(&mut v) as f64 / 1e6, "p99": percentile(&mut v, 0.99) as f64 / 1e6});
    let n = frames.len().max(1) as f64;
    Ok(json!({
        "frames": frames.len(),
        "mean_markers": tags as f64 / n,
        "mean_markers_full_frame": tags_full as f64 / n,
        "windows_pass_share": windows as f64 / n,
        "tracking": summary(t_track),
        "full_frame": summary(t_full),
    }))
}

/// Runs the localization graph for `seconds` on the frames recorded in `flight` (replayed at
/// 15 Hz, stamped at publish), the detector with `detector_args` added; the loop's latency
/// percentiles and each service's peak memory.
fn run_loop(
    flight: &Path,
    detector_args: &[&str],
    seconds: f64,
    recording: Option<(&Path, &[&str])>,
) -> Result<(Value, Value), Failure> {
    let source = format!("images:{}", flight.display());
    let mut graph = bench_graph(
        &["--source", &source, "--rate-hz", "15", "--stamp", "publish"],
        detector_args,
    )?;
    if let Some((path, extra)) = recording {
        // Every stream, every frame.
        crate::experiments::recording::add_recorder(&mut graph, path, 1, &[], extra)?;
    }
    let started = std::time::Instant::now();
    let ns = Namespace::new(&format!("bench-{}", std::process::id()))
        .map_err(|e| Failure::Run(e.to_string()))?;
    let options =
        SupervisorOptions::ephemeral(ns.clone()).map_err(|e| Failure::Run(e.to_string()))?;
    let shm_before = shm_bytes();
    let running = supervisor::start(&graph, &options).map_err(|e| Failure::Run(e.to_string()))?;
    let summary = crate::experiments::localize::watch(
        &ns,
        seconds,
        usize::MAX,
        false,
        &AtomicBool::new(false),
    );
    let shm_during = shm_bytes();
    let recorder_cpu_s = crate::experiments::recording::recorder_cpu_seconds(&running.services());
    let mut peaks = Map::new();
    for s in running.services() {
        if let Some(pid) = s.pid {
            peaks.insert(s.name.clone(), json!(peak_mib(pid)));
        }
    }
    let _states = running.shutdown();
    let summary = summary.map_err(Failure::Run)?;
    let mut latency = json!({"p50": summary.loop_latency_ms.p50, "p99": summary.loop_latency_ms.p99, "frames": summary.frames, "rate_hz": summary.rate_hz, "stages": summary.loop_stages_ms});
    if let Some((path, _)) = recording {
        latency["recorder"] = crate::experiments::recording::report(
            path,
            started.elapsed().as_secs_f64(),
            recorder_cpu_s,
        );
    }
    Ok((
        latency,
        json!({"peak_rss_mib": peaks, "shared_memory_mib": (shm_during.saturating_sub(shm_before)) as f64 / (1024.0 * 1024.0)}),
    ))
}

/// The loop on the frames of `flight` without a recorder, with the recorder as it ships, and
/// with one reading every message as it comes (`--after none`): `rounds` interleaved rounds
/// of `seconds` each, every stream and every frame recorded. Each configuration's loop p50 and
/// p99 per round, the median over rounds of each recorder's p50 against the same round's
/// without (a round's three runs see the same machine), and the recorders' file sizes and
/// CPU shares.
fn recorder_cost(flight: &Path, seconds: f64, rounds: usize) -> Result<Value, Failure> {
    const CONFIGS: [(&str, Option<&[&str]>); 3] = [
        ("without", None),
        ("recorder", Some(&[])),
        ("eager_recorder", Some(&["--after", "none"])),
    ];
    let recorded = flight.join("bench.mcap");
    let mut runs: Vec<Vec<Value>> = vec![Vec::new(); CONFIGS.len()];
    for _ in 0..rounds {
        for (i, (_, extra)) in CONFIGS.iter().enumerate() {
            let recording = extra.map(|e| (recorded.as_path(), e));
            let (latency, _) = run_loop(flight, &[], seconds, recording)?;
            let _ = std::fs::remove_file(&recorded);
            runs[i].push(latency);
        }
    }
    let p50s = |runs: &[Value]| -> Vec<f64> {
        runs.iter()
            .map(|v| v["p50"].as_f64().unwrap_or(f64::NAN))
            .collect()
    };
    let median = |mut v: Vec<f64>| -> Option<f64> {
        v.retain(|x| x.is_finite());
        v.sort_by(f64::total_cmp);
        (!v.is_empty()).then(|| {
            let n = v.len();
            if n % 2 == 1 {
                v[n / 2]
            } else {
                f64::midpoint(v[n / 2 - 1], v[n / 2])
            }
        })
    };
    let without = p50s(&runs[0]);
    let mut out = Map::new();
    out.insert("rounds".to_owned(), json!(rounds));
    out.insert("seconds".to_owned(), json!(seconds));
    for (i, (name, extra)) in CONFIGS.iter().enumerate() {
        let field = |k: &str| -> Vec<Value> { runs[i].iter().map(|v| v[k].clone()).collect() };
        let mut c =
            json!({"p50_ms": field("p50"), "p99_ms": field("p99"), "frames": field("frames")});
        if extra.is_some() {
            let ratios: Vec<f64> = p50s(&runs[i])
                .iter()
                .zip(&without)
                .map(|(w, o)| w / o)
                .collect();
            c["p50_over_without"] = json!(ratios);
            c["p50_over_without_median"] = json!(median(ratios));
            let rec = |k: &str| -> Vec<Value> {
                runs[i].iter().map(|v| v["recorder"][k].clone()).collect()
            };
            c["recording_mb_per_min"] = json!(rec("recording_mb_per_min"));
            c["recorder_cpu_share"] = json!(rec("recorder_cpu_share"));
        }
        out.insert((*name).to_owned(), c);
    }
    Ok(Value::Object(out))
}

/// What on this machine sets a hop's wake-up cost: the CPUs, the idle driver and, for a guest,
/// whether its halt-polling is on (0: a wake-up on another vCPU goes through the hypervisor).
fn machine() -> Value {
    let read = |p: &str| std::fs::read_to_string(p).ok().map(|s| s.trim().to_owned());
    json!({
        "cpus": breadcrumb_benches::placement::allowed_cpus().map(|c| c.len()).ok(),
        "cpuidle_driver": read("/sys/devices/system/cpu/cpuidle/current_driver"),
        "guest_halt_poll_ns": read("/sys/module/haltpoll/parameters/guest_halt_poll_ns")
            .and_then(|s| s.parse::<u64>().ok()),
    })
}

/// Bytes of the files in /dev/shm (iceoryx2's segments live there).
fn shm_bytes() -> u64 {
    std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.filter_map(Result::ok)
                .filter_map(|e| e.metadata().ok())
                .map(|m| m.len())
                .sum()
        })
        .unwrap_or(0)
}

/// Peak resident memory of a process, MiB (Linux `VmHWM`).
fn peak_mib(pid: u32) -> Option<f64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let kb: f64 = s
        .lines()
        .find(|l| l.starts_with("VmHWM:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()?;
    Some(kb / 1024.0)
}

/// The authors' pipeline in Python over the frames of `frames`, `repeat` times, taking them at
/// `rate_hz` (or back to back).
fn baseline(a: &BenchArgs, frames: &Path, repeat: u32, rate_hz: Option<f64>) -> Value {
    let script =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../benches/baseline/authors_pipeline.py");
    let candidates: Vec<PathBuf> = a
        .python
        .clone()
        .into_iter()
        .chain(std::env::var_os("BREADCRUMB_PYTHON").map(PathBuf::from))
        .chain([
            PathBuf::from(".venv-bench/bin/python"),
            PathBuf::from("python3"),
        ])
        .collect();
    let mut why = Vec::new();
    for python in candidates {
        match std::process::Command::new(&python)
            .arg(&script)
            .arg(frames)
            .arg("--repeat")
            .arg(repeat.to_string())
            .args(
                rate_hz
                    .map(|r| ["--rate-hz".to_owned(), r.to_string()])
                    .unwrap_or_default(),
            )
            .output()
        {
            Ok(out) if out.status.success() => {
                if let Ok(v) = serde_json::from_slice::<Value>(&out.stdout) {
                    return json!({"p50": v["p50_ms"], "p99": v["p99_ms"], "frames": v["frames"], "mean_markers": v["mean_markers"], "rate_hz": rate_hz, "opencv": v["opencv"], "python": python.display().to_string()});
                }
                why.push(format!("{}: unreadable output", python.display()));
            }
            Ok(out) => why.push(format!(
                "{}: {}",
                python.display(),
                String::from_utf8_lossy(&out.stderr)
                    .lines()
                    .last()
                    .unwrap_or("failed")
            )),
            Err(e) => why.push(format!("{}: {e}", python.display())),
        }
    }
    json!({"p50": Value::Null, "error": format!("no Python with OpenCV (make bench installs one): {}", why.join("; "))})
}

fn draw(hops: &[PlacedHops], path: &Path) -> Result<(), Box<dyn std::error::Error>> {
    use plotters::prelude::*;
    let series = |m: &Map<String, Value>| -> Vec<(f64, f64)> {
        PAYLOAD_SIZES
            .iter()
            .filter_map(|s| {
                m.get(&s.to_string())
                    .and_then(Value::as_f64)
                    .map(|v| (*s as f64, v))
            })
            .collect()
    };
    let all: Vec<(f64, f64)> = hops
        .iter()
        .flat_map(|(_, h, s)| series(h).into_iter().chain(series(s)))
        .collect();
    let max = all.iter().map(|p| p.1).fold(1.0, f64::max);
    let min = all
        .iter()
        .map(|p| p.1)
        .fold(f64::INFINITY, f64::min)
        .max(0.01);
    let root = SVGBackend::new(path, (720, 480)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "one hop: iceoryx2 zero-copy vs Unix domain socket",
            ("sans-serif", 18),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(
            (32f64..8e6).log_scale(),
            ((min / 2.0)..(max * 2.0)).log_scale(),
        )?;
    chart
        .configure_mesh()
        .x_desc("payload (bytes)")
        .y_desc("median latency (µs)")
        .draw()?;
    for (placement, hop, socket) in hops {
        let (width, place) = match placement {
            Placement::SameCore => (2, "one CPU"),
            Placement::CrossCore => (1, "two CPUs"),
        };
        for (m, color, what) in [
            (hop, BLUE, "iceoryx2 (shared memory)"),
            (socket, RED, "Unix domain socket (copies)"),
        ] {
            let points = series(m);
            chart
                .draw_series(LineSeries::new(points.clone(), color.stroke_width(width)))?
                .label(format!("{what}, {place}"))
                .legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 20, y)], color.stroke_width(width))
                });
            chart.draw_series(points.iter().map(|p| Circle::new(*p, 3, color.filled())))?;
        }
    }
    chart
        .configure_series_labels()
        .background_style(WHITE)
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}
