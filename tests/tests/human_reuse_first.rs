//! A reuse-first run advised by a person from real headless Chromium: a step whose cluster the
//! run's table keeps strongly enough is taken without asking, so the person is asked about fewer
//! steps than the run takes, and every step was either asked about or reused.

use bpa_tests as common;

use std::time::Duration;

use common::browser::Browser;
use common::human::{EpisodeTotals, Launched, csv_rows, episode_totals};
use common::*;
use fantoccini::key::Key;

const RUN: &str = "cartpole-reuse-first-human-s0";

#[tokio::test(flavor = "multi_thread")]
async fn a_reuse_first_run_spares_the_person_questions() {
    let out = scratch("human-reuse-first");
    let file = write_experiment(
        &out,
        "human-reuse-first",
        "preset = \"paper\"\nepisodes = 8\nwarmup_episodes = 0\nseeds = [0]\n\
         [grid]\nagents = [\"reuse-first\"]\nadvisors = [\"human\"]\n\
         [human]\nsteps_per_second = 20\n",
    );
    let run = Launched::start(&file, &out, &[]);
    let browser = Browser::start().await;
    run.open_page(&browser, RUN).await;
    browser.key(Key::Right, true).await;
    tokio::time::sleep(Duration::from_millis(2500)).await;
    browser.key(Key::Right, false).await;
    let results = run.finish(Duration::from_secs(180));
    browser.close().await;

    let episodes = csv_rows(&results.join(format!("runs/{RUN}/episodes.csv")));
    assert_eq!(episodes.len(), 8);
    let EpisodeTotals {
        steps,
        interactions,
        reuses,
    } = episode_totals(&episodes);
    let asked = csv_rows(&results.join(format!("runs/{RUN}/advice.csv"))).len() as u64;
    eprintln!("{asked} questions, {steps} steps, {interactions} interactions, {reuses} reuses");
    assert!(interactions > 0, "the person's advice was taken");
    assert!(asked < steps, "{asked} questions for {steps} steps");
    assert!(
        asked + reuses >= steps,
        "each step asked about or reused ({asked} + {reuses} of {steps})"
    );
}
