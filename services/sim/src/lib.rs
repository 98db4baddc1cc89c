//! The simulated world of breadcrumb and what its camera sees.
//!
//! - [`world`]: the foundation, block columns, markers and the vehicle; conversion to and from
//!   the [`SimWorld`](breadcrumb_interfaces::SimWorld) message.
//! - [`tags`]: marker images from the tag36h11 family's own codes.
//! - [`vehicle`]: the paths the simulated vehicle flies.
//! - [`render`]: the downward fisheye's view, ray cast through the Kannala-Brandt model.

pub mod autopilot;
pub mod control;
pub mod manipulator;
pub mod render;
pub mod service;
pub mod tags;
pub mod truth;
pub mod vehicle;
pub mod world;

pub use render::{RenderError, RenderOptions, RenderStats, Renderer};
pub use world::{Marker, World, WorldError};
