//! Detection in windows around the tags of the last frame, with a full-frame pass now and then.
//!
//! At 15 Hz a tag moves a fraction of its own size between frames, so looking again only where
//! the tags will be (each window the tag's bounding box moved by its motion over the last frame
//! and grown by a margin, overlapping windows merged) finds them in a few percent of the
//! frame's pixels. A full-frame pass runs
//! * every [`TrackingConfig::full_frame_every`] frames, to find tags that came into view;
//! * on the same frame, whenever a window loses its tag (it left the window, was occluded or
//!   was moved), so a lost tag costs one frame's full pass and never a frame's observation;
//!   unless the caller's hints still expect the tag there (then it is at the limit of
//!   detection or hidden, and a full pass would not find it either);
//! * whenever nothing is tracked.
//!
//! Each window is searched by a single-threaded detector: a window is a few tens of thousands
//! of pixels, and handing it to the library's worker pool costs more in wake-ups than it saves
//! (170 µs a tag on one thread, 480 µs on two). With `threads` > 1 the windows are shared out
//! among that many single-threaded detectors running side by side: the calling thread searches
//! one group and a small pool the others, each pool thread first moving to another CPU. The
//! full pass uses the library's own pool of `threads`.
//!
//! A caller that knows where tags will be (the detector service projects the marker map from
//! the camera pose one tag gives, [`predict_hints`]) passes them in with
//! [`TrackingDetector::expect`]: a tag coming into view is then searched for as soon as it is
//! predicted whole in the frame, not at the next full pass. A hinted tag that is not found costs
//! its window and nothing more, and after one miss only every [`MISSED_HINT_RETRY`] frames.
//!
//! Window origins snap to the detector's thresholding tiles
//! ([`MarkerDetector::window_alignment`]), so a window finds a tag's corners where the full
//! frame does (the tests check they agree to a thousandth of a pixel).

use breadcrumb_camera_model::Camera;
use breadcrumb_interfaces::{MarkerMap, MarkerObservation, MarkerPose};
use breadcrumb_node::cpu::{allowed_cpus, current_cpu, pin_current_thread};
use iceoryx2_bb_container::vector::Vector;
use nalgebra::{Quaternion, Rotation3, UnitQuaternion, Vector3};

use crate::{DetectError, DetectorConfig, MarkerDetector, TagDetection, Window, check_frame};

/// Where a tag is expected in the next frame: its corners, pixels (any order).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hint {
    /// Tag id.
    pub id: u32,
    /// Expected corners, distorted pixels.
    pub corners_px: [[f64; 2]; 4],
}

/// Where the landmarks of `map` will be in the next frame, seen from the camera pose that the
/// largest of `seen` (this frame's observations) that is a landmark gives; none without one.
#[must_use]
pub fn hints_from_map(
    camera: &Camera,
    side_m: f64,
    map: &MarkerMap,
    seen: &[MarkerObservation],
) -> Vec<Hint> {
    let size = |o: &MarkerObservation| bbox_side(&o.corners_px);
    let anchor = seen
        .iter()
        .filter_map(|o| map.landmark(o.id).map(|m| (o, m.pose)))
        .max_by(|a, b| size(a.0).total_cmp(&size(b.0)));
    let Some((anchor, anchor_world)) = anchor else {
        return Vec::new();
    };
    let landmarks = map
        .markers
        .as_slice()
        .iter()
        .filter(|m| m.in_gripper == false)
        .map(|m| (m.id, m.pose));
    // Under 12 px the library does not find a 36h11 tag (10 cells with its border).
    predict_hints(camera, side_m, 12.0, anchor, &anchor_world, landmarks)
}

/// Where the `markers` (id, world pose) will be seen by `camera`, given one observed marker
/// `anchor` whose world pose is `anchor_world`: the camera pose follows from the anchor's PnP
/// pose, and each marker whose face is towards the camera and whose four corners (side
/// `side_m`) project inside the frame, `min_side_px` or more apart, is a hint.
#[must_use]
pub fn predict_hints(
    camera: &Camera,
    side_m: f64,
    min_side_px: f64,
    anchor: &MarkerObservation,
    anchor_world: &MarkerPose,
    markers: impl IntoIterator<Item = (u32, MarkerPose)>,
) -> Vec<Hint> {
    let [w, x, y, z] = anchor.orientation_camera;
    let camera_from_marker = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
    let world_from_anchor = Rotation3::from_axis_angle(&Vector3::z_axis(), anchor_world.yaw_rad);
    let camera_from_world = camera_from_marker.to_rotation_matrix() * world_from_anchor.inverse();
    let anchor_in_world = Vector3::from(anchor_world.position_m());
    let anchor_in_camera = Vector3::from(anchor.position_camera_m);
    // p_camera = camera_from_world * (p_world - anchor_world) + anchor_camera
    let to_camera = |p: Vector3<f64>| camera_from_world * (p - anchor_in_world) + anchor_in_camera;
    let eye_world = anchor_in_world - camera_from_world.inverse() * anchor_in_camera;
    let (fw, fh) = (f64::from(camera.width), f64::from(camera.height));
    let half = side_m / 2.0;
    markers
        .into_iter()
        .filter_map(|(id, pose)| {
            let centre = Vector3::from(pose.position_m());
            // Markers lie face up: the camera must be above the face's plane.
            if eye_world.z <= centre.z {
                return None;
            }
            let (s, c) = pose.yaw_rad.sin_cos();
            let mut corners = [[0.0; 2]; 4];
            for (k, (cx, cy)) in [(-1.0, 1.0), (1.0, 1.0), (1.0, -1.0), (-1.0, -1.0)]
                .into_iter()
                .enumerate()
            {
                let p =
                    centre + Vector3::new(half * (c * cx - s * cy), half * (s * cx + c * cy), 0.0);
                let [u, v] = camera.project(&to_camera(p))?;
                if !(0.0..fw).contains(&u) || !(0.0..fh).contains(&v) {
                    return None;
                }
                corners[k] = [u, v];
            }
            let hint = Hint {
                id,
                corners_px: corners,
            };
            (bbox_side(&hint.corners_px) >= min_side_px).then_some(hint)
        })
        .collect()
}

/// Settings of [`TrackingDetector`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackingConfig {
    /// A full-frame pass every this many frames (1: every frame, tracking off).
    pub full_frame_every: u32,
    /// A window's margin around its tag's bounding box, as a fraction of the box's longer side.
    pub margin_fraction: f64,
    /// The margin's least size, pixels.
    pub margin_px: f64,
}

impl Default for TrackingConfig {
    /// A full pass once a second at 15 Hz. The margin (on top of the tag's own motion, which
    /// the window follows) holds the tag's white border, the thresholding's neighbourhood
    /// (three 4-pixel tiles) and a change of speed.
    fn default() -> Self {
        Self {
            full_frame_every: 15,
            margin_fraction: 0.5,
            margin_px: 24.0,
        }
    }
}

impl TrackingConfig {
    /// Checks the settings.
    ///
    /// # Errors
    /// [`DetectError::Setting`] for a setting out of range.
    pub fn validate(&self) -> Result<(), DetectError> {
        if self.full_frame_every == 0 {
            return Err(DetectError::Setting {
                what: "full_frame_every",
                value: "0".to_owned(),
                why: "at least 1 (1: a full-frame pass on every frame)",
            });
        }
        for (what, v) in [
            ("margin_fraction", self.margin_fraction),
            ("margin_px", self.margin_px),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(DetectError::Setting {
                    what,
                    value: v.to_string(),
                    why: "a finite value, 0 or more",
                });
            }
        }
        Ok(())
    }
}

/// How a frame's tags were found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pass {
    /// The whole frame was searched (periodic, or nothing was tracked).
    Full,
    /// Only the windows around the last frame's tags were searched, and every tag was found.
    Windows,
    /// The windows lost a tag, so the whole frame was searched as well.
    Recovered,
}

/// The tags found in one frame, and how.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameDetections {
    /// The tags.
    pub tags: Vec<TagDetection>,
    /// How they were found.
    pub pass: Pass,
    /// Pixels searched, the windows' sum (or the frame's, for a full pass).
    pub pixels_searched: usize,
    /// The tracked tags the windows lost ([`Pass::Recovered`]; empty otherwise).
    pub lost: Vec<u32>,
}

/// A [`MarkerDetector`] that searches windows around the tags it last saw.
#[derive(Debug)]
pub struct TrackingDetector {
    /// The full-frame pass, on the configured threads.
    full: MarkerDetector,
    /// The windows' detectors, one thread each, one per configured thread.
    windows: Vec<MarkerDetector>,
    /// The threads the windows' other detectors run on, when there is more than one.
    pool: Option<rayon::ThreadPool>,
    /// The CPUs this process may run on.
    cpus: Vec<usize>,
    config: TrackingConfig,
    tracks: Vec<Track>,
    /// Tags expected in the next frame besides the tracked ones.
    hints: Vec<Hint>,
    /// Hinted tags searched for and not found since the last full pass: searched again only
    /// every [`MISSED_HINT_RETRY`] frames (a marker the map puts in view that the library cannot
    /// find there, far or seen edge-on, would cost its window on every frame).
    missed: Vec<u32>,
    /// The frame number of the last full pass.
    last_full: Option<u64>,
    /// Frames taken by [`TrackingDetector::detect`] (numbered by the call).
    calls: u64,
}

/// How often, in frames, a hint that was searched for and not found is searched for again.
pub const MISSED_HINT_RETRY: u32 = 4;

/// A tag of the last frame and how far its centre moved since the frame before, pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Track {
    tag: TagDetection,
    velocity_px: [f64; 2],
}

/// Whether `hints` expect tag `id`: a tracked tag the caller still expects where it was, but
/// not found there this frame (at the limit of detection, or occluded), would not be found by
/// a full pass either.
fn hinted(hints: &[Hint], id: u32) -> bool {
    hints.iter().any(|h| h.id == id)
}

/// The longer side of the bounding box of `corners`, pixels.
fn bbox_side(corners: &[[f64; 2]; 4]) -> f64 {
    let (mut u0, mut v0, mut u1, mut v1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for [u, v] in corners {
        (u0, v0, u1, v1) = (u0.min(*u), v0.min(*v), u1.max(*u), v1.max(*v));
    }
    (u1 - u0).max(v1 - v0)
}

fn centre(t: &TagDetection) -> [f64; 2] {
    let c = t.corners_px;
    [
        (c[0][0] + c[1][0] + c[2][0] + c[3][0]) / 4.0,
        (c[0][1] + c[1][1] + c[2][1] + c[3][1]) / 4.0,
    ]
}

impl TrackingDetector {
    /// Detects with `detector` and tracks with `config`.
    ///
    /// # Errors
    /// [`DetectError`] for an unknown family or a setting out of range.
    pub fn new(detector: &DetectorConfig, config: TrackingConfig) -> Result<Self, DetectError> {
        config.validate()?;
        let full = MarkerDetector::new(detector)?;
        let single = DetectorConfig {
            threads: 1,
            ..detector.clone()
        };
        let windows = (0..detector.threads.max(1))
            .map(|_| MarkerDetector::new(&single))
            .collect::<Result<Vec<_>, _>>()?;
        let pool = if windows.len() > 1 {
            // The calling thread searches one group and the pool's threads the others, each first
            // moving to a CPU other than the caller's. Left to the scheduler, a woken thread is
            // often put on its waker's CPU and the groups run one after the other. Measured on
            // a recorded flight, 6 tags a frame: 1.1 ms in most frames unpinned; 0.54 ms with a
            // pool of pinned threads the caller waits on; 0.49 ms like this. Scoped threads
            // spawned per frame lost 0.2 ms of loop latency to the spawning.
            Some(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(windows.len() - 1)
                    .thread_name(|i| format!("tag-windows-{i}"))
                    .build()
                    .map_err(|e| DetectError::Library(format!("the window threads: {e}")))?,
            )
        } else {
            None
        };
        Ok(Self {
            full,
            windows,
            pool,
            cpus: allowed_cpus().unwrap_or_default(),
            config,
            tracks: Vec::new(),
            hints: Vec::new(),
            missed: Vec::new(),
            last_full: None,
            calls: 0,
        })
    }

    /// Forgets the tracked tags: the next frame gets a full pass.
    pub fn reset(&mut self) {
        self.tracks.clear();
        self.hints.clear();
        self.missed.clear();
    }

    /// Tags expected in the next frame (for the next call of [`Self::detect`] only): those not
    /// tracked get windows of their own; one not found there is not a lost tag.
    pub fn expect(&mut self, hints: Vec<Hint>) {
        self.hints = hints;
    }

    /// The tags in a mono8 frame borrowed as is (see [`MarkerDetector::detect`]), the frames
    /// numbered by the call: [`Self::detect_frame`] for frames that carry their own number.
    ///
    /// # Errors
    /// [`DetectError::Frame`] if `pixels` is too short for the declared size; the tracked tags
    /// are kept.
    pub fn detect(
        &mut self,
        pixels: &[u8],
        width: usize,
        height: usize,
        stride: usize,
    ) -> Result<FrameDetections, DetectError> {
        let frame = self.calls;
        self.detect_frame(frame, pixels, width, height, stride)
    }

    /// The tags of frame number `frame` (the camera's `seq`, one more for each frame it sends):
    /// the periodic full pass falls on the first frame taken in each run of
    /// [`TrackingConfig::full_frame_every`] numbers, and a missed hint is searched for again
    /// every [`MISSED_HINT_RETRY`] numbers from the first after the last full pass.
    ///
    /// # Errors
    /// As [`Self::detect`].
    pub fn detect_frame(
        &mut self,
        frame: u64,
        pixels: &[u8],
        width: usize,
        height: usize,
        stride: usize,
    ) -> Result<FrameDetections, DetectError> {
        check_frame(pixels, width, height, stride)?;
        self.calls = self.calls.wrapping_add(1);
        let every = u64::from(self.config.full_frame_every);
        // A frame number from another run of numbers (a restarted camera, a replay) is a new
        // run too.
        let periodic = self.last_full.is_none_or(|l| frame / every != l / every);
        // Numbers between the last full pass and this frame: the first frame after a full pass
        // searches every hint.
        let since_full = self
            .last_full
            .map_or(0, |l| frame.wrapping_sub(l).wrapping_sub(1));
        let mut hints = std::mem::take(&mut self.hints);
        if !since_full.is_multiple_of(u64::from(MISSED_HINT_RETRY)) {
            hints.retain(|h| !self.missed.contains(&h.id));
        }
        let mut pass = Pass::Full;
        let mut searched = 0;
        let mut lost = Vec::new();
        if !periodic && !self.tracks.is_empty() {
            let windows = self.windows(width, height, &hints);
            searched = windows.iter().map(Window::area).sum();
            let groups = share_out(&windows, self.windows.len());
            let detect_group = |d: &mut MarkerDetector, g: &Vec<Window>| {
                let mut tags = Vec::new();
                for w in g {
                    tags.extend(d.detect_window(pixels, stride, *w)?);
                }
                Ok::<_, DetectError>(tags)
            };
            let results: Vec<Result<Vec<TagDetection>, DetectError>> = match &self.pool {
                Some(pool) if groups.len() > 1 => {
                    // This thread searches the first group; each other group goes to a pool
                    // thread that first moves to a CPU other than this one. Nobody waits to be
                    // woken unless the other group takes longer.
                    let here = current_cpu();
                    let elsewhere: Vec<usize> =
                        self.cpus.iter().copied().filter(|&c| c != here).collect();
                    let (first, others) = self
                        .windows
                        .split_first_mut()
                        .ok_or_else(|| DetectError::Library("no window detector".to_owned()))?;
                    let mut slots: Vec<Option<Result<Vec<TagDetection>, DetectError>>> =
                        others.iter().map(|_| None).collect();
                    let mut mine = None;
                    pool.in_place_scope(|scope| {
                        for (k, ((d, g), slot)) in others
                            .iter_mut()
                            .zip(groups.iter().skip(1))
                            .zip(slots.iter_mut())
                            .enumerate()
                        {
                            let cpu = elsewhere.get(k % elsewhere.len().max(1)).copied();
                            let detect_group = &detect_group;
                            scope.spawn(move |_| {
                                // Best effort: left where it is if the kernel refuses.
                                if let Some(cpu) = cpu {
                                    let _ = pin_current_thread(cpu);
                                }
                                *slot = Some(detect_group(d, g));
                            });
                        }
                        mine = Some(detect_group(first, &groups[0]));
                    });
                    std::iter::once(mine)
                        .chain(slots)
                        .map(|r| {
                            r.unwrap_or_else(|| {
                                Err(DetectError::Library("a window group was lost".to_owned()))
                            })
                        })
                        .collect()
                }
                _ => self
                    .windows
                    .iter_mut()
                    .zip(&groups)
                    .map(|(d, g)| detect_group(d, g))
                    .collect(),
            };
            let mut found: Vec<TagDetection> = Vec::with_capacity(self.tracks.len());
            for tag in results
                .into_iter()
                .collect::<Result<Vec<_>, _>>()?
                .into_iter()
                .flatten()
            {
                match found.iter_mut().find(|t| t.id == tag.id) {
                    Some(t) if t.decision_margin < tag.decision_margin => *t = tag,
                    Some(_) => {}
                    None => found.push(tag),
                }
            }
            if self
                .tracks
                .iter()
                .all(|t| found.iter().any(|f| f.id == t.tag.id) || hinted(&hints, t.tag.id))
            {
                for h in &hints {
                    let seen = found.iter().any(|f| f.id == h.id);
                    let known = self.missed.contains(&h.id);
                    if seen && known {
                        self.missed.retain(|&m| m != h.id);
                    } else if !seen && !known {
                        self.missed.push(h.id);
                    }
                }
                self.track(&found);
                return Ok(FrameDetections {
                    tags: found,
                    pass: Pass::Windows,
                    pixels_searched: searched,
                    lost: Vec::new(),
                });
            }
            pass = Pass::Recovered;
            lost = self
                .tracks
                .iter()
                .map(|t| t.tag.id)
                .filter(|&id| found.iter().all(|f| f.id != id) && !hinted(&hints, id))
                .collect();
        }
        let tags = self.full.detect(pixels, width, height, stride)?;
        self.last_full = Some(frame);
        self.missed.clear();
        self.track(&tags);
        Ok(FrameDetections {
            tags,
            pass,
            pixels_searched: searched + width * height,
            lost,
        })
    }

    /// A window's margin around a tag of `side` pixels moving `speed` pixels a frame: half the
    /// motion again for a change of speed.
    fn margin(&self, side: f64, speed: f64) -> f64 {
        (self.config.margin_fraction * side).max(self.config.margin_px) + 0.5 * speed
    }

    /// Tracks `tags`, each with its motion since the last frame if it was tracked there and
    /// turned up inside the margin of where it was expected (a tag that jumped, say moved by
    /// the manipulator, starts again from rest).
    fn track(&mut self, tags: &[TagDetection]) {
        self.tracks = tags
            .iter()
            .map(|tag| {
                let velocity_px = self
                    .tracks
                    .iter()
                    .find(|t| t.tag.id == tag.id)
                    .and_then(|t| {
                        let (a, b) = (centre(&t.tag), centre(tag));
                        let [du, dv] = t.velocity_px;
                        let miss = (b[0] - a[0] - du).hypot(b[1] - a[1] - dv);
                        (miss <= self.margin(bbox_side(&t.tag.corners_px), du.hypot(dv)))
                            .then_some([b[0] - a[0], b[1] - a[1]])
                    })
                    .unwrap_or([0.0, 0.0]);
                Track {
                    tag: *tag,
                    velocity_px,
                }
            })
            .collect();
    }

    /// The windows around the tracked tags in a `width` x `height` frame, each where its tag
    /// will be if it keeps its motion, overlapping ones merged.
    fn windows(&self, width: usize, height: usize, hints: &[Hint]) -> Vec<Window> {
        let align = self.full.window_alignment().max(1);
        // A hinted tag moves as the tracked ones do, on average.
        let n = self.tracks.len().max(1) as f64;
        let mean = self.tracks.iter().fold([0.0, 0.0], |a, t| {
            [a[0] + t.velocity_px[0] / n, a[1] + t.velocity_px[1] / n]
        });
        let untracked = hints
            .iter()
            .filter(|h| self.tracks.iter().all(|t| t.tag.id != h.id))
            .map(|h| (h.corners_px, mean));
        let mut windows: Vec<Window> = self
            .tracks
            .iter()
            .map(|t| (t.tag.corners_px, t.velocity_px))
            .chain(untracked)
            .map(|(corners, [du, dv])| {
                let (mut u0, mut v0, mut u1, mut v1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
                for [u, v] in corners {
                    let (u, v) = (u + du, v + dv);
                    (u0, v0, u1, v1) = (u0.min(u), v0.min(v), u1.max(u), v1.max(v));
                }
                let m = self.margin((u1 - u0).max(v1 - v0), du.hypot(dv));
                let clamp = |x: f64, hi: usize| x.clamp(0.0, hi as f64) as usize;
                let x0 = clamp((u0 - m).floor(), width) / align * align;
                let y0 = clamp((v0 - m).floor(), height) / align * align;
                Window {
                    x0,
                    y0,
                    x1: clamp((u1 + m).ceil() + 1.0, width).max(x0),
                    y1: clamp((v1 + m).ceil() + 1.0, height).max(y0),
                }
            })
            .filter(|w| w.x1 > w.x0 && w.y1 > w.y0)
            .collect();
        // Merge until no two overlap: a tag between two windows is then wholly in one.
        let mut merged = true;
        while merged {
            merged = false;
            'outer: for i in 0..windows.len() {
                for j in i + 1..windows.len() {
                    let (a, b) = (windows[i], windows[j]);
                    if a.x0 < b.x1 && b.x0 < a.x1 && a.y0 < b.y1 && b.y0 < a.y1 {
                        windows[i] = Window {
                            x0: a.x0.min(b.x0),
                            y0: a.y0.min(b.y0),
                            x1: a.x1.max(b.x1),
                            y1: a.y1.max(b.y1),
                        };
                        windows.swap_remove(j);
                        merged = true;
                        break 'outer;
                    }
                }
            }
        }
        windows
    }
}

/// `windows` shared out among at most `n` groups of about equal area (largest first, each to
/// the group with the least so far); no empty groups.
fn share_out(windows: &[Window], n: usize) -> Vec<Vec<Window>> {
    let mut sorted = windows.to_vec();
    sorted.sort_by_key(|w| std::cmp::Reverse(w.area()));
    let n = n.clamp(1, sorted.len().max(1));
    let mut groups: Vec<(usize, Vec<Window>)> = vec![(0, Vec::new()); n];
    for w in sorted {
        if let Some(g) = groups.iter_mut().min_by_key(|g| g.0) {
            g.0 += w.area();
            g.1.push(w);
        }
    }
    groups
        .into_iter()
        .map(|g| g.1)
        .filter(|g| !g.is_empty())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::DetectorConfig;

    fn tag(id: u32, u: f64, v: f64, side: f64) -> TagDetection {
        TagDetection {
            id,
            hamming: 0,
            decision_margin: 50.0,
            corners_px: [[u, v], [u + side, v], [u + side, v + side], [u, v + side]],
        }
    }

    fn tracker(tags: &[TagDetection]) -> TrackingDetector {
        let config = TrackingConfig {
            margin_fraction: 0.75,
            margin_px: 32.0,
            ..TrackingConfig::default()
        };
        let mut t = TrackingDetector::new(&DetectorConfig::default(), config).expect("tracker");
        t.track(tags);
        t
    }

    #[test]
    fn windows_grow_by_the_margin_snap_to_tiles_and_clip() {
        let t = tracker(&[tag(1, 101.0, 203.0, 40.0), tag(2, 1420.0, 1060.0, 10.0)]);
        let w = t.windows(1440, 1080, &[]);
        assert_eq!(w.len(), 2);
        // 40 px side: margin max(30, 32) = 32; origin snapped down to a multiple of 4.
        assert_eq!((w[0].x0, w[0].y0), (68, 168));
        assert!(w[0].x1 >= 101 + 40 + 32 && w[0].y1 >= 203 + 40 + 32);
        // Clipped at the frame's edge.
        assert_eq!((w[1].x1, w[1].y1), (1440, 1080));
    }

    #[test]
    fn a_moving_tag_gets_its_window_where_it_is_going() {
        let mut t = tracker(&[tag(1, 400.0, 400.0, 40.0)]);
        t.track(&[tag(1, 430.0, 390.0, 40.0)]);
        let w = t.windows(1440, 1080, &[]);
        // Predicted at (460, 380); margin 32 + 0.5 * |(30, -10)| = 47.8.
        assert_eq!(w.len(), 1);
        assert_eq!((w[0].x0, w[0].y0), (412, 332));
        assert!(w[0].x1 >= 500 + 47 && w[0].y1 >= 420 + 47, "{w:?}");
    }

    #[test]
    fn overlapping_windows_merge_into_one() {
        let t = tracker(&[
            tag(1, 100.0, 100.0, 40.0),
            tag(2, 160.0, 100.0, 40.0),
            tag(3, 900.0, 700.0, 40.0),
        ]);
        let w = t.windows(1440, 1080, &[]);
        assert_eq!(w.len(), 2, "{w:?}");
        assert!(w.iter().any(|w| w.x0 <= 100 && w.x1 >= 200));
    }

    #[test]
    fn windows_are_shared_out_by_area() {
        let w = |side: usize| Window {
            x0: 0,
            y0: 0,
            x1: side,
            y1: side,
        };
        let groups = share_out(&[w(10), w(30), w(20), w(20)], 2);
        let areas: Vec<usize> = groups
            .iter()
            .map(|g| g.iter().map(Window::area).sum())
            .collect();
        assert_eq!(areas, vec![900, 900]);
        assert_eq!(share_out(&[w(10)], 4).len(), 1);
        assert!(share_out(&[], 2).is_empty());
    }

    #[test]
    fn settings_out_of_range_are_named() {
        let bad = TrackingConfig {
            margin_px: f64::NAN,
            ..TrackingConfig::default()
        };
        let e = TrackingDetector::new(&DetectorConfig::default(), bad).expect_err("NaN margin");
        assert!(e.to_string().contains("margin_px"), "{e}");
        let zero = TrackingConfig {
            full_frame_every: 0,
            ..TrackingConfig::default()
        };
        assert!(zero.validate().is_err());
    }
}
