//! One flat field list per frame kind, for programs that think in typed fields (NetworkTables
//! topics, log entries, a table with a column a field), and a frame's values in that order.
//!
//! A field's path is what follows `/ifi/<team>/<frame>/`: the message's own names, with a
//! nested group or a fixed-size list spelt as a path (`ports/1/x`, `pwm/3`, `user_bytes/2`,
//! `leds/relay1_red`). Types are NetworkTables' names: `int`, `double`, `boolean`, `raw` (the
//! 26 bytes) and `int[]` (the tripped breakers, a list of any length).
//!
//! The list is read from the message types themselves, walking a frame's serde form as the
//! msgpack encoder does, so a frame's fields are named in one place: a struct is a group, a
//! fixed-size array (`[T; N]`) a numbered group, a `Vec` an `int[]`, and the frame kind is
//! left out (it is the topic). `schemas/vectors/fields.json`, made by the Python client, holds
//! both languages to the same lists and values.
//!
//! Python twin: `clients/python/ifi_client/protocol/fields.py`.

use std::fmt;
use std::sync::OnceLock;

use serde::ser::{self, Impossible, Serialize};

use crate::protocol::layout::{Source, CTRL_A_OFFSET, CTRL_C_OFFSET, PACKET_SIZE};
use crate::protocol::messages::{for_each_frame, Frame, FrameKind};
use crate::protocol::packet::{decode_packet, DecodeOptions};

/// A field's NetworkTables type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FieldType {
    /// An integer.
    Int,
    /// A float64 (the battery volts).
    Double,
    /// A flag.
    Boolean,
    /// The packet's bytes.
    Raw,
    /// A list of integers (the tripped breakers).
    IntArray,
}

impl FieldType {
    /// The NetworkTables name of the type.
    pub fn as_str(self) -> &'static str {
        match self {
            FieldType::Int => "int",
            FieldType::Double => "double",
            FieldType::Boolean => "boolean",
            FieldType::Raw => "raw",
            FieldType::IntArray => "int[]",
        }
    }
}

impl fmt::Display for FieldType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One flat field: its path under the frame's topic, and its type.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Field {
    /// `ports/1/x`, `pwm/3`, `main_battery_volts`, ...
    pub path: String,
    /// Its NetworkTables type.
    pub field_type: FieldType,
}

/// A field's value in a frame.
#[derive(Debug, Clone, PartialEq)]
pub enum FieldValue {
    /// An integer field's value.
    Int(i64),
    /// A double field's value.
    Double(f64),
    /// A flag.
    Boolean(bool),
    /// The packet's bytes.
    Raw(Vec<u8>),
    /// The tripped breakers.
    IntArray(Vec<i64>),
}

impl FieldValue {
    /// The value's type.
    pub fn field_type(&self) -> FieldType {
        match self {
            FieldValue::Int(_) => FieldType::Int,
            FieldValue::Double(_) => FieldType::Double,
            FieldValue::Boolean(_) => FieldType::Boolean,
            FieldValue::Raw(_) => FieldType::Raw,
            FieldValue::IntArray(_) => FieldType::IntArray,
        }
    }
}

/// The unit of the fields that have one (log entry metadata, topic properties).
pub fn unit(path: &str) -> Option<&'static str> {
    match path {
        "rx_time_ns" => Some("ns"),
        "main_battery_volts" | "backup_battery_volts" => Some("V"),
        _ => None,
    }
}

/// The flat field list of a frame kind, in the message's canonical order.
pub fn fields(kind: FrameKind) -> &'static [Field] {
    static FIELDS: OnceLock<Vec<Vec<Field>>> = OnceLock::new();
    let all = FIELDS.get_or_init(|| {
        FrameKind::ALL
            .into_iter()
            .map(|k| {
                flatten(&sample(k))
                    .into_iter()
                    .map(|(path, value)| Field {
                        path,
                        field_type: value.field_type(),
                    })
                    .collect()
            })
            .collect()
    });
    let i = FrameKind::ALL
        .iter()
        .position(|k| *k == kind)
        .expect("every kind is in ALL");
    &all[i]
}

/// The frame's values, in the order of [`fields`] for its kind.
pub fn values(frame: &Frame) -> Vec<FieldValue> {
    flatten(frame).into_iter().map(|(_, v)| v).collect()
}

/// A frame of `kind` (all zero bytes but the marker and its type bits): its shape is every
/// frame of the kind's.
fn sample(kind: FrameKind) -> Frame {
    let mut raw = [0u8; PACKET_SIZE];
    raw[..2].copy_from_slice(&[0xFF, 0xFF]);
    if matches!(kind, FrameKind::Extended | FrameKind::Status) {
        raw[CTRL_A_OFFSET] = 0x10;
    }
    if kind == FrameKind::Status {
        raw[CTRL_C_OFFSET] = 0x80;
    }
    let source = if kind == FrameKind::Oi {
        Source::Oi
    } else {
        Source::Rc
    };
    decode_packet(&raw, source, DecodeOptions::default()).expect("a packet of each kind")
}

fn flatten(frame: &Frame) -> Vec<(String, FieldValue)> {
    let mut flat = Flattener::default();
    for_each_frame!(frame, f => f.serialize(&mut flat))
        .expect("a frame is made of groups, lists and numbers");
    flat.out
}

/// A frame's serde form walked into (path, value) leaves.
#[derive(Default)]
struct Flattener {
    path: Vec<String>,
    out: Vec<(String, FieldValue)>,
}

impl Flattener {
    fn leaf(&mut self, value: FieldValue) -> Result<(), Unflat> {
        self.out.push((self.path.join("/"), value));
        Ok(())
    }

    fn int(&mut self, v: i64) -> Result<(), Unflat> {
        self.leaf(FieldValue::Int(v))
    }

    fn under<T: ?Sized + Serialize>(&mut self, name: String, value: &T) -> Result<(), Unflat> {
        self.path.push(name);
        let done = value.serialize(&mut *self);
        self.path.pop();
        done
    }
}

/// What a frame never holds (strings, maps, options): a message type that gained one.
#[derive(Debug)]
struct Unflat(String);

impl fmt::Display for Unflat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "not a flat field: {}", self.0)
    }
}

impl std::error::Error for Unflat {}

impl ser::Error for Unflat {
    fn custom<T: fmt::Display>(msg: T) -> Self {
        Unflat(msg.to_string())
    }
}

fn unflat<T>(what: &str) -> Result<T, Unflat> {
    Err(Unflat(what.into()))
}

impl<'a> ser::Serializer for &'a mut Flattener {
    type Ok = ();
    type Error = Unflat;
    type SerializeSeq = Ints<'a>;
    type SerializeTuple = Numbered<'a>;
    type SerializeTupleStruct = Impossible<(), Unflat>;
    type SerializeTupleVariant = Impossible<(), Unflat>;
    type SerializeMap = Impossible<(), Unflat>;
    type SerializeStruct = Self;
    type SerializeStructVariant = Impossible<(), Unflat>;

    fn serialize_bool(self, v: bool) -> Result<(), Unflat> {
        self.leaf(FieldValue::Boolean(v))
    }
    fn serialize_i8(self, v: i8) -> Result<(), Unflat> {
        self.int(v.into())
    }
    fn serialize_i16(self, v: i16) -> Result<(), Unflat> {
        self.int(v.into())
    }
    fn serialize_i32(self, v: i32) -> Result<(), Unflat> {
        self.int(v.into())
    }
    fn serialize_i64(self, v: i64) -> Result<(), Unflat> {
        self.int(v)
    }
    fn serialize_u8(self, v: u8) -> Result<(), Unflat> {
        self.int(v.into())
    }
    fn serialize_u16(self, v: u16) -> Result<(), Unflat> {
        self.int(v.into())
    }
    fn serialize_u32(self, v: u32) -> Result<(), Unflat> {
        self.int(v.into())
    }
    fn serialize_u64(self, v: u64) -> Result<(), Unflat> {
        // NetworkTables integers are 64-bit signed; a receive time fits until 2262.
        self.int(i64::try_from(v).map_err(|_| Unflat(format!("{v} is above i64")))?)
    }
    fn serialize_f32(self, v: f32) -> Result<(), Unflat> {
        self.leaf(FieldValue::Double(v.into()))
    }
    fn serialize_f64(self, v: f64) -> Result<(), Unflat> {
        self.leaf(FieldValue::Double(v))
    }
    fn serialize_char(self, _: char) -> Result<(), Unflat> {
        unflat("a char")
    }
    fn serialize_str(self, _: &str) -> Result<(), Unflat> {
        unflat("a string")
    }
    fn serialize_bytes(self, v: &[u8]) -> Result<(), Unflat> {
        self.leaf(FieldValue::Raw(v.to_vec()))
    }
    fn serialize_none(self) -> Result<(), Unflat> {
        unflat("an option")
    }
    fn serialize_some<T: ?Sized + Serialize>(self, _: &T) -> Result<(), Unflat> {
        unflat("an option")
    }
    fn serialize_unit(self) -> Result<(), Unflat> {
        unflat("a unit")
    }
    fn serialize_unit_struct(self, _: &'static str) -> Result<(), Unflat> {
        unflat("a unit struct")
    }
    fn serialize_unit_variant(
        self,
        _: &'static str,
        _: u32,
        v: &'static str,
    ) -> Result<(), Unflat> {
        unflat(v)
    }
    fn serialize_newtype_struct<T: ?Sized + Serialize>(
        self,
        _: &'static str,
        value: &T,
    ) -> Result<(), Unflat> {
        value.serialize(self)
    }
    fn serialize_newtype_variant<T: ?Sized + Serialize>(
        self,
        _: &'static str,
        _: u32,
        v: &'static str,
        _: &T,
    ) -> Result<(), Unflat> {
        unflat(v)
    }
    fn serialize_seq(self, _: Option<usize>) -> Result<Ints<'a>, Unflat> {
        Ok(Ints {
            flat: self,
            items: Vec::new(),
        })
    }
    fn serialize_tuple(self, _: usize) -> Result<Numbered<'a>, Unflat> {
        Ok(Numbered { flat: self, n: 0 })
    }
    fn serialize_tuple_struct(
        self,
        name: &'static str,
        _: usize,
    ) -> Result<Self::SerializeTupleStruct, Unflat> {
        unflat(name)
    }
    fn serialize_tuple_variant(
        self,
        _: &'static str,
        _: u32,
        v: &'static str,
        _: usize,
    ) -> Result<Self::SerializeTupleVariant, Unflat> {
        unflat(v)
    }
    fn serialize_map(self, _: Option<usize>) -> Result<Self::SerializeMap, Unflat> {
        unflat("a map")
    }
    fn serialize_struct(self, _: &'static str, _: usize) -> Result<Self, Unflat> {
        Ok(self)
    }
    fn serialize_struct_variant(
        self,
        _: &'static str,
        _: u32,
        v: &'static str,
        _: usize,
    ) -> Result<Self::SerializeStructVariant, Unflat> {
        unflat(v)
    }
}

impl ser::SerializeStruct for &mut Flattener {
    type Ok = ();
    type Error = Unflat;

    fn serialize_field<T: ?Sized + Serialize>(
        &mut self,
        key: &'static str,
        value: &T,
    ) -> Result<(), Unflat> {
        if self.path.is_empty() && key == "frame" {
            return Ok(()); // the kind is the topic, not a field
        }
        self.under(key.into(), value)
    }

    fn end(self) -> Result<(), Unflat> {
        Ok(())
    }
}

/// A fixed-size array: a group numbered from 1.
struct Numbered<'a> {
    flat: &'a mut Flattener,
    n: usize,
}

impl ser::SerializeTuple for Numbered<'_> {
    type Ok = ();
    type Error = Unflat;

    fn serialize_element<T: ?Sized + Serialize>(&mut self, value: &T) -> Result<(), Unflat> {
        self.n += 1;
        self.flat.under(self.n.to_string(), value)
    }

    fn end(self) -> Result<(), Unflat> {
        Ok(())
    }
}

/// A list of any length: one `int[]` field.
struct Ints<'a> {
    flat: &'a mut Flattener,
    items: Vec<i64>,
}

impl ser::SerializeSeq for Ints<'_> {
    type Ok = ();
    type Error = Unflat;

    fn serialize_element<T: ?Sized + Serialize>(&mut self, value: &T) -> Result<(), Unflat> {
        let mut one = Flattener::default();
        value.serialize(&mut one)?;
        match one.out.as_slice() {
            [(_, FieldValue::Int(v))] => {
                self.items.push(*v);
                Ok(())
            }
            _ => unflat("a list of other than integers"),
        }
    }

    fn end(self) -> Result<(), Unflat> {
        self.flat.leaf(FieldValue::IntArray(self.items))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::messages::hex_to_bytes;

    fn vectors() -> Option<serde_json::Value> {
        let path = crate::repo_data("schemas/vectors/fields.json")?;
        let text = std::fs::read_to_string(path).expect("fields.json");
        Some(serde_json::from_str(&text).expect("JSON"))
    }

    fn kind(name: &str) -> FrameKind {
        FrameKind::parse(name).expect("a frame kind")
    }

    /// Each kind's field list is the Python client's: the same paths, types and order.
    #[test]
    fn each_kinds_fields_are_the_python_clients() {
        let Some(doc) = vectors() else { return };
        let lists = doc["fields"].as_object().expect("fields by kind");
        assert_eq!(lists.len(), 4);
        for (name, list) in lists {
            let want: Vec<(String, String)> = list
                .as_array()
                .expect("a list")
                .iter()
                .map(|f| {
                    let pair = f.as_array().expect("[path, type]");
                    (
                        pair[0].as_str().unwrap().into(),
                        pair[1].as_str().unwrap().into(),
                    )
                })
                .collect();
            let got: Vec<(String, String)> = fields(kind(name))
                .iter()
                .map(|f| (f.path.clone(), f.field_type.as_str().into()))
                .collect();
            assert_eq!(got, want, "{name}");
        }
    }

    /// A few vectors' frames flatten to the values the Python client gives them.
    #[test]
    fn a_frames_values_are_the_python_clients() {
        let Some(doc) = vectors() else { return };
        let cases = doc["values"].as_array().expect("values");
        assert!(cases.len() >= 4);
        for case in cases {
            let k = kind(case["kind"].as_str().expect("kind"));
            let source = if k == FrameKind::Oi {
                Source::Oi
            } else {
                Source::Rc
            };
            let raw = hex_to_bytes(case["raw"].as_str().expect("raw")).expect("hex");
            let opts = DecodeOptions::default()
                .seq(case["seq"].as_u64().expect("seq"))
                .rx_time_ns(case["rx_time_ns"].as_u64().expect("rx_time_ns"));
            let frame = decode_packet(&raw, source, opts).expect("a frame");
            let got = values(&frame);
            let want = case["values"].as_array().expect("values");
            assert_eq!(got.len(), fields(k).len());
            assert_eq!(got.len(), want.len(), "{}", case["name"]);
            for ((v, w), f) in got.iter().zip(want).zip(fields(k)) {
                let same = match (v, w) {
                    (FieldValue::Int(a), w) => w.as_i64() == Some(*a),
                    (FieldValue::Double(a), w) => w.as_f64() == Some(*a),
                    (FieldValue::Boolean(a), w) => w.as_bool() == Some(*a),
                    (FieldValue::Raw(a), w) => {
                        w.as_str().and_then(hex_to_bytes).as_ref() == Some(a)
                    }
                    (FieldValue::IntArray(a), w) => {
                        let w: Option<Vec<i64>> = w
                            .as_array()
                            .map(|xs| xs.iter().filter_map(|x| x.as_i64()).collect());
                        w.as_ref() == Some(a)
                    }
                };
                assert!(same, "{} {}: {v:?} is not {w}", case["name"], f.path);
            }
        }
    }

    #[test]
    fn units_name_the_timed_and_the_volts() {
        assert_eq!(unit("rx_time_ns"), Some("ns"));
        assert_eq!(unit("main_battery_volts"), Some("V"));
        assert_eq!(unit("pwm/3"), None);
    }
}
