//! Garbage, truncated messages, a wrong protocol version on every channel of a running
//! experiment, and messages that decode but carry NaN or infinite values: nothing exits, each is
//! counted and logged once, the results are unchanged.

use bpa_tests as common;

use std::time::{Duration, Instant};

use common::*;
use zenoh::Wait;
use zenoh::qos::CongestionControl;

use bpa_protocol::keys::Channel;
use bpa_protocol::messages::{Control, EpisodeStats, PolicyWeights, TransitionBatch, f32_blob};
use bpa_protocol::{Keys, encode};

const RUN: &str = "cartpole-baseline-none-s0";

/// The zenoh id a process of the run logs as it starts (`Using ZID: …`).
fn zid_in_log(log: &std::path::Path) -> String {
    let find = || {
        let text = std::fs::read_to_string(log).ok()?;
        let at = text.find("Using ZID: ")? + "Using ZID: ".len();
        Some(text[at..].split_whitespace().next()?.to_string())
    };
    wait_until(
        &format!("the zenoh id in {}", log.display()),
        Duration::from_secs(30),
        || find().is_some(),
    );
    find().unwrap_or_default()
}

/// The three bad variants of a valid message: garbage, truncated, wrong version.
fn bad_variants(valid: Vec<u8>) -> [Vec<u8>; 3] {
    let truncated = valid[..valid.len() - 3].to_vec();
    let mut wrong_version = valid;
    wrong_version[2] = 99;
    [b"\x00\x13garbage\xff".to_vec(), truncated, wrong_version]
}

fn wait_until(what: &str, limit: Duration, mut ok: impl FnMut() -> bool) {
    let deadline = Instant::now() + limit;
    while !ok() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn bad_messages_on_every_channel_are_counted_and_change_nothing() {
    let dir = scratch("bad-input");
    let file = write_experiment(
        &dir,
        "bad-input",
        // The paper's preset, training every step: a few seconds of real learning.
        "preset = \"paper\"\nepisodes = 300\nseeds = [0]\n[dqn]\ntrain_every_steps = 1\n",
    );
    let (clean, dirty) = (dir.join("clean"), dir.join("dirty"));
    run_ok(&file, &clean, &["--no-progress"]);

    let endpoint = secure_endpoint();
    let mut child = spawn_run_listening(&file, &dirty, &endpoint, &[]);
    let csv = dirty.join("bad-input/runs").join(RUN).join("episodes.csv");
    wait_until("the first episode", Duration::from_secs(60), || {
        std::fs::read_to_string(&csv).is_ok_and(|t| t.lines().count() > 1)
    });

    // Participants gone wrong: each holds the keys of the role whose channel it spoils (an
    // outsider cannot join at all, and a role cannot put another's traffic:
    // tests/foreign_session.rs).
    let keys_dir = keys_of(&dirty.join("bad-input"));
    let session = participant(&endpoint, &keys_dir, "actor");
    let as_learner = participant(&endpoint, &keys_dir, "learner");
    let as_launcher = participant(&endpoint, &keys_dir, "launcher");
    let keys = Keys::new("bad-input").unwrap();
    let batch = TransitionBatch {
        run: 0,
        actor: 0,
        obs_dim: 4,
        states: vec![0u8; 32].into(),
        actions: vec![0u8, 1].into(),
        rewards: vec![0u8; 8].into(),
        next_states: vec![0u8; 32].into(),
        flags: vec![0u8, 2].into(),
        spans: vec![1u8, 0, 0, 0, 1, 0, 0, 0].into(),
        episodes_done: 0,
        lease: 0,
    };
    let weights = PolicyWeights {
        run: 0,
        consumed: Vec::new(),
        episodes: Vec::new(),
        version: 1_000,
        updates: 0,
        record: vec![7u8; 64].into(),
        lease: 0,
    };
    let stats = EpisodeStats {
        run: 0,
        actor: 0,
        episode: 0,
        recorded: true,
        reward: 500.0,
        steps: 500,
        decisions: 500,
        interactions: 0,
        reuses: 0,
        succeeded: false,
        collisions: 0,
        epsilon: 0.0,
        wall_ms: 0,
        lease: 0,
        reused_views: Vec::new().into(),
        reused_actions: Vec::new().into(),
    };
    let stop = Control::Stop {
        reason: "an impostor says stop".into(),
    };
    let channels = [
        (
            &session,
            keys.run_channel(RUN, Channel::Transitions),
            encode(&batch).unwrap(),
        ),
        (
            &as_learner,
            keys.run_channel(RUN, Channel::Weights),
            encode(&weights).unwrap(),
        ),
        (
            &session,
            keys.run_channel(RUN, Channel::Stats),
            encode(&stats).unwrap(),
        ),
        (&as_launcher, keys.control(), encode(&stop).unwrap()),
    ];
    // Several processes subscribe to control, and a publisher matches once any of them is
    // linked, while in peer mode each link forms on its own: wait until the impostor launcher
    // has linked up with the two processes whose counts are checked below.
    let logs = dirty.join("bad-input/logs");
    for log in ["learner.log", "actor-0.log"] {
        let zid = zid_in_log(&logs.join(log));
        wait_until(
            &format!("a link to the process of {log}"),
            Duration::from_secs(30),
            || {
                as_launcher
                    .info()
                    .peers_zid()
                    .wait()
                    .any(|z| z.to_string() == zid)
            },
        );
    }
    for (from, key, valid) in channels {
        let publisher = from
            .declare_publisher(key.clone())
            .congestion_control(CongestionControl::Block)
            .wait()
            .unwrap();
        wait_until(
            &format!("a subscriber on {key}"),
            Duration::from_secs(30),
            || {
                publisher
                    .matching_status()
                    .wait()
                    .is_ok_and(|m| m.matching())
            },
        );
        for bad in bad_variants(valid) {
            publisher.put(bad).wait().unwrap();
        }
    }

    // Values that decode but make no sense: a NaN reward in transitions, an infinite one in
    // an episode's stats.
    let mut nan_batch = batch.clone();
    nan_batch.rewards = f32_blob(&[f32::NAN, 0.0]);
    let mut inf_stats = stats.clone();
    inf_stats.reward = f64::INFINITY;
    for (key, bytes) in [
        (
            keys.run_channel(RUN, Channel::Transitions),
            encode(&nan_batch).unwrap(),
        ),
        (
            keys.run_channel(RUN, Channel::Stats),
            encode(&inf_stats).unwrap(),
        ),
    ] {
        session
            .put(key, bytes)
            .congestion_control(CongestionControl::Block)
            .wait()
            .unwrap();
    }

    assert_finishes(&mut child, Duration::from_secs(300));
    for s in [session, as_learner, as_launcher] {
        s.close().wait().unwrap();
    }

    // Correct results: the same episodes as the clean run (sync mode is deterministic).
    assert_eq!(
        episodes_without_wall(&clean.join("bad-input"), RUN),
        episodes_without_wall(&dirty.join("bad-input"), RUN)
    );

    // Counted once each, per process and channel.
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dirty.join("bad-input/summary.json")).unwrap(),
    )
    .unwrap();
    let rejected = |role: &str| -> serde_json::Value {
        summary["processes"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["role"] == role)
            .unwrap()["rejected"]
            .clone()
    };
    let expect = |channel: &str| {
        serde_json::json!({
            format!("{channel}/bad-magic"): 1, format!("{channel}/truncated"): 1, format!("{channel}/wrong-version"): 1
        })
    };
    let merged = |a: serde_json::Value, b: serde_json::Value| {
        let mut m = a.as_object().unwrap().clone();
        m.extend(b.as_object().unwrap().clone());
        serde_json::Value::Object(m)
    };
    let non_finite = |channel: &str| serde_json::json!({ format!("{channel}/non-finite"): 1 });
    assert_eq!(
        rejected("learner"),
        merged(
            merged(expect("control"), expect("transitions")),
            non_finite("transitions")
        )
    );
    assert_eq!(
        rejected("actor-0"),
        merged(expect("control"), expect("weights"))
    );
    assert_eq!(
        rejected("launcher"),
        merged(expect("stats"), non_finite("stats"))
    );

    // Logged once each.
    let log = std::fs::read_to_string(dirty.join("bad-input/logs/learner.log")).unwrap();
    assert_eq!(log.matches("rejected message").count(), 7, "{log}");
}
