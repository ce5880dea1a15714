//! Encoding and decoding of wire messages: postcard for the high-rate
//! streams, JSON for the low-rate, human-facing ones. Every message carries its kind's
//! version as its first field and is validated after decoding; anything that fails is an
//! error to count and log, never a panic.
//!
//! # Versions
//!
//! Each message kind has a version of its own ([`Message::VERSION`]), bumped only when that
//! kind changes, and the oldest version this build still reads ([`Message::OLDEST`]). A
//! message of any version in `OLDEST..=VERSION` is read (fields an older version lacks take
//! their defaults) and then carries this build's version; a newer one, or one older than
//! `OLDEST`, is refused with both versions named. Adding an optional field (with a default)
//! keeps `OLDEST`; anything an older reader would misread (a new required field, a new enum
//! value it does not know, any change of a postcard layout) bumps `VERSION`, and a change
//! that makes older messages unreadable also raises `OLDEST`.

use std::sync::atomic::{AtomicU64, Ordering};

use serde::{Deserialize, Serialize, de::DeserializeOwned};
use zenoh::bytes::Encoding;

/// How a message type is encoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// serde + postcard (compact, for every-period messages).
    Postcard,
    /// serde_json (readable by people and foreign clients).
    Json,
}

/// Why a payload was rejected.
#[derive(Debug, thiserror::Error)]
pub enum DecodeError {
    /// The bytes are not a message of this type.
    #[error("malformed {kind} payload: {reason}")]
    Malformed {
        /// Message type name.
        kind: &'static str,
        /// Decoder's reason.
        reason: String,
    },
    /// The message carries a version of its kind this build does not read.
    #[error(
        "{kind} has schema version {got}, {}",
        if got > newest {
            format!("newer than this build's {newest}")
        } else {
            format!("older than the oldest this build reads ({oldest}; it writes {newest})")
        }
    )]
    Schema {
        /// Message type name.
        kind: &'static str,
        /// The version found.
        got: u16,
        /// The oldest version this build reads.
        oldest: u16,
        /// The version this build writes (and the newest it reads).
        newest: u16,
    },
    /// The message decoded but its content is invalid.
    #[error("invalid {kind}: {reason}")]
    Invalid {
        /// Message type name.
        kind: &'static str,
        /// What is wrong.
        reason: String,
    },
}

/// A message type of the octotwin wire protocol.
pub trait Message: Serialize + DeserializeOwned {
    /// Type name used in errors and logs.
    const KIND: &'static str;
    /// Wire format of this type.
    const FORMAT: Format;
    /// The version of this kind that this build writes.
    const VERSION: u16;
    /// The oldest version of this kind that this build reads.
    const OLDEST: u16;

    /// Schema version carried by this value.
    fn schema(&self) -> u16;

    /// Stamps the value with this build's version (after reading an older one).
    fn set_schema(&mut self, version: u16);

    /// The refusal of version `got`, or `None` when this build reads it.
    fn unreadable(got: u16) -> Option<DecodeError> {
        (!(Self::OLDEST..=Self::VERSION).contains(&got)).then_some(DecodeError::Schema {
            kind: Self::KIND,
            got,
            oldest: Self::OLDEST,
            newest: Self::VERSION,
        })
    }

    /// Content checks beyond the type system (finite numbers, lengths, ranges).
    fn validate(&self) -> Result<(), String> {
        Ok(())
    }

    /// Zenoh encoding to announce with the payload.
    fn encoding() -> Encoding {
        match Self::FORMAT {
            Format::Postcard => Encoding::APPLICATION_OCTET_STREAM,
            Format::Json => Encoding::APPLICATION_JSON,
        }
    }

    /// Encodes the message.
    fn encode(&self) -> Vec<u8> {
        // Serialising plain data structs into a Vec cannot fail.
        match Self::FORMAT {
            Format::Postcard => postcard::to_stdvec(self).expect("postcard encodes plain data"),
            Format::Json => serde_json::to_vec(self).expect("json encodes plain data"),
        }
    }

    /// Decodes and validates a payload of any version this build reads; the result carries
    /// this build's version.
    fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        let malformed = |reason: String| DecodeError::Malformed {
            kind: Self::KIND,
            reason,
        };
        let mut msg: Self = match Self::FORMAT {
            Format::Postcard => {
                // The schema version is the first field: check it before the layout.
                let (schema, _) = postcard::take_from_bytes::<u16>(bytes)
                    .map_err(|e| malformed(e.to_string()))?;
                if let Some(refusal) = Self::unreadable(schema) {
                    return Err(refusal);
                }
                let (msg, rest) =
                    postcard::take_from_bytes(bytes).map_err(|e| malformed(e.to_string()))?;
                if !rest.is_empty() {
                    return Err(malformed(format!("{} trailing bytes", rest.len())));
                }
                msg
            }
            Format::Json => serde_json::from_slice(bytes).map_err(|e| {
                #[derive(Deserialize)]
                struct Header {
                    schema: u16,
                }
                match serde_json::from_slice::<Header>(bytes) {
                    Ok(h) => Self::unreadable(h.schema).unwrap_or_else(|| malformed(e.to_string())),
                    _ => malformed(e.to_string()),
                }
            })?,
        };
        if let Some(refusal) = Self::unreadable(msg.schema()) {
            return Err(refusal);
        }
        msg.set_schema(Self::VERSION);
        msg.validate().map_err(|reason| DecodeError::Invalid {
            kind: Self::KIND,
            reason,
        })?;
        Ok(msg)
    }
}

/// Counts rejected payloads and logs them without flooding the log: the first ten, then
/// every thousandth.
#[derive(Debug, Default)]
pub struct RejectCounter {
    count: AtomicU64,
}

impl RejectCounter {
    /// Records one rejected payload that arrived on `key`.
    pub fn reject(&self, key: &str, err: &DecodeError) {
        let n = self.count.fetch_add(1, Ordering::Relaxed) + 1;
        if n <= 10 || n.is_multiple_of(1000) {
            tracing::warn!(key, rejected = n, "{err}");
        }
    }

    /// Number of payloads rejected so far.
    pub fn count(&self) -> u64 {
        self.count.load(Ordering::Relaxed)
    }
}

/// Checks that every number is finite.
pub fn all_finite<'a>(values: impl IntoIterator<Item = &'a f64>) -> bool {
    values.into_iter().all(|v| v.is_finite())
}
