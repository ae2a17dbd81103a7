//! How a human session ends, as the person sees it in headless Chromium: "finished" with their
//! own figures and where the results are when the run ends; "connection lost" with a retry when
//! the node goes away mid-run, and the page back by itself once the node is.

use bpa_tests as common;

use std::time::Duration;

use common::browser::Browser;
use common::human::{Launched, csv_rows};
use common::*;
use fantoccini::key::Key;

const RUN: &str = "cartpole-persistent-human-s0";

fn experiment_file(
    dir: &std::path::Path,
    name: &str,
    episodes: u32,
    pace: u32,
) -> std::path::PathBuf {
    write_experiment(
        dir,
        name,
        &format!(
            "preset = \"paper\"\nepisodes = {episodes}\nwarmup_episodes = 0\nseeds = [0]\n\
             [grid]\nagents = [\"persistent\"]\nadvisors = [\"human\"]\n\
             [human]\nsteps_per_second = {pace}\n"
        ),
    )
}

/// The page's text of element `id`.
async fn text_of(browser: &Browser, id: &str) -> String {
    let v = browser
        .eval(&format!(
            "return document.getElementById('{id}').textContent"
        ))
        .await;
    v.as_str().unwrap_or_default().to_string()
}

#[tokio::test(flavor = "multi_thread")]
async fn the_page_says_finished_with_the_persons_figures_and_the_results_folder() {
    let out = scratch("human-end");
    let run = Launched::start(&experiment_file(&out, "human-end", 4, 40), &out, &[]);
    let browser = Browser::start().await;
    run.open_page(&browser, RUN).await;
    browser.key(Key::Right, true).await;
    tokio::time::sleep(Duration::from_millis(1500)).await;
    browser.key(Key::Right, false).await;
    let results = run.finish(Duration::from_secs(180));
    browser
        .wait_until("return window.bpa.end !== null", Duration::from_secs(10))
        .await;
    let shot = browser.client.screenshot().await.expect("a screenshot");
    std::fs::write(out.join("human-finished.png"), shot).unwrap();
    let badge = text_of(&browser, "status").await;
    let figures = text_of(&browser, "end-figures").await;
    let where_ = text_of(&browser, "end-results").await;
    let visible = browser
        .eval("return !document.getElementById('end').hidden && document.getElementById('lost').hidden")
        .await;
    browser.close().await;

    assert_eq!(badge, "finished");
    assert_eq!(
        visible,
        serde_json::json!(true),
        "the end notice shows, no lost connection"
    );
    // The figures are the report's: steps asked and advised, from the run's advice.csv.
    let advice = csv_rows(&results.join(format!("runs/{RUN}/advice.csv")));
    let advised: Vec<&Vec<String>> = advice.iter().filter(|r| !r[3].is_empty()).collect();
    let agree = advised.iter().filter(|r| r[3] == r[4]).count();
    assert!(!advised.is_empty(), "the held key advised");
    let n = advised.len();
    let asked = advice.len();
    let frequency = 100.0 * n as f64 / asked as f64;
    let accuracy = 100.0 * agree as f64 / n as f64;
    assert!(
        figures.contains(&format!(
            "asked about {asked} steps and advised {n} (frequency {frequency:.1} %); \
             {accuracy:.1} % of your advice agreed with the expert"
        )),
        "{figures}"
    );
    assert!(where_.contains(&results.display().to_string()), "{where_}");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_node_gone_mid_run_shows_connection_lost_and_the_page_comes_back_by_itself() {
    let out = scratch("human-lost");
    let run = Launched::start(&experiment_file(&out, "human-lost", 400, 20), &out, &[]);
    let browser = Browser::start().await;
    run.open_page(&browser, RUN).await;
    let node = processes_of(&run.results, "human");
    assert_eq!(node.len(), 1, "one human node: {node:?}");
    let killed = std::process::Command::new("kill")
        .args(["-KILL", &node[0].0.to_string()])
        .status()
        .expect("running kill");
    assert!(killed.success());
    browser
        .wait_until(
            "return document.getElementById('status').textContent === 'connection lost' \
             && !document.getElementById('lost').hidden",
            Duration::from_secs(10),
        )
        .await;
    let shot = browser.client.screenshot().await.expect("a screenshot");
    std::fs::write(out.join("human-lost.png"), shot).unwrap();
    let retry = text_of(&browser, "lost-retry").await;
    assert!(retry.contains("Trying again"), "{retry}");
    // The launcher starts the node again; the page finds it without a reload.
    browser
        .wait_until(
            "return document.getElementById('lost').hidden \
             && window.bpa.status !== null && window.bpa.status.status === 'running'",
            Duration::from_secs(90),
        )
        .await;
    let badge = text_of(&browser, "status").await;
    browser.close().await;
    assert_eq!(badge, "running");
}
