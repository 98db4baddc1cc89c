//! Marker images drawn from the AprilTag family's own codes (tag36h11), so the simulated
//! markers decode exactly as printed ones do.

use apriltag_sys as sys;

/// Codes in tag36h11.
pub const TAG36H11_CODES: u32 = 587;

/// A tag as printed: `size x size` cells, row-major, 0 black and 255 white, including the white
/// quiet-zone border (tag36h11: 10 cells, of which the black square is the inner 8).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TagImage {
    /// Cells along a side.
    pub size: usize,
    /// Cells along a side of the black square (the tag's detection size).
    pub black_size: usize,
    /// Cell values, row-major; row 0 is the tag's top.
    pub cells: Vec<u8>,
}

/// Why a tag image could not be made.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TagError {
    /// The id is not a code of the family.
    #[error("marker id {id} is not a tag36h11 code (the family has ids 0..{TAG36H11_CODES})")]
    UnknownId {
        /// The id.
        id: u32,
    },
    /// The C library failed.
    #[error("the AprilTag library could not draw tag {id}")]
    Library {
        /// The id.
        id: u32,
    },
}

/// The tag36h11 image of `id`, from the family's code table.
///
/// # Errors
/// [`TagError::UnknownId`] for an id past the family.
pub fn tag36h11(id: u32) -> Result<TagImage, TagError> {
    if id >= TAG36H11_CODES {
        return Err(TagError::UnknownId { id });
    }
    // SAFETY: the family is created and destroyed here; `apriltag_to_image` reads the family and
    // returns a fresh image of `total_width` squared cells that is copied and then destroyed.
    unsafe {
        let family = sys::tag36h11_create();
        if family.is_null() {
            return Err(TagError::Library { id });
        }
        let black_size = usize::try_from((*family).width_at_border).unwrap_or(8);
        let image = sys::apriltag_to_image(family, id as core::ffi::c_int);
        if image.is_null() {
            sys::tag36h11_destroy(family);
            return Err(TagError::Library { id });
        }
        let (w, h, stride) = ((*image).width, (*image).height, (*image).stride);
        let size = usize::try_from(w).unwrap_or(0);
        let mut cells = Vec::with_capacity(size * size);
        if w == h && size > 0 {
            for row in 0..size {
                let start = (*image)
                    .buf
                    .add(row * usize::try_from(stride).unwrap_or(size));
                cells.extend_from_slice(core::slice::from_raw_parts(start, size));
            }
        }
        sys::image_u8_destroy(image);
        sys::tag36h11_destroy(family);
        if cells.len() != size * size || size == 0 {
            return Err(TagError::Library { id });
        }
        Ok(TagImage {
            size,
            black_size,
            cells,
        })
    }
}

impl TagImage {
    /// The cell value at tag coordinates `(u, v)` in `[0, 1)²` (u to the tag's right, v down
    /// from its top), or `None` outside the tag.
    #[must_use]
    pub fn sample(&self, u: f64, v: f64) -> Option<u8> {
        if !(0.0..1.0).contains(&u) || !(0.0..1.0).contains(&v) {
            return None;
        }
        let n = self.size as f64;
        let (c, r) = ((u * n) as usize, (v * n) as usize);
        self.cells.get(r * self.size + c).copied()
    }

    /// Side of the whole printed tag (with its white border) for a black square of `black_m`.
    #[must_use]
    pub fn printed_side_m(&self, black_m: f64) -> f64 {
        black_m * self.size as f64 / self.black_size as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tag36h11_images_have_the_family_layout() {
        let t = tag36h11(0).expect("tag 0");
        assert_eq!((t.size, t.black_size), (10, 8));
        // White quiet zone, then the black border, then data bits.
        for i in 0..10 {
            assert_eq!(t.cells[i], 255, "top quiet zone");
            assert_eq!(t.cells[9 * 10 + i], 255, "bottom quiet zone");
        }
        for i in 1..9 {
            assert_eq!(t.cells[10 + i], 0, "top black border");
            assert_eq!(t.cells[i * 10 + 1], 0, "left black border");
        }
        let data: Vec<u8> = (2..8)
            .flat_map(|r| (2..8).map(move |c| (r, c)))
            .map(|(r, c)| t.cells[r * 10 + c])
            .collect();
        assert!(data.contains(&0) && data.contains(&255), "data bits vary");
        assert_ne!(tag36h11(1).expect("tag 1").cells, t.cells);
        assert_eq!(tag36h11(587), Err(TagError::UnknownId { id: 587 }));
    }
}
