//! Arriving and leaving: human runs do not step until a page opens; a closed tab holds the run
//! (`on_leave = "pause"`) or lets it go on without advice (`"continue"`).

use bpa_tests as common;

use std::time::Duration;

use common::browser::{Browser, epoch_ms};
use common::human::{Launched, csv_rows};
use common::*;
use fantoccini::key::Key;

const RUN: &str = "cartpole-persistent-human-s0";

fn experiment_file(
    dir: &std::path::Path,
    name: &str,
    on_leave: &str,
    episodes: u32,
) -> std::path::PathBuf {
    write_experiment(
        dir,
        name,
        &format!(
            "preset = \"paper\"\nepisodes = {episodes}\nwarmup_episodes = 0\nseeds = [0]\n\
             [grid]\nagents = [\"persistent\"]\nadvisors = [\"human\", \"realistic\"]\n\
             [human]\nsteps_per_second = 50\non_leave = \"{on_leave}\"\n"
        ),
    )
}

async fn wait_for_answers(run: &Launched, at_least: u64) {
    let until = std::time::Instant::now() + Duration::from_secs(30);
    while run.answered(RUN) < at_least {
        assert!(
            std::time::Instant::now() < until,
            "fewer than {at_least} answers"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Puts bytes that are no `HumanQuery` to the human node, as a broken or foreign advisor might.
/// It holds the advisor's keys (a participant gone wrong, not an outsider).
fn ask_with_garbage(endpoint: &str, results: &std::path::Path, key: &str) {
    use zenoh::Wait;
    let session = common::participant(endpoint, &common::keys_of(results), "advisor");
    // A fresh session knows of no queryable yet: wait to see the human node, then for routes.
    let alive = "bpa/human-pause/alive/human";
    let until = std::time::Instant::now() + Duration::from_secs(20);
    loop {
        let tokens = session
            .liveliness()
            .get(alive)
            .timeout(Duration::from_millis(500))
            .wait();
        if tokens.is_ok_and(|t| t.recv().is_ok_and(|r| r.result().is_ok())) {
            break;
        }
        assert!(std::time::Instant::now() < until, "no human node seen");
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(500));
    let replies = session
        .get(key)
        .payload(b"not a message".to_vec())
        .timeout(Duration::from_secs(2))
        .wait()
        .expect("a query");
    while replies.recv().is_ok() {}
    let _ = session.close().wait();
}

#[tokio::test(flavor = "multi_thread")]
async fn without_a_page_the_run_waits_and_a_closed_tab_pauses_it() {
    let out = scratch("human-pause");
    let endpoint = format!("tls/127.0.0.1:{}", common::browser::free_port());
    let run = Launched::start(
        &experiment_file(&out, "human-pause", "pause", 3),
        &out,
        &["--listen", &endpoint],
    );
    // Until the learner, the advisor's fit and the actor are up and asking about step 0.
    let until = std::time::Instant::now() + Duration::from_secs(60);
    while run.run_status(RUN)["step"].is_null() {
        assert!(
            std::time::Instant::now() < until,
            "no query about the first step"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    tokio::time::sleep(Duration::from_secs(2)).await;
    let status = run.run_status(RUN);
    assert_eq!(status["status"], "waiting");
    assert_eq!(status["answered"], 0, "no page, no steps");
    assert_eq!(status["step"], 0, "the first step is on show, unanswered");
    let advice = run.results.join(format!("runs/{RUN}/advice.csv"));
    assert!(csv_rows(&advice).is_empty());
    // The simulated run of the same experiment is not held back.
    let simulated = run
        .results
        .join("runs/cartpole-persistent-realistic-s0/episodes.csv");
    let until = std::time::Instant::now() + Duration::from_secs(60);
    while csv_rows(&simulated).len() < 3 {
        assert!(
            std::time::Instant::now() < until,
            "the simulated run waited for the person"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert_eq!(run.answered(RUN), 0);
    // Garbage on the human node's key is counted and changes nothing.
    ask_with_garbage(
        &endpoint,
        &run.results,
        &format!("bpa/human-pause/{RUN}/human"),
    );
    let all = common::browser::get_json(
        run.port,
        &format!("/api/runs?token={}", common::human::TOKEN),
    );
    assert_eq!(all["rejected"]["human/bad-magic"], 1, "{all}");
    assert_eq!(run.run_status(RUN)["step"], 0);

    let browser = Browser::start().await;
    run.open_page(&browser, RUN).await;
    wait_for_answers(&run, 20).await;
    browser
        .client
        .goto("about:blank")
        .await
        .expect("leaving the page");
    tokio::time::sleep(Duration::from_millis(500)).await;
    let left = run.answered(RUN);
    assert_eq!(run.run_status(RUN)["status"], "left");
    tokio::time::sleep(Duration::from_secs(2)).await;
    assert_eq!(run.answered(RUN), left, "a closed tab holds the run");
    // Coming back lets it finish.
    run.open_page(&browser, RUN).await;
    let results = run.finish(Duration::from_secs(120));
    browser.close().await;
    assert_eq!(
        csv_rows(&results.join(format!("runs/{RUN}/episodes.csv"))).len(),
        3
    );
}

#[tokio::test(flavor = "multi_thread")]
async fn a_closed_tab_with_on_leave_continue_goes_on_without_advice() {
    let out = scratch("human-continue");
    let run = Launched::start(
        &experiment_file(&out, "human-continue", "continue", 8),
        &out,
        &[],
    );
    let browser = Browser::start().await;
    run.open_page(&browser, RUN).await;
    browser.key(Key::Right, true).await;
    wait_for_answers(&run, 10).await;
    // Leave with the key still down: the advice stops with the page.
    browser
        .client
        .goto("about:blank")
        .await
        .expect("leaving the page");
    let left_at = epoch_ms();
    let results = run.finish(Duration::from_secs(120));
    browser.close().await;
    let advice = csv_rows(&results.join(format!("runs/{RUN}/advice.csv")));
    let (before, after): (Vec<_>, Vec<_>) = advice
        .iter()
        .partition(|r| r[2].parse::<u64>().unwrap() < left_at + 100);
    assert!(
        before.iter().any(|r| r[3] == "1"),
        "advice while the page was open"
    );
    assert!(
        after.len() > 10,
        "the run went on: {} rows after leaving",
        after.len()
    );
    assert!(after.iter().all(|r| r[3].is_empty()), "and without advice");
}
