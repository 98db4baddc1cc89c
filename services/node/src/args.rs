//! Argument types every service shares, as clap value parsers: a bad value is refused by clap,
//! one line naming the argument, exit 2.
//!
//! ```
//! #[derive(clap::Parser)]
//! struct Args {
//!     /// α of the certainty, metres.
//!     #[arg(long, default_value_t = 0.02, value_parser = breadcrumb_node::args::positive)]
//!     alpha: f64,
//! }
//! use clap::Parser as _;
//! assert!(Args::try_parse_from(["x", "--alpha", "0.05"]).is_ok());
//! assert!(Args::try_parse_from(["x", "--alpha", "-1"]).is_err());
//! assert!(Args::try_parse_from(["x", "--alpha", "NaN"]).is_err());
//! ```

/// A finite number greater than zero.
///
/// # Errors
/// Why not, for clap to print beside the argument's name.
pub fn positive(text: &str) -> Result<f64, String> {
    let v = finite(text)?;
    if v > 0.0 {
        Ok(v)
    } else {
        Err(format!("{v} is not positive"))
    }
}

/// A finite number at or above zero.
///
/// # Errors
/// Why not.
pub fn non_negative(text: &str) -> Result<f64, String> {
    let v = finite(text)?;
    if v >= 0.0 {
        Ok(v)
    } else {
        Err(format!("{v} is negative"))
    }
}

/// A finite number.
///
/// # Errors
/// Why not.
pub fn finite(text: &str) -> Result<f64, String> {
    let v: f64 = text
        .trim()
        .parse()
        .map_err(|_| format!("{text:?} is not a number"))?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(format!("{text:?} is not finite"))
    }
}

/// A probability strictly between 0 and 1 (a certainty requirement, say).
///
/// # Errors
/// Why not.
pub fn open_unit(text: &str) -> Result<f64, String> {
    let v = finite(text)?;
    if v > 0.0 && v < 1.0 {
        Ok(v)
    } else {
        Err(format!("{v} is not between 0 and 1"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_are_checked_and_named() {
        assert_eq!(positive("1.5"), Ok(1.5));
        assert_eq!(positive(" 2 "), Ok(2.0));
        assert!(positive("0").unwrap_err().contains("not positive"));
        assert!(positive("inf").unwrap_err().contains("not finite"));
        assert!(positive("NaN").unwrap_err().contains("not finite"));
        assert!(positive("abc").unwrap_err().contains("not a number"));
        assert_eq!(non_negative("0"), Ok(0.0));
        assert!(non_negative("-0.1").is_err());
        assert!(open_unit("1").is_err());
        assert_eq!(open_unit("0.92"), Ok(0.92));
    }
}

/// `--camera FILE|NAME` and `--camera-mount X,Y,Z,ROLL,PITCH,YAW`: the camera calibration (ROS
/// `camera_info` YAML, fisheye or `plumb_bob`; or the name of a shipped camera,
/// `flir_senko_tank` or `bluerov2_1080p`), read and checked while the arguments are parsed, and
/// where it sits on the vehicle. Without a file, the shipped tank camera; the mount is the
/// argument's, else the file's `camera_mount`, else the authors' (looking down, at the
/// vehicle's origin). Flatten it into a service's arguments (`#[command(flatten)] camera:
/// CameraArg`); give every service of a graph the same two.
#[derive(Debug, Clone, clap::Args)]
pub struct CameraArg {
    /// The camera calibration: a ROS camera_info YAML file, or a shipped camera's name
    /// (flir_senko_tank, bluerov2_1080p) [default: flir_senko_tank].
    #[arg(long = "camera", value_name = "FILE|NAME", value_parser = camera_file)]
    pub file: Option<CameraFile>,
    /// The camera's mount on the vehicle: its optical frame's position (metres) and fixed-axis
    /// roll, pitch, yaw (degrees) in the body frame (x forward, y left, z up), as a URDF joint
    /// [default: the file's camera_mount, else 0,0,0,180,0,0: looking down, at the origin].
    #[arg(long = "camera-mount", value_name = "X,Y,Z,ROLL,PITCH,YAW", allow_hyphen_values = true,
          value_parser = breadcrumb_camera_model::CameraMount::parse)]
    pub mount: Option<breadcrumb_camera_model::CameraMount>,
}

impl CameraArg {
    /// The camera: the file's, or the shipped one.
    #[must_use]
    pub fn camera(&self) -> breadcrumb_camera_model::Camera {
        self.file
            .as_ref()
            .map_or_else(breadcrumb_camera_model::Camera::default_camera, |f| {
                f.camera.clone()
            })
    }

    /// The mount: the argument's, else the file's, else the authors' downward one.
    #[must_use]
    pub fn mount(&self) -> breadcrumb_camera_model::CameraMount {
        self.mount
            .or_else(|| self.file.as_ref().and_then(|f| f.mount))
            .unwrap_or_default()
    }
}

/// A camera file, read.
#[derive(Debug, Clone)]
pub struct CameraFile {
    /// Where it was read from (a shipped camera's name for one of those).
    pub path: std::path::PathBuf,
    /// What it holds.
    pub camera: breadcrumb_camera_model::Camera,
    /// The mount it gives, if any.
    pub mount: Option<breadcrumb_camera_model::CameraMount>,
}

/// Reads a camera file, or names a shipped camera (the value parser of [`CameraArg`]).
///
/// # Errors
/// Why the file cannot be read or is not a camera.
pub fn camera_file(text: &str) -> Result<CameraFile, String> {
    use breadcrumb_camera_model as cm;
    let path = std::path::PathBuf::from(text);
    let shipped = match text {
        "flir_senko_tank" => Some((cm::DEFAULT_CAMERA_YAML, cm::DEFAULT_CAMERA_NAME)),
        "bluerov2_1080p" => Some((cm::BLUEROV2_CAMERA_YAML, cm::BLUEROV2_CAMERA_NAME)),
        _ => None,
    };
    let (camera, mount) = match shipped {
        Some((yaml, name)) => cm::Camera::with_mount_from_yaml_str(yaml, name),
        None => cm::Camera::with_mount_from_file(&path),
    }
    .map_err(|e| e.to_string())?;
    Ok(CameraFile {
        path,
        camera,
        mount,
    })
}
