//! One encode and one decode for every message.
//!
//! Envelope (5 bytes, then the postcard body):
//!
//! | bytes | meaning |
//! |---|---|
//! | 0..2 | magic `b"BP"` |
//! | 2..4 | protocol version, u16 little endian |
//! | 4 | message kind ([`MessageKind`]) |
//! | 5.. | postcard encoding of the message; nothing may follow it |

use serde::{Serialize, de::DeserializeOwned};

/// Bumped whenever the bytes of any message change, or a message is added. Golden-byte tests
/// pin the current version (3: episodes in weights and advice queries, for restarts; 4: advice
/// rounds, one query per actor process and step; 5: the states of an episode's PPR reuses in its
/// stats; 6: decisions, each transition's span of environment steps and an episode's decisions;
/// 7: an episode's success and collisions, the learner's and the advisor's TensorBoard scalars).
pub const PROTOCOL_VERSION: u16 = 7;
/// First two bytes of every message.
pub const MAGIC: [u8; 2] = *b"BP";
/// Envelope length before the postcard body.
pub const HEADER_LEN: usize = 5;
/// Largest message accepted or produced (64 MiB: far above a CNN policy or a batch of images).
pub const MAX_MESSAGE_BYTES: usize = 64 << 20;

/// Which message an envelope carries; a message sent on the wrong channel is rejected by kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum MessageKind {
    /// `TransitionBatch`.
    TransitionBatch = 1,
    /// `PolicyWeights`.
    PolicyWeights = 2,
    /// `EpisodeStats`.
    EpisodeStats = 3,
    /// `Control`.
    Control = 4,
    /// `AdviceQuery`.
    AdviceQuery = 5,
    /// `AdviceReply`.
    AdviceReply = 6,
    /// `PprUpdate`.
    PprUpdate = 7,
    /// `ClusterModel`.
    ClusterModel = 8,
    /// `HumanQuery`.
    HumanQuery = 9,
    /// `HumanAnswer`.
    HumanAnswer = 10,
    /// `AdviceRecord`.
    AdviceRecord = 11,
    /// `LeaseRequest`.
    LeaseRequest = 12,
    /// `LeaseGrant`.
    LeaseGrant = 13,
    /// `AdviceRound`.
    AdviceRound = 14,
    /// `AdviceRoundReply`.
    AdviceRoundReply = 15,
    /// `TrainMetrics`.
    TrainMetrics = 16,
    /// `AdvisorMetrics`.
    AdvisorMetrics = 17,
}

impl MessageKind {
    fn from_byte(byte: u8) -> Option<Self> {
        use MessageKind::*;
        [
            TransitionBatch,
            PolicyWeights,
            EpisodeStats,
            Control,
            AdviceQuery,
            AdviceReply,
            PprUpdate,
            ClusterModel,
            HumanQuery,
            HumanAnswer,
            AdviceRecord,
            LeaseRequest,
            LeaseGrant,
            AdviceRound,
            AdviceRoundReply,
            TrainMetrics,
            AdvisorMetrics,
        ]
        .into_iter()
        .find(|k| *k as u8 == byte)
    }
}

/// A type that travels on a channel.
pub trait Message: Serialize + DeserializeOwned {
    /// The kind byte this message is sent with.
    const KIND: MessageKind;
}

/// Why a message could not be encoded.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum EncodeError {
    /// The message would exceed the size limit.
    #[error("message of {len} bytes exceeds the limit of {max} bytes")]
    TooLarge {
        /// The message's size.
        len: usize,
        /// The largest allowed.
        max: usize,
    },
    /// postcard refused the value.
    #[error("postcard could not encode the message: {0}")]
    Postcard(String),
}

/// Why bytes are not a message of the expected kind; never a panic.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum DecodeError {
    /// The bytes exceed the size limit.
    #[error("message of {len} bytes exceeds the limit of {max} bytes")]
    TooLarge {
        /// The bytes' length.
        len: usize,
        /// The largest allowed.
        max: usize,
    },
    /// The bytes end inside the named part.
    #[error("truncated message: {0}")]
    Truncated(&'static str),
    /// The envelope does not start with `BP`.
    #[error("not a BPA message (bad magic bytes)")]
    BadMagic,
    /// Another protocol version.
    #[error("protocol version {got}, this build speaks {expected}")]
    WrongVersion {
        /// The version in the envelope.
        got: u16,
        /// Ours (`PROTOCOL_VERSION`).
        expected: u16,
    },
    /// Another kind of message.
    #[error("expected a {expected:?} message, got kind byte {got}")]
    WrongKind {
        /// The kind byte in the envelope.
        got: u8,
        /// The kind asked for.
        expected: MessageKind,
    },
    /// The body does not decode as the kind.
    #[error("malformed {kind:?} body: {detail}")]
    Malformed {
        /// The kind.
        kind: MessageKind,
        /// postcard's error.
        detail: String,
    },
    /// This many bytes follow the message.
    #[error("{0} trailing bytes after the message")]
    TrailingBytes(usize),
}

impl DecodeError {
    /// A short stable label, used to count rejects per kind.
    pub fn label(&self) -> &'static str {
        match self {
            DecodeError::TooLarge { .. } => "too-large",
            DecodeError::Truncated(_) => "truncated",
            DecodeError::BadMagic => "bad-magic",
            DecodeError::WrongVersion { .. } => "wrong-version",
            DecodeError::WrongKind { .. } => "wrong-kind",
            DecodeError::Malformed { .. } => "malformed",
            DecodeError::TrailingBytes(_) => "trailing-bytes",
        }
    }
}

/// Encodes `message` with its envelope.
pub fn encode<M: Message>(message: &M) -> Result<Vec<u8>, EncodeError> {
    let mut out = Vec::with_capacity(64);
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&PROTOCOL_VERSION.to_le_bytes());
    out.push(M::KIND as u8);
    let out =
        postcard::to_extend(message, out).map_err(|e| EncodeError::Postcard(e.to_string()))?;
    if out.len() > MAX_MESSAGE_BYTES {
        return Err(EncodeError::TooLarge {
            len: out.len(),
            max: MAX_MESSAGE_BYTES,
        });
    }
    Ok(out)
}

/// Decodes a message of type `M`, checking the envelope and rejecting trailing bytes.
pub fn decode<M: Message>(bytes: &[u8]) -> Result<M, DecodeError> {
    if bytes.len() > MAX_MESSAGE_BYTES {
        return Err(DecodeError::TooLarge {
            len: bytes.len(),
            max: MAX_MESSAGE_BYTES,
        });
    }
    if bytes.len() < 2 {
        return Err(DecodeError::Truncated("shorter than the magic bytes"));
    }
    if bytes[..2] != MAGIC {
        return Err(DecodeError::BadMagic);
    }
    if bytes.len() < HEADER_LEN {
        return Err(DecodeError::Truncated("shorter than the envelope"));
    }
    let version = u16::from_le_bytes([bytes[2], bytes[3]]);
    if version != PROTOCOL_VERSION {
        return Err(DecodeError::WrongVersion {
            got: version,
            expected: PROTOCOL_VERSION,
        });
    }
    match MessageKind::from_byte(bytes[4]) {
        Some(kind) if kind == M::KIND => {}
        _ => {
            return Err(DecodeError::WrongKind {
                got: bytes[4],
                expected: M::KIND,
            });
        }
    }
    let (message, rest) =
        postcard::take_from_bytes::<M>(&bytes[HEADER_LEN..]).map_err(|e| match e {
            postcard::Error::DeserializeUnexpectedEnd => DecodeError::Truncated("body ends early"),
            other => DecodeError::Malformed {
                kind: M::KIND,
                detail: other.to_string(),
            },
        })?;
    if !rest.is_empty() {
        return Err(DecodeError::TrailingBytes(rest.len()));
    }
    Ok(message)
}
