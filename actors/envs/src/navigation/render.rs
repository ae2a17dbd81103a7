//! The top-down 64×64 RGB image the agent sees (paper 4.2), drawn in software: floor, boundary,
//! boxes, goal, and the robot as a red disk with a yellow nose that shows its heading.

use super::{Pose2, ROBOT_RADIUS};
use crate::navigation::layout::Layout;

pub use bpa_protocol::env_facts::NAV_IMAGE_LEN as IMAGE_LEN;
pub use bpa_protocol::env_facts::NAV_IMAGE_SIDE as IMAGE_SIDE;

pub const FLOOR: [u8; 3] = [24, 24, 24];
pub const WALL: [u8; 3] = [140, 140, 140];
pub const GOAL: [u8; 3] = [0, 200, 60];
pub const ROBOT: [u8; 3] = [230, 40, 40];
pub const NOSE: [u8; 3] = [255, 230, 0];
/// The robot is drawn at least this large so that its heading shows, pixels.
const MIN_ROBOT_RADIUS_PX: f32 = 2.2;

/// Pixel coordinates (column, row; fractional, row 0 at the top) of a point of the flat.
pub fn to_pixel(layout: &Layout, x: f32, y: f32) -> (f32, f32) {
    let s = IMAGE_SIDE as f32;
    (
        x / layout.size[0] * s,
        (layout.size[1] - y) / layout.size[1] * s,
    )
}

/// Draws the scene as `[row][column][channel]` bytes.
pub fn render_rgb(layout: &Layout, robot: Pose2) -> Vec<u8> {
    let n = IMAGE_SIDE;
    let mut img = vec![0u8; n * n * 3];
    let (w, h) = (layout.size[0], layout.size[1]);
    let px_m = w / n as f32; // metres per pixel across
    let (rx, ry) = to_pixel(layout, robot.x, robot.y);
    let r_px = (ROBOT_RADIUS / px_m).max(MIN_ROBOT_RADIUS_PX);
    let nose = (
        rx + (r_px - 0.7) * robot.heading.cos(),
        ry - (r_px - 0.7) * robot.heading.sin(),
    );
    let (gx, gy) = to_pixel(layout, layout.goal[0], layout.goal[1]);
    let g_px = layout.goal_radius / px_m;
    for row in 0..n {
        for col in 0..n {
            // The centre of this pixel, in pixels and in metres.
            let (cx, cy) = (col as f32 + 0.5, row as f32 + 0.5);
            let (x, y) = (cx / n as f32 * w, h - cy / n as f32 * h);
            let border = row == 0 || col == 0 || row == n - 1 || col == n - 1;
            let d2 = |(ax, ay): (f32, f32)| (cx - ax).powi(2) + (cy - ay).powi(2);
            let colour = if d2((rx, ry)) <= r_px * r_px {
                if d2(nose) <= 0.8 { NOSE } else { ROBOT }
            } else if border || layout.obstacles.iter().any(|o| o.contains(x, y)) {
                WALL
            } else if d2((gx, gy)) <= g_px * g_px {
                GOAL
            } else {
                FLOOR
            };
            img[(row * n + col) * 3..][..3].copy_from_slice(&colour);
        }
    }
    img
}

/// The observation: the scene as `3 × 64 × 64` values in [0, 1], channel-first.
pub fn render(layout: &Layout, robot: Pose2, out: &mut [f32]) {
    let rgb = render_rgb(layout, robot);
    let plane = IMAGE_SIDE * IMAGE_SIDE;
    for (i, px) in rgb.chunks_exact(3).enumerate() {
        for c in 0..3 {
            out[c * plane + i] = f32::from(px[c]) / 255.0;
        }
    }
}
