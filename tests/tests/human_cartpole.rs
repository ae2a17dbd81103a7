//! A person advises a persistent CartPole run from real headless Chromium: the test holds the
//! page's arrow keys through WebDriver key actions, as a person would, and reads back what the
//! run recorded.

use bpa_tests as common;

use std::time::Duration;

use common::browser::{Browser, epoch_ms};
use common::human::{EpisodeTotals, Launched, csv_rows, episode_totals};
use common::*;
use fantoccini::key::Key;

const RUN: &str = "cartpole-persistent-human-s0";

/// ε stays 1, so that every step the person leaves alone explores, and reuses the PPR entry
/// the last advice left, whatever the seed's draws.
fn experiment_file(dir: &std::path::Path) -> std::path::PathBuf {
    write_experiment(
        dir,
        "human-cartpole",
        "preset = \"paper\"\nepisodes = 12\nwarmup_episodes = 0\nseeds = [0]\n\
         [grid]\nagents = [\"persistent\"]\nadvisors = [\"human\"]\n\
         [human]\nsteps_per_second = 20\n\
         [epsilon]\nschedule = \"linear\"\nstart = 1.0\nend = 1.0\nsteps = 1\n",
    )
}

/// Holds `key` for `ms`; returns when it went down and came up.
async fn hold(b: &Browser, key: Key, ms: u64) -> (u64, u64) {
    let down = epoch_ms();
    b.key(key, true).await;
    tokio::time::sleep(Duration::from_millis(ms)).await;
    let up = epoch_ms();
    b.key(key, false).await;
    (down, up)
}

#[tokio::test(flavor = "multi_thread")]
async fn a_person_in_the_browser_advises_a_persistent_cartpole_run() {
    let out = scratch("human-cartpole");
    let run = Launched::start(&experiment_file(&out), &out, &[]);
    let browser = Browser::start().await;
    run.open_page(&browser, RUN).await;
    let right_down = epoch_ms();
    browser.key(Key::Right, true).await;
    tokio::time::sleep(Duration::from_millis(1200)).await;
    // The page as the person sees it, a key held (the README's screenshot).
    let shot = browser.client.screenshot().await.expect("a screenshot");
    std::fs::write(out.join("human-page.png"), shot).unwrap();
    tokio::time::sleep(Duration::from_millis(1300)).await;
    let right = (right_down, epoch_ms());
    browser.key(Key::Right, false).await;
    let quiet_from = epoch_ms();
    tokio::time::sleep(Duration::from_millis(2500)).await;
    let quiet_to = epoch_ms();
    let left = hold(&browser, Key::Left, 2500).await;
    // No key from here to the end of the run.
    let results = run.finish(Duration::from_secs(180));
    browser.close().await;

    let episodes = csv_rows(&results.join(format!("runs/{RUN}/episodes.csv")));
    assert_eq!(episodes.len(), 12);
    let col = |row: &Vec<String>, i: usize| row[i].parse::<u64>().unwrap();
    let EpisodeTotals {
        steps,
        interactions,
        reuses,
    } = episode_totals(&episodes);
    assert!(interactions > 0, "the person's advice was taken");
    assert!(
        reuses > 0,
        "and reused from the PPR table when no key was held"
    );

    let advice = csv_rows(&results.join(format!("runs/{RUN}/advice.csv")));
    assert_eq!(
        advice.len() as u64,
        steps,
        "one row per step the person was asked about"
    );
    let advised: Vec<&Vec<String>> = advice.iter().filter(|r| !r[3].is_empty()).collect();
    assert_eq!(
        advised.len() as u64,
        interactions,
        "a row with an action per interaction"
    );
    // A margin for the key to travel and for the step that was due when it changed.
    let margin = 150;
    let within = |r: &Vec<String>, (from, to): (u64, u64)| {
        let t = col(r, 2);
        t > from + margin && t + margin < to
    };
    let rows_in = |span| {
        advice
            .iter()
            .filter(move |r| within(r, span))
            .collect::<Vec<_>>()
    };
    let pushed_right = rows_in(right);
    let quiet = rows_in((quiet_from, quiet_to));
    let pushed_left = rows_in(left);
    assert!(pushed_right.len() > 10 && quiet.len() > 10 && pushed_left.len() > 10);
    assert!(pushed_right.iter().all(|r| r[3] == "1"), "→ pushes right");
    assert!(pushed_left.iter().all(|r| r[3] == "0"), "← pushes left");
    assert!(
        quiet.iter().all(|r| r[3].is_empty()),
        "no key held, no advice"
    );
    // The report measures the person from advice.csv, beside the paper's profiles.
    let report = std::fs::read_to_string(results.join("report.md")).unwrap();
    let agree = advised.iter().filter(|r| r[3] == r[4]).count();
    let line = format!(
        "| {RUN} (person) | {steps} | {} | {:.1} % | {:.1} % |",
        advised.len(),
        100.0 * advised.len() as f64 / steps as f64,
        100.0 * agree as f64 / advised.len() as f64
    );
    assert!(report.contains(&line), "{line} in:\n{report}");
    assert!(report.contains("| realistic (paper) | | | 47.3 % | 94.9 % | |"));
    let summary = summary(&results);
    assert_eq!(
        summary["human_advisors"][0]["advised"],
        advised.len() as u64
    );
    // The pace: 20 steps a second while a key was held (the advisor's relay within it).
    let rate = pushed_right.len() as f64 / ((right.1 - right.0 - 2 * margin) as f64 / 1000.0);
    assert!((15.0..=22.0).contains(&rate), "{rate} steps/s");
}
