//! Simulated advisors (docs/METHOD.md §1): available with probability `frequency`; when available
//! they give the oracle's action with probability `accuracy`, otherwise another action
//! uniformly.

use bpa_protocol::rng::Rng;

/// A simulated advisor (the paper's profiles).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Profile {
    /// The probability of advising on a step.
    pub frequency: f64,
    /// The probability that the advice is the oracle's action.
    pub accuracy: f64,
}

/// The paper's three advisors (its interaction table).
pub const NAMED: [(&str, Profile); 3] = [
    (
        "optimistic",
        Profile {
            frequency: 1.0,
            accuracy: 1.0,
        },
    ),
    (
        "realistic",
        Profile {
            frequency: 0.47316,
            accuracy: 0.9487,
        },
    ),
    (
        "pessimistic",
        Profile {
            frequency: 0.23658,
            accuracy: 0.47435,
        },
    ),
];

impl Profile {
    /// The profile of `name` (`optimistic`, `realistic`, `pessimistic`, …), if there is one.
    pub fn named(name: &str) -> Option<Profile> {
        NAMED.iter().find(|(n, _)| *n == name).map(|(_, p)| *p)
    }

    /// The advice for one step, or `None` when the advisor is not available.
    pub fn advise(&self, rng: &mut Rng, oracle_action: usize, actions: usize) -> Option<usize> {
        if !rng.chance(self.frequency) {
            return None;
        }
        if actions < 2 || rng.chance(self.accuracy) {
            return Some(oracle_action);
        }
        let other = rng.below(actions as u64 - 1) as usize;
        Some(if other >= oracle_action {
            other + 1
        } else {
            other
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn advice_follows_frequency_and_accuracy() {
        let p = Profile::named("realistic").unwrap();
        let mut rng = Rng::new(9);
        let n = 200_000;
        let (mut given, mut right) = (0, 0);
        for i in 0..n {
            let oracle = i % 3;
            if let Some(a) = p.advise(&mut rng, oracle, 3) {
                given += 1;
                right += usize::from(a == oracle);
                assert!(a < 3);
            }
        }
        let freq = given as f64 / n as f64;
        let acc = right as f64 / given as f64;
        assert!((freq - 0.47316).abs() < 0.005, "{freq}");
        assert!((acc - 0.9487).abs() < 0.005, "{acc}");
        assert_eq!(
            Profile::named("optimistic").unwrap().advise(&mut rng, 1, 2),
            Some(1)
        );
        assert!(Profile::named("nobody").is_none());
    }
}
