//! The mission's traits over the graph's ports: [`Vehicle`] on the setpoint topic and the
//! manipulator service (the simulated vehicle's, or any driver serving the same two), the fused
//! pose topic as [`Localization`], bookkeeping's request service as [`Bookkeeping`]; and the
//! status message a [`Report`] becomes.
//!
//! A request that goes unanswered is sent again with the same id (peers answer a repeated id
//! as done without acting again) until it is answered or the service is asked to stop.

use std::cell::RefCell;

use iceoryx2_bb_container::string::String as _;
use std::time::{Duration, Instant};

use breadcrumb_interfaces::topics::{Client, MessageHeader, TransportError};
use breadcrumb_interfaces::{
    ManipulatorCommand, ManipulatorReply, ManipulatorStatus, MarkerMap, MarkerReply, MarkerRequest,
    MissionCommand, MissionControl, MissionState, MissionStatus, PlanAction, PlanHeader,
    PoseEstimate, VehicleLink, VehicleSetpoint, VehicleStatus, monotonic_now_ns, wire_text,
};
use breadcrumb_node::{Input, Node, Output, Transport};
use iceoryx2::prelude::{ZeroCopySend, ipc};

use crate::{
    Bookkeeping, Guard, Localization, Mission, MissionConfig, MissionError, Progress,
    ProgressStore, Report, Site, Vehicle, pose_fault,
};

/// Polled between attempts: true asks to give up ([`MissionError::Stopped`]).
pub type StopCheck<'a> = &'a dyn Fn() -> bool;

/// Sends again (same id: idempotent) until answered or stopped; says once that it waits.
fn with_retries<T>(
    stop: StopCheck<'_>,
    what: &str,
    mut attempt: impl FnMut() -> Result<T, TransportError>,
) -> Result<T, MissionError> {
    let mut said = false;
    loop {
        match attempt() {
            Ok(v) => return Ok(v),
            Err(e) => {
                if stop() {
                    return Err(MissionError::Stopped);
                }
                if !said {
                    tracing::warn!("{what}: {e}; sending again until it answers");
                    said = true;
                }
            }
        }
    }
}

/// Sends `request` on `client` until answered (or stopped), waiting `timeout` for each reply.
fn ask<S: Transport, Req, Resp>(
    client: &Client<S, Req, Resp>,
    request: Req,
    timeout: Duration,
    stop: StopCheck<'_>,
    what: &str,
) -> Result<Resp, MissionError>
where
    Req: Copy + std::fmt::Debug + ZeroCopySend,
    Resp: Copy + std::fmt::Debug + ZeroCopySend + breadcrumb_interfaces::wire::Validate,
{
    with_retries(stop, what, || {
        let pending = client.request(request)?;
        client.wait_reply(&pending, timeout)
    })
}

/// The vehicle on `vehicle/setpoint` and `vehicle/manipulator`.
pub struct PortVehicle<'a, S: Transport = ipc::Service> {
    /// Position setpoints.
    pub setpoints: Output<VehicleSetpoint, MessageHeader, S>,
    /// The manipulator's service.
    pub manipulator: Client<S, ManipulatorCommand, ManipulatorReply>,
    /// How long a reply may take before the command is sent again.
    pub timeout: Duration,
    /// Asks the retries to give up.
    pub stop: StopCheck<'a>,
}

impl<S: Transport> Vehicle for PortVehicle<'_, S> {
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
        let reply = ask(
            &self.manipulator,
            command,
            self.timeout,
            self.stop,
            "the manipulator",
        )?;
        reply
            .status
            .get()
            .map_err(|e| MissionError::Vehicle(format!("the manipulator's reply: {e}")))
    }
}

/// The fused pose on `fusion/pose`.
pub struct PortPoses<S: Transport = ipc::Service> {
    /// The pose topic.
    pub poses: Input<PoseEstimate, MessageHeader, S>,
    /// When a refused pose was last logged.
    pub warned: Option<Instant>,
}

impl<S: Transport> PortPoses<S> {
    /// The newest pose, unless [`pose_fault`] refuses it (counted in the health and logged at
    /// most once a second): `None` then, and the mission keeps the last good one.
    fn newest(&mut self) -> Result<Option<PoseEstimate>, MissionError> {
        let newest = self
            .poses
            .latest()
            .map_err(|e| MissionError::Localization(e.to_string()))?;
        let Some(why) = newest
            .as_ref()
            .and_then(|p| pose_fault(p, monotonic_now_ns()))
        else {
            return Ok(newest);
        };
        self.poses.reject(&why);
        if self
            .warned
            .is_none_or(|t| t.elapsed() >= Duration::from_secs(1))
        {
            tracing::warn!("fusion/pose: {why} (pose refused)");
            self.warned = Some(Instant::now());
        }
        Ok(None)
    }
}

impl<S: Transport> Localization for PortPoses<S> {
    fn next_pose(&mut self, timeout: Duration) -> Result<Option<PoseEstimate>, MissionError> {
        let newest = self.newest()?;
        if newest.is_some() {
            return Ok(newest);
        }
        // Block on the pose topic's event, not in a busy loop. A signal interrupts the wait: no
        // pose, and the caller's stop check decides (SIGTERM: a stop, exit 0).
        match self.poses.port().listener().timed_wait(|_| {}, timeout) {
            Ok(_) | Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => {}
            Err(e) => return Err(MissionError::Localization(format!("{e:?}"))),
        }
        self.newest()
    }
}

/// Bookkeeping on `bookkeeping/requests`.
pub struct PortBookkeeping<'a, S: Transport = ipc::Service> {
    /// The request service.
    pub client: Client<S, MarkerRequest, MarkerReply>,
    /// How long a reply may take before the request is sent again.
    pub timeout: Duration,
    /// Asks the retries to give up.
    pub stop: StopCheck<'a>,
}

impl<S: Transport> Bookkeeping for PortBookkeeping<'_, S> {
    fn request(&mut self, request: MarkerRequest) -> Result<MarkerReply, MissionError> {
        ask(
            &self.client,
            request,
            self.timeout,
            self.stop,
            "bookkeeping",
        )
    }
}

/// Waits in `node`'s loop for a plan on `plans`, calling `say` with an idle report every second
/// meanwhile. A plan that breaks [`Progress::check`] (a cell size that is no length, a slot out
/// of range, a move to where it starts) is refused, counted in the health and logged, and the
/// wait goes on. The plan's start ([`Progress::start`]), checked; `None` once stopped (or under
/// `--describe`).
///
/// # Errors
/// The plan topic failing.
pub fn wait_for_plan<S: Transport>(
    node: &mut Node<S>,
    plans: &Input<[PlanAction], PlanHeader, S>,
    say: impl Fn(&Report),
) -> anyhow::Result<Option<Progress>> {
    wait_until_taken(
        node,
        plans,
        "waiting for a plan on planner/plan",
        PLAN_POLL,
        say,
        |plan| {
            while let Some(s) = plans.receive()? {
                let header = *s.user_header();
                // The invariants a resumed flight is held to, held to the plan before it is
                // flown.
                let start = Progress::start(header.plan_id, header.cell_size_m, s.payload());
                match start.check() {
                    Ok(()) => *plan = Some(start),
                    Err(why) => {
                        let why = format!("plan {}: {why}", header.plan_id);
                        tracing::warn!("planner/plan: {why} (plan refused)");
                        plans.reject(&why);
                    }
                }
            }
            Ok(())
        },
    )
}

/// Waits for bookkeeping's marker map (its history gives it at once when bookkeeping is up),
/// saying so once a second; `None` if the node was stopped first.
///
/// # Errors
/// A failed receive.
pub fn wait_for_map<S: Transport>(
    node: &mut Node<S>,
    maps: &Input<MarkerMap, MessageHeader, S>,
    say: impl Fn(&Report),
) -> anyhow::Result<Option<MarkerMap>> {
    let what = "waiting for the marker map on bookkeeping/marker_map";
    wait_until_taken(node, maps, what, MAP_POLL, say, |map| {
        while let Some(m) = maps.receive()? {
            if m.supersedes(map.as_ref()) {
                *map = Some(m);
            }
        }
        Ok(())
    })
}

/// How often the wait for a plan looks for one that came without an event (from the topic's
/// history): a plan can take a while to come.
const PLAN_POLL: Duration = Duration::from_millis(200);

/// How often the wait for the marker map looks: bookkeeping's history reaches a new subscriber
/// within [`breadcrumb_node::HISTORY_REFRESH`], and every build waits for it before it flies.
const MAP_POLL: Duration = Duration::from_millis(20);

/// Runs `node`'s loop on `input` until `take` has filled its slot, polled every `poll` as well
/// as woken (a sample from the topic's history arrives without an event), saying `idle` once a
/// second meanwhile; the slot, `None` if the node was stopped first.
fn wait_until_taken<S: Transport, T>(
    node: &mut Node<S>,
    input: &dyn breadcrumb_node::Wakeable<S>,
    idle: &str,
    poll: Duration,
    say: impl Fn(&Report),
    mut take: impl FnMut(&mut Option<T>) -> anyhow::Result<()>,
) -> anyhow::Result<Option<T>> {
    let mut taken = None;
    let mut said: Option<Instant> = None;
    node.run(&[input], &[poll], |_wake, ctx| {
        take(&mut taken)?;
        if taken.is_some() {
            ctx.stop();
        } else if said.is_none_or(|t| t.elapsed() >= Duration::from_secs(1)) {
            say(&Report::idle(idle.to_owned()));
            said = Some(Instant::now());
        }
        Ok(())
    })?;
    Ok(taken)
}

/// The ports a flight uses.
pub struct FlightPorts<S: Transport = ipc::Service> {
    /// Position setpoints.
    pub setpoints: Output<VehicleSetpoint, MessageHeader, S>,
    /// The manipulator's service.
    pub manipulator: Client<S, ManipulatorCommand, ManipulatorReply>,
    /// The fused pose.
    pub poses: Input<PoseEstimate, MessageHeader, S>,
    /// Bookkeeping's request service.
    pub book: Client<S, MarkerRequest, MarkerReply>,
    /// How long a peer may take to answer before a request is sent again.
    pub timeout: Duration,
    /// The operator's commands and the vehicle's link.
    pub watch: Watch<S>,
}

/// How long the vehicle's link may be silent (it publishes its status once a second).
pub const VEHICLE_STATUS_SILENCE: Duration = Duration::from_secs(3);

/// The operator's commands (`mission/control`) and, with a vehicle over MAVLink, its link's
/// status (`vehicle/status`): the mission's [`Guard`].
pub struct Watch<S: Transport = ipc::Service> {
    /// The operator's commands.
    pub control: Input<MissionControl, MessageHeader, S>,
    /// The vehicle link's status, when the vehicle has one (`--vehicle mavlink`).
    pub vehicle: Option<Input<VehicleStatus, MessageHeader, S>>,
    /// Paused by the operator.
    pub paused: bool,
    /// The last operator command carried out (echoed in the status).
    pub acknowledged: std::rc::Rc<std::cell::Cell<u64>>,
    /// The newest status of the link, and when it came.
    pub last_vehicle: Option<(Instant, VehicleStatus)>,
    /// Since when the watch runs (a link that never spoke is silent since then).
    pub started: Instant,
}

impl<S: Transport> Watch<S> {
    /// A watch on `control` and `vehicle`.
    pub fn new(
        control: Input<MissionControl, MessageHeader, S>,
        vehicle: Option<Input<VehicleStatus, MessageHeader, S>>,
        acknowledged: std::rc::Rc<std::cell::Cell<u64>>,
    ) -> Self {
        Self {
            control,
            vehicle,
            paused: false,
            acknowledged,
            last_vehicle: None,
            started: Instant::now(),
        }
    }

    /// What the operator and the vehicle's link say now.
    ///
    /// # Errors
    /// A transport failure.
    pub fn guard(&mut self) -> Result<Guard, MissionError> {
        let e = |e: TransportError| MissionError::Vehicle(e.to_string());
        let mut abort = None;
        while let Some(c) = self.control.receive().map_err(e)? {
            if c.command_id == self.acknowledged.get() {
                continue; // the one already carried out (history hands it again)
            }
            match c.command.get() {
                Ok(MissionCommand::Pause) => self.paused = true,
                Ok(MissionCommand::Resume) => self.paused = false,
                Ok(MissionCommand::Abort) => abort = Some("aborted by the operator".to_owned()),
                Err(_) => continue, // refused at the boundary already
            }
            tracing::info!("operator: {:?} (command {})", c.command, c.command_id);
            self.acknowledged.set(c.command_id);
        }
        if let Some(why) = abort {
            return Ok(Guard::Abort(why));
        }
        if self.paused {
            return Ok(Guard::Hold {
                state: MissionState::Paused,
                reason: "paused by the operator (breadcrumb mission resume goes on)".to_owned(),
            });
        }
        let Some(vehicle) = &self.vehicle else {
            return Ok(Guard::Go);
        };
        while let Some(v) = vehicle.receive().map_err(e)? {
            self.last_vehicle = Some((Instant::now(), v));
        }
        let hold = |reason: String| Guard::Hold {
            state: MissionState::HoldingVehicle,
            reason,
        };
        Ok(match &self.last_vehicle {
            None => hold(format!(
                "no status from the vehicle's link for {:.1} s",
                self.started.elapsed().as_secs_f64()
            )),
            Some((t, _)) if t.elapsed() > VEHICLE_STATUS_SILENCE => hold(format!(
                "the vehicle's link has been silent for {:.1} s",
                t.elapsed().as_secs_f64()
            )),
            Some((_, v)) if v.pilot_override == true => Guard::Hold {
                state: MissionState::Paused,
                reason: format!(
                    "{} (the pilot has it; breadcrumb mission resume hands it back)",
                    v.reason.as_str()
                ),
            },
            Some((_, v)) if v.link != VehicleLink::Up || !v.reason.is_empty() => {
                hold(format!("the vehicle: {}", v.reason.as_str()))
            }
            Some(_) => Guard::Go,
        })
    }
}

/// Flies `progress` to its end ([`Mission::run`]) on `ports`, in `node`'s blocking mode: every
/// poll of the mission and of its retries asks [`Node::keep_going`], which also beats the
/// heartbeat.
///
/// # Errors
/// As [`Mission::run`]; [`MissionError::Stopped`] after SIGINT / SIGTERM.
pub fn fly<S: Transport>(
    node: &mut Node<S>,
    ports: FlightPorts<S>,
    config: MissionConfig,
    store: ProgressStore,
    report: &mut dyn FnMut(&Report),
    progress: &mut Progress,
) -> Result<(), MissionError> {
    let node = RefCell::new(node);
    let stop = || !node.borrow_mut().keep_going();
    let timeout = ports.timeout;
    let mut watch = ports.watch;
    let mut guard = || watch.guard();
    let mut mission = Mission {
        vehicle: PortVehicle {
            setpoints: ports.setpoints,
            manipulator: ports.manipulator,
            timeout,
            stop: &stop,
        },
        localization: PortPoses {
            poses: ports.poses,
            warned: None,
        },
        bookkeeping: PortBookkeeping {
            client: ports.book,
            timeout,
            stop: &stop,
        },
        config,
        store,
        report,
        stop: &stop,
        guard: &mut guard,
    };
    mission.run(progress)
}

/// `say` for every report whose state differs from the last one said, and otherwise at most
/// once per `period`.
pub fn on_change_or_every(period: Duration, say: impl Fn(&Report)) -> impl FnMut(&Report) {
    let mut last: Option<(MissionState, Instant)> = None;
    move |r| {
        if last.is_none_or(|(s, t)| s != r.state || t.elapsed() >= period) {
            say(r);
            last = Some((r.state, Instant::now()));
        }
    }
}

/// The status message of `report` for plan `plan_id` under the requirement `required`.
#[must_use]
pub fn status_message(
    report: &Report,
    plan_id: u64,
    required: f64,
    acknowledged: u64,
) -> MissionStatus {
    MissionStatus {
        stamp_ns: monotonic_now_ns(),
        plan_id,
        state: report.state.into(),
        next_action: report.next_action,
        actions_total: report.actions_total,
        blocks_placed: report.blocks_placed,
        markers_moved: report.markers_moved,
        certainty: report.certainty,
        required_certainty: required,
        reason: wire_text(&report.reason),
        acknowledged,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use breadcrumb_interfaces::REASON_CAPACITY;

    #[test]
    fn a_status_carries_the_report_and_a_reason_cut_to_the_wire() {
        let report = Report {
            state: MissionState::HoldingLowCertainty,
            next_action: 4,
            actions_total: 9,
            blocks_placed: 2,
            markers_moved: 1,
            certainty: 0.8,
            reason: format!("C* 0.80 ≤ 0.92 {}", "x".repeat(2 * REASON_CAPACITY)),
        };
        let m = status_message(&report, 77, 0.92, 5);
        assert_eq!(
            (m.plan_id, m.state, m.next_action),
            (77, report.state.into(), 4)
        );
        assert_eq!(
            (m.actions_total, m.blocks_placed, m.markers_moved),
            (9, 2, 1)
        );
        assert_eq!((m.certainty, m.required_certainty), (0.8, 0.92));
        let reason = m.reason.to_string();
        assert!(reason.starts_with("C* 0.80 <= 0.92 x"), "{reason}");
        assert!(reason.ends_with("...") && reason.len() == REASON_CAPACITY);
    }

    fn no_answer() -> TransportError {
        TransportError::Io {
            topic: "peer".into(),
            operation: "wait for the reply",
            detail: "no answer".into(),
        }
    }

    #[test]
    fn reports_are_said_on_a_change_of_state_or_once_a_period() {
        let said = std::cell::RefCell::new(Vec::new());
        let mut report = on_change_or_every(Duration::from_secs(3600), |r| {
            said.borrow_mut().push(r.state);
        });
        let mut r = Report::idle(String::new());
        report(&r);
        report(&r);
        r.state = MissionState::Flying;
        report(&r);
        report(&r);
        drop(report);
        assert_eq!(*said.borrow(), [MissionState::Idle, MissionState::Flying]);
    }

    #[test]
    fn retries_go_on_until_answered_and_give_up_on_a_stop() {
        let mut calls = 0;
        let never = || false;
        let r = with_retries(&never, "peer", || {
            calls += 1;
            if calls < 3 {
                Err(no_answer())
            } else {
                Ok(calls)
            }
        });
        assert_eq!(r.unwrap(), 3);
        let always = || true;
        let r: Result<(), _> = with_retries(&always, "peer", || Err(no_answer()));
        assert!(matches!(r, Err(MissionError::Stopped)));
    }
}
