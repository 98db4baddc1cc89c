//! The paper's computations, without starting a process: the marker walk, coverage, the noise
//! model and its calibration, structures, plans and their checks.

pub(crate) mod coverage;
pub(crate) mod noise;
pub(crate) mod plan;
pub(crate) mod plan_svg;
pub(crate) mod structure;
pub(crate) mod walk;
