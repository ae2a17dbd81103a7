//! An experiment started with default settings admits only its own processes: a zenoh session
//! without the experiment's credentials that reaches its endpoint cannot join. Its puts on every
//! key and its answers to every query reach nobody; the episodes equal a clean run's, and no
//! process saw a message to reject.

mod common;

use std::time::{Duration, Instant};

use common::*;
use zenoh::Wait;

use bpa_protocol::session::{SessionArgs, free_loopback_port};

const RUN: &str = "cartpole-persistent-realistic-s0";

#[test]
fn a_session_without_credentials_cannot_join_or_change_a_run() {
    let dir = scratch("foreign");
    let file = write_experiment(
        &dir,
        "foreign",
        "preset = \"paper\"\nepisodes = 120\nseeds = [0]\n\
         [grid]\nagents = [\"persistent\"]\nadvisors = [\"realistic\"]\n\
         [advice]\nclusters = 3\nfit_states = 2000\ndeadline_ms = 20000\n",
    );
    let (clean, dirty) = (dir.join("clean"), dir.join("dirty"));
    run_ok(&file, &clean, &["--no-progress"]);

    let endpoint = format!("tcp/127.0.0.1:{}", free_loopback_port().unwrap());
    let mut child = spawn_run_listening(&file, &dirty, &endpoint, &[]);
    let csv = dirty.join("foreign/runs").join(RUN).join("episodes.csv");
    let deadline = Instant::now() + Duration::from_secs(60);
    while !std::fs::read_to_string(&csv).is_ok_and(|t| t.lines().count() > 1) {
        assert!(Instant::now() < deadline, "the dirty run did not start");
        std::thread::sleep(Duration::from_millis(20));
    }

    // The outsider: the endpoint, the key space, no credentials.
    let outsider = SessionArgs {
        connect: vec![endpoint],
        ..Default::default()
    }
    .open();
    if let Ok(session) = outsider {
        let seen = session
            .liveliness()
            .get("bpa/foreign/alive/**")
            .timeout(Duration::from_secs(2))
            .wait()
            .unwrap();
        let tokens: Vec<_> = seen.iter().filter(|r| r.result().is_ok()).collect();
        assert!(
            tokens.is_empty(),
            "the outsider saw the experiment's processes"
        );
        // Forged answers to every query, forged messages on every key.
        let queryable = session
            .declare_queryable("bpa/foreign/**")
            .callback(|query| {
                let key = query.key_expr().clone();
                let _ = query.reply(key, b"\x00\x13forged".to_vec()).wait();
            })
            .wait()
            .unwrap();
        let until = Instant::now() + Duration::from_secs(4);
        while Instant::now() < until {
            for key in [
                format!("bpa/foreign/{RUN}/weights"),
                format!("bpa/foreign/{RUN}/transitions"),
                format!("bpa/foreign/{RUN}/stats"),
                format!("bpa/foreign/{RUN}/ppr"),
                "bpa/foreign/control".to_string(),
            ] {
                session.put(key, b"\x00\x13forged".to_vec()).wait().unwrap();
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        drop(queryable);
        session.close().wait().unwrap();
    }

    assert_finishes(&mut child, Duration::from_secs(300));
    assert_eq!(
        episodes_without_wall(&clean.join("foreign"), RUN),
        episodes_without_wall(&dirty.join("foreign"), RUN),
        "the outsider changed the run"
    );
    let summary = summary(&dirty.join("foreign"));
    for process in summary["processes"].as_array().unwrap() {
        assert_eq!(
            process["rejected"],
            serde_json::json!({}),
            "{} was reached by the outsider",
            process["role"]
        );
    }
}
