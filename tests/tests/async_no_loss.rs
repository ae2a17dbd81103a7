//! Async actors never lose a transition: they hold back while the learner lags, and finish only
//! once it has taken in everything they sent; the report shows produced against consumed.

use bpa_tests as common;

use common::*;

#[test]
fn async_actors_finish_only_once_the_learner_took_in_all_they_produced() {
    let out = scratch("async-no-loss");
    let file = write_experiment(
        &out,
        "async-no-loss",
        "preset = \"tuned\"\nschedule = \"async\"\nepisodes = 200\nseeds = [0]\n\
         [actors]\nprocesses = 2\nper_run = 2\n",
    );
    run_ok(&file, &out, &["--no-progress"]);
    let dir = out.join("async-no-loss");
    let s = summary(&dir);
    let t = &s["transport"][0];
    let produced = t["produced"].as_u64().unwrap();
    let consumed = t["consumed"].as_u64().unwrap();
    assert!(produced > 2000, "{t}");
    assert_eq!(
        produced, consumed,
        "every transition the actors sent reached the replay"
    );
    let steps = total_steps(&s);
    assert!(
        produced >= steps,
        "at least every recorded step: {produced} < {steps}"
    );
    let learner = s["processes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["role"] == "learner")
        .unwrap();
    assert_eq!(learner["transitions"].as_u64().unwrap(), consumed);
    let per_actor: u64 = s["processes"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|p| p["role"].as_str().unwrap().starts_with("actor-"))
        .map(|p| p["transitions"].as_u64().unwrap())
        .sum();
    assert_eq!(per_actor, produced);
    let ratio = t["updates_per_transition"].as_f64().unwrap();
    assert!(
        ratio > 0.5 && ratio <= 1.0,
        "the tuned preset trains about once a step: {ratio}"
    );
    let report = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(
        report.contains(&format!(
            "| cartpole-baseline-none-s0 | {produced} | {consumed} |"
        )),
        "{report}"
    );
}
