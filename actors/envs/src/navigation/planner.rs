//! The navigation oracle: it knows the map. An occupancy grid of the layout, with every box grown
//! by the robot's radius and a margin, gives each free cell its shortest-path distance to the
//! goal (Dijkstra, 8-connected). At a pose the planner looks along the descending path for the
//! farthest cell it can see in a straight line, and turns toward it or goes straight.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use super::{Layout, Pose2, ROBOT_RADIUS, STRAIGHT, TURN_DEG, TURN_LEFT, TURN_RIGHT, wrap_angle};

/// Grid cell side, m.
const CELL: f32 = 0.1;
/// Clearance kept beyond the robot's radius, m.
const MARGIN: f32 = 0.15;
/// How far along the path the planner looks for its next aim, cells.
const LOOKAHEAD_CELLS: usize = 12;

/// The navigation oracle: shortest paths to the goal on an occupancy grid of the layout.
#[derive(Debug, Clone)]
pub struct Planner {
    cols: usize,
    rows: usize,
    free: Vec<bool>,
    /// Path length to the goal of each cell, m (infinite where blocked or cut off).
    dist: Vec<f32>,
}

#[derive(PartialEq)]
struct Open(f32, usize);
impl Eq for Open {}
impl PartialOrd for Open {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Open {
    fn cmp(&self, other: &Self) -> Ordering {
        other.0.total_cmp(&self.0).then(other.1.cmp(&self.1))
    }
}

impl Planner {
    /// The planner of `layout`.
    pub fn new(layout: &Layout) -> Self {
        let cols = (layout.size[0] / CELL).ceil() as usize;
        let rows = (layout.size[1] / CELL).ceil() as usize;
        let grow = ROBOT_RADIUS + MARGIN;
        let solids = layout.solids();
        let mut free = vec![true; cols * rows];
        for r in 0..rows {
            for c in 0..cols {
                let (x, y) = ((c as f32 + 0.5) * CELL, (r as f32 + 0.5) * CELL);
                free[r * cols + c] = solids.iter().all(|b| {
                    let dx = (b.min[0] - x).max(x - b.max[0]).max(0.0);
                    let dy = (b.min[1] - y).max(y - b.max[1]).max(0.0);
                    dx * dx + dy * dy > grow * grow
                });
            }
        }
        let mut planner = Planner {
            cols,
            rows,
            free,
            dist: vec![f32::INFINITY; cols * rows],
        };
        planner.flood(layout.goal);
        planner
    }

    fn cell_of(&self, x: f32, y: f32) -> usize {
        let c = ((x / CELL) as usize).min(self.cols - 1);
        let r = ((y / CELL).max(0.0) as usize).min(self.rows - 1);
        r * self.cols + c
    }

    fn centre(&self, cell: usize) -> (f32, f32) {
        (
            ((cell % self.cols) as f32 + 0.5) * CELL,
            ((cell / self.cols) as f32 + 0.5) * CELL,
        )
    }

    fn neighbours(&self, cell: usize) -> impl Iterator<Item = (usize, f32)> + '_ {
        let (c, r) = ((cell % self.cols) as i64, (cell / self.cols) as i64);
        let (cols, rows) = (self.cols as i64, self.rows as i64);
        (-1..=1i64)
            .flat_map(move |dr| (-1..=1i64).map(move |dc| (dc, dr)))
            .filter(|&(dc, dr)| dc != 0 || dr != 0)
            .filter_map(move |(dc, dr)| {
                let (nc, nr) = (c + dc, r + dr);
                if nc < 0 || nr < 0 || nc >= cols || nr >= rows {
                    return None;
                }
                let step = if dc != 0 && dr != 0 {
                    CELL * std::f32::consts::SQRT_2
                } else {
                    CELL
                };
                Some(((nr * cols + nc) as usize, step))
            })
    }

    fn flood(&mut self, goal: [f32; 2]) {
        let start = self.cell_of(goal[0], goal[1]);
        self.dist[start] = 0.0;
        let mut open = BinaryHeap::from([Open(0.0, start)]);
        while let Some(Open(d, cell)) = open.pop() {
            if d > self.dist[cell] {
                continue;
            }
            let next: Vec<(usize, f32)> = self.neighbours(cell).collect();
            for (n, step) in next {
                // A diagonal move must not cut a blocked corner.
                let (a, b) = (n % self.cols, cell / self.cols);
                let (c2, r2) = (cell % self.cols, n / self.cols);
                let corner_ok = self.free[b * self.cols + a] && self.free[r2 * self.cols + c2];
                if !self.free[n] || !corner_ok {
                    continue;
                }
                let nd = d + step;
                if nd < self.dist[n] {
                    self.dist[n] = nd;
                    open.push(Open(nd, n));
                }
            }
        }
    }

    /// Shortest-path length from `(x, y)` to the goal, m (infinite when cut off).
    pub fn distance_to_goal(&self, x: f32, y: f32) -> f32 {
        self.dist[self.cell_of(x, y)]
    }

    /// Whether the segment between two points stays in free cells.
    fn visible(&self, from: (f32, f32), to: (f32, f32)) -> bool {
        let len = ((to.0 - from.0).powi(2) + (to.1 - from.1).powi(2)).sqrt();
        let n = (len / (CELL * 0.5)).ceil() as usize;
        (0..=n).all(|i| {
            let t = i as f32 / n.max(1) as f32;
            self.free[self.cell_of(from.0 + t * (to.0 - from.0), from.1 + t * (to.1 - from.1))]
        })
    }

    /// The cell to aim at from `(x, y)`: the farthest visible cell within the lookahead along the
    /// steepest descent of the distance field.
    fn aim(&self, x: f32, y: f32) -> Option<(f32, f32)> {
        let mut cell = self.cell_of(x, y);
        if !self.dist[cell].is_finite() {
            // Off the free grid (too near a wall): the best free neighbour within two cells.
            cell = self
                .neighbours(cell)
                .flat_map(|(n, _)| self.neighbours(n).map(|(m, _)| m).chain([n]))
                .filter(|&m| self.dist[m].is_finite())
                .min_by(|&a, &b| self.dist[a].total_cmp(&self.dist[b]))?;
        }
        let mut best = self.centre(cell);
        for _ in 0..LOOKAHEAD_CELLS {
            let next = self
                .neighbours(cell)
                .filter(|&(n, _)| self.dist[n] < self.dist[cell])
                .min_by(|a, b| self.dist[a.0].total_cmp(&self.dist[b.0]));
            let Some((n, _)) = next else { break };
            cell = n;
            let c = self.centre(cell);
            if self.visible((x, y), c) {
                best = c;
            }
        }
        Some(best)
    }

    /// The action that follows the shortest path from `pose`.
    pub fn action(&self, pose: Pose2) -> usize {
        let Some((ax, ay)) = self.aim(pose.x, pose.y) else {
            return STRAIGHT;
        };
        let want = (ay - pose.y).atan2(ax - pose.x);
        let error = wrap_angle(want - pose.heading);
        let half_turn = TURN_DEG.to_radians() / 2.0;
        if error > half_turn {
            TURN_LEFT
        } else if error < -half_turn {
            TURN_RIGHT
        } else {
            STRAIGHT
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Environment;
    use crate::navigation::layout::BUILT_IN;
    use crate::navigation::{NavObservation, Navigation};
    use bpa_protocol::rng::Rng;

    #[test]
    fn the_planner_reaches_the_goal_without_touching_anything_on_every_layout() {
        for (name, _) in BUILT_IN {
            let layout = Layout::load(name).unwrap();
            let planner = Planner::new(&layout);
            let start = planner.distance_to_goal(layout.start[0], layout.start[1]);
            assert!(start.is_finite(), "{name}: the goal is reachable");
            let mut nav = Navigation::new(layout, NavObservation::Sensors, 1000);
            let mut rng = Rng::new(11);
            for episode in 0..5 {
                nav.reset(&mut rng);
                let mut steps = 0;
                loop {
                    let out = nav.step(planner.action(nav.pose()));
                    steps += 1;
                    assert!(
                        out.reward > -50.0,
                        "{name} episode {episode}: a collision at step {steps}"
                    );
                    if out.terminated {
                        break;
                    }
                    assert!(
                        !out.truncated,
                        "{name} episode {episode}: no goal in 1000 steps"
                    );
                }
                assert!(steps < 200, "{name}: {steps} steps");
            }
        }
    }
}
