//! What the report says of a handful of seeds: runs that collapsed or never learnt, logs that are
//! one run twice, and a bootstrap interval that tells a gap from seed noise.

use bpa_protocol::rng::Rng;

/// A run collapsed when its final average-100 lies more than this below its best (ours: the
/// issue's measure; none of the authors' 32 distinct runs falls more than 12.5).
pub const COLLAPSE_DROP: f64 = 50.0;
/// A run never learnt when its mean reward over all its episodes is under this (ours: a policy
/// that pushes one way whatever the state lasts about 9 to 30 steps).
pub const NEVER_LEARNT_BELOW: f64 = 50.0;
/// Two logs whose rewards agree in at least this share of their informative episodes are one
/// run logged twice (see [`distinct_runs`]).
pub const SAME_RUN_SHARE: f64 = 0.9;
/// Resamples of the bootstrap (ours), drawn from a fixed seed so the report repeats.
const BOOTSTRAP_DRAWS: usize = 10_000;
const BOOTSTRAP_SEED: u64 = 0x5eed_b007;

/// Whether a run's average-100 curve ends more than [`COLLAPSE_DROP`] below its best.
pub fn collapsed(average_100: &[f64]) -> bool {
    let best = average_100
        .iter()
        .copied()
        .fold(f64::NEG_INFINITY, f64::max);
    average_100
        .last()
        .is_some_and(|last| best - last > COLLAPSE_DROP)
}

/// Whether a run's mean reward is under [`NEVER_LEARNT_BELOW`].
pub fn never_learnt(mean_reward: f64) -> bool {
    mean_reward < NEVER_LEARNT_BELOW
}

/// Informative episodes (one of the two logs below the best reward any log reaches, the step
/// limit in CartPole) two logs need for [`distinct_runs`] to call them one run.
pub const SAME_RUN_MIN_EPISODES: usize = 20;

/// How many of `logs` are distinct runs, and the most episodes any two agree in. A log counts
/// once when it agrees with an earlier one in at least [`SAME_RUN_SHARE`] of the episodes where
/// either falls short of the step limit (at least [`SAME_RUN_MIN_EPISODES`] of them): two runs
/// that both balance to the limit agree there without being one run.
pub fn distinct_runs(logs: &[Vec<f64>]) -> (usize, usize) {
    let limit = logs
        .iter()
        .flatten()
        .copied()
        .fold(f64::NEG_INFINITY, f64::max);
    let (mut distinct, mut most_equal) = (0, 0);
    for (i, log) in logs.iter().enumerate() {
        let mut repeat = false;
        for earlier in &logs[..i] {
            let pairs = || log.iter().zip(earlier);
            most_equal = most_equal.max(pairs().filter(|(a, b)| a == b).count());
            let short = pairs().filter(|(a, b)| a.min(**b) < limit).count();
            let equal_short = pairs().filter(|(a, b)| a == b && **a < limit).count();
            repeat |= short >= SAME_RUN_MIN_EPISODES
                && equal_short as f64 >= SAME_RUN_SHARE * short as f64;
        }
        distinct += usize::from(!repeat);
    }
    (distinct, most_equal)
}

/// The 95 % percentile bootstrap interval of the mean of `values` (resampled with replacement);
/// `None` for fewer than two values.
pub fn mean_interval(values: &[f64]) -> Option<(f64, f64)> {
    if values.len() < 2 {
        return None;
    }
    let mut rng = Rng::new(BOOTSTRAP_SEED);
    let n = values.len();
    let mut means: Vec<f64> = (0..BOOTSTRAP_DRAWS)
        .map(|_| {
            (0..n)
                .map(|_| values[rng.below(n as u64) as usize])
                .sum::<f64>()
                / n as f64
        })
        .collect();
    means.sort_by(f64::total_cmp);
    let at = |q: f64| means[(q * (BOOTSTRAP_DRAWS - 1) as f64).round() as usize];
    Some((at(0.025), at(0.975)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_curve_that_ends_far_below_its_best_collapsed() {
        assert!(collapsed(&[10.0, 180.0, 120.0]));
        assert!(!collapsed(&[10.0, 180.0, 140.0]));
        assert!(!collapsed(&[]));
        assert!(never_learnt(28.1) && !never_learnt(146.0));
    }

    #[test]
    fn a_log_that_repeats_another_counts_once() {
        let a: Vec<f64> = (0..100).map(f64::from).collect();
        let mut b = a.clone();
        b[3] = -1.0;
        let c: Vec<f64> = (0..100).map(|x| f64::from(x) + 0.5).collect();
        assert_eq!(distinct_runs(&[a.clone(), b]), (1, 99));
        assert_eq!(distinct_runs(&[a, c]), (2, 0));
        // Two runs that reach the limit early agree everywhere after: not one run.
        let solved = |first: f64| -> Vec<f64> {
            (0..100)
                .map(|e| if e < 5 { first + f64::from(e) } else { 200.0 })
                .collect()
        };
        assert_eq!(distinct_runs(&[solved(10.0), solved(10.0)]).0, 2);
    }

    #[test]
    fn the_interval_holds_the_mean_and_narrows_with_agreeing_seeds() {
        let spread = [100.0, 150.0, 200.0, 120.0, 180.0];
        let (lo, hi) = mean_interval(&spread).unwrap();
        assert!(
            lo < 150.0 && 150.0 < hi && lo >= 100.0 && hi <= 200.0,
            "{lo} {hi}"
        );
        let (lo2, hi2) = mean_interval(&[149.0, 150.0, 151.0, 150.0, 150.0]).unwrap();
        assert!(hi2 - lo2 < 0.1 * (hi - lo), "{lo2} {hi2}");
        assert_eq!(mean_interval(&[3.0]), None);
    }
}
