//! Fitting the generalisation model the way the paper does: on states visited by the
//! environment's expert with exploration noise (`bpa_envs::expert::expert_visits`), k-means with
//! k from the elbow method (or fixed).

use crate::kmeans::{Clusters, Elbow, KMeansError, elbow, fit};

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
    use bpa_envs::expert::{CartPoleExpert, expert_visits};

    #[test]
    fn oracle_states_are_reproducible_and_the_elbow_picks_a_small_k() {
        let env = bpa_protocol::plan::EnvConfig::cartpole(500);
        let visits = || expert_visits(&CartPoleExpert, &env, 5_000, 0.3, 7).unwrap();
        let a = visits();
        assert_eq!(a, visits());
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
