//! Our event records, byte for byte against a file the real `tensorboard` package wrote
//! (`fixtures/make_tensorboard_golden.py`: tensorboard 2.22.0's RecordWriter and protobuf
//! classes): the same three events, a file version, three scalars at one step (one of them 0,
//! which must be written all the same), a session start.

use bpa_results::tensorboard::{
    Event, FILE_VERSION, SESSION_START, SessionLog, Summary, Value, What, event_record,
};

#[test]
fn our_records_are_the_bytes_tensorboard_writes() {
    let golden = include_bytes!("fixtures/tensorboard_golden.tfevents");
    let events = [
        Event {
            wall_time: 1_700_000_000.5,
            step: 0,
            what: Some(What::FileVersion(FILE_VERSION.into())),
        },
        Event {
            wall_time: 1_700_000_001.25,
            step: 3,
            what: Some(What::Summary(Summary {
                value: vec![
                    Value::scalar("rollout/ep_rew", 21.5),
                    Value::scalar("rollout/exploration_rate", 0.25),
                    Value::scalar("advice/reuses", 0.0),
                ],
            })),
        },
        Event {
            wall_time: 1_700_000_002.0,
            step: 2,
            what: Some(What::SessionLog(SessionLog {
                status: SESSION_START,
            })),
        },
    ];
    let ours: Vec<u8> = events.iter().flat_map(event_record).collect();
    assert_eq!(ours.len(), golden.len());
    assert_eq!(&ours[..], &golden[..], "the bytes differ");
}
