//! Assembly planning (Sec. V of the paper).
//!
//! So far: [`walk`], the hopping gait (the paper's WalkToCoverage) that moves markers until a
//! target is covered, keeping every marker covered by another at pick-up and at put-down; and
//! [`structure`], the structure to build (the authors' files and generators) and its validation.

pub mod cluster;
pub mod structure;
pub mod tour;
pub mod walk;

pub use structure::{Slot, Structure, StructureError};

pub use walk::{
    Coverage, Hop, IsotropicCoverage, Point, QuadraticCoverage, RadiusCoverage, Rest, Walk,
    WalkError, WalkOptions, walk_to_coverage,
};
