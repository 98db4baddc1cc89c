//! The detector service's per-frame work (`breadcrumb-detector`) that does not touch the
//! transport: refusing a frame that is not what the camera file promises, and turning a frame's
//! tags into its observations.

use breadcrumb_camera_model::Camera;
use breadcrumb_interfaces::{FrameHeader, MarkerObservations, PixelFormat};
use iceoryx2_bb_container::vector::Vector as _;

use crate::{DetectorConfig, PoseStage, TagDetection, TrackingConfig};

/// The detector service's arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct DetectorOptions {
    /// Tag family.
    #[arg(long, default_value = "tag36h11")]
    pub family: String,
    /// Quad detection on a frame decimated by this factor (2 halves the time and loses the
    /// small, far markers).
    #[arg(long, default_value_t = 1.0)]
    pub decimate: f32,
    /// Threads of the AprilTag library.
    #[arg(long, default_value_t = 2)]
    pub threads: u8,
    /// Side of the markers' black square, metres.
    #[arg(long, default_value_t = 0.1143, value_parser = breadcrumb_node::args::positive)]
    pub marker_side: f64,
    /// Detections below this decision margin are dropped.
    #[arg(long, default_value_t = 20.0)]
    pub min_margin: f32,
    /// Smallest white-black grey difference of a candidate region (AprilTag's default 5 makes
    /// sensor noise a candidate everywhere).
    #[arg(long, default_value_t = 15)]
    pub min_white_black_diff: u8,
    /// A tag with a corner closer than this to the frame's edge is not observed, pixels (its
    /// corners refine worse there: on rendered frames of the BlueROV2 camera, 0.2 to 0.8 px RMS
    /// within 100 px of the edge against 0.065 px further in). 0: every tag.
    #[arg(long, default_value_t = 0.0, value_parser = breadcrumb_node::args::non_negative)]
    pub edge_margin_px: f64,
    /// A full-frame pass every this many frames; in between only windows around the last
    /// frame's tags are searched, and a tag lost from its window brings the full pass forward
    /// to that frame. 1: a full pass on every frame.
    #[arg(long, default_value_t = TrackingConfig::default().full_frame_every)]
    pub full_frame_every: u32,
    /// A window's margin around its tag, as a fraction of the tag's size in pixels.
    #[arg(long, default_value_t = TrackingConfig::default().margin_fraction)]
    pub window_margin: f64,
}

impl DetectorOptions {
    /// The detector's and the tracker's settings.
    #[must_use]
    pub fn configs(&self) -> (DetectorConfig, TrackingConfig) {
        (
            DetectorConfig {
                family: self.family.clone(),
                decimate: self.decimate,
                threads: self.threads,
                min_decision_margin: self.min_margin,
                min_white_black_diff: self.min_white_black_diff,
                ..DetectorConfig::default()
            },
            TrackingConfig {
                full_frame_every: self.full_frame_every,
                margin_fraction: self.window_margin,
                ..TrackingConfig::default()
            },
        )
    }
}

/// Whether a frame of `payload_len` bytes with `header` can be detected on with `camera`: its
/// header consistent with its bytes, its size the camera's and its pixels mono8. If not, why,
/// naming the frame.
///
/// # Errors
/// The reason, as one sentence.
pub fn check_frame(
    header: &FrameHeader,
    payload_len: usize,
    camera: &Camera,
) -> Result<(), String> {
    header
        .validate(payload_len)
        .and_then(|()| header.expect_size(camera.width, camera.height))
        .map_err(|e| e.to_string())?;
    if header.pixel_format != PixelFormat::Mono8 {
        return Err(format!(
            "frame {}: pixel format {:?}, expected Mono8",
            header.seq, header.pixel_format
        ));
    }
    Ok(())
}

/// The observations of one frame's `tags` (at most what a message carries, the first ones
/// kept), with the frame's sequence and stamp; tags whose pose fails are returned beside them
/// with the reason. A tag with a corner within `edge_margin_px` of the frame's edge is left
/// out (not an error; nothing counts it).
pub fn observe_frame(
    pose: &mut PoseStage,
    header: &FrameHeader,
    tags: &[TagDetection],
    edge_margin_px: f64,
) -> (MarkerObservations, Vec<(u32, String)>) {
    let mut out = MarkerObservations {
        frame_seq: header.seq,
        source_stamp_ns: header.stamp_ns,
        ..MarkerObservations::default()
    };
    let mut skipped = Vec::new();
    let (w, h) = (f64::from(header.width), f64::from(header.height));
    let inside = |tag: &TagDetection| {
        tag.corners_px.iter().all(|&[u, v]| {
            u >= edge_margin_px
                && v >= edge_margin_px
                && u <= w - 1.0 - edge_margin_px
                && v <= h - 1.0 - edge_margin_px
        })
    };
    for tag in tags.iter().filter(|t| edge_margin_px <= 0.0 || inside(t)) {
        match pose.observe(tag) {
            Ok(Some(obs)) => {
                if out.observations.push(obs).is_err() {
                    break;
                }
            }
            Ok(None) => {}
            Err(e) => skipped.push((tag.id, e.to_string())),
        }
    }
    (out, skipped)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_that_break_the_camera_file_are_named() {
        let camera = Camera::default_camera();
        let (w, h) = (camera.width, camera.height);
        let header = FrameHeader {
            seq: 5,
            width: w,
            height: h,
            stride_bytes: w,
            pixel_format: PixelFormat::Mono8.into(),
            ..FrameHeader::default()
        };
        let bytes = (w * h) as usize;
        assert_eq!(check_frame(&header, bytes, &camera), Ok(()));
        let short = check_frame(&header, bytes - 1, &camera).unwrap_err();
        assert!(short.contains('5'), "{short}");
        let small = FrameHeader {
            width: 640,
            height: 480,
            stride_bytes: 640,
            ..header
        };
        let e = check_frame(&small, 640 * 480, &camera).unwrap_err();
        assert!(e.contains("640"), "{e}");
        let rgb = FrameHeader {
            pixel_format: PixelFormat::Rgb8.into(),
            stride_bytes: 3 * w,
            ..header
        };
        let e = check_frame(&rgb, 3 * bytes, &camera).unwrap_err();
        assert!(e.contains("Rgb8") || e.contains("pixel"), "{e}");
    }
}
