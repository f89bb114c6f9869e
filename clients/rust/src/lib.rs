//! Telemetry from an Innovation First robot controller's Dashboard port, as ifi-gateway
//! publishes it over Eclipse Zenoh: typed subscriptions for Rust programs, and the same packet
//! and stream decoders the gateway runs, for tools that read a capture or the port themselves.
//! Messages are byte for byte what the Python gateway and client write.
//!
//! # Decoding
//!
//! A packet is 26 bytes; [`decode_packet`] turns one into the typed frame a gateway publishes:
//!
//! ```
//! use ifi_client::{decode_packet, hex_to_bytes, DecodeOptions, Frame, Source};
//!
//! let raw = hex_to_bytes("ffff00000000201400d20087000000c5c9d79299000000000004").unwrap();
//! let Frame::Status(status) = decode_packet(&raw, Source::Rc, DecodeOptions::default())? else {
//!     panic!("a status frame");
//! };
//! assert_eq!((status.team, status.main_battery_raw), (1234, 201));
//! assert!((status.main_battery_volts - 12.28).abs() < 0.01);
//! # Ok::<(), ifi_client::PacketError>(())
//! ```
//!
//! A byte stream (a capture, a recording, the port itself) goes through a
//! [`StreamDecoder`], which finds the packets in pieces of any size, and
//! [`protocol::recording::read_chunks`] reads captures and `.ifirec` recordings for it.
//!
//! # Subscribing
//!
//! With the `client` feature, `Client::subscribe` names the type it delivers:
//!
//! ```no_run
//! # #[cfg(feature = "client")]
//! # async fn run() -> Result<(), ifi_client::Error> {
//! use ifi_client::{Client, ClientOptions, StatusFrame};
//!
//! let client = Client::open(ClientOptions::client("tcp/127.0.0.1:7447")).await?;
//! let mut status = client.subscribe::<StatusFrame>().team(1234).await?;
//! while let Some(frame) = status.recv().await {
//!     println!("{:.2} V", frame.main_battery_volts);
//! }
//! # Ok(()) }
//! ```
//!
//! Every received payload is checked as if the network lied ([`protocol::validate`]);
//! one that fails is counted, never delivered.
//!
//! # Modules
//!
//! [`protocol`] holds everything without Zenoh, in modules named as the Python client's:
//! [`layout`](protocol::layout) (offsets and bit tables), [`messages`] (types),
//! [`packet`](protocol::packet) (the decoder), [`wire`](protocol::wire) (the msgpack the
//! gateway publishes), [`validate`](protocol::validate), [`keys`],
//! [`fields`](protocol::fields) (flat typed field lists), [`names`] (the team's map of names
//! for its bytes), [`recording`](protocol::recording) and [`stream`]. `client` (the feature of
//! that name) holds the Zenoh session.
//!
//! # Features
//!
//! - `client` (default): the Zenoh client, with zenoh, zenoh-ext and tokio. Without it the
//!   crate is the protocol alone and depends on serde and msgpack only.
//! - `tls`: Zenoh's TLS transport (implies `client`).
//! - `usrpwd`: Zenoh's user/password authentication (implies `client`).

#![warn(missing_docs)]
#![cfg_attr(docsrs, feature(doc_cfg))]

#[cfg(feature = "client")]
#[cfg_attr(docsrs, doc(cfg(feature = "client")))]
pub mod client;
pub mod protocol;

#[cfg(feature = "client")]
pub use client::{
    CallbackSubscription, Client, ClientOptions, Counters, Error, RecvTimeoutError, SessionMode,
    Subscription, SubscriptionStream, Telemetry, Topic, TryRecvError,
};
pub use protocol::keys::{self, KeyError, ParsedKey};
pub use protocol::layout::{Mode, ParseNameError, Source};
pub use protocol::messages::{
    self, bytes_to_hex, hex_to_bytes, AuxFlags, ExtendedFrame, Frame, FrameKind, Health,
    JoystickPort, Kind, Leds, LegacyFrame, Message, MessageError, OiFrame, PacketCounts, RawPacket,
    ReplayState, StatusFrame,
};
pub use protocol::names::{self, MapError, NamedValue, TeamMap};
pub use protocol::packet::{decode_packet, DecodeOptions, PacketError};
pub use protocol::stream::{self, Event, Stats, StreamDecoder, SyncLossReason};
pub use protocol::wire::{encode_frame, encode_packet, encode_raw};

/// `<repository>/<rel>` for the unit tests, or None (said on stderr) when the crate is not
/// inside the ifi-gateway repository (a packaged copy); inside it a missing path fails.
#[cfg(test)]
fn repo_data(rel: &str) -> Option<std::path::PathBuf> {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    if !(root.join("clients/rust/Cargo.toml").is_file() && root.join("clients/python").is_dir()) {
        eprintln!("skipped: {rel} is the ifi-gateway repository's, and this crate is outside it");
        return None;
    }
    let path = root.join(rel);
    assert!(path.exists(), "{} is missing", path.display());
    Some(path)
}

// The README's examples compile and run as doc-tests too.
#[cfg(all(doctest, feature = "client"))]
#[doc = include_str!("../README.md")]
struct ReadmeExamples;
