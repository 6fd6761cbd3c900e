//! Outgoing frames: MAVLink 2 serialisation with sequence numbers and optional signing.

use mavlink::dialects::common::{LANDING_TARGET_DATA, MavMessage};
use mavlink::{
    MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message, MessageData, SigningConfig,
    SigningData,
};

/// Serialises our messages as MAVLink 2 frames, numbering and (when a key is set) signing
/// them.
///
/// Signing timestamps must increase on the wire, so one encoder is shared by everything that
/// sends on a link and a frame is sent before the next one is encoded.
pub struct Encoder {
    system_id: u8,
    component_id: u8,
    sequence: u8,
    signing: Option<SigningData>,
}

impl std::fmt::Debug for Encoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Encoder")
            .field("system_id", &self.system_id)
            .field("component_id", &self.component_id)
            .field("sequence", &self.sequence)
            .field("signing", &self.signing.is_some())
            .finish()
    }
}

impl Encoder {
    /// An encoder for frames from `system_id`/`component_id`, signed with `signing_key` (and
    /// `link_id`) when one is given.
    pub fn new(
        system_id: u8,
        component_id: u8,
        signing_key: Option<[u8; 32]>,
        link_id: u8,
    ) -> Self {
        Self {
            system_id,
            component_id,
            sequence: 0,
            signing: signing_key
                .map(|key| SigningData::from_config(SigningConfig::new(key, link_id, true, false))),
        }
    }

    /// Whether frames are signed.
    pub fn signs(&self) -> bool {
        self.signing.is_some()
    }

    fn next_header(&mut self) -> MavHeader {
        let header = MavHeader {
            system_id: u32::from(self.system_id),
            component_id: self.component_id,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        header
    }

    /// The next frame carrying `message`.
    pub fn encode(&mut self, message: &MavMessage) -> Vec<u8> {
        let header = self.next_header();
        let mut raw = MAVLinkV2MessageRaw::new();
        match &self.signing {
            Some(signing) => {
                raw.serialize_message_for_signing(header, message);
                signing.sign_message(&mut raw);
            }
            None => raw.serialize_message(header, message),
        }
        raw.raw_bytes().to_vec()
    }

    /// The next frame carrying a payload our dialect cannot express (extension fields):
    /// `data` writes it.
    pub fn encode_data<D: MessageData>(&mut self, data: &D) -> Vec<u8> {
        let header = self.next_header();
        let mut raw = MAVLinkV2MessageRaw::new();
        if let Some(signing) = &self.signing {
            // serialize_message_data keeps the incompatibility flags already set.
            *raw.incompatibility_flags_mut() = IFLAG_SIGNED;
            raw.serialize_message_data(header, data);
            signing.sign_message(&mut raw);
        } else {
            raw.serialize_message_data(header, data);
        }
        raw.raw_bytes().to_vec()
    }
}

const IFLAG_SIGNED: u8 = 0x01;

/// LANDING_TARGET with its MAVLink 2 extension fields (x, y, z, q, type, position_valid), which
/// the `mavlink` crate's dialect leaves out: PX4 takes a target position only through them.
#[derive(Debug, Clone, PartialEq)]
pub struct LandingTargetFull {
    pub base: LANDING_TARGET_DATA,
    /// Target position in `base.frame`, m.
    pub position_m: [f32; 3],
    /// Target orientation (w, x, y, z).
    pub q: [f32; 4],
    /// LANDING_TARGET_TYPE.
    pub target_type: u8,
    pub position_valid: bool,
}

impl MessageData for LandingTargetFull {
    type Message = MavMessage;
    const ID: u32 = LANDING_TARGET_DATA::ID;
    const NAME: &'static str = LANDING_TARGET_DATA::NAME;
    const EXTRA_CRC: u8 = LANDING_TARGET_DATA::EXTRA_CRC;
    const ENCODED_LEN: usize = 60;

    fn ser(&self, _version: MavlinkVersion, payload: &mut [u8]) -> usize {
        let b = &self.base;
        let mut at = 0;
        let mut put = |bytes: &[u8]| {
            payload[at..at + bytes.len()].copy_from_slice(bytes);
            at += bytes.len();
        };
        // Base fields in wire order (largest type first), then the extensions as declared.
        put(&b.time_usec.to_le_bytes());
        for v in [b.angle_x, b.angle_y, b.distance, b.size_x, b.size_y] {
            put(&v.to_le_bytes());
        }
        put(&[b.target_num, b.frame as u8]);
        for v in self.position_m.iter().chain(self.q.iter()) {
            put(&v.to_le_bytes());
        }
        put(&[self.target_type, u8::from(self.position_valid)]);
        // MAVLink 2 drops trailing zero bytes (at least one byte stays).
        let mut len = at;
        while len > 1 && payload[len - 1] == 0 {
            len -= 1;
        }
        len
    }

    fn deser(
        _version: MavlinkVersion,
        _payload: &[u8],
    ) -> Result<Self, mavlink::error::ParserError> {
        Err(mavlink::error::ParserError::UnknownMessage { id: Self::ID })
    }
}

/// One checksum-valid MAVLink frame found in a buffer (its signature, if any, unchecked).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RawFrame<'a> {
    /// The whole frame, start byte to the end of the checksum or signature.
    pub bytes: &'a [u8],
    pub version: mavlink::MavlinkVersion,
    /// MAVLink 2 incompatibility flags (0 for MAVLink 1).
    pub incompat_flags: u8,
    pub signed: bool,
    pub sequence: u8,
    pub system_id: u8,
    pub component_id: u8,
    pub message_id: u32,
    /// The payload as sent (MAVLink 2 drops trailing zeros: read it with [`PayloadReader`]).
    pub payload: &'a [u8],
}

/// What [`split_frame`] found at the start of a buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Split<'a> {
    /// Not enough bytes for the frame its header announces.
    Incomplete,
    /// A start byte, but no frame: its checksum does not match.
    BadCrc,
    /// A start byte, but a message id outside the common dialect (cannot be checked).
    UnknownMessage,
    /// A checksum-valid frame.
    Frame(RawFrame<'a>),
}

const STX_V1: u8 = 0xFE;
const STX_V2: u8 = 0xFD;
const SIGNATURE_LEN: usize = 13;

/// Whether `b` starts a MAVLink frame.
pub fn is_start_byte(b: u8) -> bool {
    b == STX_V1 || b == STX_V2
}

/// Looks at the frame candidate at the start of `buf`, which begins with a start byte
/// ([`is_start_byte`]): framing per the MAVLink serialisation spec, the checksum (CRC-16/MCRF4XX
/// over everything after the start byte plus the message's CRC_EXTRA) deciding whether it is a
/// frame at all.
pub fn split_frame(buf: &[u8]) -> Split<'_> {
    let v2 = buf.first() == Some(&STX_V2);
    let header_len = if v2 { 10 } else { 6 };
    if buf.len() < header_len {
        return Split::Incomplete;
    }
    let payload_len = usize::from(buf[1]);
    let (flags, sequence, system_id, component_id, message_id) = if v2 {
        (
            buf[2],
            buf[4],
            buf[5],
            buf[6],
            u32::from_le_bytes([buf[7], buf[8], buf[9], 0]),
        )
    } else {
        (0, buf[2], buf[3], buf[4], u32::from(buf[5]))
    };
    let signed = v2 && flags & IFLAG_SIGNED != 0;
    let crc_at = header_len + payload_len;
    let total = crc_at + 2 + if signed { SIGNATURE_LEN } else { 0 };
    if buf.len() < total {
        return Split::Incomplete;
    }
    if MavMessage::default_message_from_id(message_id).is_none() {
        return Split::UnknownMessage;
    }
    let crc = u16::from_le_bytes([buf[crc_at], buf[crc_at + 1]]);
    if mavlink::calculate_crc(&buf[1..crc_at], MavMessage::extra_crc(message_id)) != crc {
        return Split::BadCrc;
    }
    Split::Frame(RawFrame {
        bytes: &buf[..total],
        version: if v2 {
            MavlinkVersion::V2
        } else {
            MavlinkVersion::V1
        },
        incompat_flags: flags,
        signed,
        sequence,
        system_id,
        component_id,
        message_id,
        payload: &buf[header_len..crc_at],
    })
}

/// Every checksum-valid frame in `buf`, in order; garbage between frames is skipped (after
/// anything that is not a frame the scan resumes one byte later, so a corrupt frame never
/// hides a good one). Returns how many bytes were used up: all of them when `complete` (a
/// datagram), else up to the start of a frame cut off at the end (a stream: keep the rest for
/// the next call).
pub fn scan_frames<'a>(
    buf: &'a [u8],
    complete: bool,
    mut on_frame: impl FnMut(RawFrame<'a>),
) -> usize {
    let mut i = 0;
    while i < buf.len() {
        if !is_start_byte(buf[i]) {
            i += 1;
            continue;
        }
        match split_frame(&buf[i..]) {
            Split::Frame(f) => {
                i += f.bytes.len();
                on_frame(f);
            }
            Split::Incomplete if !complete => break,
            _ => i += 1,
        }
    }
    i
}

/// Reads little-endian fields from a MAVLink payload, as zeros past its end (MAVLink 2 drops
/// trailing zero bytes).
#[derive(Debug)]
pub struct PayloadReader<'a> {
    payload: &'a [u8],
    at: usize,
}

impl<'a> PayloadReader<'a> {
    pub fn new(payload: &'a [u8]) -> Self {
        Self { payload, at: 0 }
    }

    /// Skips `n` bytes.
    pub fn skip(&mut self, n: usize) {
        self.at += n;
    }

    pub fn i16(&mut self) -> i16 {
        i16::from_le_bytes(self.bytes())
    }

    pub fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.bytes())
    }

    /// `n` bytes of a char array, up to its first NUL, as text (invalid UTF-8 replaced).
    pub fn text(&mut self, n: usize) -> String {
        let start = self.at.min(self.payload.len());
        let end = (self.at + n).min(self.payload.len());
        self.at += n;
        let bytes = &self.payload[start..end];
        let len = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
        String::from_utf8_lossy(&bytes[..len]).into_owned()
    }

    pub fn i32(&mut self) -> i32 {
        i32::from_le_bytes(self.bytes())
    }

    pub fn f32(&mut self) -> f32 {
        f32::from_le_bytes(self.bytes())
    }

    fn bytes<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0u8; N];
        for (i, o) in out.iter_mut().enumerate() {
            *o = self.payload.get(self.at + i).copied().unwrap_or(0);
        }
        self.at += N;
        out
    }

    pub fn u8(&mut self) -> u8 {
        self.bytes::<1>()[0]
    }

    pub fn u16(&mut self) -> u16 {
        u16::from_le_bytes(self.bytes())
    }

    pub fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.bytes())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use mavlink::dialects::common::HEARTBEAT_DATA;

    #[test]
    fn frames_are_numbered_and_signed() {
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        let mut plain = Encoder::new(7, 191, None, 0);
        let a = plain.encode(&hb);
        let b = plain.encode(&hb);
        assert_eq!(a[0], 0xFD);
        assert_eq!((a[4], b[4]), (0, 1), "sequence");
        assert_eq!((a[5], a[6]), (7, 191));
        assert_eq!(a[2] & 1, 0);
        let mut signed = Encoder::new(7, 191, Some([3; 32]), 9);
        let s = signed.encode(&hb);
        assert_eq!(s[2] & 1, 1);
        assert_eq!(s.len(), a.len() + 13);
        assert_eq!(s[s.len() - 13], 9, "link id");
    }

    #[test]
    fn reader_zero_extends() {
        let mut r = PayloadReader::new(&[1, 2, 3]);
        assert_eq!(r.u16(), 0x0201);
        assert_eq!(r.u32(), 3);
        assert_eq!(r.u8(), 0);
    }
}
