//! Frames for the detection benchmark: the simulator's render of the tank camera 1 m above the
//! foundation with a chosen number of markers in view.

use breadcrumb_camera_model::{Camera, CameraMount};
use breadcrumb_sim::{RenderOptions, Renderer, World};
use nalgebra::Point3;

/// A 1440 x 1080 mono8 frame (rows of `width` bytes) with `markers` tags in view (1 to 8),
/// the camera 1 m above their centre.
///
/// # Panics
/// Never for `markers` in 1..=8 (the render of a valid world into a buffer of its size).
#[must_use]
pub fn frame_with_markers(markers: u32) -> (Vec<u8>, usize, usize) {
    let camera = Camera::default_camera();
    let (w, h) = (camera.width as usize, camera.height as usize);
    let n = markers.clamp(1, 8);
    let (nx, ny) = if n <= 4 { (n, 1) } else { (4, 2) };
    let mut world = World::marker_field(nx, ny, 2);
    world.markers.truncate(n as usize);
    let (mut cx, mut cy) = (0.0, 0.0);
    for m in &world.markers {
        cx += m.pose.x_m / f64::from(n);
        cy += m.pose.y_m / f64::from(n);
    }
    let mut renderer = Renderer::new(camera, RenderOptions::default());
    let mut out = vec![0u8; w * h];
    renderer
        .render(
            &world,
            &Point3::new(cx, cy, 1.0),
            &CameraMount::downward().vehicle_from_camera,
            0,
            &mut out,
            w,
        )
        .expect("a valid world renders into a buffer of its camera's size");
    (out, w, h)
}
