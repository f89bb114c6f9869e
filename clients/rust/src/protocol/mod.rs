//! The protocol alone, without Zenoh: packet layouts, message types, the packet decoder, the
//! wire encoders, the checks a received message must pass, key expressions, the flat field
//! lists, the team's map, the stream decoder, and the reader of captures and recordings. The
//! arrows run one way: `layout` ← `messages` ← `packet` ← `wire` ← `validate`; `fields`,
//! `keys`, `names`, `recording` and `stream` sit on top of those. The modules are named as
//! Python's, file for file.
//!
//! Python twin: `clients/python/ifi_client/protocol/`.

pub mod fields;
pub mod keys;
pub mod layout;
pub mod messages;
pub mod names;
pub mod packet;
pub mod recording;
pub mod stream;
pub mod validate;
pub mod wire;
