//! Bad input on the receive path: random bytes, truncated frames, bad CRCs, wrong system and
//! component ids, bad and replayed signatures — more than 10^6 inputs. The receiver must
//! never panic, must count every byte and frame, and must still decode the next good frame.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::{Duration, Instant};

use mavlink_link::mavlink::dialects::common::{
    ATTITUDE_DATA, COMMAND_ACK_DATA, DISTANCE_SENSOR_DATA, EXTENDED_SYS_STATE_DATA,
    GPS_RAW_INT_DATA, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA, MavCmd, MavLandedState, MavMessage,
    MavModeFlag, MavResult, MavSensorOrientation, STATUSTEXT_DATA, SYS_STATUS_DATA,
};
use mavlink_link::mavlink::{MavHeader, write_v1_msg, write_v2_msg};
use mavlink_link::{Encoder, LinkConfig, ReceiveStats, Receiver};
use proptest::prelude::*;

/// splitmix64: a small deterministic generator, so that a failure reproduces.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
    fn byte(&mut self) -> u8 {
        self.next() as u8
    }
    /// Random bytes with frame-start bytes much more common than chance.
    fn garbage(&mut self, len: usize) -> Vec<u8> {
        (0..len)
            .map(|_| match self.below(16) {
                0 => 0xFD,
                1 => 0xFE,
                _ => self.byte(),
            })
            .collect()
    }
}

fn messages() -> Vec<MavMessage> {
    vec![
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 6 << 16,
            base_mode: MavModeFlag::from_bits_retain(129),
            ..Default::default()
        }),
        MavMessage::ATTITUDE(ATTITUDE_DATA {
            roll: 0.1,
            pitch: -0.2,
            yaw: 1.0,
            ..Default::default()
        }),
        MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            vx: 1.0,
            vy: 2.0,
            vz: -0.5,
            ..Default::default()
        }),
        MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
            landed_state: MavLandedState::MAV_LANDED_STATE_IN_AIR,
            ..Default::default()
        }),
        MavMessage::SYS_STATUS(SYS_STATUS_DATA {
            voltage_battery: 15_800,
            ..Default::default()
        }),
        MavMessage::DISTANCE_SENSOR(DISTANCE_SENSOR_DATA {
            min_distance: 10,
            max_distance: 1200,
            current_distance: 350,
            orientation: MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270,
            ..Default::default()
        }),
        MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_DO_SET_MODE,
            result: MavResult::MAV_RESULT_ACCEPTED,
        }),
        MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            text: "preflight ok".into(),
            ..Default::default()
        }),
        MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
            lat: 473_977_420,
            ..Default::default()
        }),
    ]
}

fn frame(system: u8, component: u8, message: &MavMessage, v1: bool) -> Vec<u8> {
    let header = MavHeader {
        system_id: u32::from(system),
        component_id: component,
        sequence: 0,
    };
    let mut out = Vec::new();
    if v1 {
        write_v1_msg(&mut out, header, message).unwrap();
    } else {
        write_v2_msg(&mut out, header, message).unwrap();
    }
    out
}

fn config() -> LinkConfig {
    LinkConfig {
        target_system: 1,
        target_component: 1,
        ..Default::default()
    }
}

/// Every byte and every valid frame is accounted for exactly once.
fn check_books(s: &ReceiveStats) {
    assert_eq!(
        s.bytes,
        s.frame_bytes + s.skipped_bytes + s.pending_bytes,
        "{s:?}"
    );
    assert_eq!(
        s.frames_valid,
        s.bad_flags
            + s.bad_signature
            + s.unsigned_rejected
            + s.other_system
            + s.impostor
            + s.other_component
            + s.messages_accepted,
        "{s:?}"
    );
}

#[test]
fn a_million_bad_datagrams() {
    let mut rng = Rng(0x70C4_D0E5);
    let pool = messages();
    let good: Vec<Vec<u8>> = pool
        .iter()
        .flat_map(|m| [frame(1, 1, m, false), frame(1, 1, m, true)])
        .collect();
    let heartbeat = frame(1, 1, &pool[0], false);
    let mut rx = Receiver::new(&config(), None);
    let t0 = Instant::now();
    let mut now = t0;
    const N: usize = 1_000_000;
    let (mut mutated, mut mutated_accepted) = (0u64, 0u64);
    let (mut mixed_expected, mut mixed_missing) = (0u64, 0u64);
    for i in 0..N {
        let before = *rx.stats();
        let mut expect_accepted = None;
        let input = match i % 6 {
            0 => {
                let len = rng.below(301);
                rng.garbage(len)
            }
            1 => {
                let f = &good[rng.below(good.len())];
                mutated += 1;
                f[..rng.below(f.len())].to_vec()
            }
            2 => {
                let mut f = good[rng.below(good.len())].clone();
                let at = rng.below(f.len());
                f[at] ^= 1 + rng.below(255) as u8;
                mutated += 1;
                f
            }
            3 => {
                let system = 2 + rng.below(254) as u8;
                let m = &pool[rng.below(pool.len())];
                frame(system, 1, m, rng.below(2) == 0)
            }
            4 => {
                let component = 2 + rng.below(254) as u8;
                frame(1, component, &pool[rng.below(pool.len())], false)
            }
            _ => {
                let mut d = Vec::new();
                let k = 1 + rng.below(4);
                for _ in 0..k {
                    let len = rng.below(40);
                    d.extend(rng.garbage(len));
                    d.extend(&good[rng.below(good.len())]);
                }
                let len = rng.below(40);
                d.extend(rng.garbage(len));
                expect_accepted = Some(k as u64);
                d
            }
        };
        rx.handle_datagram(&input, now);
        let after = *rx.stats();
        let accepted = after.messages_accepted - before.messages_accepted;
        match i % 6 {
            1 | 2 => mutated_accepted += accepted,
            3 => {
                assert_eq!(after.other_system, before.other_system + 1);
                assert_eq!(accepted, 0);
            }
            4 => {
                assert_eq!(after.other_component, before.other_component + 1);
                assert_eq!(accepted, 0);
            }
            _ => {}
        }
        if let Some(k) = expect_accepted {
            mixed_expected += k;
            mixed_missing += k.saturating_sub(accepted);
            if accepted < k {
                // Only a frame the garbage formed by chance can swallow a good one.
                assert!(
                    after.frames_valid - before.frames_valid > accepted,
                    "good frame lost without a colliding frame at input {i}"
                );
            }
        }
        // No stall: the next good datagram is decoded.
        now += Duration::from_micros(500);
        let hb_before = rx.stats().heartbeats;
        rx.handle_datagram(&heartbeat, now);
        assert_eq!(
            rx.stats().heartbeats,
            hb_before + 1,
            "stalled after input {i}"
        );
        assert_eq!(rx.telemetry().heartbeat.unwrap().received, now);
        now += Duration::from_micros(500);
        if i % 10_007 == 0 {
            check_books(rx.stats());
        }
    }
    let s = *rx.stats();
    check_books(&s);
    assert_eq!(s.datagrams, 2 * N as u64);
    // A frame damaged by a byte or cut short is never taken for itself; only a checksum
    // collision of the bytes left over could form another frame (≈ 2^-16 per candidate).
    assert!(
        mutated_accepted * 10_000 <= mutated,
        "{mutated_accepted} of {mutated} damaged frames accepted"
    );
    assert!(
        mixed_missing * 10_000 <= mixed_expected,
        "{mixed_missing} of {mixed_expected} good frames between garbage lost"
    );
    assert!(
        s.bad_crc > 100_000 && s.truncated > 100_000 && s.skipped_bytes > 10_000_000,
        "{s:?}"
    );
    assert!(s.other_system > 150_000 && s.other_component > 150_000);
    // The cache holds the good messages of the mixed datagrams.
    let c = rx.telemetry();
    assert_eq!(c.attitude.unwrap().value.roll_rad, f64::from(0.1f32));
    assert_eq!(c.distance_sensor.unwrap().value.current_distance_m, 3.5);
    assert!(c.extended_sys_state.is_some() && c.local_position.is_some() && c.sys_status.is_some());
    eprintln!(
        "{} inputs in {:?}; {s:?}; damaged accepted {mutated_accepted}/{mutated}, mixed lost {mixed_missing}/{mixed_expected}",
        2 * N,
        t0.elapsed()
    );
}

#[test]
fn signatures_are_checked_and_counted() {
    let key = [0x5A; 32];
    let mut rx = Receiver::new(&config(), Some(key));
    let mut rng = Rng(42);
    let pool = messages();
    let mut good = Encoder::new(1, 1, Some(key), 3);
    let mut wrong_key = Encoder::new(1, 1, Some([0xA5; 32]), 3);
    let mut unsigned = Encoder::new(1, 1, None, 0);
    let mut last_good: Option<Vec<u8>> = None;
    let now = Instant::now();
    const N: usize = 200_000;
    let mut expected = ReceiveStats::default();
    for _ in 0..N {
        let m = &pool[rng.below(pool.len())];
        let before = *rx.stats();
        let (input, counter): (Vec<u8>, fn(&ReceiveStats) -> u64) = match rng.below(6) {
            0 | 1 => {
                let f = good.encode(m);
                last_good = Some(f.clone());
                (f, |s| s.messages_accepted)
            }
            2 => (wrong_key.encode(m), |s| s.bad_signature),
            3 => (unsigned.encode(m), |s| s.unsigned_rejected),
            4 => match &last_good {
                // A replayed frame: its timestamp is not newer than the last one seen.
                Some(f) => (f.clone(), |s| s.bad_signature),
                None => (frame(1, 1, m, true), |s| s.unsigned_rejected),
            },
            _ => {
                // The signature is not covered by the checksum: a damaged signature byte
                // leaves a valid frame with a bad signature.
                let mut f = good.encode(m);
                let n = f.len();
                f[n - 1 - rng.below(6)] ^= 1 + rng.below(255) as u8;
                (f, |s| s.bad_signature)
            }
        };
        rx.handle_datagram(&input, now);
        let after = *rx.stats();
        assert_eq!(counter(&after), counter(&before) + 1, "{after:?}");
        assert_eq!(after.frames_valid, before.frames_valid + 1);
        expected.frames_valid += 1;
    }
    let s = *rx.stats();
    check_books(&s);
    assert_eq!(s.frames_valid, expected.frames_valid);
    assert!(s.bad_signature > 0 && s.unsigned_rejected > 0 && s.messages_accepted > 0);
    assert!(rx.telemetry().heartbeat.is_some());
}

#[test]
fn serial_stream_resynchronises() {
    let mut rng = Rng(7);
    let pool = messages();
    let mut rx = Receiver::new(&config(), None);
    let heartbeat = frame(1, 1, &pool[0], false);
    let now = Instant::now();
    let mut missing = 0u64;
    const N: usize = 100_000;
    for i in 0..N {
        let len = rng.below(120);
        let g = rng.garbage(len);
        rx.handle_stream(&g, now);
        let hb_before = rx.stats().heartbeats;
        // A good frame, then enough bytes to complete any frame a garbage start byte
        // announced, fed in random pieces.
        let mut tail = heartbeat.clone();
        tail.extend(std::iter::repeat_n(0u8, 300));
        let mut at = 0;
        while at < tail.len() {
            let n = (1 + rng.below(64)).min(tail.len() - at);
            rx.handle_stream(&tail[at..at + n], now);
            at += n;
            assert!(rx.stats().pending_bytes <= 280, "buffer grows at {i}");
        }
        missing += (hb_before + 1).saturating_sub(rx.stats().heartbeats);
    }
    check_books(rx.stats());
    assert!(
        missing * 10_000 <= N as u64,
        "{missing} of {N} heartbeats lost in the stream"
    );
    assert!(rx.stats().bad_crc > 0 && rx.stats().skipped_bytes > 0);
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 2000,
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    /// A good frame inside arbitrary bytes is decoded, unless those bytes themselves happen
    /// to form a checksum-valid frame that covers it.
    #[test]
    fn good_frame_inside_garbage(
        prefix in proptest::collection::vec(any::<u8>(), 0..300),
        suffix in proptest::collection::vec(any::<u8>(), 0..300),
        v1 in any::<bool>(),
    ) {
        let mut rx = Receiver::new(&config(), None);
        let hb = frame(1, 1, &messages()[0], v1);
        let mut d = prefix.clone();
        d.extend(&hb);
        d.extend(&suffix);
        rx.handle_datagram(&d, Instant::now());
        let s = *rx.stats();
        check_books(&s);
        prop_assert!(s.heartbeats == 1 || s.frames_valid > 1, "{:?}", s);
    }

    /// Arbitrary bytes never panic and are all accounted for, as datagrams and as a stream.
    #[test]
    fn arbitrary_bytes(data in proptest::collection::vec(any::<u8>(), 0..600), cut in 0usize..600) {
        let now = Instant::now();
        let mut rx = Receiver::new(&config(), Some([1; 32]));
        rx.handle_datagram(&data, now);
        check_books(rx.stats());
        let cut = cut.min(data.len());
        rx.handle_stream(&data[..cut], now);
        rx.handle_stream(&data[cut..], now);
        check_books(rx.stats());
        rx.check_timeouts(now + Duration::from_secs(10));
    }
}
