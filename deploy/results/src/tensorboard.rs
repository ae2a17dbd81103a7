//! TensorBoard event files of our own making: each record is its length (u64, little-endian),
//! the masked CRC-32C of those 8 bytes, the payload (an `Event` protobuf), and the payload's
//! masked CRC-32C, the framing of TensorFlow's `RecordWriter`. The messages are the few fields
//! of `tensorboard/compat/proto/{event,summary}.proto` we write, as `prost` types (no `protoc`).
//! `tests/tensorboard_golden.rs` checks the bytes against a file the `tensorboard` package wrote.
//!
//! A writer opens a new file (`events.out.tfevents.<seconds>.<host>.<pid>.<n>`), whose first
//! event names the format. [`EventWriter::restart_at`] writes a `SessionLog` START: TensorBoard's
//! reader then drops what earlier files hold at that step and after (a run rolled back to its
//! checkpoint shows every episode once). What a run's files hold, and where: [`RunEvents`].

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use prost::Message;

/// The first event of every file.
pub const FILE_VERSION: &str = "brain.Event:2";

/// `tensorflow.Event`: the fields we write.
#[derive(Clone, PartialEq, prost::Message)]
pub struct Event {
    /// Seconds since the epoch.
    #[prost(double, tag = "1")]
    pub wall_time: f64,
    /// The x of every scalar in it.
    #[prost(int64, tag = "2")]
    pub step: i64,
    /// What the event carries.
    #[prost(oneof = "What", tags = "3, 5, 7")]
    pub what: Option<What>,
}

/// `Event.what`.
#[derive(Clone, PartialEq, prost::Oneof)]
pub enum What {
    /// The format, in a file's first event.
    #[prost(string, tag = "3")]
    FileVersion(String),
    /// Scalars.
    #[prost(message, tag = "5")]
    Summary(Summary),
    /// A session's start (the purge of what comes after its step).
    #[prost(message, tag = "7")]
    SessionLog(SessionLog),
}

/// `tensorflow.Summary`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct Summary {
    /// One per tag.
    #[prost(message, repeated, tag = "1")]
    pub value: Vec<Value>,
}

/// `tensorflow.Summary.Value` with a `simple_value`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct Value {
    /// The scalar's name (`rollout/ep_rew`).
    #[prost(string, tag = "1")]
    pub tag: String,
    /// The scalar: in the proto's `oneof value`, so that a 0 is written too (a plain proto3
    /// float of 0 is left out, and the reader would see no scalar at all).
    #[prost(oneof = "Scalar", tags = "2")]
    pub value: Option<Scalar>,
}

/// `Summary.Value.value`: the one kind we write.
#[derive(Clone, PartialEq, prost::Oneof)]
pub enum Scalar {
    /// `simple_value`.
    #[prost(float, tag = "2")]
    SimpleValue(f32),
}

impl Value {
    /// The scalar `v` under `tag`.
    pub fn scalar(tag: &str, v: f32) -> Value {
        Value {
            tag: tag.to_string(),
            value: Some(Scalar::SimpleValue(v)),
        }
    }
}

/// `tensorflow.SessionLog`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct SessionLog {
    /// `START` = 1.
    #[prost(int32, tag = "1")]
    pub status: i32,
}

/// `SessionLog.START`.
pub const SESSION_START: i32 = 1;

/// Masked CRC-32C, as TFRecord frames use it.
fn masked_crc(bytes: &[u8]) -> u32 {
    let crc = crc32c::crc32c(bytes);
    (crc.rotate_right(15)).wrapping_add(0xa282_ead8)
}

/// One framed record.
pub fn record(payload: &[u8]) -> Vec<u8> {
    let len = (payload.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(payload.len() + 16);
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc(&len).to_le_bytes());
    out.extend_from_slice(payload);
    out.extend_from_slice(&masked_crc(payload).to_le_bytes());
    out
}

/// The record of `event`.
pub fn event_record(event: &Event) -> Vec<u8> {
    record(&event.encode_to_vec())
}

/// Seconds since the epoch, now.
fn now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// An open event file of one run.
pub struct EventWriter {
    path: PathBuf,
    file: File,
}

impl EventWriter {
    /// A new event file in `dir` (made if missing), its first event the format's.
    pub fn create(dir: &Path) -> std::io::Result<EventWriter> {
        std::fs::create_dir_all(dir)?;
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
            .map(|h| h.trim().to_string())
            .unwrap_or_else(|_| "localhost".into());
        let seconds = now() as u64;
        // Files are read in name order: the seconds first, then a counter within a second.
        let mut n = 0;
        let path = loop {
            let name = format!(
                "events.out.tfevents.{seconds:010}.{host}.{}.{n:04}",
                std::process::id()
            );
            let path = dir.join(name);
            if !path.exists() {
                break path;
            }
            n += 1;
        };
        let mut writer = EventWriter {
            file: File::create(&path)?,
            path,
        };
        writer.write(&Event {
            wall_time: now(),
            step: 0,
            what: Some(What::FileVersion(FILE_VERSION.into())),
        })?;
        Ok(writer)
    }

    /// The file written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn write(&mut self, event: &Event) -> std::io::Result<()> {
        self.file.write_all(&event_record(event))
    }

    /// Scalars at `step`, written through (the next reader sees them).
    pub fn scalars(&mut self, step: i64, values: &[(&str, f32)]) -> std::io::Result<()> {
        let value = values
            .iter()
            .map(|&(tag, v)| Value::scalar(tag, v))
            .collect();
        self.write(&Event {
            wall_time: now(),
            step,
            what: Some(What::Summary(Summary { value })),
        })?;
        self.file.flush()
    }

    /// A session starts again at `step` (a run rolled back to its checkpoint): TensorBoard
    /// drops the events of earlier files at `step` and after.
    pub fn restart_at(&mut self, step: i64) -> std::io::Result<()> {
        self.write(&Event {
            wall_time: now(),
            step,
            what: Some(What::SessionLog(SessionLog {
                status: SESSION_START,
            })),
        })?;
        self.file.flush()
    }
}

mod run_events;
pub use run_events::{RunEvents, run_events_dir, tags, train_events_dir};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_record_is_framed_with_its_length_and_both_checksums() {
        let r = record(b"abc");
        assert_eq!(r.len(), 8 + 4 + 3 + 4);
        assert_eq!(&r[..8], &3u64.to_le_bytes());
        assert_eq!(&r[12..15], b"abc");
        // CRC-32C("123456789") is 0xe3069283 (RFC 3720's check value).
        assert_eq!(crc32c::crc32c(b"123456789"), 0xe306_9283);
    }
}
