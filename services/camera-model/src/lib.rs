//! The Kannala-Brandt fisheye camera (OpenCV's `cv::fisheye` model) of the vehicle.
//!
//! Loads the authors' calibration format (`cameras/*.yaml`: `intrinsic_coeffs` is K row-major,
//! `distortion_coeffs` holds k1..k4; the `plumb_bob` label in those files is a mislabel, the
//! authors ran them through `cv2.fisheye`). The default camera, the FLIR Blackfly with a Senko
//! fisheye calibrated in the test tank, ships inside this crate.

use std::path::Path;

use nalgebra::Vector3;
use serde::Deserialize;

/// The authors' tank calibration of the FLIR Blackfly + Senko fisheye (1440 x 1080).
pub const DEFAULT_CAMERA_YAML: &str = include_str!("../cameras/flir_senko_tank.yaml");
/// Name of the default camera, for reports.
pub const DEFAULT_CAMERA_NAME: &str = "flir_senko_tank.yaml";

/// Why a camera file was refused. Each variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// The file could not be read.
    #[error("{path}: cannot read: {source}")]
    Io {
        /// The file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file is not YAML of the expected shape.
    #[error("{origin}: not a camera calibration: {detail}")]
    Parse {
        /// The file.
        origin: String,
        /// The parser's message.
        detail: String,
    },
    /// A field has a value the model cannot use.
    #[error("{origin}: field `{field}` {problem}")]
    Field {
        /// The file.
        origin: String,
        /// The field.
        field: &'static str,
        /// What is wrong with it.
        problem: String,
    },
}

/// Kannala-Brandt intrinsics: `θd = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)`,
/// `u = fx x' + skew y' + cx`, `v = fy y' + cy` with `(x', y') = θd / r (x, y) / z`-direction.
#[derive(Debug, Clone, PartialEq)]
pub struct FisheyeCamera {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// K\[0\]\[1\], pixels (OpenCV's `alpha` times `fx`).
    pub skew: f64,
    /// Distortion k1..k4.
    pub k: [f64; 4],
}

/// The authors' file layout (extra keys are ignored).
#[derive(Deserialize)]
struct AuthorsFile {
    image_width: Option<u32>,
    image_height: Option<u32>,
    intrinsic_coeffs: Option<Vec<Vec<f64>>>,
    distortion_coeffs: Option<Vec<Vec<f64>>>,
}

impl FisheyeCamera {
    /// The default camera (the authors' tank calibration).
    #[must_use]
    pub fn default_camera() -> Self {
        Self::from_yaml_str(DEFAULT_CAMERA_YAML, DEFAULT_CAMERA_NAME)
            .expect("the shipped default camera file is valid (checked by a unit test)")
    }

    /// Loads a camera file.
    ///
    /// # Errors
    /// [`CameraError`] naming the file and, where one is at fault, the field.
    pub fn from_file(path: &Path) -> Result<Self, CameraError> {
        let text = std::fs::read_to_string(path).map_err(|source| CameraError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_yaml_str(&text, &path.display().to_string())
    }

    /// Parses the authors' calibration format; `origin` names the source in errors.
    ///
    /// # Errors
    /// [`CameraError`] naming `origin` and the field at fault.
    pub fn from_yaml_str(text: &str, origin: &str) -> Result<Self, CameraError> {
        let file: AuthorsFile = serde_norway::from_str(text).map_err(|e| CameraError::Parse {
            origin: origin.to_owned(),
            detail: e.to_string(),
        })?;
        let field = |field: &'static str, problem: String| CameraError::Field {
            origin: origin.to_owned(),
            field,
            problem,
        };
        let missing = |name: &'static str| field(name, "is missing".to_owned());
        let width = file.image_width.ok_or_else(|| missing("image_width"))?;
        let height = file.image_height.ok_or_else(|| missing("image_height"))?;
        if width == 0 || height == 0 {
            return Err(field(
                "image_width",
                format!("gives an empty image ({width} x {height})"),
            ));
        }
        let k_rows = file
            .intrinsic_coeffs
            .ok_or_else(|| missing("intrinsic_coeffs"))?;
        let k = match k_rows.as_slice() {
            [row] if row.len() == 9 => row.clone(),
            _ => {
                return Err(field(
                    "intrinsic_coeffs",
                    "must be one row of 9 numbers (K row-major)".to_owned(),
                ));
            }
        };
        let d_rows = file
            .distortion_coeffs
            .ok_or_else(|| missing("distortion_coeffs"))?;
        let d = match d_rows.as_slice() {
            // Five coefficients appear in the authors' in-air file; they used the first four.
            [row] if row.len() == 4 || row.len() == 5 => row.clone(),
            _ => {
                return Err(field(
                    "distortion_coeffs",
                    "must be one row of 4 (or 5) numbers, k1..k4".to_owned(),
                ));
            }
        };
        if let Some(bad) = k.iter().chain(d.iter()).find(|v| !v.is_finite()) {
            return Err(field("intrinsic_coeffs", format!("holds {bad}")));
        }
        let (fx, skew, cx, fy, cy) = (k[0], k[1], k[2], k[4], k[5]);
        if fx <= 0.0 || fy <= 0.0 {
            return Err(field(
                "intrinsic_coeffs",
                format!("has non-positive focal lengths fx = {fx}, fy = {fy}"),
            ));
        }
        let last_row_ok = k[3] == 0.0 && k[6] == 0.0 && k[7] == 0.0 && k[8] == 1.0;
        if !last_row_ok {
            return Err(field(
                "intrinsic_coeffs",
                "is not an upper-triangular K with K[2][2] = 1".to_owned(),
            ));
        }
        if !(0.0..=f64::from(width)).contains(&cx) || !(0.0..=f64::from(height)).contains(&cy) {
            return Err(field(
                "intrinsic_coeffs",
                format!(
                    "puts the principal point ({cx}, {cy}) outside the {width} x {height} image"
                ),
            ));
        }
        Ok(Self {
            width,
            height,
            fx,
            fy,
            cx,
            cy,
            skew,
            k: [d[0], d[1], d[2], d[3]],
        })
    }

    /// Mean focal length `(fx + fy) / 2`, pixels: the image scale near the optical axis.
    #[must_use]
    pub fn focal_px(&self) -> f64 {
        0.5 * (self.fx + self.fy)
    }

    /// Distorted pixel of a point in the camera frame (z along the optical axis), or `None` for
    /// a point at the centre or not in front of the lens (z <= 0).
    #[must_use]
    pub fn project(&self, p_camera: &Vector3<f64>) -> Option<[f64; 2]> {
        if !p_camera.iter().all(|v| v.is_finite()) || p_camera.z <= 0.0 {
            return None;
        }
        let r = p_camera.x.hypot(p_camera.y);
        let theta = r.atan2(p_camera.z);
        let t2 = theta * theta;
        let [k1, k2, k3, k4] = self.k;
        let theta_d = theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))));
        // On the axis θd / r tends to 1 / z.
        let scale = if r > 1e-12 {
            theta_d / r
        } else {
            1.0 / p_camera.z
        };
        let (xd, yd) = (scale * p_camera.x, scale * p_camera.y);
        Some([
            self.fx * xd + self.skew * yd + self.cx,
            self.fy * yd + self.cy,
        ])
    }

    /// True when the pixel lies inside the image.
    #[must_use]
    pub fn contains(&self, px: [f64; 2]) -> bool {
        (0.0..f64::from(self.width)).contains(&px[0])
            && (0.0..f64::from(self.height)).contains(&px[1])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_camera_is_the_tank_calibration() {
        let cam = FisheyeCamera::default_camera();
        assert_eq!((cam.width, cam.height), (1440, 1080));
        assert!((cam.fx - 443.461445).abs() < 1e-9);
        assert!((cam.cy - 536.589714).abs() < 1e-9);
        assert!((cam.k[3] + 0.0016422394287517912).abs() < 1e-15);
    }

    #[test]
    fn in_air_file_uses_first_four_coefficients() {
        let text = include_str!("../cameras/flir_senko_land.yaml");
        let cam = FisheyeCamera::from_yaml_str(text, "land").unwrap();
        assert_eq!(cam.k, [-0.000133, 0.007506, -0.000986, -0.000111]);
    }

    #[test]
    fn optical_axis_projects_to_principal_point() {
        let cam = FisheyeCamera::default_camera();
        let px = cam.project(&Vector3::new(0.0, 0.0, 1.0)).unwrap();
        assert!((px[0] - cam.cx).abs() < 1e-12 && (px[1] - cam.cy).abs() < 1e-12);
        assert!(cam.project(&Vector3::new(0.1, 0.0, -1.0)).is_none());
    }

    #[test]
    fn small_angle_projection_matches_pinhole() {
        let cam = FisheyeCamera::default_camera();
        let px = cam.project(&Vector3::new(0.001, 0.0, 1.0)).unwrap();
        assert!((px[0] - (cam.cx + cam.fx * 0.001)).abs() < 1e-6);
    }

    #[test]
    fn bad_files_name_the_field() {
        let no_k = "image_width: 10\nimage_height: 10\ndistortion_coeffs:\n- [0,0,0,0]\n";
        let e = FisheyeCamera::from_yaml_str(no_k, "f.yaml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("f.yaml") && e.contains("intrinsic_coeffs"),
            "{e}"
        );

        let short_k = "image_width: 10\nimage_height: 10\nintrinsic_coeffs:\n- [1,2,3]\ndistortion_coeffs:\n- [0,0,0,0]\n";
        let e = FisheyeCamera::from_yaml_str(short_k, "f.yaml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("9 numbers"), "{e}");

        let neg_f = "image_width: 10\nimage_height: 10\nintrinsic_coeffs:\n- [-1,0,5,0,1,5,0,0,1]\ndistortion_coeffs:\n- [0,0,0,0]\n";
        let e = FisheyeCamera::from_yaml_str(neg_f, "f.yaml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("focal"), "{e}");

        let e = FisheyeCamera::from_yaml_str("[not, a, map", "f.yaml")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("f.yaml: not a camera calibration"), "{e}");

        let e = FisheyeCamera::from_file(Path::new("/nonexistent/cam.yaml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("/nonexistent/cam.yaml"), "{e}");
    }
}
