//! A person advises a persistent navigation run from real headless Chromium: the page shows the
//! 64×64 frame the agent sees, enlarged, and the robot is drawn where the physics has it.

use bpa_tests as common;

use std::time::Duration;

use bpa_envs::navigation::Layout;
use bpa_envs::navigation::render::{POINTER, ROBOT, to_pixel};
use common::browser::{Browser, epoch_ms};
use common::human::{Launched, csv_rows};
use common::*;
use fantoccini::Locator;
use fantoccini::key::Key;

const RUN: &str = "navigation-persistent-human-s0";

fn experiment_file(dir: &std::path::Path) -> std::path::PathBuf {
    write_experiment(
        dir,
        "human-navigation",
        "preset = \"paper\"\nepisodes = 5\nwarmup_episodes = 0\nseeds = [0]\nsolved_at = 500.0\n\
         [env]\nkind = \"navigation\"\nlayout = \"rooms\"\nobservation = \"image\"\nmax_steps = 60\n\
         [grid]\nagents = [\"persistent\"]\nadvisors = [\"human\"]\n\
         [dqn]\nconv_layers = [[4, 8], [8, 4], [16, 2]]\nhidden = [256]\nstored_reward = \"env\"\nreplay_capacity = 2000\n\
         batch_size = 32\nlearning_starts = 64\nfit_sample = 64\n\
         [advice]\nfit_states = 3000\n\
         [human]\nsteps_per_second = 20\n",
    )
}

#[tokio::test(flavor = "multi_thread")]
async fn a_person_in_the_browser_advises_a_navigation_run_and_sees_the_robot_where_it_is() {
    let out = scratch("human-navigation");
    let run = Launched::start(&experiment_file(&out), &out, &[]);
    let browser = Browser::start().await;
    run.open_page(&browser, RUN).await;

    // Hold still on one frame and look for the robot where the physics puts it.
    browser
        .client
        .find(Locator::Id("pause"))
        .await
        .unwrap()
        .click()
        .await
        .unwrap();
    browser
        .wait_until(
            "return window.bpa.status.status === 'paused'",
            Duration::from_secs(10),
        )
        .await;
    tokio::time::sleep(Duration::from_millis(400)).await;
    let layout = Layout::load("rooms").unwrap();
    let seen = browser
        .eval(
            "const f = window.bpa.frame, c = document.getElementById('stage');\
             const scale = c.width / 64;\
             return [f.state[0], f.state[1], scale, f.step];",
        )
        .await;
    let (x, y, scale) = (
        seen[0].as_f64().unwrap() as f32,
        seen[1].as_f64().unwrap() as f32,
        seen[2].as_f64().unwrap(),
    );
    let (col, row) = to_pixel(&layout, x, y);
    let (px, py) = (
        (col.floor() as f64 + 0.5) * scale,
        (row.floor() as f64 + 0.5) * scale,
    );
    let rgb = browser
        .eval(&format!(
            "const g = document.getElementById('stage').getContext('2d');\
             return Array.from(g.getImageData({}, {}, 1, 1).data.slice(0, 3));",
            px.floor(),
            py.floor()
        ))
        .await;
    let rgb: Vec<u8> = rgb
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as u8)
        .collect();
    // The robot's centre: its disk, or the heading pointer drawn from the centre.
    assert!(
        rgb == ROBOT.to_vec() || rgb == POINTER.to_vec(),
        "the robot's colours at ({x}, {y}) → pixel ({px}, {py}): {rgb:?}"
    );
    browser
        .client
        .find(Locator::Id("resume"))
        .await
        .unwrap()
        .click()
        .await
        .unwrap();

    let mut spans = Vec::new();
    for (key, action) in [(Key::Up, "0"), (Key::Left, "1"), (Key::Right, "2")] {
        let down = epoch_ms();
        browser.key(key, true).await;
        tokio::time::sleep(Duration::from_millis(1500)).await;
        let up = epoch_ms();
        browser.key(key, false).await;
        spans.push((down, up, action));
        tokio::time::sleep(Duration::from_millis(1000)).await;
    }
    let results = run.finish(Duration::from_secs(240));
    browser.close().await;

    let episodes = csv_rows(&results.join(format!("runs/{RUN}/episodes.csv")));
    assert_eq!(episodes.len(), 5);
    let interactions: u64 = episodes.iter().map(|r| r[3].parse::<u64>().unwrap()).sum();
    assert!(interactions > 0);
    let advice = csv_rows(&results.join(format!("runs/{RUN}/advice.csv")));
    let advised = advice.iter().filter(|r| !r[3].is_empty()).count() as u64;
    assert_eq!(
        advised, interactions,
        "a row with an action per interaction"
    );
    for (down, up, action) in spans {
        let rows: Vec<_> = advice
            .iter()
            .filter(|r| {
                let t = r[2].parse::<u64>().unwrap();
                t > down + 150 && t + 150 < up
            })
            .collect();
        assert!(rows.len() > 5, "key {action}: {} rows", rows.len());
        assert!(
            rows.iter().all(|r| r[3] == action),
            "key {action}: {rows:?}"
        );
    }
}
