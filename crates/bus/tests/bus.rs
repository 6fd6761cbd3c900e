//! Frames and messages between two real processes over real shared memory.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::time::Duration;

use bus::{
    Bus, BusError, CAMERA, COMMANDS, EVENTS, FrameError, FrameHeader, MessageHeader, OBSERVATIONS,
    TRACK,
};
use common::*;
use iceoryx2::prelude::*;
use msgs::{
    Command, LandedState, PadObservation, Phase, PhaseEvent, PixelFormat, Telemetry, TrackState,
    TrackStatus, VelocityCommand,
};

const ACK: &str = "test_ack";
const TELEMETRY: &str = "telemetry";

// ----------------------------------------------------------------------------------------------
// Messages used by several tests (same binary in both processes, so the same values).

fn observations() -> Vec<PadObservation> {
    vec![
        PadObservation {
            t_ns: 100_000_000,
            centre_px: [320.25, 239.5],
            corners_px: [
                [300.0, 220.0],
                [340.5, 220.1],
                [340.4, 259.9],
                [299.9, 260.0],
            ],
            width_px: 40.5,
            height_px: 39.9,
            theta_deg: -0.1 + 0.2,
            inliers: 57,
        },
        PadObservation {
            t_ns: u64::MAX,
            centre_px: [1e-300, -1e300],
            corners_px: [[0.0; 2]; 4],
            width_px: f64::MIN_POSITIVE,
            height_px: 1.0 / 3.0,
            theta_deg: -45.0,
            inliers: 0,
        },
    ]
}

fn track_states() -> Vec<TrackState> {
    let base = TrackState {
        t_ns: 5,
        status: TrackStatus::Uninitialised,
        centre_px: [0.0, 0.0],
        width_px: 0.0,
        height_px: 0.0,
        theta_deg: 0.0,
        velocity: [0.0; 5],
        covariance_diag: [0.0; 10],
        since_detection_ns: 0,
        nis: None,
    };
    vec![
        base,
        TrackState {
            t_ns: 200_000_000,
            status: TrackStatus::Locked,
            centre_px: [321.125, 240.0625],
            width_px: 88.0,
            height_px: 87.5,
            theta_deg: 12.345678901234567,
            velocity: [1.5, -2.25, 0.1, 0.2, 0.3],
            covariance_diag: [2.0, 2.0, 5.0, 5.0, 5.625, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3],
            since_detection_ns: 0,
            nis: Some(3.7),
        },
        TrackState {
            status: TrackStatus::Coasting,
            since_detection_ns: 300_000_000,
            ..base
        },
        TrackState {
            status: TrackStatus::Lost,
            ..base
        },
    ]
}

fn commands() -> Vec<Command> {
    vec![
        Command::None,
        Command::Velocity(VelocityCommand {
            vx_mps: 0.75,
            vy_mps: -0.1,
            vz_mps: 0.025,
            yaw_rate_radps: -0.35,
        }),
        Command::STOP,
        Command::Land,
        Command::Hold,
        Command::ReturnToLaunch,
    ]
}

fn events() -> Vec<PhaseEvent> {
    vec![
        PhaseEvent {
            t_ns: 1,
            from: Phase::Idle,
            to: Phase::Acquire,
            reason: "pad tracked for 5 frames".to_owned(),
        },
        PhaseEvent {
            t_ns: 2,
            from: Phase::Descend,
            to: Phase::Hold,
            reason: "track coasting: \"lost\" → hold, ∆ 0.3 s\n".to_owned(),
        },
    ]
}

fn telemetry() -> Vec<Telemetry> {
    vec![
        Telemetry::default(),
        Telemetry {
            t_ns: 7,
            link_ok: true,
            armed: true,
            offboard: true,
            landed: LandedState::InAir,
            height_m: Some(3.5),
            roll_rad: 0.01,
            pitch_rad: -0.02,
            yaw_rad: 3.0,
            velocity_body_mps: Some([0.1, 0.2, -0.3]),
            position_ned_m: None,
            fcu_landing: false,
        },
    ]
}

// ----------------------------------------------------------------------------------------------
// The child side of every test (ignored: it only runs when a test spawns it).

#[test]
#[ignore = "helper: the other tests run it as their child process"]
fn child_process() {
    let Some((role, ns)) = child_role() else {
        return;
    };
    match role.as_str() {
        "frame_publisher" => child_frame_publisher(&ns),
        "raw_frame_publisher" => child_raw_frame_publisher(&ns),
        "steady_publisher" => child_steady_publisher(&ns),
        "message_publisher" => child_message_publisher(&ns),
        "raw_message_publisher" => child_raw_message_publisher(&ns),
        "idle_subscriber" => child_idle_subscriber(&ns),
        "hop_echo" => {
            let (transport, name) = bus::hop::echo_params_from_env().unwrap();
            bus::hop::run_echo(transport, &name).unwrap();
        }
        other => panic!("unknown child role {other}"),
    }
}

/// Publishes `test_frames()` rendered in place, one at a time, waiting for each ack.
fn child_frame_publisher(ns: &str) {
    let bus = Bus::open_namespaced("bus-test-child", ns).unwrap();
    let publisher = bus.frame_publisher(CAMERA, 320, 240, 1).unwrap();
    let mut acks = bus.message_subscriber::<u64>(ACK).unwrap();
    say("ready");
    for header in test_frames() {
        let delivered = publisher
            .publish_with(header, frame_len(&header), |buf: &mut [u8]| {
                fill_pattern(buf, header.sequence);
                Ok::<(), std::io::Error>(())
            })
            .unwrap();
        assert_eq!(
            delivered, 1,
            "frame {} reached no subscriber",
            header.sequence
        );
        let ack = acks.receive_timeout(TIMEOUT).unwrap();
        assert_eq!(ack, Some(header.sequence));
    }
}

/// Sends frames with lying headers through the raw iceoryx2 API, like a buggy peer would,
/// one per stdin line, then a good one.
fn child_raw_frame_publisher(ns: &str) {
    let node = NodeBuilder::new()
        .config(&iceoryx2::config::Config::default())
        .create::<bus::IpcService>()
        .unwrap();
    let name = ServiceName::new(&format!("{ns}/{CAMERA}")).unwrap();
    let service = node
        .service_builder(&name)
        .publish_subscribe::<[u8]>()
        .user_header::<FrameHeader>()
        .open()
        .unwrap();
    let publisher = service
        .publisher_builder()
        .initial_max_slice_len(4096)
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .create()
        .unwrap();
    let notifier = node
        .service_builder(&name)
        .event()
        .open()
        .unwrap()
        .notifier_builder()
        .create()
        .unwrap();
    let good = FrameHeader::packed(4, 2, PixelFormat::Gray8, 9, 0);
    let frames: Vec<(FrameHeader, usize)> = vec![
        // Claims 640×480 but carries 1000 bytes: truncated.
        (
            FrameHeader::packed(640, 480, PixelFormat::Gray8, 1, 1),
            1000,
        ),
        (
            FrameHeader {
                format: 77,
                sequence: 2,
                ..good
            },
            8,
        ),
        (
            FrameHeader {
                width_px: 0,
                sequence: 3,
                ..good
            },
            8,
        ),
        (
            FrameHeader {
                format: PixelFormat::Rgb8 as u32,
                sequence: 4,
                ..good
            },
            8,
        ),
        (
            FrameHeader {
                sequence: 5,
                ..good
            },
            8,
        ),
    ];
    say("ready");
    for (header, len) in frames {
        assert_eq!(hear().as_deref(), Some("next"));
        let mut sample = publisher.loan_slice_uninit(len).unwrap();
        *sample.user_header_mut() = header;
        let sample = sample.write_from_slice(&pattern(len, header.sequence));
        assert_eq!(sample.send().unwrap(), 1);
        notifier.notify().unwrap();
    }
}

/// Publishes an event, then frames every 5 ms until told to stop.
fn child_steady_publisher(ns: &str) {
    let bus = Bus::open_namespaced("bus-test-child", ns).unwrap();
    let mut events_pub = bus.message_publisher::<PhaseEvent>(EVENTS).unwrap();
    let publisher = bus.frame_publisher(CAMERA, 64, 48, 1).unwrap();
    events_pub.publish(&events()[1]).unwrap();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let stop_reader = stop.clone();
    std::thread::spawn(move || {
        let _ = hear();
        stop_reader.store(true, std::sync::atomic::Ordering::SeqCst);
    });
    let mut sequence = 0;
    let deadline = std::time::Instant::now() + TIMEOUT;
    while !stop.load(std::sync::atomic::Ordering::SeqCst) && std::time::Instant::now() < deadline {
        // Hands the event history to subscribers that joined since (as a daemon loop would).
        events_pub.update_connections().unwrap();
        let header = FrameHeader::packed(64, 48, PixelFormat::Gray8, sequence, sequence);
        publisher
            .publish_copy(header, &pattern(frame_len(&header), sequence))
            .unwrap();
        if sequence == 0 {
            // Frame 0 is out before the parent even subscribes.
            say("ready");
        }
        sequence += 1;
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn child_message_publisher(ns: &str) {
    let bus = Bus::open_namespaced("bus-test-child", ns).unwrap();
    let mut obs = bus
        .message_publisher::<PadObservation>(OBSERVATIONS)
        .unwrap();
    let mut track = bus.message_publisher::<TrackState>(TRACK).unwrap();
    let mut cmd = bus.message_publisher::<Command>(COMMANDS).unwrap();
    let mut ev = bus.message_publisher::<PhaseEvent>(EVENTS).unwrap();
    let mut tel = bus.message_publisher::<Telemetry>(TELEMETRY).unwrap();
    for m in observations() {
        assert_eq!(obs.publish(&m).unwrap(), 1);
    }
    for m in track_states() {
        assert_eq!(track.publish(&m).unwrap(), 1);
    }
    for m in commands() {
        assert_eq!(cmd.publish(&m).unwrap(), 1);
    }
    for m in events() {
        assert_eq!(ev.publish(&m).unwrap(), 1);
    }
    for m in telemetry() {
        assert_eq!(tel.publish(&m).unwrap(), 1);
    }
    say("sent");
    // Stay until the parent has read everything: a publisher's samples go with it.
    assert_eq!(hear().as_deref(), Some("done"));
}

/// Malformed track messages through the raw API, then a NaN through the real publisher, then a
/// good one; one per stdin line.
fn child_raw_message_publisher(ns: &str) {
    let bus = Bus::open_namespaced("bus-test-child", ns).unwrap();
    let node = NodeBuilder::new()
        .config(&iceoryx2::config::Config::default())
        .create::<bus::IpcService>()
        .unwrap();
    let name = ServiceName::new(&format!("{ns}/{TRACK}")).unwrap();
    let raw = node
        .service_builder(&name)
        .publish_subscribe::<[u8]>()
        .user_header::<MessageHeader>()
        .open()
        .unwrap()
        .publisher_builder()
        .initial_max_slice_len(4096)
        .create()
        .unwrap();
    let notifier = node
        .service_builder(&name)
        .event()
        .open()
        .unwrap()
        .notifier_builder()
        .create()
        .unwrap();
    let send_raw = |sequence: u64, encoding: u32, bytes: &[u8]| {
        let mut sample = raw.loan_slice_uninit(bytes.len()).unwrap();
        *sample.user_header_mut() = MessageHeader {
            sequence,
            encoding,
            reserved: 0,
        };
        assert_eq!(sample.write_from_slice(bytes).send().unwrap(), 1);
        notifier.notify().unwrap();
    };
    let mut real = bus.message_publisher::<TrackState>(TRACK).unwrap();
    say("ready");
    assert_eq!(hear().as_deref(), Some("next"));
    send_raw(0, bus::ENCODING_JSON, b"{not json");
    assert_eq!(hear().as_deref(), Some("next"));
    send_raw(1, bus::ENCODING_JSON, br#"{"t_ns": "soon"}"#);
    assert_eq!(hear().as_deref(), Some("next"));
    let good = serde_json::to_vec(&track_states()[1]).unwrap();
    send_raw(2, 7, &good);
    assert_eq!(hear().as_deref(), Some("next"));
    // JSON has no NaN: serde_json writes null, which does not read back as an f64.
    let nan = TrackState {
        theta_deg: f64::NAN,
        ..track_states()[1]
    };
    real.publish(&nan).unwrap();
    assert_eq!(hear().as_deref(), Some("next"));
    real.publish(&track_states()[1]).unwrap();
}

/// Subscribes, reads frame 0, then reads nothing until told to, then drains and reports.
fn child_idle_subscriber(ns: &str) {
    let bus = Bus::open_namespaced("bus-test-child", ns).unwrap();
    let mut frames = bus.frame_subscriber(CAMERA).unwrap();
    say("ready");
    let first = frames.receive_timeout(TIMEOUT).unwrap().unwrap();
    assert_eq!(first.sequence(), 0);
    drop(first);
    say("got first");
    assert_eq!(hear().as_deref(), Some("read"));
    let mut sequences = Vec::new();
    while let Some(frame) = frames.receive().unwrap() {
        sequences.push(frame.sequence().to_string());
    }
    say(&format!(
        "drained {} dropped {}",
        sequences.join(","),
        frames.dropped_frames()
    ));
}

// ----------------------------------------------------------------------------------------------
// The tests.

#[test]
fn frames_cross_processes_intact_and_in_order() {
    let ns = namespace("frames");
    let bus = Bus::open_namespaced("bus-test-parent", &ns).unwrap();
    let mut frames = bus.frame_subscriber(CAMERA).unwrap();
    let mut acks = bus.message_publisher::<u64>(ACK).unwrap();
    let child = ChildProc::spawn("frame_publisher", &ns, &[]);
    assert_eq!(child.expect("ready"), "ready");

    let expected = test_frames();
    for want in &expected {
        let frame = frames
            .receive_timeout(TIMEOUT)
            .unwrap()
            .expect("no frame within the timeout");
        // Stamped at send with the publisher's CLOCK_MONOTONIC, which is ours too.
        let stamp = frame.header().published_mono_ns;
        assert!(stamp > 0 && stamp <= bus::monotonic_ns(), "stamp {stamp}");
        let header = bus::FrameHeader {
            published_mono_ns: want.published_mono_ns,
            ..*frame.header()
        };
        assert_eq!(&header, want);
        assert_eq!(frame.format(), want.pixel_format().unwrap());
        assert_eq!(frame.pixels().len(), frame_len(want));
        assert_eq!(
            checksum(frame.pixels()),
            checksum(&pattern(frame_len(want), want.sequence)),
            "frame {} content differs",
            want.sequence
        );
        let row = frame.row(want.height_px - 1).unwrap();
        assert_eq!(
            row.len(),
            want.width_px as usize * frame.format().bytes_per_pixel()
        );
        assert!(frame.row(want.height_px).is_none());
        drop(frame);
        // One in flight at a time, so that every frame fits the two-frame buffer.
        while acks.publish(&want.sequence).unwrap() == 0 {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    child.wait_success();
    assert_eq!(frames.received_frames(), expected.len() as u64);
    assert_eq!(frames.dropped_frames(), 0);
    assert!(frames.receive().unwrap().is_none());
}

#[test]
fn invalid_frame_headers_are_rejected_with_an_error_naming_the_fault() {
    let ns = namespace("badframes");
    let bus = Bus::open_namespaced("bus-test-parent", &ns).unwrap();
    let mut frames = bus.frame_subscriber(CAMERA).unwrap();
    let mut child = ChildProc::spawn("raw_frame_publisher", &ns, &[]);
    assert_eq!(child.expect("ready"), "ready");

    let mut next_error = || {
        child.tell("next");
        let deadline = std::time::Instant::now() + TIMEOUT;
        loop {
            match frames.receive_timeout(Duration::from_millis(100)) {
                Ok(None) if std::time::Instant::now() < deadline => continue,
                Ok(None) => panic!("no frame arrived"),
                Ok(Some(frame)) => panic!("bad frame accepted: {frame:?}"),
                Err(BusError::Frame { service, source }) => {
                    assert_eq!(service, format!("{ns}/{CAMERA}"));
                    return source;
                }
                Err(e) => panic!("unexpected error {e}"),
            }
        }
    };
    let truncated = next_error();
    assert!(
        matches!(
            truncated,
            FrameError::LengthMismatch {
                sequence: 1,
                expected_bytes: 307_200,
                payload_bytes: 1000,
                ..
            }
        ),
        "{truncated}"
    );
    assert!(truncated.to_string().contains("307200"), "{truncated}");
    assert_eq!(
        next_error(),
        FrameError::UnknownFormat {
            sequence: 2,
            code: 77
        }
    );
    assert!(matches!(
        next_error(),
        FrameError::ZeroSize {
            sequence: 3,
            width_px: 0,
            ..
        }
    ));
    assert!(matches!(
        next_error(),
        FrameError::StrideTooSmall {
            sequence: 4,
            stride_bytes: 4,
            min_stride_bytes: 12,
            ..
        }
    ));

    // The subscriber is not poisoned: the good frame after them arrives.
    child.tell("next");
    let frame = frames.receive_timeout(TIMEOUT).unwrap().unwrap();
    assert_eq!(frame.sequence(), 5);
    assert_eq!(frame.pixels(), pattern(8, 5).as_slice());
    assert_eq!(frames.received_frames(), 1);
    drop(frame);
    child.wait_success();
}

#[test]
fn late_subscriber_receives_following_frames_and_the_last_event() {
    let ns = namespace("late");
    let mut child = ChildProc::spawn("steady_publisher", &ns, &[]);
    assert_eq!(child.expect("ready"), "ready");
    // The publisher has been running (and frame 0 is gone) before anyone subscribes.
    std::thread::sleep(Duration::from_millis(30));
    let bus = Bus::open_namespaced("bus-test-parent", &ns).unwrap();
    let mut events_sub = bus.message_subscriber::<PhaseEvent>(EVENTS).unwrap();
    let mut frames = bus.frame_subscriber(CAMERA).unwrap();

    // History 1 on events: the event published before we subscribed is delivered.
    let event = events_sub.receive_timeout(TIMEOUT).unwrap();
    assert_eq!(event, Some(events()[1].clone()));

    let mut last = None;
    for _ in 0..5 {
        let frame = frames.receive_timeout(TIMEOUT).unwrap().unwrap();
        assert!(frame.sequence() > 0, "history 0: frame 0 must not arrive");
        if let Some(prev) = last {
            assert!(frame.sequence() > prev);
        }
        assert_eq!(
            checksum(frame.pixels()),
            checksum(&pattern(64 * 48, frame.sequence()))
        );
        last = Some(frame.sequence());
    }
    child.tell("stop");
    child.wait_success();
}

#[test]
fn every_pipeline_message_type_round_trips() {
    let ns = namespace("messages");
    let bus = Bus::open_namespaced("bus-test-parent", &ns).unwrap();
    let mut obs = bus
        .message_subscriber::<PadObservation>(OBSERVATIONS)
        .unwrap();
    let mut track = bus.message_subscriber::<TrackState>(TRACK).unwrap();
    let mut cmd = bus.message_subscriber::<Command>(COMMANDS).unwrap();
    let mut ev = bus.message_subscriber::<PhaseEvent>(EVENTS).unwrap();
    let mut tel = bus.message_subscriber::<Telemetry>(TELEMETRY).unwrap();
    let mut child = ChildProc::spawn("message_publisher", &ns, &[]);
    assert_eq!(child.expect("sent"), "sent");

    fn drain<T: serde::de::DeserializeOwned>(sub: &mut bus::MessageSubscriber<T>) -> Vec<T> {
        let mut out = Vec::new();
        while let Some(m) = sub.receive().unwrap() {
            out.push(m);
        }
        assert_eq!(sub.dropped_messages(), 0);
        out
    }
    assert_eq!(drain(&mut obs), observations());
    assert_eq!(drain(&mut track), track_states());
    assert_eq!(drain(&mut cmd), commands());
    assert_eq!(drain(&mut ev), events());
    assert_eq!(drain(&mut tel), telemetry());
    child.tell("done");
    child.wait_success();
}

#[test]
fn malformed_messages_are_errors_and_the_wrong_type_is_refused() {
    let ns = namespace("badmessages");
    let bus = Bus::open_namespaced("bus-test-parent", &ns).unwrap();
    let mut track = bus.message_subscriber::<TrackState>(TRACK).unwrap();

    // Another type on the same topic is refused when opening, not on every message.
    let wrong = bus.message_subscriber::<PhaseEvent>(TRACK).unwrap_err();
    assert!(
        matches!(&wrong, BusError::Service { service, .. } if service == &format!("{ns}/{TRACK}")),
        "{wrong}"
    );

    let mut child = ChildProc::spawn("raw_message_publisher", &ns, &[]);
    assert_eq!(child.expect("ready"), "ready");
    let mut next = || {
        child.tell("next");
        match track.receive_timeout(TIMEOUT) {
            Ok(None) => panic!("no message arrived"),
            other => other,
        }
    };
    match next() {
        Err(BusError::Decode {
            sequence: 0,
            type_name,
            ..
        }) => assert!(type_name.contains("TrackState")),
        other => panic!("garbage accepted: {other:?}"),
    }
    assert!(matches!(next(), Err(BusError::Decode { sequence: 1, .. })));
    match next() {
        Err(e @ BusError::UnknownEncoding { encoding: 7, .. }) => {
            assert!(e.to_string().contains("encoding 7"), "{e}")
        }
        other => panic!("unknown encoding accepted: {other:?}"),
    }
    assert!(matches!(next(), Err(BusError::Decode { .. })), "NaN");
    assert_eq!(next().unwrap(), Some(track_states()[1]));
    child.wait_success();
}

#[test]
fn a_subscriber_that_never_reads_does_not_block_the_publisher() {
    let ns = namespace("idle");
    let bus = Bus::open_namespaced("bus-test-parent", &ns).unwrap();
    let publisher = bus.frame_publisher(CAMERA, 640, 480, 1).unwrap();
    let mut child = ChildProc::spawn("idle_subscriber", &ns, &[]);
    assert_eq!(child.expect("ready"), "ready");

    let header = |sequence| FrameHeader::packed(640, 480, PixelFormat::Gray8, sequence, sequence);
    let frame0 = pattern(640 * 480, 0);
    // Frame 0 until the child has it (it may subscribe a moment after saying ready).
    loop {
        publisher.publish_copy(header(0), &frame0).unwrap();
        if let Some(line) = child.try_line() {
            assert_eq!(line, "got first");
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }

    // 300 frames at full speed into a subscriber that reads none: each is delivered (the
    // subscriber is connected) and none waits for it. Run on a thread so that a blocked
    // publisher fails the test instead of hanging it.
    let (done_tx, done_rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut delivered = Vec::new();
        for sequence in 1..=300u64 {
            let n = publisher
                .publish_with(header(sequence), 640 * 480, |buf: &mut [u8]| {
                    buf[..8].copy_from_slice(&sequence.to_le_bytes());
                    Ok::<(), std::io::Error>(())
                })
                .unwrap();
            delivered.push(n);
        }
        done_tx.send(delivered).unwrap();
    });
    let delivered = done_rx
        .recv_timeout(TIMEOUT)
        .expect("the publisher blocked on a subscriber that does not read");
    assert!(delivered.iter().all(|n| *n == 1), "{delivered:?}");

    child.tell("read");
    // Its two-frame buffer kept the newest two; the other 298 were dropped and counted.
    assert_eq!(child.expect_prefixed("drained"), "299,300 dropped 298");
    child.wait_success();
}

#[test]
fn hop_benchmark_runs_over_both_transports() {
    for transport in [
        bus::hop::Transport::Iceoryx2,
        bus::hop::Transport::UnixSocket,
    ] {
        for format in [PixelFormat::Gray8, PixelFormat::Rgb8] {
            let child = child_command("hop_echo", "unused");
            let stats = bus::hop::measure_format(transport, child, 64, 48, format, 10).unwrap();
            assert_eq!(stats.transport, transport);
            assert_eq!(stats.frames, 10);
            assert_eq!(stats.frame_bytes, 64 * 48 * format.bytes_per_pixel());
            assert!(stats.min_us > 0.0);
            assert!(stats.min_us <= stats.median_us && stats.median_us <= stats.p95_us);
            assert!(stats.p95_us <= stats.max_us);
            // One way is part of the round trip (same clock at both ends).
            assert!(stats.one_way_median_us > 0.0);
            assert!(stats.one_way_median_us <= stats.p95_us, "{stats:?}");
            // The child polling instead of sleeping: the same frames, acked the same way.
            let child = child_command("hop_echo", "unused");
            let polled = bus::hop::measure_polled(transport, child, 64, 48, format, 10).unwrap();
            assert_eq!((polled.frames, polled.frame_bytes), (10, stats.frame_bytes));
            assert!(polled.one_way_median_us > 0.0 && polled.one_way_median_us <= polled.p95_us);
        }
    }
}

#[test]
fn hop_reports_a_child_that_fails() {
    // A child that exits at once instead of echoing: an error, not a hang.
    for transport in [
        bus::hop::Transport::Iceoryx2,
        bus::hop::Transport::UnixSocket,
    ] {
        let err = bus::hop::measure(transport, std::process::Command::new("true"), 64, 48, 10)
            .unwrap_err();
        assert!(err.to_string().contains("exited"), "{transport}: {err}");
    }
}

#[test]
#[ignore = "measurement, not pass/fail: run with --ignored --nocapture to print the hop figures"]
fn hop_figures() {
    let frames = 500;
    println!("frame hop round trip (µs), {frames} frames each, transports interleaved:");
    for format in [PixelFormat::Gray8, PixelFormat::Rgb8] {
        let mut rows = Vec::new();
        for transport in [
            bus::hop::Transport::Iceoryx2,
            bus::hop::Transport::UnixSocket,
        ] {
            let child = child_command("hop_echo", "unused");
            rows.push(
                bus::hop::measure_format(transport, child, 640, 480, format, frames).unwrap(),
            );
        }
        for s in &rows {
            println!(
                "  640×480 {:?} ({} B) {:<12} median {:8.1}  p95 {:8.1}  mean {:8.1}  min {:8.1}  max {:8.1}",
                s.format,
                s.frame_bytes,
                s.transport.as_str(),
                s.median_us,
                s.p95_us,
                s.mean_us,
                s.min_us,
                s.max_us
            );
        }
        println!(
            "  {:?}: unix socket / iceoryx2 median = {:.1}×",
            format,
            rows[1].median_us / rows[0].median_us
        );
    }
}
