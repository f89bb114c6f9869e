//! Typed telemetry from ifi-gateway over Eclipse Zenoh, byte-compatible with the Python
//! gateway and client through the shared contract in `schemas/`.
//!
//! - [`messages`]: one type per published message, msgpack as named maps.
//! - [`decode`]: 26 raw bytes to the same typed frame the Python decoder makes (sans-IO).
//! - [`stream`]: the streaming decoder for byte streams in any pieces, the Python gateway's
//!   twin (sync, resync, mode detection, counters).
//! - [`keys`]: key expressions, built and parsed in one place.
//! - [`client`]: subscribe, query and list gateways over Zenoh.
//! - [`names`]: the team's map (names, units, scales for its bytes) and a frame's named values.
//!
//! ```no_run
//! # async fn run() -> Result<(), ifi_client::Error> {
//! use ifi_client::{Client, ClientOptions, Topic};
//! let client = Client::open(ClientOptions::client("tcp/127.0.0.1:7447")).await?;
//! let mut sub = client.subscribe(Topic::Status, Some(1234), true).await?;
//! while let Some(msg) = sub.recv().await {
//!     println!("{}", msg.to_json());
//! }
//! # Ok(()) }
//! ```

pub mod client;
pub mod decode;
pub mod keys;
pub mod messages;
pub mod names;
pub mod stream;

pub use client::{Client, ClientOptions, Subscription, Topic};
pub use decode::{decode_packet, DecodeOptions, PacketError, Source};
pub use keys::ParsedKey;
pub use messages::{
    AuxFlags, ExtendedFrame, Frame, FrameKind, Health, JoystickPort, Kind, Leds, LegacyFrame,
    Message, OiFrame, PacketCounts, RawPacket, StatusFrame,
};
pub use names::{MapError, NamedValue, TeamMap};
pub use stream::{Event, Mode, StreamDecoder};

/// What failed, and on which value.
#[derive(Debug, Clone, PartialEq)]
pub enum Error {
    /// A payload that is not the message its key promises.
    Msgpack { what: &'static str, reason: String },
    /// A `frame` field naming no known frame kind.
    UnknownKind { kind: String },
    /// A frame of one kind where another was expected.
    KindMismatch {
        expected: &'static str,
        found: &'static str,
    },
    /// A field outside what the schema allows (a team above 4095, a 25-byte `raw`, ...).
    Invalid {
        what: &'static str,
        field: &'static str,
        value: String,
    },
    /// A field that is not what decoding the message's own `raw` gives: not what a gateway
    /// would have sent.
    DisagreesWithRaw {
        what: &'static str,
        field: String,
        found: String,
        raw_says: String,
    },
    /// A payload larger than any the gateway sends.
    TooLarge {
        what: &'static str,
        len: usize,
        max: usize,
    },
    /// A message published under another team's or gateway's key.
    KeyMismatch {
        what: &'static str,
        field: &'static str,
        found: String,
        key: String,
    },
    /// A JSON message that does not fit its type.
    Json { reason: String },
    /// Bytes that are not a packet.
    Packet(PacketError),
    /// Session options or a config file Zenoh refused.
    Config { reason: String },
    /// A Zenoh operation that failed.
    Zenoh { op: &'static str, reason: String },
    /// A team map that breaks the rules of `schemas/map.schema.json`.
    Map(names::MapError),
}

impl std::fmt::Display for Error {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Error::Msgpack { what, reason } => write!(f, "not a valid {what} message: {reason}"),
            Error::UnknownKind { kind } => write!(f, "unknown frame kind {kind:?}"),
            Error::KindMismatch { expected, found } => {
                write!(f, "expected a {expected} frame, got {found}")
            }
            Error::Invalid { what, field, value } => {
                write!(f, "{what}: field {field} is out of range: {value}")
            }
            Error::DisagreesWithRaw {
                what,
                field,
                found,
                raw_says,
            } => write!(
                f,
                "{what}: field {field} disagrees with raw: {found}, raw says {raw_says}"
            ),
            Error::TooLarge { what, len, max } => {
                write!(
                    f,
                    "{what}: payload of {len} bytes, over the {max}-byte bound"
                )
            }
            Error::KeyMismatch {
                what,
                field,
                found,
                key,
            } => write!(f, "{what}: field {field} is {found} under the key of {key}"),
            Error::Json { reason } => write!(f, "bad JSON message: {reason}"),
            Error::Packet(e) => write!(f, "{e}"),
            Error::Config { reason } => write!(f, "bad session options: {reason}"),
            Error::Zenoh { op, reason } => write!(f, "zenoh {op}: {reason}"),
            Error::Map(e) => write!(f, "bad team map: {e}"),
        }
    }
}

impl std::error::Error for Error {}

impl From<PacketError> for Error {
    fn from(e: PacketError) -> Self {
        Error::Packet(e)
    }
}
