//! `breadcrumb-mission`: carries out the plan of `planner/plan` (or the one its progress file
//! holds) on the vehicle: setpoints on `vehicle/setpoint`, manipulator commands on
//! `vehicle/manipulator`, the fused pose of `fusion/pose`, marker changes to bookkeeping, its
//! status on `mission/status`. Progress is saved after every step; after a restart it resumes.
//! The flight runs in the runtime's blocking mode ([`breadcrumb_node::Node::keep_going`]); once
//! done it stays up, idle, so a supervisor does not restart a finished mission.

use std::path::PathBuf;
use std::time::Duration;

use breadcrumb_interfaces::topics::{
    MANIPULATOR, MARKER_MAP, MARKER_REQUESTS, MISSION_CONTROL, MISSION_STATUS, PLAN, POSE,
    SETPOINT, VEHICLE_STATUS,
};
use breadcrumb_mission::ports::Watch;
use breadcrumb_mission::ports::{
    FlightPorts, fly, on_change_or_every, status_message, wait_for_map, wait_for_plan,
};
use breadcrumb_mission::{MissionConfig, MissionError, ProgressStore, Report, SafeAction};
use breadcrumb_node::args;
use breadcrumb_node::{Node, Transport};

/// The mission service.
#[derive(Debug, clap::Parser)]
#[command(name = "breadcrumb-mission", version, about)]
struct Args {
    /// Progress file (created on the first step; a restart resumes from it).
    #[arg(long, value_name = "FILE")]
    progress: PathBuf,
    /// Certainty a step needs.
    #[arg(long, default_value_t = 0.92, value_parser = args::open_unit)]
    required_certainty: f64,
    /// Camera height above the surface worked on, metres.
    #[arg(long, default_value_t = 1.0, value_parser = args::positive)]
    standoff: f64,
    /// Oldest usable pose, milliseconds.
    #[arg(long, default_value_t = 500)]
    max_pose_age_ms: u64,
    /// How close the fused pose must be to the site to act, metres.
    #[arg(long, default_value_t = 0.05, value_parser = args::positive)]
    tolerance: f64,
    /// Flying speed, m/s.
    #[arg(long, default_value_t = 0.5, value_parser = args::positive)]
    speed: f64,
    /// How long a peer may take to answer before the request is sent again, milliseconds.
    #[arg(long, default_value_t = 2000, value_parser = clap::value_parser!(u64).range(10..))]
    reply_timeout_ms: u64,
    /// Go on with a marker store other than the one the progress was made against.
    #[arg(long)]
    accept_store_reset: bool,
    /// The vehicle: `sim` (its topics, nothing more to watch) or `mavlink` (also its link's
    /// `vehicle/status`: the mission holds while the link has no heartbeat or does not drive
    /// the vehicle, and pauses when the pilot takes it over).
    #[arg(long, default_value = "sim", value_parser = ["sim", "mavlink"])]
    vehicle: String,
    /// A hold (no certain pose, or no vehicle link) longer than this ends in `--safe-action`,
    /// seconds.
    #[arg(long, default_value_t = 60.0, value_parser = args::positive)]
    safe_after_s: f64,
    /// What a long hold ends in: `hold` (hold on, saying so) or `abort` (end the mission).
    #[arg(long, default_value = "hold", value_parser = SafeAction::parse)]
    safe_action: SafeAction,
}

fn main() -> std::process::ExitCode {
    breadcrumb_node::main("mission", wiring)
}

fn wiring<S: Transport>(args: Args, node: &mut Node<S>) -> anyhow::Result<()> {
    let status = node.output(&MISSION_STATUS)?;
    let (setpoints, manipulator) = (node.output(&SETPOINT)?, node.client(&MANIPULATOR)?);
    let (poses, book) = (node.input(&POSE)?, node.client(&MARKER_REQUESTS)?);
    let (plans, maps) = (node.input_slice(&PLAN)?, node.input(&MARKER_MAP)?);
    let control = node.input(&MISSION_CONTROL)?;
    let vehicle = (args.vehicle == "mavlink")
        .then(|| node.input(&VEHICLE_STATUS))
        .transpose()?;
    if node.describe_now() {
        return Ok(()); // before the progress file is read
    }
    let store = ProgressStore::new(args.progress);
    let saved = store.load()?;
    node.ready();
    let acknowledged = std::rc::Rc::new(std::cell::Cell::new(0u64));
    let say = |r: &Report, plan_id| {
        let message = status_message(r, plan_id, args.required_certainty, acknowledged.get());
        if let Err(e) = status.publish(message) {
            tracing::warn!("status not published: {e}");
        }
    };
    let mut progress = if let Some(p) = saved {
        tracing::info!("resuming {}", p.summary());
        p
    } else {
        let Some(p) = wait_for_plan(node, &plans, |r| say(r, 0))? else {
            return Ok(()); // stopped (or --describe)
        };
        tracing::info!("plan {} with {} actions", p.plan_id, p.actions.len());
        store.save(&p)?;
        p
    };
    // The build runs against one marker store (its epoch); a store lost mid-build is refused.
    let Some(map) = wait_for_map(node, &maps, |r| say(r, progress.plan_id))? else {
        return Ok(()); // stopped
    };
    if progress.follow_store(map.epoch, args.accept_store_reset)? {
        store.save(&progress)?;
    }
    let config = MissionConfig {
        cell_size_m: progress.cell_size_m,
        standoff_m: args.standoff,
        required_certainty: args.required_certainty,
        max_pose_age_ms: args.max_pose_age_ms,
        arrive_tolerance_m: args.tolerance,
        speed_m_s: args.speed,
        safe_after_s: args.safe_after_s,
        safe_action: args.safe_action,
    };
    let plan_id = progress.plan_id;
    let timeout = Duration::from_millis(args.reply_timeout_ms);
    // Every change of state at once, otherwise ten a second.
    let mut report = on_change_or_every(Duration::from_millis(100), |r| say(r, plan_id));
    let ports = FlightPorts {
        setpoints,
        manipulator,
        poses,
        book,
        timeout,
        watch: Watch::new(control, vehicle, std::rc::Rc::clone(&acknowledged)),
    };
    let flown = fly(node, ports, config, store, &mut report, &mut progress);
    match flown {
        Ok(()) => {
            let (b, m) = (progress.blocks_placed, progress.markers_moved);
            tracing::info!("done: {b} blocks placed, {m} markers moved");
        }
        Err(MissionError::Stopped) => return Ok(()),
        // Ended where it stood, its status said: it stays up, idle (a restart would resume).
        Err(MissionError::Aborted(why)) => tracing::warn!("aborted: {why}"),
        Err(e) => return Err(e.into()),
    }
    node.run(&[], &[], |_, _| Ok(()))
}
