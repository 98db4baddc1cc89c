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

/// `--camera FILE`: the camera calibration (Kannala-Brandt YAML), read and checked while the
/// arguments are parsed; without it, the shipped tank camera. Flatten it into a service's
/// arguments (`#[command(flatten)] camera: CameraArg`).
#[derive(Debug, Clone, clap::Args)]
pub struct CameraArg {
    /// The camera calibration [default: the shipped one of the tank camera].
    #[arg(long = "camera", value_name = "FILE", value_parser = camera_file)]
    pub file: Option<CameraFile>,
}

impl CameraArg {
    /// The camera: the file's, or the shipped one.
    #[must_use]
    pub fn camera(&self) -> breadcrumb_camera_model::FisheyeCamera {
        self.file.as_ref().map_or_else(
            breadcrumb_camera_model::FisheyeCamera::default_camera,
            |f| f.camera.clone(),
        )
    }
}

/// A camera file, read.
#[derive(Debug, Clone)]
pub struct CameraFile {
    /// Where it was read from.
    pub path: std::path::PathBuf,
    /// What it holds.
    pub camera: breadcrumb_camera_model::FisheyeCamera,
}

/// Reads a camera file (the value parser of [`CameraArg`]).
///
/// # Errors
/// Why the file cannot be read or is not a camera.
pub fn camera_file(text: &str) -> Result<CameraFile, String> {
    let path = std::path::PathBuf::from(text);
    let camera =
        breadcrumb_camera_model::FisheyeCamera::from_file(&path).map_err(|e| e.to_string())?;
    Ok(CameraFile { path, camera })
}
