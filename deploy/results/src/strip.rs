//! `bpa render`'s picture: frames of one episode, as the agent sees them (64×64), enlarged 4×,
//! eight to a row, each with its step number.

use std::path::Path;

use anyhow::{Result, anyhow};
use plotters::prelude::*;

use bpa_envs::navigation::render::{IMAGE_SIDE, render_rgb};
use bpa_envs::navigation::{Layout, Pose2};

const SCALE: usize = 4;
const PER_ROW: usize = 8;
const GAP: usize = 4;
const LABEL: usize = 16;

/// Writes the strip of `(step, robot pose, layout)` frames to `path`.
pub fn plot_frames(path: &Path, frames: &[&(u32, Pose2, Layout)]) -> Result<()> {
    crate::plot::register_font();
    let cell = IMAGE_SIDE * SCALE;
    let rows = frames.len().div_ceil(PER_ROW).max(1);
    let cols = frames.len().clamp(1, PER_ROW);
    let width = cols * (cell + GAP) + GAP;
    let height = rows * (cell + GAP + LABEL) + GAP;
    let root = BitMapBackend::new(path, (width as u32, height as u32)).into_drawing_area();
    let err = |e: &dyn std::fmt::Display| anyhow!("drawing {}: {e}", path.display());
    root.fill(&WHITE).map_err(|e| err(&e))?;
    for (k, (step, pose, layout)) in frames.iter().map(|f| (f.0, f.1, &f.2)).enumerate() {
        let (x0, y0) = (
            GAP + (k % PER_ROW) * (cell + GAP),
            GAP + (k / PER_ROW) * (cell + GAP + LABEL),
        );
        let rgb = render_rgb(layout, pose);
        for (i, px) in rgb.chunks_exact(3).enumerate() {
            let (col, row) = (i % IMAGE_SIDE, i / IMAGE_SIDE);
            let colour = RGBColor(px[0], px[1], px[2]);
            let (x, y) = ((x0 + col * SCALE) as i32, (y0 + LABEL + row * SCALE) as i32);
            root.draw(&Rectangle::new(
                [(x, y), (x + SCALE as i32, y + SCALE as i32)],
                colour.filled(),
            ))
            .map_err(|e| err(&e))?;
        }
        root.draw(&Text::new(
            format!("step {step}"),
            (x0 as i32, y0 as i32 + 1),
            ("sans-serif", 13).into_font().color(&BLACK),
        ))
        .map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}
