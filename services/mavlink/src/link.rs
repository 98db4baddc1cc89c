//! The link's state and the MAVLink messages it sends and reads, without a transport: the
//! autopilot as its heartbeats show it, the clock mapping of its timestamps, the fix, the
//! position target and the gripper's commands.

use std::collections::{BTreeMap, VecDeque};

use breadcrumb_interfaces::{
    FusionStatus, ManipulatorCommand, ManipulatorOperation, ManipulatorStatus, PoseEstimate,
    VehicleLink, VehicleSetpoint,
};
use mavlink::dialects::ardupilotmega as apm;
use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use crate::frames::{WorldHeading, fix_covariance, upper_triangle};

/// ArduSub's GUIDED mode number (`custom_mode`).
pub const ARDUSUB_GUIDED: u32 = 4;

/// The endpoint of the link, as the `mavlink` crate opens it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Endpoint {
    /// Listen for UDP datagrams on `host:port` (answering the last sender).
    UdpIn(String),
    /// Send UDP datagrams to `host:port`.
    UdpOut(String),
    /// Accept one TCP client on `host:port`.
    TcpIn(String),
    /// Connect to a TCP server on `host:port`.
    TcpOut(String),
    /// A serial port at a baud rate.
    Serial {
        /// The device, e.g. `/dev/ttyACM0`.
        path: String,
        /// Bits a second.
        baud: u32,
    },
}

impl Endpoint {
    /// Parses `udpin:HOST:PORT`, `udpout:HOST:PORT`, `tcpin:HOST:PORT`, `tcpout:HOST:PORT` or
    /// `serial:PATH:BAUD`.
    ///
    /// # Errors
    /// What is wrong with `spec`, naming it.
    pub fn parse(spec: &str) -> Result<Self, String> {
        let expected = "expected udpin:HOST:PORT, udpout:HOST:PORT, tcpin:HOST:PORT, \
                        tcpout:HOST:PORT or serial:PATH:BAUD";
        let Some((kind, rest)) = spec.split_once(':') else {
            return Err(format!("{spec:?}: {expected}"));
        };
        let host_port = |rest: &str| -> Result<String, String> {
            let Some((host, port)) = rest.rsplit_once(':') else {
                return Err(format!("{spec:?}: no port ({expected})"));
            };
            if host.is_empty() || port.parse::<u16>().is_err() {
                return Err(format!("{spec:?}: {port:?} is no port on {host:?}"));
            }
            Ok(rest.to_owned())
        };
        match kind {
            "udpin" => Ok(Self::UdpIn(host_port(rest)?)),
            "udpout" => Ok(Self::UdpOut(host_port(rest)?)),
            "tcpin" => Ok(Self::TcpIn(host_port(rest)?)),
            "tcpout" => Ok(Self::TcpOut(host_port(rest)?)),
            "serial" => {
                let Some((path, baud)) = rest.rsplit_once(':') else {
                    return Err(format!("{spec:?}: no baud rate ({expected})"));
                };
                let baud = baud
                    .parse::<u32>()
                    .ok()
                    .filter(|b| *b > 0)
                    .ok_or_else(|| format!("{spec:?}: {baud:?} is no baud rate"))?;
                if path.is_empty() {
                    return Err(format!("{spec:?}: no device"));
                }
                Ok(Self::Serial {
                    path: path.to_owned(),
                    baud,
                })
            }
            _ => Err(format!(
                "{spec:?}: {kind:?} is no endpoint kind ({expected})"
            )),
        }
    }

    /// The address as the `mavlink` crate reads it.
    #[must_use]
    pub fn address(&self) -> String {
        match self {
            Self::UdpIn(a) => format!("udpin:{a}"),
            Self::UdpOut(a) => format!("udpout:{a}"),
            Self::TcpIn(a) => format!("tcpin:{a}"),
            Self::TcpOut(a) => format!("tcpout:{a}"),
            Self::Serial { path, baud } => format!("serial:{path}:{baud}"),
        }
    }
}

/// Maps the autopilot's `time_boot_ms` to this machine's `CLOCK_MONOTONIC`: a message is
/// stamped at its own boot time plus the least (receive time − boot time) of the last ten
/// seconds, i.e. at the measurement's instant shifted by the link's smallest delay. An
/// autopilot that rebooted (its time went back by more than a second, or its offset jumped by
/// more than one) starts the mapping again.
#[derive(Debug, Clone, Default)]
pub struct BootClock {
    /// Per second of receive time: the least offset seen in it, ns.
    buckets: VecDeque<(u64, i128)>,
    last_boot_ns: Option<u64>,
}

/// How far back the least offset is looked for.
const CLOCK_WINDOW_S: u64 = 10;

impl BootClock {
    /// The local stamp of a message stamped `boot_ms` by the autopilot and received at
    /// `received_ns` (never after its receipt).
    pub fn stamp(&mut self, boot_ms: u32, received_ns: u64) -> u64 {
        let boot_ns = u64::from(boot_ms) * 1_000_000;
        if self
            .last_boot_ns
            .is_some_and(|b| boot_ns + 1_000_000_000 < b)
        {
            self.buckets.clear(); // rebooted
        }
        self.last_boot_ns = Some(boot_ns);
        let offset = i128::from(received_ns) - i128::from(boot_ns);
        // An offset a second above the least: the autopilot's time went back against ours (it
        // rebooted soon after an earlier boot), or the link stalled for a second; either way
        // the old least no longer holds.
        if self
            .buckets
            .iter()
            .map(|(_, o)| *o)
            .min()
            .is_some_and(|least| offset > least + 1_000_000_000)
        {
            self.buckets.clear();
        }
        let second = received_ns / 1_000_000_000;
        match self.buckets.back_mut() {
            Some((s, least)) if *s == second => *least = (*least).min(offset),
            _ => self.buckets.push_back((second, offset)),
        }
        while self
            .buckets
            .front()
            .is_some_and(|(s, _)| *s + CLOCK_WINDOW_S <= second)
        {
            self.buckets.pop_front();
        }
        let least = self.buckets.iter().map(|(_, o)| *o).min().unwrap_or(offset);
        let stamp = (i128::from(boot_ns) + least).clamp(0, i128::from(received_ns));
        u64::try_from(stamp).unwrap_or(received_ns)
    }
}

/// The autopilot as its heartbeats show it, and who drives it.
///
/// The link drives once the autopilot is armed and in GUIDED, unless the pilot took the vehicle
/// over since: a mode change away from GUIDED or a disarm that the link did not ask for. Then it
/// lets go, and drives again only once the operator hands the vehicle back
/// ([`Self::hand_back`], the mission's `resume`) and the pilot has armed it and selected GUIDED.
#[derive(Debug, Clone)]
pub struct Autopilot {
    last_heartbeat_ns: Option<u64>,
    armed: bool,
    mode: u32,
    /// The link may drive (true at start; false after the pilot took over, until handed
    /// back: so the pilot has the vehicle exactly while this is false).
    wanted: bool,
    /// The link drives.
    engaged: bool,
    reason: String,
    /// The peer's heartbeat says it is not ArduSub (its modes and commands mean other things):
    /// what it is.
    foreign: Option<String>,
}

impl Default for Autopilot {
    fn default() -> Self {
        Self {
            last_heartbeat_ns: None,
            armed: false,
            mode: 0,
            wanted: true,
            engaged: false,
            reason: String::new(),
            foreign: None,
        }
    }
}

impl Autopilot {
    /// An autopilot's heartbeat, received at `now_ns`.
    pub fn on_heartbeat(&mut self, hb: &apm::HEARTBEAT_DATA, now_ns: u64) {
        self.last_heartbeat_ns = Some(now_ns);
        self.armed = hb
            .base_mode
            .contains(apm::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
        self.mode = hb.custom_mode;
        // Every dialect has HEARTBEAT: a peer of another firmware (PX4, ArduCopter) speaks it
        // too, and its mode numbers and commands mean other things there.
        let ardusub = hb.autopilot == apm::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA
            && hb.mavtype == apm::MavType::MAV_TYPE_SUBMARINE;
        self.foreign = (!ardusub).then(|| {
            format!(
                "the peer is {:?} on a {:?}, not ArduSub: its modes and commands are not \
                 ArduSub's, so the link neither drives it nor sends it commands",
                hb.autopilot, hb.mavtype
            )
        });
        if self.foreign.is_some() {
            self.engaged = false;
            return;
        }
        let guided = hb.custom_mode == ARDUSUB_GUIDED;
        if self.engaged && !guided {
            self.take_over(format!(
                "the pilot took over: mode {} ({}), not GUIDED; the link does not take it back",
                hb.custom_mode,
                mode_name(hb.custom_mode)
            ));
        } else if self.engaged && !self.armed {
            self.take_over("the vehicle was disarmed; the link does not re-arm it".to_owned());
        } else if self.wanted && self.armed && guided {
            self.engaged = true;
        }
    }

    fn take_over(&mut self, reason: String) {
        self.engaged = false;
        self.wanted = false;
        self.reason = reason;
    }

    /// The pilot has the vehicle (found armed in another mode at the link's start): the link
    /// drives only once handed the vehicle ([`Self::hand_back`]).
    pub fn pilot_has_it(&mut self) {
        self.take_over(format!(
            "the vehicle was armed in {} when the link started: the pilot has it",
            mode_name(self.mode)
        ));
    }

    /// The operator hands the vehicle (back) to the link: it drives from the next heartbeat
    /// that shows it armed and in GUIDED (it never arms it or selects the mode itself).
    pub fn hand_back(&mut self) {
        self.wanted = true;
        self.reason.clear();
        if self.armed && self.mode == ARDUSUB_GUIDED {
            self.engaged = true;
        }
    }

    /// Whether the link drives the vehicle now.
    #[must_use]
    pub fn drives(&self) -> bool {
        self.foreign.is_none() && self.engaged && self.armed && self.mode == ARDUSUB_GUIDED
    }

    /// Whether the peer's last heartbeat says it is ArduSub (true before any heartbeat).
    #[must_use]
    pub fn is_ardusub(&self) -> bool {
        self.foreign.is_none()
    }

    /// Whether it is armed.
    #[must_use]
    pub fn armed(&self) -> bool {
        self.armed
    }

    /// Its custom mode.
    #[must_use]
    pub fn mode(&self) -> u32 {
        self.mode
    }

    /// Whether the pilot took over.
    #[must_use]
    pub fn pilot_override(&self) -> bool {
        !self.wanted
    }

    /// Age of the last heartbeat at `now_ns`, ms (`None`: none yet).
    #[must_use]
    pub fn heartbeat_age_ms(&self, now_ns: u64) -> Option<u64> {
        self.last_heartbeat_ns
            .map(|t| now_ns.saturating_sub(t) / 1_000_000)
    }

    /// The link's state at `now_ns` with heartbeats older than `timeout_ms` counted lost.
    #[must_use]
    pub fn link(&self, now_ns: u64, timeout_ms: u64) -> VehicleLink {
        match self.heartbeat_age_ms(now_ns) {
            None => VehicleLink::Waiting,
            Some(age) if age > timeout_ms => VehicleLink::Lost,
            Some(_) => VehicleLink::Up,
        }
    }

    /// Why the link does not drive, empty when it does.
    #[must_use]
    pub fn why_not(&self, now_ns: u64, timeout_ms: u64) -> String {
        if let Some(foreign) = &self.foreign {
            return foreign.clone();
        }
        if !self.reason.is_empty() {
            return self.reason.clone();
        }
        match self.link(now_ns, timeout_ms) {
            VehicleLink::Waiting => return "no heartbeat from the autopilot yet".to_owned(),
            VehicleLink::Lost => {
                return format!(
                    "no heartbeat from the autopilot for {} ms",
                    self.heartbeat_age_ms(now_ns).unwrap_or(0)
                );
            }
            _ => {}
        }
        if !self.armed {
            return "the vehicle is not armed (arm it, or start the link with --engage)".to_owned();
        }
        if self.mode != ARDUSUB_GUIDED {
            return format!(
                "the autopilot is in {} (mode {}), not GUIDED",
                mode_name(self.mode),
                self.mode
            );
        }
        if !self.engaged {
            return "the operator has not handed the vehicle to the link".to_owned();
        }
        String::new()
    }
}

/// ArduSub's name of a mode number.
#[must_use]
pub fn mode_name(mode: u32) -> &'static str {
    match mode {
        0 => "STABILIZE",
        1 => "ACRO",
        2 => "ALT_HOLD",
        3 => "AUTO",
        4 => "GUIDED",
        7 => "CIRCLE",
        9 => "SURFACE",
        16 => "POSHOLD",
        19 => "MANUAL",
        20 => "MOTOR_DETECT",
        21 => "SURFTRAK",
        _ => "an unknown mode",
    }
}

/// The link's own heartbeat: an onboard controller, no autopilot of its own.
#[must_use]
pub fn heartbeat() -> apm::MavMessage {
    apm::MavMessage::HEARTBEAT(apm::HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: apm::MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: apm::MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: apm::MavModeFlag::empty(),
        system_status: apm::MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// The autopilot's attitude (`ned_from_frd`) from ATTITUDE (roll, pitch, yaw) or
/// ATTITUDE_QUATERNION, with its `time_boot_ms`; `None` for other messages or numbers no AHRS
/// sends (not finite, a quaternion far from unit length).
#[must_use]
pub fn attitude_of(message: &apm::MavMessage) -> Option<(u32, UnitQuaternion<f64>)> {
    match message {
        apm::MavMessage::ATTITUDE(a) => {
            let (r, p, y) = (f64::from(a.roll), f64::from(a.pitch), f64::from(a.yaw));
            [r, p, y]
                .iter()
                .all(|v| v.is_finite())
                .then(|| (a.time_boot_ms, UnitQuaternion::from_euler_angles(r, p, y)))
        }
        apm::MavMessage::ATTITUDE_QUATERNION(a) => {
            let q = nalgebra::Quaternion::new(
                f64::from(a.q1),
                f64::from(a.q2),
                f64::from(a.q3),
                f64::from(a.q4),
            );
            let n = q.norm();
            (n.is_finite() && (0.9..=1.1).contains(&n))
                .then(|| (a.time_boot_ms, UnitQuaternion::from_quaternion(q)))
        }
        _ => None,
    }
}

/// Why a pose is not sent as a fix.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum NoFix {
    /// The loop marked it unusable (its status).
    Unusable(String),
    /// No attitude at its stamp for the message's attitude fields.
    NoAttitude,
    /// A number in it is not finite.
    NonFinite,
}

/// The fix of a located pose as VISION_POSITION_ESTIMATE: the vehicle's origin (the fusion
/// took the camera's offset out with the attitude at the frame's stamp) in local NED, the
/// attitude at the stamp in NED / FRD with [`crate::frames::NO_ATTITUDE_VARIANCE_RAD2`], and
/// the position covariance turned into NED.
///
/// # Errors
/// [`NoFix`]: nothing is sent for a pose the loop marked unusable.
pub fn vision_fix(
    pose: &PoseEstimate,
    world_from_vehicle: Option<&UnitQuaternion<f64>>,
    heading: &WorldHeading,
) -> Result<apm::VISION_POSITION_ESTIMATE_DATA, NoFix> {
    match pose.status.get() {
        Ok(FusionStatus::Ok) => {}
        Ok(other) => return Err(NoFix::Unusable(format!("{other:?}"))),
        Err(e) => return Err(NoFix::Unusable(e.to_string())),
    }
    let q = world_from_vehicle.ok_or(NoFix::NoAttitude)?;
    let p = Vector3::from(pose.position_world_m);
    let c = Matrix3::from_fn(|r, k| pose.covariance_world_m2[r][k]);
    if !(p.iter().all(|v| v.is_finite()) && c.iter().all(|v| v.is_finite())) {
        return Err(NoFix::NonFinite);
    }
    let ned = heading.position_to_ned(&p);
    let cov = heading.covariance_to_ned(&c);
    let (roll, pitch, yaw) = heading.attitude_to_ned(q).euler_angles();
    #[expect(clippy::cast_possible_truncation)] // MAVLink carries f32
    Ok(apm::VISION_POSITION_ESTIMATE_DATA {
        usec: pose.source_stamp_ns / 1_000,
        x: ned.x as f32,
        y: ned.y as f32,
        z: ned.z as f32,
        roll: roll as f32,
        pitch: pitch as f32,
        yaw: yaw as f32,
        covariance: upper_triangle(&fix_covariance(&cov)),
        reset_counter: 0,
    })
}

/// SET_POSITION_TARGET_LOCAL_NED's type mask for a position and a yaw: velocity,
/// acceleration and yaw rate ignored (2552).
#[must_use]
pub fn position_and_yaw_mask() -> apm::PositionTargetTypemask {
    use apm::PositionTargetTypemask as M;
    M::POSITION_TARGET_TYPEMASK_VX_IGNORE
        | M::POSITION_TARGET_TYPEMASK_VY_IGNORE
        | M::POSITION_TARGET_TYPEMASK_VZ_IGNORE
        | M::POSITION_TARGET_TYPEMASK_AX_IGNORE
        | M::POSITION_TARGET_TYPEMASK_AY_IGNORE
        | M::POSITION_TARGET_TYPEMASK_AZ_IGNORE
        | M::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
}

/// The mission's setpoint (where the vehicle's origin goes, as its poses are) as a guided-mode
/// position target in local NED, for `target` (system, component).
///
/// # Errors
/// A setpoint with a number that is not finite, named.
pub fn position_target(
    setpoint: &VehicleSetpoint,
    heading: &WorldHeading,
    target: (u8, u8),
    boot_ms: u32,
) -> Result<apm::SET_POSITION_TARGET_LOCAL_NED_DATA, String> {
    let p = Vector3::from(setpoint.position_m);
    if !(p.iter().all(|v| v.is_finite()) && setpoint.yaw_rad.is_finite()) {
        return Err(format!(
            "a setpoint that is not finite: {:?}, yaw {}",
            setpoint.position_m, setpoint.yaw_rad
        ));
    }
    let ned = heading.position_to_ned(&p);
    #[expect(clippy::cast_possible_truncation)] // MAVLink carries f32
    Ok(apm::SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms: boot_ms,
        x: ned.x as f32,
        y: ned.y as f32,
        z: ned.z as f32,
        yaw: heading.yaw_to_ned(setpoint.yaw_rad) as f32,
        type_mask: position_and_yaw_mask(),
        target_system: target.0,
        target_component: target.1,
        coordinate_frame: apm::MavFrame::MAV_FRAME_LOCAL_NED,
        ..Default::default()
    })
}

/// How the manipulator's commands reach the vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Gripper {
    /// `MAV_CMD_DO_GRIPPER` (ArduPilot's gripper: `GRIP_ENABLE`), grab 1 / release 0.
    Gripper,
    /// `MAV_CMD_DO_SET_SERVO` on an output with these pulse widths, µs.
    Servo {
        /// The servo output (1-based).
        output: u16,
        /// Pulse width that grabs.
        grab_us: u16,
        /// Pulse width that releases.
        release_us: u16,
    },
}

impl Gripper {
    /// Parses `gripper` or `servo:OUTPUT:GRAB_US:RELEASE_US`.
    ///
    /// # Errors
    /// What is wrong, naming `spec`.
    pub fn parse(spec: &str) -> Result<Self, String> {
        if spec == "gripper" {
            return Ok(Self::Gripper);
        }
        let parts: Vec<&str> = spec.split(':').collect();
        match parts.as_slice() {
            ["servo", o, g, r] => {
                let n = |s: &str| {
                    s.parse::<u16>()
                        .map_err(|_| format!("{spec:?}: {s:?} is not a number"))
                };
                let output = n(o)?;
                if output == 0 {
                    return Err(format!("{spec:?}: servo outputs count from 1"));
                }
                Ok(Self::Servo {
                    output,
                    grab_us: n(g)?,
                    release_us: n(r)?,
                })
            }
            _ => Err(format!(
                "{spec:?}: expected gripper or servo:OUTPUT:GRAB_US:RELEASE_US"
            )),
        }
    }

    /// The command that carries out `operation`: a pick-up grabs, a put-down and a block's
    /// placement release (the block is carried in).
    #[must_use]
    pub fn command(
        &self,
        operation: ManipulatorOperation,
        target: (u8, u8),
    ) -> apm::COMMAND_LONG_DATA {
        let grab = operation == ManipulatorOperation::PickUpMarker;
        let (command, param1, param2) = match *self {
            Self::Gripper => (
                apm::MavCmd::MAV_CMD_DO_GRIPPER,
                1.0,
                if grab { 1.0 } else { 0.0 },
            ),
            Self::Servo {
                output,
                grab_us,
                release_us,
            } => (
                apm::MavCmd::MAV_CMD_DO_SET_SERVO,
                f32::from(output),
                f32::from(if grab { grab_us } else { release_us }),
            ),
        };
        apm::COMMAND_LONG_DATA {
            command,
            param1,
            param2,
            target_system: target.0,
            target_component: target.1,
            confirmation: 0,
            ..Default::default()
        }
    }
}

/// A command sent to the autopilot, waiting for its COMMAND_ACK.
#[derive(Debug, Clone)]
pub struct Pending<R> {
    /// The mission's command.
    pub command: ManipulatorCommand,
    /// What was sent.
    pub message: apm::COMMAND_LONG_DATA,
    /// When it was last sent, ns.
    pub sent_ns: u64,
    /// Times sent.
    pub attempts: u8,
    /// The requests to answer (the mission's, and its repeats of the same id).
    pub requests: Vec<R>,
}

/// The manipulator's commands in flight, one at a time (a COMMAND_ACK names the command, not
/// the request), and those done (a repeated id is answered `AlreadyDone`).
#[derive(Debug)]
pub struct Commands<R> {
    queue: VecDeque<Pending<R>>,
    done: BTreeMap<u64, ManipulatorStatus>,
    /// This link's (system, component): acknowledgements addressed elsewhere are not ours.
    me: (u8, u8),
}

impl<R> Commands<R> {
    /// No command yet, for the link `me` (system, component).
    #[must_use]
    pub fn new(me: (u8, u8)) -> Self {
        Self {
            queue: VecDeque::new(),
            done: BTreeMap::new(),
            me,
        }
    }
}

/// What to do with a command's outcome.
#[derive(Debug)]
pub struct Outcome<R> {
    /// The requests to answer.
    pub requests: Vec<R>,
    /// The mission's command id.
    pub command_id: u64,
    /// The reply.
    pub status: ManipulatorStatus,
    /// Why, when it failed.
    pub why: Option<String>,
}

impl<R> Commands<R> {
    /// A request of the mission. Returns the outcome at once for an id already done.
    pub fn add(
        &mut self,
        command: ManipulatorCommand,
        message: apm::COMMAND_LONG_DATA,
        request: R,
    ) -> Option<Outcome<R>> {
        if let Some(&status) = self.done.get(&command.command_id) {
            let status = if status == ManipulatorStatus::Done {
                ManipulatorStatus::AlreadyDone
            } else {
                status
            };
            return Some(Outcome {
                requests: vec![request],
                command_id: command.command_id,
                status,
                why: None,
            });
        }
        if let Some(p) = self
            .queue
            .iter_mut()
            .find(|p| p.command.command_id == command.command_id)
        {
            p.requests.push(request);
            return None;
        }
        self.queue.push_back(Pending {
            command,
            message,
            sent_ns: 0,
            attempts: 0,
            requests: vec![request],
        });
        None
    }

    /// The command to send now, if the first in line is due (never sent, or unanswered for
    /// `retry_ns`), or the outcome of one that went unanswered `attempts` times.
    pub fn due(
        &mut self,
        now_ns: u64,
        retry_ns: u64,
        attempts: u8,
    ) -> Result<Option<apm::COMMAND_LONG_DATA>, Outcome<R>> {
        let Some(p) = self.queue.front_mut() else {
            return Ok(None);
        };
        if p.attempts > 0 && now_ns.saturating_sub(p.sent_ns) < retry_ns {
            return Ok(None);
        }
        if p.attempts >= attempts {
            let p = self.queue.pop_front().expect("the front");
            return Err(Outcome {
                requests: p.requests,
                command_id: p.command.command_id,
                status: ManipulatorStatus::NoAnswer,
                why: Some(format!(
                    "no COMMAND_ACK for {:?} after {attempts} attempts",
                    p.message.command
                )),
            });
        }
        p.message.confirmation = p.attempts;
        p.attempts += 1;
        p.sent_ns = now_ns;
        Ok(Some(p.message.clone()))
    }

    /// An acknowledgement from the autopilot: the outcome of the command in flight it answers
    /// (`None`: it answers nothing of ours, or says the command is under way).
    pub fn on_ack(&mut self, ack: &apm::COMMAND_ACK_DATA) -> Option<Outcome<R>> {
        let p = self.queue.front()?;
        if p.attempts == 0 || p.message.command != ack.command {
            return None;
        }
        // Addressed to someone else (a ground station's command of the same kind).
        if (ack.target_system != 0 && ack.target_system != self.me.0)
            || (ack.target_component != 0 && ack.target_component != self.me.1)
        {
            return None;
        }
        let (status, why) = match ack.result {
            apm::MavResult::MAV_RESULT_ACCEPTED => (ManipulatorStatus::Done, None),
            apm::MavResult::MAV_RESULT_IN_PROGRESS => return None,
            other => (
                ManipulatorStatus::Refused,
                Some(format!(
                    "the autopilot answered {:?} with {other:?}",
                    ack.command
                )),
            ),
        };
        let p = self.queue.pop_front()?;
        if status == ManipulatorStatus::Done {
            self.done.insert(p.command.command_id, status);
        }
        Some(Outcome {
            requests: p.requests,
            command_id: p.command.command_id,
            status,
            why,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_parse_or_are_named() {
        assert_eq!(
            Endpoint::parse("udpin:0.0.0.0:14550"),
            Ok(Endpoint::UdpIn("0.0.0.0:14550".to_owned()))
        );
        assert_eq!(
            Endpoint::parse("serial:/dev/ttyACM0:115200").map(|e| e.address()),
            Ok("serial:/dev/ttyACM0:115200".to_owned())
        );
        for bad in [
            "udp:1.2.3.4:5",
            "udpin:0.0.0.0",
            "udpin:0.0.0.0:99999",
            "serial:/dev/ttyS0",
            "serial:/dev/ttyS0:fast",
            "tcpout::5760",
            "nothing",
        ] {
            let e = Endpoint::parse(bad).unwrap_err();
            assert!(e.contains(bad), "{e}");
        }
    }

    #[test]
    fn the_boot_clock_stamps_at_the_least_delay_and_follows_a_reboot() {
        let mut c = BootClock::default();
        // Boot at local 5 s; delays of 3, 1 and 7 ms.
        let at = |ms: u32, delay_ms: u64| {
            5_000_000_000 + u64::from(ms) * 1_000_000 + delay_ms * 1_000_000
        };
        assert_eq!(c.stamp(100, at(100, 3)), at(100, 3));
        assert_eq!(c.stamp(110, at(110, 1)), at(110, 1));
        // A late message is stamped by the least delay, not its own.
        assert_eq!(c.stamp(120, at(120, 7)), at(120, 1));
        // Rebooted: its time starts again at 0, 3 s later (within the window, so only the
        // reboot's detection forgets the old offset).
        let reboot = |ms: u32| 8_000_000_000 + u64::from(ms) * 1_000_000 + 2_000_000;
        assert_eq!(c.stamp(50, reboot(50)), reboot(50));
    }

    fn hb(mode: u32, armed: bool) -> apm::HEARTBEAT_DATA {
        let mut base = apm::MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if armed {
            base |= apm::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        apm::HEARTBEAT_DATA {
            custom_mode: mode,
            mavtype: apm::MavType::MAV_TYPE_SUBMARINE,
            autopilot: apm::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode: base,
            system_status: apm::MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        }
    }

    #[test]
    fn the_pilot_always_wins_and_the_link_never_takes_the_vehicle_back() {
        let mut a = Autopilot::default();
        assert_eq!(a.link(0, 2000), VehicleLink::Waiting);
        a.on_heartbeat(&hb(19, false), 1_000_000);
        assert!(!a.drives());
        assert!(a.why_not(1_000_000, 2000).contains("not armed"));
        // The pilot (or the link's --engage) arms it and selects GUIDED: the link drives.
        a.on_heartbeat(&hb(ARDUSUB_GUIDED, true), 2_000_000);
        assert!(a.drives());
        // The pilot selects MANUAL: the link lets go and says so.
        a.on_heartbeat(&hb(19, true), 3_000_000);
        assert!(!a.drives() && a.pilot_override());
        let why = a.why_not(3_000_000, 2000);
        assert!(why.contains("pilot took over"), "{why}");
        // Back in GUIDED by the pilot: still not driven until the operator hands it back.
        a.on_heartbeat(&hb(ARDUSUB_GUIDED, true), 4_000_000);
        assert!(!a.drives());
        a.hand_back();
        assert!(a.drives());
        // A disarm it did not ask for is a take-over too; handed back, it waits to be armed.
        a.on_heartbeat(&hb(ARDUSUB_GUIDED, false), 5_000_000);
        assert!(!a.drives() && a.pilot_override());
        a.hand_back();
        assert!(!a.drives() && !a.pilot_override());
        a.on_heartbeat(&hb(ARDUSUB_GUIDED, true), 6_000_000);
        assert!(a.drives());
        // Heartbeats stop.
        assert_eq!(a.link(6_000_000 + 2_500_000_000, 2000), VehicleLink::Lost);
        // A link that starts (or restarts) on a vehicle the pilot flies leaves it to the pilot,
        // even once it is put in GUIDED, until handed the vehicle.
        let mut b = Autopilot::default();
        b.on_heartbeat(&hb(19, true), 1_000_000);
        b.pilot_has_it();
        assert!(b.pilot_override());
        assert!(b.why_not(1_000_000, 2000).contains("the pilot has it"));
        b.on_heartbeat(&hb(ARDUSUB_GUIDED, true), 2_000_000);
        assert!(!b.drives());
        b.hand_back();
        assert!(b.drives());
    }

    #[test]
    fn only_a_located_pose_becomes_a_fix() {
        let mut pose = PoseEstimate {
            source_stamp_ns: 7_000_000,
            position_world_m: [1.0, 2.0, 0.5],
            covariance_world_m2: [[4e-6, 0.0, 0.0], [0.0, 1e-6, 0.0], [0.0, 0.0, 9e-6]],
            ..PoseEstimate::default()
        };
        let q = UnitQuaternion::identity();
        let f = WorldHeading::default();
        pose.status = FusionStatus::NoUsableMarkers.into();
        assert!(matches!(
            vision_fix(&pose, Some(&q), &f),
            Err(NoFix::Unusable(_))
        ));
        pose.status = FusionStatus::Ok.into();
        assert_eq!(vision_fix(&pose, None, &f), Err(NoFix::NoAttitude));
        let v = vision_fix(&pose, Some(&q), &f).unwrap();
        assert_eq!((v.usec, v.x, v.y, v.z), (7_000, 2.0, 1.0, -0.5));
        // East-long becomes north-east's second axis.
        assert_eq!((v.covariance[0], v.covariance[6]), (1e-6, 4e-6));
        // World yaw 0 (nose east) is NED yaw 90°.
        assert!((f64::from(v.yaw) - std::f64::consts::FRAC_PI_2).abs() < 1e-6);
        pose.position_world_m[0] = f64::NAN;
        assert_eq!(vision_fix(&pose, Some(&q), &f), Err(NoFix::NonFinite));
    }
}
