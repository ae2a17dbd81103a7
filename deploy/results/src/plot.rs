//! `rewards.png`: average-100 reward per episode, mean line and spread band (± one standard
//! deviation over seeds) per configuration; one panel per group (the paper's Fig. 5.1 layout).

use std::path::Path;
use std::sync::Once;

use anyhow::{Result, anyhow};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::FontStyle;

static FONT: Once = Once::new();
const FONT_BYTES: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

pub(crate) fn register_font() {
    FONT.call_once(|| {
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT_BYTES);
    });
}

pub(crate) type Chart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// The legend every plot draws, at `position`.
pub(crate) fn legend<'a, 'b: 'a>(
    chart: &mut Chart<'a, 'b>,
    position: SeriesLabelPosition,
) -> Result<()> {
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.3))
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(|e| anyhow!("{e}"))
}

/// One line of a panel: a configuration and the average-100 curve of each of its seeds.
pub struct Series {
    /// The legend's entry.
    pub label: String,
    /// One average-100 curve per seed.
    pub curves: Vec<Vec<f64>>,
}

/// One panel of `rewards.png`.
pub struct Panel {
    /// Its title.
    pub title: String,
    /// Its lines.
    pub series: Vec<Series>,
}

pub(crate) const COLOURS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

/// Mean and standard deviation over the curves at each episode; a run that stopped early
/// (solved) holds its last value.
fn band(curves: &[Vec<f64>]) -> Vec<(f64, f64)> {
    let len = curves.iter().map(Vec::len).max().unwrap_or(0);
    (0..len)
        .map(|i| {
            let vals: Vec<f64> = curves
                .iter()
                .filter_map(|c| c.get(i).or(c.last()).copied())
                .collect();
            crate::episodes::mean_std(&vals)
        })
        .collect()
}

/// The outline of the mean ± std band: the upper edge left to right, then the lower edge back,
/// the lower edge no lower than the axis's `floor` (0 for rewards that are never negative; a
/// navigation baseline's −2 800 keeps its band around its curve).
fn band_outline(stats: &[(f64, f64)], floor: f64) -> Vec<(f64, f64)> {
    let upper = stats
        .iter()
        .enumerate()
        .map(|(i, (m, s))| (i as f64, m + s));
    let lower = stats
        .iter()
        .enumerate()
        .rev()
        .map(|(i, (m, s))| (i as f64, (m - s).max(floor)));
    upper.chain(lower).collect()
}

/// Writes `rewards.png`: each panel's series as mean ± std bands, with `threshold` as a line.
pub fn plot_rewards(
    path: &Path,
    panels: &[Panel],
    y_label: &str,
    threshold: Option<f64>,
) -> Result<()> {
    register_font();
    let width = 900;
    let height = 420 * panels.len().max(1) as u32;
    let root = BitMapBackend::new(path, (width, height)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let areas = root.split_evenly((panels.len().max(1), 1));
    for (panel, area) in panels.iter().zip(areas) {
        let episodes = panel
            .series
            .iter()
            .flat_map(|s| s.curves.iter().map(Vec::len))
            .max()
            .unwrap_or(1)
            .max(2);
        let y_max = panel
            .series
            .iter()
            .flat_map(|s| s.curves.iter().flatten())
            .cloned()
            .fold(threshold.unwrap_or(1.0), f64::max)
            * 1.05;
        // Rewards may be negative (navigation's collisions): the axis starts at the lowest.
        let y_min = panel
            .series
            .iter()
            .flat_map(|s| s.curves.iter().flatten())
            .cloned()
            .fold(0.0, f64::min);
        let y_min = if y_min < 0.0 {
            y_min - 0.05 * (y_max - y_min)
        } else {
            0.0
        };
        let mut chart = ChartBuilder::on(&area)
            .caption(&panel.title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(55)
            .build_cartesian_2d(0f64..episodes as f64, y_min..y_max)
            .map_err(|e| anyhow!("{e}"))?;
        chart
            .configure_mesh()
            .x_desc("episode")
            .y_desc(y_label)
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
        if let Some(t) = threshold {
            chart
                .draw_series(LineSeries::new(
                    [(0.0, t), (episodes as f64, t)],
                    BLACK.mix(0.7).stroke_width(2),
                ))
                .map_err(|e| anyhow!("{e}"))?
                .label(format!("solved ({t})"))
                .legend(|(x, y)| {
                    PathElement::new([(x, y), (x + 16, y)], BLACK.mix(0.7).stroke_width(2))
                });
        }
        for (k, series) in panel.series.iter().enumerate() {
            let colour = COLOURS[k % COLOURS.len()];
            let stats = band(&series.curves);
            let polygon = band_outline(&stats, y_min);
            chart
                .draw_series(std::iter::once(Polygon::new(
                    polygon,
                    colour.mix(0.18).filled(),
                )))
                .map_err(|e| anyhow!("{e}"))?;
            chart
                .draw_series(LineSeries::new(
                    stats.iter().enumerate().map(|(i, (m, _))| (i as f64, *m)),
                    colour.stroke_width(2),
                ))
                .map_err(|e| anyhow!("{e}"))?
                .label(format!("{} ({} seeds)", series.label, series.curves.len()))
                .legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 16, y)], colour.stroke_width(2))
                });
        }
        legend(&mut chart, SeriesLabelPosition::LowerRight)?;
    }
    root.present()
        .map_err(|e| anyhow!("writing {}: {e}", path.display()))?;
    Ok(())
}

/// `elbow.png`: SSE against k, the knee marked.
pub fn plot_elbow(path: &Path, k: &[usize], sse: &[f64], knee: usize, title: &str) -> Result<()> {
    register_font();
    let root = BitMapBackend::new(path, (640, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let k_max = k.last().copied().unwrap_or(1) as f64;
    let y_max = sse.iter().cloned().fold(1.0, f64::max) * 1.05;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(0.5f64..k_max + 0.5, 0f64..y_max)
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .x_desc("k (clusters)")
        .x_labels(k.len())
        .x_label_formatter(&|v| format!("{v:.0}"))
        .y_desc("SSE")
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    let points: Vec<(f64, f64)> = k.iter().zip(sse).map(|(k, s)| (*k as f64, *s)).collect();
    chart
        .draw_series(LineSeries::new(points.clone(), COLOURS[0].stroke_width(2)))
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .draw_series(
            points
                .iter()
                .map(|p| Circle::new(*p, 4, COLOURS[0].filled())),
        )
        .map_err(|e| anyhow!("{e}"))?;
    if let Some(p) = points.iter().find(|p| p.0 as usize == knee) {
        chart
            .draw_series(std::iter::once(Circle::new(
                *p,
                9,
                COLOURS[1].stroke_width(3),
            )))
            .map_err(|e| anyhow!("{e}"))?
            .label(format!("knee: k = {knee}"))
            .legend(|(x, y)| Circle::new((x + 8, y), 5, COLOURS[1].stroke_width(2)));
        legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    }
    root.present()
        .map_err(|e| anyhow!("writing {}: {e}", path.display()))?;
    Ok(())
}

/// `clusters.png`: states on their first two coordinates, coloured by cluster, centroids marked.
pub fn plot_clusters(
    path: &Path,
    points: &[(f64, f64)],
    labels: &[usize],
    centroids: &[(f64, f64)],
    axes: (&str, &str),
    title: &str,
) -> Result<()> {
    register_font();
    let root = BitMapBackend::new(path, (640, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let bounds = points.iter().chain(centroids).fold(
        (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ),
        |(x0, x1, y0, y1), (x, y)| (x0.min(*x), x1.max(*x), y0.min(*y), y1.max(*y)),
    );
    let pad = |lo: f64, hi: f64| {
        let m = ((hi - lo) * 0.05).max(1e-6);
        (lo - m)..(hi + m)
    };
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(pad(bounds.0, bounds.1), pad(bounds.2, bounds.3))
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .x_desc(axes.0)
        .y_desc(axes.1)
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    for (c, centre) in centroids.iter().enumerate() {
        let colour = COLOURS[c % COLOURS.len()];
        chart
            .draw_series(
                points
                    .iter()
                    .zip(labels)
                    .filter(|(_, l)| **l == c)
                    .map(|(p, _)| Circle::new(*p, 2, colour.mix(0.5).filled())),
            )
            .map_err(|e| anyhow!("{e}"))?
            .label(format!("cluster {c}"))
            .legend(move |(x, y)| Circle::new((x + 8, y), 4, colour.filled()));
        chart
            .draw_series(std::iter::once(Cross::new(
                *centre,
                8,
                BLACK.stroke_width(3),
            )))
            .map_err(|e| anyhow!("{e}"))?;
    }
    legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    root.present()
        .map_err(|e| anyhow!("writing {}: {e}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_band_of_negative_rewards_stays_around_its_mean() {
        // two episodes of a navigation baseline: mean −2 800 ± 300, then −1 000 ± 200
        let stats = [(-2800.0, 300.0), (-1000.0, 200.0)];
        let outline = band_outline(&stats, -4000.0);
        assert_eq!(
            outline,
            vec![
                (0.0, -2500.0),
                (1.0, -800.0),
                (1.0, -1200.0),
                (0.0, -3100.0)
            ]
        );
        // the axis's floor still bounds the lower edge (CartPole's 0)
        let outline = band_outline(&[(10.0, 30.0)], 0.0);
        assert_eq!(outline, vec![(0.0, 40.0), (0.0, 0.0)]);
    }
}
