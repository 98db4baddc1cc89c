//! The simulated vehicle's manipulator: it picks markers up, puts them down and places blocks in
//! the world, when the vehicle is over the slot. Commands are idempotent by id, so a mission that
//! restarts and sends a command again does not act twice.

use std::collections::{HashMap, VecDeque};

use breadcrumb_interfaces::{
    ManipulatorCommand, ManipulatorOperation, ManipulatorReply, ManipulatorStatus, Slot,
};

use crate::world::World;

/// Command ids remembered for idempotency.
const REMEMBERED: usize = 1024;

/// The manipulator's state.
#[derive(Debug, Clone, Default)]
pub struct Manipulator {
    carried: Option<u32>,
    done: HashMap<u64, ManipulatorStatus>,
    order: VecDeque<u64>,
}

/// Where a marker "at" `slot` rests: the centre of the slot's bottom face.
#[must_use]
pub fn rest_point(slot: Slot, cell: f64) -> [f64; 3] {
    [
        (f64::from(slot[0]) + 0.5) * cell,
        (f64::from(slot[1]) + 0.5) * cell,
        f64::from(slot[2]) * cell,
    ]
}

/// The index in `world.markers` of the marker resting at `slot` (not carried, within a quarter
/// cell of the slot's rest point), if one is.
#[must_use]
pub fn resting_at(world: &World, slot: Slot) -> Option<usize> {
    let cell = world.cell_size_m;
    let at = rest_point(slot, cell);
    world.markers.iter().position(|m| {
        !m.in_gripper
            && (m.pose.x_m - at[0]).hypot(m.pose.y_m - at[1]) < 0.25 * cell
            && (m.pose.z_m - at[2]).abs() < 0.25 * cell
    })
}

impl Manipulator {
    /// The marker carried, if any.
    #[must_use]
    pub fn carried(&self) -> Option<u32> {
        self.carried
    }

    /// [`Manipulator::apply`] with the vehicle where `world` has it, logged, as the reply.
    pub fn respond(&mut self, world: &mut World, cmd: &ManipulatorCommand) -> ManipulatorReply {
        let status = self.apply(world, world.vehicle.position_m, cmd);
        let (op, id, slot) = (cmd.operation, cmd.marker_id, cmd.slot);
        tracing::info!(
            "{op:?} marker {id} slot {slot:?} (command {:#x}): {status:?}",
            cmd.command_id
        );
        ManipulatorReply {
            command_id: cmd.command_id,
            status: status.into(),
        }
    }

    /// Carries out `cmd` on `world` with the vehicle at `vehicle_m`; a command id seen before is
    /// answered [`ManipulatorStatus::AlreadyDone`] without acting.
    pub fn apply(
        &mut self,
        world: &mut World,
        vehicle_m: [f64; 3],
        cmd: &ManipulatorCommand,
    ) -> ManipulatorStatus {
        if let Some(status) = self.done.get(&cmd.command_id) {
            return if *status == ManipulatorStatus::Done {
                ManipulatorStatus::AlreadyDone
            } else {
                *status
            };
        }
        let status = self.act(world, vehicle_m, cmd);
        if status == ManipulatorStatus::Done {
            if self.order.len() == REMEMBERED
                && let Some(old) = self.order.pop_front()
            {
                self.done.remove(&old);
            }
            self.done.insert(cmd.command_id, status);
            self.order.push_back(cmd.command_id);
            world.version += 1;
        }
        status
    }

    fn act(
        &mut self,
        world: &mut World,
        vehicle_m: [f64; 3],
        cmd: &ManipulatorCommand,
    ) -> ManipulatorStatus {
        let cell = world.cell_size_m;
        let at = rest_point(cmd.slot, cell);
        let reach = (vehicle_m[0] - at[0]).hypot(vehicle_m[1] - at[1]);
        if reach > 0.5 * cell || vehicle_m[2] <= at[2] {
            return ManipulatorStatus::OutOfReach;
        }
        let resting_at = |w: &World| resting_at(w, cmd.slot);
        let supported = world.column_height(cmd.slot[0], cmd.slot[1]) == cmd.slot[2];
        // A command reaching here passed the boundary's check, so its code names an operation;
        // one that did not would be answered as if the slot held nothing for it.
        let Ok(operation) = cmd.operation.get() else {
            return ManipulatorStatus::NothingThere;
        };
        match operation {
            ManipulatorOperation::PickUpMarker => {
                if self.carried.is_some() {
                    return ManipulatorStatus::GripperBusy;
                }
                match resting_at(world) {
                    Some(k) if world.markers[k].id == cmd.marker_id => {
                        world.markers[k].in_gripper = true;
                        self.carried = Some(cmd.marker_id);
                        ManipulatorStatus::Done
                    }
                    _ => ManipulatorStatus::NothingThere,
                }
            }
            ManipulatorOperation::PutDownMarker => {
                if self.carried != Some(cmd.marker_id) {
                    return ManipulatorStatus::GripperEmpty;
                }
                if !supported {
                    return ManipulatorStatus::Unsupported;
                }
                if resting_at(world).is_some() {
                    return ManipulatorStatus::Occupied;
                }
                let Some(m) = world.markers.iter_mut().find(|m| m.id == cmd.marker_id) else {
                    return ManipulatorStatus::GripperEmpty;
                };
                m.pose.x_m = at[0];
                m.pose.y_m = at[1];
                m.pose.z_m = at[2];
                m.in_gripper = false;
                self.carried = None;
                ManipulatorStatus::Done
            }
            ManipulatorOperation::PlaceBlock => {
                if !supported {
                    return if world.column_height(cmd.slot[0], cmd.slot[1]) > cmd.slot[2] {
                        ManipulatorStatus::Occupied
                    } else {
                        ManipulatorStatus::Unsupported
                    };
                }
                if resting_at(world).is_some() {
                    return ManipulatorStatus::Occupied;
                }
                match world.place_block(cmd.slot) {
                    Ok(()) => {
                        // place_block counted a version; apply() counts the command's.
                        world.version -= 1;
                        ManipulatorStatus::Done
                    }
                    Err(_) => ManipulatorStatus::Unsupported,
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::Marker;
    use breadcrumb_interfaces::MarkerPose;

    fn world() -> World {
        let mut w = World::new(0.4, 0.1143);
        w.markers.push(Marker {
            id: 3,
            pose: MarkerPose {
                x_m: 0.2,
                y_m: 0.2,
                z_m: 0.0,
                yaw_rad: 0.0,
            },
            in_gripper: false,
        });
        w
    }

    fn cmd(id: u64, operation: ManipulatorOperation, slot: Slot) -> ManipulatorCommand {
        ManipulatorCommand {
            command_id: id,
            operation: operation.into(),
            marker_id: 3,
            slot,
        }
    }

    #[test]
    fn markers_move_and_blocks_stack_once_per_command() {
        use ManipulatorOperation::{PickUpMarker, PlaceBlock, PutDownMarker};
        use ManipulatorStatus::*;
        let mut w = world();
        let mut m = Manipulator::default();
        let above = |s: Slot| {
            let p = rest_point(s, 0.4);
            [p[0], p[1], p[2] + 1.0]
        };
        assert_eq!(
            m.apply(&mut w, [2.0, 2.0, 1.0], &cmd(1, PickUpMarker, [0, 0, 0])),
            OutOfReach
        );
        assert_eq!(
            m.apply(&mut w, above([0, 0, 0]), &cmd(1, PickUpMarker, [0, 0, 0])),
            Done
        );
        assert_eq!(
            m.apply(&mut w, above([0, 0, 0]), &cmd(1, PickUpMarker, [0, 0, 0])),
            AlreadyDone
        );
        assert!(w.markers[0].in_gripper);
        assert_eq!(
            m.apply(&mut w, above([1, 0, 0]), &cmd(2, PlaceBlock, [1, 0, 0])),
            Done
        );
        assert_eq!(
            m.apply(&mut w, above([1, 0, 0]), &cmd(3, PlaceBlock, [1, 0, 0])),
            Occupied
        );
        assert_eq!(
            m.apply(&mut w, above([2, 0, 1]), &cmd(4, PutDownMarker, [2, 0, 1])),
            Unsupported
        );
        assert_eq!(
            m.apply(&mut w, above([1, 0, 1]), &cmd(5, PutDownMarker, [1, 0, 1])),
            Done
        );
        assert!((w.markers[0].pose.z_m - 0.4).abs() < 1e-12 && !w.markers[0].in_gripper);
        // A block cannot go where a marker rests.
        assert_eq!(
            m.apply(&mut w, above([1, 0, 1]), &cmd(6, PlaceBlock, [1, 0, 1])),
            Occupied
        );
        assert_eq!(w.block_count(), 1);
        assert_eq!(w.version, 3, "three acts");
    }
}
