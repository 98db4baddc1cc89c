//! `breadcrumb walk`: the hopping gait on the command line.

use breadcrumb_planner::{
    Coverage, Point, QuadraticCoverage, RadiusCoverage, Rest, WalkError, WalkOptions,
    walk_to_coverage,
};
use clap::{ArgGroup, Args, ValueEnum};
use serde::Serialize;
use serde_json::Value;

use crate::args;
use crate::failure::Failure;

/// Coordinates `X[,Y[,Z]]` as given.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Coords(pub Vec<f64>);

fn coords(s: &str) -> Result<Coords, String> {
    args::coords(s).map(Coords)
}

/// Coverage models for a walk.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum Model {
    /// The paper's 1D example: `Σ(r) = r²`, `C = 1 − Σ`, readings fused in information form.
    Quadratic,
}

/// Arguments of `breadcrumb walk`.
#[derive(Debug, Args)]
#[command(group(ArgGroup::new("coverage").required(true).args(["radius", "model"])))]
pub(crate) struct WalkArgs {
    /// A marker's start position, `X[,Y[,Z]]` metres; repeat for each marker (index = order given).
    #[arg(long = "marker", value_name = "X[,Y[,Z]]", required = true,
          allow_hyphen_values = true, value_parser = coords)]
    markers: Vec<Coords>,
    /// The point to cover, with as many coordinates as the markers.
    #[arg(long, value_name = "X[,Y[,Z]]", allow_hyphen_values = true, value_parser = coords)]
    target: Coords,
    /// Covered when some marker lies within R metres.
    #[arg(long, value_name = "R", allow_hyphen_values = true,
          value_parser = args::length_m)]
    radius: Option<f64>,
    /// A noise model: covered when the fused certainty reaches --threshold.
    #[arg(long, value_enum, requires = "threshold")]
    model: Option<Model>,
    /// Certainty the model must reach, strictly between 0 and 1.
    #[arg(long, value_name = "T", requires = "model", allow_hyphen_values = true,
          value_parser = args::certainty)]
    threshold: Option<f64>,
    /// Give up after this many hops.
    #[arg(
        long,
        value_name = "N",
        default_value_t = 10_000,
        allow_hyphen_values = true,
        value_parser = crate::args::hops
    )]
    max_hops: usize,
}

#[derive(Serialize)]
struct HopOut {
    marker: usize,
    from: Vec<f64>,
    to: Vec<f64>,
}

#[derive(Serialize)]
struct WalkOut {
    hops: Vec<HopOut>,
    covered_by: Vec<usize>,
}

/// Runs `breadcrumb walk`.
pub(crate) fn run(a: &WalkArgs) -> Result<Value, Failure> {
    let dim = a.target.0.len();
    if let Some((i, m)) = a.markers.iter().enumerate().find(|(_, m)| m.0.len() != dim) {
        return Err(Failure::bad(
            "--marker",
            format!(
                "marker {i} has {} coordinates but --target has {dim}",
                m.0.len()
            ),
        ));
    }
    let options = WalkOptions {
        max_hops: a.max_hops,
        ..WalkOptions::default()
    };
    match dim {
        1 => dispatch::<1>(a, options),
        2 => dispatch::<2>(a, options),
        _ => dispatch::<3>(a, options),
    }
}

fn dispatch<const D: usize>(a: &WalkArgs, options: WalkOptions) -> Result<Value, Failure> {
    let point = |c: &Coords| Point::<D>::from_iterator(c.0.iter().copied());
    let markers: Vec<Point<D>> = a.markers.iter().map(point).collect();
    let target = point(&a.target);
    match (a.radius, a.model, a.threshold) {
        (Some(radius), _, _) => walk(&markers, &target, &RadiusCoverage { radius }, options),
        (None, Some(Model::Quadratic), Some(t)) => {
            walk(&markers, &target, &QuadraticCoverage::quadratic(t), options)
        }
        _ => Err(Failure::Usage(
            "give either --radius or --model with --threshold".to_owned(),
        )),
    }
}

fn walk<const D: usize>(
    markers: &[Point<D>],
    target: &Point<D>,
    coverage: &impl Coverage<D>,
    options: WalkOptions,
) -> Result<Value, Failure> {
    let walk = walk_to_coverage(markers, target, coverage, Rest::Anywhere, options).map_err(
        |e| match e {
            WalkError::NonFinite { .. } | WalkError::NoMarkers => Failure::bad("--marker", e),
            WalkError::Stranded { .. } | WalkError::TooManyHops { .. } => {
                Failure::Run(format!("walk: {e}"))
            }
        },
    )?;
    let out = WalkOut {
        hops: walk
            .hops
            .iter()
            .map(|h| HopOut {
                marker: h.marker,
                from: h.from.iter().copied().collect(),
                to: h.to.iter().copied().collect(),
            })
            .collect(),
        covered_by: walk.covered_by,
    };
    Ok(serde_json::to_value(out).expect("plain numbers serialize"))
}
