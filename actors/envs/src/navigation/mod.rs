//! The domestic-robot navigation domain (the paper's Webots scene, section 4.2) on rapier2d: a
//! round differential-drive robot with a dynamic body in a flat with walls and boxes. Actions:
//! straight, turn left, turn right. Two forward distance sensors (ray casts) and touch sensing
//! (contacts). A collision costs 100 and puts the robot back at the start (the episode goes on);
//! reaching the goal pays 1000 and ends the episode. The observation is a 64×64 RGB image from
//! above, or the sensor vector; the robot never observes its position.

pub mod layout;
pub mod planner;
pub mod render;

use rapier2d::prelude::*;

use bpa_protocol::env_facts::{NAV_ACTIONS, NAV_SENSOR_VALUES};
use bpa_protocol::rng::Rng;

use crate::env::{Environment, StepOutcome};
pub use layout::{Layout, LayoutError};

/// Straight speed, m/s (paper 4.2: "go straight at 3m/s").
pub const SPEED: f32 = 3.0;
/// Duration of one step, s (ours: a 10 Hz controller, so straight moves 0.3 m).
pub const STEP_SECONDS: f32 = 0.1;
/// Physics substeps per step (ours: 7.5 cm per substep, well under the robot's radius).
pub const SUBSTEPS: usize = 4;
/// Heading change of a turn step, degrees (ours; turning happens in place).
pub const TURN_DEG: f32 = 15.0;
/// Robot radius, m (ours: a small round robot like Webots' e-puck scaled to the flat).
pub const ROBOT_RADIUS: f32 = 0.2;
/// The two distance sensors look this far left and right of the heading, degrees (ours).
pub const SENSOR_ANGLE_DEG: f32 = 20.0;
/// Sensor range, m (ours): a sensor that sees nothing nearer reads this.
pub use bpa_protocol::env_facts::NAV_SENSOR_RANGE_M as SENSOR_RANGE;
/// A contact point this close counts as a touch, m.
const TOUCH_DISTANCE: f32 = 0.01;
/// Rewards (paper 4.2).
pub const TURN_REWARD: f64 = -0.1;
/// Reward of a straight step (paper 4.2).
pub const STRAIGHT_REWARD: f64 = 0.0;
/// Reward of a collision (paper 4.2); the robot goes back to the start.
pub const COLLISION_REWARD: f64 = -100.0;
/// Reward of reaching the goal (paper 4.2); the episode ends.
pub const GOAL_REWARD: f64 = 1000.0;
/// Reset jitter of the start pose (ours: episodes differ by seed): ±metres, ±degrees.
const START_JITTER_M: f32 = 0.1;
const START_JITTER_DEG: f32 = 10.0;

/// Actions, in the network's output order.
pub const STRAIGHT: usize = 0;
/// Turn 15° counter-clockwise in place.
pub const TURN_LEFT: usize = 1;
/// Turn 15° clockwise in place.
pub const TURN_RIGHT: usize = 2;

/// What the agent observes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NavObservation {
    /// `3 × 64 × 64` values in [0, 1], channel-first (the paper's CNN input).
    Image,
    /// `[left sensor, right sensor, touching]`, the sensor readings over their range.
    Sensors,
}

/// The robot's pose, as the physics holds it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose2 {
    /// Metres from the flat's left edge.
    pub x: f32,
    /// Metres from the flat's bottom edge.
    pub y: f32,
    /// Radians, counter-clockwise from +x.
    pub heading: f32,
}

/// The robot on a layout in rapier2d; each episode builds a fresh world.
pub struct Navigation {
    layout: Layout,
    /// The layout drawn once, for the image observations.
    scene: render::Scene,
    observation: NavObservation,
    max_steps: u32,
    world: PhysicsWorld,
    robot: RigidBodyHandle,
    robot_collider: ColliderHandle,
    heading: f32,
    start: Pose2,
    steps: u32,
    touching: bool,
    /// Collisions in the current episode.
    pub collisions: u32,
}

impl Navigation {
    /// The robot on `layout`, observing `observation`, for at most `max_steps` steps an episode.
    pub fn new(layout: Layout, observation: NavObservation, max_steps: u32) -> Self {
        let start = Pose2 {
            x: layout.start[0],
            y: layout.start[1],
            heading: layout.start_heading_deg.to_radians(),
        };
        let (world, robot, robot_collider) = build_world(&layout, start);
        Navigation {
            scene: render::Scene::new(&layout),
            layout,
            observation,
            max_steps,
            world,
            robot,
            robot_collider,
            heading: start.heading,
            start,
            steps: 0,
            touching: false,
            collisions: 0,
        }
    }

    /// The layout.
    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// Where the physics has the robot now.
    pub fn pose(&self) -> Pose2 {
        let t = self.world.bodies[self.robot].translation();
        Pose2 {
            x: t.x,
            y: t.y,
            heading: self.heading,
        }
    }

    /// Steps taken in this episode.
    pub fn steps(&self) -> u32 {
        self.steps
    }

    /// The two distance sensors: `[left, right]`, metres from the robot's centre, at most
    /// [`SENSOR_RANGE`].
    pub fn sensors(&self) -> [f32; 2] {
        let p = self.pose();
        let spread = SENSOR_ANGLE_DEG.to_radians();
        [p.heading + spread, p.heading - spread].map(|angle| {
            let ray = Ray::new(Vector::new(p.x, p.y), Vector::new(angle.cos(), angle.sin()));
            let filter = QueryFilter::default().exclude_rigid_body(self.robot);
            self.world
                .cast_ray(&ray, SENSOR_RANGE, true, filter)
                .map_or(SENSOR_RANGE, |(_, toi)| toi)
        })
    }

    /// Whether the robot touches a wall or a box (its touch sensors).
    pub fn touching(&self) -> bool {
        self.touching
    }

    /// What an advisor sees: `[x, y, heading, left sensor, right sensor]`.
    pub fn advisor_view(&self) -> [f32; 5] {
        let p = self.pose();
        let [l, r] = self.sensors();
        [p.x, p.y, p.heading, l, r]
    }

    /// Puts the robot at `pose`, at rest (the collision rule uses it; tests and tools too).
    pub fn set_pose(&mut self, pose: Pose2) {
        let body = &mut self.world.bodies[self.robot];
        body.set_translation(Vector::new(pose.x, pose.y), true);
        body.set_linvel(Vector::ZERO, true);
        self.heading = pose.heading;
        self.touching = false;
        // Refresh the broad phase so that ray casts see the robot where it now is.
        self.world.detect_collisions(&(), &());
    }

    /// Drives straight for one step; true when the robot touched something on the way.
    fn drive(&mut self) -> bool {
        let dir = Vector::new(self.heading.cos(), self.heading.sin());
        let mut touched = false;
        for _ in 0..SUBSTEPS {
            self.world.bodies[self.robot].set_linvel(dir * SPEED, true);
            self.world.step();
            touched |= self
                .world
                .narrow_phase
                .contact_pairs_with(self.robot_collider)
                .flat_map(|pair| pair.manifolds())
                .flat_map(|m| m.points.iter())
                .any(|c| c.dist <= TOUCH_DISTANCE);
            if touched {
                break;
            }
        }
        self.world.bodies[self.robot].set_linvel(Vector::ZERO, true);
        touched
    }

    fn at_goal(&self) -> bool {
        let p = self.pose();
        let (dx, dy) = (p.x - self.layout.goal[0], p.y - self.layout.goal[1]);
        (dx * dx + dy * dy).sqrt() <= self.layout.goal_radius
    }
}

/// A fresh world: the solids fixed, the robot a dynamic ball that does not spin, no gravity (the
/// flat is seen from above).
fn build_world(layout: &Layout, start: Pose2) -> (PhysicsWorld, RigidBodyHandle, ColliderHandle) {
    let mut world = PhysicsWorld::new();
    world.gravity = Vector::ZERO;
    world.integration_parameters.dt = STEP_SECONDS / SUBSTEPS as f32;
    for solid in layout.solids() {
        let half = [
            (solid.max[0] - solid.min[0]) / 2.0,
            (solid.max[1] - solid.min[1]) / 2.0,
        ];
        let centre = Vector::new(solid.min[0] + half[0], solid.min[1] + half[1]);
        world.insert(
            RigidBodyBuilder::fixed().translation(centre),
            ColliderBuilder::cuboid(half[0], half[1]),
        );
    }
    let (robot, collider) = world.insert(
        RigidBodyBuilder::dynamic()
            .translation(Vector::new(start.x, start.y))
            .lock_rotations(),
        ColliderBuilder::ball(ROBOT_RADIUS),
    );
    world.detect_collisions(&(), &());
    (world, robot, collider)
}

impl Environment for Navigation {
    fn obs_dim(&self) -> usize {
        match self.observation {
            NavObservation::Image => render::IMAGE_LEN,
            NavObservation::Sensors => NAV_SENSOR_VALUES,
        }
    }

    fn num_actions(&self) -> usize {
        NAV_ACTIONS
    }

    fn image_obs(&self) -> bool {
        self.observation == NavObservation::Image
    }

    fn reset(&mut self, rng: &mut Rng) {
        let j = f64::from(START_JITTER_M);
        let jd = f64::from(START_JITTER_DEG);
        let base = Pose2 {
            x: self.layout.start[0],
            y: self.layout.start[1],
            heading: self.layout.start_heading_deg.to_radians(),
        };
        self.start = Pose2 {
            x: base.x + rng.uniform(-j, j) as f32,
            y: base.y + rng.uniform(-j, j) as f32,
            heading: base.heading + (rng.uniform(-jd, jd) as f32).to_radians(),
        };
        // A new world per episode: nothing of the last episode's solver state carries over.
        let (world, robot, collider) = build_world(&self.layout, self.start);
        self.world = world;
        self.robot = robot;
        self.robot_collider = collider;
        self.heading = self.start.heading;
        self.touching = false;
        self.steps = 0;
        self.collisions = 0;
    }

    fn observe(&self, out: &mut [f32]) {
        match self.observation {
            NavObservation::Image => self.scene.render(self.pose(), out),
            NavObservation::Sensors => {
                let [l, r] = self.sensors();
                out[0] = l / SENSOR_RANGE;
                out[1] = r / SENSOR_RANGE;
                out[2] = if self.touching { 1.0 } else { 0.0 };
            }
        }
    }

    fn advisor_view(&self, out: &mut Vec<f32>) {
        out.clear();
        out.extend_from_slice(&Navigation::advisor_view(self));
    }

    fn shown(&self) -> (bool, Vec<u8>) {
        (self.touching, self.scene.render_rgb(self.pose()))
    }

    fn step(&mut self, action: usize) -> StepOutcome {
        self.steps += 1;
        let turn = TURN_DEG.to_radians();
        let mut reward = match action {
            TURN_LEFT => {
                self.heading += turn;
                TURN_REWARD
            }
            TURN_RIGHT => {
                self.heading -= turn;
                TURN_REWARD
            }
            _ => STRAIGHT_REWARD,
        };
        self.heading = wrap_angle(self.heading);
        let mut terminated = false;
        if action != TURN_LEFT && action != TURN_RIGHT {
            self.touching = self.drive();
            if self.touching {
                reward += COLLISION_REWARD;
                self.collisions += 1;
                let start = self.start;
                self.set_pose(start);
            } else if self.at_goal() {
                reward += GOAL_REWARD;
                terminated = true;
            }
        }
        StepOutcome {
            reward,
            terminated,
            truncated: !terminated && self.steps >= self.max_steps,
            steps: 1,
        }
    }

    fn reached_limit(&self) -> bool {
        self.steps >= self.max_steps
    }

    fn collisions(&self) -> u64 {
        u64::from(self.collisions)
    }

    fn navigation(&self) -> Option<&Navigation> {
        Some(self)
    }
}

/// The angle in (-π, π].
pub fn wrap_angle(a: f32) -> f32 {
    let two_pi = std::f32::consts::TAU;
    let mut a = a % two_pi;
    if a <= -std::f32::consts::PI {
        a += two_pi;
    } else if a > std::f32::consts::PI {
        a -= two_pi;
    }
    a
}
