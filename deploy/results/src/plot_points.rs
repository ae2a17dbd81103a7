//! The future-work figures: `questions.png` (interactions per run against mean reward, one point
//! per configuration, error bars of one standard deviation over its seeds) and `accuracy.png`
//! (PPR accuracy against k on a log scale, one line per agent and decay).

use std::path::Path;

use anyhow::{Result, anyhow};
use plotters::prelude::*;

use crate::label_layout::{PixelBox, place_labels};
use crate::plot::{COLOURS, register_font};

/// One configuration: `x` and `y` as (mean, standard deviation) over its seeds.
pub struct Point {
    /// The point's label.
    pub label: String,
    /// Points of one group share a colour and a legend entry.
    pub group: String,
    /// Interactions per run (mean, std).
    pub x: (f64, f64),
    /// Mean reward per episode (mean, std).
    pub y: (f64, f64),
}

fn range(values: impl Iterator<Item = (f64, f64)>) -> (f64, f64) {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), (m, sd)| {
        (lo.min(m - sd), hi.max(m + sd))
    });
    if !lo.is_finite() || !hi.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.08).max(1e-9);
    (lo - pad, hi + pad)
}

/// Writes `questions.png`: each configuration's questions against its reward, with error bars.
pub fn plot_questions(path: &Path, points: &[Point]) -> Result<()> {
    register_font();
    let root = BitMapBackend::new(path, (900, 620)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let (x0, x1) = range(points.iter().map(|p| p.x));
    let (y0, y1) = range(points.iter().map(|p| p.y));
    let mut chart = ChartBuilder::on(&root)
        .caption("questions against reward", ("sans-serif", 20))
        .margin(14)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(x0.max(0.0)..x1, y0.max(0.0)..y1)
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .x_desc("interactions per run (questions answered with advice)")
        .y_desc("mean reward per episode")
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    let mut groups: Vec<&str> = Vec::new();
    for p in points {
        if !groups.contains(&p.group.as_str()) {
            groups.push(&p.group);
        }
    }
    for (g, group) in groups.iter().enumerate() {
        let colour = COLOURS[g % COLOURS.len()];
        let members: Vec<&Point> = points.iter().filter(|p| p.group == *group).collect();
        let vertical = members
            .iter()
            .map(|p| ErrorBar::new_vertical(p.x.0, p.y.0 - p.y.1, p.y.0, p.y.0 + p.y.1, colour, 6));
        chart.draw_series(vertical).map_err(|e| anyhow!("{e}"))?;
        let horizontal = members.iter().map(|p| {
            ErrorBar::new_horizontal(p.y.0, p.x.0 - p.x.1, p.x.0, p.x.0 + p.x.1, colour, 6)
        });
        chart.draw_series(horizontal).map_err(|e| anyhow!("{e}"))?;
        chart
            .draw_series(
                members
                    .iter()
                    .map(|p| Circle::new((p.x.0, p.y.0), 5, colour.filled())),
            )
            .map_err(|e| anyhow!("{e}"))?
            .label(*group)
            .legend(move |(x, y)| Circle::new((x + 8, y), 5, colour.filled()));
    }
    // Labels last, placed apart: configurations of one agent can sit a few pixels from each
    // other, and a label must cover neither another label nor a point.
    let font = ("sans-serif", 12).into_font();
    let texts: Vec<String> = points
        .iter()
        .map(|p| {
            p.label
                .trim_start_matches(p.group.as_str())
                .trim()
                .to_string()
        })
        .collect();
    let marks: Vec<(i32, i32)> = points
        .iter()
        .map(|p| chart.backend_coord(&(p.x.0, p.y.0)))
        .collect();
    let sizes = texts
        .iter()
        .map(|t| {
            root.estimate_text_size(t, &TextStyle::from(font.clone()))
                .map(|(w, h)| (w as i32, h as i32))
                .map_err(|e| anyhow!("{e}"))
        })
        .collect::<Result<Vec<_>>>()?;
    let (xs, ys) = chart.plotting_area().get_pixel_range();
    // The legend goes in the lower right corner: a box of one line per group.
    let legend_h = 22 * groups.len() as i32 + 16;
    let legend = PixelBox {
        x: xs.end - 190,
        y: ys.end - legend_h - 10,
        w: 190,
        h: legend_h + 10,
    };
    let placed = place_labels(&marks, &sizes, &[legend], xs, ys);
    for (((p, text), mark), spot) in points.iter().zip(&texts).zip(&marks).zip(&placed) {
        let g = groups.iter().position(|g| *g == p.group).unwrap_or(0);
        let colour = COLOURS[g % COLOURS.len()];
        let b = spot.at;
        if spot.leader {
            // From the point to the nearest point of the label's box.
            let end = (mark.0.clamp(b.x, b.x + b.w), mark.1.clamp(b.y, b.y + b.h));
            root.draw(&PathElement::new(vec![*mark, end], colour.stroke_width(1)))
                .map_err(|e| anyhow!("{e}"))?;
        }
        // A pale ground, so that grid lines and error bars do not cut through the text.
        root.draw(&Rectangle::new(
            [(b.x - 1, b.y - 1), (b.x + b.w + 1, b.y + b.h + 1)],
            WHITE.mix(0.85).filled(),
        ))
        .map_err(|e| anyhow!("{e}"))?;
        root.draw(&Text::new(
            text.clone(),
            (b.x, b.y),
            font.clone().color(&colour),
        ))
        .map_err(|e| anyhow!("{e}"))?;
    }
    crate::plot::legend(&mut chart, SeriesLabelPosition::LowerRight)?;
    root.present()
        .map_err(|e| anyhow!("writing {}: {e}", path.display()))
}

/// A line of `accuracy.png`: its label, and points of (k, mean, standard deviation).
pub type AccuracyLine = (String, Vec<(f64, f64, f64)>);

/// Writes `accuracy.png`: PPR accuracy against k, one line per group.
pub fn plot_accuracy(path: &Path, lines: &[AccuracyLine]) -> Result<()> {
    register_font();
    let root = BitMapBackend::new(path, (760, 480)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let ks = lines.iter().flat_map(|(_, p)| p.iter().map(|q| q.0));
    let (k0, k1) = ks.fold((f64::INFINITY, 1.0f64), |(lo, hi), k| {
        (lo.min(k), hi.max(k))
    });
    let k0 = if k0.is_finite() { k0 } else { 1.0 };
    let mut chart = ChartBuilder::on(&root)
        .caption("PPR accuracy against k", ("sans-serif", 20))
        .margin(14)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d((k0.log2() - 0.3)..(k1.log2() + 0.3), 0f64..1.0)
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .x_desc("k (clusters, log scale)")
        .x_label_formatter(&|v| format!("{:.0}", v.exp2()))
        .y_desc("reused actions the oracle agrees with")
        .y_label_formatter(&|v| format!("{:.0} %", 100.0 * v))
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    for (i, (label, pts)) in lines.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        let xy: Vec<(f64, f64)> = pts.iter().map(|&(k, m, _)| (k.log2(), m)).collect();
        chart
            .draw_series(LineSeries::new(xy.clone(), colour.stroke_width(2)))
            .map_err(|e| anyhow!("{e}"))?
            .label(label.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], colour));
        chart
            .draw_series(pts.iter().map(|&(k, m, sd)| {
                ErrorBar::new_vertical(k.log2(), m - sd, m, m + sd, colour.filled(), 6)
            }))
            .map_err(|e| anyhow!("{e}"))?;
    }
    crate::plot::legend(&mut chart, SeriesLabelPosition::LowerRight)?;
    root.present()
        .map_err(|e| anyhow!("writing {}: {e}", path.display()))
}
