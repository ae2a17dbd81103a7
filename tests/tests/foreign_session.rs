//! An experiment started with default settings admits only its own processes, each only to its
//! own traffic:
//! - a zenoh session that reaches its endpoint with TLS keys of another CA cannot join;
//! - a session with an actor's keys joins, but its weights, advice, PPR updates and control
//!   reach nobody (`bpa_protocol::access`).
//!
//! Either way the episodes equal a clean run's, and no process saw a message to reject.

use bpa_tests as common;

use std::time::{Duration, Instant};

use common::*;
use zenoh::Wait;

use bpa_protocol::session::SessionArgs;

const RUN: &str = "cartpole-persistent-realistic-s0";

/// An advised experiment of 120 episodes, run clean, then started again listening on a fresh
/// endpoint; returns (the clean results, the second run's results, its endpoint, its launcher).
fn clean_and_listening(
    name: &str,
) -> (
    std::path::PathBuf,
    std::path::PathBuf,
    String,
    std::process::Child,
) {
    let dir = scratch(name);
    let file = write_experiment(
        &dir,
        name,
        "preset = \"paper\"\nepisodes = 120\nseeds = [0]\n\
         [grid]\nagents = [\"persistent\"]\nadvisors = [\"realistic\"]\n\
         [advice]\nclusters = 3\nfit_states = 2000\ndeadline_ms = 20000\n",
    );
    let (clean, dirty) = (dir.join("clean"), dir.join("dirty"));
    run_ok(&file, &clean, &["--no-progress"]);
    let endpoint = secure_endpoint();
    let child = spawn_run_listening(&file, &dirty, &endpoint, &[]);
    let csv = dirty.join(name).join("runs").join(RUN).join("episodes.csv");
    let deadline = Instant::now() + Duration::from_secs(60);
    while !std::fs::read_to_string(&csv).is_ok_and(|t| t.lines().count() > 1) {
        assert!(Instant::now() < deadline, "the dirty run did not start");
        std::thread::sleep(Duration::from_millis(20));
    }
    (clean.join(name), dirty.join(name), endpoint, child)
}

/// The episodes equal the clean run's, and no process was reached by anything to reject.
fn assert_untouched(clean: &std::path::Path, dirty: &std::path::Path, who: &str) {
    assert_eq!(
        episodes_without_wall(clean, RUN),
        episodes_without_wall(dirty, RUN),
        "{who} changed the run"
    );
    for process in summary(dirty)["processes"].as_array().unwrap() {
        assert_eq!(
            process["rejected"],
            serde_json::json!({}),
            "{} was reached by {who}",
            process["role"]
        );
    }
}

#[test]
fn a_session_without_the_experiments_keys_cannot_join_or_change_a_run() {
    let (clean, dirty, endpoint, mut child) = clean_and_listening("foreign");
    // The outsider: the endpoint, the key space, and TLS keys of its own (another
    // experiment's CA), as a well-made stranger would bring.
    let own_keys = bpa_protocol::security::ensure(&clean.join("../strangers-keys")).unwrap();
    let outsider = SessionArgs {
        connect: vec![endpoint],
        secure: Some(own_keys),
        ..Default::default()
    }
    .as_identity("learner")
    .open();
    {
        let session = outsider.expect("a session of its own");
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
    assert_untouched(&clean, &dirty, "the outsider");
}

#[test]
fn a_session_with_an_actors_keys_cannot_do_another_roles_job() {
    let (clean, dirty, endpoint, mut child) = clean_and_listening("wrong-role");
    let session = participant(&endpoint, &keys_of(&dirty), "actor");
    // It is in: it sees the experiment's processes.
    let until = Instant::now() + Duration::from_secs(20);
    loop {
        let seen = session
            .liveliness()
            .get("bpa/wrong-role/alive/**")
            .timeout(Duration::from_secs(1))
            .wait()
            .unwrap();
        if seen.iter().filter(|r| r.result().is_ok()).count() >= 3 {
            break;
        }
        assert!(Instant::now() < until, "an actor's keys did not get in");
    }
    // Another role's jobs: answer advice, advice rounds, clusters and weights queries; put
    // weights, PPR updates and control; hold the learner's token.
    let queryables: Vec<_> = [
        "bpa/wrong-role/*/advice",
        "bpa/wrong-role/advice-round",
        "bpa/wrong-role/clusters",
        "bpa/wrong-role/*/weights",
    ]
    .into_iter()
    .map(|key| {
        session
            .declare_queryable(key)
            .callback(|query| {
                let key = query.key_expr().clone();
                let _ = query.reply(key, b"\x00\x13forged".to_vec()).wait();
            })
            .wait()
            .unwrap()
    })
    .collect();
    let token = session
        .liveliness()
        .declare_token("bpa/wrong-role/alive/learner")
        .wait()
        .unwrap();
    let until = Instant::now() + Duration::from_secs(4);
    while Instant::now() < until {
        for key in [
            format!("bpa/wrong-role/{RUN}/weights"),
            format!("bpa/wrong-role/{RUN}/ppr"),
            "bpa/wrong-role/control".to_string(),
        ] {
            session.put(key, b"\x00\x13forged".to_vec()).wait().unwrap();
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    drop((queryables, token));
    session.close().wait().unwrap();
    assert_finishes(&mut child, Duration::from_secs(300));
    assert_untouched(&clean, &dirty, "a session with an actor's keys");
}
