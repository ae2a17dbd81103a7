//! `[epsilon] random_before_learning_starts`: a stream acts uniformly at random (it never asks
//! its network) for its first `dqn.learning_starts` decisions, as Stable-Baselines3 does, and
//! from then on follows the schedule; without it the schedule holds from the first step.

use bpa_actors::stream::{Greedy, Stream, StreamState};
use bpa_protocol::plan::{EpsilonConfig, ExperimentConfig, Plan};
use bpa_qnet::NetError;

/// A network that always says action 0, and counts how often it was asked.
struct Counting(u64);

impl Greedy for Counting {
    fn greedy(&mut self, _obs: &[f32]) -> Result<usize, NetError> {
        self.0 += 1;
        Ok(0)
    }
}

fn plan(random_before_learning_starts: bool) -> Plan {
    let preset = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../deploy/experiments/presets/tuned.toml"
    ))
    .unwrap();
    let mut config: ExperimentConfig =
        toml::from_str(&format!("name = \"random-start\"\n{preset}")).unwrap();
    config.seeds = vec![0];
    config.episodes = 10_000;
    config.warmup_episodes = 0;
    config.dqn.learning_starts = 300;
    // ε 0 from the first step: every decision the schedule leaves to the network is greedy.
    config.epsilon = EpsilonConfig::Linear {
        start: 0.0,
        end: 0.0,
        steps: 1,
        random_before_learning_starts,
    };
    let runs = config.expand_runs();
    Plan { config, runs }
}

/// Plays run 0's stream for `decisions` decisions: how many the network was asked for, and how
/// many episodes ended.
fn play(plan: &Plan, decisions: u64) -> (u64, u64) {
    let mut stream = Stream::new(plan, 0, 0).unwrap();
    let mut net = Counting(0);
    let mut episodes = 0;
    while stream.total_steps() < decisions {
        assert_ne!(
            stream.state,
            StreamState::Finished,
            "the stream ran out of episodes"
        );
        // A sync stream waits for weights at each episode's start: these are always there.
        if stream.state != StreamState::Running {
            stream.weights_arrived(u64::MAX, u64::MAX);
        }
        if stream.step(&mut net, None, None).unwrap().is_some() {
            episodes += 1;
        }
    }
    (net.0, episodes)
}

#[test]
fn actions_are_uniform_until_learning_starts_then_the_schedule_holds() {
    assert_eq!(play(&plan(false), 500).0, 500, "ε 0: always greedy");
    assert_eq!(
        play(&plan(true), 500).0,
        200,
        "random for the first 300 decisions, greedy after"
    );
    // The random start plays both actions: a pole pushed one way only falls within ~10 steps,
    // so 300 random decisions last fewer episodes than 300 greedy ones would.
    let (asked, episodes) = play(&plan(true), 300);
    assert_eq!(
        asked, 0,
        "nothing asked of the network before learning starts"
    );
    assert!(episodes < 25, "{episodes} episodes in 300 random steps");
    let (_, pushed) = play(&plan(false), 300);
    assert!(
        pushed > episodes,
        "{pushed} episodes pushed one way, {episodes} random"
    );
}
