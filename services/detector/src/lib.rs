//! Fiducial detection: AprilTag run directly on a borrowed frame (the shared-memory sample the
//! camera wrote, never copied), then each tag's corners undistorted through the fisheye model
//! and its pose solved by OpenCV's `SOLVEPNP_IPPE_SQUARE` ([`pose`]). Between full-frame passes
//! [`TrackingDetector`] looks only in windows around the tags it last saw ([`tracking`]).

pub mod pose;
pub mod service;
pub mod tracking;

use core::ptr::NonNull;

use apriltag::{DetectorBuilder, Family};
use apriltag_sys as sys;
use breadcrumb_camera_model::Camera;
use breadcrumb_interfaces::MarkerObservation;

pub use pose::{CvCamera, CvError, SquareSolver};
pub use tracking::{
    FrameDetections, Hint, Pass, TrackingConfig, TrackingDetector, hints_from_map, predict_hints,
};

/// Detector settings.
#[derive(Debug, Clone, PartialEq)]
pub struct DetectorConfig {
    /// Tag family name as the AprilTag library spells it (`tag36h11`, `tag25h9`, `tag16h5`,
    /// `tagStandard41h12`, ...).
    pub family: String,
    /// Bits the decoder may correct (more finds more tags and more false ones; 36h11 has
    /// minimum Hamming distance 11).
    pub max_bits_corrected: usize,
    /// Quad detection on an image decimated by this factor (1: full resolution). The corners are
    /// refined on the full image either way.
    pub decimate: f32,
    /// Worker threads of the AprilTag library.
    pub threads: u8,
    /// Gaussian blur before quad detection, pixels (0: none).
    pub sigma_px: f32,
    /// Detections below this decision margin are dropped.
    pub min_decision_margin: f32,
    /// Smallest grey-level difference between a region's white and black for it to be
    /// segmented (the library's default is 5; sensor noise then makes every flat patch a
    /// candidate and detection several times slower).
    pub min_white_black_diff: u8,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        Self {
            family: "tag36h11".to_owned(),
            max_bits_corrected: 1,
            decimate: 1.0,
            threads: 2,
            sigma_px: 0.0,
            min_decision_margin: 20.0,
            min_white_black_diff: 15,
        }
    }
}

/// Why detection failed.
#[derive(Debug, thiserror::Error)]
pub enum DetectError {
    /// Unknown tag family.
    #[error("unknown tag family {0:?} (try tag36h11)")]
    Family(String),
    /// A setting out of range.
    #[error("{what} = {value} is out of range: {why}")]
    Setting {
        /// The setting.
        what: &'static str,
        /// Its value.
        value: String,
        /// The range.
        why: &'static str,
    },
    /// The AprilTag library failed.
    #[error("the AprilTag library: {0}")]
    Library(String),
    /// The frame and its declared size disagree.
    #[error("frame of {len} bytes cannot hold {width} x {height} with stride {stride}")]
    Frame {
        /// Bytes.
        len: usize,
        /// Width.
        width: usize,
        /// Height.
        height: usize,
        /// Stride.
        stride: usize,
    },
    /// OpenCV failed.
    #[error(transparent)]
    Cv(#[from] CvError),
}

/// One tag found in a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TagDetection {
    /// Tag id.
    pub id: u32,
    /// Bits corrected.
    pub hamming: u32,
    /// Decision margin.
    pub decision_margin: f32,
    /// Corners in distorted pixels, in `SOLVEPNP_IPPE_SQUARE`'s order: the tag's top-left,
    /// top-right, bottom-right, bottom-left (its x right, y up, seen from its front).
    pub corners_px: [[f64; 2]; 4],
}

/// An AprilTag detector.
pub struct MarkerDetector {
    /// The detector, owned for its `Drop`; `raw` points into it.
    _owner: apriltag::Detector,
    raw: NonNull<sys::apriltag_detector_t>,
    min_decision_margin: f32,
    decimate: f32,
}

// SAFETY: the detector is only used through `&mut self`; the AprilTag library keeps no
// thread-local state, and its worker pool is its own.
unsafe impl Send for MarkerDetector {}

impl core::fmt::Debug for MarkerDetector {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("MarkerDetector").finish_non_exhaustive()
    }
}

impl MarkerDetector {
    /// A detector with `config`.
    ///
    /// # Errors
    /// [`DetectError`] for an unknown family or a setting out of range.
    pub fn new(config: &DetectorConfig) -> Result<Self, DetectError> {
        let family: Family = config
            .family
            .parse()
            .map_err(|_| DetectError::Family(config.family.clone()))?;
        if !(config.decimate.is_finite() && config.decimate >= 1.0) {
            return Err(DetectError::Setting {
                what: "decimate",
                value: config.decimate.to_string(),
                why: "a factor of at least 1",
            });
        }
        if config.threads == 0 {
            return Err(DetectError::Setting {
                what: "threads",
                value: "0".to_owned(),
                why: "at least 1",
            });
        }
        if config.sigma_px != 0.0 && config.decimate <= 1.0 {
            // Without decimation the library blurs its input in place, and the input is the
            // camera's read-only shared-memory frame.
            return Err(DetectError::Setting {
                what: "sigma",
                value: config.sigma_px.to_string(),
                why: "a blur needs decimate > 1 (the library would blur the shared frame in place)",
            });
        }
        if !(config.sigma_px.is_finite() && config.sigma_px >= 0.0) {
            return Err(DetectError::Setting {
                what: "sigma",
                value: config.sigma_px.to_string(),
                why: "0 or more pixels",
            });
        }
        let mut detector = DetectorBuilder::new()
            .add_family_bits(family, config.max_bits_corrected)
            .build()
            .map_err(|e| DetectError::Library(e.to_string()))?;
        detector.set_decimation(config.decimate);
        detector.set_thread_number(config.threads);
        detector.set_sigma(config.sigma_px);
        detector.set_refine_edges(true);
        // Keep the owner for Drop; take the raw pointer for zero-copy calls.
        let raw = detector.into_raw();
        // SAFETY: `raw` is a valid detector; the quad thresholds are plain data read at detection.
        unsafe {
            (*raw.as_ptr()).qtp.min_white_black_diff = i32::from(config.min_white_black_diff);
        }
        // SAFETY: `raw` came from `into_raw` just above and is owned again by `owner`.
        let owner = unsafe { apriltag::Detector::from_raw(raw.as_ptr()) };
        Ok(Self {
            _owner: owner,
            raw,
            min_decision_margin: config.min_decision_margin,
            decimate: config.decimate,
        })
    }

    /// The pixel grid a window's origin snaps to so that its thresholding tiles (4 x 4 pixels
    /// of the decimated image) coincide with the full frame's: a window then finds a tag's
    /// corners where a full-frame pass does.
    #[must_use]
    pub fn window_alignment(&self) -> usize {
        if self.decimate.fract() == 0.0 && self.decimate <= 64.0 {
            4 * self.decimate as usize
        } else {
            1
        }
    }

    /// Detects tags in a mono8 frame borrowed as is (`pixels`: `height` rows of `stride` bytes),
    /// without copying it.
    ///
    /// # Errors
    /// [`DetectError::Frame`] if `pixels` is too short for the declared size.
    pub fn detect(
        &mut self,
        pixels: &[u8],
        width: usize,
        height: usize,
        stride: usize,
    ) -> Result<Vec<TagDetection>, DetectError> {
        check_frame(pixels, width, height, stride)?;
        self.detect_window(
            pixels,
            stride,
            Window {
                x0: 0,
                y0: 0,
                x1: width,
                y1: height,
            },
        )
    }

    /// Detects tags in `window` of a frame already checked by [`check_frame`], lent without a
    /// copy (the window is a view with the frame's stride); corners in frame pixels.
    pub(crate) fn detect_window(
        &mut self,
        pixels: &[u8],
        stride: usize,
        window: Window,
    ) -> Result<Vec<TagDetection>, DetectError> {
        let (w, h) = (window.x1 - window.x0, window.y1 - window.y0);
        let offset = window.y0 * stride + window.x0;
        let view = pixels.get(offset..).unwrap_or_default();
        check_frame(view, w, h, stride)?;
        // The library takes a mutable image; it writes to it only to blur it when it is not
        // decimated, which `new` refuses, so it only reads here and the read-only
        // shared-memory frame can be lent directly.
        let mut image = sys::image_u8_t {
            width: w as i32,
            height: h as i32,
            stride: stride as i32,
            buf: view.as_ptr().cast_mut(),
        };
        // SAFETY: `image` describes `view` (checked above), which outlives the call; the
        // detector is valid.
        let detections = unsafe {
            let array = sys::apriltag_detector_detect(self.raw.as_ptr(), &raw mut image);
            if array.is_null() {
                return Err(DetectError::Library(
                    "detection returned nothing".to_owned(),
                ));
            }
            let array = apriltag::ZArray::<*mut sys::apriltag_detection_t>::from_raw(array);
            array
                .iter()
                .map(|&d| apriltag::Detection::from_raw(d))
                .collect::<Vec<_>>()
        };
        let (dx, dy) = (window.x0 as f64, window.y0 as f64);
        Ok(detections
            .iter()
            .filter(|d| d.decision_margin() >= self.min_decision_margin)
            .map(|d| {
                // AprilTag puts pixel centres at half-integers, OpenCV (and the camera model) at
                // integers.
                let p = d.corners().map(|[u, v]| [u - 0.5 + dx, v - 0.5 + dy]);
                TagDetection {
                    id: d.id() as u32,
                    hamming: d.hamming() as u32,
                    decision_margin: d.decision_margin(),
                    // AprilTag's corners are the tag's bottom-left, bottom-right, top-right,
                    // top-left; IPPE_SQUARE wants top-left first, clockwise as seen.
                    corners_px: [p[3], p[2], p[1], p[0]],
                }
            })
            .collect())
    }
}

/// A rectangle of a frame, pixels: columns `x0..x1`, rows `y0..y1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Window {
    /// First column.
    pub x0: usize,
    /// First row.
    pub y0: usize,
    /// One past the last column.
    pub x1: usize,
    /// One past the last row.
    pub y1: usize,
}

impl Window {
    /// Pixels in the window.
    #[must_use]
    pub fn area(&self) -> usize {
        (self.x1 - self.x0) * (self.y1 - self.y0)
    }
}

/// Checks that `pixels` holds `height` rows of `stride` bytes, `width` of them pixels, in the
/// sizes the AprilTag library takes.
///
/// # Errors
/// [`DetectError::Frame`] otherwise.
pub fn check_frame(
    pixels: &[u8],
    width: usize,
    height: usize,
    stride: usize,
) -> Result<(), DetectError> {
    let needed = if height == 0 {
        0
    } else {
        stride.saturating_mul(height - 1).saturating_add(width)
    };
    let too_big = [width, height, stride]
        .iter()
        .any(|&v| i32::try_from(v).is_err());
    if width == 0 || height == 0 || stride < width || pixels.len() < needed || too_big {
        return Err(DetectError::Frame {
            len: pixels.len(),
            width,
            height,
            stride,
        });
    }
    Ok(())
}

/// The marker pose stage: undistortion and IPPE square PnP for markers of one size.
pub struct PoseStage {
    camera: CvCamera,
    solver: SquareSolver,
}

impl core::fmt::Debug for PoseStage {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("PoseStage").finish_non_exhaustive()
    }
}

impl PoseStage {
    /// The stage for `camera` and markers whose black square has side `marker_side_m`.
    ///
    /// # Errors
    /// [`CvError`] if OpenCV cannot build its matrices.
    pub fn new(camera: &Camera, marker_side_m: f64) -> Result<Self, CvError> {
        Ok(Self {
            camera: CvCamera::new(camera)?,
            solver: SquareSolver::new(marker_side_m)?,
        })
    }

    /// The observation of a detected tag, or `None` when PnP finds no pose in front of the
    /// camera.
    ///
    /// # Errors
    /// [`CvError`] for an OpenCV exception.
    pub fn observe(&mut self, tag: &TagDetection) -> Result<Option<MarkerObservation>, CvError> {
        let Some((p, q)) = self.solver.solve_pose(&self.camera, &tag.corners_px)? else {
            return Ok(None);
        };
        let q = q.quaternion();
        Ok(Some(MarkerObservation {
            id: tag.id,
            decision_margin: tag.decision_margin,
            corners_px: tag.corners_px,
            position_camera_m: [p.x, p.y, p.z],
            orientation_camera: [q.w, q.i, q.j, q.k],
        }))
    }
}
