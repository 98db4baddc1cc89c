//! The structure to build: grid slots of blocks, the markers' start slots, and their validation.
//!
//! Slot `[i, j, k]` is the cube `[i c, (i+1) c] x [j c, (j+1) c] x [k c, (k+1) c]` for cell size `c`;
//! `k` is the layer, 0 on the foundation. A marker "at" a slot rests at the centre of that cube's
//! bottom face. Sources: the authors' JSON format (`block_type` `normal` is a block to place,
//! `localization` a marker's start slot), or a generator (`pyramid:30,24,18`, `box:X,Y,Z`,
//! `wall:L,H`).

use std::collections::{BTreeMap, BTreeSet, HashSet};
use std::path::Path;

use serde::Deserialize;

/// A grid slot `[i, j, k]`.
pub type Slot = [i32; 3];

/// The authors' foundation grid cell (NOTES §8).
pub const DEFAULT_CELL_SIZE_M: f64 = 0.4;

/// Cells left free around a generated structure, where its markers start.
pub const GENERATED_MARGIN: i32 = 2;

/// The largest structure accepted, in blocks (a bound against typos such as `box:1000,1000,1000`).
pub const MAX_BLOCKS: usize = 2_000_000;

/// Why a structure was refused. Each message names the file or generator, and the slot or layer.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StructureError {
    /// The file could not be read.
    #[error("{origin}: cannot read: {detail}")]
    Io {
        /// The file.
        origin: String,
        /// The OS error.
        detail: String,
    },
    /// Not JSON of the authors' shape.
    #[error("{origin}: not a structure file: {detail}")]
    Parse {
        /// The file.
        origin: String,
        /// The parser's message.
        detail: String,
    },
    /// A generator that cannot be read.
    #[error("{origin}: {problem}")]
    Generator {
        /// The generator as given.
        origin: String,
        /// What is wrong.
        problem: String,
    },
    /// A field has an unusable value.
    #[error("{origin}: `{field}` {problem}")]
    Field {
        /// The file.
        origin: String,
        /// The field.
        field: String,
        /// What is wrong.
        problem: String,
    },
    /// The structure has no block.
    #[error("{origin}: the structure has no block to place")]
    Empty {
        /// The file or generator.
        origin: String,
    },
    /// The same slot twice.
    #[error("{origin}: slot {slot:?} is listed twice ({what})")]
    Duplicate {
        /// The file or generator.
        origin: String,
        /// The slot.
        slot: Slot,
        /// Which lists it is in.
        what: &'static str,
    },
    /// A slot outside the grid the file declares.
    #[error("{origin}: slot {slot:?} is outside the {dims:?} grid")]
    OutsideGrid {
        /// The file.
        origin: String,
        /// The slot.
        slot: Slot,
        /// `dimension_x, dimension_y, dimension_z`.
        dims: [i32; 3],
    },
    /// A block with nothing under it.
    #[error("{origin}: block {slot:?} has nothing under it (no block at {below:?})")]
    Unsupported {
        /// The file or generator.
        origin: String,
        /// The block.
        slot: Slot,
        /// The slot that would hold it up.
        below: Slot,
    },
    /// A marker that does not start on the foundation.
    #[error(
        "{origin}: marker start {slot:?} is not on the foundation (layer 0); at the start no block is placed to rest on"
    )]
    MarkerOffFoundation {
        /// The file.
        origin: String,
        /// The start slot.
        slot: Slot,
    },
    /// Fewer markers than the plan asks for.
    #[error("{origin}: {have} marker start slots for {need} markers")]
    TooFewMarkers {
        /// The file.
        origin: String,
        /// Start slots in the file.
        have: usize,
        /// Markers asked for.
        need: usize,
    },
}

/// A validated structure.
#[derive(Debug, Clone, PartialEq)]
pub struct Structure {
    /// Where it came from (file or generator), for messages.
    pub origin: String,
    /// Cell side, metres.
    pub cell_size_m: f64,
    /// The blocks, sorted by layer, then `j`, then `i`.
    pub blocks: Vec<Slot>,
    /// The markers' start slots, all on the foundation, none on a block slot.
    pub marker_starts: Vec<Slot>,
}

/// The authors' file layout.
#[derive(Deserialize)]
struct StructureFile {
    dimension_x: Option<i32>,
    dimension_y: Option<i32>,
    dimension_z: Option<i32>,
    cell_side_length: f64,
    structure: Vec<Entry>,
}

#[derive(Deserialize)]
struct Entry {
    x: i32,
    y: i32,
    z: i32,
    block_type: String,
}

impl Structure {
    /// A structure from `--structure`: a generator (`pyramid:...`, `box:...`, `wall:...`) or a
    /// file in the authors' format.
    ///
    /// # Errors
    /// [`StructureError`] naming the problem.
    pub fn from_arg(arg: &str) -> Result<Self, StructureError> {
        match arg.split_once(':') {
            Some((kind, _)) if ["pyramid", "box", "wall"].contains(&kind) => Self::generate(arg),
            _ => Self::from_file(Path::new(arg)),
        }
    }

    /// Reads the authors' JSON format.
    ///
    /// # Errors
    /// [`StructureError`].
    pub fn from_file(path: &Path) -> Result<Self, StructureError> {
        let origin = path.display().to_string();
        let text =
            breadcrumb_node::files::read_limited(path, breadcrumb_node::files::MAX_DOCUMENT_BYTES)
                .map_err(|e| StructureError::Io {
                    origin: origin.clone(),
                    detail: e.to_string(),
                })?;
        Self::from_json_str(&text, &origin)
    }

    /// Parses the authors' JSON format; `origin` names it in errors.
    ///
    /// # Errors
    /// [`StructureError`].
    pub fn from_json_str(text: &str, origin: &str) -> Result<Self, StructureError> {
        let file: StructureFile =
            serde_json::from_str(text).map_err(|e| StructureError::Parse {
                origin: origin.to_owned(),
                detail: e.to_string(),
            })?;
        if !(file.cell_side_length.is_finite() && file.cell_side_length > 0.0) {
            return Err(StructureError::Field {
                origin: origin.to_owned(),
                field: "cell_side_length".to_owned(),
                problem: format!("must be positive, is {}", file.cell_side_length),
            });
        }
        let dims = [file.dimension_x, file.dimension_y, file.dimension_z];
        let mut blocks = Vec::new();
        let mut markers = Vec::new();
        for (n, e) in file.structure.iter().enumerate() {
            let slot = [e.x, e.y, e.z];
            // The declared grid bounds the blocks; marker starts may lie outside it (the
            // authors' pallet4.json puts two at x = 21 in a 20-wide grid).
            if let [Some(dx), Some(dy), Some(dz)] = dims
                && e.block_type == "normal"
                && (0..3).any(|a| slot[a] < 0 || slot[a] >= [dx, dy, dz][a])
            {
                return Err(StructureError::OutsideGrid {
                    origin: origin.to_owned(),
                    slot,
                    dims: [dx, dy, dz],
                });
            }
            match e.block_type.as_str() {
                "normal" => blocks.push(slot),
                "localization" => markers.push(slot),
                other => {
                    return Err(StructureError::Field {
                        origin: origin.to_owned(),
                        field: format!("structure[{n}].block_type"),
                        problem: format!("is `{other}`, not `normal` or `localization`"),
                    });
                }
            }
        }
        Self::new(origin, file.cell_side_length, blocks, markers)
    }

    /// A generated structure: `pyramid:A,B,C,...` (square layers of those sides, centred on the
    /// first), `box:X,Y,Z`, `wall:L,H` (one block thick). It sits [`GENERATED_MARGIN`] cells from
    /// the grid's origin; its markers start on the foundation in that margin, in a compact
    /// group at the origin corner (as many as [`Self::with_markers`] later asks for).
    ///
    /// # Errors
    /// [`StructureError::Generator`] for a malformed or too large generator.
    pub fn generate(spec: &str) -> Result<Self, StructureError> {
        let bad = |problem: String| StructureError::Generator {
            origin: spec.to_owned(),
            problem,
        };
        let (kind, rest) = spec
            .split_once(':')
            .ok_or_else(|| bad("expected KIND:N,N,...".to_owned()))?;
        let sizes = rest
            .split(',')
            .map(|s| {
                s.trim()
                    .parse::<u32>()
                    .ok()
                    .filter(|&n| (1..=10_000).contains(&n))
                    .map(|n| n as i32)
                    .ok_or_else(|| bad(format!("`{s}` is not a whole number from 1 to 10000")))
            })
            .collect::<Result<Vec<i32>, _>>()?;
        let m = GENERATED_MARGIN;
        let count = |dims: &[i32]| {
            dims.iter()
                .map(|&v| u64::from(v.unsigned_abs()))
                .product::<u64>()
        };
        let total: u64 = match (kind, sizes.as_slice()) {
            ("pyramid", s) if !s.is_empty() => s.iter().map(|&a| count(&[a, a])).sum(),
            ("box", s @ [_, _, _]) => count(s),
            ("wall", s @ [_, _]) => count(s),
            ("pyramid", _) => {
                return Err(bad("a pyramid needs at least one layer side".to_owned()));
            }
            ("box", _) => return Err(bad("a box needs three sides, box:X,Y,Z".to_owned())),
            ("wall", _) => {
                return Err(bad(
                    "a wall needs a length and a height, wall:L,H".to_owned()
                ));
            }
            _ => {
                return Err(bad(format!(
                    "unknown generator `{kind}` (pyramid, box, wall)"
                )));
            }
        };
        if total > MAX_BLOCKS as u64 {
            return Err(bad(format!(
                "{total} blocks is more than the {MAX_BLOCKS} accepted"
            )));
        }
        // Every generator is a stack of rectangular layers: (x offset, y offset, x side, y side).
        let layers: Vec<(i32, i32, i32, i32)> = match (kind, sizes.as_slice()) {
            ("box", &[x, y, z]) => (0..z).map(|_| (m, m, x, y)).collect(),
            ("wall", &[l, h]) => (0..h).map(|_| (m, m, l, 1)).collect(),
            (_, sides) => {
                if let Some(k) = (1..sides.len()).find(|&k| sides[k] > sides[k - 1]) {
                    return Err(bad(format!(
                        "layer {k} (side {}) is wider than layer {} (side {}): it would overhang",
                        sides[k],
                        k - 1,
                        sides[k - 1]
                    )));
                }
                sides
                    .iter()
                    .map(|&side| {
                        let off = m + (sides[0] - side) / 2;
                        (off, off, side, side)
                    })
                    .collect()
            }
        };
        let mut blocks = Vec::with_capacity(total as usize);
        for (k, &(ox, oy, sx, sy)) in layers.iter().enumerate() {
            for j in 0..sy {
                for i in 0..sx {
                    blocks.push([ox + i, oy + j, k as i32]);
                }
            }
        }
        Self::new(spec, DEFAULT_CELL_SIZE_M, blocks, Vec::new())
    }

    /// Validates and builds: no duplicate slot, every block at `k > 0` on a block, marker starts
    /// on the foundation and off the blocks. A layer may be in several separate parts: the planner
    /// walks the markers between them, or names the parts it cannot reach.
    ///
    /// # Errors
    /// [`StructureError`] naming the slot or layer.
    pub fn new(
        origin: &str,
        cell_size_m: f64,
        mut blocks: Vec<Slot>,
        marker_starts: Vec<Slot>,
    ) -> Result<Self, StructureError> {
        let origin_s = origin.to_owned();
        if blocks.is_empty() {
            return Err(StructureError::Empty { origin: origin_s });
        }
        blocks.sort_by_key(|s| (s[2], s[1], s[0]));
        if let Some(w) = blocks.windows(2).find(|w| w[0] == w[1]) {
            return Err(StructureError::Duplicate {
                origin: origin_s,
                slot: w[0],
                what: "as a block",
            });
        }
        let set: HashSet<Slot> = blocks.iter().copied().collect();
        for &b in &blocks {
            let below = [b[0], b[1], b[2] - 1];
            if b[2] < 0 {
                return Err(StructureError::Unsupported {
                    origin: origin_s,
                    slot: b,
                    below,
                });
            }
            if b[2] > 0 && !set.contains(&below) {
                return Err(StructureError::Unsupported {
                    origin: origin_s,
                    slot: b,
                    below,
                });
            }
        }
        let mut seen = HashSet::new();
        for &s in &marker_starts {
            if s[2] != 0 {
                return Err(StructureError::MarkerOffFoundation {
                    origin: origin_s,
                    slot: s,
                });
            }
            if set.contains(&s) {
                return Err(StructureError::Duplicate {
                    origin: origin_s,
                    slot: s,
                    what: "as a block and as a marker start",
                });
            }
            if !seen.insert(s) {
                return Err(StructureError::Duplicate {
                    origin: origin_s,
                    slot: s,
                    what: "as a marker start",
                });
            }
        }
        Ok(Self {
            origin: origin_s,
            cell_size_m,
            blocks,
            marker_starts,
        })
    }

    /// The structure with exactly `m` markers: the file's start slots (there must be at least
    /// `m`; the first `m` are used), or, for a structure without any (a generator, or a file
    /// without `localization` entries), `m` start slots in a row from the grid's origin, clear
    /// of the blocks.
    ///
    /// # Errors
    /// [`StructureError::TooFewMarkers`].
    pub fn with_markers(mut self, m: usize) -> Result<Self, StructureError> {
        if self.marker_starts.is_empty() {
            // A row along i from the grid's origin, one cell apart (well within coverage of each
            // other), on the first row j >= 0 that no block occupies.
            let taken: HashSet<Slot> = self.blocks.iter().copied().collect();
            let row = (0..)
                .find(|&j| (0..m as i32).all(|i| !taken.contains(&[i, j, 0])))
                .expect("some row is free: there are finitely many blocks");
            self.marker_starts = (0..m as i32).map(|i| [i, row, 0]).collect();
        }
        if self.marker_starts.len() < m {
            return Err(StructureError::TooFewMarkers {
                origin: self.origin,
                have: self.marker_starts.len(),
                need: m,
            });
        }
        self.marker_starts.truncate(m);
        Ok(self)
    }

    /// The layers, bottom up: `(k, slots)`.
    #[must_use]
    pub fn layers(&self) -> Vec<(i32, Vec<Slot>)> {
        let mut by_layer: BTreeMap<i32, Vec<Slot>> = BTreeMap::new();
        for &b in &self.blocks {
            by_layer.entry(b[2]).or_default().push(b);
        }
        by_layer.into_iter().collect()
    }
}

/// The edge-connected pieces of one layer: a slot of each (its smallest) and its size, largest
/// piece first.
pub fn components(slots: &[Slot]) -> Vec<(Slot, usize)> {
    let mut left: BTreeSet<Slot> = slots.iter().copied().collect();
    let mut out = Vec::new();
    while let Some(&start) = left.iter().next() {
        left.remove(&start);
        let mut stack = vec![start];
        let mut size = 0;
        while let Some(s) = stack.pop() {
            size += 1;
            for (di, dj) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
                let n = [s[0] + di, s[1] + dj, s[2]];
                if left.remove(&n) {
                    stack.push(n);
                }
            }
        }
        out.push((start, size));
    }
    out.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const REFERENCE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/structures");

    #[test]
    fn the_authors_files_load() {
        let s = Structure::from_file(&Path::new(REFERENCE).join("pallet4.json")).unwrap();
        assert_eq!(s.blocks.len(), 4);
        assert_eq!(s.marker_starts.len(), 4);
        assert_eq!(s.cell_size_m, 0.4);
        assert_eq!(s.layers().len(), 2);
        let s = Structure::from_file(&Path::new(REFERENCE).join("pallet12.json")).unwrap();
        assert_eq!((s.blocks.len(), s.marker_starts.len()), (12, 2));
        let s = Structure::from_file(&Path::new(REFERENCE).join("stack4.json")).unwrap();
        assert_eq!(
            s.blocks,
            vec![[19, 19, 0], [19, 19, 1], [19, 19, 2], [19, 19, 3]]
        );
        let s = s.with_markers(3).unwrap();
        assert_eq!(s.marker_starts.len(), 3);
        assert!(
            s.marker_starts
                .iter()
                .all(|m| m[2] == 0 && !s.blocks.contains(m))
        );
    }

    #[test]
    fn generators_make_the_papers_shapes() {
        let p = Structure::from_arg("pyramid:30,24,18").unwrap();
        assert_eq!(p.blocks.len(), 1800);
        let layers = p.layers();
        assert_eq!(
            layers.iter().map(|(_, s)| s.len()).collect::<Vec<_>>(),
            [900, 576, 324]
        );
        // Centred: the top layer starts 6 cells in from the base.
        assert_eq!(
            layers[2].1[0],
            [GENERATED_MARGIN + 6, GENERATED_MARGIN + 6, 2]
        );
        assert_eq!(
            Structure::generate("pyramid:10,8,6").unwrap().blocks.len(),
            200
        );
        assert_eq!(Structure::generate("box:4,3,2").unwrap().blocks.len(), 24);
        let w = Structure::generate("wall:5,3").unwrap();
        assert_eq!(w.blocks.len(), 15);
        let w = w.with_markers(3).unwrap();
        assert_eq!(w.marker_starts.len(), 3);
        assert!(w.marker_starts.iter().all(|m| !w.blocks.contains(m)));
    }

    #[test]
    fn malformed_structures_name_the_slot_or_layer() {
        let e = |r: Result<Structure, StructureError>| r.unwrap_err().to_string();
        let file = |entries: &str| {
            format!(
                r#"{{"dimension_x":10,"dimension_y":10,"dimension_z":5,"cell_side_length":0.4,"structure":[{entries}]}}"#
            )
        };
        let b = |x: i32, y: i32, z: i32, t: &str| {
            format!(r#"{{"x":{x},"y":{y},"z":{z},"block_type":"{t}"}}"#)
        };
        let msg = e(Structure::from_json_str(
            &file(&[b(1, 1, 0, "normal"), b(1, 1, 2, "normal")].join(",")),
            "s.json",
        ));
        assert!(
            msg.contains("[1, 1, 2]") && msg.contains("nothing under it"),
            "{msg}"
        );
        let msg = e(Structure::from_json_str(
            &file(&[b(1, 1, 0, "normal"), b(1, 1, 0, "normal")].join(",")),
            "s.json",
        ));
        assert!(msg.contains("[1, 1, 0]") && msg.contains("twice"), "{msg}");
        let msg = e(Structure::from_json_str(
            &file(&[b(1, 1, 0, "normal"), b(1, 1, 0, "localization")].join(",")),
            "s.json",
        ));
        assert!(msg.contains("marker start"), "{msg}");
        let msg = e(Structure::from_json_str(
            &file(&b(12, 1, 0, "normal")),
            "s.json",
        ));
        assert!(
            msg.contains("[12, 1, 0]") && msg.contains("outside"),
            "{msg}"
        );
        let msg = e(Structure::from_json_str(
            &file(&[b(1, 1, 0, "normal"), b(3, 3, 1, "localization")].join(",")),
            "s.json",
        ));
        assert!(msg.contains("not on the foundation"), "{msg}");
        let msg = e(Structure::from_json_str(
            &file(&b(1, 1, 0, "roof")),
            "s.json",
        ));
        assert!(msg.contains("structure[0].block_type"), "{msg}");
        let msg = e(Structure::from_json_str(&file(""), "s.json"));
        assert!(msg.contains("no block"), "{msg}");
        let msg = e(Structure::from_json_str("{", "s.json"));
        assert!(msg.starts_with("s.json: not a structure file"), "{msg}");
        let two = Structure::from_json_str(
            &file(&[b(1, 1, 0, "normal"), b(3, 3, 0, "localization")].join(",")),
            "s.json",
        )
        .unwrap();
        let msg = e(two.with_markers(3));
        assert!(msg.contains("1 marker start slots for 3 markers"), "{msg}");
        for (spec, needle) in [
            ("pyramid:6,8", "overhang"),
            ("box:1,2", "three sides"),
            ("wall:0,2", "`0`"),
            ("cone:3", "unknown generator"),
            ("box:10000,10000,10000", "more than"),
            ("pyramid:x", "`x`"),
        ] {
            let msg = e(Structure::generate(spec));
            assert!(
                msg.starts_with(spec) && msg.contains(needle),
                "{spec}: {msg}"
            );
        }
        assert!(e(Structure::from_arg("/nonexistent/s.json")).contains("cannot read"));
    }
}
