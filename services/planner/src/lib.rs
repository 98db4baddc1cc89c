//! Assembly planning (Sec. V of the paper).
//!
//! - [`structure`]: the structure to build (the authors' files and generators) and its
//!   validation.
//! - [`walk`]: the hopping gait (the paper's WalkToCoverage) that moves markers until a target is
//!   covered, keeping every marker covered by another at pick-up and at put-down.
//! - [`cluster`] and [`tour`]: ClusterUntilRadius (k-means, linfa's algorithm specialised to the plane) and FindTour.
//! - [`assemble`]: Algorithm 2, the layer-by-layer traversal, emitting a [`plan::Plan`].
//! - [`plan`](mod@plan): the plan file `breadcrumb.plan.v1` and the replay that checks its invariants.
//! - [`refine`]: the convex refinement of marker destinations (clarabel SOCP).
//! - [`check`](mod@check): the plan checker: occlusion, fused predicted covariance, P(success).
//! - [`service`]: the planner service's logic: a planning request from the wire validated,
//!   planned and answered (the only module that speaks the wire types of `interfaces`).

pub mod assemble;
pub mod certainty;
pub mod check;
mod choose;
pub mod cluster;
pub mod occlusion;
pub mod plan;
pub mod refine;
pub mod service;
pub mod structure;
pub mod tour;
pub mod walk;

pub use assemble::{
    AssembleError, PlanOptions, PlanProgress, Planned, Prediction, plan, plan_with, predict,
};
pub use check::{CheckOptions, CheckReport, check};
pub use plan::{Action, Plan, PlanError};
pub use structure::{Slot, Structure, StructureError};

pub use walk::{
    Coverage, Hop, IsotropicCoverage, Point, QuadraticCoverage, RadiusCoverage, Rest, Walk,
    WalkError, WalkOptions, walk_to_coverage,
};
