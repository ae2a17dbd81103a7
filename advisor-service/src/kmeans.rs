//! The generalisation model: k-means on advisor-visited states (linfa-clustering), the elbow
//! curve and its knee (Kneedle). Nearest-centroid assignment is ours, so the hot path of a
//! query never touches linfa.

use linfa::prelude::*;
use linfa_clustering::KMeans;
use ndarray::Array2;
use rand_xoshiro::Xoshiro256Plus;
use rand_xoshiro::rand_core::SeedableRng;
use serde::{Deserialize, Serialize};

/// Restarts of k-means per k (scikit-learn's `n_init = 10`).
pub const N_RUNS: usize = 10;
/// scikit-learn's `tol`: it stops when the centroids' summed squared shift falls below `tol`
/// times the mean variance of the features. linfa stops when the shift's length falls below
/// its tolerance, so [`fit`] hands it `sqrt(tol × mean variance)`: the same rule. (Handing it
/// 1e-4 as it is asks for a shift 10^4 times smaller on CartPole's states, and more
/// iterations than scikit-learn makes.)
const SKLEARN_TOL: f64 = 1e-4;
const MAX_ITERATIONS: u64 = 300;

/// Why k-means could not fit.
#[derive(Debug, thiserror::Error)]
pub enum KMeansError {
    /// The values do not make whole rows.
    #[error("{0} values do not make rows of {1}")]
    Shape(usize, usize),
    /// Fewer states than clusters.
    #[error("k = {k} needs at least {k} states, got {n}")]
    TooFew {
        /// The clusters asked for.
        k: usize,
        /// The states given.
        n: usize,
    },
    /// linfa's error.
    #[error("k-means: {0}")]
    Fit(String),
}

/// A fitted model: one centroid per cluster.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Clusters {
    /// Values in one state.
    pub dim: usize,
    /// The k centroids.
    pub centroids: Vec<Vec<f64>>,
    /// Sum of squared distances of the fitted states to their centroids.
    pub sse: f64,
}

impl Clusters {
    /// The number of clusters.
    pub fn k(&self) -> usize {
        self.centroids.len()
    }

    /// Index of the nearest centroid.
    pub fn assign(&self, state: &[f64]) -> usize {
        let mut best = (0, f64::INFINITY);
        for (i, c) in self.centroids.iter().enumerate() {
            let d: f64 = c.iter().zip(state).map(|(a, b)| (a - b) * (a - b)).sum();
            if d < best.1 {
                best = (i, d);
            }
        }
        best.0
    }
}

/// Fits k-means with `k` clusters on `states` (`n × dim`, flat), best of [`N_RUNS`] restarts.
pub fn fit(states: &[f64], dim: usize, k: usize, seed: u64) -> Result<Clusters, KMeansError> {
    if dim == 0 || !states.len().is_multiple_of(dim) {
        return Err(KMeansError::Shape(states.len(), dim));
    }
    let n = states.len() / dim;
    if n < k || k == 0 {
        return Err(KMeansError::TooFew { k, n });
    }
    let records = Array2::from_shape_vec((n, dim), states.to_vec())
        .map_err(|e| KMeansError::Fit(e.to_string()))?;
    let tolerance = (SKLEARN_TOL * mean_variance(states, dim)).sqrt();
    let dataset = DatasetBase::from(records);
    let model = KMeans::params_with_rng(k, Xoshiro256Plus::seed_from_u64(seed))
        .n_runs(N_RUNS)
        .tolerance(tolerance.max(f64::MIN_POSITIVE))
        .max_n_iterations(MAX_ITERATIONS)
        .fit(&dataset)
        .map_err(|e| KMeansError::Fit(e.to_string()))?;
    let centroids = model
        .centroids()
        .rows()
        .into_iter()
        .map(|r| r.to_vec())
        .collect();
    // linfa's inertia is the mean squared distance; the elbow method wants the sum.
    Ok(Clusters {
        dim,
        centroids,
        sse: model.inertia() * n as f64,
    })
}

/// The mean over the `dim` features of their variance (population variance, as numpy's).
fn mean_variance(states: &[f64], dim: usize) -> f64 {
    let n = (states.len() / dim) as f64;
    let mut total = 0.0;
    for j in 0..dim {
        let column = states.iter().skip(j).step_by(dim);
        let mean = column.clone().sum::<f64>() / n;
        total += column.map(|v| (v - mean) * (v - mean)).sum::<f64>() / n;
    }
    total / dim as f64
}

/// The elbow curve for k = 1..=k_max and its knee.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Elbow {
    /// The k tried.
    pub k: Vec<usize>,
    /// The SSE at each k.
    pub sse: Vec<f64>,
    /// The knee (Kneedle).
    pub knee: usize,
}

/// The elbow curve of k-means fits for k = 1..=k_max and its knee, with every fit. The fits are
/// independent (each from `seed`), so they run on the machine's cores side by side: the same
/// models, bit for bit, as one after another, in a fraction of the time.
pub fn elbow(
    states: &[f64],
    dim: usize,
    k_max: usize,
    seed: u64,
) -> Result<(Elbow, Vec<Clusters>), KMeansError> {
    let threads = std::thread::available_parallelism()
        .map_or(1, usize::from)
        .clamp(1, k_max.max(1));
    // Each thread takes the largest k not yet taken (the larger k take longer), until none is left.
    let next = std::sync::atomic::AtomicUsize::new(k_max);
    let take = || {
        next.fetch_update(
            std::sync::atomic::Ordering::Relaxed,
            std::sync::atomic::Ordering::Relaxed,
            |k| k.checked_sub(1),
        )
        .ok() // the k taken, never 0
    };
    let mut done: Vec<(usize, Result<Clusters, KMeansError>)> = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..threads)
            .map(|_| {
                scope.spawn(|| {
                    std::iter::from_fn(take)
                        .map(|k| (k, fit(states, dim, k, seed)))
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        // A worker that panicked gives nothing: the count below tells.
        workers
            .into_iter()
            .filter_map(|w| w.join().ok())
            .flatten()
            .collect()
    });
    if done.len() != k_max {
        return Err(KMeansError::Fit("a k-means fit panicked".into()));
    }
    done.sort_by_key(|(k, _)| *k);
    let fits = done
        .into_iter()
        .map(|(_, fitted)| fitted)
        .collect::<Result<Vec<_>, _>>()?;
    let k: Vec<usize> = (1..=k_max).collect();
    let sse: Vec<f64> = fits.iter().map(|f| f.sse).collect();
    let knee = kneedle_convex_decreasing(&k, &sse);
    Ok((Elbow { k, sse, knee }, fits))
}

/// The knee of a convex, decreasing curve (Satopää et al. 2011, as `kneed` computes it):
/// normalise both axes to [0, 1], turn y into `1 - y`, and take the x where `y - x` peaks.
pub fn kneedle_convex_decreasing(x: &[usize], y: &[f64]) -> usize {
    if x.len() < 3 {
        return x.first().copied().unwrap_or(1);
    }
    let (x0, x1) = (x[0] as f64, x[x.len() - 1] as f64);
    let (ymin, ymax) = y
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(*v), hi.max(*v))
        });
    let span = (ymax - ymin).max(f64::MIN_POSITIVE);
    let mut best = (x[0], f64::NEG_INFINITY);
    for (xi, yi) in x.iter().zip(y) {
        let xn = (*xi as f64 - x0) / (x1 - x0);
        let yn = 1.0 - (yi - ymin) / span;
        if yn - xn > best.1 {
            best = (*xi, yn - xn);
        }
    }
    best.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_variance_is_numpys_population_variance_averaged_over_features() {
        // Columns [1, 2, 3, 4] (variance 1.25) and [10, 10, 10, 10] (variance 0).
        let rows = [1.0, 10.0, 2.0, 10.0, 3.0, 10.0, 4.0, 10.0];
        assert!((mean_variance(&rows, 2) - 0.625).abs() < 1e-12);
    }

    #[test]
    fn the_elbow_fits_side_by_side_what_one_by_one_fits() {
        // Three blobs in 2-D, from a fixed generator.
        let mut rng = bpa_protocol::rng::Rng::new(9);
        let states: Vec<f64> = (0..600)
            .flat_map(|i| {
                let centre = [[0.0, 0.0], [3.0, 1.0], [1.0, 4.0]][i % 3];
                [
                    centre[0] + rng.uniform(-0.5, 0.5),
                    centre[1] + rng.uniform(-0.5, 0.5),
                ]
            })
            .collect();
        let (curve, fits) = elbow(&states, 2, 6, 4).unwrap();
        assert_eq!(fits.len(), 6);
        for (i, model) in fits.iter().enumerate() {
            assert_eq!(model, &fit(&states, 2, i + 1, 4).unwrap(), "k = {}", i + 1);
            assert_eq!(curve.sse[i], model.sse);
        }
        assert_eq!(curve.knee, 3);
        assert!(
            elbow(&states[..4], 2, 6, 4).is_err(),
            "k above the number of states"
        );
    }

    #[test]
    fn kneedle_finds_the_bend() {
        let k: Vec<usize> = (1..=9).collect();
        // scikit-learn's SSE on the CartPole fixture: the knee is 3.
        let sse = [
            4708.8, 2974.6, 2102.3, 1638.0, 1410.3, 1221.0, 1105.4, 1017.8, 936.0,
        ];
        assert_eq!(kneedle_convex_decreasing(&k, &sse), 3);
        let sharp = [100.0, 10.0, 9.0, 8.0, 7.0, 6.0, 5.0, 4.0, 3.0];
        assert_eq!(kneedle_convex_decreasing(&k, &sharp), 2);
    }

    #[test]
    fn two_separated_blobs_make_two_clusters() {
        let mut states = Vec::new();
        for i in 0..50 {
            let e = (i as f64) * 0.001;
            states.extend_from_slice(&[0.0 + e, 0.0 - e]);
            states.extend_from_slice(&[5.0 - e, 5.0 + e]);
        }
        let c = fit(&states, 2, 2, 0).unwrap();
        assert_ne!(c.assign(&[0.1, 0.0]), c.assign(&[4.9, 5.1]));
        assert!(c.sse < 0.1, "{}", c.sse);
        assert!(
            fit(&states, 3, 2, 0).is_err(),
            "200 values are not rows of 3"
        );
    }
}
