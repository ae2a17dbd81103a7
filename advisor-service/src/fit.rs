//! Fitting the generalisation model the way the paper does: states visited by the oracle with
//! exploration noise, then k-means with k from the elbow method (or fixed).

use bpa_envs::cartpole::CartPole;
use bpa_envs::decide::NearObstacle;
use bpa_envs::env::Environment;
use bpa_envs::navigation::{Layout, NavObservation, Navigation, Pose2};
use bpa_protocol::rng::{Rng, SeedStream, derive_seed};

use crate::kmeans::{Clusters, Elbow, KMeansError, elbow, fit};
use crate::oracle::cartpole_expert;
use crate::planner::Planner;

/// How many clusters.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClusterCount {
    /// The knee of the SSE curve for k = 1..=k_max.
    Elbow {
        /// The largest k tried.
        k_max: usize,
    },
    /// This k.
    Fixed(usize),
}

/// `n` CartPole states (`n × 4`, flat) visited by the scripted expert, which takes a uniformly
/// random action with probability `noise`; episodes restart when they end.
pub fn cartpole_oracle_states(
    n: usize,
    noise: f64,
    angle_threshold_deg: f64,
    max_steps: u32,
    seed: u64,
) -> Vec<f64> {
    let mut env = CartPole::new(angle_threshold_deg, max_steps);
    let mut rng = Rng::new(derive_seed(seed, SeedStream::OracleStates, 0));
    env.reset(&mut rng);
    let mut states = Vec::with_capacity(n * 4);
    while states.len() < n * 4 {
        let s = env.state();
        states.extend_from_slice(&s);
        let action = if rng.chance(noise) {
            rng.below(2) as usize
        } else {
            cartpole_expert(&s)
        };
        let out = env.step(action);
        if out.terminated || out.truncated {
            env.reset(&mut rng);
        }
    }
    states
}

/// `n` advisor views of navigation states (`n × 5`: x, y, heading, left and right sensor)
/// visited by the planner, which takes a uniformly random action with probability `noise`;
/// episodes restart when they end. With `decide_within_m` (`env.decide = "near-obstacle"`)
/// only decisions are visited, as the robot drives straight by itself in between.
pub fn navigation_oracle_views(
    layout: &Layout,
    n: usize,
    noise: f64,
    max_steps: u32,
    decide_within_m: Option<f32>,
    seed: u64,
) -> Vec<f64> {
    let planner = Planner::new(layout);
    let nav = Navigation::new(layout.clone(), NavObservation::Sensors, max_steps);
    // Under the robot protocol only decisions are visited: the states an agent asks about.
    let mut env: Box<dyn Environment> = match decide_within_m {
        Some(clear_m) => Box::new(NearObstacle::new(nav, clear_m)),
        None => Box::new(nav),
    };
    let mut rng = Rng::new(derive_seed(seed, SeedStream::OracleStates, 0));
    env.reset(&mut rng);
    let mut view = Vec::new();
    let mut views = Vec::with_capacity(n * 5);
    while views.len() < n * 5 {
        env.advisor_view(&mut view);
        views.extend(view.iter().map(|&v| f64::from(v)));
        let action = if rng.chance(noise) {
            rng.below(3) as usize
        } else {
            // The advisor's view starts with the pose: x, y, heading.
            planner.action(Pose2 {
                x: view[0],
                y: view[1],
                heading: view[2],
            })
        };
        let out = env.step(action);
        if out.terminated || out.truncated {
            env.reset(&mut rng);
        }
    }
    views
}

/// Keeps the `features` of each `dim`-long row of `states`.
pub fn project(states: &[f64], dim: usize, features: &[usize]) -> Vec<f64> {
    states
        .chunks_exact(dim)
        .flat_map(|row| features.iter().map(|&i| row[i]))
        .collect()
}

/// The fitted model, and the elbow curve when k came from it.
pub fn fit_generalisation(
    states: &[f64],
    dim: usize,
    count: ClusterCount,
    seed: u64,
) -> Result<(Clusters, Option<Elbow>), KMeansError> {
    match count {
        ClusterCount::Fixed(k) => Ok((fit(states, dim, k, seed)?, None)),
        ClusterCount::Elbow { k_max } => {
            let (curve, mut fits) = elbow(states, dim, k_max, seed)?;
            let model = fits.swap_remove(curve.knee - 1);
            Ok((model, Some(curve)))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn oracle_states_are_reproducible_and_the_elbow_picks_a_small_k() {
        let a = cartpole_oracle_states(5_000, 0.3, 12.0, 500, 7);
        assert_eq!(a, cartpole_oracle_states(5_000, 0.3, 12.0, 500, 7));
        assert_eq!(a.len(), 20_000);
        let (model, curve) =
            fit_generalisation(&a, 4, ClusterCount::Elbow { k_max: 9 }, 0).unwrap();
        let curve = curve.unwrap();
        assert_eq!(model.k(), curve.knee);
        assert!((2..=5).contains(&curve.knee), "knee {}", curve.knee);
        let (fixed, none) = fit_generalisation(&a, 4, ClusterCount::Fixed(3), 0).unwrap();
        assert_eq!((fixed.k(), none), (3, None));
    }
}
