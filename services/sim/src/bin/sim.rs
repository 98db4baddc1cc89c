//! `breadcrumb-sim`: the simulated world as a service. It flies the vehicle (along a path, or
//! to the setpoints of `vehicle/setpoint` under a speed-limited, noisy position controller),
//! carries out manipulator commands (`vehicle/manipulator`: pick up and put down markers, place
//! blocks, when the vehicle is over the slot), and publishes the ground truth (`sim/world`:
//! vehicle, markers, blocks) and the AHRS attitude (`vehicle/attitude`, with optional noise) at a
//! fixed rate. Set-up and motion: [`breadcrumb_sim::service`].

use std::time::{Duration, Instant};

use breadcrumb_interfaces::topics::{ATTITUDE, MANIPULATOR, SETPOINT, SIM_WORLD};
use breadcrumb_interfaces::{VehicleAttitude, monotonic_now_ns};
use breadcrumb_node::Wake;
use breadcrumb_node::args::{non_negative, positive};
use breadcrumb_node::{Node, Transport};
use breadcrumb_sim::autopilot::Autopilot;
use breadcrumb_sim::manipulator::Manipulator;
use breadcrumb_sim::service::{AhrsNoise, Motion, MotionSpec, export_map, world_from_spec};
use breadcrumb_sim::world::pose_from_nalgebra;

/// The simulated world and vehicle.
#[derive(Debug, clap::Parser)]
#[command(name = "breadcrumb-sim", version, about)]
struct Args {
    /// The world: `field:NX,NY,SPACING` (NX x NY markers, SPACING cells apart, ids from 0) or a
    /// world file (JSON: `{"markers":[{"id":0,"slot":[i,j,k]}],"blocks":[[i,j,k]]}`).
    #[arg(long, default_value = "field:4,3,3")]
    world: String,
    #[command(flatten)]
    motion: MotionSpec,
    /// Rate of the truth and attitude, Hz (at most 1000).
    #[arg(long, default_value_t = 100.0, value_parser = positive)]
    rate_hz: f64,
    /// AHRS noise, degrees (one standard deviation per axis).
    #[arg(long, default_value_t = 0.0, value_parser = non_negative)]
    ahrs_noise_deg: f64,
    /// Write the world's markers as a bookkeeping initial map (`{"markers":[...]}`) to this
    /// file before starting, so the marker map starts equal to the truth.
    #[arg(long, value_name = "FILE")]
    export_map: Option<std::path::PathBuf>,
    /// Speak MAVLink as ArduSub on this endpoint (e.g. `udpout:127.0.0.1:14550`, where
    /// `breadcrumb-mavlink` listens) instead of serving `vehicle/setpoint`,
    /// `vehicle/manipulator` and `vehicle/attitude`: the attitude, heartbeat and
    /// acknowledgements go out as MAVLink, and guided-mode targets and gripper commands come
    /// in (with `--path setpoint`).
    #[arg(long, value_name = "ENDPOINT", value_parser = breadcrumb_mavlink::link::Endpoint::parse)]
    autopilot: Option<breadcrumb_mavlink::link::Endpoint>,
    /// With `--autopilot`: bearing of the world's x axis from north, clockwise, degrees (as
    /// the link's `--world-heading-deg`).
    #[arg(long, default_value_t = 90.0)]
    world_heading_deg: f64,
}

fn main() -> std::process::ExitCode {
    breadcrumb_node::main("sim", wiring)
}

#[expect(clippy::needless_pass_by_value)] // the shape breadcrumb_node::main calls
fn wiring<S: Transport>(args: Args, node: &mut Node<S>) -> anyhow::Result<()> {
    if args.rate_hz > 1000.0 {
        breadcrumb_node::usage_error("--rate-hz", format!("{} is above 1000", args.rate_hz));
    }
    // The ports first: they depend on the arguments only, so `--describe` needs no world
    // file (the supervisor asks before the run's files exist).
    let truth = node.output(&SIM_WORLD)?;
    // As ArduSub over MAVLink, the simulator opens none of the vehicle's topics.
    let ports = args.autopilot.is_none();
    let attitude = ports.then(|| node.output(&ATTITUDE)).transpose()?;
    let follows = args.motion.follows_setpoints();
    let setpoints = (follows && ports)
        .then(|| node.input(&SETPOINT))
        .transpose()?;
    let server = ports.then(|| node.server(&MANIPULATOR)).transpose()?;
    let heading = breadcrumb_mavlink::frames::WorldHeading::from_degrees(args.world_heading_deg)
        .unwrap_or_else(|e| breadcrumb_node::usage_error("--world-heading-deg", e));
    if args.autopilot.is_some() && !follows {
        breadcrumb_node::usage_error(
            "--autopilot",
            "the autopilot follows targets: add --path setpoint",
        );
    }
    if node.describe_now() {
        return Ok(()); // before the world file is read or the map exported
    }
    let mut w = world_from_spec(&args.world)?;
    let mut motion = Motion::from_spec(&args.motion, &w)?;
    if let Some(file) = &args.export_map {
        export_map(&w, file)?;
    }
    let mut manipulator = Manipulator::default();
    let mut autopilot = args
        .autopilot
        .clone()
        .map(|e| Autopilot::start(e, heading, args.motion.max_speed_m_s))
        .transpose()?;
    let mut noise = AhrsNoise::new(args.motion.seed, args.ahrs_noise_deg.to_radians());
    let (started, mut last_tick) = (Instant::now(), Instant::now());
    let mut tick = |w: &mut breadcrumb_sim::World,
                    manipulator: &mut Manipulator,
                    mut ctx: Option<&mut breadcrumb_node::Ctx<'_, S>>|
     -> anyhow::Result<()> {
        let dt = last_tick.elapsed().as_secs_f64();
        last_tick = Instant::now();
        if let Some(setpoints) = &setpoints
            && let Some(sp) = setpoints.latest()?
            && let Err(e) = motion.set_target(&sp)
        {
            setpoints.reject(&e);
            if let Some(ctx) = ctx.as_deref_mut() {
                ctx.warn("setpoint", e);
            }
        }
        let (p, q) = motion.pose(started.elapsed().as_secs_f64(), dt);
        w.vehicle = pose_from_nalgebra(&p, &q);
        let now = monotonic_now_ns();
        truth.publish(w.to_message(now)?)?;
        let world_from_vehicle = noise.measure(&q);
        if let Some(attitude) = &attitude {
            attitude.publish(VehicleAttitude {
                stamp_ns: now,
                world_from_vehicle,
            })?;
        }
        if let Some(a) = autopilot.as_mut() {
            let problems = a
                .tick(w, &mut motion, manipulator, world_from_vehicle)
                .map_err(anyhow::Error::msg)?;
            if let Some(ctx) = ctx {
                for p in problems {
                    ctx.warn("autopilot", p);
                }
            }
        }
        Ok(())
    };
    tick(&mut w, &mut manipulator, None)?;
    node.ready();
    let (markers, blocks) = (w.markers.len(), w.block_count());
    tracing::info!(
        "{markers} markers, {blocks} blocks, path {:?}, {} Hz",
        args.motion.path,
        args.rate_hz
    );
    let period = Duration::from_secs_f64(1.0 / args.rate_hz);
    let wakers: Vec<&dyn breadcrumb_node::Wakeable<S>> = match &server {
        Some(server) => vec![server],
        None => vec![],
    };
    node.run(&wakers, &[period], |wake, ctx| {
        if wake == Wake::Timer(0) {
            return tick(&mut w, &mut manipulator, Some(ctx));
        }
        let Some(server) = &server else {
            return Ok(());
        };
        while let Some(active) = server.receive()? {
            let reply = manipulator.respond(&mut w, active.payload());
            if let Err(e) = server.reply(&active, reply) {
                ctx.warn(
                    "reply",
                    format!("the manipulator reply was not delivered: {e}"),
                );
            }
        }
        Ok(())
    })
}
