//! What the vehicle's downward fisheye sees: every pixel's ray (through the Kannala-Brandt
//! model of the calibration) cast against the foundation, the block columns (which occlude) and
//! the markers lying on them, then sensor noise.
//!
//! Rays are computed once per camera ([`Renderer::new`]); a frame costs one rotation, a grid
//! walk over the block columns and a marker lookup per pixel, parallel over rows. Pixels near a
//! marker are supersampled (`supersample²` rays each, interpolated from the ray table) so marker
//! edges are anti-aliased as a real lens blurs them, which is what sub-pixel corner refinement
//! needs to be unbiased.

use std::collections::HashMap;

use breadcrumb_camera_model::Camera;
use nalgebra::{Point3, Rotation3, Vector3};
use rayon::prelude::*;

use crate::tags::{TagError, TagImage, tag36h11};
use crate::world::World;

/// Grey levels of the scene (mono8).
mod grey {
    pub const WATER: f32 = 28.0;
    pub const FOUNDATION: f32 = 112.0;
    pub const BLOCK_TOP: f32 = 165.0;
    pub const BLOCK_SIDE_X: f32 = 78.0;
    pub const BLOCK_SIDE_Y: f32 = 62.0;
    pub const TAG_BLACK: f32 = 22.0;
    pub const TAG_WHITE: f32 = 232.0;
    pub const OUTSIDE_LENS: f32 = 0.0;
}

/// Options of the renderer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderOptions {
    /// Sensor noise, one standard deviation, grey levels.
    pub noise_sigma_dn: f64,
    /// Seed of the noise (each frame mixes in its sequence number).
    pub seed: u64,
    /// Rays per pixel along each axis near markers (1: no anti-aliasing).
    pub supersample: u32,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            noise_sigma_dn: 2.0,
            seed: 0,
            supersample: 3,
        }
    }
}

/// Why a frame could not be rendered.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RenderError {
    /// The output buffer does not match the camera.
    #[error("output of {len} bytes with stride {stride}: the camera needs {width} x {height}")]
    BadBuffer {
        /// Buffer length.
        len: usize,
        /// Row stride.
        stride: usize,
        /// Camera width.
        width: u32,
        /// Camera height.
        height: u32,
    },
    /// A marker cannot be drawn.
    #[error(transparent)]
    Tag(#[from] TagError),
    /// The camera pose is not finite.
    #[error("the camera pose has a non-finite number")]
    BadPose,
    /// Blocks or markers spread over more grid cells than the renderer's dense grids hold.
    #[error(
        "the {what} span {cells} grid cells, more than the {MAX_GRID_CELLS} the renderer holds"
    )]
    WorldTooLarge {
        /// Blocks or markers.
        what: &'static str,
        /// Cells spanned.
        cells: i64,
    },
}

/// Most cells a dense grid of the scene may span (64 MiB of column heights).
pub const MAX_GRID_CELLS: i64 = 16 << 20;

/// Cells of the box `[lo, hi]` (inclusive), checked against [`MAX_GRID_CELLS`].
fn grid_cells(
    what: &'static str,
    lo: (i32, i32),
    hi: (i32, i32),
) -> Result<(i32, i32), RenderError> {
    let ni = i64::from(hi.0) - i64::from(lo.0) + 1;
    let nj = i64::from(hi.1) - i64::from(lo.1) + 1;
    if ni <= 0 || nj <= 0 {
        return Ok((0, 0));
    }
    let cells = ni.saturating_mul(nj);
    if cells > MAX_GRID_CELLS {
        return Err(RenderError::WorldTooLarge { what, cells });
    }
    Ok((ni as i32, nj as i32))
}

/// What a frame showed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RenderStats {
    /// Pixels rendered with supersampling.
    pub supersampled_px: usize,
}

/// The renderer of one camera.
#[derive(Debug)]
pub struct Renderer {
    camera: Camera,
    /// Unit ray (camera frame) per pixel centre, row-major; NaN where the lens model has none.
    rays: Vec<[f32; 3]>,
    tags: HashMap<u32, TagImage>,
    options: RenderOptions,
}

/// A marker as the renderer draws it.
struct DrawnMarker {
    centre: [f64; 3],
    cos: f64,
    sin: f64,
    half_m: f64,
    tag: usize,
}

/// One frame's scene, prepared for ray casting.
struct Scene<'a> {
    cell: f64,
    /// Dense column heights (blocks) over `[i0, i0 + ni) x [j0, j0 + nj)`.
    heights: Vec<i32>,
    i0: i32,
    j0: i32,
    ni: i32,
    nj: i32,
    max_height_m: f64,
    /// Markers by grid cell, dense over `[mi0, mi0 + mni) x [mj0, mj0 + mnj)`: the markers of
    /// cell `c` are `marker_list[marker_start[c]..marker_start[c + 1]]`.
    marker_start: Vec<u32>,
    marker_list: Vec<u16>,
    mi0: i32,
    mj0: i32,
    mni: i32,
    mnj: i32,
    markers: Vec<DrawnMarker>,
    tags: Vec<&'a TagImage>,
}

/// What a ray hits.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Surface {
    Water,
    /// A horizontal surface (the foundation or a block top) at this point.
    Flat([f64; 3], bool),
    /// A block's side, facing along x (true) or y.
    Side(bool),
}

impl Scene<'_> {
    fn height(&self, i: i32, j: i32) -> i32 {
        if i < self.i0 || j < self.j0 || i >= self.i0 + self.ni || j >= self.j0 + self.nj {
            return 0;
        }
        self.heights[((j - self.j0) * self.ni + (i - self.i0)) as usize]
    }

    /// Casts a ray from `o` along `d` (world frame).
    fn trace(&self, o: &[f64; 3], d: &[f64; 3]) -> Surface {
        if d[2] >= -1e-12 || o[2] <= 0.0 {
            return Surface::Water;
        }
        let t_ground = -o[2] / d[2];
        let ground = |t: f64| Surface::Flat([o[0] + d[0] * t, o[1] + d[1] * t, 0.0], false);
        if self.max_height_m <= 0.0 {
            return ground(t_ground);
        }
        // Only the part of the ray below the tallest column can meet a block.
        let t_start = ((o[2] - self.max_height_m) / -d[2]).max(0.0);
        let c = self.cell;
        let at = |t: f64| [o[0] + d[0] * t, o[1] + d[1] * t];
        let p = at(t_start);
        let (mut i, mut j) = ((p[0] / c).floor() as i32, (p[1] / c).floor() as i32);
        let step_i = if d[0] > 0.0 { 1 } else { -1 };
        let step_j = if d[1] > 0.0 { 1 } else { -1 };
        let next_boundary = |cell: i32, step: i32| f64::from(cell + i32::from(step > 0)) * c;
        let mut t_max_x = if d[0].abs() < 1e-15 {
            f64::INFINITY
        } else {
            (next_boundary(i, step_i) - o[0]) / d[0]
        };
        let mut t_max_y = if d[1].abs() < 1e-15 {
            f64::INFINITY
        } else {
            (next_boundary(j, step_j) - o[1]) / d[1]
        };
        let t_delta_x = if d[0].abs() < 1e-15 {
            f64::INFINITY
        } else {
            c / d[0].abs()
        };
        let t_delta_y = if d[1].abs() < 1e-15 {
            f64::INFINITY
        } else {
            c / d[1].abs()
        };
        let mut ta = t_start;
        // Which face the ray entered the current cell through (None: the first cell).
        let mut entered_x: Option<bool> = None;
        loop {
            let tb = t_max_x.min(t_max_y).min(t_ground);
            let h = self.height(i, j);
            if h > 0 {
                let top = f64::from(h) * c;
                let t_top = (o[2] - top) / -d[2];
                if t_top <= ta + 1e-12 {
                    match entered_x {
                        // Below the top on entering through a side: the side is hit.
                        Some(x) => return Surface::Side(x),
                        // The first cell: the ray starts at the tallest top.
                        None => return Surface::Flat([at(ta)[0], at(ta)[1], top], true),
                    }
                }
                if t_top <= tb {
                    let q = at(t_top);
                    return Surface::Flat([q[0], q[1], top], true);
                }
            }
            if tb >= t_ground {
                return ground(t_ground);
            }
            // Leaving the grid of columns: nothing more to hit but the foundation.
            let outside = |v: i32, lo: i32, n: i32, step: i32| {
                (step > 0 && v >= lo + n) || (step < 0 && v < lo)
            };
            if t_max_x < t_max_y {
                i += step_i;
                ta = t_max_x;
                t_max_x += t_delta_x;
                entered_x = Some(true);
            } else {
                j += step_j;
                ta = t_max_y;
                t_max_y += t_delta_y;
                entered_x = Some(false);
            }
            if outside(i, self.i0, self.ni, step_i) || outside(j, self.j0, self.nj, step_j) {
                return ground(t_ground);
            }
        }
    }

    /// Grey level of a surface.
    fn shade(&self, s: Surface) -> f32 {
        match s {
            Surface::Water => grey::WATER,
            Surface::Side(x) => {
                if x {
                    grey::BLOCK_SIDE_X
                } else {
                    grey::BLOCK_SIDE_Y
                }
            }
            Surface::Flat(p, on_block) => {
                let (ci, cj) = (
                    (p[0] / self.cell).floor() as i64 - i64::from(self.mi0),
                    (p[1] / self.cell).floor() as i64 - i64::from(self.mj0),
                );
                if ci >= 0 && cj >= 0 && ci < i64::from(self.mni) && cj < i64::from(self.mnj) {
                    let (ci, cj) = (ci as i32, cj as i32);
                    let c = (cj * self.mni + ci) as usize;
                    let (a, b) = (
                        self.marker_start[c] as usize,
                        self.marker_start[c + 1] as usize,
                    );
                    for &k in &self.marker_list[a..b] {
                        let m = &self.markers[usize::from(k)];
                        if (p[2] - m.centre[2]).abs() > 1e-3 {
                            continue;
                        }
                        let (dx, dy) = (p[0] - m.centre[0], p[1] - m.centre[1]);
                        let lx = m.cos * dx + m.sin * dy;
                        let ly = -m.sin * dx + m.cos * dy;
                        let u = (lx + m.half_m) / (2.0 * m.half_m);
                        let v = (m.half_m - ly) / (2.0 * m.half_m);
                        if let Some(value) = self.tags[m.tag].sample(u, v) {
                            return if value > 127 {
                                grey::TAG_WHITE
                            } else {
                                grey::TAG_BLACK
                            };
                        }
                    }
                }
                if on_block {
                    grey::BLOCK_TOP
                } else {
                    grey::FOUNDATION
                }
            }
        }
    }
}

impl Renderer {
    /// A renderer for `camera` (computes every pixel's ray once).
    #[must_use]
    pub fn new(camera: Camera, options: RenderOptions) -> Self {
        let (w, h) = (camera.width as usize, camera.height as usize);
        let mut rays = vec![[f32::NAN; 3]; w * h];
        rays.par_chunks_mut(w).enumerate().for_each(|(v, row)| {
            for (u, ray) in row.iter_mut().enumerate() {
                if let Some(r) = camera.unproject([u as f64, v as f64]) {
                    *ray = [r.x as f32, r.y as f32, r.z as f32];
                }
            }
        });
        Self {
            camera,
            rays,
            tags: HashMap::new(),
            options,
        }
    }

    /// The camera.
    #[must_use]
    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// The ray at a sub-pixel position, interpolated between the pixel centres around it.
    fn ray_at(&self, u: f64, v: f64) -> Option<Vector3<f64>> {
        let w = self.camera.width as usize;
        let h = self.camera.height as usize;
        let (u0, v0) = (u.floor(), v.floor());
        let (fu, fv) = (u - u0, v - v0);
        let (iu, iv) = (u0 as isize, v0 as isize);
        if iu < 0 || iv < 0 || iu as usize + 1 >= w || iv as usize + 1 >= h {
            return None;
        }
        let (iu, iv) = (iu as usize, iv as usize);
        let r = |x: usize, y: usize| self.rays[y * w + x];
        let mut acc = [0.0_f64; 3];
        for (x, y, wt) in [
            (iu, iv, (1.0 - fu) * (1.0 - fv)),
            (iu + 1, iv, fu * (1.0 - fv)),
            (iu, iv + 1, (1.0 - fu) * fv),
            (iu + 1, iv + 1, fu * fv),
        ] {
            let ray = r(x, y);
            if ray[0].is_nan() {
                return None;
            }
            for k in 0..3 {
                acc[k] += wt * f64::from(ray[k]);
            }
        }
        let v = Vector3::from(acc);
        let n = v.norm();
        (n > 0.0).then(|| v / n)
    }

    fn cache_tags(&mut self, world: &World) -> Result<(), RenderError> {
        for m in &world.markers {
            if !m.in_gripper && !self.tags.contains_key(&m.id) {
                self.tags.insert(m.id, tag36h11(m.id)?);
            }
        }
        Ok(())
    }

    fn scene(&self, world: &World) -> Result<Scene<'_>, RenderError> {
        let c = world.cell_size_m;
        let (mut i0, mut j0, mut i1, mut j1) = (i32::MAX, i32::MAX, i32::MIN, i32::MIN);
        let mut max_h = 0;
        for ((i, j), h) in world.columns() {
            i0 = i0.min(i);
            j0 = j0.min(j);
            i1 = i1.max(i);
            j1 = j1.max(j);
            max_h = max_h.max(h);
        }
        let (ni, nj) = if max_h > 0 {
            grid_cells("blocks", (i0, j0), (i1, j1))?
        } else {
            (0, 0)
        };
        let mut heights = vec![0; (ni.max(0) * nj.max(0)) as usize];
        for ((i, j), h) in world.columns() {
            heights[((j - j0) * ni + (i - i0)) as usize] = h;
        }
        let mut tag_index: HashMap<u32, usize> = HashMap::new();
        let mut tags: Vec<&TagImage> = Vec::new();
        let mut markers = Vec::new();
        let mut marker_cells: Vec<((i32, i32), u16)> = Vec::new();
        for m in world.markers.iter().filter(|m| !m.in_gripper) {
            let Some(tag) = self.tags.get(&m.id) else {
                continue;
            };
            let t = *tag_index.entry(m.id).or_insert_with(|| {
                tags.push(tag);
                tags.len() - 1
            });
            let half = 0.5 * tag.printed_side_m(world.marker_side_m);
            let (sin, cos) = m.pose.yaw_rad.sin_cos();
            let k = markers.len();
            markers.push(DrawnMarker {
                centre: m.pose.position_m(),
                cos,
                sin,
                half_m: half,
                tag: t,
            });
            let r = half * core::f64::consts::SQRT_2;
            let lo = ((m.pose.x_m - r) / c).floor() as i32;
            let hi = ((m.pose.x_m + r) / c).floor() as i32;
            let lo_j = ((m.pose.y_m - r) / c).floor() as i32;
            let hi_j = ((m.pose.y_m + r) / c).floor() as i32;
            for j in lo_j..=hi_j {
                for i in lo..=hi {
                    marker_cells.push(((i, j), k as u16));
                }
            }
        }
        let (mut mi0, mut mj0, mut mi1, mut mj1) = (0, 0, -1, -1);
        if let Some(((i, j), _)) = marker_cells.first() {
            (mi0, mj0, mi1, mj1) = (*i, *j, *i, *j);
        }
        for ((i, j), _) in &marker_cells {
            mi0 = mi0.min(*i);
            mj0 = mj0.min(*j);
            mi1 = mi1.max(*i);
            mj1 = mj1.max(*j);
        }
        let (mni, mnj) = grid_cells("markers", (mi0, mj0), (mi1, mj1))?;
        let cells = (mni * mnj) as usize;
        let index = |(i, j): (i32, i32)| ((j - mj0) * mni + (i - mi0)) as usize;
        let mut counts = vec![0u32; cells + 1];
        for (c, _) in &marker_cells {
            counts[index(*c) + 1] += 1;
        }
        for c in 0..cells {
            counts[c + 1] += counts[c];
        }
        let mut fill = counts.clone();
        let mut marker_list = vec![0u16; marker_cells.len()];
        for (c, k) in &marker_cells {
            let slot = &mut fill[index(*c)];
            marker_list[*slot as usize] = *k;
            *slot += 1;
        }
        Ok(Scene {
            cell: c,
            heights,
            i0,
            j0,
            ni,
            nj,
            max_height_m: f64::from(max_h) * c,
            marker_start: counts,
            marker_list,
            mi0,
            mj0,
            mni,
            mnj,
            markers,
            tags,
        })
    }

    /// Renders what the camera at `world_from_camera` (position, rotation; camera frame as
    /// OpenCV's: z along the optical axis) sees of `world` into `out` (mono8 rows of `stride`
    /// bytes), with frame `seq`'s noise.
    ///
    /// # Errors
    /// [`RenderError`] for a buffer of the wrong size, a non-finite pose or a marker id past the
    /// tag family.
    pub fn render(
        &mut self,
        world: &World,
        position: &Point3<f64>,
        world_from_camera: &Rotation3<f64>,
        seq: u64,
        out: &mut [u8],
        stride: usize,
    ) -> Result<RenderStats, RenderError> {
        let (w, h) = (self.camera.width as usize, self.camera.height as usize);
        if stride < w || out.len() < stride * (h - 1) + w {
            return Err(RenderError::BadBuffer {
                len: out.len(),
                stride,
                width: self.camera.width,
                height: self.camera.height,
            });
        }
        if !(position.coords.iter().all(|v| v.is_finite())
            && world_from_camera.matrix().iter().all(|v| v.is_finite()))
        {
            return Err(RenderError::BadPose);
        }
        let options = self.options;
        let supersample_boxes = self.marker_boxes(world, position, world_from_camera);
        self.cache_tags(world)?;
        let scene = self.scene(world)?;
        let rays = &self.rays;
        let r = world_from_camera.matrix();
        let rf: [[f32; 3]; 3] = [
            [r[(0, 0)] as f32, r[(0, 1)] as f32, r[(0, 2)] as f32],
            [r[(1, 0)] as f32, r[(1, 1)] as f32, r[(1, 2)] as f32],
            [r[(2, 0)] as f32, r[(2, 1)] as f32, r[(2, 2)] as f32],
        ];
        let o = [position.x, position.y, position.z];
        let sigma = options.noise_sigma_dn as f32;
        let seed = options.seed ^ seq.wrapping_mul(0x9E37_79B9_7F4A_7C15);
        let rotate = |ray: &[f32; 3]| -> [f64; 3] {
            let mut d = [0.0f64; 3];
            for (k, dk) in d.iter_mut().enumerate() {
                *dk = f64::from(rf[k][0] * ray[0] + rf[k][1] * ray[1] + rf[k][2] * ray[2]);
            }
            d
        };
        // The scene, noiseless.
        let rows: Vec<(usize, &mut [u8])> = out.chunks_mut(stride).take(h).enumerate().collect();
        rows.into_par_iter().for_each(|(v, row)| {
            for u in 0..w {
                let ray = &rays[v * w + u];
                let value = if ray[0].is_nan() {
                    grey::OUTSIDE_LENS
                } else {
                    scene.shade(scene.trace(&o, &rotate(ray)))
                };
                row[u] = quantize(value);
            }
        });
        // Anti-aliasing near markers: the pixels whose neighbourhood is not uniform (an edge
        // runs through them) average supersample² rays.
        let n = options.supersample.max(1);
        let mut stats = RenderStats::default();
        if n > 1 {
            let me = &*self;
            for (u0, v0, u1, v1) in supersample_boxes {
                let (bw, bh) = (u1 - u0, v1 - v0);
                if bw < 3 || bh < 3 {
                    continue;
                }
                let mut snapshot = vec![0u8; bw * bh];
                for (r, dst) in snapshot.chunks_mut(bw).enumerate() {
                    let start = (v0 + r) * stride + u0;
                    dst.copy_from_slice(&out[start..start + bw]);
                }
                let edge = |bu: usize, bv: usize| {
                    let c = snapshot[bv * bw + bu];
                    (bv.saturating_sub(1)..(bv + 2).min(bh)).any(|y| {
                        (bu.saturating_sub(1)..(bu + 2).min(bw)).any(|x| snapshot[y * bw + x] != c)
                    })
                };
                let rows: Vec<(usize, &mut [u8])> = out
                    .chunks_mut(stride)
                    .enumerate()
                    .skip(v0)
                    .take(bh)
                    .collect();
                let counts: Vec<usize> = rows
                    .into_par_iter()
                    .map(|(v, row)| {
                        let mut done = 0;
                        for u in u0..u1 {
                            if rays[v * w + u][0].is_nan() || !edge(u - u0, v - v0) {
                                continue;
                            }
                            let mut acc = 0.0f32;
                            let mut count = 0.0f32;
                            for sy in 0..n {
                                for sx in 0..n {
                                    let du = (f64::from(sx) + 0.5) / f64::from(n) - 0.5;
                                    let dv = (f64::from(sy) + 0.5) / f64::from(n) - 0.5;
                                    if let Some(ray) = me.ray_at(u as f64 + du, v as f64 + dv) {
                                        let d = world_from_camera * ray;
                                        acc += scene.shade(scene.trace(&o, &[d.x, d.y, d.z]));
                                        count += 1.0;
                                    }
                                }
                            }
                            if count > 0.0 {
                                row[u] = quantize(acc / count);
                                done += 1;
                            }
                        }
                        done
                    })
                    .collect();
                stats.supersampled_px += counts.iter().sum::<usize>();
            }
        }
        // Sensor noise.
        if sigma > 0.0 {
            let rows: Vec<(usize, &mut [u8])> =
                out.chunks_mut(stride).take(h).enumerate().collect();
            rows.into_par_iter().for_each(|(v, row)| {
                let mut rng = SplitMix::new(seed ^ (v as u64).wrapping_mul(0xD1B5_4A32_D192_ED03));
                for px in row.iter_mut().take(w) {
                    *px = quantize(f32::from(*px) + sigma * rng.gaussian());
                }
            });
        }
        Ok(stats)
    }

    /// Pixel boxes `(u0, v0, u1, v1)` (half-open) around each marker's projection.
    fn marker_boxes(
        &self,
        world: &World,
        position: &Point3<f64>,
        world_from_camera: &Rotation3<f64>,
    ) -> Vec<(usize, usize, usize, usize)> {
        let camera_from_world = world_from_camera.inverse();
        let (w, h) = (self.camera.width as f64, self.camera.height as f64);
        let mut boxes = Vec::new();
        for m in world.markers.iter().filter(|m| !m.in_gripper) {
            // The printed tag is at most 10/8 of the black square; take a margin.
            let half = 0.5 * world.marker_side_m * 10.0 / 8.0 * core::f64::consts::SQRT_2 * 1.1;
            let c = m.pose.position_m();
            let mut lo = [f64::INFINITY; 2];
            let mut hi = [f64::NEG_INFINITY; 2];
            let mut all = true;
            for (dx, dy) in [(-half, -half), (half, -half), (half, half), (-half, half)] {
                let p = Point3::new(c[0] + dx, c[1] + dy, c[2]);
                let pc = camera_from_world * (p - position);
                match self.camera.project(&pc) {
                    Some(px) => {
                        lo = [lo[0].min(px[0]), lo[1].min(px[1])];
                        hi = [hi[0].max(px[0]), hi[1].max(px[1])];
                    }
                    None => all = false,
                }
            }
            if !all || hi[0] < 0.0 || hi[1] < 0.0 || lo[0] >= w || lo[1] >= h {
                continue;
            }
            let clamp = |v: f64, max: f64| v.clamp(0.0, max) as usize;
            boxes.push((
                clamp(lo[0].floor() - 2.0, w),
                clamp(lo[1].floor() - 2.0, h),
                clamp(hi[0].ceil() + 3.0, w),
                clamp(hi[1].ceil() + 3.0, h),
            ));
        }
        boxes
    }
}

fn quantize(v: f32) -> u8 {
    v.round().clamp(0.0, 255.0) as u8
}

/// A small fast generator for sensor noise (SplitMix64), with an approximately Gaussian draw
/// (the sum of four uniforms, scaled to unit variance).
struct SplitMix(u64);

impl SplitMix {
    fn new(seed: u64) -> Self {
        Self(seed)
    }
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn gaussian(&mut self) -> f32 {
        let r = self.next();
        let s: u32 = (0..4).map(|k| ((r >> (16 * k)) & 0xFFFF) as u32).sum();
        // Four uniforms on [0, 1): mean 2, variance 1/3.
        (s as f32 / 65536.0 - 2.0) * 1.732_050_8
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::World;

    fn down() -> Rotation3<f64> {
        // Camera z along world -z, camera x along world x, camera y along world -y.
        Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(
            1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0,
        ))
    }

    #[test]
    fn a_marker_below_the_camera_appears_where_the_model_projects_it() {
        let camera = Camera::default_camera();
        let mut r = Renderer::new(
            camera.clone(),
            RenderOptions {
                noise_sigma_dn: 0.0,
                ..RenderOptions::default()
            },
        );
        let mut world = World::marker_field(1, 1, 1);
        world.markers[0].pose.yaw_rad = 0.0;
        let m = world.markers[0].pose;
        let eye = Point3::new(m.x_m, m.y_m, 1.0);
        let (w, h) = (camera.width as usize, camera.height as usize);
        let mut img = vec![0u8; w * h];
        let stats = r
            .render(&world, &eye, &down(), 0, &mut img, w)
            .expect("renders");
        assert!(stats.supersampled_px > 1000);
        // The marker's centre projects to the principal point: a black tag border around it,
        // white quiet zone beyond, foundation further out.
        let centre = camera
            .project(&Vector3::new(0.0, 0.0, 1.0))
            .expect("on axis");
        let at = |dx_m: f64| {
            let px = camera
                .project(&Vector3::new(dx_m, 0.0, 1.0))
                .expect("in view");
            img[px[1].round() as usize * w + px[0].round() as usize]
        };
        let half_black = world.marker_side_m / 2.0;
        let cell = world.marker_side_m / 8.0;
        assert_eq!(
            at(half_black - cell / 2.0),
            grey::TAG_BLACK as u8,
            "black border"
        );
        assert_eq!(
            at(half_black + cell / 2.0),
            grey::TAG_WHITE as u8,
            "white quiet zone"
        );
        assert_eq!(at(0.3), grey::FOUNDATION as u8, "foundation");
        assert!(centre[0] > 0.0);
    }

    #[test]
    fn blocks_occlude_and_show_their_tops() {
        let camera = Camera::default_camera();
        let mut r = Renderer::new(
            camera.clone(),
            RenderOptions {
                noise_sigma_dn: 0.0,
                supersample: 1,
                ..RenderOptions::default()
            },
        );
        let mut world = World::new(0.4, 0.1143);
        world.place_block([0, 0, 0]).expect("placed");
        world.place_block([0, 0, 1]).expect("placed");
        let eye = Point3::new(0.2, 0.2, 2.0);
        let (w, h) = (camera.width as usize, camera.height as usize);
        let mut img = vec![0u8; w * h];
        r.render(&world, &eye, &down(), 0, &mut img, w)
            .expect("renders");
        let px = camera.project(&Vector3::new(0.0, 0.0, 1.0)).expect("axis");
        assert_eq!(
            img[px[1].round() as usize * w + px[0].round() as usize],
            grey::BLOCK_TOP as u8
        );
        // Looking at the column from the side: the side face, darker than the foundation.
        let side = Point3::new(1.2, 0.2, 0.5);
        r.render(&world, &side, &down(), 0, &mut img, w)
            .expect("renders");
        // Ray towards the column's +x face at 0.4 m, height 0.3 m: direction (-0.8, 0, -0.2).
        let dir = Vector3::new(-0.8, 0.0, -0.2);
        let pc = down().inverse() * dir;
        let px = camera.project(&pc).expect("in view");
        assert_eq!(
            img[px[1].round() as usize * w + px[0].round() as usize],
            grey::BLOCK_SIDE_X as u8
        );
        let mut short = vec![0u8; 10];
        assert!(matches!(
            r.render(&world, &eye, &down(), 0, &mut short, w),
            Err(RenderError::BadBuffer { .. })
        ));
    }
}
