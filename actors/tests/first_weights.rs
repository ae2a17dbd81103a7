//! An actor starts only with weights that load: a learner whose first answer is a record that
//! does not fit the network is counted as a bad record and asked again, over real zenoh sessions.

use std::sync::Arc;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

use burn::prelude::Device;
use serde_bytes::ByteBuf;
use zenoh::Wait;

use bpa_protocol::encode;
use bpa_protocol::keys::{Channel, Keys, Role};
use bpa_protocol::messages::{PolicyWeights, TransitionBatch};
use bpa_protocol::plan::{ActorAssignment, ExperimentConfig, Plan};
use bpa_protocol::session::loopback_pair;
use bpa_qnet::{NetShape, QNet};

fn plan() -> Plan {
    let preset = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../deploy/experiments/presets/paper.toml"
    ))
    .unwrap();
    let mut config: ExperimentConfig =
        toml::from_str(&format!("name = \"first-weights\"\n{preset}")).unwrap();
    config.seeds = vec![0];
    config.episodes = 1;
    config.warmup_episodes = 0;
    let runs = config.expand_runs();
    Plan { config, runs }
}

#[test]
fn a_first_record_that_does_not_load_is_counted_and_asked_for_again() {
    let plan = plan();
    let keys = Keys::new(&plan.config.name).unwrap();
    let (learner, actor) = loopback_pair().unwrap();

    // The stand-in learner: its token, and a weights queryable whose first answer is a record
    // of another network (4-16-2, not the preset's 4-24-24-2), every later one the right one.
    let _token = learner
        .liveliness()
        .declare_token(keys.alive_shard(Role::Learner, 0))
        .wait()
        .unwrap();
    let device = Device::flex();
    let net_bytes = |hidden: Vec<usize>| {
        QNet::seeded(&NetShape::mlp(4, hidden, 2), &device, 1)
            .unwrap()
            .to_bytes()
            .unwrap()
    };
    let record = |bytes: Vec<u8>| {
        encode(&PolicyWeights {
            run: 0,
            consumed: Vec::new(),
            episodes: Vec::new(),
            version: 0,
            updates: 0,
            record: ByteBuf::from(bytes),
            lease: 0,
        })
        .unwrap()
    };
    let right_net = net_bytes(vec![24, 24]);
    let (wrong, right) = (record(net_bytes(vec![16])), record(right_net.clone()));
    let asked = Arc::new(AtomicU32::new(0));
    let counter = asked.clone();
    let key = keys.run_channel(&plan.runs[0].name, Channel::Weights);
    let _queryable = learner
        .declare_queryable(&key)
        .callback(move |query| {
            let n = counter.fetch_add(1, Ordering::SeqCst);
            let payload = if n == 0 { wrong.clone() } else { right.clone() };
            let _ = query.reply(query.key_expr().clone(), payload).wait();
        })
        .wait()
        .unwrap();

    // It takes in the transitions and says so (weights with its count), as the learner does:
    // an actor finishes only once its transitions are in.
    let transitions = learner
        .declare_subscriber(keys.run_channel(&plan.runs[0].name, Channel::Transitions))
        .wait()
        .unwrap();
    let publisher = learner.declare_publisher(key.clone()).wait().unwrap();
    let good = right_net.clone();
    std::thread::spawn(move || {
        let mut taken = 0u64;
        while let Ok(sample) = transitions.recv() {
            let Ok(batch) = bpa_protocol::decode::<TransitionBatch>(&sample.payload().to_bytes())
            else {
                continue;
            };
            taken += batch.len() as u64;
            let weights = PolicyWeights {
                run: 0,
                version: 1,
                updates: 0,
                consumed: vec![taken],
                episodes: vec![1],
                record: ByteBuf::from(good.clone()),
                lease: 0,
            };
            let _ = publisher.put(encode(&weights).unwrap()).wait();
        }
    });
    let assignment = ActorAssignment {
        slots: vec![(0, 0)],
        leases: Default::default(),
    };
    let plan_for_actor = plan.clone();
    let handle = std::thread::spawn(move || {
        let report = bpa_actors::process::run(&plan_for_actor, &assignment, &actor);
        let _ = actor.close().wait();
        report
    });
    let report = handle
        .join()
        .unwrap()
        .expect("the actor finishes its episode");
    assert_eq!(report.episodes, 1);
    assert_eq!(
        report.rejected.get("weights/bad-record"),
        Some(&1),
        "{:?}",
        report.rejected
    );
    assert!(
        asked.load(Ordering::SeqCst) >= 2,
        "the actor asked again after the record that did not load"
    );
    std::thread::sleep(Duration::from_millis(50));
    learner.close().wait().unwrap();
}
