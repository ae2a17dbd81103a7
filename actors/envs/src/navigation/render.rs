//! The top-down 64×64 RGB image the agent sees (paper 4.2), drawn in software: floor, boundary,
//! boxes, goal, and the robot as a red disk with a yellow pointer from its centre that shows
//! its heading.

use super::{Pose2, ROBOT_RADIUS};
use crate::navigation::layout::Layout;

pub use bpa_protocol::env_facts::NAV_IMAGE_LEN as IMAGE_LEN;
pub use bpa_protocol::env_facts::NAV_IMAGE_SIDE as IMAGE_SIDE;

/// The floor's colour.
pub const FLOOR: [u8; 3] = [24, 24, 24];
/// Walls' and boxes' colour.
pub const WALL: [u8; 3] = [140, 140, 140];
/// The goal's colour.
pub const GOAL: [u8; 3] = [0, 200, 60];
/// The robot's colour.
pub const ROBOT: [u8; 3] = [230, 40, 40];
/// The heading pointer's colour.
pub const POINTER: [u8; 3] = [255, 230, 0];
/// The robot is drawn at least this large, pixels (ours: it stays a disk in the 10 m flats).
const MIN_ROBOT_RADIUS_PX: f32 = 2.2;
/// The heading pointer, drawn from the robot's centre, reaches this far beyond its disk, pixels (ours). The paper's
/// camera sees a Webots robot's shape; a round robot drawn 5 px wide shows no heading of its own,
/// and a nose inside the disk moved 1 pixel for 8° (the start's jitter is ±10°). A pointer this
/// long moves 9–14 pixels for 8° (`a_small_turn_changes_the_image`).
const POINTER_PX: f32 = 5.0;
/// Half the pointer's width, pixels (ours: one pixel wide).
const POINTER_HALF_WIDTH_PX: f32 = 0.6;

/// Pixel coordinates (column, row; fractional, row 0 at the top) of a point of the flat.
pub fn to_pixel(layout: &Layout, x: f32, y: f32) -> (f32, f32) {
    let s = IMAGE_SIDE as f32;
    (
        x / layout.size[0] * s,
        (layout.size[1] - y) / layout.size[1] * s,
    )
}

/// A layout drawn once: what does not move (floor, boundary, boxes, goal), so that each frame
/// only draws the robot over it.
#[derive(Debug, Clone)]
pub struct Scene {
    layout: Layout,
    /// `[row][column][channel]` bytes.
    background: Vec<u8>,
    /// The same as the observation's channel-first values.
    background_planes: Vec<f32>,
}

impl Scene {
    /// Draws `layout` once; each frame then draws only the robot over it.
    pub fn new(layout: &Layout) -> Scene {
        let n = IMAGE_SIDE;
        let mut background = vec![0u8; n * n * 3];
        let (w, h) = (layout.size[0], layout.size[1]);
        let px_m = w / n as f32; // metres per pixel across
        let (gx, gy) = to_pixel(layout, layout.goal[0], layout.goal[1]);
        let g_px = layout.goal_radius / px_m;
        for row in 0..n {
            for col in 0..n {
                // The centre of this pixel, in pixels and in metres.
                let (cx, cy) = (col as f32 + 0.5, row as f32 + 0.5);
                let (x, y) = (cx / n as f32 * w, h - cy / n as f32 * h);
                let border = row == 0 || col == 0 || row == n - 1 || col == n - 1;
                let colour = if border || layout.obstacles.iter().any(|o| o.contains(x, y)) {
                    WALL
                } else if (cx - gx).powi(2) + (cy - gy).powi(2) <= g_px * g_px {
                    GOAL
                } else {
                    FLOOR
                };
                background[(row * n + col) * 3..][..3].copy_from_slice(&colour);
            }
        }
        let plane = n * n;
        let mut background_planes = vec![0.0; 3 * plane];
        for (pixel, rgb) in background.chunks_exact(3).enumerate() {
            for (c, &v) in rgb.iter().enumerate() {
                background_planes[c * plane + pixel] = channel_value(v);
            }
        }
        Scene {
            layout: layout.clone(),
            background,
            background_planes,
        }
    }

    /// The frame with the robot at `robot`, as `[row][column][channel]` bytes: the background,
    /// then the robot's disk and its heading pointer over it.
    pub fn render_rgb(&self, robot: Pose2) -> Vec<u8> {
        let mut img = self.background.clone();
        self.robot_pixels(robot, |pixel, colour| {
            img[pixel * 3..][..3].copy_from_slice(&colour);
        });
        img
    }

    /// The observation: the frame as `3 × 64 × 64` values in [0, 1], channel-first, written
    /// straight from the background's values and the robot's pixels.
    pub fn render(&self, robot: Pose2, out: &mut [f32]) {
        let plane = IMAGE_SIDE * IMAGE_SIDE;
        out[..3 * plane].copy_from_slice(&self.background_planes);
        self.robot_pixels(robot, |pixel, colour| {
            for (c, &v) in colour.iter().enumerate() {
                out[c * plane + pixel] = channel_value(v);
            }
        });
    }

    /// Calls `paint(pixel, colour)` for each pixel (row-major index) that shows the robot at
    /// `robot`: its heading pointer over its disk.
    fn robot_pixels(&self, robot: Pose2, mut paint: impl FnMut(usize, [u8; 3])) {
        let n = IMAGE_SIDE;
        let px_m = self.layout.size[0] / n as f32;
        let (rx, ry) = to_pixel(&self.layout, robot.x, robot.y);
        let r_px = (ROBOT_RADIUS / px_m).max(MIN_ROBOT_RADIUS_PX);
        // The heading as a unit vector in pixel coordinates (rows grow downwards).
        let (hx, hy) = (robot.heading.cos(), -robot.heading.sin());
        // Only pixels this near the robot's centre can show the robot or its pointer.
        let reach = r_px + POINTER_PX + 1.0;
        let span = |c: f32| {
            let lo = (c - reach).floor().max(0.0) as usize;
            let hi = ((c + reach).ceil().max(0.0) as usize).min(n);
            lo..hi
        };
        for row in span(ry) {
            for col in span(rx) {
                let (cx, cy) = (col as f32 + 0.5, row as f32 + 0.5);
                // Along and across the heading from the robot's centre.
                let along = (cx - rx) * hx + (cy - ry) * hy;
                let across = ((cx - rx) * hy - (cy - ry) * hx).abs();
                if along > 0.0 && along <= r_px + POINTER_PX && across <= POINTER_HALF_WIDTH_PX {
                    paint(row * n + col, POINTER);
                } else if (cx - rx).powi(2) + (cy - ry).powi(2) <= r_px * r_px {
                    paint(row * n + col, ROBOT);
                }
            }
        }
    }
}

/// A colour channel as the network sees it.
fn channel_value(v: u8) -> f32 {
    f32::from(v) / 255.0
}

/// Draws the scene as `[row][column][channel]` bytes (for a frame now and then; a stream of
/// frames keeps a [`Scene`]).
pub fn render_rgb(layout: &Layout, robot: Pose2) -> Vec<u8> {
    Scene::new(layout).render_rgb(robot)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::navigation::layout::BUILT_IN;
    use bpa_protocol::rng::Rng;

    /// Every pixel decided on its own, in order of precedence: pointer, robot, walls and boxes,
    /// goal, floor.
    fn per_pixel(layout: &Layout, robot: Pose2) -> Vec<u8> {
        let n = IMAGE_SIDE;
        let mut img = vec![0u8; n * n * 3];
        let (w, h) = (layout.size[0], layout.size[1]);
        let px_m = w / n as f32;
        let (rx, ry) = to_pixel(layout, robot.x, robot.y);
        let r_px = (ROBOT_RADIUS / px_m).max(MIN_ROBOT_RADIUS_PX);
        let (hx, hy) = (robot.heading.cos(), -robot.heading.sin());
        let (gx, gy) = to_pixel(layout, layout.goal[0], layout.goal[1]);
        let g_px = layout.goal_radius / px_m;
        for row in 0..n {
            for col in 0..n {
                let (cx, cy) = (col as f32 + 0.5, row as f32 + 0.5);
                let (x, y) = (cx / n as f32 * w, h - cy / n as f32 * h);
                let border = row == 0 || col == 0 || row == n - 1 || col == n - 1;
                let d2 = |(ax, ay): (f32, f32)| (cx - ax).powi(2) + (cy - ay).powi(2);
                let along = (cx - rx) * hx + (cy - ry) * hy;
                let across = ((cx - rx) * hy - (cy - ry) * hx).abs();
                let colour =
                    if along > 0.0 && along <= r_px + POINTER_PX && across <= POINTER_HALF_WIDTH_PX
                    {
                        POINTER
                    } else if d2((rx, ry)) <= r_px * r_px {
                        ROBOT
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

    #[test]
    fn a_scene_draws_every_pixel_as_deciding_each_on_its_own_does() {
        let mut rng = Rng::new(11);
        for (name, _) in BUILT_IN {
            let layout = Layout::load(name).unwrap();
            let scene = Scene::new(&layout);
            // Poses anywhere, a little beyond the walls too: the robot partly off the image.
            for _ in 0..300 {
                let robot = Pose2 {
                    x: rng.uniform(-0.3, f64::from(layout.size[0]) + 0.3) as f32,
                    y: rng.uniform(-0.3, f64::from(layout.size[1]) + 0.3) as f32,
                    heading: rng.uniform(-3.2, 3.2) as f32,
                };
                let want = per_pixel(&layout, robot);
                assert!(scene.render_rgb(robot) == want, "{name} at {robot:?}");
                // The observation: the same pixels, channel-first, each channel over 255.
                let plane = IMAGE_SIDE * IMAGE_SIDE;
                let mut values = vec![0.0; IMAGE_LEN];
                scene.render(robot, &mut values);
                for (i, rgb) in want.chunks_exact(3).enumerate() {
                    for c in 0..3 {
                        assert_eq!(values[c * plane + i], f32::from(rgb[c]) / 255.0);
                    }
                }
            }
        }
    }
}
