//! A flood of garbage on the link's UDP port from another socket while a vehicle streams
//! heartbeats: the heartbeats still get through and are counted, the link stays up, our own
//! stream keeps its rate, and the garbage is counted.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::net::UdpSocket;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use common::{PX4, Vehicle, test_config, wait_for};
use mavlink_link::mavlink::dialects::common::{HEARTBEAT_DATA, MavMessage};
use mavlink_link::{Encoder, Link, LinkConfig, LinkEvent};
use msgs::VelocityCommand;

#[test]
fn garbage_flood_does_not_stall_the_link() {
    let config = LinkConfig {
        link_timeout_s: 0.5,
        ..test_config()
    };
    let link = Link::connect(&config).unwrap();
    let link_addr = link.local_addr().unwrap();
    let vehicle = Vehicle::start(link_addr, PX4, 6 << 16);
    wait_for("link up", Duration::from_secs(1), || {
        link.snapshot(0).link_ok
    });
    link.set_velocity(VelocityCommand {
        vx_mps: 0.5,
        ..Default::default()
    });
    let before = link.stats();

    let stop = Arc::new(AtomicBool::new(false));
    let sent = Arc::new(AtomicU64::new(0));
    let flooder = {
        let (stop, sent) = (stop.clone(), sent.clone());
        std::thread::spawn(move || {
            let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
            let mut state = 0x1234_5678_u64;
            let mut impostor = Encoder::new(42, 1, None, 0);
            let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
            let mut n = 0u64;
            while !stop.load(Ordering::Relaxed) {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                let datagram: Vec<u8> = match state % 4 {
                    // A valid heartbeat from another system.
                    0 => impostor.encode(&hb),
                    // A truncated frame.
                    1 => {
                        let f = impostor.encode(&hb);
                        f[..(state >> 8) as usize % f.len()].to_vec()
                    }
                    _ => {
                        let len = 1 + (state >> 16) as usize % 280;
                        (0..len)
                            .map(|i| {
                                let b = (state >> (i % 57)) as u8 ^ i as u8;
                                if i % 23 == 0 { 0xFD } else { b }
                            })
                            .collect()
                    }
                };
                if socket.send_to(&datagram, link_addr).is_ok() {
                    n += 1;
                }
                // About 100 000 datagrams/s, 2000 times a vehicle's traffic: as fast as the
                // receive thread decodes on a loaded 2-core machine, so that the kernel does
                // not drop the vehicle's heartbeats for us (unthrottled, it drops a third).
                if n.is_multiple_of(100) {
                    std::thread::sleep(Duration::from_millis(1));
                }
            }
            sent.store(n, Ordering::Relaxed);
        })
    };

    let t0 = Instant::now();
    let flood = Duration::from_millis(1500);
    let mut events = Vec::new();
    while t0.elapsed() < flood {
        events.extend(link.drain_events());
        assert!(link.snapshot(0).link_ok, "link down during the flood");
        std::thread::sleep(Duration::from_millis(20));
    }
    stop.store(true, Ordering::Relaxed);
    flooder.join().unwrap();
    let t_end = Instant::now();
    events.extend(link.drain_events());
    assert!(
        !events
            .iter()
            .any(|e| matches!(e, LinkEvent::Lost { .. } | LinkEvent::Takeover { .. })),
        "{events:?}"
    );

    let after = link.stats();
    let flood_sent = sent.load(Ordering::Relaxed);
    let received = after.rx.datagrams - before.rx.datagrams;
    let heartbeats = after.rx.heartbeats - before.rx.heartbeats;
    eprintln!(
        "flood: {flood_sent} datagrams sent, {received} received; {heartbeats} heartbeats at 20 Hz in {:?}; {:?}",
        t_end - t0,
        after.rx
    );
    assert!(flood_sent > 20_000, "flood too weak: {flood_sent}");
    assert!(
        heartbeats >= 24,
        "{heartbeats} of ~30 heartbeats got through"
    );
    assert!(after.rx.other_system - before.rx.other_system > 1000);
    assert!(after.rx.truncated > before.rx.truncated + 1000);
    assert!(after.rx.skipped_bytes > before.rx.skipped_bytes + 100_000);
    assert_eq!(
        link.peer_addr(),
        Some(vehicle.addr),
        "the flood must not steal the peer"
    );
    // Our setpoints kept their rate through the flood.
    let setpoints = vehicle
        .messages(|_, m| matches!(m, MavMessage::SET_POSITION_TARGET_LOCAL_NED(_)).then_some(()));
    let during = setpoints
        .iter()
        .filter(|(t, _)| *t >= t0 && *t <= t_end)
        .count();
    assert!(during >= 40, "{during} setpoints in 1.5 s at 30 Hz");
    link.close();
}
