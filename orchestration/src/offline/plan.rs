//! `breadcrumb plan`, `breadcrumb check` and `breadcrumb sweep`: Algorithm 2, the plan checker
//! and the paper's Table I.

use std::path::{Path, PathBuf};

use breadcrumb_noise::{Calibration, DEFAULT_REQUIRED_CERTAINTY, DEFAULT_STANDOFF_M, NoiseModel};
use breadcrumb_planner::assemble::{AssembleError, StepUp};
use breadcrumb_planner::certainty::StepCertainty;
use breadcrumb_planner::refine::worst_distance_m;
use breadcrumb_planner::{CheckOptions, CheckReport, Plan, PlanOptions, Planned, Structure};
use clap::Args;
use serde_json::{Value, json};

use crate::failure::Failure;

/// What a plan is made of: the structure, the markers and the radius.
#[derive(Debug, Args)]
pub(crate) struct PlanInput {
    /// The structure: a file in the authors' JSON format, or a generator (`pyramid:30,24,18`,
    /// `box:X,Y,Z`, `wall:L,H`).
    #[arg(long, value_name = "FILE|GENERATOR", required = true)]
    structure: String,
    /// Markers (the file's first M start slots, or M generated ones) [default: the file's
    /// start slots, or 3].
    #[arg(long, value_name = "M", value_parser = clap::value_parser!(u32).range(2..=64))]
    markers: Option<u32>,
    /// Seed of k-means (the first tried).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// k-means seeds tried at most (`--seed`, `--seed + 1`, ...), the best plan kept; a further
    /// seed only while the best so far has a step below the required certainty or P(success)
    /// below 0.99.
    #[arg(long, value_name = "N", default_value_t = 4,
          value_parser = clap::value_parser!(u32).range(1..=64))]
    seeds: u32,
    /// No further seed is started after this many seconds (the first runs on, up to
    /// `--timeout`).
    #[arg(long, value_name = "S", default_value_t = 10.0, value_parser = crate::args::positive)]
    seed_budget: f64,
    /// Planning stops after this many seconds, whatever it has done: the best plan of the seeds
    /// finished by then, or exit 1 if none finished [default: no limit].
    #[arg(long, value_name = "S", value_parser = crate::args::duration_s)]
    timeout: Option<f64>,
    /// Step the markers up after every block of a cluster, as Algorithm 2 is written (default:
    /// as soon as there are blocks to step onto, which keeps them in sight).
    #[arg(long)]
    paper_order: bool,
    /// Refine each cluster's marker destinations by a second-order cone program (clarabel):
    /// the worst distance from a slot to its marker, minimised with the markers kept linked.
    #[arg(long)]
    refine: bool,
}

impl PlanInput {
    fn structure(&self) -> Result<Structure, Failure> {
        let s = Structure::from_arg(&self.structure).map_err(|e| Failure::bad("--structure", e))?;
        let m = self.markers.map_or_else(
            || {
                if s.marker_starts.is_empty() {
                    3
                } else {
                    s.marker_starts.len()
                }
            },
            |m| m as usize,
        );
        s.with_markers(m).map_err(|e| Failure::bad("--markers", e))
    }

    fn plan(
        &self,
        structure: &Structure,
        radius_m: f64,
        judge: &Judge,
    ) -> Result<Planned, Failure> {
        self.try_plan(structure, radius_m, judge)
            .map_err(|e| Failure::Run(e.to_string()))
    }

    /// Plans with every choice scored by `judge`'s noise model, standoff and requirement.
    fn try_plan(
        &self,
        structure: &Structure,
        radius_m: f64,
        judge: &Judge,
    ) -> Result<Planned, AssembleError> {
        let options = PlanOptions {
            refine: self.refine,
            seed: self.seed,
            seeds: self.seeds,
            timeout_s: self.seed_budget,
            deadline: self
                .timeout
                .map(|s| std::time::Instant::now() + std::time::Duration::from_secs_f64(s)),
            progress: Some(report_progress),
            standoff_m: judge.options.standoff_m,
            required_certainty: judge.options.required_certainty,
            step_up: if self.paper_order {
                StepUp::AfterCluster
            } else {
                StepUp::Early
            },
            ..PlanOptions::new(radius_m)
        };
        let cert = StepCertainty::new(
            &judge.model,
            &judge.calibration.camera,
            judge.options,
            structure.cell_size_m,
        );
        breadcrumb_planner::plan_with(structure, options, &cert)
    }
}

/// A line on stderr a second, from the first second on, while a plan takes long: which seed,
/// layer and cluster it is in.
fn report_progress(p: &breadcrumb_planner::PlanProgress) {
    use std::sync::Mutex;
    use std::time::Instant;
    // (when planning started, when the last line was printed)
    static CLOCK: Mutex<Option<(Instant, Instant)>> = Mutex::new(None);
    let mut clock = CLOCK
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let now = Instant::now();
    let (started, last) = *clock.get_or_insert((now, now));
    if now.duration_since(last).as_secs_f64() >= 1.0 {
        *clock = Some((started, now));
        eprintln!(
            "plan: {:.0} s: seed {} ({} finished), layer {} of {}, cluster {} of {}",
            now.duration_since(started).as_secs_f64(),
            p.seed,
            p.seeds_done,
            p.layer,
            p.layers,
            p.cluster,
            p.clusters
        );
    }
}

/// Arguments of `breadcrumb plan`.
#[derive(Debug, Args)]
pub(crate) struct PlanArgs {
    #[command(flatten)]
    input: PlanInput,
    /// Coverage radius r, metres (`breadcrumb coverage-radius` gives it for a certainty).
    #[arg(long, value_name = "R", required = true)]
    radius: f64,
    /// Where to write the plan (`breadcrumb.plan.v1` JSON).
    #[arg(long, value_name = "FILE", required = true)]
    out: PathBuf,
    /// Also draw the plan (SVG): per layer, every block placement and marker move coloured by
    /// its predicted certainty C*, the clusters, the tour, and the five worst steps labelled.
    #[arg(long, value_name = "FILE")]
    svg: Option<PathBuf>,
    /// Refuse a plan with a step below --required-certainty (or infeasible): exit status 1,
    /// the steps named, and no plan file written.
    #[arg(long)]
    strict: bool,
    /// The noise model that checks the plan (the summary's certainties, --strict, the SVG's
    /// colours and --refine's comparison).
    #[command(flatten)]
    judge: JudgeArgs,
}

/// Which noise model judges a plan.
#[derive(Debug, Args)]
pub(crate) struct JudgeArgs {
    /// Noise calibration [default: the shipped calibration of the tank camera at 0.15 px].
    #[arg(long, value_name = "FILE")]
    calibration: Option<PathBuf>,
    /// Camera height above the surface being worked on, metres.
    #[arg(long, value_name = "M", default_value_t = DEFAULT_STANDOFF_M)]
    standoff: f64,
    /// Certainty a step needs (steps below it are counted).
    #[arg(long, value_name = "C", default_value_t = DEFAULT_REQUIRED_CERTAINTY)]
    required_certainty: f64,
}

impl JudgeArgs {
    fn judge(&self) -> Result<Judge, Failure> {
        if !(self.standoff.is_finite() && self.standoff > 0.0) {
            return Err(Failure::bad(
                "--standoff",
                format!("{} must be positive", self.standoff),
            ));
        }
        if !(self.required_certainty > 0.0 && self.required_certainty < 1.0) {
            return Err(Failure::bad(
                "--required-certainty",
                format!(
                    "{} must lie strictly between 0 and 1",
                    self.required_certainty
                ),
            ));
        }
        let (calibration, _) =
            crate::offline::noise::load_calibration(self.calibration.as_deref(), "--calibration")?;
        Ok(Judge {
            model: NoiseModel::new(calibration.predictor()),
            options: CheckOptions::for_calibration(
                &calibration,
                self.standoff,
                self.required_certainty,
            ),
            calibration,
        })
    }
}

struct Judge {
    calibration: Calibration,
    model: NoiseModel<breadcrumb_noise::Calibrated>,
    options: CheckOptions,
}

impl Judge {
    fn check(&self, plan: &Plan) -> Result<CheckReport, Failure> {
        breadcrumb_planner::check(plan, &self.model, &self.calibration.camera, self.options)
            .map_err(|e| Failure::Run(e.to_string()))
    }
}

/// Arguments of `breadcrumb check`.
#[derive(Debug, Args)]
pub(crate) struct CheckArgs {
    /// The plan (`breadcrumb.plan.v1`).
    #[arg(value_name = "PLAN")]
    plan: PathBuf,
    #[command(flatten)]
    judge: JudgeArgs,
    /// Also print every step's certainty, markers counted and markers occluded (`per_step`).
    #[arg(long)]
    per_step: bool,
    /// Also draw the plan (SVG): per layer, every block placement and marker move coloured by
    /// its predicted certainty C*, and the five worst steps labelled.
    #[arg(long, value_name = "FILE")]
    svg: Option<PathBuf>,
}

/// Arguments of `breadcrumb sweep`.
#[derive(Debug, Args)]
pub(crate) struct SweepArgs {
    #[command(flatten)]
    input: PlanInput,
    /// Radii to plan for, metres, comma-separated.
    #[arg(long, value_name = "R,R,...", value_delimiter = ',', required = true)]
    radius: Vec<f64>,
    #[command(flatten)]
    judge: JudgeArgs,
    /// Print JSON `[{"r":..,"p_success":..,"steps":..}, ...]` instead of the markdown table.
    #[arg(long)]
    json: bool,
}

fn check_radius(r: f64) -> Result<f64, Failure> {
    if r.is_finite() && r > 0.0 {
        Ok(r)
    } else {
        Err(Failure::bad("--radius", format!("{r} must be positive")))
    }
}

/// Runs `breadcrumb plan`.
pub(crate) fn run_plan(a: &PlanArgs) -> Result<Value, Failure> {
    let radius = check_radius(a.radius)?;
    crate::files::check_writable(&a.out).map_err(|e| Failure::bad("--out", e))?;
    if let Some(svg) = &a.svg {
        crate::files::check_writable(svg).map_err(|e| Failure::bad("--svg", e))?;
    }
    let judge = a.judge.judge()?;
    let structure = a.input.structure()?;
    let started = std::time::Instant::now();
    let planned = a.input.plan(&structure, radius, &judge)?;
    let seconds = started.elapsed().as_secs_f64();
    let report = judge.check(&planned.plan)?;
    let below = steps_below_required(&planned.plan, &report);
    if a.strict && !below.is_empty() {
        return Err(Failure::Run(refusal(
            &below,
            report.steps,
            report.required_certainty,
        )));
    }
    crate::files::write_atomic(&a.out, &planned.plan.to_json())
        .map_err(|e| Failure::Run(format!("cannot write {}: {e}", a.out.display())))?;
    if let Some(svg) = &a.svg {
        draw(&planned.plan, &report, Some(&planned.layers), svg)?;
    }
    let clusters: usize = planned.layers.iter().map(|l| l.clusters.len()).sum();
    let mut out = json!({
        "out": a.out.display().to_string(),
        "structure": structure.origin,
        "blocks": planned.plan.block_placements(),
        "marker_moves": planned.plan.marker_moves(),
        "steps": planned.plan.actions.len(),
        "layers": planned.layers.len(),
        "clusters": clusters,
        "plan_seconds": seconds,
        "p_success": report.p_success,
        "min_certainty": report.min_certainty,
        "required_certainty": report.required_certainty,
        "steps_below_required": below.iter().map(Below::to_json).collect::<Vec<_>>(),
    });
    if a.input.refine {
        out["refine"] = refine_report(&planned);
    }
    Ok(out)
}

/// A step below the required certainty, or infeasible.
struct Below {
    step: usize,
    action: String,
    certainty: f64,
    /// Why it is infeasible, when it is.
    why: Option<String>,
}

impl Below {
    fn to_json(&self) -> Value {
        let mut v = json!({"step": self.step, "action": self.action, "certainty": self.certainty});
        if let Some(why) = &self.why {
            v["why"] = json!(why);
        }
        v
    }
}

/// The steps of `plan` that `report` finds below its requirement or infeasible, in order.
fn steps_below_required(plan: &Plan, report: &CheckReport) -> Vec<Below> {
    let why = |i: usize| {
        report
            .infeasible_steps
            .iter()
            .find(|f| f.step == i)
            .map(|f| f.why.clone())
    };
    plan.actions
        .iter()
        .zip(&report.per_step)
        .enumerate()
        .filter_map(|(i, (action, s))| {
            let why = why(i);
            // A NaN certainty is below too.
            let met = s
                .certainty
                .partial_cmp(&report.required_certainty)
                .is_some_and(std::cmp::Ordering::is_ge);
            (why.is_some() || !met).then(|| Below {
                step: i,
                action: breadcrumb_planner::plan::describe(action),
                certainty: s.certainty,
                why,
            })
        })
        .collect()
}

/// Why `plan --strict` refuses a plan of `steps` steps: every step below the requirement, on one
/// line.
fn refusal(below: &[Below], steps: usize, required: f64) -> String {
    let named: Vec<String> = below
        .iter()
        .map(|b| {
            let mut s = format!("step {} ({}) C*={}", b.step, b.action, b.certainty);
            if let Some(why) = &b.why {
                s += &format!(" infeasible: {why}");
            }
            s
        })
        .collect();
    format!(
        "--strict: {} of {} steps are below the required certainty {} (the plan was not written): {}",
        below.len(),
        steps,
        required,
        named.join("; ")
    )
}

/// Draws `plan` coloured by the certainties of `report` into `path` (see [`crate::offline::plan_svg`]).
fn draw(
    plan: &Plan,
    report: &CheckReport,
    layers: Option<&[breadcrumb_planner::assemble::LayerPlan]>,
    path: &Path,
) -> Result<(), Failure> {
    let cannot =
        |e: &dyn std::fmt::Display| Failure::Run(format!("cannot draw {}: {e}", path.display()));
    let svg = crate::offline::plan_svg::render(plan, report, layers).map_err(|e| cannot(&e))?;
    crate::files::write_atomic(path, &svg).map_err(|e| cannot(&e))
}

/// What `--refine`'s cone program finds beside the plan, cluster by cluster: the worst distance
/// from a slot to its nearest marker destination for Algorithm 2's farthest-point destinations,
/// the cone program's, and the stations the certainty-scored search chose (the plan's, which
/// the refinement does not change).
fn refine_report(refined: &Planned) -> Value {
    let cell = refined.plan.cell_size;
    let (mut farthest, mut cone, mut stations) = (Vec::new(), Vec::new(), Vec::new());
    let (mut adopted, mut failed, mut refinable) = (0, Vec::new(), 0);
    for (layer, c) in refined
        .layers
        .iter()
        .flat_map(|l| l.clusters.iter().map(move |c| (l.k, c)))
    {
        match &c.refinement {
            Some(Ok(r)) => {
                refinable += 1;
                adopted += usize::from(r.adopted);
                farthest.push(r.worst_before_m);
                cone.push(r.worst_after_m);
                stations.push(worst_distance_m(&c.slots, &c.destinations, cell));
            }
            Some(Err(e)) => {
                refinable += 1;
                failed.push(json!({"layer": layer, "cluster": c.slots[0], "why": e.to_string()}));
            }
            None => {}
        }
    }
    let stats = |w: &[f64]| {
        json!({
            "max": w.iter().copied().fold(0.0, f64::max),
            "mean": w.iter().sum::<f64>() / w.len().max(1) as f64,
        })
    };
    json!({
        "clusters_refinable": refinable,
        "clusters_refined": adopted,
        "clusters_failed": failed,
        "worst_distance_m": {
            "farthest_point": stats(&farthest),
            "refined": stats(&cone),
            "stations": stats(&stations),
        },
        "plan": "unchanged: the station search scores every free rest of the cluster by certainty, the cone program's destinations among them",
    })
}

/// The report as the issue's JSON (plus the counts behind it).
fn report_json(r: &CheckReport) -> Value {
    json!({
        "steps": r.steps,
        "block_placements": r.block_placements,
        "marker_moves": r.marker_moves,
        "p_success": r.p_success,
        "min_certainty": r.min_certainty,
        "steps_with_two_markers_visible": r.steps_with_two_markers_visible,
        "infeasible_steps": r.infeasible_steps,
        "occluded_sightlines": r.occluded_sightlines,
        "steps_below_required": r.steps_below_required,
        "required_certainty": r.required_certainty,
    })
}

/// Runs `breadcrumb check`.
pub(crate) fn run_check(a: &CheckArgs) -> Result<Value, Failure> {
    if let Some(svg) = &a.svg {
        crate::files::check_writable(svg).map_err(|e| Failure::bad("--svg", e))?;
    }
    let plan = Plan::from_file(&a.plan).map_err(|e| Failure::bad("PLAN", e))?;
    let judge = a.judge.judge()?;
    let report = judge.check(&plan)?;
    if let Some(svg) = &a.svg {
        draw(&plan, &report, None, svg)?;
    }
    let mut out = report_json(&report);
    if a.per_step {
        out["per_step"] = json!(report.per_step);
    }
    match report.infeasible_steps.first() {
        None => Ok(out),
        Some(first) => Err(Failure::Report {
            value: out,
            why: format!(
                "{} infeasible steps, so P(success) is 0; the first: step {} ({}): {}",
                report.infeasible_steps.len(),
                first.step,
                first.action,
                first.why
            ),
        }),
    }
}

/// Runs `breadcrumb sweep`: a markdown table (as a JSON string, printed raw) or JSON rows.
pub(crate) fn run_sweep(a: &SweepArgs) -> Result<Value, Failure> {
    let radii: Vec<f64> = a
        .radius
        .iter()
        .map(|&r| check_radius(r))
        .collect::<Result<_, _>>()?;
    let structure = a.input.structure()?;
    let judge = a.judge.judge()?;
    let mut rows = Vec::new();
    for &r in &radii {
        let row = match a.input.try_plan(&structure, r, &judge) {
            Ok(planned) => {
                let rep = judge.check(&planned.plan)?;
                json!({
                    "r": r,
                    "p_success": rep.p_success,
                    "steps": rep.steps,
                    "marker_moves": rep.marker_moves,
                    "min_certainty": rep.min_certainty,
                    "infeasible_steps": rep.infeasible_steps.len(),
                    "occluded_sightlines": rep.occluded_sightlines,
                    "steps_with_two_markers_visible": rep.steps_with_two_markers_visible,
                })
            }
            // No plan at this radius (the markers cannot reach): P(success) 0, no steps.
            Err(
                e @ (AssembleError::Stranded { .. }
                | AssembleError::StartsApart { .. }
                | AssembleError::RadiusBelowCell { .. }),
            ) => json!({"r": r, "p_success": 0.0, "steps": Value::Null, "error": e.to_string()}),
            // Bad input or an internal error: not a row of the table.
            Err(e) => return Err(Failure::Run(e.to_string())),
        };
        rows.push(row);
    }
    if a.json {
        return Ok(Value::Array(rows));
    }
    let mut md = format!(
        "Table I for {} ({} blocks, {} markers; calibration {}, standoff {} m)\n\n",
        structure.origin,
        structure.blocks.len(),
        structure.marker_starts.len(),
        judge.calibration.camera_name,
        judge.options.standoff_m
    );
    md += "| r (m) | P(success) | steps | marker moves | min certainty | infeasible steps | occluded sightlines |\n";
    md += "|---:|---:|---:|---:|---:|---:|---:|\n";
    for row in &rows {
        let f = |k: &str| {
            row.get(k).map_or_else(
                || "-".to_owned(),
                |v| match v {
                    Value::Number(n) => n.as_f64().map_or_else(
                        || n.to_string(),
                        |x| {
                            if x.fract() == 0.0 && k != "r" {
                                format!("{x:.0}")
                            } else {
                                format!("{x:.3}")
                            }
                        },
                    ),
                    Value::Null => "-".to_owned(),
                    other => other.to_string(),
                },
            )
        };
        md += &format!(
            "| {} | {} | {} | {} | {} | {} | {} |\n",
            f("r"),
            f("p_success"),
            f("steps"),
            f("marker_moves"),
            f("min_certainty"),
            f("infeasible_steps"),
            f("occluded_sightlines")
        );
        if let Some(Value::String(e)) = row.get("error") {
            md += &format!("\nr = {}: no plan: {e}\n", f("r"));
        }
    }
    Ok(Value::String(md))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refusal_names_every_step_and_why_on_one_line() {
        let below = [
            Below {
                step: 3,
                action: "place block [1, 2, 0]".to_owned(),
                certainty: 0.5,
                why: None,
            },
            Below {
                step: 7,
                action: "move marker 1 from [0, 0, 0] to [2, 0, 0]".to_owned(),
                certainty: 0.0,
                why: Some("no marker in view".to_owned()),
            },
        ];
        let msg = refusal(&below, 10, 0.92);
        assert_eq!(
            msg,
            "--strict: 2 of 10 steps are below the required certainty 0.92 (the plan was not \
             written): step 3 (place block [1, 2, 0]) C*=0.5; step 7 (move marker 1 from \
             [0, 0, 0] to [2, 0, 0]) C*=0 infeasible: no marker in view"
        );
        assert_eq!(msg.lines().count(), 1);
        assert_eq!(
            below[1].to_json(),
            json!({"step": 7, "action": "move marker 1 from [0, 0, 0] to [2, 0, 0]",
                   "certainty": 0.0, "why": "no marker in view"})
        );
    }
}
