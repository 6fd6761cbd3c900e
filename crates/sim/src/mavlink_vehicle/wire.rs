//! MAVLink framing by hand: frames found in datagrams, payloads decoded into what the
//! endpoint acts on, replies framed.

use mavlink::dialects::common as mav;
use mavlink::{MavlinkVersion, Message, MessageData};

use super::CommandResult;

pub(super) const STX_V1: u8 = 0xFE;
pub(super) const STX_V2: u8 = 0xFD;
pub(super) const IFLAG_SIGNED: u8 = 0x01;
pub(super) const SIGNATURE_LEN: usize = 13;
/// STX, len, seq, sysid, compid, msgid.
pub(super) const V1_HEADER_LEN: usize = 6;
/// STX, len, incompat, compat, seq, sysid, compid, msgid (3 bytes).
pub(super) const V2_HEADER_LEN: usize = 10;
pub(super) const CRC_LEN: usize = 2;
pub(super) const MAX_PAYLOAD: usize = 255;
/// Bytes of text per STATUSTEXT chunk.
pub(super) const STATUSTEXT_LEN: usize = 50;

pub(super) const CMD_NAV_RETURN_TO_LAUNCH: u16 = mav::MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH as u16;
pub(super) const CMD_NAV_LAND: u16 = mav::MavCmd::MAV_CMD_NAV_LAND as u16;
pub(super) const CMD_NAV_TAKEOFF: u16 = mav::MavCmd::MAV_CMD_NAV_TAKEOFF as u16;
pub(super) const CMD_DO_REPOSITION: u16 = mav::MavCmd::MAV_CMD_DO_REPOSITION as u16;
/// QGroundControl's component id: PX4 explains refused mode changes only to it.
pub(super) const MAV_COMP_ID_MISSIONPLANNER: u8 = 190;
pub(super) const CMD_DO_SET_MODE: u16 = mav::MavCmd::MAV_CMD_DO_SET_MODE as u16;
pub(super) const CMD_COMPONENT_ARM_DISARM: u16 = mav::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM as u16;
// Superseded by MAV_CMD_REQUEST_MESSAGE(MESSAGE_INTERVAL) in the spec, still sent by clients.
pub(super) const CMD_GET_MESSAGE_INTERVAL: u16 = 510;
pub(super) const CMD_SET_MESSAGE_INTERVAL: u16 = mav::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL as u16;
pub(super) const CMD_REQUEST_MESSAGE: u16 = mav::MavCmd::MAV_CMD_REQUEST_MESSAGE as u16;
// Superseded by MAV_CMD_REQUEST_MESSAGE(AUTOPILOT_VERSION), still sent by MAVSDK and QGC.
pub(super) const CMD_REQUEST_AUTOPILOT_CAPABILITIES: u16 = 520;
/// SET_MODE (superseded by MAV_CMD_DO_SET_MODE, still sent by MAVROS and QGC).
pub(super) const MSG_SET_MODE: u32 = 11;

/// MAV_CMD_COMPONENT_ARM_DISARM param2 that forces the action (PX4: skips checks, disarms in
/// the air).
pub(super) const ARM_DISARM_FORCE_MAGIC: i64 = 21196;

/// A message ready to be framed: id, CRC extra, truncated MAVLink 2 payload.
#[derive(Clone, Copy)]
pub(super) struct Outgoing {
    pub(super) id: u32,
    pub(super) extra_crc: u8,
    pub(super) name: &'static str,
    pub(super) payload: [u8; MAX_PAYLOAD],
    pub(super) len: usize,
}

impl Outgoing {
    pub(super) fn of<D: MessageData>(data: &D) -> Self {
        let mut payload = [0u8; MAX_PAYLOAD];
        // The buffer holds the largest payload, so `ser` cannot run out of room.
        let len = data.ser(MavlinkVersion::V2, &mut payload);
        Self {
            id: D::ID,
            extra_crc: D::EXTRA_CRC,
            name: D::NAME,
            payload,
            len: truncated_len(&payload[..len]),
        }
    }

    /// STATUSTEXT written by hand (the crate has no id / chunk_seq extension fields):
    /// severity u8, text [u8; 50], id u16, chunk_seq u8.
    pub(super) fn statustext(severity: u8, text: &[u8], id: u16, chunk_seq: u8) -> Self {
        let mut payload = [0u8; MAX_PAYLOAD];
        payload[0] = severity;
        let n = text.len().min(STATUSTEXT_LEN);
        payload[1..1 + n].copy_from_slice(&text[..n]);
        payload[51..53].copy_from_slice(&id.to_le_bytes());
        payload[53] = chunk_seq;
        Self {
            id: mav::STATUSTEXT_DATA::ID,
            extra_crc: mav::STATUSTEXT_DATA::EXTRA_CRC,
            name: mav::STATUSTEXT_DATA::NAME,
            payload,
            len: truncated_len(&payload[..54]),
        }
    }

    /// COMMAND_ACK written by hand: the crate (without `mav2-message-extensions`) has neither
    /// the target_system/target_component extension fields nor a way to ack a command id that
    /// is not in its MavCmd enum.
    pub(super) fn command_ack(
        command: u16,
        result: CommandResult,
        target_system: u8,
        target: u8,
    ) -> Self {
        let mut payload = [0u8; MAX_PAYLOAD];
        // Wire order: command u16, result u8, then the extensions progress u8,
        // result_param2 i32, target_system u8, target_component u8.
        payload[0..2].copy_from_slice(&command.to_le_bytes());
        payload[2] = result.mav_result();
        payload[8] = target_system;
        payload[9] = target;
        Self {
            id: mav::COMMAND_ACK_DATA::ID,
            extra_crc: mav::COMMAND_ACK_DATA::EXTRA_CRC,
            name: mav::COMMAND_ACK_DATA::NAME,
            payload,
            len: truncated_len(&payload[..10]),
        }
    }
}

/// MAVLink 2 drops trailing zero bytes of the payload (keeping at least one).
pub(super) fn truncated_len(payload: &[u8]) -> usize {
    let mut len = payload.len();
    while len > 1 && payload[len - 1] == 0 {
        len -= 1;
    }
    len
}

/// A frame found in a datagram.
#[derive(Debug, Clone, Copy)]
pub(super) struct Frame<'a> {
    pub(super) system_id: u8,
    pub(super) component_id: u8,
    pub(super) msg_id: u32,
    pub(super) payload: &'a [u8],
    /// Bytes the frame occupies, from its start-of-frame byte.
    pub(super) len: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum FrameError {
    Truncated,
    BadFlags,
    UnknownMessage,
    BadCrc,
}

pub(super) fn known_message(id: u32) -> bool {
    mav::MavMessage::default_message_from_id(id).is_some()
}

/// Parses the frame starting at `buf[0]` (a start-of-frame byte).
pub(super) fn parse_frame(buf: &[u8]) -> Result<Frame<'_>, FrameError> {
    let stx = buf.first().copied().ok_or(FrameError::Truncated)?;
    let payload_len = usize::from(*buf.get(1).ok_or(FrameError::Truncated)?);
    let (header_len, signature_len) = match stx {
        STX_V2 => {
            let incompat = *buf.get(2).ok_or(FrameError::Truncated)?;
            if incompat & !IFLAG_SIGNED != 0 {
                return Err(FrameError::BadFlags);
            }
            let sig = if incompat & IFLAG_SIGNED != 0 {
                SIGNATURE_LEN
            } else {
                0
            };
            (V2_HEADER_LEN, sig)
        }
        STX_V1 => (V1_HEADER_LEN, 0),
        _ => return Err(FrameError::Truncated),
    };
    let total = header_len + payload_len + CRC_LEN + signature_len;
    let frame = buf.get(..total).ok_or(FrameError::Truncated)?;
    let (system_id, component_id, msg_id) = if stx == STX_V2 {
        (
            frame[5],
            frame[6],
            u32::from_le_bytes([frame[7], frame[8], frame[9], 0]),
        )
    } else {
        (frame[3], frame[4], u32::from(frame[5]))
    };
    if !known_message(msg_id) {
        return Err(FrameError::UnknownMessage);
    }
    let crc_at = header_len + payload_len;
    let crc = u16::from_le_bytes([frame[crc_at], frame[crc_at + 1]]);
    let extra = <mav::MavMessage as mavlink::Message>::extra_crc(msg_id);
    if mavlink::calculate_crc(&frame[1..crc_at], extra) != crc {
        return Err(FrameError::BadCrc);
    }
    Ok(Frame {
        system_id,
        component_id,
        msg_id,
        payload: &frame[header_len..crc_at],
        len: total,
    })
}

/// A payload, zero-extended to the largest size (MAVLink 2 truncates trailing zeros; older
/// senders omit extension fields).
pub(super) struct Payload([u8; MAX_PAYLOAD]);

impl Payload {
    pub(super) fn new(bytes: &[u8]) -> Self {
        let mut p = [0u8; MAX_PAYLOAD];
        let n = bytes.len().min(MAX_PAYLOAD);
        p[..n].copy_from_slice(&bytes[..n]);
        Self(p)
    }

    pub(super) fn array<const N: usize>(&self, at: usize) -> [u8; N] {
        let mut out = [0u8; N];
        if let Some(src) = self.0.get(at..at + N) {
            out.copy_from_slice(src);
        }
        out
    }

    pub(super) fn u8(&self, at: usize) -> u8 {
        self.0.get(at).copied().unwrap_or(0)
    }

    pub(super) fn u16(&self, at: usize) -> u16 {
        u16::from_le_bytes(self.array(at))
    }

    pub(super) fn u32(&self, at: usize) -> u32 {
        u32::from_le_bytes(self.array(at))
    }

    pub(super) fn i32(&self, at: usize) -> i32 {
        i32::from_le_bytes(self.array(at))
    }

    pub(super) fn i64(&self, at: usize) -> i64 {
        i64::from_le_bytes(self.array(at))
    }

    pub(super) fn f32(&self, at: usize) -> f32 {
        f32::from_le_bytes(self.array(at))
    }
}

/// A command from COMMAND_LONG or COMMAND_INT, decoded by hand so that command ids outside
/// the crate's MavCmd enum can still be answered UNSUPPORTED.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Command {
    pub(super) command: u16,
    pub(super) target_system: u8,
    pub(super) target_component: u8,
    /// param1..param7; for COMMAND_INT, 5 and 6 are the integers x and y.
    pub(super) params: [f32; 7],
    /// COMMAND_INT: x and y as sent (degE7 for global frames); INT32_MAX (unset) is `None`.
    pub(super) int_position: bool,
    pub(super) x_int: Option<i32>,
    pub(super) y_int: Option<i32>,
    /// The sender's component id (filled in by the endpoint, 0 from `decode`).
    pub(super) source_component: u8,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct PositionTarget {
    pub(super) target_system: u8,
    pub(super) target_component: u8,
    pub(super) frame: u8,
    pub(super) type_mask: u16,
    /// x, y, z (m) for SET_POSITION_TARGET_LOCAL_NED; latitude, longitude (degrees, from
    /// degE7) and altitude (m) for SET_POSITION_TARGET_GLOBAL_INT.
    pub(super) pos: [f64; 3],
    pub(super) vel: [f64; 3],
    pub(super) acc: [f64; 3],
    pub(super) yaw: f64,
    pub(super) yaw_rate: f64,
}

/// SET_ATTITUDE_TARGET's fields.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct AttitudeTargetMsg {
    pub(super) target_system: u8,
    pub(super) target_component: u8,
    pub(super) type_mask: u8,
    /// w, x, y, z.
    pub(super) q: [f32; 4],
    pub(super) body_rates: [f32; 3],
    pub(super) thrust: f32,
    pub(super) thrust_body: [f32; 3],
}

/// The messages the endpoint acts on, decoded from raw payloads (MAVLink wire order: fields
/// sorted by size, extensions after).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Inbound {
    Heartbeat {
        mav_type: u8,
    },
    Command(Command),
    SetPositionTarget(PositionTarget),
    SetPositionTargetGlobal(PositionTarget),
    SetAttitudeTarget(AttitudeTargetMsg),
    SetMode {
        target_system: u8,
        base_mode: u8,
        custom_mode: u32,
    },
    Timesync {
        tc1: i64,
        ts1: i64,
    },
    Other,
}

/// SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT share their layout after x, y, z (or
/// latitude, longitude, altitude), which the caller decodes.
fn position_target(p: &Payload, pos: [f64; 3]) -> PositionTarget {
    PositionTarget {
        pos,
        vel: [p.f32(16), p.f32(20), p.f32(24)].map(f64::from),
        acc: [p.f32(28), p.f32(32), p.f32(36)].map(f64::from),
        yaw: f64::from(p.f32(40)),
        yaw_rate: f64::from(p.f32(44)),
        type_mask: p.u16(48),
        target_system: p.u8(50),
        target_component: p.u8(51),
        frame: p.u8(52),
    }
}

pub(super) fn decode(msg_id: u32, payload: &[u8]) -> Inbound {
    let p = Payload::new(payload);
    match msg_id {
        mav::HEARTBEAT_DATA::ID => Inbound::Heartbeat { mav_type: p.u8(4) },
        mav::COMMAND_LONG_DATA::ID => Inbound::Command(Command {
            command: p.u16(28),
            target_system: p.u8(30),
            target_component: p.u8(31),
            params: std::array::from_fn(|i| p.f32(4 * i)),
            int_position: false,
            x_int: None,
            y_int: None,
            source_component: 0,
        }),
        mav::COMMAND_INT_DATA::ID => {
            let mut params = [0f32; 7];
            for (i, v) in params.iter_mut().take(4).enumerate() {
                *v = p.f32(4 * i);
            }
            params[4] = p.i32(16) as f32;
            params[5] = p.i32(20) as f32;
            params[6] = p.f32(24);
            let unset = |v: i32| (v != i32::MAX).then_some(v);
            Inbound::Command(Command {
                command: p.u16(28),
                target_system: p.u8(30),
                target_component: p.u8(31),
                params,
                int_position: true,
                x_int: unset(p.i32(16)),
                y_int: unset(p.i32(20)),
                source_component: 0,
            })
        }
        mav::SET_POSITION_TARGET_LOCAL_NED_DATA::ID => {
            let xyz = [p.f32(4), p.f32(8), p.f32(12)].map(f64::from);
            Inbound::SetPositionTarget(position_target(&p, xyz))
        }
        // The same layout with lat_int, lon_int (i32 degE7) and alt (f32) for x, y, z.
        mav::SET_POSITION_TARGET_GLOBAL_INT_DATA::ID => {
            let lat_lon_alt = [
                f64::from(p.i32(4)) * 1e-7,
                f64::from(p.i32(8)) * 1e-7,
                f64::from(p.f32(12)),
            ];
            Inbound::SetPositionTargetGlobal(position_target(&p, lat_lon_alt))
        }
        // time_boot_ms u32, q f32[4], body roll/pitch/yaw rate f32, thrust f32,
        // target_system, target_component, type_mask u8, then the extension thrust_body.
        mav::SET_ATTITUDE_TARGET_DATA::ID => Inbound::SetAttitudeTarget(AttitudeTargetMsg {
            q: [p.f32(4), p.f32(8), p.f32(12), p.f32(16)],
            body_rates: [p.f32(20), p.f32(24), p.f32(28)],
            thrust: p.f32(32),
            target_system: p.u8(36),
            target_component: p.u8(37),
            type_mask: p.u8(38),
            thrust_body: [p.f32(39), p.f32(43), p.f32(47)],
        }),
        MSG_SET_MODE => Inbound::SetMode {
            custom_mode: p.u32(0),
            target_system: p.u8(4),
            base_mode: p.u8(5),
        },
        mav::TIMESYNC_DATA::ID => Inbound::Timesync {
            tc1: p.i64(0),
            ts1: p.i64(8),
        },
        _ => Inbound::Other,
    }
}

pub(super) fn command_name(id: u16) -> String {
    let name = match id {
        CMD_NAV_RETURN_TO_LAUNCH => "MAV_CMD_NAV_RETURN_TO_LAUNCH",
        CMD_NAV_LAND => "MAV_CMD_NAV_LAND",
        CMD_NAV_TAKEOFF => "MAV_CMD_NAV_TAKEOFF",
        CMD_DO_REPOSITION => "MAV_CMD_DO_REPOSITION",
        CMD_DO_SET_MODE => "MAV_CMD_DO_SET_MODE",
        CMD_COMPONENT_ARM_DISARM => "MAV_CMD_COMPONENT_ARM_DISARM",
        CMD_GET_MESSAGE_INTERVAL => "MAV_CMD_GET_MESSAGE_INTERVAL",
        CMD_SET_MESSAGE_INTERVAL => "MAV_CMD_SET_MESSAGE_INTERVAL",
        CMD_REQUEST_MESSAGE => "MAV_CMD_REQUEST_MESSAGE",
        CMD_REQUEST_AUTOPILOT_CAPABILITIES => "MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES",
        _ => return format!("MAV_CMD({id})"),
    };
    name.to_string()
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, deprecated)]
mod tests {
    use super::super::Px4CustomMode;
    use super::super::setpoints::FRAME_BODY_NED;
    use super::*;
    use mavlink::{MavHeader, Message};

    fn frame_of(msg: &mav::MavMessage, sys: u8, comp: u8) -> Vec<u8> {
        let mut out = Vec::new();
        let header = MavHeader {
            system_id: u32::from(sys),
            component_id: comp,
            sequence: 7,
        };
        mavlink::write_v2_msg(&mut out, header, msg).unwrap();
        out
    }

    fn frame_v1_of(msg: &mav::MavMessage, sys: u8, comp: u8) -> Vec<u8> {
        let mut out = Vec::new();
        let header = MavHeader {
            system_id: u32::from(sys),
            component_id: comp,
            sequence: 7,
        };
        mavlink::write_v1_msg(&mut out, header, msg).unwrap();
        out
    }

    #[test]
    fn parser_accepts_crate_frames_v1_and_v2() {
        let msg = mav::MavMessage::HEARTBEAT(mav::HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: mav::MavType::MAV_TYPE_GCS,
            autopilot: mav::MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: mav::MavModeFlag::empty(),
            system_status: mav::MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        });
        for bytes in [frame_of(&msg, 255, 190), frame_v1_of(&msg, 255, 190)] {
            let f = parse_frame(&bytes).unwrap();
            assert_eq!((f.system_id, f.component_id, f.msg_id), (255, 190, 0));
            assert_eq!(f.len, bytes.len());
            assert_eq!(
                decode(f.msg_id, f.payload),
                Inbound::Heartbeat {
                    mav_type: mav::MavType::MAV_TYPE_GCS as u8
                }
            );
            // Every single-bit flip after the start byte is caught.
            for i in 1..bytes.len() {
                for bit in 0..8 {
                    let mut b = bytes.clone();
                    b[i] ^= 1 << bit;
                    if let Ok(f) = parse_frame(&b) {
                        panic!("flip of byte {i} bit {bit} accepted: {f:?}");
                    }
                }
            }
            assert_eq!(
                parse_frame(&bytes[..bytes.len() - 1]).unwrap_err(),
                FrameError::Truncated
            );
        }
    }

    #[test]
    fn hand_decoders_agree_with_the_crate() {
        let long = mav::COMMAND_LONG_DATA {
            param1: 1.0,
            param2: 6.0,
            param3: f32::NAN,
            param4: 4.5,
            param5: -5.0,
            param6: 6.25,
            param7: 7.0,
            command: mav::MavCmd::MAV_CMD_DO_SET_MODE,
            target_system: 1,
            target_component: 0,
            confirmation: 3,
        };
        let bytes = frame_of(&mav::MavMessage::COMMAND_LONG(long.clone()), 9, 9);
        let f = parse_frame(&bytes).unwrap();
        let Inbound::Command(c) = decode(f.msg_id, f.payload) else {
            panic!("not a command");
        };
        assert_eq!(c.command, CMD_DO_SET_MODE);
        assert_eq!((c.target_system, c.target_component), (1, 0));
        assert_eq!(c.params[0], 1.0);
        assert_eq!(c.params[1], 6.0);
        assert!(c.params[2].is_nan());
        assert_eq!(&c.params[3..], &[4.5, -5.0, 6.25, 7.0]);

        let int = mav::COMMAND_INT_DATA {
            param1: 2.0,
            param2: 3.0,
            param3: 4.0,
            param4: 5.0,
            x: 473_977_420,
            y: -85_455_940,
            z: 12.5,
            command: mav::MavCmd::MAV_CMD_NAV_LAND,
            target_system: 1,
            target_component: 1,
            frame: mav::MavFrame::MAV_FRAME_GLOBAL,
            current: 0,
            autocontinue: 0,
        };
        let bytes = frame_of(&mav::MavMessage::COMMAND_INT(int), 9, 9);
        let f = parse_frame(&bytes).unwrap();
        let Inbound::Command(c) = decode(f.msg_id, f.payload) else {
            panic!("not a command");
        };
        assert_eq!(c.command, CMD_NAV_LAND);
        assert_eq!(&c.params[..4], &[2.0, 3.0, 4.0, 5.0]);
        assert_eq!(c.params[4], 473_977_420f32);
        assert_eq!(c.params[6], 12.5);

        let sp = mav::SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: 5,
            x: 1.0,
            y: 2.0,
            z: 3.0,
            vx: 0.5,
            vy: -0.25,
            vz: 0.125,
            afx: 7.0,
            afy: 8.0,
            afz: 9.0,
            yaw: 1.5,
            yaw_rate: -0.3,
            type_mask: mav::PositionTargetTypemask::from_bits_truncate(1479),
            target_system: 1,
            target_component: 1,
            coordinate_frame: mav::MavFrame::MAV_FRAME_BODY_NED,
        };
        let bytes = frame_of(&mav::MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp), 9, 9);
        let f = parse_frame(&bytes).unwrap();
        let Inbound::SetPositionTarget(p) = decode(f.msg_id, f.payload) else {
            panic!("not a setpoint");
        };
        assert_eq!(p.pos, [1.0, 2.0, 3.0]);
        assert_eq!(p.vel, [0.5, -0.25, 0.125]);
        assert_eq!(p.acc, [7.0, 8.0, 9.0]);
        assert_eq!((p.yaw, p.yaw_rate), (1.5, f64::from(-0.3f32)));
        assert_eq!(p.type_mask, 1479);
        assert_eq!(p.frame, FRAME_BODY_NED);

        let set_mode = mav::SET_MODE_DATA {
            custom_mode: Px4CustomMode::OFFBOARD.to_custom_mode(),
            target_system: 1,
            base_mode: mav::MavModeFlag::from_bits_truncate(129),
        };
        let bytes = frame_of(&mav::MavMessage::SET_MODE(set_mode), 9, 9);
        let f = parse_frame(&bytes).unwrap();
        assert_eq!(
            decode(f.msg_id, f.payload),
            Inbound::SetMode {
                target_system: 1,
                base_mode: 129,
                custom_mode: 393_216
            }
        );
    }

    #[test]
    fn command_ack_decodes_with_the_crate() {
        let ack = Outgoing::command_ack(CMD_NAV_LAND, CommandResult::Denied, 255, 190);
        let data =
            mav::COMMAND_ACK_DATA::deser(MavlinkVersion::V2, &ack.payload[..ack.len]).unwrap();
        assert_eq!(data.command, mav::MavCmd::MAV_CMD_NAV_LAND);
        assert_eq!(data.result, mav::MavResult::MAV_RESULT_DENIED);
        // The extension bytes carry the target.
        assert_eq!(ack.len, 10);
        assert_eq!((ack.payload[8], ack.payload[9]), (255, 190));
        assert_eq!(
            mav::MavMessage::extra_crc(mav::COMMAND_ACK_DATA::ID),
            ack.extra_crc
        );
    }
}
