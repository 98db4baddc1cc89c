//! The drawing of a plan (`breadcrumb plan --svg`, `breadcrumb check --svg`): one panel per
//! layer, every step coloured by its predicted certainty `C*` on one shared scale.
//!
//! The SVG is written by hand rather than with plotters, so that every drawn step carries what
//! a program needs to read it back: each block placement (its slot square) and each marker move
//! (the arrow from → to) is one element with `data-step` (its index in the plan's actions),
//! `data-kind` (`place_block` or `move_marker`) and `data-certainty` (its `C*`, written so that
//! it parses back to the same `f64`). The colour is the loss `1 - C*` on a log scale, clamped to
//! [`LOSS_MIN`] .. [`LOSS_MAX`]: green is certain, red is lossy; the legend (`class="legend"`)
//! shows the scale. The [`WORST`] steps of lowest `C*` (ties: the earlier step first) are drawn
//! with a heavier stroke (`data-worst`, their rank from 1) and labelled
//! `#step C*=…` (`class="worst-label"`, `data-label-step`).
//!
//! With the planner's own account of the plan ([`LayerPlan`]), each layer's slots are outlined
//! by cluster, and the tour through the cluster centres and the markers' destinations are drawn;
//! from a plan file alone (`check --svg`) the layers are the slots' levels and each marker move
//! is drawn on the layer of the next block placed after it.

use std::collections::HashMap;
use std::fmt::Write as _;

use breadcrumb_planner::assemble::LayerPlan;
use breadcrumb_planner::cluster::slot_centre_m;
use breadcrumb_planner::plan::describe;
use breadcrumb_planner::{Action, CheckReport, Plan, Slot};

/// Loss `1 - C*` at the certain (green) end of the scale; smaller losses are drawn as it.
pub(crate) const LOSS_MIN: f64 = 1e-8;
/// Loss `1 - C*` at the lossy (red) end of the scale; larger losses are drawn as it.
pub(crate) const LOSS_MAX: f64 = 1e-1;
/// How many of the lowest-certainty steps are labelled.
pub(crate) const WORST: usize = 5;

/// Side of a layer's panel, pixels.
const PANEL: f64 = 420.0;
/// Height of the header (two lines of text), pixels.
const HEADER: f64 = 48.0;
/// Height of the legend below the panels, pixels.
const LEGEND: f64 = 110.0;
/// Narrowest drawing, pixels (the legend's text needs it).
const MIN_WIDTH: f64 = 820.0;
/// Inside a panel: the plot's left, top and bottom margins (tick labels, caption).
const PLOT_LEFT: f64 = 44.0;
const PLOT_TOP: f64 = 26.0;
const PLOT_BOTTOM: f64 = 30.0;

/// The casing under a marker move's arrow, and how much wider than the arrow it is, pixels.
const CASING: &str = "#ffffff";
const CASING_WIDTH: f64 = 2.4;

/// The colour scale: `t` = 0 (loss [`LOSS_MIN`]) to 1 (loss [`LOSS_MAX`]).
const STOPS: [(f64, [u8; 3]); 5] = [
    (0.0, [0, 104, 55]),
    (0.25, [102, 189, 99]),
    (0.5, [226, 196, 32]),
    (0.75, [244, 109, 67]),
    (1.0, [200, 16, 30]),
];

/// Outline colours of the clusters: blues, purples and browns, apart from the fill's greens and
/// reds.
const CLUSTER_STROKES: [&str; 8] = [
    "#1f77b4", "#9467bd", "#8c564b", "#17becf", "#393b79", "#7b4173", "#e377c2", "#636363",
];

/// Where `1 - c` falls on the colour scale, 0 ..= 1.
fn scale_position(c: f64) -> f64 {
    let loss = (1.0 - c).clamp(LOSS_MIN, LOSS_MAX);
    // NaN (no certainty) is drawn as the worst.
    if loss.is_nan() {
        return 1.0;
    }
    (loss.log10() - LOSS_MIN.log10()) / (LOSS_MAX.log10() - LOSS_MIN.log10())
}

/// The colour of `t` on the scale, `#rrggbb`.
fn scale_colour(t: f64) -> String {
    let t = t.clamp(0.0, 1.0);
    let n = STOPS
        .windows(2)
        .position(|w| t <= w[1].0)
        .unwrap_or(STOPS.len() - 2);
    let ((t0, a), (t1, b)) = (STOPS[n], STOPS[n + 1]);
    let f = (t - t0) / (t1 - t0);
    let mix = |i: usize| {
        let v = f64::from(a[i]) + f * (f64::from(b[i]) - f64::from(a[i]));
        // In 0 ..= 255 by construction.
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        let v = v.round().clamp(0.0, 255.0) as u8;
        v
    };
    format!("#{:02x}{:02x}{:02x}", mix(0), mix(1), mix(2))
}

/// The colour of a step of certainty `c`.
fn certainty_colour(c: f64) -> String {
    scale_colour(scale_position(c))
}

/// `C*` with enough digits to show its loss: four decimals, more the closer it is to 1.
pub(crate) fn fmt_certainty(c: f64) -> String {
    if c >= 1.0 {
        return format!("{c}");
    }
    let loss = 1.0 - c;
    let digits = if loss > 0.0 && loss.is_finite() {
        // A small integer: -log10 of a loss in (0, 1].
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        let d = ((-loss.log10()).floor().clamp(0.0, 14.0) as usize) + 2;
        d.clamp(4, 14)
    } else {
        4
    };
    format!("{c:.digits$}")
}

/// Text and attribute values, escaped for XML.
fn esc(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for ch in s.chars() {
        match ch {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            c => out.push(c),
        }
    }
    out
}

/// A tick label: at most two decimals, no trailing zeros.
fn fmt_tick(v: f64) -> String {
    let s = format!("{v:.2}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".to_owned()
    } else {
        s.to_owned()
    }
}

/// A round tick spacing (1, 2 or 5 times a power of ten) giving about five ticks over `span`.
fn tick_step(span: f64) -> f64 {
    let raw = span / 5.0;
    let p = 10f64.powf(raw.log10().floor());
    let f = raw / p;
    let m = if f < 1.5 {
        1.0
    } else if f < 3.5 {
        2.0
    } else if f < 7.5 {
        5.0
    } else {
        10.0
    };
    m * p
}

/// The panels: the layers' levels `k`, and the panel each action is drawn on.
fn panels(plan: &Plan, layers: Option<&[LayerPlan]>) -> (Vec<i32>, Vec<usize>) {
    let mut ks: Vec<i32> = match layers {
        Some(layers) if !layers.is_empty() => layers.iter().map(|l| l.k).collect(),
        _ => {
            let mut ks: Vec<i32> = plan.slots.iter().map(|s| s[2]).collect();
            ks.sort_unstable();
            ks.dedup();
            ks
        }
    };
    if ks.is_empty() {
        ks.push(0);
    }
    let panel_of_k = |k: i32| ks.iter().position(|&x| x == k);
    let mut of_action: Vec<Option<usize>> = vec![None; plan.actions.len()];
    if let Some(layers) = layers {
        for (p, layer) in layers.iter().enumerate() {
            for c in &layer.clusters {
                for i in c.actions.clone() {
                    if let Some(slot) = of_action.get_mut(i) {
                        *slot = Some(p);
                    }
                }
            }
        }
    }
    // The rest (all of them, from a plan file alone): a block on its level's panel, a marker
    // move on the panel of the next block placed after it (the block it prepares), else of the
    // last one placed.
    let mut next: Option<usize> = None;
    let mut fallback = vec![0; plan.actions.len()];
    for (i, a) in plan.actions.iter().enumerate().rev() {
        if let Action::PlaceBlock { slot } = a {
            next = panel_of_k(slot[2]).or(next);
        }
        fallback[i] = next.unwrap_or(usize::MAX);
    }
    let mut last = 0;
    for (i, f) in fallback.iter_mut().enumerate() {
        if *f == usize::MAX {
            *f = last;
        } else if matches!(plan.actions[i], Action::PlaceBlock { .. }) {
            last = *f;
        }
    }
    let of_action = of_action
        .iter()
        .zip(fallback)
        .map(|(p, f)| p.unwrap_or(f))
        .collect();
    (ks, of_action)
}

/// World (metres) to pixels of one panel.
#[derive(Clone, Copy)]
struct Frame {
    /// The plot's top-left corner, pixels.
    origin: [f64; 2],
    /// Its side, pixels.
    side: f64,
    /// The world's lower-left corner shown, metres.
    lo: [f64; 2],
    /// Pixels per metre.
    scale: f64,
}

impl Frame {
    fn x(&self, x: f64) -> f64 {
        self.origin[0] + (x - self.lo[0]) * self.scale
    }
    fn y(&self, y: f64) -> f64 {
        self.origin[1] + self.side - (y - self.lo[1]) * self.scale
    }
    fn point(&self, p: [f64; 2]) -> [f64; 2] {
        [self.x(p[0]), self.y(p[1])]
    }
}

/// What is known of a step for drawing it.
struct Step<'a> {
    index: usize,
    action: &'a Action,
    certainty: f64,
    /// Rank among the worst, from 1.
    worst: Option<usize>,
    infeasible: Option<&'a str>,
}

impl Step<'_> {
    fn attributes(&self) -> String {
        let kind = match self.action {
            Action::PlaceBlock { .. } => "place_block",
            Action::MoveMarker { .. } => "move_marker",
        };
        let mut a = format!(
            r#"data-step="{}" data-kind="{kind}" data-certainty="{}""#,
            self.index, self.certainty
        );
        if let Some(rank) = self.worst {
            let _ = write!(a, r#" data-worst="{rank}""#);
        }
        if self.infeasible.is_some() {
            a.push_str(r#" data-infeasible="true""#);
        }
        a
    }

    fn title(&self) -> String {
        let mut t = format!(
            "#{} {}: C*={} (loss {:.2e})",
            self.index,
            describe(self.action),
            self.certainty,
            1.0 - self.certainty
        );
        if let Some(why) = self.infeasible {
            let _ = write!(t, "; infeasible: {why}");
        }
        format!("<title>{}</title>", esc(&t))
    }

    fn label(&self) -> String {
        let mut l = format!("#{} C*={}", self.index, fmt_certainty(self.certainty));
        if self.infeasible.is_some() {
            l.push_str(" (infeasible)");
        }
        l
    }
}

/// The steps of lowest certainty, worst first (ties: the earlier step first).
pub(crate) fn worst_steps(certainties: &[f64], n: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..certainties.len()).collect();
    order.sort_by(|&a, &b| {
        certainties[a]
            .total_cmp(&certainties[b])
            .then_with(|| a.cmp(&b))
    });
    order.truncate(n);
    order
}

/// Draws `plan` with the certainties `report` predicted for its steps; `layers`, when the
/// planner's account of the plan is at hand, adds the clusters and the tours.
///
/// # Errors
/// When `report` is not of `plan` (another number of steps).
pub(crate) fn render(
    plan: &Plan,
    report: &CheckReport,
    layers: Option<&[LayerPlan]>,
) -> Result<String, String> {
    if report.per_step.len() != plan.actions.len() {
        return Err(format!(
            "the check has {} steps, the plan {} actions",
            report.per_step.len(),
            plan.actions.len()
        ));
    }
    let certainties: Vec<f64> = report.per_step.iter().map(|s| s.certainty).collect();
    let worst = worst_steps(&certainties, WORST);
    let infeasible: HashMap<usize, &str> = report
        .infeasible_steps
        .iter()
        .map(|i| (i.step, i.why.as_str()))
        .collect();
    let steps: Vec<Step<'_>> = plan
        .actions
        .iter()
        .enumerate()
        .map(|(index, action)| Step {
            index,
            action,
            certainty: certainties[index],
            worst: worst.iter().position(|&w| w == index).map(|r| r + 1),
            infeasible: infeasible.get(&index).copied(),
        })
        .collect();

    let cell = plan.cell_size;
    let (ks, panel_of) = panels(plan, layers);
    let cols = ks.len().clamp(1, 3);
    let rows = ks.len().div_ceil(cols);
    #[allow(clippy::cast_precision_loss)]
    let (colsf, rowsf) = (cols as f64, rows as f64);
    let width = (PANEL * colsf).max(MIN_WIDTH);
    let height = HEADER + PANEL * rowsf + LEGEND;

    // One extent for every panel: the slots, the markers' starts and every move's ends.
    let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
    let mut extend = |s: &Slot| {
        for a in 0..2 {
            lo[a] = lo[a].min(f64::from(s[a]) * cell);
            hi[a] = hi[a].max(f64::from(s[a] + 1) * cell);
        }
    };
    plan.slots.iter().for_each(&mut extend);
    plan.markers.iter().for_each(|m| extend(&m.slot));
    for a in &plan.actions {
        if let Action::MoveMarker { from, to, .. } = a {
            extend(from);
            extend(to);
        }
    }
    if lo[0] > hi[0] {
        (lo, hi) = ([0.0; 2], [cell; 2]);
    }
    let pad = 2.0 * cell;
    let span = (hi[0] - lo[0]).max(hi[1] - lo[1]) + 2.0 * pad;
    let side = PANEL - PLOT_TOP - PLOT_BOTTOM;
    let world_lo = [
        (lo[0] + hi[0]) / 2.0 - span / 2.0,
        (lo[1] + hi[1]) / 2.0 - span / 2.0,
    ];

    let mut svg = String::new();
    let _ = writeln!(
        svg,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{width:.0}" height="{height:.0}" viewBox="0 0 {width:.0} {height:.0}" font-family="sans-serif">"#
    );
    let _ = writeln!(
        svg,
        r#"<rect x="0" y="0" width="{width:.0}" height="{height:.0}" fill="white"/>"#
    );
    // Header.
    let _ = writeln!(
        svg,
        r#"<text class="header" x="10" y="19" font-size="14">{}</text>"#,
        esc(&format!(
            "{} steps ({} block placements, {} marker moves) in {} layers; P(success) = {:.6}, min C* = {}",
            plan.actions.len(),
            plan.block_placements(),
            plan.marker_moves(),
            ks.len(),
            report.p_success,
            fmt_certainty(report.min_certainty)
        ))
    );
    let _ = writeln!(
        svg,
        r#"<text class="header" x="10" y="38" font-size="12">{}</text>"#,
        esc(&format!(
            "required C* = {}: {} steps below it, {} infeasible; cell {} m, coverage radius {} m",
            report.required_certainty,
            report.steps_below_required,
            report.infeasible_steps.len(),
            cell,
            plan.coverage_radius
        ))
    );

    let mut labels = Vec::new();
    for (p, &k) in ks.iter().enumerate() {
        #[allow(clippy::cast_precision_loss)]
        let (col, row) = ((p % cols) as f64, (p / cols) as f64);
        let (px, py) = (col * PANEL, HEADER + row * PANEL);
        let frame = Frame {
            origin: [px + PLOT_LEFT, py + PLOT_TOP],
            side,
            lo: world_lo,
            scale: side / span,
        };
        let layer = layers.and_then(|l| l.get(p)).filter(|l| l.k == k);
        draw_panel(
            &mut svg,
            &frame,
            p,
            k,
            plan,
            layer,
            &steps,
            &panel_of,
            &mut labels,
        );
    }
    draw_labels(&mut svg, &labels, width, height);
    draw_legend(
        &mut svg,
        HEADER + PANEL * rowsf,
        width,
        report.required_certainty,
        layers.is_some(),
    );
    svg.push_str("</svg>\n");
    Ok(svg)
}

/// A worst step's label: where it points, the text, its step and certainty.
struct Label {
    at: [f64; 2],
    text: String,
    step: usize,
    certainty: f64,
    rank: usize,
}

#[allow(clippy::too_many_arguments)]
fn draw_panel(
    svg: &mut String,
    frame: &Frame,
    p: usize,
    k: i32,
    plan: &Plan,
    layer: Option<&LayerPlan>,
    steps: &[Step<'_>],
    panel_of: &[usize],
    labels: &mut Vec<Label>,
) {
    let cell = plan.cell_size;
    let cpx = cell * frame.scale;
    let [ox, oy] = frame.origin;
    let side = frame.side;
    let caption = match layer {
        Some(l) => format!("layer {k} ({} clusters)", l.clusters.len()),
        None => format!(
            "layer {k} ({} slots)",
            plan.slots.iter().filter(|s| s[2] == k).count()
        ),
    };
    let _ = writeln!(svg, r#"<g class="panel" data-layer="{k}">"#);
    let _ = writeln!(
        svg,
        r#"<text x="{:.2}" y="{:.2}" font-size="15" text-anchor="middle">{}</text>"#,
        ox + side / 2.0,
        oy - 8.0,
        esc(&caption)
    );
    let _ = writeln!(
        svg,
        r##"<rect class="frame" x="{ox:.2}" y="{oy:.2}" width="{side:.2}" height="{side:.2}" fill="none" stroke="#999" stroke-width="1"/>"##
    );
    // Ticks in metres.
    let span = side / frame.scale;
    let step = tick_step(span);
    let mut axis = String::new();
    for a in 0..2 {
        let first = (frame.lo[a] / step).ceil();
        let mut n = 0.0;
        loop {
            let v = (first + n) * step;
            n += 1.0;
            if v > frame.lo[a] + span + 1e-9 {
                break;
            }
            if a == 0 {
                let x = frame.x(v);
                let _ = write!(
                    axis,
                    r##"<line x1="{x:.2}" y1="{:.2}" x2="{x:.2}" y2="{:.2}" stroke="#999"/><text x="{x:.2}" y="{:.2}" font-size="10" text-anchor="middle">{}</text>"##,
                    oy + side,
                    oy + side + 4.0,
                    oy + side + 15.0,
                    fmt_tick(v)
                );
            } else {
                let y = frame.y(v);
                let _ = write!(
                    axis,
                    r##"<line x1="{:.2}" y1="{y:.2}" x2="{ox:.2}" y2="{y:.2}" stroke="#999"/><text x="{:.2}" y="{:.2}" font-size="10" text-anchor="end">{}</text>"##,
                    ox - 4.0,
                    ox - 6.0,
                    y + 3.5,
                    fmt_tick(v)
                );
            }
        }
    }
    let _ = writeln!(svg, r#"<g class="axes">{axis}</g>"#);
    let _ = writeln!(
        svg,
        r#"<text x="{:.2}" y="{:.2}" font-size="10" text-anchor="middle">x (m)</text>"#,
        ox + side / 2.0,
        oy + side + 27.0
    );
    let _ = writeln!(
        svg,
        r#"<text x="{:.2}" y="{:.2}" font-size="10" text-anchor="middle" transform="rotate(-90 {:.2} {:.2})">y (m)</text>"#,
        ox - 34.0,
        oy + side / 2.0,
        ox - 34.0,
        oy + side / 2.0
    );

    // The cluster of each slot, for the outlines.
    let cluster_of: HashMap<Slot, usize> = layer
        .map(|l| {
            l.clusters
                .iter()
                .enumerate()
                .flat_map(|(ci, c)| c.slots.iter().map(move |&s| (s, ci)))
                .collect()
        })
        .unwrap_or_default();
    let placed: std::collections::HashSet<Slot> = plan
        .actions
        .iter()
        .filter_map(|a| match a {
            Action::PlaceBlock { slot } => Some(*slot),
            Action::MoveMarker { .. } => None,
        })
        .collect();
    let inset = 0.06 * cpx;
    let square = |s: Slot| {
        let c = frame.point(slot_centre_m(s, cell));
        [
            c[0] - cpx / 2.0 + inset,
            c[1] - cpx / 2.0 + inset,
            cpx - 2.0 * inset,
        ]
    };
    // Slots of the layer that no action fills (a plan file may leave some).
    for s in plan
        .slots
        .iter()
        .filter(|s| s[2] == k && !placed.contains(*s))
    {
        let [x, y, w] = square(*s);
        let _ = writeln!(
            svg,
            r##"<rect class="slot-unplaced" x="{x:.2}" y="{y:.2}" width="{w:.2}" height="{w:.2}" fill="none" stroke="#999" stroke-dasharray="3 2"/>"##
        );
    }
    // Block placements: the slot square, filled by C*.
    let _ = writeln!(svg, r#"<g class="placements">"#);
    for st in steps.iter().filter(|st| panel_of[st.index] == p) {
        let Action::PlaceBlock { slot } = st.action else {
            continue;
        };
        let [x, y, w] = square(*slot);
        let (stroke, width) = match (st.worst, cluster_of.get(slot)) {
            (Some(_), _) => ("#000000", 3.0),
            (None, Some(&ci)) => (CLUSTER_STROKES[ci % CLUSTER_STROKES.len()], 1.6),
            (None, None) => ("#444444", 0.8),
        };
        let _ = writeln!(
            svg,
            r#"<rect class="step place" {} x="{x:.2}" y="{y:.2}" width="{w:.2}" height="{w:.2}" fill="{}" stroke="{stroke}" stroke-width="{width}">{}</rect>"#,
            st.attributes(),
            certainty_colour(st.certainty),
            st.title()
        );
        if let Some(rank) = st.worst {
            labels.push(Label {
                at: [x + w, y + w / 2.0],
                text: st.label(),
                step: st.index,
                certainty: st.certainty,
                rank,
            });
        }
    }
    let _ = writeln!(svg, "</g>");
    // The tour through the cluster centres, and the markers' destinations.
    if let Some(layer) = layer {
        let points: Vec<String> = layer
            .clusters
            .iter()
            .map(|c| {
                let [x, y] = frame.point(c.centre_m);
                format!("{x:.2},{y:.2}")
            })
            .collect();
        let _ = writeln!(
            svg,
            r##"<polyline class="tour" points="{}" fill="none" stroke="#000" stroke-width="1.5" stroke-opacity="0.75"/>"##,
            points.join(" ")
        );
        let _ = writeln!(svg, r#"<g class="destinations">"#);
        for d in layer.clusters.iter().flat_map(|c| &c.destinations) {
            let [x, y] = frame.point(slot_centre_m(*d, cell));
            let _ = writeln!(
                svg,
                r##"<circle cx="{x:.2}" cy="{y:.2}" r="2.5" fill="#000"/>"##
            );
        }
        let _ = writeln!(svg, "</g>");
    }
    // Marker moves: an arrow from → to (a ring where a marker steps straight up or down).
    let _ = writeln!(svg, r#"<g class="moves">"#);
    for st in steps.iter().filter(|st| panel_of[st.index] == p) {
        let Action::MoveMarker { from, to, .. } = st.action else {
            continue;
        };
        let colour = certainty_colour(st.certainty);
        let width: f64 = if st.worst.is_some() { 3.5 } else { 1.4 };
        let a = frame.point(slot_centre_m(*from, cell));
        let b = frame.point(slot_centre_m(*to, cell));
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len = dx.hypot(dy);
        let mut shape = String::new();
        // Where a label points: beside the ring, or the middle of the arrow.
        let at = if len < 1e-6 {
            let r = (0.3 * cpx).max(3.0);
            let up = to[2] >= from[2];
            let tip = if up { a[1] - r - 4.0 } else { a[1] + r + 4.0 };
            let base = if up { a[1] - r + 1.0 } else { a[1] + r - 1.0 };
            let head = format!(
                "{:.2},{tip:.2} {:.2},{base:.2} {:.2},{base:.2}",
                a[0],
                a[0] - 3.5,
                a[0] + 3.5
            );
            let _ = write!(
                shape,
                r#"<circle cx="{:.2}" cy="{:.2}" r="{r:.2}" fill="none" stroke="{CASING}" stroke-width="{:.2}"/><polygon points="{head}" fill="{CASING}" stroke="{CASING}" stroke-width="{CASING_WIDTH}" stroke-linejoin="round"/><circle cx="{:.2}" cy="{:.2}" r="{r:.2}" fill="none" stroke="{colour}" stroke-width="{width}"/><polygon points="{head}" fill="{colour}"/>"#,
                a[0],
                a[1],
                width + CASING_WIDTH,
                a[0],
                a[1],
            );
            [a[0] + r, a[1]]
        } else {
            let head = (3.0 * width + 3.0).min(len * 0.5);
            let half = head * 0.45;
            let (ux, uy) = (dx / len, dy / len);
            let base = [b[0] - ux * head, b[1] - uy * head];
            let line = format!(
                r#"x1="{:.2}" y1="{:.2}" x2="{:.2}" y2="{:.2}""#,
                a[0], a[1], base[0], base[1]
            );
            let head = format!(
                "{:.2},{:.2} {:.2},{:.2} {:.2},{:.2}",
                b[0],
                b[1],
                base[0] - uy * half,
                base[1] + ux * half,
                base[0] + uy * half,
                base[1] - ux * half,
            );
            // A white casing first, so that the arrow shows on a square of its own colour.
            let _ = write!(
                shape,
                r#"<line {line} stroke="{CASING}" stroke-width="{:.2}" stroke-linecap="round"/><polygon points="{head}" fill="{CASING}" stroke="{CASING}" stroke-width="{CASING_WIDTH}" stroke-linejoin="round"/><line {line} stroke="{colour}" stroke-width="{width}" stroke-linecap="round"/><polygon points="{head}" fill="{colour}"/>"#,
                width + CASING_WIDTH,
            );
            [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0]
        };
        let _ = writeln!(
            svg,
            r#"<g class="step move" {}>{}{shape}</g>"#,
            st.attributes(),
            st.title()
        );
        if let Some(rank) = st.worst {
            labels.push(Label {
                at,
                text: st.label(),
                step: st.index,
                certainty: st.certainty,
                rank,
            });
        }
    }
    let _ = writeln!(svg, "</g>");
    let _ = writeln!(svg, "</g>");
}

/// The worst steps' labels, on top of everything, nudged apart where they would overlap.
fn draw_labels(svg: &mut String, labels: &[Label], width: f64, height: f64) {
    const SIZE: f64 = 11.0;
    let mut boxes: Vec<[f64; 4]> = Vec::new();
    let _ = writeln!(svg, r#"<g class="worst-labels">"#);
    let mut sorted: Vec<&Label> = labels.iter().collect();
    sorted.sort_by_key(|l| l.rank);
    for l in sorted {
        // Plotters' estimate of sans-serif text: about 0.6 em a character.
        #[allow(clippy::cast_precision_loss)]
        let w = l.text.chars().count() as f64 * SIZE * 0.6;
        let x = (l.at[0] + 10.0).min(width - w - 4.0).max(2.0);
        let overlaps = |y: f64| {
            boxes
                .iter()
                .any(|b| x < b[0] + b[2] && b[0] < x + w && y - SIZE < b[1] && b[1] - SIZE < y)
        };
        // Above and to the right of the element, else alternately lower and higher.
        let base = l.at[1] - 6.0;
        let y = (0..24)
            .map(|n| {
                let n = f64::from(n);
                let d = (n / 2.0).ceil() * (SIZE + 2.0);
                if n % 2.0 == 0.0 { base - d } else { base + d }
            })
            .map(|y| y.clamp(SIZE + 2.0, height - 4.0))
            .find(|&y| !overlaps(y))
            .unwrap_or(base);
        let _ = writeln!(
            svg,
            r##"<line class="worst-leader" x1="{:.2}" y1="{:.2}" x2="{:.2}" y2="{:.2}" stroke="#000" stroke-width="0.8"/>"##,
            l.at[0],
            l.at[1],
            x - 1.0,
            y - SIZE * 0.35
        );
        boxes.push([x, y, w, 0.0]);
        let _ = writeln!(
            svg,
            r##"<text class="worst-label" data-label-step="{}" data-certainty="{}" data-rank="{}" x="{x:.2}" y="{y:.2}" font-size="{SIZE}" font-weight="bold" fill="#000" stroke="#fff" stroke-width="3" paint-order="stroke">{}</text>"##,
            l.step,
            l.certainty,
            l.rank,
            esc(&l.text)
        );
    }
    let _ = writeln!(svg, "</g>");
}

/// The colour bar of the loss `1 - C*`, its decades, and the requirement on it.
fn draw_legend(svg: &mut String, top: f64, width: f64, required: f64, clusters: bool) {
    let x0: f64 = 60.0;
    let bar_w = (width - 2.0 * x0).min(700.0);
    let y0 = top + 28.0;
    let bar_h = 14.0;
    let _ = writeln!(svg, r#"<g class="legend" id="legend">"#);
    let _ = writeln!(
        svg,
        r#"<text class="legend-title" x="{x0}" y="{:.2}" font-size="12">{}</text>"#,
        top + 20.0,
        esc(&format!(
            "Colour: the step's loss 1 \u{2212} C*, log scale from {LOSS_MIN:.0e} (green, certain) to {LOSS_MAX:.0e} (red, lossy), clamped at both ends"
        ))
    );
    let _ = write!(
        svg,
        r#"<defs><linearGradient id="loss-scale" x1="0" y1="0" x2="1" y2="0">"#
    );
    for (t, _) in STOPS {
        let _ = write!(
            svg,
            r#"<stop offset="{t}" stop-color="{}"/>"#,
            scale_colour(t)
        );
    }
    let _ = writeln!(svg, "</linearGradient></defs>");
    let _ = writeln!(
        svg,
        r##"<rect class="colour-bar" x="{x0}" y="{y0:.2}" width="{bar_w:.2}" height="{bar_h}" fill="url(#loss-scale)" stroke="#444" stroke-width="0.8"/>"##
    );
    let decades = LOSS_MAX.log10() - LOSS_MIN.log10();
    #[allow(clippy::cast_possible_truncation)]
    let (first, last) = (
        LOSS_MIN.log10().round() as i32,
        LOSS_MAX.log10().round() as i32,
    );
    for e in first..=last {
        let x = x0 + bar_w * (f64::from(e) - f64::from(first)) / decades;
        let _ = writeln!(
            svg,
            r##"<line x1="{x:.2}" y1="{:.2}" x2="{x:.2}" y2="{:.2}" stroke="#444"/><text x="{x:.2}" y="{:.2}" font-size="10" text-anchor="middle">1e{e}</text>"##,
            y0 + bar_h,
            y0 + bar_h + 4.0,
            y0 + bar_h + 15.0
        );
    }
    let req_loss = 1.0 - required;
    if (LOSS_MIN..=LOSS_MAX).contains(&req_loss) {
        let x = x0 + bar_w * scale_position(required);
        let _ = writeln!(
            svg,
            r##"<line class="required" x1="{x:.2}" y1="{:.2}" x2="{x:.2}" y2="{:.2}" stroke="#000" stroke-width="2"/><text x="{x:.2}" y="{:.2}" font-size="10" text-anchor="end">{}</text>"##,
            y0 - 3.0,
            y0 + bar_h + 3.0,
            y0 + bar_h + 28.0,
            esc(&format!("required C* = {required}"))
        );
    }
    let mut key = format!(
        "Squares: block placements; arrows: marker moves (a ring: a marker stepping straight up or down). Bold, labelled #step: the {WORST} lowest C*."
    );
    if clusters {
        key.push_str(" Outline colour: cluster; black line: the tour; dots: marker destinations.");
    }
    let _ = writeln!(
        svg,
        r#"<text x="{x0}" y="{:.2}" font-size="11">{}</text>"#,
        y0 + bar_h + 44.0,
        esc(&key)
    );
    let _ = writeln!(svg, "</g>");
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scale_runs_green_to_red_and_clamps() {
        assert_eq!(scale_position(1.0), 0.0);
        assert_eq!(scale_position(1.0 - 1e-12), 0.0);
        assert!((scale_position(1.0 - 1e-8)).abs() < 1e-9);
        assert!((scale_position(0.9) - 1.0).abs() < 1e-9);
        assert_eq!(scale_position(0.0), 1.0);
        assert!((scale_position(1.0 - 1e-4) - 4.0 / 7.0).abs() < 1e-9);
        assert_eq!(scale_colour(0.0), "#006837");
        assert_eq!(scale_colour(1.0), "#c8101e");
    }

    #[test]
    fn certainty_shows_its_loss() {
        assert_eq!(fmt_certainty(0.931_712), "0.9317");
        assert_eq!(fmt_certainty(0.999_993_54), "0.9999935");
        assert_eq!(fmt_certainty(1.0), "1");
        assert_eq!(fmt_certainty(0.0), "0.0000");
    }

    #[test]
    fn worst_steps_break_ties_by_index() {
        assert_eq!(worst_steps(&[1.0, 0.5, 0.9, 0.5, 1.0], 3), vec![1, 3, 2]);
        assert_eq!(worst_steps(&[1.0], 5), vec![0]);
    }
}
