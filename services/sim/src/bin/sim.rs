//! `breadcrumb-sim`: the simulated world as a service. It flies the vehicle (along a path, or
//! to the setpoints of `vehicle/setpoint` under a speed-limited, noisy position controller),
//! carries out manipulator commands (`vehicle/manipulator`: pick up and put down markers, place
//! blocks, when the vehicle is over the slot), and publishes the ground truth (`sim/world`:
//! vehicle, markers, blocks) and the AHRS attitude (`vehicle/attitude`, with optional noise) at a
//! fixed rate, blocking in a WaitSet between ticks.

use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use breadcrumb_interfaces::process::{announce_ready, namespace_from_env, node};
use breadcrumb_interfaces::topics::{ATTITUDE, MANIPULATOR, SETPOINT, SIM_WORLD};
use breadcrumb_interfaces::{VehicleAttitude, monotonic_now_ns};
use breadcrumb_sim::World;
use breadcrumb_sim::control::{ControlLimits, Controlled};
use breadcrumb_sim::manipulator::Manipulator;
use breadcrumb_sim::vehicle::Path;
use breadcrumb_sim::world::pose_from_nalgebra;
use clap::Parser;
use iceoryx2::prelude::{CallbackProgression, WaitSetBuilder};
use iceoryx2::waitset::WaitSetRunResult;
use nalgebra::{Point3, UnitQuaternion, Vector3};

/// The simulated world and vehicle.
#[derive(Debug, Parser)]
#[command(name = "breadcrumb-sim", version, about)]
struct Args {
    /// The world: `field:NX,NY,SPACING` (NX x NY markers, SPACING cells apart, ids from 0) or a
    /// world file (JSON: `{"markers":[{"id":0,"slot":[i,j,k]}],"blocks":[[i,j,k]]}`).
    #[arg(long, default_value = "field:4,3,3")]
    world: String,
    /// The path: `lawnmower` (over the marker field), `hover:X,Y,Z[,YAW]`, or
    /// `setpoint[:X,Y,Z]` (start there, then follow `vehicle/setpoint`).
    #[arg(long, default_value = "lawnmower")]
    path: String,
    /// Flying height above the foundation, metres (lawnmower).
    #[arg(long, default_value_t = 1.0)]
    altitude: f64,
    /// Speed along the path, m/s (lawnmower).
    #[arg(long, default_value_t = 0.15)]
    speed: f64,
    /// Rate of the truth and attitude, Hz.
    #[arg(long, default_value_t = 100.0)]
    rate_hz: f64,
    /// AHRS noise, degrees (one standard deviation per axis).
    #[arg(long, default_value_t = 0.0)]
    ahrs_noise_deg: f64,
    /// Speed limit of the position controller, m/s (setpoint mode).
    #[arg(long, default_value_t = 0.5)]
    max_speed: f64,
    /// Control noise: standard deviation of the position disturbance, metres (setpoint mode).
    #[arg(long, default_value_t = 0.004)]
    control_noise: f64,
    /// Seed of the AHRS noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Write the world's markers as a bookkeeping initial map (`{"markers":[...]}`) to this
    /// file before starting, so the marker map starts equal to the truth.
    #[arg(long, value_name = "FILE")]
    export_map: Option<std::path::PathBuf>,
}

fn export_map(w: &World, path: &std::path::Path) -> Result<()> {
    let markers: Vec<serde_json::Value> = w
        .markers
        .iter()
        .map(|m| {
            serde_json::json!({"id": m.id, "in_gripper": m.in_gripper, "pose": {
                "x_m": m.pose.x_m, "y_m": m.pose.y_m, "z_m": m.pose.z_m, "yaw_rad": m.pose.yaw_rad}})
        })
        .collect();
    let text = serde_json::to_string_pretty(&serde_json::json!({ "markers": markers }))?;
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, text).with_context(|| format!("--export-map {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("--export-map {}", path.display()))?;
    Ok(())
}

fn parse_list(text: &str, what: &str) -> Result<Vec<f64>> {
    text.split(',')
        .map(|v| {
            v.trim()
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .with_context(|| format!("{what}: {v:?} is not a finite number"))
        })
        .collect()
}

fn world(spec: &str) -> Result<World> {
    let Some(rest) = spec.strip_prefix("field:") else {
        let text = std::fs::read_to_string(spec).with_context(|| format!("--world {spec}"))?;
        return Ok(World::from_json(&text, spec)?);
    };
    let v = parse_list(rest, "--world")?;
    let [nx, ny, spacing] = v.as_slice() else {
        bail!("--world {spec:?}: expected three numbers NX,NY,SPACING");
    };
    let ok = |x: f64| x >= 1.0 && x.fract() == 0.0 && x <= 64.0;
    if !(ok(*nx) && ok(*ny) && ok(*spacing)) {
        bail!("--world {spec:?}: NX, NY and SPACING must be whole numbers from 1 to 64");
    }
    let w = World::marker_field(*nx as u32, *ny as u32, *spacing as i32);
    w.validate().with_context(|| format!("--world {spec:?}"))?;
    Ok(w)
}

/// How the vehicle moves.
enum Motion {
    Path(Path),
    Setpoint(Box<Controlled>),
}

fn motion(args: &Args, w: &World) -> Result<Motion> {
    if let Some(rest) = args.path.strip_prefix("setpoint") {
        if !(args.max_speed.is_finite() && args.max_speed > 0.0) {
            bail!("--max-speed {} must be positive", args.max_speed);
        }
        if !(args.control_noise.is_finite() && args.control_noise >= 0.0) {
            bail!("--control-noise {} must be 0 or more", args.control_noise);
        }
        let start = if let Some(xyz) = rest.strip_prefix(':') {
            match parse_list(xyz, "--path")?.as_slice() {
                [x, y, z] => Point3::new(*x, *y, *z),
                _ => bail!("--path {:?}: expected setpoint:X,Y,Z", args.path),
            }
        } else if rest.is_empty() {
            // Above the markers' centre.
            let n = w.markers.len().max(1) as f64;
            let (sx, sy) = w
                .markers
                .iter()
                .fold((0.0, 0.0), |(x, y), m| (x + m.pose.x_m, y + m.pose.y_m));
            Point3::new(sx / n, sy / n, args.altitude)
        } else {
            bail!(
                "--path {:?}: expected setpoint or setpoint:X,Y,Z",
                args.path
            );
        };
        let limits = ControlLimits {
            max_speed_m_s: args.max_speed,
            disturbance_m: args.control_noise,
            ..ControlLimits::default()
        };
        return Ok(Motion::Setpoint(Box::new(Controlled::new(
            start, 0.0, limits, args.seed,
        ))));
    }
    path(args, w).map(Motion::Path)
}

fn path(args: &Args, w: &World) -> Result<Path> {
    if args.path == "lawnmower" {
        if !(args.altitude.is_finite() && args.altitude > 0.0) {
            bail!("--altitude {} must be positive", args.altitude);
        }
        if !(args.speed.is_finite() && args.speed >= 0.0) {
            bail!("--speed {} must be 0 or more", args.speed);
        }
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for m in &w.markers {
            lo = [lo[0].min(m.pose.x_m), lo[1].min(m.pose.y_m)];
            hi = [hi[0].max(m.pose.x_m), hi[1].max(m.pose.y_m)];
        }
        if w.markers.is_empty() {
            lo = [0.0, 0.0];
            hi = [1.0, 1.0];
        }
        return Ok(Path::Lawnmower {
            from_m: lo,
            to_m: hi,
            lane_m: (hi[1] - lo[1]).max(0.4) / 2.0,
            altitude_m: args.altitude,
            speed_m_s: args.speed,
            yaw_sway_rad: 0.3,
        });
    }
    if let Some(rest) = args.path.strip_prefix("hover:") {
        let v = parse_list(rest, "--path")?;
        let (at, yaw) = match v.as_slice() {
            [x, y, z] => ([*x, *y, *z], 0.0),
            [x, y, z, yaw] => ([*x, *y, *z], *yaw),
            _ => bail!("--path {:?}: expected hover:X,Y,Z[,YAW]", args.path),
        };
        return Ok(Path::Hover {
            at_m: at,
            yaw_rad: yaw,
        });
    }
    bail!(
        "--path {:?}: expected lawnmower or hover:X,Y,Z[,YAW]",
        args.path
    )
}

/// A small Gaussian generator for the AHRS noise (Box-Muller on SplitMix64).
struct Noise(u64);

impl Noise {
    fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn gaussian(&mut self) -> f64 {
        let u = self.uniform().max(1e-300);
        let v = self.uniform();
        (-2.0 * u.ln()).sqrt() * (core::f64::consts::TAU * v).cos()
    }
}

fn main() -> Result<()> {
    let args = Args::parse();
    if !(args.rate_hz.is_finite() && args.rate_hz > 0.0 && args.rate_hz <= 1000.0) {
        bail!("--rate-hz {} must be in (0, 1000]", args.rate_hz);
    }
    if !(args.ahrs_noise_deg.is_finite() && args.ahrs_noise_deg >= 0.0) {
        bail!("--ahrs-noise-deg {} must be 0 or more", args.ahrs_noise_deg);
    }
    let mut w = world(&args.world)?;
    let mut motion = motion(&args, &w)?;
    if let Some(file) = &args.export_map {
        export_map(&w, file)?;
    }
    let ns = namespace_from_env()?;
    let node = node("sim")?;
    let truth = SIM_WORLD.publisher(&node, &ns)?;
    let attitude = ATTITUDE.publisher(&node, &ns)?;
    let setpoints = SETPOINT.subscriber(&node, &ns)?;
    let manipulator_server = MANIPULATOR.server(&node, &ns)?;
    let mut manipulator = Manipulator::default();
    let waitset = WaitSetBuilder::new()
        .create::<iceoryx2::prelude::ipc::Service>()
        .context("cannot create the WaitSet")?;
    let tick = waitset
        .attach_interval(Duration::from_secs_f64(1.0 / args.rate_hz))
        .context("cannot attach the tick")?;
    let commands = waitset
        .attach_notification(manipulator_server.listener())
        .context("cannot attach the manipulator listener")?;
    let started = Instant::now();
    let mut noise = Noise(args.seed ^ 0xA5A5);
    let sigma = args.ahrs_noise_deg.to_radians();
    let mut last_tick = Instant::now();
    let mut target: Option<(Point3<f64>, f64, f64)> = None;
    let mut publish = |w: &mut World| -> Result<()> {
        let dt = last_tick.elapsed().as_secs_f64();
        last_tick = Instant::now();
        let (p, q) = match &mut motion {
            Motion::Path(path) => path.pose_at(started.elapsed().as_secs_f64()),
            Motion::Setpoint(vehicle) => {
                setpoints.drain_notifications()?;
                if let Some(sp) = setpoints.latest()? {
                    let p = Point3::from(Vector3::from(sp.position_m));
                    if p.coords.iter().all(|v| v.is_finite()) && sp.yaw_rad.is_finite() {
                        target = Some((p, sp.yaw_rad, sp.max_speed_m_s));
                    } else {
                        eprintln!("sim: setpoint with a non-finite number ignored: {sp:?}");
                    }
                }
                vehicle.step(dt, target)
            }
        };
        w.vehicle = pose_from_nalgebra(&p, &q);
        let now = monotonic_now_ns();
        truth.publish(w.to_message(now)?)?;
        let err = Vector3::new(noise.gaussian(), noise.gaussian(), noise.gaussian()) * sigma;
        let measured = UnitQuaternion::from_scaled_axis(err) * q;
        let m = measured.quaternion();
        attitude.publish(VehicleAttitude {
            stamp_ns: now,
            world_from_vehicle: [m.w, m.i, m.j, m.k],
        })?;
        Ok(())
    };
    publish(&mut w)?;
    announce_ready();
    eprintln!(
        "sim: {} markers, {} blocks, path {:?}, {} Hz",
        w.markers.len(),
        w.block_count(),
        args.path,
        args.rate_hz
    );
    let mut failure = None;
    let mut act = |w: &mut World| -> Result<()> {
        manipulator_server.drain_notifications()?;
        while let Some(active) = manipulator_server.receive()? {
            let cmd = *active.payload();
            let at = w.vehicle.position_m;
            let status = manipulator.apply(w, at, &cmd);
            eprintln!(
                "sim: {:?} marker {} slot {:?} (command {:#x}): {status:?}",
                cmd.operation, cmd.marker_id, cmd.slot, cmd.command_id
            );
            let reply = breadcrumb_interfaces::ManipulatorReply {
                command_id: cmd.command_id,
                status,
            };
            if let Err(e) = manipulator_server.reply(&active, reply) {
                eprintln!("sim: the manipulator reply was not delivered: {e}");
            }
        }
        Ok(())
    };
    let result = waitset.wait_and_process(|id| {
        let step = if id.has_event_from(&tick) {
            publish(&mut w)
        } else if id.has_event_from(&commands) {
            act(&mut w)
        } else {
            Ok(())
        };
        if let Err(e) = step {
            failure = Some(e);
            return CallbackProgression::Stop;
        }
        CallbackProgression::Continue
    });
    if let Some(e) = failure {
        return Err(e);
    }
    match result.context("the WaitSet failed")? {
        WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt => Ok(()),
        other => bail!("the WaitSet stopped: {other:?}"),
    }
}
