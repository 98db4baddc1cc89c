//! A camera frame as a JPEG, for the view's `foxglove.CompressedImage`: OpenCV's encoder (the
//! system's libjpeg-turbo), the codec every Foxglove panel and browser decodes.
//!
//! JPEG rather than PNG: a 1280 x 1024 grey frame of the tank encodes in a few milliseconds to
//! a tenth of its size at quality 80, where PNG takes several times longer for a file three
//! times the size (the bench measures the view's cost, see the README). The view is a picture
//! for a person; the exact pixels stay in the recording's `camera/frames` channel.

use breadcrumb_interfaces::messages::{FrameHeader, PixelFormat};
use opencv::core::{Mat, Vector};
use opencv::imgcodecs;
use opencv::prelude::*;

/// Why a frame could not be encoded.
#[derive(Debug, thiserror::Error)]
#[error("frame {seq}: cannot encode it as a JPEG: {why}")]
pub struct EncodeError {
    seq: u64,
    why: String,
}

/// The longest side a JPEG holds (libjpeg's limit), pixels.
const MAX_SIDE: u32 = 65_500;

/// JPEG quality of the view's frames (OpenCV's scale, 0 to 100).
pub const JPEG_QUALITY: i32 = 80;

/// `pixels` (laid out as `header` says, checked by the boundary) as a JPEG of quality
/// `quality`: grey frames grey, colour frames colour, 16-bit grey as its high bytes.
///
/// # Errors
/// [`EncodeError`]: the header does not describe the pixels, or OpenCV failed.
pub fn jpeg(header: &FrameHeader, pixels: &[u8], quality: i32) -> Result<Vec<u8>, EncodeError> {
    let fail = |why: String| EncodeError {
        seq: header.seq,
        why,
    };
    header
        .validate(pixels.len())
        .map_err(|e| fail(e.to_string()))?;
    if header.width > MAX_SIDE || header.height > MAX_SIDE {
        return Err(fail(format!(
            "{} x {} pixels: JPEG's sides stop at {MAX_SIDE}",
            header.width, header.height
        )));
    }
    let format = header.pixel_format.get().map_err(|e| fail(e.to_string()))?;
    let (w, h) = (header.width as usize, header.height as usize);
    let stride = header.stride_bytes as usize;
    let channels = match format {
        PixelFormat::Mono8 | PixelFormat::Mono16 => 1,
        PixelFormat::Rgb8 | PixelFormat::Bgr8 => 3,
    };
    // Rows packed, in OpenCV's channel order. A packed frame already in that order (grey or
    // BGR, no padding: the camera's frames) is encoded where it lies, not copied.
    let row_bytes = w * format.bytes_per_pixel();
    let in_order = matches!(format, PixelFormat::Mono8 | PixelFormat::Bgr8);
    let packed: std::borrow::Cow<'_, [u8]> = if in_order && stride == row_bytes {
        std::borrow::Cow::Borrowed(&pixels[..row_bytes * h])
    } else {
        let mut packed = Vec::with_capacity(w * h * channels);
        for row in 0..h {
            let line = &pixels[row * stride..row * stride + row_bytes];
            match format {
                PixelFormat::Mono8 | PixelFormat::Bgr8 => packed.extend_from_slice(line),
                PixelFormat::Mono16 => packed.extend(line.chunks_exact(2).map(|p| p[1])),
                PixelFormat::Rgb8 => {
                    packed.extend(line.chunks_exact(3).flat_map(|p| [p[2], p[1], p[0]]));
                }
            }
        }
        std::borrow::Cow::Owned(packed)
    };
    let rows = i32::try_from(h).map_err(|e| fail(e.to_string()))?;
    let flat = Mat::new_rows_cols_with_data(
        rows,
        i32::try_from(w * channels).unwrap_or(i32::MAX),
        &packed,
    )
    .map_err(|e| fail(e.to_string()))?;
    let image = flat
        .reshape(i32::try_from(channels).unwrap_or(1), rows)
        .map_err(|e| fail(e.to_string()))?;
    let params = Vector::<i32>::from_slice(&[imgcodecs::IMWRITE_JPEG_QUALITY, quality]);
    let mut out = Vector::<u8>::new();
    let ok =
        imgcodecs::imencode(".jpg", &image, &mut out, &params).map_err(|e| fail(e.to_string()))?;
    if !ok {
        return Err(fail("OpenCV's encoder refused it".to_owned()));
    }
    Ok(out.to_vec())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_grey_frame_with_a_wide_stride_encodes_and_decodes_to_its_size() {
        let mut header = FrameHeader::mono8(7, 1, 64, 48);
        header.stride_bytes = 80;
        let pixels: Vec<u8> = (0..80 * 48).map(|i| (i % 251) as u8).collect();
        let bytes = jpeg(&header, &pixels, JPEG_QUALITY).unwrap();
        assert_eq!(&bytes[..2], &[0xFF, 0xD8], "a JPEG starts with SOI");
        let back = imgcodecs::imdecode(
            &Vector::<u8>::from_slice(&bytes),
            imgcodecs::IMREAD_UNCHANGED,
        )
        .unwrap();
        assert_eq!((back.cols(), back.rows(), back.channels()), (64, 48, 1));
    }

    #[test]
    fn a_colour_frame_stays_colour_and_a_short_one_is_named() {
        let mut header = FrameHeader::mono8(3, 1, 16, 8);
        header.pixel_format = PixelFormat::Rgb8.into();
        header.stride_bytes = 48;
        let pixels = vec![200u8; 48 * 8];
        let bytes = jpeg(&header, &pixels, JPEG_QUALITY).unwrap();
        let back = imgcodecs::imdecode(
            &Vector::<u8>::from_slice(&bytes),
            imgcodecs::IMREAD_UNCHANGED,
        )
        .unwrap();
        assert_eq!(back.channels(), 3);
        let e = jpeg(&header, &pixels[..100], JPEG_QUALITY)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("frame 3: "), "{e}");
    }
}
