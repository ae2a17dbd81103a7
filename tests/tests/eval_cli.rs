//! `bpa eval` and `bpa render` from the outside: the navigation oracle on every shipped layout,
//! the CartPole expert, the picture of an episode, and clear errors.

use bpa_tests as common;

use common::*;

fn eval_json(args: &[&str]) -> serde_json::Value {
    let out = bpa().arg("eval").args(args).arg("--json").output().unwrap();
    assert!(
        out.status.success(),
        "bpa eval {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON object")
}

#[test]
fn the_planner_reaches_the_goal_in_20_of_20_episodes_without_a_collision_on_every_layout() {
    for layout in ["rooms", "open", "corridor", "flat"] {
        let r = eval_json(&[
            "--env",
            "navigation",
            "--layout",
            layout,
            "--policy",
            "oracle",
            "--episodes",
            "20",
        ]);
        assert_eq!(r["episodes"], 20);
        assert_eq!(r["success_rate"], 1.0, "{layout}: {r}");
        assert_eq!(r["collisions"], 0, "{layout}: {r}");
        let steps = r["mean_steps"].as_f64().unwrap();
        assert!(steps > 10.0 && steps < 200.0, "{layout}: {r}");
        // Goal +1000, turns -0.1 each: the mean reward says how many turns it took.
        let reward = r["mean_reward"].as_f64().unwrap();
        assert!(
            reward > 1000.0 - 0.1 * steps - 1e-6 && reward < 1000.0,
            "{layout}: {r}"
        );
    }
}

#[test]
fn the_cartpole_expert_balances_every_episode() {
    let r = eval_json(&["--policy", "oracle", "--episodes", "10"]);
    assert_eq!(r["success_rate"], 1.0);
    assert_eq!(r["mean_steps"], 500.0);
}

#[test]
fn render_writes_a_png_of_one_episode() {
    let dir = scratch("render");
    let png = dir.join("episode.png");
    let out = bpa()
        .args(["render", "--env", "navigation", "--layout", "open", "--out"])
        .arg(&png)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[1..4], b"PNG");
    assert!(String::from_utf8_lossy(&out.stdout).contains("goal reached"));
}

#[test]
fn bad_arguments_are_errors_that_name_them() {
    let out = bpa()
        .args(["eval", "--env", "navigation", "--layout", "attic"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--layout") && err.contains("rooms, open, corridor"),
        "{err}"
    );
    let out = bpa()
        .args(["eval", "--policy", "/nowhere/checkpoints/x.bpk"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--policy"));
}
