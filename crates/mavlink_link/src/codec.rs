//! Outgoing frames: MAVLink 2 serialisation with sequence numbers and optional signing.

use mavlink::dialects::common::MavMessage;
use mavlink::{MAVLinkV2MessageRaw, MavHeader, SigningConfig, SigningData};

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

    /// The next frame carrying `message`.
    pub fn encode(&mut self, message: &MavMessage) -> Vec<u8> {
        let header = MavHeader {
            system_id: u32::from(self.system_id),
            component_id: self.component_id,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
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
}

/// Reads little-endian fields from a MAVLink payload, as zeros past its end (MAVLink 2 drops
/// trailing zero bytes).
#[derive(Debug)]
pub(crate) struct PayloadReader<'a> {
    payload: &'a [u8],
    at: usize,
}

impl<'a> PayloadReader<'a> {
    pub(crate) fn new(payload: &'a [u8]) -> Self {
        Self { payload, at: 0 }
    }

    fn bytes<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0u8; N];
        for (i, o) in out.iter_mut().enumerate() {
            *o = self.payload.get(self.at + i).copied().unwrap_or(0);
        }
        self.at += N;
        out
    }

    pub(crate) fn u8(&mut self) -> u8 {
        self.bytes::<1>()[0]
    }

    pub(crate) fn u16(&mut self) -> u16 {
        u16::from_le_bytes(self.bytes())
    }

    pub(crate) fn u32(&mut self) -> u32 {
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
