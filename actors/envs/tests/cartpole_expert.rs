//! The scripted expert balances CartPole-v1 for 500 steps from every initial state of the
//! gymnasium fixture's episodes.

use std::path::PathBuf;

use bpa_envs::cartpole::CartPole;
use bpa_envs::cartpole::cartpole_expert;

fn fixture() -> PathBuf {
    match std::env::var_os("BPA_CARTPOLE_FIXTURE") {
        Some(p) => PathBuf::from(p),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../../tests/fixtures/cartpole_v1_transitions.csv"),
    }
}

#[test]
fn expert_balances_for_500_steps_from_every_fixture_start() {
    let text = std::fs::read_to_string(fixture()).expect("fixture");
    let starts: Vec<[f64; 4]> = text
        .lines()
        .skip(1)
        .filter(|l| l.split(',').nth(1) == Some("0"))
        .map(|l| {
            let f: Vec<f64> = l.split(',').map(|v| v.parse().unwrap()).collect();
            [f[2], f[3], f[4], f[5]]
        })
        .collect();
    if std::env::var_os("BPA_CARTPOLE_FIXTURE").is_none() {
        assert_eq!(
            starts.len(),
            10,
            "one start per episode of the shipped fixture"
        );
    }
    assert!(!starts.is_empty(), "the fixture has no episode starts");
    for (episode, start) in starts.iter().enumerate() {
        let mut env = CartPole::new(12.0, 500);
        env.set_state(*start);
        for step in 0..500 {
            let action = cartpole_expert(&env.state());
            assert!(
                !env.advance(action),
                "episode {episode}: the pole fell at step {step}"
            );
        }
    }
}
