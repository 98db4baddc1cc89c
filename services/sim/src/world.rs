//! The simulated world: a flat foundation (z = 0) on a grid of cells, blocks stacked in columns,
//! flat markers lying on the foundation or on block tops, and the vehicle.

use std::collections::HashMap;

use breadcrumb_interfaces::{MarkerMapEntry, MarkerPose, SimWorld, Slot, WorldPose};
use iceoryx2_bb_container::vector::Vector;
use nalgebra::{Point3, UnitQuaternion, Vector3};

/// Default grid cell, metres (the authors' foundation).
pub const DEFAULT_CELL_SIZE_M: f64 = 0.4;
/// Default side of a marker's black square, metres (the authors' 4.5 in markers).
pub const DEFAULT_MARKER_SIDE_M: f64 = 0.1143;

/// One marker of the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Marker {
    /// tag36h11 id.
    pub id: u32,
    /// Centre of its face and heading.
    pub pose: MarkerPose,
    /// True while the vehicle carries it (then it is not drawn).
    pub in_gripper: bool,
}

/// What can be wrong with a world.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WorldError {
    /// Two markers share an id.
    #[error("marker id {0} appears twice")]
    DuplicateMarker(u32),
    /// A marker pose has a non-finite number.
    #[error("marker {0}: its pose has a non-finite number")]
    BadMarkerPose(u32),
    /// A block floats.
    #[error("block {0:?} has nothing under it")]
    Floating(Slot),
    /// A bad cell size or marker side.
    #[error("{what} must be positive and finite, got {value}")]
    BadSize {
        /// Which.
        what: &'static str,
        /// The value.
        value: f64,
    },
    /// A world file that cannot be read or parsed.
    #[error("{origin}: {detail}")]
    File {
        /// The file.
        origin: String,
        /// What is wrong, with the field's path.
        detail: String,
    },
    /// More than the messages carry.
    #[error("{what}: {count} is more than the {max} a SimWorld message carries")]
    TooMany {
        /// Which.
        what: &'static str,
        /// How many.
        count: usize,
        /// The limit.
        max: usize,
    },
}

/// The world's static part (everything but the vehicle) and the vehicle's pose.
#[derive(Debug, Clone, PartialEq)]
pub struct World {
    /// Grid cell, metres.
    pub cell_size_m: f64,
    /// Side of a marker's black square, metres.
    pub marker_side_m: f64,
    /// Markers.
    pub markers: Vec<Marker>,
    /// Column heights: (i, j) -> number of blocks stacked there.
    columns: HashMap<(i32, i32), i32>,
    /// Incremented on every change of markers or blocks.
    pub version: u64,
    /// The vehicle.
    pub vehicle: WorldPose,
}

impl World {
    /// An empty foundation.
    #[must_use]
    pub fn new(cell_size_m: f64, marker_side_m: f64) -> Self {
        Self {
            cell_size_m,
            marker_side_m,
            markers: Vec::new(),
            columns: HashMap::new(),
            version: 0,
            vehicle: WorldPose::default(),
        }
    }

    /// A field of `nx x ny` markers (ids from 0) on the foundation, `spacing_cells` cells apart,
    /// each at a cell centre, headings varied so no two look alike to a symmetric detector.
    #[must_use]
    pub fn marker_field(nx: u32, ny: u32, spacing_cells: i32) -> Self {
        let mut w = Self::new(DEFAULT_CELL_SIZE_M, DEFAULT_MARKER_SIDE_M);
        let c = w.cell_size_m;
        for j in 0..ny {
            for i in 0..nx {
                let id = j * nx + i;
                let (ci, cj) = (i as i32 * spacing_cells, j as i32 * spacing_cells);
                w.markers.push(Marker {
                    id,
                    pose: MarkerPose {
                        x_m: (f64::from(ci) + 0.5) * c,
                        y_m: (f64::from(cj) + 0.5) * c,
                        z_m: 0.0,
                        yaw_rad: 0.3 * f64::from(id % 7),
                    },
                    in_gripper: false,
                });
            }
        }
        w
    }

    /// Checks the world.
    ///
    /// # Errors
    /// [`WorldError`] naming the marker or block.
    pub fn validate(&self) -> Result<(), WorldError> {
        for (what, value) in [
            ("cell_size_m", self.cell_size_m),
            ("marker_side_m", self.marker_side_m),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(WorldError::BadSize { what, value });
            }
        }
        let mut seen = std::collections::HashSet::new();
        for m in &self.markers {
            if !seen.insert(m.id) {
                return Err(WorldError::DuplicateMarker(m.id));
            }
            let p = m.pose;
            if ![p.x_m, p.y_m, p.z_m, p.yaw_rad]
                .iter()
                .all(|v| v.is_finite())
            {
                return Err(WorldError::BadMarkerPose(m.id));
            }
        }
        let max = breadcrumb_interfaces::MAX_MAP_MARKERS;
        if self.markers.len() > max {
            return Err(WorldError::TooMany {
                what: "markers",
                count: self.markers.len(),
                max,
            });
        }
        let blocks = self.block_count();
        if blocks > breadcrumb_interfaces::MAX_SIM_BLOCKS {
            return Err(WorldError::TooMany {
                what: "blocks",
                count: blocks,
                max: breadcrumb_interfaces::MAX_SIM_BLOCKS,
            });
        }
        Ok(())
    }

    /// Places a block at `slot` (on the foundation or on the column's top block).
    ///
    /// # Errors
    /// [`WorldError::Floating`] if the column below is not as high as `slot[2]`.
    pub fn place_block(&mut self, slot: Slot) -> Result<(), WorldError> {
        if self.column_height(slot[0], slot[1]) != slot[2] {
            return Err(WorldError::Floating(slot));
        }
        *self.columns.entry((slot[0], slot[1])).or_insert(0) += 1;
        self.version += 1;
        Ok(())
    }

    /// Blocks stacked in column `(i, j)`.
    #[must_use]
    pub fn column_height(&self, i: i32, j: i32) -> i32 {
        self.columns.get(&(i, j)).copied().unwrap_or(0)
    }

    /// Every column with at least one block: `((i, j), height)`.
    pub fn columns(&self) -> impl Iterator<Item = ((i32, i32), i32)> + '_ {
        self.columns
            .iter()
            .map(|(&k, &h)| (k, h))
            .filter(|&(_, h)| h > 0)
    }

    /// Number of blocks.
    #[must_use]
    pub fn block_count(&self) -> usize {
        self.columns.values().map(|&h| h.max(0) as usize).sum()
    }

    /// True when the segment from `eye` to `target` (world, metres) passes no placed block
    /// (sampled every 1/16 of a cell; a target lying on a block's top is not hidden by it).
    #[must_use]
    pub fn line_of_sight(&self, eye: &[f64; 3], target: &[f64; 3]) -> bool {
        let d = [target[0] - eye[0], target[1] - eye[1], target[2] - eye[2]];
        let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let steps = ((len / (self.cell_size_m / 16.0)).ceil() as usize).clamp(1, 100_000);
        // Stop just short of the target: its own supporting top does not hide it.
        for k in 0..steps {
            let f = k as f64 / steps as f64;
            let p = [eye[0] + f * d[0], eye[1] + f * d[1], eye[2] + f * d[2]];
            let (i, j) = self.cell_of(p[0], p[1]);
            let top = f64::from(self.column_height(i, j)) * self.cell_size_m;
            if p[2] < top - 1e-6 {
                return false;
            }
        }
        true
    }

    /// The grid cell `(i, j)` under a world point.
    #[must_use]
    pub fn cell_of(&self, x_m: f64, y_m: f64) -> (i32, i32) {
        (
            (x_m / self.cell_size_m).floor() as i32,
            (y_m / self.cell_size_m).floor() as i32,
        )
    }

    /// The world as a [`SimWorld`] message.
    ///
    /// # Errors
    /// [`WorldError::TooMany`] past the message's capacity.
    pub fn to_message(&self, stamp_ns: u64) -> Result<SimWorld, WorldError> {
        let mut msg = SimWorld {
            stamp_ns,
            version: self.version,
            vehicle: self.vehicle,
            cell_size_m: self.cell_size_m,
            marker_side_m: self.marker_side_m,
            ..SimWorld::default()
        };
        let too_many = |what, count, max| WorldError::TooMany { what, count, max };
        for m in &self.markers {
            msg.markers
                .push(MarkerMapEntry {
                    id: m.id,
                    in_gripper: m.in_gripper.into(),
                    pose: m.pose,
                })
                .map_err(|_| {
                    too_many(
                        "markers",
                        self.markers.len(),
                        breadcrumb_interfaces::MAX_MAP_MARKERS,
                    )
                })?;
        }
        let mut cols: Vec<_> = self.columns().collect();
        cols.sort_unstable();
        for ((i, j), h) in cols {
            for k in 0..h {
                msg.blocks.push([i, j, k]).map_err(|_| {
                    too_many(
                        "blocks",
                        self.block_count(),
                        breadcrumb_interfaces::MAX_SIM_BLOCKS,
                    )
                })?;
            }
        }
        Ok(msg)
    }

    /// The world a [`SimWorld`] message describes.
    ///
    /// # Errors
    /// [`WorldError`] if the message describes an invalid world.
    pub fn from_message(msg: &SimWorld) -> Result<Self, WorldError> {
        let mut w = Self::new(msg.cell_size_m, msg.marker_side_m);
        w.markers = msg
            .markers
            .as_slice()
            .iter()
            .map(|e| Marker {
                id: e.id,
                pose: e.pose,
                in_gripper: e.in_gripper == true,
            })
            .collect();
        let mut blocks: Vec<Slot> = msg.blocks.as_slice().to_vec();
        blocks.sort_unstable_by_key(|s| (s[2], s[0], s[1]));
        for b in blocks {
            w.place_block(b)?;
        }
        w.version = msg.version;
        w.vehicle = msg.vehicle;
        w.validate()?;
        Ok(w)
    }
}

/// A world file: markers at slots (resting on the foundation or a block top: the centre of the
/// slot's bottom face), optional blocks already placed.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct WorldFile {
    #[serde(default = "default_cell")]
    cell_size_m: f64,
    #[serde(default = "default_side")]
    marker_side_m: f64,
    markers: Vec<FileMarker>,
    #[serde(default)]
    blocks: Vec<Slot>,
}

#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct FileMarker {
    id: u32,
    slot: Slot,
    #[serde(default)]
    yaw_rad: f64,
}

fn default_cell() -> f64 {
    DEFAULT_CELL_SIZE_M
}

fn default_side() -> f64 {
    DEFAULT_MARKER_SIDE_M
}

impl World {
    /// A world from its JSON file text: `{"cell_size_m":0.4,"marker_side_m":0.1143,
    /// "markers":[{"id":0,"slot":[i,j,k],"yaw_rad":0.0}],"blocks":[[i,j,k]]}` (cell, side, yaw
    /// and blocks optional).
    ///
    /// # Errors
    /// [`WorldError`] naming the file and the field, marker or block.
    pub fn from_json(text: &str, origin: &str) -> Result<Self, WorldError> {
        let de = &mut serde_json::Deserializer::from_str(text);
        let f: WorldFile = serde_path_to_error::deserialize(de).map_err(|e| WorldError::File {
            origin: origin.to_owned(),
            detail: format!("at {}: {}", e.path(), e.inner()),
        })?;
        let mut w = Self::new(f.cell_size_m, f.marker_side_m);
        let mut blocks = f.blocks;
        blocks.sort_unstable_by_key(|s| (s[2], s[0], s[1]));
        for b in blocks {
            w.place_block(b)?;
        }
        let c = f.cell_size_m;
        for m in f.markers {
            w.markers.push(Marker {
                id: m.id,
                pose: MarkerPose {
                    x_m: (f64::from(m.slot[0]) + 0.5) * c,
                    y_m: (f64::from(m.slot[1]) + 0.5) * c,
                    z_m: f64::from(m.slot[2]) * c,
                    yaw_rad: m.yaw_rad,
                },
                in_gripper: false,
            });
        }
        w.version = 0;
        w.validate()?;
        Ok(w)
    }
}

/// A rigid pose as nalgebra types: `(position, world_from_body)`.
#[must_use]
pub fn pose_to_nalgebra(p: &WorldPose) -> (Point3<f64>, UnitQuaternion<f64>) {
    let [w, x, y, z] = p.orientation;
    (
        Point3::from(Vector3::from(p.position_m)),
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z)),
    )
}

/// A [`WorldPose`] from nalgebra types.
#[must_use]
pub fn pose_from_nalgebra(position: &Point3<f64>, orientation: &UnitQuaternion<f64>) -> WorldPose {
    let q = orientation.quaternion();
    WorldPose {
        position_m: [position.x, position.y, position.z],
        orientation: [q.w, q.i, q.j, q.k],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn worlds_round_trip_through_the_message_and_refuse_floating_blocks() {
        let mut w = World::marker_field(3, 2, 3);
        w.place_block([0, 0, 0]).expect("on the foundation");
        w.place_block([0, 0, 1]).expect("on a block");
        assert_eq!(
            w.place_block([5, 5, 1]),
            Err(WorldError::Floating([5, 5, 1]))
        );
        w.vehicle.position_m = [1.0, 2.0, 1.5];
        let msg = w.to_message(7).expect("fits");
        assert_eq!(msg.blocks.len(), 2);
        let back = World::from_message(&msg).expect("valid");
        assert_eq!(back, w);
        let mut dup = w.clone();
        dup.markers.push(dup.markers[0]);
        assert_eq!(dup.validate(), Err(WorldError::DuplicateMarker(0)));
    }
}
