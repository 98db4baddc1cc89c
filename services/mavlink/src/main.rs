//! `breadcrumb-mavlink`: the vehicle over MAVLink (ArduSub on a BlueROV2-class vehicle, or the
//! simulator's autopilot face).
//!
//! - From the autopilot: its heartbeat (armed, mode; `vehicle/status`), its attitude (ATTITUDE or
//!   ATTITUDE_QUATERNION, turned from NED / FRD into the world and body frames and stamped on this
//!   machine's clock, [`breadcrumb_mavlink::link::BootClock`]) on `vehicle/attitude`, and its
//!   COMMAND_ACKs, which become the manipulator's replies.
//! - To the autopilot: a heartbeat a second; each located pose of `fusion/pose` as
//!   VISION_POSITION_ESTIMATE (external navigation: the vehicle's origin in local NED, the
//!   covariance's upper triangle, the attitude with the variance of no information); each
//!   setpoint of `vehicle/setpoint` as SET_POSITION_TARGET_LOCAL_NED while the link drives the
//!   vehicle (armed, GUIDED, handed over); each manipulator command of `vehicle/manipulator` as
//!   MAV_CMD_DO_GRIPPER or MAV_CMD_DO_SET_SERVO.
//!
//! The pilot always wins: a mode change or a disarm the link did not ask for ends its driving,
//! and it never arms or takes GUIDED again by itself (`--engage` does both once, at start).

use std::time::{Duration, Instant};

use breadcrumb_fusion::localize::AttitudeHistory;
use breadcrumb_interfaces::topics::{
    ATTITUDE, MANIPULATOR, MISSION_CONTROL, POSE, SETPOINT, VEHICLE_STATUS,
};
use breadcrumb_interfaces::{
    ManipulatorReply, ManipulatorStatus, VehicleAttitude, VehicleLink, VehicleStatus,
    monotonic_now_ns, wire_text,
};
use breadcrumb_mavlink::frames::WorldHeading;
use breadcrumb_mavlink::link::{
    ARDUSUB_GUIDED, Autopilot, BootClock, Commands, Endpoint, Gripper, NoFix, Outcome, attitude_of,
    heartbeat, position_target, vision_fix,
};
use breadcrumb_mavlink::transport::{Event, Transport as Mavlink};
use breadcrumb_node::{Node, Transport};
use mavlink::dialects::ardupilotmega::{self as apm, MavMessage};

/// The vehicle link.
#[derive(Debug, clap::Parser)]
#[command(name = "breadcrumb-mavlink", version, about)]
struct Args {
    /// The autopilot's endpoint: `udpin:HOST:PORT` (BlueOS and mavlink-router send to the
    /// companion's 14550), `udpout:HOST:PORT`, `tcpin:HOST:PORT`, `tcpout:HOST:PORT` (ArduPilot
    /// SITL: `tcpout:127.0.0.1:5760`) or `serial:PATH:BAUD`.
    #[arg(long, default_value = "udpin:0.0.0.0:14550", value_parser = Endpoint::parse)]
    endpoint: Endpoint,
    /// This link's MAVLink system id (a companion computer shares the vehicle's).
    #[arg(long, default_value_t = 1)]
    system_id: u8,
    /// This link's component id (197: visual-inertial odometry).
    #[arg(long, default_value_t = 197)]
    component_id: u8,
    /// The autopilot's system id.
    #[arg(long, default_value_t = 1)]
    target_system: u8,
    /// The autopilot's component id.
    #[arg(long, default_value_t = 1)]
    target_component: u8,
    /// Bearing of the world's x axis from north, clockwise, degrees (90: the world is ENU).
    #[arg(long, default_value_t = 90.0)]
    world_heading_deg: f64,
    /// How the manipulator's commands go: `gripper` (MAV_CMD_DO_GRIPPER) or
    /// `servo:OUTPUT:GRAB_US:RELEASE_US` (MAV_CMD_DO_SET_SERVO).
    #[arg(long, default_value = "gripper", value_parser = Gripper::parse)]
    gripper: Gripper,
    /// The autopilot's heartbeat counts lost after this long, ms.
    #[arg(long, default_value_t = 2000)]
    heartbeat_timeout_ms: u64,
    /// A command unanswered this long is sent again, ms.
    #[arg(long, default_value_t = 1000)]
    command_timeout_ms: u64,
    /// Times a command is sent before it counts refused.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u8).range(1..))]
    command_attempts: u8,
    /// Set the EKF's origin once the autopilot is there (SET_GPS_GLOBAL_ORIGIN, which
    /// ArduPilot needs before it uses external navigation without a GPS): `LAT,LON,ALT_M`,
    /// degrees and metres. Left out: the operator's ground station sets it.
    #[arg(long, value_name = "LAT,LON,ALT_M", value_parser = parse_origin)]
    ekf_origin: Option<[f64; 3]>,
    /// Arm the vehicle and take GUIDED once, at start (otherwise the pilot arms it and selects
    /// GUIDED, and the link drives from then on).
    #[arg(long)]
    engage: bool,
}

fn parse_origin(spec: &str) -> Result<[f64; 3], String> {
    let v: Vec<f64> = spec
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("{spec:?}: expected LAT,LON,ALT_M"))?;
    let [lat, lon, alt] = v.as_slice() else {
        return Err(format!("{spec:?}: expected three numbers LAT,LON,ALT_M"));
    };
    if !v.iter().all(|c| c.is_finite()) || lat.abs() > 90.0 || lon.abs() > 180.0 {
        return Err(format!(
            "{spec:?}: a latitude within ±90° and a longitude within ±180°"
        ));
    }
    Ok([*lat, *lon, *alt])
}

/// How often the node looks at what the reader handed over.
const POLL: Duration = Duration::from_millis(5);

fn main() -> std::process::ExitCode {
    breadcrumb_node::main("mavlink", wiring)
}

#[expect(clippy::too_many_lines)] // the loop reads as one
#[expect(clippy::needless_pass_by_value)] // the shape breadcrumb_node::main calls
fn wiring<S: Transport>(args: Args, node: &mut Node<S>) -> anyhow::Result<()> {
    let heading = WorldHeading::from_degrees(args.world_heading_deg)
        .unwrap_or_else(|e| breadcrumb_node::usage_error("--world-heading-deg", e));
    let poses = node.input(&POSE)?;
    let setpoints = node.input(&SETPOINT)?;
    let server = node.server(&MANIPULATOR)?;
    // The operator's resume hands the vehicle back to the link after the pilot had it.
    let control = node.input(&MISSION_CONTROL)?;
    let attitude_out = node.output(&ATTITUDE)?;
    let status_out = node.output(&VEHICLE_STATUS)?;
    if node.describe_now() {
        return Ok(());
    }
    let mavlink = Mavlink::start(args.endpoint.clone(), args.system_id, args.component_id)?;
    node.ready();
    tracing::info!(
        "{} as system {} component {}, the autopilot {}/{}; world x at {}° from north",
        args.endpoint.address(),
        args.system_id,
        args.component_id,
        args.target_system,
        args.target_component,
        args.world_heading_deg
    );
    let target = (args.target_system, args.target_component);
    let send = |m: &MavMessage| mavlink.send(m);
    let started = Instant::now();
    let boot_ms = || u32::try_from(started.elapsed().as_millis()).unwrap_or(u32::MAX);
    let mut autopilot = Autopilot::default();
    let mut clock = BootClock::default();
    let mut history = AttitudeHistory::new(256);
    let mut commands: Commands<_> = Commands::new((args.system_id, args.component_id));
    let mut last_quaternion_ns = 0u64;
    let mut last_target: Option<(breadcrumb_interfaces::VehicleSetpoint, Option<Instant>)> = None;
    let mut drove = false;
    let mut resumed = 0u64;
    let mut origin_sent = false;
    let mut waiting: Option<breadcrumb_interfaces::VehicleSetpoint> = None;
    let mut engage_asked = false;
    let mut link_reason = String::new();
    let mut refused: Option<String> = None;
    let mut last_beat: Option<Instant> = None;
    let mut last_status: Option<(Instant, VehicleStatus)> = None;
    // Frames from the autopilot that did not arrive whole: refused by the parser, or missing
    // from its sequence numbers (MAVLink numbers every frame a sender sends; the crate drops a
    // frame whose checksum fails, as line noise makes it, without a word).
    let mut lost_frames: u64 = 0;
    let mut last_sequence: Option<u8> = None;
    let mut depth_m = f64::NAN;
    let retry_ns = args.command_timeout_ms.saturating_mul(1_000_000);
    node.run(&[&poses, &setpoints, &server], &[POLL], |_, ctx| {
        let now = monotonic_now_ns();
        // What the reader handed over.
        while let Some(event) = mavlink.next().map_err(anyhow::Error::msg)? {
            match event {
                Event::Open => {
                    tracing::info!("{} open", args.endpoint.address());
                    link_reason.clear();
                    last_sequence = None;
                }
                Event::Failed(why) => {
                    last_sequence = None;
                    ctx.warn("endpoint", format!("{why}; opening it again in a second"));
                    link_reason = why;
                }
                Event::Garbage(why) => {
                    lost_frames += 1;
                    ctx.warn(
                        "garbage",
                        format!(
                            "a frame refused ({lost_frames} lost so far): {why} (line noise, or \
                             a peer speaking another dialect than ardupilotmega)"
                        ),
                    );
                }
                Event::Message(h, m, received_ns) => {
                    let from_autopilot = h.system_id == u32::from(args.target_system)
                        && h.component_id == args.target_component;
                    if !from_autopilot {
                        continue;
                    }
                    // A gap in the autopilot's numbers: frames lost on the way (a step back, or
                    // one of more than half the range, is a restarted autopilot).
                    let gap =
                        last_sequence.map_or(0, |l| h.sequence.wrapping_sub(l).wrapping_sub(1));
                    last_sequence = Some(h.sequence);
                    if (1..128).contains(&gap) {
                        lost_frames += u64::from(gap);
                        ctx.warn(
                            "lost",
                            format!(
                                "{gap} frame(s) from the autopilot missing from its sequence \
                                 ({lost_frames} lost so far): line noise, or a saturated link"
                            ),
                        );
                    }
                    match m.as_ref() {
                        // ArduSub reports its depth (the pressure sensor's) as a negative
                        // altitude.
                        MavMessage::VFR_HUD(v) if v.alt.is_finite() => {
                            depth_m = -f64::from(v.alt);
                        }
                        MavMessage::HEARTBEAT(hb) => {
                            let before = autopilot.drives();
                            autopilot.on_heartbeat(hb, received_ns);
                            if autopilot.drives() && !before {
                                tracing::info!("armed and in GUIDED: the link drives");
                            }
                        }
                        MavMessage::COMMAND_ACK(ack) => {
                            if matches!(
                                ack.command,
                                apm::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM
                                    | apm::MavCmd::MAV_CMD_DO_SET_MODE
                            ) {
                                if ack.result != apm::MavResult::MAV_RESULT_ACCEPTED {
                                    let why = format!(
                                        "the autopilot refused {:?}: {:?}",
                                        ack.command, ack.result
                                    );
                                    ctx.warn("engage", &why);
                                    refused = Some(why);
                                }
                            } else if let Some(o) = commands.on_ack(ack) {
                                answer(&server, &o, ctx)?;
                            }
                        }
                        message => {
                            if let Some((boot, ned_from_frd)) = attitude_of(message) {
                                // ATTITUDE_QUATERNION is preferred while it comes (half a
                                // second); ATTITUDE stands in when its stream stops.
                                let quaternion =
                                    matches!(message, MavMessage::ATTITUDE_QUATERNION(_));
                                if quaternion {
                                    last_quaternion_ns = received_ns;
                                }
                                let fresh =
                                    received_ns.saturating_sub(last_quaternion_ns) < 500_000_000;
                                if quaternion || !fresh {
                                    let stamp_ns = clock.stamp(boot, received_ns);
                                    let q = heading.attitude_from_ned(&ned_from_frd);
                                    history.push(stamp_ns, q);
                                    let c = q.quaternion();
                                    attitude_out.publish(VehicleAttitude {
                                        stamp_ns,
                                        world_from_vehicle: [c.w, c.i, c.j, c.k],
                                    })?;
                                }
                            }
                        }
                    }
                }
            }
        }
        while let Some(c) = control.receive()? {
            if c.command == breadcrumb_interfaces::MissionCommand::Resume && c.command_id != resumed
            {
                resumed = c.command_id;
                if autopilot.pilot_override() {
                    tracing::info!("the operator hands the vehicle back to the link");
                }
                autopilot.hand_back();
            }
        }
        // The EKF's origin, once the autopilot is there. SET_GPS_GLOBAL_ORIGIN is marked
        // superseded (2025) by MAV_CMD_DO_SET_GLOBAL_ORIGIN, but the ArduSub releases in the
        // field take the message, not all of them the command.
        #[expect(deprecated)]
        if let Some([lat, lon, alt]) = args.ekf_origin
            && !origin_sent
            && autopilot.link(now, args.heartbeat_timeout_ms) == VehicleLink::Up
        {
            origin_sent = true;
            #[expect(clippy::cast_possible_truncation)] // degrees e7 and mm fit i32
            let origin = apm::SET_GPS_GLOBAL_ORIGIN_DATA {
                latitude: (lat * 1e7).round() as i32,
                longitude: (lon * 1e7).round() as i32,
                altitude: (alt * 1e3).round() as i32,
                target_system: target.0,
                time_usec: 0,
            };
            if let Err(e) = send(&MavMessage::SET_GPS_GLOBAL_ORIGIN(origin)) {
                ctx.warn("origin", e);
            }
        }
        // Engage once, when asked and the autopilot is there, and only a vehicle nobody flies:
        // one already armed in another mode is the pilot's (a restarted link must not take it).
        if args.engage
            && !engage_asked
            && autopilot.link(now, args.heartbeat_timeout_ms) == VehicleLink::Up
            && autopilot.is_ardusub()
        {
            engage_asked = true;
            if autopilot.armed() && autopilot.mode() != ARDUSUB_GUIDED {
                autopilot.pilot_has_it();
                ctx.warn(
                    "engage",
                    "the vehicle is armed in another mode: the pilot has it; --engage does nothing",
                );
            } else {
                engage(&send, target, ctx);
            }
        }
        // The fixes.
        while let Some(pose) = poses.receive()? {
            let q = history.at(pose.source_stamp_ns, 100_000_000);
            match vision_fix(&pose, q.as_ref(), &heading) {
                Ok(v) => {
                    if let Err(e) = send(&MavMessage::VISION_POSITION_ESTIMATE(v)) {
                        ctx.warn("fix", e);
                    }
                }
                Err(NoFix::Unusable(_)) => {} // nothing is sent for an unusable pose
                Err(NoFix::NoAttitude) => ctx.warn(
                    "fix",
                    format!(
                        "frame {}: no attitude from the autopilot at its stamp; no fix sent",
                        pose.frame_seq
                    ),
                ),
                Err(NoFix::NonFinite) => {
                    poses.reject("a located pose with a number that is not finite");
                }
            }
        }
        // The setpoints, while the link drives. The newest waits while it does not, and goes
        // once it does; the target is sent again once a second and on every (re-)engagement
        // (ArduSub's guided mode starts from where the vehicle is, and a datagram can be lost).
        // A take-over by the pilot forgets them: nothing old goes out after a hand-back.
        while let Some(sp) = setpoints.receive()? {
            if !autopilot.drives() {
                ctx.warn(
                    "setpoint",
                    format!(
                        "a setpoint held back until the link drives: {}",
                        autopilot.why_not(now, args.heartbeat_timeout_ms)
                    ),
                );
            }
            waiting = Some(sp);
        }
        if autopilot.pilot_override() {
            waiting = None;
            last_target = None;
        }
        let drives = autopilot.drives();
        if drives {
            if let Some(sp) = waiting.take() {
                last_target = Some((sp, None));
            }
            if let Some((sp, sent)) = last_target.as_mut()
                && (!drove || sent.is_none_or(|t| t.elapsed() >= Duration::from_secs(1)))
            {
                *sent = Some(Instant::now());
                match position_target(sp, &heading, target, boot_ms()) {
                    Ok(t) => {
                        if let Err(e) = send(&MavMessage::SET_POSITION_TARGET_LOCAL_NED(t)) {
                            ctx.warn("setpoint", e);
                        }
                    }
                    Err(e) => {
                        setpoints.reject(&e);
                        last_target = None;
                    }
                }
            }
        }
        drove = drives;
        // The manipulator.
        while let Some(request) = server.receive()? {
            let command = *request.payload();
            // Nothing is actuated before the autopilot was ever there, while the pilot has it,
            // or on a peer that is not ArduSub. A heartbeat lost for a moment is not a refusal:
            // the command waits in line and is sent --command-attempts times, and only then
            // counts refused.
            if autopilot.link(now, args.heartbeat_timeout_ms) == VehicleLink::Waiting
                || autopilot.pilot_override()
                || !autopilot.is_ardusub()
            {
                let why = autopilot.why_not(now, args.heartbeat_timeout_ms);
                answer(
                    &server,
                    &Outcome {
                        requests: vec![request],
                        command_id: command.command_id,
                        status: ManipulatorStatus::Refused,
                        why: Some(why),
                    },
                    ctx,
                )?;
                continue;
            }
            let operation = command.operation.get().unwrap_or_default();
            let message = args.gripper.command(operation, target);
            if let Some(o) = commands.add(command, message, request) {
                answer(&server, &o, ctx)?;
            }
        }
        loop {
            match commands.due(now, retry_ns, args.command_attempts) {
                Ok(Some(c)) => {
                    if let Err(e) = send(&MavMessage::COMMAND_LONG(c)) {
                        ctx.warn("manipulator", e);
                    }
                    break;
                }
                Ok(None) => break,
                Err(o) => answer(&server, &o, ctx)?,
            }
        }
        // The link's heartbeat, once a second.
        if last_beat.is_none_or(|t| t.elapsed() >= Duration::from_secs(1)) {
            last_beat = Some(Instant::now());
            if let Err(e) = send(&heartbeat()) {
                ctx.warn("heartbeat", e);
            }
        }
        // The vehicle's status, on a change and once a second.
        let link = if link_reason.is_empty() {
            autopilot.link(now, args.heartbeat_timeout_ms)
        } else {
            VehicleLink::Failed
        };
        if autopilot.drives() {
            refused = None;
        }
        let reason = if !link_reason.is_empty() {
            link_reason.clone()
        } else if let Some(why) = &refused {
            why.clone()
        } else {
            autopilot.why_not(now, args.heartbeat_timeout_ms)
        };
        let status = VehicleStatus {
            stamp_ns: now,
            link: link.into(),
            armed: autopilot.armed().into(),
            guided: (autopilot.mode() == ARDUSUB_GUIDED).into(),
            pilot_override: autopilot.pilot_override().into(),
            mode: autopilot.mode(),
            heartbeat_age_ms: autopilot.heartbeat_age_ms(now).unwrap_or(u64::MAX),
            sent: mavlink.sent(),
            received: mavlink.received(),
            lost: lost_frames,
            depth_m,
            reason: wire_text(&reason),
        };
        let changed = last_status.as_ref().is_none_or(|(t, s)| {
            t.elapsed() >= Duration::from_secs(1)
                || (
                    s.link,
                    s.armed,
                    s.guided,
                    s.pilot_override,
                    s.mode,
                    &s.reason,
                ) != (
                    status.link,
                    status.armed,
                    status.guided,
                    status.pilot_override,
                    status.mode,
                    &status.reason,
                )
        });
        if changed {
            status_out.publish(status.clone())?;
            last_status = Some((Instant::now(), status));
        }
        Ok(())
    })
}

/// Arms the vehicle and selects GUIDED (`--engage`, once).
fn engage<S: Transport>(
    send: &impl Fn(&MavMessage) -> Result<(), String>,
    target: (u8, u8),
    ctx: &mut breadcrumb_node::Ctx<'_, S>,
) {
    let arm = apm::COMMAND_LONG_DATA {
        command: apm::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        param1: 1.0,
        target_system: target.0,
        target_component: target.1,
        ..Default::default()
    };
    let mode = apm::COMMAND_LONG_DATA {
        command: apm::MavCmd::MAV_CMD_DO_SET_MODE,
        param1: f32::from(apm::MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits()),
        #[expect(clippy::cast_precision_loss)] // a small mode number
        param2: ARDUSUB_GUIDED as f32,
        target_system: target.0,
        target_component: target.1,
        ..Default::default()
    };
    for c in [arm, mode] {
        if let Err(e) = send(&MavMessage::COMMAND_LONG(c)) {
            ctx.warn("engage", e);
        }
    }
}

/// Answers every request of `outcome`, saying why a refusal was.
fn answer<S: Transport>(
    server: &breadcrumb_interfaces::topics::Server<
        S,
        breadcrumb_interfaces::ManipulatorCommand,
        ManipulatorReply,
    >,
    outcome: &Outcome<
        breadcrumb_interfaces::topics::Request<
            S,
            breadcrumb_interfaces::ManipulatorCommand,
            ManipulatorReply,
        >,
    >,
    ctx: &mut breadcrumb_node::Ctx<'_, S>,
) -> anyhow::Result<()> {
    if let Some(why) = &outcome.why {
        ctx.warn(
            "manipulator",
            format!("command {}: {why}", outcome.command_id),
        );
    }
    for r in &outcome.requests {
        server.reply(
            r,
            ManipulatorReply {
                command_id: outcome.command_id,
                status: outcome.status.into(),
            },
        )?;
    }
    Ok(())
}

#[cfg(test)]
#[path = "wiring_tests.rs"]
mod wiring_tests;
