//! The advisor process over real zenoh sessions: advice, reuse across actors of a run, bad
//! queries counted and answered with nothing, `Stop`.

use std::time::{Duration, Instant};

use zenoh::Wait;

use bpa_protocol::keys::{Channel, Role};
use bpa_protocol::messages::{
    AdviceQuery, AdviceReply, AdviceRound, AdviceRoundReply, Control, PprUpdate, f32_blob,
};
use bpa_protocol::plan::{AgentKind, ExperimentConfig, Plan};
use bpa_protocol::session::loopback_pair;
use bpa_protocol::{Keys, decode, encode};

fn plan() -> Plan {
    let preset = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../deploy/experiments/presets/paper.toml"
    ))
    .unwrap();
    let mut config: ExperimentConfig =
        toml::from_str(&format!("name = \"advisor-test\"\n{preset}")).unwrap();
    config.seeds = vec![0, 1];
    config.grid.agents = vec![AgentKind::Persistent];
    config.grid.advisors = vec!["optimistic".into()];
    config.advice.clusters = 3;
    config.advice.fit_states = 3_000;
    let runs = config.expand_runs();
    Plan { config, runs }
}

fn ask_on<M: bpa_protocol::Message>(
    session: &zenoh::Session,
    key: &str,
    payload: Vec<u8>,
) -> Option<M> {
    let replies = session
        .get(key)
        .payload(payload)
        .timeout(Duration::from_millis(500))
        .wait()
        .unwrap();
    let mut out = None;
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            out = Some(decode::<M>(&sample.payload().to_bytes()).unwrap());
        }
    }
    out
}

fn ask(session: &zenoh::Session, key: &str, payload: Vec<u8>) -> Option<AdviceReply> {
    ask_on(session, key, payload)
}

#[test]
fn advisor_answers_shares_a_runs_table_and_survives_bad_queries() {
    let plan = plan();
    let (core, fitted) = bpa_advisor::process::build(&plan, None).unwrap();
    assert!(fitted.curve.is_none(), "k was fixed");
    assert_eq!(fitted.clusters.k(), 3);
    let (server, client) = loopback_pair().unwrap();
    let thread_plan = plan.clone();
    let handle = std::thread::spawn(move || {
        let report = bpa_advisor::process::run(
            &thread_plan,
            &server,
            core,
            bpa_protocol::shards::Shard::default(),
            false,
            None,
            &Default::default(),
        );
        let _ = server.close().wait();
        report
    });
    let keys = Keys::new("advisor-test").unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let tokens = client
            .liveliness()
            .get(keys.alive_shard(Role::Advisor, 0))
            .timeout(Duration::from_millis(200))
            .wait()
            .unwrap();
        if tokens.recv().is_ok() {
            break;
        }
        assert!(Instant::now() < deadline, "the advisor did not come up");
    }
    let run0 = keys.run_channel(&plan.runs[0].name, Channel::Advice);
    let run1 = keys.run_channel(&plan.runs[1].name, Channel::Advice);
    let query = |run: u32, actor: u32| AdviceQuery {
        run,
        actor,
        envs: vec![0],
        obs_dim: 4,
        states: f32_blob(&[0.0, 0.0, 0.05, 0.0]),
        steps: vec![0],
        episodes: vec![0],
        shown: None,
        lease: 0,
    };
    let first = ask(&client, &run0, encode(&query(0, 0)).unwrap()).expect("an answer");
    assert_eq!(
        first.advice[0].action,
        Some(1),
        "the optimistic advisor gives the expert's push right"
    );
    assert_eq!(first.advice[0].reuse, None);
    // Garbage and a query whose run disagrees with its key get no answer; nothing breaks.
    assert!(ask(&client, &run0, b"garbage".to_vec()).is_none());
    assert!(ask(&client, &run0, encode(&query(1, 0)).unwrap()).is_none());
    let second = ask(&client, &run0, encode(&query(0, 1)).unwrap()).expect("an answer");
    assert!(
        second.advice[0].reuse.is_some(),
        "actor 1 of run 0 sees actor 0's advice"
    );
    let other = ask(&client, &run1, encode(&query(1, 0)).unwrap()).expect("an answer");
    assert_eq!(other.advice[0].reuse, None, "run 1 has its own table");

    // An advice round: both runs in one query, answered in order in one reply; the PPR
    // changes of a run come merged on its `ppr` key.
    let ppr = client
        .declare_subscriber(keys.run_channel(&plan.runs[1].name, Channel::Ppr))
        .wait()
        .unwrap();
    let round = |queries: Vec<AdviceQuery>| encode(&AdviceRound { queries }).unwrap();
    let both: AdviceRoundReply = ask_on(
        &client,
        &keys.advice_round(0),
        round(vec![query(0, 2), query(1, 1)]),
    )
    .expect("a round's reply");
    assert_eq!(
        both.replies.iter().map(|r| r.run).collect::<Vec<_>>(),
        vec![0, 1]
    );
    assert!(
        both.replies[1].advice[0].reuse.is_some(),
        "run 1's table now"
    );
    let update = ppr
        .recv_timeout(Duration::from_secs(5))
        .ok()
        .flatten()
        .expect("run 1's PPR changes are published");
    let update = decode::<PprUpdate>(&update.payload().to_bytes()).unwrap();
    assert_eq!(update.run, 1);
    assert!(!update.entries.is_empty());
    // A query of a newer lease is the run's new actor, speaking before the launcher's
    // roll-back reached the advisor: the run goes back to where that query is (here afresh) and
    // is answered. A query of an older lease then has no reply in the round; the others do.
    let newer = AdviceQuery {
        lease: 5,
        ..query(1, 0)
    };
    let rolled: AdviceRoundReply = ask_on(
        &client,
        &keys.advice_round(0),
        round(vec![newer, query(0, 0)]),
    )
    .expect("a round's reply");
    assert_eq!(
        rolled.replies.iter().map(|r| r.run).collect::<Vec<_>>(),
        vec![1, 0]
    );
    assert!(
        rolled.replies[0].advice[0].reuse.is_none(),
        "run 1 starts again with an empty table"
    );
    let stale = AdviceQuery {
        lease: 4,
        ..query(1, 0)
    };
    let partial: AdviceRoundReply = ask_on(
        &client,
        &keys.advice_round(0),
        round(vec![stale, query(0, 0)]),
    )
    .expect("a round's reply");
    assert_eq!(
        partial.replies.iter().map(|r| r.run).collect::<Vec<_>>(),
        vec![0]
    );
    assert!(
        ask_on::<AdviceRoundReply>(&client, &keys.advice_round(0), b"garbage".to_vec()).is_none()
    );

    client
        .put(
            keys.control(),
            encode(&Control::Stop {
                reason: "test over".into(),
            })
            .unwrap(),
        )
        .wait()
        .unwrap();
    let report = handle.join().unwrap().unwrap();
    assert_eq!(report.queries, 8);
    assert_eq!(report.rejected.get("advice/bad-magic"), Some(&2));
    assert_eq!(report.rejected.get("advice/run-mismatch"), Some(&1));
    assert_eq!(report.rejected.get("advice/stale-lease"), Some(&1));
    client.close().wait().unwrap();
}
