//! `breadcrumb structure`: load, validate and summarize a structure (the planner's input).

use breadcrumb_planner::Structure;
use clap::Args;
use serde_json::{Value, json};

use crate::failure::Failure;

/// Arguments of `breadcrumb structure`.
#[derive(Debug, Args)]
pub(crate) struct StructureArgs {
    /// The structure: a file in the authors' JSON format, or a generator (`pyramid:30,24,18`,
    /// `box:X,Y,Z`, `wall:L,H`).
    #[arg(long, value_name = "FILE|GENERATOR", required = true)]
    structure: String,
    /// Markers the plan will use (the file's first M start slots, or M generated ones).
    #[arg(long, value_name = "M", default_value_t = 3,
          value_parser = clap::value_parser!(u32).range(1..=64))]
    markers: u32,
}

/// Runs `breadcrumb structure`.
pub(crate) fn run(a: &StructureArgs) -> Result<Value, Failure> {
    let structure = Structure::from_arg(&a.structure)
        .and_then(|s| s.with_markers(a.markers as usize))
        .map_err(|e| Failure::bad("--structure", e))?;
    let layers: Vec<Value> = structure
        .layers()
        .iter()
        .map(|(k, slots)| json!({"k": k, "blocks": slots.len()}))
        .collect();
    Ok(json!({
        "structure": structure.origin,
        "cell_size": structure.cell_size_m,
        "blocks": structure.blocks.len(),
        "layers": layers,
        "markers": structure.marker_starts,
    }))
}
