//! The navigation domain's physics and rules, checked against the layout's own geometry.

use bpa_envs::env::Environment;
use bpa_envs::navigation::layout::{BUILT_IN, Obstacle};
use bpa_envs::navigation::render::{self, IMAGE_SIDE, POINTER, ROBOT};
use bpa_envs::navigation::*;
use bpa_protocol::rng::Rng;

fn env(layout: &str) -> Navigation {
    Navigation::new(Layout::load(layout).unwrap(), NavObservation::Image, 500)
}

/// Distance along a ray to the nearest box, by the slab method (no physics involved).
fn ray_to_boxes(solids: &[Obstacle], x: f32, y: f32, angle: f32) -> f32 {
    let (dx, dy) = (angle.cos(), angle.sin());
    let mut best = f32::INFINITY;
    for b in solids {
        let (mut t0, mut t1) = (0.0f32, f32::INFINITY);
        for (o, d, lo, hi) in [(x, dx, b.min[0], b.max[0]), (y, dy, b.min[1], b.max[1])] {
            if d.abs() < 1e-9 {
                if o < lo || o > hi {
                    t0 = f32::INFINITY;
                }
                continue;
            }
            let (a, c) = ((lo - o) / d, (hi - o) / d);
            t0 = t0.max(a.min(c));
            t1 = t1.min(a.max(c));
        }
        if t0 <= t1 {
            best = best.min(t0);
        }
    }
    best.min(SENSOR_RANGE)
}

fn clearance(solids: &[Obstacle], x: f32, y: f32) -> f32 {
    solids
        .iter()
        .map(|b| {
            let cx = x.clamp(b.min[0], b.max[0]);
            let cy = y.clamp(b.min[1], b.max[1]);
            ((x - cx).powi(2) + (y - cy).powi(2)).sqrt()
        })
        .fold(f32::INFINITY, f32::min)
}

/// Poses in free space, drawn from `seed`.
fn free_poses(layout: &Layout, n: usize, seed: u64) -> Vec<Pose2> {
    let solids = layout.solids();
    let mut rng = Rng::new(seed);
    let mut out = Vec::new();
    while out.len() < n {
        let x = rng.uniform(0.0, f64::from(layout.size[0])) as f32;
        let y = rng.uniform(0.0, f64::from(layout.size[1])) as f32;
        if clearance(&solids, x, y) > ROBOT_RADIUS + 0.05 {
            let heading = rng.uniform(-std::f64::consts::PI, std::f64::consts::PI) as f32;
            out.push(Pose2 { x, y, heading });
        }
    }
    out
}

#[test]
fn a_collision_costs_100_and_puts_the_robot_back_at_the_start() {
    let mut nav = env("rooms");
    nav.reset(&mut Rng::new(1));
    let start = nav.pose();
    // Face the top wall, 1 m away, and drive into it.
    nav.set_pose(Pose2 {
        x: 2.0,
        y: 9.0,
        heading: std::f32::consts::FRAC_PI_2,
    });
    let mut hit = None;
    for i in 0..10 {
        let out = nav.step(STRAIGHT);
        assert!(!out.terminated, "a collision does not end the episode");
        if out.reward != 0.0 {
            hit = Some((i, out.reward));
            break;
        }
    }
    let (i, reward) = hit.expect("the robot reached the wall");
    assert_eq!(reward, COLLISION_REWARD);
    assert!(i >= 2, "1 m at 0.3 m a step takes a few steps, took {i}");
    let back = nav.pose();
    assert!((back.x - start.x).abs() < 1e-4 && (back.y - start.y).abs() < 1e-4);
    assert_eq!(back.heading, start.heading);
    assert_eq!(nav.collisions, 1);
    // Free again: the next straight step costs nothing.
    assert_eq!(nav.step(STRAIGHT).reward, STRAIGHT_REWARD);
}

#[test]
fn the_goal_ends_the_episode_with_1000() {
    let mut nav = env("rooms");
    nav.reset(&mut Rng::new(2));
    let goal = nav.layout().goal;
    nav.set_pose(Pose2 {
        x: goal[0] - 1.2,
        y: goal[1],
        heading: 0.0,
    });
    let mut rewards = Vec::new();
    loop {
        let out = nav.step(STRAIGHT);
        rewards.push(out.reward);
        if out.terminated {
            break;
        }
        assert!(rewards.len() < 10, "never reached the goal: {rewards:?}");
    }
    assert_eq!(*rewards.last().unwrap(), GOAL_REWARD);
    assert!(rewards[..rewards.len() - 1].iter().all(|&r| r == 0.0));
}

#[test]
fn turns_cost_a_tenth_and_turn_in_place() {
    let mut nav = env("open");
    nav.reset(&mut Rng::new(3));
    let before = nav.pose();
    let out = nav.step(TURN_LEFT);
    assert_eq!(out.reward, TURN_REWARD);
    let after = nav.pose();
    assert_eq!((after.x, after.y), (before.x, before.y));
    let turned = wrap_angle(after.heading - before.heading);
    assert!((turned - TURN_DEG.to_radians()).abs() < 1e-5);
    assert_eq!(nav.step(TURN_RIGHT).reward, TURN_REWARD);
    assert!(wrap_angle(nav.pose().heading - before.heading).abs() < 1e-5);
}

#[test]
fn each_sensor_reads_the_distance_to_the_nearest_wall_in_front_within_1_percent() {
    for (name, _) in BUILT_IN {
        let mut nav = env(name);
        nav.reset(&mut Rng::new(4));
        let solids = nav.layout().solids();
        let spread = SENSOR_ANGLE_DEG.to_radians();
        for pose in free_poses(nav.layout(), 200, 5) {
            nav.set_pose(pose);
            let [left, right] = nav.sensors();
            let want_l = ray_to_boxes(&solids, pose.x, pose.y, pose.heading + spread);
            let want_r = ray_to_boxes(&solids, pose.x, pose.y, pose.heading - spread);
            for (got, want) in [(left, want_l), (right, want_r)] {
                assert!(
                    (got - want).abs() <= 0.01 * want,
                    "{name} at {pose:?}: sensor {got}, geometry {want}"
                );
            }
        }
    }
}

#[test]
fn the_image_shows_the_robot_where_the_physics_has_it() {
    let mut nav = env("rooms");
    nav.reset(&mut Rng::new(6));
    let mut obs = vec![0.0; nav.obs_dim()];
    let plane = IMAGE_SIDE * IMAGE_SIDE;
    for pose in free_poses(nav.layout(), 50, 7) {
        nav.set_pose(pose);
        // Move it by physics, then look.
        nav.step(STRAIGHT);
        let p = nav.pose();
        nav.observe(&mut obs);
        let rgb = |i: usize| [0, 1, 2].map(|c| (obs[c * plane + i] * 255.0).round() as u8);
        let (mut sum, mut pointer, mut n, mut m) = ((0.0, 0.0), (0.0, 0.0), 0.0, 0.0);
        for i in 0..plane {
            let (col, row) = ((i % IMAGE_SIDE) as f32 + 0.5, (i / IMAGE_SIDE) as f32 + 0.5);
            let c = rgb(i);
            if c == ROBOT {
                sum = (sum.0 + col, sum.1 + row);
                n += 1.0;
            }
            if c == POINTER {
                pointer = (pointer.0 + col, pointer.1 + row);
                m += 1.0;
            }
        }
        assert!(n > 0.0 && m > 0.0, "robot and pointer drawn at {p:?}");
        let (cx, cy) = (sum.0 / n, sum.1 / n);
        let (ex, ey) = render::to_pixel(nav.layout(), p.x, p.y);
        assert!(
            (cx - ex).abs() <= 1.0 && (cy - ey).abs() <= 1.0,
            "robot drawn at ({cx}, {cy}), physics says ({ex}, {ey})"
        );
        // The pointer lies ahead: the heading shows.
        let (nx, ny) = (pointer.0 / m - cx, -(pointer.1 / m - cy));
        let drawn = ny.atan2(nx);
        assert!(
            wrap_angle(drawn - p.heading).abs() < 0.3,
            "pointer at {drawn} rad, heading {}",
            p.heading
        );
    }
}

/// The agent sees only the image: a start that is off by 8° (the start's jitter is ±10°) must look
/// different from one that is not, or no image policy can tell which start needs a turn.
#[test]
fn a_small_turn_changes_the_image() {
    for name in ["flat", "rooms"] {
        let layout = Layout::load(name).unwrap();
        let heading = layout.start_heading_deg.to_radians();
        let at = |degrees: f32| {
            let pose = Pose2 {
                x: layout.start[0],
                y: layout.start[1],
                heading: heading + degrees.to_radians(),
            };
            render::render_rgb(&layout, pose)
        };
        let straight = at(0.0);
        for degrees in [-8.0, 8.0] {
            let turned = at(degrees);
            let changed = straight
                .chunks_exact(3)
                .zip(turned.chunks_exact(3))
                .filter(|(a, b)| a != b)
                .count();
            assert!(
                changed >= 6,
                "{name}: turning the start by {degrees}° changes {changed} pixels"
            );
        }
    }
}

#[test]
fn the_same_seed_and_actions_give_the_same_trajectory() {
    let run = |seed: u64| {
        let mut nav = env("corridor");
        let mut rng = Rng::new(seed);
        nav.reset(&mut rng);
        let mut actions = Rng::new(99);
        let mut trace = Vec::new();
        for _ in 0..300 {
            let out = nav.step(actions.below(3) as usize);
            let p = nav.pose();
            trace.push((p.x.to_bits(), p.y.to_bits(), out.reward.to_bits()));
        }
        trace
    };
    assert_eq!(run(8), run(8));
    assert_ne!(run(8), run(9), "the seed moves the start");
}
