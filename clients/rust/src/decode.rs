//! The Dashboard port's packet layouts and a sans-IO packet decoder: 26 bytes in, the same
//! typed frame the Python gateway publishes out. No sync here: `raw` messages and captures
//! already hold whole packets (the gateway's stream decoder found them).
//!
//! Offsets are 0-based (the vendor note numbers bytes 1-26).

use crate::messages::{
    AuxFlags, ExtendedFrame, Frame, FrameKind, JoystickPort, Leds, LegacyFrame, OiFrame,
    StatusFrame, DEFAULT_BATTERY_SCALE,
};

pub const PACKET_SIZE: usize = 26;
pub const CTRL_A_OFFSET: usize = 7;
pub const CTRL_B_OFFSET: usize = 9;
pub const CTRL_C_OFFSET: usize = 11;
pub const PACKET_NUMBER_OFFSET: usize = 13;
pub const CHECKSUM_A_OFFSET: usize = 15;
pub const CHECKSUM_B_OFFSET: usize = 17;

pub const SWITCHES_A_OFFSET: usize = 3;
pub const SWITCHES_B_OFFSET: usize = 5;
/// (x, y, wheel, aux) of ports 1-4.
pub const OI_PORT_OFFSETS: [[usize; 4]; 4] = [
    [4, 12, 19, 23],
    [2, 10, 18, 22],
    [8, 16, 21, 25],
    [6, 14, 20, 24],
];

pub const LED2_OFFSET: usize = 3;
pub const USER_BYTE2_OFFSET: usize = 5;
pub const LED1_OFFSET: usize = 19;
pub const AUX_OFFSET: usize = 25;
pub const LEGACY_PWM_OFFSETS: [usize; 14] = [2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 21, 22, 23, 24];
pub const EXT_PWM15_OFFSET: usize = 2;
pub const EXT_PWM16_OFFSET: usize = 4;
/// User bytes 1-6.
pub const EXT_USER_BYTE_OFFSETS: [usize; 6] = [16, 5, 8, 10, 12, 14];
pub const EXT_CONFIG1_OFFSET: usize = 22;
pub const EXT_USER_CMD_OFFSET: usize = 23;
pub const EXT_CONFIG2_OFFSET: usize = 24;
pub const STATUS_RC_VERSION_OFFSET: usize = 6;
pub const STATUS_MAIN_BATTERY_OFFSET: usize = 16;
pub const STATUS_BACKUP_BATTERY_OFFSET: usize = 18;
pub const STATUS_MASTER_ERROR_OFFSET: usize = 22;
pub const STATUS_USER_ERROR_OFFSET: usize = 23;
pub const STATUS_USER_WARNING_OFFSET: usize = 24;

/// Which stream a packet came from: the OI/RC jumper.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// RC -> OI: the frame-type bits pick Legacy, Extended or Status.
    Rc,
    /// OI -> RC: joysticks.
    Oi,
}

/// Why 26 bytes are not a frame. Carries the offending value.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PacketError {
    WrongLength {
        len: usize,
    },
    BadMarker {
        found: [u8; 2],
    },
    /// CTRL_C bit 7 set with CTRL_A bit 4 clear: no frame type is defined for it.
    UndefinedFrameType {
        ctrl_a: u8,
        ctrl_c: u8,
    },
}

impl std::fmt::Display for PacketError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PacketError::WrongLength { len } => write!(f, "a packet is 26 bytes, not {len}"),
            PacketError::BadMarker { found } => {
                write!(
                    f,
                    "packet starts {:02x} {:02x}, not ff ff",
                    found[0], found[1]
                )
            }
            PacketError::UndefinedFrameType { ctrl_a, ctrl_c } => write!(
                f,
                "undefined frame type (CTRL_A {ctrl_a:#04x}, CTRL_C {ctrl_c:#04x})"
            ),
        }
    }
}

impl std::error::Error for PacketError {}

/// The RC frame kind the type bits select, or None for the undefined combination.
pub fn frame_type(packet: &[u8]) -> Option<FrameKind> {
    match (
        packet[CTRL_C_OFFSET] >> 7 & 1,
        packet[CTRL_A_OFFSET] >> 4 & 1,
    ) {
        (0, 0) => Some(FrameKind::Legacy),
        (0, 1) => Some(FrameKind::Extended),
        (1, 1) => Some(FrameKind::Status),
        _ => None,
    }
}

/// Tripped breakers: 1-8 are D4 bits 0-7, 9-16 D3, 17-24 D2, 25-28 D1 bits 0-3.
pub fn breakers_from_panel(d1: u8, d2: u8, d3: u8, d4: u8) -> Vec<u8> {
    let mut out = Vec::new();
    for (byte, first, bits) in [(d4, 1u8, 8u8), (d3, 9, 8), (d2, 17, 8), (d1, 25, 4)] {
        for b in 0..bits {
            if byte >> b & 1 == 1 {
                out.push(first + b);
            }
        }
    }
    out
}

/// Options for `decode_packet`; the defaults match the gateway's.
#[derive(Debug, Clone, Copy)]
pub struct DecodeOptions {
    pub seq: u64,
    pub rx_time_ns: u64,
    pub battery_scale: f64,
}

impl Default for DecodeOptions {
    fn default() -> Self {
        DecodeOptions {
            seq: 0,
            rx_time_ns: 0,
            battery_scale: DEFAULT_BATTERY_SCALE,
        }
    }
}

/// Decode one 26-byte packet into the typed frame the Python decoder produces.
pub fn decode_packet(
    raw: &[u8],
    source: Source,
    opts: DecodeOptions,
) -> Result<Frame, PacketError> {
    if raw.len() != PACKET_SIZE {
        return Err(PacketError::WrongLength { len: raw.len() });
    }
    if raw[0] != 0xFF || raw[1] != 0xFF {
        return Err(PacketError::BadMarker {
            found: [raw[0], raw[1]],
        });
    }
    let ctrl_a = raw[CTRL_A_OFFSET];
    let ctrl_b = raw[CTRL_B_OFFSET];
    let ctrl_c = raw[CTRL_C_OFFSET];
    macro_rules! head {
        ($kind:expr) => {
            (
                $kind,
                opts.seq,
                opts.rx_time_ns,
                u16::from(ctrl_a & 0x0F) << 8 | u16::from(ctrl_b),
                ctrl_c & 0x3F,
                raw[PACKET_NUMBER_OFFSET],
                ctrl_a >> 4,
                ctrl_c >> 6,
                raw[CHECKSUM_A_OFFSET],
                raw[CHECKSUM_B_OFFSET],
            )
        };
    }
    macro_rules! build {
        ($ty:ident, $kind:expr, { $($field:ident : $value:expr),* $(,)? }) => {{
            let (frame, seq, rx_time_ns, team, channel, packet_number, moding_a, moding_c,
                 checksum_a, checksum_b) = head!($kind);
            $ty {
                frame, seq, rx_time_ns, team, channel, packet_number, ctrl_a, ctrl_b, ctrl_c,
                moding_a, moding_c, checksum_a, checksum_b,
                $($field: $value,)*
                raw: raw.to_vec(),
            }
        }};
    }
    if source == Source::Oi {
        let sa = raw[SWITCHES_A_OFFSET];
        let sb = raw[SWITCHES_B_OFFSET];
        let nibbles = [sa & 15, sb & 15, sa >> 4, sb >> 4];
        let ports = std::array::from_fn(|i| {
            let [x, y, w, a] = OI_PORT_OFFSETS[i];
            let n = nibbles[i];
            JoystickPort {
                x: raw[x],
                y: raw[y],
                wheel: raw[w],
                aux: raw[a],
                trigger: n & 1 != 0,
                top: n & 2 != 0,
                aux1: n & 4 != 0,
                aux2: n & 8 != 0,
            }
        });
        return Ok(Frame::Oi(build!(OiFrame, FrameKind::Oi, {
            ports: ports, switches_a: sa, switches_b: sb,
        })));
    }
    let led1 = raw[LED1_OFFSET];
    let led2 = raw[LED2_OFFSET];
    let aux = raw[AUX_OFFSET];
    let leds = Leds::from_bytes(led1, led2);
    let aux_flags = AuxFlags::from_byte(aux);
    match frame_type(raw) {
        Some(FrameKind::Legacy) => Ok(Frame::Legacy(build!(LegacyFrame, FrameKind::Legacy, {
            pwm: LEGACY_PWM_OFFSETS.map(|o| raw[o]),
            user_byte2: raw[USER_BYTE2_OFFSET],
            led1: led1, led2: led2, leds: leds, aux: aux, aux_flags: aux_flags,
        }))),
        Some(FrameKind::Extended) => {
            let ub = EXT_USER_BYTE_OFFSETS.map(|o| raw[o]);
            Ok(Frame::Extended(
                build!(ExtendedFrame, FrameKind::Extended, {
                    pwm15: raw[EXT_PWM15_OFFSET],
                    pwm16: raw[EXT_PWM16_OFFSET],
                    user_bytes: ub,
                    config1: raw[EXT_CONFIG1_OFFSET],
                    config2: raw[EXT_CONFIG2_OFFSET],
                    user_cmd: raw[EXT_USER_CMD_OFFSET],
                    breakers_tripped: breakers_from_panel(ub[2], ub[3], ub[4], ub[5]),
                    breaker_alarm: ub[2] >= 0x80,
                    led1: led1, led2: led2, leds: leds, aux: aux, aux_flags: aux_flags,
                }),
            ))
        }
        Some(FrameKind::Status) => {
            let main = raw[STATUS_MAIN_BATTERY_OFFSET];
            let backup = raw[STATUS_BACKUP_BATTERY_OFFSET];
            Ok(Frame::Status(build!(StatusFrame, FrameKind::Status, {
                user_byte2: raw[USER_BYTE2_OFFSET],
                rc_version: raw[STATUS_RC_VERSION_OFFSET],
                main_battery_raw: main,
                main_battery_volts: f64::from(main) * opts.battery_scale,
                backup_battery_raw: backup,
                backup_battery_volts: f64::from(backup) * opts.battery_scale,
                master_error: raw[STATUS_MASTER_ERROR_OFFSET],
                user_error: raw[STATUS_USER_ERROR_OFFSET],
                user_warning: raw[STATUS_USER_WARNING_OFFSET],
                led1: led1, led2: led2, leds: leds, aux: aux, aux_flags: aux_flags,
            })))
        }
        _ => Err(PacketError::UndefinedFrameType { ctrl_a, ctrl_c }),
    }
}

/// Lowercase hex to bytes; None if it is not hex.
pub fn hex_to_bytes(hex: &str) -> Option<Vec<u8>> {
    if hex.len() % 2 != 0 {
        return None;
    }
    (0..hex.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(hex.get(i..i + 2)?, 16).ok())
        .collect()
}

pub fn bytes_to_hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}
