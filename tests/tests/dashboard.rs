//! `bpa run --dashboard`: a live page with one row per run whose curves grow as episodes end,
//! read in real headless Chromium, and its JSON endpoint.

use bpa_tests as common;

use std::time::Duration;

use common::browser::{Browser, get_json};
use common::human::{Launched, TOKEN};
use common::*;

fn episodes_done(status: &serde_json::Value) -> u64 {
    status["runs"]
        .as_array()
        .expect("runs")
        .iter()
        .map(|r| r["episodes_done"].as_u64().expect("episodes_done"))
        .sum()
}

#[tokio::test(flavor = "multi_thread")]
async fn the_dashboard_shows_every_run_and_its_curve_grows() {
    let out = scratch("dashboard");
    let file = write_experiment(
        &out,
        "dashboard-check",
        "preset = \"paper\"\nepisodes = 300\nwarmup_episodes = 0\nseeds = [0]\n\
         [grid]\nagents = [\"baseline\", \"persistent\"]\nadvisors = [\"realistic\"]\n",
    );
    let run = Launched::with_dashboard(&file, &out);
    let endpoint = format!("/api/status?token={TOKEN}");
    let refused = std::panic::catch_unwind(|| get_json(run.dashboard, "/api/status?token=wrong"));
    assert!(refused.is_err(), "the endpoint needs the token");

    let browser = Browser::start().await;
    browser
        .client
        .goto(&run.dashboard_url())
        .await
        .expect("opening the dashboard");
    browser
        .wait_until(
            "return document.querySelectorAll('tr.run').length === 2",
            Duration::from_secs(30),
        )
        .await;
    // Wait for the first episodes, then read twice, a moment apart.
    let until = std::time::Instant::now() + Duration::from_secs(60);
    while episodes_done(&get_json(run.dashboard, &endpoint)) < 5 {
        assert!(
            std::time::Instant::now() < until,
            "no episodes on the dashboard"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let first = get_json(run.dashboard, &endpoint);
    tokio::time::sleep(Duration::from_millis(600)).await;
    let shot_1 = browser.client.screenshot().await.expect("a screenshot");
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let second = get_json(run.dashboard, &endpoint);
    let shot_2 = browser.client.screenshot().await.expect("a screenshot");
    std::fs::write(out.join("dashboard-1.png"), &shot_1).unwrap();
    std::fs::write(out.join("dashboard-2.png"), &shot_2).unwrap();
    assert!(
        episodes_done(&second) > episodes_done(&first),
        "episode counts rise: {} then {}",
        episodes_done(&first),
        episodes_done(&second)
    );
    assert_ne!(shot_1, shot_2, "the page changed as episodes ended");
    let names: Vec<String> = second["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["run"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(
        names,
        [
            "cartpole-baseline-none-s0",
            "cartpole-persistent-realistic-s0"
        ]
    );
    let processes: Vec<&str> = second["processes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["role"].as_str().unwrap())
        .collect();
    for role in ["learner", "advisor", "actor-0"] {
        assert!(processes.contains(&role), "{role} in {processes:?}");
    }
    let rows_on_page = browser
        .eval("return Array.from(document.querySelectorAll('tr.run')).map(r => r.dataset.run)")
        .await;
    assert_eq!(rows_on_page, serde_json::json!(names));
    let curve = browser
        .eval("return document.querySelectorAll('tr.run svg path').length")
        .await;
    assert_eq!(curve, 2, "a curve per run");
    browser.close().await;
    run.finish(Duration::from_secs(300));
}
