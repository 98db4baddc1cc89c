//! Frame sources of the camera service. Each writes a mono8 frame straight into a buffer the
//! caller owns (the service passes its loaned shared-memory sample), so a frame is written
//! once and never copied after.
//!
//! - `sim`: [`SimSource`] renders what the downward fisheye sees of the simulated world.
//! - `opencv:DEVICE|FILE|PIPELINE`: [`OpencvSource`], OpenCV `VideoCapture` converted to mono8.
//! - `images:DIR`: [`ImagesSource`], PNG or JPEG frames of a folder in name order (looping),
//!   with the ground truth of each frame if the folder has a `truth.jsonl` (as `--record`
//!   writes it).

use std::path::{Path, PathBuf};

use breadcrumb_camera_model::Camera;
use breadcrumb_camera_model::CameraMount;
use breadcrumb_interfaces::{FrameTruth, SimWorld, WorldPose};
use breadcrumb_sim::world::{pose_from_nalgebra, pose_to_nalgebra};
use breadcrumb_sim::{RenderOptions, Renderer, World};
use nalgebra::UnitQuaternion;
use opencv::core::{Mat, Vector};
use opencv::prelude::*;
use opencv::{imgcodecs, imgproc, videoio};
use serde::{Deserialize, Serialize};

/// Why a frame could not be produced.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// A bad `--source`.
    #[error("source {0:?}: expected sim, opencv:DEVICE|FILE|PIPELINE or images:DIR")]
    Spec(String),
    /// The simulator's world is not usable.
    #[error("the simulated world: {0}")]
    World(String),
    /// Rendering failed.
    #[error("rendering: {0}")]
    Render(#[from] breadcrumb_sim::RenderError),
    /// OpenCV failed or the device is gone.
    #[error("{what}: {detail}")]
    Capture {
        /// What was read.
        what: String,
        /// Why it failed.
        detail: String,
    },
    /// A frame of the wrong size.
    #[error(
        "{what}: frame of {width} x {height}, the camera is {expected_width} x {expected_height}"
    )]
    WrongSize {
        /// The frame's origin.
        what: String,
        /// Its width.
        width: u32,
        /// Its height.
        height: u32,
        /// The camera's width.
        expected_width: u32,
        /// The camera's height.
        expected_height: u32,
    },
    /// A folder without frames, or unreadable.
    #[error("{dir}: {detail}")]
    Folder {
        /// The folder.
        dir: String,
        /// What is wrong.
        detail: String,
    },
}

/// The simulator as a camera.
#[derive(Debug)]
pub struct SimSource {
    renderer: Renderer,
    mount: CameraMount,
    world: Option<World>,
    world_version: u64,
    stamp_ns: u64,
    received: Option<std::time::Instant>,
}

impl SimSource {
    /// A source rendering through `camera`, mounted on the vehicle at `mount`.
    #[must_use]
    pub fn new(camera: Camera, mount: CameraMount, options: RenderOptions) -> Self {
        Self {
            renderer: Renderer::new(camera, options),
            mount,
            world: None,
            world_version: u64::MAX,
            stamp_ns: 0,
            received: None,
        }
    }

    /// Takes in the simulator's latest state (the world is rebuilt only when its version
    /// changes; the vehicle pose always).
    ///
    /// # Errors
    /// [`SourceError::World`] if the message describes an invalid world.
    pub fn update(&mut self, msg: &SimWorld) -> Result<(), SourceError> {
        if self.world.is_none() || msg.version != self.world_version {
            self.world =
                Some(World::from_message(msg).map_err(|e| SourceError::World(e.to_string()))?);
            self.world_version = msg.version;
        }
        if let Some(w) = &mut self.world {
            w.vehicle = msg.vehicle;
        }
        self.stamp_ns = msg.stamp_ns;
        self.received = Some(std::time::Instant::now());
        Ok(())
    }

    /// True once a world has been received.
    #[must_use]
    pub fn has_world(&self) -> bool {
        self.world.is_some()
    }

    /// How long ago the simulator's state last arrived (`None` before the first).
    #[must_use]
    pub fn world_age(&self) -> Option<std::time::Duration> {
        self.received.map(|t| t.elapsed())
    }

    /// Renders frame `seq` into `out` (rows of `stride` bytes) from the vehicle's current pose;
    /// returns the frame's ground truth, stamped with the instant the simulator's state held
    /// (the frame's exposure, so the attitude at that stamp is the one it was rendered with).
    ///
    /// # Errors
    /// [`SourceError`] without a world yet, or from the renderer.
    pub fn render(
        &mut self,
        seq: u64,
        out: &mut [u8],
        stride: usize,
    ) -> Result<FrameTruth, SourceError> {
        let world = self
            .world
            .as_ref()
            .ok_or_else(|| SourceError::World("no world received yet".to_owned()))?;
        let (vehicle, q) = pose_to_nalgebra(&world.vehicle);
        let world_from_camera = self.mount.world_from_camera(&q);
        let p = nalgebra::Point3::from(self.mount.camera_position(&vehicle.coords, &q));
        self.renderer
            .render(world, &p, &world_from_camera, seq, out, stride)?;
        let camera = pose_from_nalgebra(
            &p,
            &UnitQuaternion::from_rotation_matrix(&world_from_camera),
        );
        Ok(FrameTruth {
            frame_seq: seq,
            source_stamp_ns: self.stamp_ns,
            camera,
            vehicle: world.vehicle,
            world_version: world.version,
        })
    }
}

fn cv(what: &str) -> impl Fn(opencv::Error) -> SourceError + '_ {
    move |e| SourceError::Capture {
        what: what.to_owned(),
        detail: e.message,
    }
}

/// Copies a mono8 `Mat` into `out`, checking its size against the camera's.
fn mat_into(
    gray: &Mat,
    what: &str,
    width: u32,
    height: u32,
    out: &mut [u8],
    stride: usize,
) -> Result<(), SourceError> {
    let (w, h) = (gray.cols(), gray.rows());
    if w != width as i32 || h != height as i32 {
        return Err(SourceError::WrongSize {
            what: what.to_owned(),
            width: w.max(0) as u32,
            height: h.max(0) as u32,
            expected_width: width,
            expected_height: height,
        });
    }
    for row in 0..h {
        let src = gray.at_row::<u8>(row).map_err(cv(what))?;
        let start = row as usize * stride;
        out[start..start + width as usize].copy_from_slice(&src[..width as usize]);
    }
    Ok(())
}

/// Any OpenCV frame as mono8 (a mono8 frame as it is).
fn to_gray<'a>(frame: &'a Mat, what: &str) -> Result<std::borrow::Cow<'a, Mat>, SourceError> {
    match frame.channels() {
        1 => Ok(std::borrow::Cow::Borrowed(frame)),
        3 | 4 => {
            let mut gray = Mat::default();
            let code = if frame.channels() == 3 {
                imgproc::COLOR_BGR2GRAY
            } else {
                imgproc::COLOR_BGRA2GRAY
            };
            imgproc::cvt_color_def(frame, &mut gray, code).map_err(cv(what))?;
            Ok(std::borrow::Cow::Owned(gray))
        }
        n => Err(SourceError::Capture {
            what: what.to_owned(),
            detail: format!("{n} channels: expected 1, 3 or 4"),
        }),
    }
}

/// An OpenCV `VideoCapture` (a V4L2 device, `opencv:0` or `opencv:/dev/video0`; a video file; a
/// GStreamer pipeline, any spec holding a `!`), read on a thread of its own that blocks on the
/// device, so a frame is taken as soon as the driver has it, whatever the node's loop does.
///
/// **Stamps.** A device's frame is stamped with the driver's timestamp (`CAP_PROP_POS_MSEC`,
/// which V4L2 fills from the buffer's `CLOCK_MONOTONIC` capture time, the clock of every stamp
/// on the bus) when that reads as a time of this machine's monotonic clock in the last second;
/// otherwise (a backend that gives stream time, as GStreamer does, or none) with the moment
/// `read` returned, and the log says which, once. A file has no capture clock: its frames are
/// read at `--rate-hz` and stamped when read.
///
/// **Backlog.** The thread hands over the newest frame only: one the loop had not taken when
/// the next came is dropped and counted ([`Self::dropped`]), so a stalled loop never gets a
/// frame older than the newest.
pub struct OpencvSource {
    mailbox: std::sync::Arc<std::sync::Mutex<Mailbox>>,
    waiting: Option<Captured>,
    what: String,
    ended: Option<String>,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    dropped: std::sync::Arc<std::sync::atomic::AtomicU64>,
    thread: Option<std::thread::JoinHandle<()>>,
    driver_stamps: Option<bool>,
}

/// What the capture thread hands the loop: the newest frame (or error), and whether it ended.
#[derive(Default)]
struct Mailbox {
    newest: Option<Result<Captured, SourceError>>,
    ended: bool,
}

fn lock(m: &std::sync::Mutex<Mailbox>) -> std::sync::MutexGuard<'_, Mailbox> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// A frame the capture thread read.
struct Captured {
    pixels: Vec<u8>,
    stamp_ns: u64,
    driver_stamp: bool,
}

impl core::fmt::Debug for OpencvSource {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("OpencvSource")
            .field("what", &self.what)
            .finish_non_exhaustive()
    }
}

/// What an `opencv:` spec names.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Capture {
    Device,
    File,
    Pipeline,
}

impl Capture {
    fn of(spec: &str) -> Self {
        if spec.parse::<i32>().is_ok() || spec.starts_with("/dev/") {
            Self::Device
        } else if spec.contains('!') {
            Self::Pipeline
        } else {
            Self::File
        }
    }
}

impl OpencvSource {
    /// Opens `spec` (a device index or path, a file, a pipeline) for frames of `width` x
    /// `height`; a file is read at `rate_hz`.
    ///
    /// # Errors
    /// [`SourceError::Capture`] if OpenCV cannot open it.
    pub fn open(spec: &str, width: u32, height: u32, rate_hz: f64) -> Result<Self, SourceError> {
        use std::sync::Arc;
        use std::sync::atomic::{AtomicBool, AtomicU64};
        let what = format!("opencv:{spec}");
        let kind = Capture::of(spec);
        let (opened_tx, opened_rx) = std::sync::mpsc::sync_channel(1);
        let mailbox = Arc::new(std::sync::Mutex::new(Mailbox::default()));
        let frames_tx = Arc::clone(&mailbox);
        let stop = Arc::new(AtomicBool::new(false));
        let dropped = Arc::new(AtomicU64::new(0));
        let reader = CaptureThread {
            spec: spec.to_owned(),
            what: what.clone(),
            kind,
            width,
            height,
            period: (kind == Capture::File)
                .then(|| std::time::Duration::from_secs_f64(1.0 / rate_hz.max(1e-3))),
            stop: Arc::clone(&stop),
            dropped: Arc::clone(&dropped),
        };
        let thread = std::thread::Builder::new()
            .name("opencv-capture".to_owned())
            .spawn(move || {
                reader.run(&opened_tx, &frames_tx);
                lock(&frames_tx).ended = true;
            })
            .map_err(|e| SourceError::Capture {
                what: what.clone(),
                detail: format!("cannot start the capture thread: {e}"),
            })?;
        match opened_rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return Err(e),
            Err(_) => {
                return Err(SourceError::Capture {
                    what,
                    detail: "the capture thread ended while opening".to_owned(),
                });
            }
        }
        Ok(Self {
            mailbox,
            waiting: None,
            what,
            ended: None,
            stop,
            dropped,
            thread: Some(thread),
            driver_stamps: None,
        })
    }

    /// Whether a frame is waiting; an error the thread reported (a frame of the wrong size, the
    /// end of the stream) comes out once here. After the end, never true again.
    ///
    /// # Errors
    /// [`SourceError`] the capture thread reported.
    pub fn poll(&mut self) -> Result<bool, SourceError> {
        if self.waiting.is_some() {
            return Ok(true);
        }
        if self.ended.is_some() {
            return Ok(false);
        }
        let mut mailbox = lock(&self.mailbox);
        match mailbox.newest.take() {
            Some(Ok(frame)) => {
                self.waiting = Some(frame);
                Ok(true)
            }
            Some(Err(e)) => Err(e),
            None if mailbox.ended => {
                drop(mailbox);
                let why = "no frame (end of stream or device gone)".to_owned();
                self.ended = Some(why.clone());
                Err(SourceError::Capture {
                    what: self.what.clone(),
                    detail: why,
                })
            }
            None => Ok(false),
        }
    }

    /// Frames the capture thread dropped because the loop had not taken the ones before.
    #[must_use]
    pub fn dropped(&self) -> u64 {
        self.dropped.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Whether frames carry the driver's timestamps (`None` before the first frame).
    #[must_use]
    pub fn driver_stamps(&self) -> Option<bool> {
        self.driver_stamps
    }

    /// Takes the waiting frame into `out` (its rows packed, as the thread checked them against
    /// the camera's size); its stamp.
    ///
    /// # Errors
    /// [`SourceError`] if no frame is waiting or the thread reported one.
    pub fn read(&mut self, out: &mut [u8]) -> Result<u64, SourceError> {
        if !self.poll()? {
            return Err(SourceError::Capture {
                what: self.what.clone(),
                detail: "no frame waiting".to_owned(),
            });
        }
        let Some(frame) = self.waiting.take() else {
            unreachable!("poll said a frame waits")
        };
        if frame.pixels.len() != out.len() {
            return Err(SourceError::Capture {
                what: self.what.clone(),
                detail: format!(
                    "a frame of {} bytes for a buffer of {}",
                    frame.pixels.len(),
                    out.len()
                ),
            });
        }
        out.copy_from_slice(&frame.pixels);
        if self.driver_stamps.is_none() {
            tracing::info!(
                "{}: frames stamped {}",
                self.what,
                if frame.driver_stamp {
                    "with the driver's timestamps"
                } else {
                    "when read (no driver timestamp on this machine's clock)"
                }
            );
        }
        self.driver_stamps = Some(frame.driver_stamp);
        Ok(frame.stamp_ns)
    }
}

impl Drop for OpencvSource {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        // The thread may be blocked on the device until its next frame; it ends by itself.
        drop(self.thread.take());
    }
}

/// The capture thread's settings.
struct CaptureThread {
    spec: String,
    what: String,
    kind: Capture,
    width: u32,
    height: u32,
    period: Option<std::time::Duration>,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    dropped: std::sync::Arc<std::sync::atomic::AtomicU64>,
}

type FrameSender = std::sync::Arc<std::sync::Mutex<Mailbox>>;

impl CaptureThread {
    fn open(&self) -> Result<videoio::VideoCapture, SourceError> {
        let what = &self.what;
        let capture = match (self.kind, self.spec.parse::<i32>()) {
            // A device through V4L2 itself: its timestamps are the driver's (another backend,
            // such as GStreamer's, gives stream time).
            (Capture::Device, Ok(index)) => videoio::VideoCapture::new(index, videoio::CAP_V4L2),
            (Capture::Device, Err(_)) => {
                videoio::VideoCapture::from_file(&self.spec, videoio::CAP_V4L2)
            }
            _ => videoio::VideoCapture::from_file(&self.spec, videoio::CAP_ANY),
        }
        .map_err(cv(what))?;
        if !capture.is_opened().map_err(cv(what))? {
            return Err(SourceError::Capture {
                what: what.clone(),
                detail: "cannot be opened".to_owned(),
            });
        }
        Ok(capture)
    }

    fn run(
        self,
        opened: &std::sync::mpsc::SyncSender<Result<(), SourceError>>,
        frames: &FrameSender,
    ) {
        use std::sync::atomic::Ordering;
        let mut capture = match self.open() {
            Ok(c) => {
                let _ = opened.send(Ok(()));
                c
            }
            Err(e) => {
                let _ = opened.send(Err(e));
                return;
            }
        };
        let mut frame = Mat::default();
        let mut next = std::time::Instant::now();
        while !self.stop.load(Ordering::Relaxed) {
            if let Some(period) = self.period {
                std::thread::sleep(next.saturating_duration_since(std::time::Instant::now()));
                next += period;
            }
            // Blocks until the device (or decoder) has a frame.
            let got = capture.read(&mut frame).map_err(cv(&self.what));
            let read_ns = breadcrumb_interfaces::monotonic_now_ns();
            let result = match got {
                Ok(true) if !frame.empty() => self.convert(&capture, &frame, read_ns),
                Ok(_) => return, // the end: the loop sees the mailbox end
                Err(e) => Err(e),
            };
            let mut mailbox = lock(frames);
            if matches!(mailbox.newest, Some(Ok(_))) {
                self.dropped.fetch_add(1, Ordering::Relaxed);
            }
            mailbox.newest = Some(result);
        }
    }

    /// A read frame as mono8 pixels with its stamp.
    fn convert(
        &self,
        capture: &videoio::VideoCapture,
        frame: &Mat,
        read_ns: u64,
    ) -> Result<Captured, SourceError> {
        let gray = to_gray(frame, &self.what)?;
        let (w, h) = (self.width, self.height);
        let mut pixels = vec![0_u8; w as usize * h as usize];
        mat_into(&gray, &self.what, w, h, &mut pixels, w as usize)?;
        let driver = (self.kind == Capture::Device)
            .then(|| capture.get(videoio::CAP_PROP_POS_MSEC).ok())
            .flatten()
            .and_then(|ms| driver_stamp_ns(ms, read_ns));
        Ok(Captured {
            pixels,
            stamp_ns: driver.unwrap_or(read_ns),
            driver_stamp: driver.is_some(),
        })
    }
}

/// A driver's timestamp, `ms` milliseconds on `CLOCK_MONOTONIC`, as nanoseconds: `None` unless
/// it lies in the second before `read_ns` (a backend's stream time, or 0, is not a capture
/// time on this machine's clock).
#[must_use]
pub fn driver_stamp_ns(ms: f64, read_ns: u64) -> Option<u64> {
    if !(ms.is_finite() && ms > 0.0) {
        return None;
    }
    #[expect(clippy::cast_possible_truncation, clippy::cast_sign_loss)] // checked positive
    let ns = (ms * 1e6) as u64;
    (ns <= read_ns && read_ns - ns <= 1_000_000_000).then_some(ns)
}

/// One line of `truth.jsonl`: the ground truth of a recorded frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RecordedTruth {
    /// The frame's file name index (0-based).
    pub index: u64,
    /// Camera position, metres.
    pub camera_position_m: [f64; 3],
    /// Camera orientation `world_from_camera`, `[w, x, y, z]`.
    pub camera_orientation: [f64; 4],
    /// Vehicle position, metres.
    pub vehicle_position_m: [f64; 3],
    /// Vehicle orientation, `[w, x, y, z]`.
    pub vehicle_orientation: [f64; 4],
}

impl RecordedTruth {
    /// The truth of a rendered frame.
    #[must_use]
    pub fn of(index: u64, t: &FrameTruth) -> Self {
        Self {
            index,
            camera_position_m: t.camera.position_m,
            camera_orientation: t.camera.orientation,
            vehicle_position_m: t.vehicle.position_m,
            vehicle_orientation: t.vehicle.orientation,
        }
    }

    /// Back to a [`FrameTruth`] for frame `seq`.
    #[must_use]
    pub fn frame_truth(&self, seq: u64) -> FrameTruth {
        FrameTruth {
            frame_seq: seq,
            source_stamp_ns: 0,
            camera: WorldPose {
                position_m: self.camera_position_m,
                orientation: self.camera_orientation,
            },
            vehicle: WorldPose {
                position_m: self.vehicle_position_m,
                orientation: self.vehicle_orientation,
            },
            world_version: 0,
        }
    }
}

/// Frames from a folder, in name order, looping.
#[derive(Debug)]
pub struct ImagesSource {
    files: Vec<PathBuf>,
    truth: Vec<Option<RecordedTruth>>,
    next: usize,
}

impl ImagesSource {
    /// The PNG and JPEG files of `dir` (and its `truth.jsonl`, if any).
    ///
    /// # Errors
    /// [`SourceError::Folder`] if the folder cannot be read, holds no frames, or its
    /// `truth.jsonl` is malformed (naming the line).
    pub fn open(dir: &Path) -> Result<Self, SourceError> {
        let folder = |detail: String| SourceError::Folder {
            dir: dir.display().to_string(),
            detail,
        };
        let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(|e| folder(e.to_string()))?
            .filter_map(Result::ok)
            .map(|e| e.path())
            .filter(|p| {
                p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                    matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg")
                })
            })
            .collect();
        files.sort();
        if files.is_empty() {
            return Err(folder("no PNG or JPEG frames".to_owned()));
        }
        let mut truth = vec![None; files.len()];
        let truth_file = dir.join("truth.jsonl");
        if truth_file.exists() {
            let text = std::fs::read_to_string(&truth_file).map_err(|e| folder(e.to_string()))?;
            for (n, line) in text
                .lines()
                .enumerate()
                .filter(|(_, l)| !l.trim().is_empty())
            {
                let t: RecordedTruth = serde_json::from_str(line)
                    .map_err(|e| folder(format!("truth.jsonl line {}: {e}", n + 1)))?;
                if let Some(slot) = truth.get_mut(t.index as usize) {
                    *slot = Some(t);
                }
            }
        }
        Ok(Self {
            files,
            truth,
            next: 0,
        })
    }

    /// Frames in the folder.
    #[must_use]
    pub fn len(&self) -> usize {
        self.files.len()
    }

    /// True without frames (never, once opened).
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.files.is_empty()
    }

    /// Reads the next frame into `out`; returns its recorded truth, if any.
    ///
    /// # Errors
    /// [`SourceError`] for an unreadable file or a frame of the wrong size (naming the file).
    pub fn read(
        &mut self,
        width: u32,
        height: u32,
        out: &mut [u8],
        stride: usize,
    ) -> Result<Option<RecordedTruth>, SourceError> {
        let i = self.next;
        self.next = (self.next + 1) % self.files.len();
        let path = &self.files[i];
        let what = path.display().to_string();
        let image = imgcodecs::imread(&what, imgcodecs::IMREAD_GRAYSCALE).map_err(cv(&what))?;
        if image.empty() {
            return Err(SourceError::Capture {
                what,
                detail: "not a readable PNG or JPEG".to_owned(),
            });
        }
        mat_into(&image, &what, width, height, out, stride)?;
        Ok(self.truth[i])
    }
}

/// The `width` x `height` frame in `frame` (rows of `stride` bytes) with its rows packed (the
/// frame itself when they are), or `None` when `frame` is too short for it.
fn packed_rows(
    frame: &[u8],
    width: u32,
    height: u32,
    stride: usize,
) -> Option<std::borrow::Cow<'_, [u8]>> {
    let (w, h) = (width as usize, height as usize);
    if h > 0 && frame.len() < (h - 1) * stride + w {
        return None;
    }
    if stride == w {
        return Some(std::borrow::Cow::Borrowed(&frame[..w * h]));
    }
    let mut rows = Vec::with_capacity(w * h);
    for r in 0..h {
        rows.extend_from_slice(&frame[r * stride..r * stride + w]);
    }
    Some(std::borrow::Cow::Owned(rows))
}

/// Writes `frame` (mono8, `width x height`, rows of `stride` bytes) as `dir/frame_NNNNNN.png`.
///
/// # Errors
/// [`SourceError::Capture`] if OpenCV cannot write it.
pub fn record_png(
    dir: &Path,
    index: u64,
    frame: &[u8],
    width: u32,
    height: u32,
    stride: usize,
) -> Result<(), SourceError> {
    let path = dir.join(format!("frame_{index:06}.png"));
    let what = path.display().to_string();
    let rows = packed_rows(frame, width, height, stride).ok_or_else(|| SourceError::Capture {
        what: what.clone(),
        detail: format!("a frame shorter than {width} x {height}"),
    })?;
    let mat =
        Mat::new_rows_cols_with_data(height as i32, width as i32, &rows).map_err(cv(&what))?;
    let ok = imgcodecs::imwrite(&what, &mat, &Vector::new()).map_err(cv(&what))?;
    if ok {
        Ok(())
    } else {
        Err(SourceError::Capture {
            what,
            detail: "OpenCV did not write it".to_owned(),
        })
    }
}

/// Where the camera service's frames come from (`--source`).
#[derive(Debug)]
pub enum SourceKind {
    /// The simulator (`sim`), rendering from the latest `sim/world`.
    Sim(Box<SimSource>),
    /// An OpenCV `VideoCapture` (`opencv:DEVICE|FILE|PIPELINE`).
    Opencv(OpencvSource),
    /// A folder of recorded frames, replayed in a loop (`images:DIR`).
    Images(ImagesSource),
}

/// How old the simulator's world may be before a frame of it is refused, milliseconds: a
/// simulator that stopped must not look like a still world.
pub const MAX_WORLD_AGE_MS: u128 = 250;

/// The camera service's frame source: mono8 frames of the camera's size, rows `width` bytes.
#[derive(Debug)]
pub struct Source {
    kind: SourceKind,
    /// Frame width, pixels.
    pub width: u32,
    /// Frame height, pixels.
    pub height: u32,
    /// Frames rendered so far: the seed of each rendered frame's sensor noise, so a run
    /// reproduces.
    rendered: u64,
    publish_stamp: bool,
}

impl Source {
    /// Opens `spec` (`sim`, `opencv:...`, `images:DIR`) for `camera`. With `publish_stamp` a
    /// frame is stamped with the moment it is sent (for latency benchmarks of the graph), else
    /// with its exposure. A video file is read at `rate_hz`; a device at its own rate.
    ///
    /// # Errors
    /// [`SourceError`] naming the spec, device or folder.
    pub fn open(
        spec: &str,
        camera: Camera,
        mount: CameraMount,
        render: RenderOptions,
        rate_hz: f64,
        publish_stamp: bool,
    ) -> Result<Self, SourceError> {
        let (width, height) = (camera.width, camera.height);
        let kind = if Self::spec_needs_world(spec) {
            SourceKind::Sim(Box::new(SimSource::new(camera, mount, render)))
        } else if let Some(device) = spec.strip_prefix("opencv:") {
            SourceKind::Opencv(OpencvSource::open(device, width, height, rate_hz)?)
        } else if let Some(dir) = spec.strip_prefix("images:") {
            SourceKind::Images(ImagesSource::open(Path::new(dir))?)
        } else {
            return Err(SourceError::Spec(spec.to_owned()));
        };
        Ok(Self {
            kind,
            width,
            height,
            rendered: 0,
            publish_stamp,
        })
    }

    /// Bytes of one frame.
    #[must_use]
    pub fn frame_bytes(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// Whether the source `spec` names needs the simulator's world, i.e. is `sim` (known before
    /// it is opened, so a service can open its ports, and describe them, without touching a
    /// device).
    #[must_use]
    pub fn spec_needs_world(spec: &str) -> bool {
        spec == "sim"
    }

    /// Whether frames need the simulator's world.
    #[must_use]
    pub fn needs_world(&self) -> bool {
        matches!(self.kind, SourceKind::Sim(_))
    }

    /// Writes frame `seq` into `out` ([`Source::frame_bytes`] long) and returns its stamp and
    /// its ground truth when the source has one (the simulator's, or the recorded one), stamped
    /// alike: the simulated instant a rendered frame shows (its exposure), else `taken_ns`, or
    /// the moment of the call with `publish_stamp`. `world` is the simulator's newest world, if
    /// one came since the last frame.
    ///
    /// # Errors
    /// [`SourceError`]: no world (or a stale one), a failed read, a frame of the wrong size.
    pub fn fill(
        &mut self,
        world: Option<&SimWorld>,
        seq: u64,
        taken_ns: u64,
        out: &mut [u8],
    ) -> Result<(u64, Option<FrameTruth>), SourceError> {
        let (truth, read_stamp) = self.produce(world, seq, out)?;
        let stamp_ns = match (&truth, self.needs_world()) {
            _ if self.publish_stamp => breadcrumb_interfaces::monotonic_now_ns(),
            (Some(t), true) => t.source_stamp_ns,
            _ => read_stamp.unwrap_or(taken_ns),
        };
        let truth = truth.map(|mut t| {
            t.frame_seq = seq;
            t.source_stamp_ns = stamp_ns;
            t
        });
        Ok((stamp_ns, truth))
    }

    /// Whether a frame can be filled now: always for the simulator and a folder (the node's
    /// timer paces them); for an OpenCV capture, when its thread has read one.
    ///
    /// # Errors
    /// [`SourceError`] the capture thread reported (once each).
    pub fn frame_waiting(&mut self) -> Result<bool, SourceError> {
        match &mut self.kind {
            SourceKind::Opencv(c) => c.poll(),
            _ => Ok(true),
        }
    }

    /// Whether the source paces itself (an OpenCV capture: the device's rate, or a file's
    /// `--rate-hz` on its thread), so the node only looks for frames.
    #[must_use]
    pub fn paces_itself(&self) -> bool {
        matches!(self.kind, SourceKind::Opencv(_))
    }

    /// The frame, its truth when the source has one, and its stamp when the source gives one.
    fn produce(
        &mut self,
        world: Option<&SimWorld>,
        seq: u64,
        out: &mut [u8],
    ) -> Result<(Option<FrameTruth>, Option<u64>), SourceError> {
        let (width, height, stride) = (self.width, self.height, self.width as usize);
        match &mut self.kind {
            SourceKind::Sim(sim) => {
                if let Some(w) = world {
                    sim.update(w)?;
                }
                if !sim.has_world() {
                    return Err(SourceError::World("waiting for sim/world".to_owned()));
                }
                if let Some(age) = sim.world_age().filter(|a| a.as_millis() > MAX_WORLD_AGE_MS) {
                    return Err(SourceError::World(format!(
                        "sim/world is {} ms old: is the simulator running?",
                        age.as_millis()
                    )));
                }
                let t = sim.render(self.rendered, out, stride)?;
                self.rendered += 1;
                Ok((Some(t), None))
            }
            SourceKind::Opencv(cap) => cap.read(out).map(|stamp| (None, Some(stamp))),
            SourceKind::Images(images) => Ok((
                images
                    .read(width, height, out, stride)?
                    .map(|t| t.frame_truth(seq)),
                None,
            )),
        }
    }
}

/// `--record-video FILE`: every frame sent is also written into a Motion-JPEG AVI (OpenCV's own
/// encoder, so no codec has to be installed), at the camera's rate: what `opencv:FILE` plays
/// back. JPEG loses a little (quality 95); `--record DIR` keeps the exact pixels.
pub struct VideoRecorder {
    writer: videoio::VideoWriter,
    bgr: Mat,
    path: String,
    recorded: u64,
}

impl core::fmt::Debug for VideoRecorder {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("VideoRecorder")
            .field("path", &self.path)
            .field("recorded", &self.recorded)
            .finish_non_exhaustive()
    }
}

impl VideoRecorder {
    /// Creates `path` for frames of `width` x `height` at `rate_hz`.
    ///
    /// # Errors
    /// Why OpenCV cannot write it, naming the path.
    pub fn create(path: &Path, width: u32, height: u32, rate_hz: f64) -> Result<Self, String> {
        let name = path.display().to_string();
        let fail = |e: opencv::Error| format!("{name}: {}", e.message);
        let fourcc = videoio::VideoWriter::fourcc('M', 'J', 'P', 'G').map_err(fail)?;
        let size = opencv::core::Size::new(
            i32::try_from(width).map_err(|e| format!("{name}: {e}"))?,
            i32::try_from(height).map_err(|e| format!("{name}: {e}"))?,
        );
        let writer = videoio::VideoWriter::new_with_backend(
            &name,
            videoio::CAP_OPENCV_MJPEG,
            fourcc,
            rate_hz,
            size,
            true,
        )
        .map_err(fail)?;
        if !writer.is_opened().map_err(fail)? {
            return Err(format!(
                "{name}: OpenCV cannot write a Motion-JPEG AVI there"
            ));
        }
        Ok(Self {
            writer,
            bgr: Mat::default(),
            path: name,
            recorded: 0,
        })
    }

    /// Appends one mono8 frame (rows of `stride` bytes).
    ///
    /// # Errors
    /// OpenCV's message, naming the file.
    pub fn record(
        &mut self,
        frame: &[u8],
        width: u32,
        height: u32,
        stride: usize,
    ) -> Result<(), String> {
        let path = &self.path;
        let fail = |e: opencv::Error| format!("{path}: {}", e.message);
        let rows = packed_rows(frame, width, height, stride)
            .ok_or_else(|| format!("{path}: a frame shorter than {width} x {height}"))?;
        let gray =
            Mat::new_rows_cols_with_data(height as i32, width as i32, &rows).map_err(fail)?;
        imgproc::cvt_color_def(&gray, &mut self.bgr, imgproc::COLOR_GRAY2BGR).map_err(fail)?;
        self.writer.write(&self.bgr).map_err(fail)?;
        self.recorded += 1;
        Ok(())
    }

    /// Frames written.
    #[must_use]
    pub fn recorded(&self) -> u64 {
        self.recorded
    }
}

/// `--record DIR`: every frame sent is also written as `frame_NNNNNN.png`, its truth as a line
/// of `truth.jsonl` (what `images:DIR` replays).
#[derive(Debug)]
pub struct Recorder {
    dir: std::path::PathBuf,
    truth_log: std::fs::File,
    recorded: u64,
}

impl Recorder {
    /// Creates `dir` (if needed) and its `truth.jsonl`.
    ///
    /// # Errors
    /// The file system's error, naming the path.
    pub fn create(dir: &Path) -> Result<Self, String> {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        let log = dir.join("truth.jsonl");
        let truth_log =
            std::fs::File::create(&log).map_err(|e| format!("{}: {e}", log.display()))?;
        Ok(Self {
            dir: dir.to_path_buf(),
            truth_log,
            recorded: 0,
        })
    }

    /// Records one frame and its truth.
    ///
    /// # Errors
    /// Why the frame or its truth could not be written (the frame is then not counted).
    pub fn record(
        &mut self,
        frame: &[u8],
        width: u32,
        height: u32,
        stride: usize,
        truth: Option<&FrameTruth>,
    ) -> Result<(), String> {
        use std::io::Write as _;
        record_png(&self.dir, self.recorded, frame, width, height, stride)
            .map_err(|e| e.to_string())?;
        if let Some(t) = truth {
            let line = serde_json::to_string(&RecordedTruth::of(self.recorded, t))
                .map_err(|e| e.to_string())?;
            writeln!(self.truth_log, "{line}").map_err(|e| e.to_string())?;
        }
        self.recorded += 1;
        Ok(())
    }
}
