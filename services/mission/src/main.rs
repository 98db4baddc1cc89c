//! `breadcrumb-mission`: carries out the plan of `planner/plan` (or the one its progress file
//! holds) on the simulated vehicle: setpoints on `vehicle/setpoint`, manipulator commands on
//! `vehicle/manipulator`, the fused pose of `fusion/pose`, marker changes to bookkeeping, its
//! status on `mission/status`. Progress is saved after every step; after a restart it resumes.
//!
//! The simulated vehicle is one implementation of the mission's `Vehicle` trait; a real vehicle's
//! driver implements the same two calls.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use breadcrumb_interfaces::process::{announce_ready, namespace_from_env, node};
use breadcrumb_interfaces::topics::{
    Client, MANIPULATOR, MARKER_REQUESTS, MISSION_STATUS, PLAN, POSE, Publisher, SETPOINT,
    Subscriber,
};
use breadcrumb_interfaces::{
    ManipulatorCommand, ManipulatorReply, ManipulatorStatus, MarkerReply, MarkerRequest,
    MissionState, MissionStatus, Namespace, PlanAction, PlanHeader, PoseEstimate, VehicleSetpoint,
    monotonic_now_ns,
};
use breadcrumb_mission::{
    Bookkeeping, Localization, Mission, MissionConfig, MissionError, Progress, ProgressStore,
    Report, Site, Vehicle,
};
use clap::Parser;
use iceoryx2::node::Node;
use iceoryx2::prelude::ipc;
use iceoryx2_bb_container::string::{StaticString, String as _};

/// The mission service.
#[derive(Debug, Parser)]
#[command(name = "breadcrumb-mission", version, about)]
struct Args {
    /// Progress file (created on the first step; a restart resumes from it).
    #[arg(long, value_name = "FILE")]
    progress: PathBuf,
    /// Certainty a step needs.
    #[arg(long, default_value_t = 0.92)]
    required_certainty: f64,
    /// Camera height above the surface worked on, metres.
    #[arg(long, default_value_t = 1.0)]
    standoff: f64,
    /// Oldest usable pose, milliseconds.
    #[arg(long, default_value_t = 500)]
    max_pose_age_ms: u64,
    /// How close the fused pose must be to the site to act, metres.
    #[arg(long, default_value_t = 0.05)]
    tolerance: f64,
    /// Flying speed, m/s.
    #[arg(long, default_value_t = 0.5)]
    speed: f64,
    /// How long a peer may take to answer before the request is sent again, milliseconds.
    #[arg(long, default_value_t = 2000)]
    reply_timeout_ms: u64,
}

/// Sends again (same id: idempotent) until answered or stopped.
fn with_retries<T>(
    stop: &AtomicBool,
    what: &str,
    mut attempt: impl FnMut() -> Result<T, breadcrumb_interfaces::TransportError>,
) -> Result<T, MissionError> {
    let mut said = false;
    loop {
        match attempt() {
            Ok(v) => return Ok(v),
            Err(e) => {
                if stop.load(Ordering::Relaxed) {
                    return Err(MissionError::Stopped);
                }
                if !said {
                    eprintln!("mission: {what}: {e}; sending again until it answers");
                    said = true;
                }
            }
        }
    }
}

struct SimVehicle {
    setpoints: Publisher<ipc::Service, VehicleSetpoint, ()>,
    manipulator: Client<ipc::Service, ManipulatorCommand, ManipulatorReply>,
    timeout: Duration,
    stop: Arc<AtomicBool>,
}

impl Vehicle for SimVehicle {
    fn go_to(&mut self, site: &Site, speed_m_s: f64) -> Result<(), MissionError> {
        self.setpoints
            .publish(VehicleSetpoint {
                stamp_ns: monotonic_now_ns(),
                position_m: site.position_m,
                yaw_rad: site.yaw_rad,
                max_speed_m_s: speed_m_s,
            })
            .map_err(|e| MissionError::Vehicle(e.to_string()))
    }

    fn manipulate(
        &mut self,
        command: ManipulatorCommand,
    ) -> Result<ManipulatorStatus, MissionError> {
        let (client, timeout) = (&self.manipulator, self.timeout);
        let reply = with_retries(&self.stop, "the manipulator", || {
            let pending = client.request(command)?;
            client.wait_reply(&pending, timeout)
        })?;
        Ok(reply.status)
    }
}

struct Poses {
    sub: Subscriber<ipc::Service, PoseEstimate, ()>,
}

impl Localization for Poses {
    fn next_pose(&mut self, timeout: Duration) -> Result<Option<PoseEstimate>, MissionError> {
        let err = |e: String| MissionError::Localization(e);
        let mut newest = self.sub.latest().map_err(|e| err(e.to_string()))?;
        if newest.is_none() {
            // Block on the pose topic's event, not in a busy loop.
            self.sub
                .listener()
                .timed_wait(|_| {}, timeout)
                .map_err(|e| err(format!("{e:?}")))?;
            newest = self.sub.latest().map_err(|e| err(e.to_string()))?;
        }
        Ok(newest.map(|s| (*s).clone()))
    }
}

struct Book {
    client: Client<ipc::Service, MarkerRequest, MarkerReply>,
    timeout: Duration,
    stop: Arc<AtomicBool>,
}

impl Bookkeeping for Book {
    fn request(&mut self, request: MarkerRequest) -> Result<MarkerReply, MissionError> {
        let (client, timeout) = (&self.client, self.timeout);
        with_retries(&self.stop, "bookkeeping", || {
            let pending = client.request(request)?;
            client.wait_reply(&pending, timeout)
        })
    }
}

/// Waits for a plan on `planner/plan`.
fn wait_for_plan(
    node: &Node<ipc::Service>,
    ns: &Namespace,
    stop: &AtomicBool,
    status: &Publisher<ipc::Service, MissionStatus, ()>,
) -> Result<Option<(PlanHeader, Vec<PlanAction>)>> {
    let plans = PLAN.subscriber(node, ns)?;
    let mut last_say = Instant::now() - Duration::from_secs(10);
    while !stop.load(Ordering::Relaxed) {
        let mut newest = None;
        while let Some(s) = plans.receive()? {
            newest = Some((*s.user_header(), s.payload().to_vec()));
        }
        if newest.is_some() {
            return Ok(newest);
        }
        if last_say.elapsed() > Duration::from_secs(1) {
            publish_status(
                status,
                &Report {
                    state: MissionState::Idle,
                    next_action: 0,
                    actions_total: 0,
                    blocks_placed: 0,
                    markers_moved: 0,
                    certainty: 0.0,
                    reason: "waiting for a plan on planner/plan".to_owned(),
                },
                0,
                0.0,
            );
            last_say = Instant::now();
        }
        plans
            .listener()
            .timed_wait(|_| {}, Duration::from_millis(200))
            .map_err(|e| anyhow::anyhow!("planner/plan: wait failed: {e:?}"))?;
    }
    Ok(None)
}

fn publish_status(
    status: &Publisher<ipc::Service, MissionStatus, ()>,
    r: &Report,
    plan_id: u64,
    required: f64,
) {
    let mut reason = StaticString::new();
    // Cut at a character boundary to the capacity.
    let mut text = r.reason.as_str();
    while text.len() > breadcrumb_interfaces::REASON_CAPACITY {
        let mut end = breadcrumb_interfaces::REASON_CAPACITY;
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        text = &text[..end];
    }
    let _ = reason.push_bytes(text.as_bytes());
    let msg = MissionStatus {
        stamp_ns: monotonic_now_ns(),
        plan_id,
        state: r.state,
        next_action: r.next_action,
        actions_total: r.actions_total,
        blocks_placed: r.blocks_placed,
        markers_moved: r.markers_moved,
        certainty: r.certainty,
        required_certainty: required,
        reason,
    };
    if let Err(e) = status.publish(msg) {
        eprintln!("mission: status not published: {e}");
    }
}

fn main() -> Result<()> {
    let args = Args::parse();
    if !(args.required_certainty > 0.0 && args.required_certainty < 1.0) {
        bail!(
            "--required-certainty {} must lie strictly between 0 and 1",
            args.required_certainty
        );
    }
    for (name, v) in [
        ("--standoff", args.standoff),
        ("--tolerance", args.tolerance),
        ("--speed", args.speed),
    ] {
        if !(v.is_finite() && v > 0.0) {
            bail!("{name} {v} must be positive");
        }
    }
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop)).context("cannot handle signals")?;
    }
    let store = ProgressStore::new(&args.progress);
    let saved = store.load()?;

    let ns = namespace_from_env()?;
    let node = node("mission")?;
    let status = MISSION_STATUS.publisher(&node, &ns)?;
    let timeout = Duration::from_millis(args.reply_timeout_ms.max(10));
    let vehicle = SimVehicle {
        setpoints: SETPOINT.publisher(&node, &ns)?,
        manipulator: MANIPULATOR.client(&node, &ns)?,
        timeout,
        stop: Arc::clone(&stop),
    };
    let poses = Poses {
        sub: POSE.subscriber(&node, &ns)?,
    };
    let book = Book {
        client: MARKER_REQUESTS.client(&node, &ns)?,
        timeout,
        stop: Arc::clone(&stop),
    };
    announce_ready();

    let mut progress = match saved {
        Some(p) => {
            eprintln!(
                "mission: resuming plan {} at action {} of {}{}",
                p.plan_id,
                p.next_action,
                p.actions.len(),
                if p.picked_up {
                    " (marker picked up)"
                } else {
                    ""
                }
            );
            p
        }
        None => {
            let Some((header, actions)) = wait_for_plan(&node, &ns, &stop, &status)? else {
                return Ok(());
            };
            eprintln!(
                "mission: plan {} with {} actions",
                header.plan_id,
                actions.len()
            );
            let p = Progress::start(header.plan_id, header.cell_size_m, &actions);
            store.save(&p)?;
            p
        }
    };
    let config = MissionConfig {
        cell_size_m: progress.cell_size_m,
        standoff_m: args.standoff,
        required_certainty: args.required_certainty,
        max_pose_age_ms: args.max_pose_age_ms,
        arrive_tolerance_m: args.tolerance,
        speed_m_s: args.speed,
    };
    let plan_id = progress.plan_id;
    let mut last: Option<(MissionState, Instant)> = None;
    let mut report = |r: &Report| {
        // Every change of state at once, otherwise ten a second.
        let due =
            last.is_none_or(|(s, t)| s != r.state || t.elapsed() >= Duration::from_millis(100));
        if due {
            publish_status(&status, r, plan_id, args.required_certainty);
            last = Some((r.state, Instant::now()));
        }
    };
    let stop_flag = Arc::clone(&stop);
    let should_stop = move || stop_flag.load(Ordering::Relaxed);
    let mut mission = Mission {
        vehicle,
        localization: poses,
        bookkeeping: book,
        config,
        store,
        report: &mut report,
        stop: &should_stop,
    };
    match mission.run(&mut progress) {
        Ok(()) => {
            eprintln!(
                "mission: done: {} blocks placed, {} markers moved",
                progress.blocks_placed, progress.markers_moved
            );
        }
        Err(MissionError::Stopped) => return Ok(()),
        Err(e) => return Err(e.into()),
    }
    // Done: stay up (idle, not spinning) so the supervisor does not restart a finished mission.
    while !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(200));
    }
    Ok(())
}
