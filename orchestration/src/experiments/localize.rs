//! `breadcrumb localize`: the localization loop on the simulated world, watched from outside:
//! every pose of `fusion/pose` paired with its frame's ground truth (`camera/frame_truth`),
//! a live line, and a JSON summary (rate, RMS error, NEES, frames with two markers, latency).

use std::collections::{HashMap, VecDeque};
use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde_json::Value;

use crate::failure::Failure;
use breadcrumb_runtime::graph::{BinarySearch, Graph};
use breadcrumb_runtime::supervisor::{self, SupervisorOptions};

use breadcrumb_interfaces::process::node;
use breadcrumb_interfaces::topics::{Delivery, FRAME_TRUTH, POSE};
use breadcrumb_interfaces::{
    FrameTruth, FusionStatus, LoopTrace, Namespace, StageSpan, monotonic_now_ns,
};
use iceoryx2::prelude::{CallbackProgression, WaitSetBuilder, ipc};
use nalgebra::{Matrix3, Vector3};
use serde::Serialize;

/// What the loop did while it was watched.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub(crate) struct Summary {
    /// Poses received (one per processed frame, whatever their status).
    pub frames: usize,
    /// Poses per second.
    pub rate_hz: f64,
    /// RMS of the position error against the truth, over poses with a position, metres.
    pub pose_rmse_m: Option<f64>,
    /// Mean NEES `eᵀ Σ⁻¹ e` over poses with a position (3 for an honest covariance).
    pub nees_mean: Option<f64>,
    /// Fraction of those poses whose truth lies inside the 3-sigma ellipsoid (NEES <= 14.16,
    /// the chi-square(3) 99.7 % point).
    pub within_3_sigma: Option<f64>,
    /// Fraction of poses fused from two markers or more.
    pub frames_with_two_markers: f64,
    /// RMS error over the poses fused from two markers or more, metres.
    pub pose_rmse_two_markers_m: Option<f64>,
    /// Poses with a position.
    pub frames_localized: usize,
    /// Frame stamp (exposure) to pose received, milliseconds.
    pub loop_latency_ms: Latency,
    /// Where that time went, from the poses whose every stage said when it ran
    /// ([`breadcrumb_interfaces::LoopTrace`]); `None` without such poses.
    pub loop_stages_ms: Option<LoopStages>,
}

/// The loop's latency piece by piece, milliseconds: each stage's work and each hop between
/// stages. A hop runs from one stage's output being complete to the next taking it: the
/// publish, the notification, the wake-up, and whatever the receiver reads first on that
/// wake-up (fusion: the map, the attitude and the observations). Per pose the pieces add up to
/// its latency; their medians need not add up to the whole's.
#[derive(Debug, Clone, Copy, Serialize, PartialEq, Default)]
pub(crate) struct LoopStages {
    /// Poses whose trace was used (every stage said when it ran, in order).
    pub poses: usize,
    /// Poses whose every stage said when it ran but whose instants are out of order (a stamp
    /// from another clock, or a stage that stamps wrongly); not used.
    pub out_of_order: usize,
    /// Frame stamp to the detector taking the frame (with `--stamp publish`: the camera's
    /// hop).
    pub to_detector: Latency,
    /// Detection, PnP and the map's hints for the next frame.
    pub detector: Latency,
    /// Observations complete to the noise prediction taking them.
    pub to_noise: Latency,
    /// Noise prediction.
    pub noise: Latency,
    /// Covariances complete to the fusion taking them.
    pub to_fusion: Latency,
    /// Fusion.
    pub fusion: Latency,
    /// The pose complete to this receiver taking it.
    pub to_receiver: Latency,
}

/// The instants a pose's trace puts in a row: frame stamp, each stage woken and done, received.
fn instants(trace: &LoopTrace, stamp_ns: u64, received_ns: u64) -> [u64; 8] {
    [
        stamp_ns,
        trace.detector.received_ns,
        trace.detector.done_ns,
        trace.noise.received_ns,
        trace.noise.done_ns,
        trace.fusion.received_ns,
        trace.fusion.done_ns,
        received_ns,
    ]
}

impl LoopStages {
    /// The pieces of the `traced` poses' instants (each row in order), and how many traces
    /// were refused as out of order.
    fn of(traced: &[[u64; 8]], out_of_order: usize) -> Option<Self> {
        if traced.is_empty() && out_of_order == 0 {
            return None;
        }
        let piece = |i: usize| {
            let mut v: Vec<f64> = traced
                .iter()
                .map(|c| (c[i + 1] - c[i]) as f64 / 1e6)
                .collect();
            v.sort_by(f64::total_cmp);
            Latency {
                p50: percentile(&v, 0.5),
                p99: percentile(&v, 0.99),
            }
        };
        Some(Self {
            poses: traced.len(),
            out_of_order,
            to_detector: piece(0),
            detector: piece(1),
            to_noise: piece(2),
            noise: piece(3),
            to_fusion: piece(4),
            fusion: piece(5),
            to_receiver: piece(6),
        })
    }
}

/// Latency percentiles, milliseconds.
#[derive(Debug, Clone, Copy, Serialize, PartialEq, Default)]
pub(crate) struct Latency {
    /// Median.
    pub p50: Option<f64>,
    /// 99th percentile.
    pub p99: Option<f64>,
}

/// The chi-square(3) point below which 99.7 % (3 sigma) of an honest NEES falls.
const CHI2_3DOF_3SIGMA: f64 = 14.16;

fn percentile(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted.get(i).copied()
}

#[derive(Default)]
struct Tally {
    frames: usize,
    errors2: Vec<f64>,
    errors2_two: Vec<f64>,
    nees: Vec<f64>,
    two_markers: usize,
    latencies_ms: Vec<f64>,
    /// The instants of the poses whose every stage said when it ran, in order.
    traced: Vec<[u64; 8]>,
    /// Poses whose every stage said when it ran, out of order.
    out_of_order: usize,
}

/// Watches namespace `ns` for `seconds` or until `frames` poses have arrived, whichever comes
/// first, printing a live line on stderr when `live`.
///
/// # Errors
/// A transport error, as one line.
pub(crate) fn watch(
    ns: &Namespace,
    seconds: f64,
    frames: usize,
    live: bool,
    cancel: &AtomicBool,
) -> Result<Summary, String> {
    let node = node(&format!("localize-{}", std::process::id())).map_err(|e| e.to_string())?;
    let poses = POSE.subscriber(&node, ns).map_err(|e| e.to_string())?;
    let truths = FRAME_TRUTH
        .subscriber(&node, ns)
        .map_err(|e| e.to_string())?;
    let waitset = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .map_err(|e| format!("cannot create the WaitSet: {e:?}"))?;
    let g_pose = waitset
        .attach_notification(poses.listener())
        .map_err(|e| format!("{e:?}"))?;
    let g_truth = waitset
        .attach_notification(truths.listener())
        .map_err(|e| format!("{e:?}"))?;
    let start = Instant::now();
    let mut last_line = Instant::now();
    let mut truth_by_seq: HashMap<u64, FrameTruth> = HashMap::new();
    let mut truth_order: VecDeque<u64> = VecDeque::new();
    let mut t = Tally::default();
    let mut first_pose: Option<Instant> = None;
    let mut last = (0usize, 0.0f64, f64::NAN);
    while start.elapsed().as_secs_f64() < seconds
        && t.frames < frames
        && !cancel.load(Ordering::Relaxed)
    {
        let left =
            Duration::from_secs_f64((seconds - start.elapsed().as_secs_f64()).clamp(0.0, 3600.0));
        let mut error = None;
        let r = waitset.wait_and_process_once_with_timeout(
            |id| {
                if id.has_event_from(&g_pose) || id.has_event_from(&g_truth) {
                    return CallbackProgression::Stop;
                }
                CallbackProgression::Continue
            },
            left.min(Duration::from_millis(500)),
        );
        if let Err(e) = r {
            return Err(format!("the WaitSet failed: {e:?}"));
        }
        let _ = poses.drain_notifications();
        let _ = truths.drain_notifications();
        loop {
            match truths.receive() {
                Ok(Some(Delivery::Refused(_))) => {}
                Ok(Some(Delivery::Valid(s))) => {
                    truth_by_seq.insert(s.frame_seq, s);
                    truth_order.push_back(s.frame_seq);
                    if truth_order.len() > 256
                        && let Some(old) = truth_order.pop_front()
                    {
                        truth_by_seq.remove(&old);
                    }
                }
                Ok(None) => break,
                Err(e) => {
                    error = Some(e.to_string());
                    break;
                }
            }
        }
        loop {
            match poses.receive() {
                Ok(Some(Delivery::Refused(_))) => {}
                Ok(Some(Delivery::Valid(p))) => {
                    let now = monotonic_now_ns();
                    first_pose.get_or_insert_with(Instant::now);
                    t.frames += 1;
                    t.latencies_ms
                        .push(now.saturating_sub(p.source_stamp_ns) as f64 / 1e6);
                    let trace = p.trace;
                    if [trace.detector, trace.noise, trace.fusion]
                        .iter()
                        .all(StageSpan::is_set)
                    {
                        let row = instants(&trace, p.source_stamp_ns, now);
                        if row.windows(2).all(|w| w[0] <= w[1]) {
                            t.traced.push(row);
                        } else {
                            t.out_of_order += 1;
                        }
                    }
                    let n = p.marker_ids.len();
                    if p.status != FusionStatus::Ok {
                        last = (0, 0.0, f64::NAN);
                        continue;
                    }
                    if n >= 2 {
                        t.two_markers += 1;
                    }
                    let Some(truth) = truth_by_seq.get(&p.frame_seq) else {
                        continue;
                    };
                    let e =
                        Vector3::from(p.position_world_m) - Vector3::from(truth.vehicle.position_m);
                    let c = p.covariance_world_m2;
                    let cov = Matrix3::from_fn(|r, k| c[r][k]);
                    let e2 = e.norm_squared();
                    t.errors2.push(e2);
                    if n >= 2 {
                        t.errors2_two.push(e2);
                    }
                    if let Some(inv) = cov.try_inverse() {
                        t.nees.push((e.transpose() * inv * e)[(0, 0)]);
                    }
                    last = (n, p.certainty, e2.sqrt());
                }
                Ok(None) => break,
                Err(e) => {
                    error = Some(e.to_string());
                    break;
                }
            }
        }
        if let Some(e) = error {
            return Err(e);
        }
        if live && last_line.elapsed() >= Duration::from_millis(250) {
            last_line = Instant::now();
            let rate = first_pose.map_or(0.0, |f| {
                t.frames as f64 / f.elapsed().as_secs_f64().max(1e-9)
            });
            let mut err = std::io::stderr().lock();
            let _ = write!(
                err,
                "\r{:5.1} s  {:5.1} Hz  markers {}  C* {:.4}  error {:6.2} mm  frames {}   ",
                start.elapsed().as_secs_f64(),
                rate,
                last.0,
                last.1,
                last.2 * 1e3,
                t.frames
            );
            let _ = err.flush();
        }
    }
    if live {
        eprintln!();
    }
    let rms = |v: &[f64]| (!v.is_empty()).then(|| (v.iter().sum::<f64>() / v.len() as f64).sqrt());
    let mut lat = t.latencies_ms.clone();
    lat.sort_by(f64::total_cmp);
    let localized = t.errors2.len();
    Ok(Summary {
        frames: t.frames,
        rate_hz: first_pose.map_or(0.0, |f| {
            t.frames as f64 / f.elapsed().as_secs_f64().max(1e-9)
        }),
        pose_rmse_m: rms(&t.errors2),
        nees_mean: (!t.nees.is_empty()).then(|| t.nees.iter().sum::<f64>() / t.nees.len() as f64),
        within_3_sigma: (!t.nees.is_empty()).then(|| {
            t.nees.iter().filter(|&&v| v <= CHI2_3DOF_3SIGMA).count() as f64 / t.nees.len() as f64
        }),
        frames_with_two_markers: if t.frames == 0 {
            0.0
        } else {
            t.two_markers as f64 / t.frames as f64
        },
        pose_rmse_two_markers_m: rms(&t.errors2_two),
        frames_localized: localized,
        loop_latency_ms: Latency {
            p50: percentile(&lat, 0.5),
            p99: percentile(&lat, 0.99),
        },
        loop_stages_ms: LoopStages::of(&t.traced, t.out_of_order),
    })
}

/// `breadcrumb localize`: run the loop on the simulated world and measure it.
#[derive(Debug, clap::Args)]
pub(crate) struct LocalizeArgs {
    /// The graph to run [default: the built-in one, `orchestration/graphs/localize.toml`].
    #[arg(long, value_name = "FILE")]
    graph: Option<PathBuf>,
    /// How long to watch the loop, seconds (after every service is ready).
    #[arg(long, default_value_t = 20.0, allow_hyphen_values = true, value_parser = crate::args::duration_s)]
    seconds: f64,
    /// Stop early once this many poses have arrived (`--seconds` stays the limit): a run that
    /// measures a fixed number of frames whatever the machine's speed.
    #[arg(long, value_name = "N")]
    frames: Option<usize>,
    /// Namespace of the run [default: localize-PID, this process's id, so it never meets another graph].
    #[arg(long, value_name = "NS")]
    namespace: Option<String>,
    /// No live line on stderr.
    #[arg(long)]
    quiet: bool,
}

/// Runs `breadcrumb localize`.
pub(crate) fn run(a: &LocalizeArgs) -> Result<Value, Failure> {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    if !(a.seconds.is_finite() && a.seconds > 0.0) {
        return Err(Failure::bad(
            "--seconds",
            format!("{} must be positive", a.seconds),
        ));
    }
    if a.frames == Some(0) {
        return Err(Failure::bad("--frames", "0 must be positive"));
    }
    let graph = match &a.graph {
        Some(path) => Graph::load(path).map_err(|e| Failure::bad("--graph", e))?,
        None => Graph::embedded(
            "localize.toml",
            crate::experiments::built_in::GRAPHS,
            &BinarySearch::from_env(),
        )
        .map_err(|e| Failure::Run(format!("the built-in graph: {e}")))?,
    };
    let ns_text = a
        .namespace
        .clone()
        .unwrap_or_else(|| format!("localize-{}", std::process::id()));
    let ns = Namespace::new(&ns_text).map_err(|e| Failure::bad("--namespace", e))?;
    // A namespace of its own keeps its state in its run directory; a given one is the user's.
    let options = if a.namespace.is_some() {
        SupervisorOptions::for_namespace(ns.clone())
    } else {
        SupervisorOptions::ephemeral(ns.clone())
    };
    let mut options = options.map_err(|e| Failure::bad("--namespace", e))?;
    let cancel = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&cancel))
            .map_err(|e| Failure::Run(format!("cannot handle SIGINT and SIGTERM: {e}")))?;
    }
    options.cancel = Some(Arc::clone(&cancel));
    let running = supervisor::start(&graph, &options).map_err(|e| Failure::Run(e.to_string()))?;
    let summary = watch(
        &ns,
        a.seconds,
        a.frames.unwrap_or(usize::MAX),
        !a.quiet,
        &cancel,
    );
    let cpu_latency_us = running.cpu_latency_us();
    let states = running.shutdown();
    let summary = summary.map_err(Failure::Run)?;
    let mut out = serde_json::to_value(&summary)
        .map_err(|e| Failure::Run(format!("cannot print the summary: {e}")))?;
    out["namespace"] = Value::String(ns_text);
    // The graph's CPU latency request, if it asked for one and it was in force.
    out["cpu_latency_us"] = Value::from(cpu_latency_us);
    out["restarts"] = Value::from(states.iter().map(|s| u64::from(s.restarts)).sum::<u64>());
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn span(received_ns: u64, done_ns: u64) -> StageSpan {
        StageSpan {
            received_ns,
            done_ns,
        }
    }

    #[test]
    fn a_pose_trace_is_cut_into_stages_and_hops() {
        let trace = LoopTrace {
            detector: span(1_100_000, 1_900_000),
            noise: span(2_000_000, 2_020_000),
            fusion: span(2_070_000, 2_080_000),
        };
        let row = instants(&trace, 1_000_000, 2_130_000);
        assert!(row.windows(2).all(|w| w[0] <= w[1]));
        let s = LoopStages::of(&[row], 1).unwrap();
        assert_eq!((s.poses, s.out_of_order), (1, 1));
        let ms = |l: Latency| l.p50.unwrap();
        let pieces = [
            s.to_detector,
            s.detector,
            s.to_noise,
            s.noise,
            s.to_fusion,
            s.fusion,
            s.to_receiver,
        ]
        .map(ms);
        let expected = [0.1, 0.8, 0.1, 0.02, 0.05, 0.01, 0.05];
        for (p, e) in pieces.iter().zip(expected) {
            assert!((p - e).abs() < 1e-9, "{pieces:?}");
        }
        // Per pose the pieces add up to its latency.
        assert!((pieces.iter().sum::<f64>() - 1.13).abs() < 1e-9);
        assert_eq!(LoopStages::of(&[], 0), None);
    }
}
