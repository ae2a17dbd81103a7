//! The wire format, pinned: golden bytes of version 7 and the typed decode errors.

use bpa_protocol::messages::*;
use bpa_protocol::{DecodeError, MessageKind, PROTOCOL_VERSION, decode, encode};

fn stats() -> EpisodeStats {
    EpisodeStats {
        run: 2,
        actor: 1,
        episode: 300,
        recorded: true,
        reward: 195.0,
        steps: 195,
        decisions: 40,
        interactions: 7,
        reuses: 3,
        succeeded: true,
        collisions: 2,
        epsilon: 0.5,
        wall_ms: 12,
        lease: 2,
        reused_views: f32_blob(&[0.5, 0.0, 0.0, 0.0, -0.5, 0.0, 0.0, 0.0, 0.25, 0.0, 0.0, 0.0]),
        reused_actions: vec![1u8, 0, 1].into(),
    }
}

#[test]
fn golden_bytes_of_version_7() {
    assert_eq!(PROTOCOL_VERSION, 7);
    // magic "BP", version 7 (LE u16), kind 3, then postcard: varints, bool, f64 LE.
    assert_eq!(
        encode(&stats()).unwrap(),
        [
            b'B', b'P', 7, 0, 3, // envelope
            2, 1, 0xAC, 0x02, 1, // run, actor, episode 300 (varint), recorded
            0, 0, 0, 0, 0, 0x60, 0x68, 0x40, // reward 195.0
            0xC3, 0x01, 40, 7, 3, // steps 195 (varint), decisions, interactions, reuses
            1, 2, // succeeded, collisions (new in 7)
            0, 0, 0, 0, 0, 0, 0xE0, 0x3F, // epsilon 0.5
            12,   // wall_ms
            2,    // lease
            48, 0, 0, 0, 0x3F, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, // reused_views: 12 f32 …
            0, 0, 0, 0xBF, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, // … 0.5 | -0.5 | 0.25, zeros
            0, 0, 0x80, 0x3E, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, //
            3, 1, 0, 1, // reused_actions
        ]
    );
    assert_eq!(
        encode(&Control::Stop {
            reason: "ok".into()
        })
        .unwrap(),
        [b'B', b'P', 7, 0, 4, 0, 2, b'o', b'k']
    );
    // Advice rounds (new in 4): kinds 14 and 15, then the length of their list.
    assert_eq!(
        encode(&AdviceRound { queries: vec![] }).unwrap(),
        [b'B', b'P', 7, 0, 14, 0]
    );
    assert_eq!(
        encode(&AdviceRoundReply { replies: vec![] }).unwrap(),
        [b'B', b'P', 7, 0, 15, 0]
    );
    let batch = TransitionBatch {
        run: 0,
        actor: 0,
        obs_dim: 1,
        states: f32_blob(&[1.0]),
        actions: vec![1u8].into(),
        rewards: f32_blob(&[-1.0]),
        next_states: f32_blob(&[0.0]),
        flags: vec![FLAG_TERMINATED | FLAG_EPISODE_END].into(),
        spans: u32_blob(&[12]),
        episodes_done: 4,
        lease: 1,
    };
    assert_eq!(
        encode(&batch).unwrap(),
        [
            b'B', b'P', 7, 0, 1, 0, 0, 1, // envelope, run, actor, obs_dim
            4, 0, 0, 0x80, 0x3F, // states: [1.0] as a 4-byte blob
            1, 1, // actions
            4, 0, 0, 0x80, 0xBF, // rewards: [-1.0]
            4, 0, 0, 0, 0, // next_states
            1, 3, // flags
            4, 12, 0, 0, 0, // spans: [12] (new in 6)
            4, // episodes_done
            1, // lease
        ]
    );
    let weights = PolicyWeights {
        run: 1,
        version: 9,
        updates: 80,
        consumed: vec![5],
        episodes: vec![2],
        lease: 7,
        record: vec![1, 2, 3].into(),
    };
    assert_eq!(
        encode(&weights).unwrap(),
        [
            b'B', b'P', 7, 0, 2, 1, 9, 80, // envelope, run, version, updates
            1, 5, // consumed: [5]
            1, 2, // episodes: [2]
            7, // lease
            3, 1, 2, 3, // record
        ]
    );
    // The TensorBoard scalars (new in 7): kinds 16 and 17.
    let train = TrainMetrics {
        run: 1,
        updates: 130,
        loss: 0.5,
        mean_max_q: 2.0,
        learning_rate: 0.25,
    };
    assert_eq!(
        encode(&train).unwrap(),
        [
            b'B', b'P', 7, 0, 16, 1, 0x82, 0x01, // envelope, run, updates 130 (varint)
            0, 0, 0, 0x3F, 0, 0, 0, 0x40, // loss 0.5, mean_max_q 2.0 (f32 LE)
            0, 0, 0, 0, 0, 0, 0xD0, 0x3F, // learning_rate 0.25 (f64 LE)
        ]
    );
    let advisor = AdvisorMetrics {
        run: 3,
        answers: 300,
        ppr_entries: 4,
        ppr_live: 2,
    };
    assert_eq!(
        encode(&advisor).unwrap(),
        [b'B', b'P', 7, 0, 17, 3, 0xAC, 0x02, 4, 2]
    );
    assert_eq!(
        decode::<TrainMetrics>(&encode(&train).unwrap()).unwrap(),
        train
    );
    assert!(matches!(
        decode::<TrainMetrics>(&encode(&advisor).unwrap()),
        Err(DecodeError::WrongKind { got: 17, .. })
    ));
}

#[test]
fn every_message_round_trips() {
    for c in [
        Control::EndRun { run: 3 },
        Control::Rollback {
            run: 1,
            episode: 20,
            lease: 2,
        },
        Control::Restart {
            reason: "the learner died".into(),
        },
    ] {
        assert_eq!(decode::<Control>(&encode(&c).unwrap()).unwrap(), c);
    }
    let request = LeaseRequest {
        actor: "p12-00ff".into(),
        max_runs: 2,
    };
    assert_eq!(
        decode::<LeaseRequest>(&encode(&request).unwrap()).unwrap(),
        request
    );
    let grant = LeaseGrant {
        runs: vec![LeasedRun { run: 1, lease: 2 }],
        finished: false,
    };
    assert_eq!(
        decode::<LeaseGrant>(&encode(&grant).unwrap()).unwrap(),
        grant
    );
    let w = PolicyWeights {
        run: 1,
        consumed: Vec::new(),
        episodes: vec![9],
        lease: 0,
        version: 9,
        updates: 80,
        record: vec![1, 2, 3].into(),
    };
    assert_eq!(decode::<PolicyWeights>(&encode(&w).unwrap()).unwrap(), w);
    assert_eq!(
        decode::<EpisodeStats>(&encode(&stats()).unwrap()).unwrap(),
        stats()
    );
    let q = AdviceQuery {
        run: 0,
        actor: 1,
        envs: vec![0, 3],
        obs_dim: 1,
        states: f32_blob(&[0.5, 0.25]),
        steps: vec![10, 11],
        episodes: vec![3, 4],
        lease: 3,
        shown: None,
    };
    assert_eq!(decode::<AdviceQuery>(&encode(&q).unwrap()).unwrap(), q);
    let shown = StepView {
        episode: 2,
        step: 17,
        reward: 17.0,
        epsilon: 0.5,
        greedy: 1,
        touching: true,
        frame: vec![9u8; 12].into(),
    };
    let q = AdviceQuery {
        shown: Some(shown.clone()),
        ..q
    };
    assert_eq!(decode::<AdviceQuery>(&encode(&q).unwrap()).unwrap(), q);
    let h = HumanQuery {
        run: 1,
        state: f32_blob(&[0.5]),
        shown,
        oracle: 0,
        cluster: 3,
    };
    assert_eq!(decode::<HumanQuery>(&encode(&h).unwrap()).unwrap(), h);
    let a = HumanAnswer {
        run: 1,
        episode: 2,
        step: 17,
        held: false,
        action: Some(1),
        latency_ms: Some(240),
    };
    assert_eq!(decode::<HumanAnswer>(&encode(&a).unwrap()).unwrap(), a);
    let rec = AdviceRecord {
        run: 1,
        episode: 2,
        step: 17,
        wall_ms: 1_700_000_000_000,
        action: None,
        oracle_action: 1,
        cluster: 3,
        latency_ms: None,
    };
    assert_eq!(decode::<AdviceRecord>(&encode(&rec).unwrap()).unwrap(), rec);
    assert!(
        decode::<HumanAnswer>(&encode(&rec).unwrap()).is_err(),
        "kinds differ"
    );
    let r = AdviceReply {
        run: 0,
        advice: vec![
            Advice {
                env: 3,
                action: Some(1),
                cluster: 2,
                reuse: None,
            },
            Advice {
                env: 0,
                action: None,
                cluster: 0,
                reuse: Some(PprReuse {
                    action: 1,
                    probability: 0.75,
                }),
            },
        ],
        held: false,
    };
    assert_eq!(decode::<AdviceReply>(&encode(&r).unwrap()).unwrap(), r);
    let p = PprUpdate {
        run: 4,
        step: 99,
        entries: vec![PprEntry {
            cluster: 1,
            action: 0,
            probability: 0.75,
        }],
    };
    assert_eq!(decode::<PprUpdate>(&encode(&p).unwrap()).unwrap(), p);
}

#[test]
fn bad_input_gets_typed_errors() {
    let good = encode(&stats()).unwrap();
    assert!(matches!(
        decode::<EpisodeStats>(&[]),
        Err(DecodeError::Truncated(_))
    ));
    assert!(matches!(
        decode::<EpisodeStats>(b"BP\x01"),
        Err(DecodeError::Truncated(_))
    ));
    assert_eq!(
        decode::<EpisodeStats>(b"XX\x01\x00\x03"),
        Err(DecodeError::BadMagic)
    );
    let mut wrong = good.clone();
    wrong[2] = 1;
    assert_eq!(
        decode::<EpisodeStats>(&wrong),
        Err(DecodeError::WrongVersion {
            got: 1,
            expected: PROTOCOL_VERSION
        }),
        "a version-1 peer is told apart"
    );
    assert_eq!(
        decode::<PolicyWeights>(&good),
        Err(DecodeError::WrongKind {
            got: 3,
            expected: MessageKind::PolicyWeights
        })
    );
    for cut in 5..good.len() {
        assert!(
            matches!(
                decode::<EpisodeStats>(&good[..cut]),
                Err(DecodeError::Truncated(_))
            ),
            "cut at {cut}"
        );
    }
    let mut long = good.clone();
    long.extend_from_slice(&[0, 0]);
    assert_eq!(
        decode::<EpisodeStats>(&long),
        Err(DecodeError::TrailingBytes(2))
    );
    let huge = vec![0u8; bpa_protocol::codec::MAX_MESSAGE_BYTES + 1];
    assert!(matches!(
        decode::<EpisodeStats>(&huge),
        Err(DecodeError::TooLarge { .. })
    ));
    // A bool byte that is neither 0 nor 1 is malformed, not a panic.
    let mut bad_bool = good;
    bad_bool[9] = 7;
    assert!(matches!(
        decode::<EpisodeStats>(&bad_bool),
        Err(DecodeError::Malformed { .. })
    ));
}

#[test]
fn random_bytes_never_panic() {
    let mut rng = bpa_protocol::rng::Rng::new(11);
    for _ in 0..20_000 {
        let len = rng.below(64) as usize;
        let mut bytes: Vec<u8> = (0..len).map(|_| rng.next_u64() as u8).collect();
        if len >= 5 && rng.chance(0.5) {
            bytes[..5].copy_from_slice(&[b'B', b'P', 7, 0, 1 + rng.below(7) as u8]);
        }
        let _ = decode::<TransitionBatch>(&bytes);
        let _ = decode::<PolicyWeights>(&bytes);
        let _ = decode::<EpisodeStats>(&bytes);
        let _ = decode::<Control>(&bytes);
        let _ = decode::<AdviceReply>(&bytes);
    }
}

#[test]
fn values_that_decode_but_make_no_sense_are_found() {
    let mut batch = TransitionBatch {
        run: 0,
        actor: 0,
        obs_dim: 2,
        states: f32_blob(&[0.0, 1.0]),
        actions: vec![0u8].into(),
        rewards: f32_blob(&[1.0]),
        next_states: f32_blob(&[1.0, 2.0]),
        flags: vec![0].into(),
        spans: u32_blob(&[1]),
        episodes_done: 0,
        lease: 0,
    };
    assert_eq!(batch.first_non_finite(4), None);
    batch.next_states = f32_blob(&[1.0, f32::INFINITY]);
    assert_eq!(
        batch.first_non_finite(4).as_deref(),
        Some("next_states[1] is inf")
    );
    batch.rewards = f32_blob(&[f32::NAN]);
    assert_eq!(
        batch.first_non_finite(4).as_deref(),
        Some("rewards[0] is NaN")
    );
    let mut update = PprUpdate {
        run: 0,
        step: 1,
        entries: vec![PprEntry {
            cluster: 2,
            action: 1,
            probability: 0.8,
        }],
    };
    assert_eq!(update.first_bad_probability(), None);
    for bad in [f32::NAN, 1.5, -0.1] {
        update.entries[0].probability = bad;
        assert!(update.first_bad_probability().is_some(), "{bad}");
    }
}
