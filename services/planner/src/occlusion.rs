//! Lines of sight through placed blocks, tested exactly (segment against box): the occupancy
//! grid and the segment tests that the plan checker ([`crate::check`](mod@crate::check)) and the planner's
//! certainty table ([`crate::certainty`]) share.

use nalgebra::Vector3;

use crate::structure::Slot;

/// Placed blocks as a dense grid over a bounding box, for exact line-of-sight tests.
#[derive(Debug, Clone)]
pub struct Occupancy {
    lo: Slot,
    dims: [i32; 3],
    filled: Vec<bool>,
    cell: f64,
}

impl Occupancy {
    /// An empty grid over the bounding box of `slots` (cell side `cell` metres).
    #[must_use]
    pub fn new(slots: &[Slot], cell: f64) -> Self {
        let mut lo = [i32::MAX; 3];
        let mut hi = [i32::MIN; 3];
        for s in slots {
            for a in 0..3 {
                lo[a] = lo[a].min(s[a]);
                hi[a] = hi[a].max(s[a]);
            }
        }
        if slots.is_empty() {
            (lo, hi) = ([0; 3], [-1; 3]);
        }
        let dims = [hi[0] - lo[0] + 1, hi[1] - lo[1] + 1, hi[2] - lo[2] + 1];
        let len = dims.iter().map(|&d| d.max(0) as usize).product();
        Self {
            lo,
            dims,
            filled: vec![false; len],
            cell,
        }
    }

    fn index(&self, s: Slot) -> Option<usize> {
        let mut idx = 0usize;
        for a in (0..3).rev() {
            let v = i64::from(s[a]) - i64::from(self.lo[a]);
            if v < 0 || v >= i64::from(self.dims[a]) {
                return None;
            }
            idx = idx * self.dims[a] as usize + v as usize;
        }
        Some(idx)
    }

    /// Marks `s` placed (a slot outside the box is ignored: it can hold no block).
    pub fn set(&mut self, s: Slot) {
        if let Some(i) = self.index(s) {
            self.filled[i] = true;
        }
    }

    /// Marks `s` empty again.
    pub fn clear(&mut self, s: Slot) {
        if let Some(i) = self.index(s) {
            self.filled[i] = false;
        }
    }

    /// True when `s` holds a placed block.
    #[must_use]
    pub fn get(&self, s: Slot) -> bool {
        self.index(s).is_some_and(|i| self.filled[i])
    }

    /// True when the segment `a`–`b` passes through the interior of a placed block.
    #[must_use]
    pub fn blocks(&self, a: &Vector3<f64>, b: &Vector3<f64>) -> bool {
        let hi = [0, 1, 2].map(|ax| self.lo[ax] + self.dims[ax] - 1);
        segment_blocked_within(|s| self.get(s), a, b, self.cell, Some((self.lo, hi)))
    }
}

/// True when the segment `a`–`b` passes through the interior of a block `placed` says is
/// there: every cell of the segment's bounding box is tested exactly ([`segment_enters_box`]).
pub fn segment_blocked(
    placed: impl Fn(Slot) -> bool,
    a: &Vector3<f64>,
    b: &Vector3<f64>,
    cell: f64,
) -> bool {
    segment_blocked_within(placed, a, b, cell, None)
}

pub(crate) fn segment_blocked_within(
    placed: impl Fn(Slot) -> bool,
    a: &Vector3<f64>,
    b: &Vector3<f64>,
    cell: f64,
    clip: Option<(Slot, Slot)>,
) -> bool {
    #[allow(clippy::cast_possible_truncation)]
    let cell_of = |v: f64| (v / cell).floor() as i32;
    let mut lo = [0, 1, 2].map(|ax| cell_of(a[ax].min(b[ax])));
    let mut hi = [0, 1, 2].map(|ax| cell_of(a[ax].max(b[ax])));
    if let Some((clo, chi)) = clip {
        lo = [0, 1, 2].map(|ax| lo[ax].max(clo[ax]));
        hi = [0, 1, 2].map(|ax| hi[ax].min(chi[ax]));
    }
    for k in lo[2].max(0)..=hi[2] {
        for j in lo[1]..=hi[1] {
            for i in lo[0]..=hi[0] {
                if placed([i, j, k]) && segment_enters_box(a, b, [i, j, k], cell) {
                    return true;
                }
            }
        }
    }
    false
}

/// Slab test: the segment `a`–`b` runs through the open box of `slot` for a positive length
/// (touching a face, as a marker lying on a block does, is not blocking).
pub fn segment_enters_box(a: &Vector3<f64>, b: &Vector3<f64>, slot: Slot, cell: f64) -> bool {
    const EPS: f64 = 1e-9;
    let d = b - a;
    let (mut t0, mut t1) = (0.0_f64, 1.0_f64);
    for ax in 0..3 {
        let lo = f64::from(slot[ax]) * cell + EPS;
        let hi = (f64::from(slot[ax]) + 1.0) * cell - EPS;
        if d[ax].abs() < 1e-15 {
            if a[ax] <= lo || a[ax] >= hi {
                return false;
            }
        } else {
            let (mut ta, mut tb) = ((lo - a[ax]) / d[ax], (hi - a[ax]) / d[ax]);
            if ta > tb {
                core::mem::swap(&mut ta, &mut tb);
            }
            t0 = t0.max(ta);
            t1 = t1.min(tb);
            if t0 >= t1 {
                return false;
            }
        }
    }
    t1 - t0 > EPS
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_segment_touching_a_face_is_not_blocked_but_one_through_is() {
        let cell = 0.4;
        // A marker lying on block [0,0,0]: the ray ends on its top face.
        let eye = Vector3::new(0.2, 0.2, 1.4);
        let on_top = Vector3::new(0.2, 0.2, 0.4 + 1e-6);
        assert!(!segment_enters_box(&eye, &on_top, [0, 0, 0], cell));
        // A ray from above to the foundation beside a block, passing through it.
        let eye = Vector3::new(-0.2, 0.2, 1.0);
        let beyond = Vector3::new(0.6, 0.2, 0.0);
        assert!(segment_enters_box(&eye, &beyond, [0, 0, 0], cell));
        // Grazing an edge exactly: not blocked.
        let a = Vector3::new(-0.2, 0.4, 0.2);
        let b = Vector3::new(0.6, 0.4, 0.2);
        assert!(!segment_enters_box(&a, &b, [0, 0, 0], cell));
    }

    #[test]
    fn occupancy_finds_the_block_in_the_way() {
        let slots = [[0, 0, 0], [1, 0, 0], [1, 0, 1]];
        let mut occ = Occupancy::new(&slots, 0.4);
        let eye = Vector3::new(0.2, 0.2, 1.0);
        let marker = Vector3::new(1.0, 0.2, 1e-6);
        assert!(!occ.blocks(&eye, &marker));
        occ.set([1, 0, 1]);
        assert!(
            occ.blocks(&eye, &marker),
            "the tall block hides the far marker"
        );
    }
}
