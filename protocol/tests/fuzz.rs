//! A structure-aware fuzz of every decoder: valid encodings of each message, mutated (bit flips,
//! truncations, extensions, length fields set huge, bytes overwritten, chunks spliced), 3 million
//! inputs from a fixed seed. Every input must come back as a message or an error: no
//! panic, and no allocation from a length field the bytes cannot back (the test would run out
//! of memory or time).

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::time::Instant;

use bpa_protocol::messages::*;
use bpa_protocol::rng::Rng;
use bpa_protocol::{Message, decode, encode};

/// Inputs per message kind (15 kinds: 3 × 10⁶ in all).
const PER_KIND: u64 = 200_000;

fn view() -> StepView {
    StepView {
        episode: 3,
        step: 17,
        reward: -1.5,
        epsilon: 0.25,
        greedy: 1,
        touching: false,
        frame: vec![9u8; 48].into(),
    }
}

fn query() -> AdviceQuery {
    AdviceQuery {
        run: 4,
        actor: 1,
        envs: vec![0, 1],
        obs_dim: 4,
        states: f32_blob(&[0.1, -0.2, 0.3, 0.4, 1.0, 2.0, 3.0, 4.0]),
        steps: vec![10, 11],
        episodes: vec![2, 2],
        lease: 3,
        shown: Some(view()),
    }
}

fn reply() -> AdviceReply {
    AdviceReply {
        run: 4,
        advice: vec![
            Advice {
                env: 0,
                action: Some(1),
                cluster: 2,
                reuse: None,
            },
            Advice {
                env: 1,
                action: None,
                cluster: 0,
                reuse: Some(PprReuse {
                    action: 0,
                    probability: 0.8,
                }),
            },
        ],
        held: false,
    }
}

/// One mutation of `valid`, chosen and shaped by `rng`.
fn mutate(valid: &[u8], rng: &mut Rng) -> Vec<u8> {
    let mut bytes = valid.to_vec();
    let at = |rng: &mut Rng, len: usize| rng.below(len.max(1) as u64) as usize;
    for _ in 0..=rng.below(3) {
        match rng.below(7) {
            0 => {
                // flip one bit
                if !bytes.is_empty() {
                    let i = at(rng, bytes.len());
                    bytes[i] ^= 1 << rng.below(8);
                }
            }
            1 => bytes.truncate(at(rng, bytes.len())),
            2 => {
                let extra = 1 + rng.below(16) as usize;
                bytes.extend((0..extra).map(|_| rng.below(256) as u8));
            }
            3 => {
                // a huge varint (a length or count of u32::MAX or u64::MAX) in place of a byte
                let i = at(rng, bytes.len()).min(bytes.len());
                let huge: &[u8] = if rng.chance(0.5) {
                    &[0xFF, 0xFF, 0xFF, 0xFF, 0x0F]
                } else {
                    &[0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0x01]
                };
                let end = (i + 1).min(bytes.len());
                bytes.splice(i..end, huge.iter().copied());
            }
            4 => {
                if !bytes.is_empty() {
                    let i = at(rng, bytes.len());
                    bytes[i] = rng.below(256) as u8;
                }
            }
            5 => {
                // copy a chunk of the message over another place in it
                if bytes.len() > 2 {
                    let (from, to) = (at(rng, bytes.len()), at(rng, bytes.len()));
                    let len = (1 + rng.below(8) as usize)
                        .min(bytes.len() - from)
                        .min(bytes.len() - to);
                    let chunk = bytes[from..from + len].to_vec();
                    bytes[to..to + len].copy_from_slice(&chunk);
                }
            }
            _ => {
                // drop a chunk from the middle
                if bytes.len() > 2 {
                    let from = at(rng, bytes.len());
                    let len = (1 + rng.below(8) as usize).min(bytes.len() - from);
                    bytes.drain(from..from + len);
                }
            }
        }
    }
    bytes
}

/// Decodes `PER_KIND` mutations of `sample`'s encoding; returns (inputs, decoded as messages).
fn fuzz<M: Message>(name: &str, sample: &M, seed: u64) -> (u64, u64) {
    let valid = encode(sample).unwrap();
    assert!(decode::<M>(&valid).is_ok(), "{name}: the sample decodes");
    let mut rng = Rng::new(seed);
    let mut decoded = 0;
    for i in 0..PER_KIND {
        let input = mutate(&valid, &mut rng);
        match catch_unwind(AssertUnwindSafe(|| decode::<M>(&input).is_ok())) {
            Ok(ok) => decoded += u64::from(ok),
            Err(_) => panic!(
                "{name}: input {i} panicked the decoder: {}",
                input.iter().map(|b| format!("{b:02x}")).collect::<String>()
            ),
        }
    }
    (PER_KIND, decoded)
}

#[test]
fn millions_of_mutated_messages_decode_or_fail_without_a_panic() {
    let start = Instant::now();
    let batch = TransitionBatch {
        run: 1,
        actor: 0,
        obs_dim: 2,
        states: f32_blob(&[0.5, 1.5, 2.5, 3.5]),
        actions: vec![0u8, 1].into(),
        rewards: f32_blob(&[1.0, -1.0]),
        next_states: f32_blob(&[1.5, 2.5, 3.5, 4.5]),
        flags: vec![0, FLAG_TERMINATED | FLAG_EPISODE_END].into(),
        spans: u32_blob(&[1, 30]),
        episodes_done: 7,
        lease: 2,
    };
    let weights = PolicyWeights {
        run: 1,
        consumed: vec![300, 12],
        episodes: vec![4, 1],
        version: 9,
        updates: 80,
        record: vec![1u8; 40].into(),
        lease: 2,
    };
    let stats = EpisodeStats {
        run: 2,
        actor: 1,
        episode: 300,
        recorded: true,
        reward: 195.0,
        steps: 195,
        decisions: 40,
        interactions: 7,
        reuses: 3,
        succeeded: false,
        collisions: 0,
        epsilon: 0.5,
        wall_ms: 12,
        lease: 2,
        reused_views: f32_blob(&[0.1; 12]),
        reused_actions: vec![1u8, 0, 1].into(),
    };
    let results = [
        fuzz("TransitionBatch", &batch, 1),
        fuzz("PolicyWeights", &weights, 2),
        fuzz("EpisodeStats", &stats, 3),
        fuzz(
            "Control",
            &Control::Rollback {
                run: 1,
                episode: 20,
                lease: 2,
            },
            4,
        ),
        fuzz("AdviceQuery", &query(), 5),
        fuzz("AdviceReply", &reply(), 6),
        fuzz(
            "AdviceRound",
            &AdviceRound {
                queries: vec![query(), query()],
            },
            7,
        ),
        fuzz(
            "AdviceRoundReply",
            &AdviceRoundReply {
                replies: vec![reply(), reply()],
            },
            8,
        ),
        fuzz(
            "PprUpdate",
            &PprUpdate {
                run: 3,
                step: 99,
                entries: vec![PprEntry {
                    cluster: 1,
                    action: 0,
                    probability: 0.75,
                }],
            },
            9,
        ),
        fuzz(
            "ClusterModel",
            &ClusterModel {
                obs_dim: 4,
                features: vec![0, 2],
                centroids: f32_blob(&[0.1, 0.2, 0.3, 0.4, 0.5, 0.6]),
            },
            10,
        ),
        fuzz(
            "HumanQuery",
            &HumanQuery {
                run: 5,
                state: f32_blob(&[0.0, 1.0, 2.0, 3.0]),
                shown: view(),
                oracle: 1,
                cluster: 2,
            },
            11,
        ),
        fuzz(
            "HumanAnswer",
            &HumanAnswer {
                run: 5,
                episode: 3,
                step: 17,
                held: false,
                action: Some(1),
                latency_ms: Some(640),
            },
            12,
        ),
        fuzz(
            "AdviceRecord",
            &AdviceRecord {
                run: 5,
                episode: 3,
                step: 17,
                wall_ms: 1_000,
                action: Some(1),
                oracle_action: 1,
                cluster: 2,
                latency_ms: Some(640),
            },
            13,
        ),
        fuzz(
            "LeaseRequest",
            &LeaseRequest {
                actor: "p12-00ff".into(),
                max_runs: 2,
            },
            14,
        ),
        fuzz(
            "LeaseGrant",
            &LeaseGrant {
                runs: vec![LeasedRun { run: 1, lease: 2 }],
                finished: false,
            },
            15,
        ),
    ];
    let inputs: u64 = results.iter().map(|r| r.0).sum();
    let decoded: u64 = results.iter().map(|r| r.1).sum();
    let seconds = start.elapsed().as_secs_f64();
    eprintln!(
        "fuzz: {inputs} inputs in {seconds:.2} s ({:.0} per second), {decoded} decoded as \
         messages, 0 panics",
        inputs as f64 / seconds
    );
    assert!(inputs >= 3_000_000);
    // The mutations reach past the envelope: some still decode (a flipped value, an equal
    // byte), most do not.
    assert!(
        decoded > 0 && decoded < inputs / 2,
        "{decoded} of {inputs} decoded"
    );
}
