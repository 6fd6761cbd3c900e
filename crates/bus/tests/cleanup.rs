//! A publisher process killed with SIGKILL leaves its node and shared memory behind; the next
//! `Bus::open` removes them, and the topic works again. Its own test binary (one test), so
//! that no other test's `Bus::open` cleans the dead node first.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use bus::{Bus, CAMERA, FrameHeader, IpcService};
use common::*;
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use msgs::PixelFormat;

const SEED_ENV: &str = "BUS_TEST_SEED";

#[test]
#[ignore = "helper: the other test runs it as its child process"]
fn child_process() {
    let Some((role, ns)) = child_role() else {
        return;
    };
    assert_eq!(role, "publish_forever");
    let seed: u64 = std::env::var(SEED_ENV).unwrap().parse().unwrap();
    let bus = Bus::open_namespaced("bus-test-child", &ns).unwrap();
    let publisher = bus.frame_publisher(CAMERA, 64, 48, 1).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let stop_reader = stop.clone();
    std::thread::spawn(move || {
        let _ = hear();
        stop_reader.store(true, Ordering::SeqCst);
    });
    let deadline = Instant::now() + TIMEOUT;
    let mut sequence = 0;
    while !stop.load(Ordering::SeqCst) && Instant::now() < deadline {
        let header = FrameHeader::packed(64, 48, PixelFormat::Gray8, seed + sequence, sequence);
        publisher
            .publish_copy(header, &pattern(64 * 48, seed + sequence))
            .unwrap();
        if sequence == 0 {
            say("ready");
        }
        sequence += 1;
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn dead_node_pids() -> Vec<i32> {
    let mut pids = Vec::new();
    Node::<IpcService>::list(&iceoryx2::config::Config::default(), |state| {
        if let NodeState::Dead(view) = state
            && let Some(details) = view.details()
        {
            pids.push(details.process_id().value());
        }
        CallbackProgression::Continue
    })
    .unwrap();
    pids
}

/// Receives until a frame from the publisher seeded `seed` arrives; checks its content.
fn receive_from(frames: &mut bus::FrameSubscriber, seed: u64) {
    let deadline = Instant::now() + TIMEOUT;
    while Instant::now() < deadline {
        if let Some(frame) = frames.receive_timeout(Duration::from_millis(100)).unwrap()
            && frame.t_ns() >= seed
        {
            assert_eq!(
                checksum(frame.pixels()),
                checksum(&pattern(64 * 48, frame.t_ns()))
            );
            return;
        }
    }
    panic!("no frame from the publisher seeded {seed} within {TIMEOUT:?}");
}

#[test]
fn killed_publisher_leftovers_are_cleaned_by_the_next_open() {
    let ns = namespace("cleanup");
    let survivor = Bus::open_namespaced("bus-test-survivor", &ns).unwrap();
    let mut frames = survivor.frame_subscriber(CAMERA).unwrap();

    let mut first = ChildProc::spawn("publish_forever", &ns, &[(SEED_ENV, "0".to_owned())]);
    assert_eq!(first.expect("ready"), "ready");
    receive_from(&mut frames, 0);
    let first_pid = first.pid() as i32;
    first.kill();
    assert!(
        dead_node_pids().contains(&first_pid),
        "the killed process's node should be left behind as dead"
    );

    let restarted = Bus::open_namespaced("bus-test-restarted", &ns).unwrap();
    let report = restarted.cleanup_report();
    println!("cleanup after SIGKILL of pid {first_pid}: {report:?}");
    let dead = report
        .dead_nodes
        .iter()
        .find(|d| d.pid == first_pid)
        .unwrap_or_else(|| panic!("{report:?} does not list pid {first_pid}"));
    assert_eq!(dead.name, "bus-test-child");
    assert!(report.cleaned >= 1, "{report:?}");
    assert!(!dead_node_pids().contains(&first_pid));

    // The topic works again: a restarted publisher process reaches the subscriber that
    // survived, and this process can publish and subscribe.
    let mut second = ChildProc::spawn("publish_forever", &ns, &[(SEED_ENV, "1000000".to_owned())]);
    assert_eq!(second.expect("ready"), "ready");
    receive_from(&mut frames, 1_000_000);
    second.tell("stop");
    second.wait_success();

    let publisher = restarted.frame_publisher(CAMERA, 64, 48, 1).unwrap();
    let mut own = restarted.frame_subscriber(CAMERA).unwrap();
    let seed = 5_000_000;
    let header = FrameHeader::packed(64, 48, PixelFormat::Gray8, seed, 0);
    let deadline = Instant::now() + TIMEOUT;
    loop {
        assert!(Instant::now() < deadline, "own frame never arrived");
        // Repeated: the subscriber may see the publisher only from its next send on.
        publisher
            .publish_copy(header, &pattern(64 * 48, seed))
            .unwrap();
        if let Some(frame) = own.receive_timeout(Duration::from_millis(20)).unwrap()
            && frame.t_ns() == seed
        {
            assert_eq!(frame.pixels(), pattern(64 * 48, seed).as_slice());
            break;
        }
    }
}
