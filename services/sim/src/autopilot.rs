//! The simulated vehicle's autopilot face: the simulator speaking MAVLink as ArduSub does, so
//! the whole graph runs through the MAVLink link (`breadcrumb-mavlink`) as it would on a real
//! vehicle (`breadcrumb-sim --autopilot ENDPOINT`, `breadcrumb demo --vehicle mavlink`).
//!
//! It sends a heartbeat a second (a submarine, its armed flag and mode: MANUAL at start, not
//! armed) and the attitude at the simulator's rate (ATTITUDE_QUATERNION, NED / FRD, its
//! `time_boot_ms` counted from the simulator's start); it arms, changes mode and works the
//! gripper on COMMAND_LONG (each answered by COMMAND_ACK), and follows
//! SET_POSITION_TARGET_LOCAL_NED in GUIDED while armed, as ArduSub does. The gripper acts on the
//! slot under the vehicle: a grab picks up the marker resting there; a release puts the marker
//! carried down there, or places a block when none is carried (the vehicle brings its blocks).

use std::time::{Duration, Instant};

use breadcrumb_interfaces::{
    ManipulatorCommand, ManipulatorOperation, ManipulatorStatus, VehicleSetpoint,
};
use breadcrumb_mavlink::frames::WorldHeading;
use breadcrumb_mavlink::link::{ARDUSUB_GUIDED, Endpoint};
use breadcrumb_mavlink::transport::{Event, Transport};
use mavlink::dialects::ardupilotmega::{self as apm, MavMessage};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::manipulator::{Manipulator, resting_at};
use crate::service::Motion;
use crate::world::World;

/// ArduSub's MANUAL mode, its mode at boot.
const MANUAL: u32 = 19;

/// The autopilot face.
#[derive(Debug)]
pub struct Autopilot {
    transport: Transport,
    heading: WorldHeading,
    max_speed_m_s: f64,
    armed: bool,
    mode: u32,
    boot: Instant,
    last_heartbeat: Option<Instant>,
    /// The last gripper command and its answer: the same one sent again (its ack lost) is
    /// answered again, not done twice.
    last_gripper: Option<(u32, apm::MavResult)>,
    commands: u64,
}

impl Autopilot {
    /// Opens `endpoint` as system 1, component 1 (the autopilot), in a world whose x axis has
    /// `heading`; targets are flown at most `max_speed_m_s`.
    ///
    /// # Errors
    /// The reader thread could not be started.
    pub fn start(
        endpoint: Endpoint,
        heading: WorldHeading,
        max_speed_m_s: f64,
    ) -> std::io::Result<Self> {
        Ok(Self {
            transport: Transport::start(endpoint, 1, 1)?,
            heading,
            max_speed_m_s,
            armed: false,
            mode: MANUAL,
            boot: Instant::now(),
            last_heartbeat: None,
            last_gripper: None,
            commands: 0,
        })
    }

    fn boot_ms(&self) -> u32 {
        u32::try_from(self.boot.elapsed().as_millis()).unwrap_or(u32::MAX)
    }

    /// One tick of the simulator: the messages that came are handled (a target set on
    /// `motion`, the gripper worked on `world`), the attitude `world_from_vehicle` sent, and
    /// the heartbeat when due. Returns what went wrong on the way (for the log), the tick
    /// going on regardless.
    ///
    /// # Errors
    /// The reader thread is gone.
    pub fn tick(
        &mut self,
        world: &mut World,
        motion: &mut Motion,
        manipulator: &mut Manipulator,
        world_from_vehicle: [f64; 4],
    ) -> Result<Vec<String>, String> {
        let mut problems = Vec::new();
        while let Some(event) = self.transport.next()? {
            match event {
                Event::Message(_, m, _) => {
                    if let Err(e) = self.handle(&m, world, motion, manipulator) {
                        problems.push(e);
                    }
                }
                Event::Garbage(why) => problems.push(format!("a message refused: {why}")),
                Event::Failed(why) => problems.push(why),
                Event::Open => {}
            }
        }
        let [w, x, y, z] = world_from_vehicle;
        let q = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
        let ned = self.heading.attitude_to_ned(&q);
        let c = ned.quaternion();
        #[expect(clippy::cast_possible_truncation)] // MAVLink carries f32
        let attitude = MavMessage::ATTITUDE_QUATERNION(apm::ATTITUDE_QUATERNION_DATA {
            time_boot_ms: self.boot_ms(),
            q1: c.w as f32,
            q2: c.i as f32,
            q3: c.j as f32,
            q4: c.k as f32,
            ..Default::default()
        });
        // Before the link has spoken (udpin there, udpout here) nothing fails: it is sent.
        if let Err(e) = self.transport.send(&attitude) {
            problems.push(e);
        }
        if self
            .last_heartbeat
            .is_none_or(|t| t.elapsed() >= Duration::from_secs(1))
        {
            self.last_heartbeat = Some(Instant::now());
            let mut base = apm::MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
            if self.armed {
                base |= apm::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
            }
            let hb = MavMessage::HEARTBEAT(apm::HEARTBEAT_DATA {
                custom_mode: self.mode,
                mavtype: apm::MavType::MAV_TYPE_SUBMARINE,
                autopilot: apm::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                base_mode: base,
                system_status: apm::MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            });
            if let Err(e) = self.transport.send(&hb) {
                problems.push(e);
            }
        }
        Ok(problems)
    }

    fn handle(
        &mut self,
        m: &MavMessage,
        world: &mut World,
        motion: &mut Motion,
        manipulator: &mut Manipulator,
    ) -> Result<(), String> {
        match m {
            MavMessage::COMMAND_LONG(c) if c.target_system == 1 => {
                let result = self.command(c, world, manipulator);
                let ack = MavMessage::COMMAND_ACK(apm::COMMAND_ACK_DATA {
                    command: c.command,
                    result,
                    ..Default::default()
                });
                self.transport.send(&ack)
            }
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(t) if t.target_system == 1 => {
                // As ArduSub: only in GUIDED, armed, in a local NED frame, position and yaw.
                if !(self.armed && self.mode == ARDUSUB_GUIDED)
                    || t.coordinate_frame != apm::MavFrame::MAV_FRAME_LOCAL_NED
                {
                    return Ok(());
                }
                let ned = Vector3::new(f64::from(t.x), f64::from(t.y), f64::from(t.z));
                let p = self.heading.position_from_ned(&ned);
                let yaw = self.heading.yaw_from_ned(f64::from(t.yaw));
                motion.set_target(&VehicleSetpoint {
                    stamp_ns: breadcrumb_interfaces::monotonic_now_ns(),
                    position_m: p.into(),
                    yaw_rad: yaw,
                    max_speed_m_s: self.max_speed_m_s,
                })
            }
            _ => Ok(()),
        }
    }

    fn command(
        &mut self,
        c: &apm::COMMAND_LONG_DATA,
        world: &mut World,
        manipulator: &mut Manipulator,
    ) -> apm::MavResult {
        use apm::MavResult as R;
        match c.command {
            apm::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                self.armed = c.param1 == 1.0;
                R::MAV_RESULT_ACCEPTED
            }
            apm::MavCmd::MAV_CMD_DO_SET_MODE => {
                #[expect(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
                let mode = c.param2 as u32;
                self.mode = mode;
                R::MAV_RESULT_ACCEPTED
            }
            apm::MavCmd::MAV_CMD_DO_GRIPPER => {
                let grab = c.param2 == 1.0;
                let key = u32::from(grab);
                if c.confirmation > 0
                    && let Some((k, result)) = self.last_gripper
                    && k == key
                {
                    return result; // the same command again: its ack was lost
                }
                let result = self.grip(grab, world, manipulator);
                self.last_gripper = Some((key, result));
                result
            }
            _ => R::MAV_RESULT_UNSUPPORTED,
        }
    }

    /// Grabs or releases over the slot under the vehicle.
    fn grip(
        &mut self,
        grab: bool,
        world: &mut World,
        manipulator: &mut Manipulator,
    ) -> apm::MavResult {
        let v = world.vehicle.position_m;
        let (i, j) = world.cell_of(v[0], v[1]);
        let slot = [i, j, world.column_height(i, j)];
        let (operation, marker_id) = if grab {
            match resting_at(world, slot) {
                Some(k) => (ManipulatorOperation::PickUpMarker, world.markers[k].id),
                None => {
                    tracing::warn!("gripper grab over slot {slot:?}: no marker there");
                    return apm::MavResult::MAV_RESULT_FAILED;
                }
            }
        } else {
            match manipulator.carried() {
                Some(id) => (ManipulatorOperation::PutDownMarker, id),
                None => (ManipulatorOperation::PlaceBlock, 0),
            }
        };
        self.commands += 1;
        let command = ManipulatorCommand {
            // Unique per act: the link answers repeats of the mission's ids itself.
            command_id: (1 << 63) | self.commands,
            operation: operation.into(),
            marker_id,
            slot,
        };
        match manipulator.respond(world, &command).status.get() {
            Ok(ManipulatorStatus::Done) => apm::MavResult::MAV_RESULT_ACCEPTED,
            other => {
                tracing::warn!("gripper {operation:?} over slot {slot:?}: {other:?}");
                apm::MavResult::MAV_RESULT_FAILED
            }
        }
    }
}
