//! Exploration schedules (docs/METHOD.md §1).

use bpa_protocol::plan::EpsilonConfig;

/// ε for episode `episode` (0-based, warm-up episodes included) after `steps` environment steps.
pub fn epsilon(config: &EpsilonConfig, episode: u64, steps: u64) -> f64 {
    match *config {
        EpsilonConfig::Paper { start, decay, min } => {
            // Authors' code: ε is multiplied by `decay` each episode and the value used is
            // max(min, min(ε, 1 - log10((episode + 1) · decay))).
            let decayed = start * decay.powi(episode.min(i32::MAX as u64) as i32);
            let log_term = 1.0 - ((episode as f64 + 1.0) * decay).log10();
            decayed.min(log_term).max(min)
        }
        EpsilonConfig::EpisodeDecay { start, decay, min } => {
            // Authors' robot: multiplied by `decay` at each episode's end while above `min`.
            let mut e = start;
            for _ in 0..episode {
                if e <= min {
                    break;
                }
                e *= decay;
            }
            e
        }
        EpsilonConfig::Linear {
            start,
            end,
            steps: span,
            ..
        } => {
            let frac = (steps as f64 / span as f64).min(1.0);
            start + (end - start) * frac
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_schedule_starts_at_one_and_reaches_its_floor_by_episode_ten() {
        let c = EpsilonConfig::Paper {
            start: 1.0,
            decay: 0.99,
            min: 0.01,
        };
        assert_eq!(epsilon(&c, 0, 0), 1.0);
        // 1 - log10(2 · 0.99) = 0.7033
        assert!((epsilon(&c, 1, 0) - (1.0 - (1.98f64).log10())).abs() < 1e-12);
        assert_eq!(epsilon(&c, 10, 0), 0.01);
        assert_eq!(epsilon(&c, 400, 0), 0.01);
    }

    #[test]
    fn episode_decay_multiplies_each_episode_until_it_is_at_its_floor() {
        let c = EpsilonConfig::EpisodeDecay {
            start: 1.0,
            decay: 0.99,
            min: 0.01,
        };
        assert_eq!(epsilon(&c, 0, 0), 1.0);
        assert!((epsilon(&c, 1, 0) - 0.99).abs() < 1e-15);
        assert!((epsilon(&c, 100, 0) - 0.99f64.powi(100)).abs() < 1e-12);
        // 0.99^458 = 0.01004 is still above the floor, so one more step: 0.99^459 = 0.00994,
        // where it stays (their `if self.epsilon > self.epsilon_min`).
        assert!((epsilon(&c, 459, 0) - 0.99f64.powi(459)).abs() < 1e-12);
        assert_eq!(epsilon(&c, 459, 0), epsilon(&c, 5000, 0));
        assert!(epsilon(&c, 459, 0) < 0.01);
    }

    #[test]
    fn linear_schedule_interpolates_then_holds() {
        let c = EpsilonConfig::Linear {
            start: 1.0,
            end: 0.05,
            steps: 100,
            random_before_learning_starts: false,
        };
        assert_eq!(epsilon(&c, 0, 0), 1.0);
        assert!((epsilon(&c, 0, 50) - 0.525).abs() < 1e-12);
        assert!((epsilon(&c, 3, 1000) - 0.05).abs() < 1e-12);
    }
}
