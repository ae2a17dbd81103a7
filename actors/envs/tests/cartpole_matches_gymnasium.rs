//! Replays gymnasium 1.4's CartPole-v1 transitions through our environment.

use std::path::PathBuf;

use bpa_envs::cartpole::CartPole;

/// The fixture to replay, and whether it is the shipped one (whose length is known).
fn fixture() -> (PathBuf, bool) {
    match std::env::var_os("BPA_CARTPOLE_FIXTURE") {
        Some(p) => (PathBuf::from(p), false),
        None => (
            PathBuf::from(env!("CARGO_MANIFEST_DIR"))
                .join("../../tests/fixtures/cartpole_v1_transitions.csv"),
            true,
        ),
    }
}

#[test]
fn cartpole_matches_gymnasium() {
    let (path, shipped) = fixture();
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| {
        panic!(
            "{}: {e} (set BPA_CARTPOLE_FIXTURE to the fixture's path)",
            path.display()
        )
    });
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .unwrap_or_else(|| panic!("no column {name}"))
    };
    let state_cols = ["x", "x_dot", "theta", "theta_dot"].map(col);
    let next_cols = ["next_x", "next_x_dot", "next_theta", "next_theta_dot"].map(col);
    let (action_col, term_col) = (col("action"), col("terminated"));

    let mut env = CartPole::new(12.0, 500);
    let (mut rows, mut terminations, mut worst) = (0, 0, 0.0f64);
    for line in lines.filter(|l| !l.trim().is_empty()) {
        let f: Vec<&str> = line.split(',').collect();
        let num = |i: usize| {
            f[i].parse::<f64>()
                .unwrap_or_else(|e| panic!("{line}: {e}"))
        };
        env.set_state(state_cols.map(num));
        let terminated = env.advance(num(action_col) as usize);
        let ours = env.state();
        for (k, &c) in next_cols.iter().enumerate() {
            let diff = (ours[k] - num(c)).abs();
            worst = worst.max(diff);
            assert!(
                diff <= 1e-9,
                "row {rows}: next state {k} is {} but gymnasium has {}",
                ours[k],
                num(c)
            );
        }
        let expected = num(term_col) != 0.0;
        assert_eq!(terminated, expected, "row {rows}: termination flag differs");
        terminations += usize::from(expected);
        rows += 1;
    }
    if shipped {
        assert_eq!(rows, 3100, "the shipped fixture holds 3 100 transitions");
    }
    assert!(rows > 0, "{}: no transitions", path.display());
    assert!(terminations > 0, "the fixture must exercise terminations");
    eprintln!("{rows} transitions, {terminations} terminations, largest difference {worst:e}");
}

#[test]
fn fifteen_degree_variant_terminates_later_than_twelve() {
    // Pole leaning 13°: past gymnasium's 12° threshold, inside the paper's 15°.
    let lean = 13f64.to_radians();
    let mut twelve = CartPole::new(12.0, 200);
    let mut fifteen = CartPole::new(15.0, 200);
    twelve.set_state([0.0, 0.0, lean, 0.0]);
    fifteen.set_state([0.0, 0.0, lean, 0.0]);
    assert!(twelve.advance(1));
    assert!(!fifteen.advance(1));
}
