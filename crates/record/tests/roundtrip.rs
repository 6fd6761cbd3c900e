//! Write a log with every kind of message, read it back, compare exactly.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::collections::BTreeMap;

use common::*;
use foxglove::Decode;
use foxglove::messages::{FrameTransforms, ImageAnnotations, SceneUpdate};
use msgs::{CameraModel, Command, PadObservation, PhaseEvent, PixelFormat, Telemetry, TrackState};
use record::{ImageEncoding, RecordConfig, RecordError, Recorder, TrackedBox, topics};

fn counts(log: &record::Log) -> BTreeMap<String, u64> {
    log.channels
        .iter()
        .map(|c| (c.topic.clone(), c.count))
        .collect()
}

#[test]
fn everything_written_reads_back_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    let stats = write_full_log(&path, &RecordConfig::default());
    let log = record::read(&path).unwrap();

    assert!(log.recovery.complete, "{:?}", log.recovery);
    assert_eq!(log.recovery.error, None);
    let n = FRAMES;
    let expected: BTreeMap<String, u64> = [
        (topics::CAMERA_IMAGE, n),
        ("/camera/gray", n),
        (topics::CAMERA_ANNOTATIONS, n),
        (topics::PIPELINE_INPUT, n),
        (topics::PIPELINE_OBSERVATION, n),
        (topics::PIPELINE_TRACK, n),
        (topics::PIPELINE_COMMAND, n),
        (topics::PIPELINE_PHASE, 3),
        (topics::TF, n + 1),
        (topics::SCENE, 1),
        ("/config/camera", 1),
    ]
    .into_iter()
    .map(|(t, c)| (t.to_string(), c))
    .collect();
    assert_eq!(counts(&log), expected);
    let total: u64 = expected.values().sum();
    assert_eq!(log.recovery.messages, total);
    assert_eq!(log.messages.len() as u64, total);
    assert_eq!(stats.messages, total);
    assert_eq!(stats.images_written, 2 * n);
    assert_eq!(
        (
            stats.images_dropped,
            stats.images_skipped,
            stats.images_rejected
        ),
        (0, 0, 0)
    );
    assert_eq!(stats.file_bytes, std::fs::metadata(&path).unwrap().len());

    // JSON: every value back bit for bit (PartialEq on f64 plus an explicit bit check).
    let observations: Vec<(u64, PadObservation)> = log.json(topics::PIPELINE_OBSERVATION).unwrap();
    assert_eq!(
        observations,
        (0..n)
            .map(|i| (i * 100_000_000, observation(i)))
            .collect::<Vec<_>>()
    );
    for (_, o) in &observations {
        assert_eq!(o.width_px.to_bits(), (40.0 + AWKWARD[3]).to_bits());
    }
    let tracks: Vec<(u64, TrackState)> = log.json(topics::PIPELINE_TRACK).unwrap();
    assert_eq!(
        tracks.iter().map(|(_, t)| *t).collect::<Vec<_>>(),
        (0..n).map(track).collect::<Vec<_>>()
    );
    assert_eq!(tracks[0].1.velocity[4].to_bits(), AWKWARD[5].to_bits());
    let commands: Vec<(u64, Command)> = log.json(topics::PIPELINE_COMMAND).unwrap();
    assert_eq!(
        commands.iter().map(|(_, c)| *c).collect::<Vec<_>>(),
        (0..n).map(command).collect::<Vec<_>>()
    );
    let telemetry_back: Vec<(u64, Telemetry)> = log.json(topics::PIPELINE_INPUT).unwrap();
    assert_eq!(
        telemetry_back.iter().map(|(_, t)| *t).collect::<Vec<_>>(),
        (0..n).map(telemetry).collect::<Vec<_>>()
    );
    let phases: Vec<(u64, PhaseEvent)> = log.json(topics::PIPELINE_PHASE).unwrap();
    assert_eq!(
        phases.into_iter().map(|(_, p)| p).collect::<Vec<_>>(),
        [0, 5, 10].map(phase)
    );
    let cameras: Vec<(u64, CameraModel)> = log.json("/config/camera").unwrap();
    assert_eq!(cameras[0].1.width_px, WIDTH);
    // A topic the run never used is empty, not an error.
    assert!(
        log.json::<PhaseEvent>(topics::SIM_EVENTS)
            .unwrap()
            .is_empty()
    );
    // The wrong type is a decode error naming the topic.
    match log.json::<PadObservation>(topics::PIPELINE_COMMAND) {
        Err(RecordError::Decode { topic, .. }) => assert_eq!(topic, topics::PIPELINE_COMMAND),
        other => panic!("expected a decode error, got {other:?}"),
    }

    // Schemas: JSON Schema on every JSON channel, Foxglove protobuf elsewhere.
    for channel in &log.channels {
        match channel.message_encoding.as_str() {
            "json" => {
                assert_eq!(channel.schema_encoding, "jsonschema", "{}", channel.topic);
                assert!(
                    channel.schema_name.starts_with("touchdown."),
                    "{}",
                    channel.schema_name
                );
                let schema: serde_json::Value = serde_json::from_slice(&channel.schema).unwrap();
                assert_eq!(
                    schema["$schema"],
                    "https://json-schema.org/draft/2020-12/schema"
                );
                assert!(
                    !channel.schema.windows(4).any(|w| w == b"$ref"),
                    "{}: refs left",
                    channel.topic
                );
            }
            "protobuf" => {
                assert_eq!(channel.schema_encoding, "protobuf", "{}", channel.topic);
                assert!(
                    channel.schema_name.starts_with("foxglove."),
                    "{}",
                    channel.schema_name
                );
            }
            other => panic!("{}: unexpected encoding {other}", channel.topic),
        }
    }
    assert_eq!(
        log.channel(topics::CAMERA_IMAGE).unwrap().schema_name,
        "foxglove.RawImage"
    );
    assert_eq!(
        log.channel(topics::TF).unwrap().schema_name,
        "foxglove.FrameTransforms"
    );

    // Raw images: exact pixels, padding gone, sizes and formats kept.
    let rgb: Vec<_> = log
        .images(topics::CAMERA_IMAGE)
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(rgb.len() as u64, n);
    for (i, image) in rgb.iter().enumerate() {
        assert_eq!(
            (image.width_px, image.height_px, image.format),
            (WIDTH, HEIGHT, PixelFormat::Rgb8)
        );
        assert_eq!(image.encoding, "rgb8");
        assert_eq!(image.frame_id, "camera");
        assert_eq!(image.log_time_ns, i as u64 * 100_000_000);
        assert_eq!(
            image.data,
            tight(WIDTH, HEIGHT, PixelFormat::Rgb8, i as u64)
        );
    }
    let gray: Vec<_> = log
        .images("/camera/gray")
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(gray[7].data, tight(WIDTH, HEIGHT, PixelFormat::Gray8, 7));
    assert_eq!(gray[7].encoding, "mono8");

    // Annotations: the quad as given, the tracked box's corners, the centre circle.
    let annotations: Vec<ImageAnnotations> = log
        .messages_on(topics::CAMERA_ANNOTATIONS)
        .map(|m| ImageAnnotations::decode(&m.data[..]).unwrap())
        .collect();
    let first = &annotations[0];
    assert_eq!(first.points.len(), 2);
    let quad: Vec<[f64; 2]> = first.points[0].points.iter().map(|p| [p.x, p.y]).collect();
    assert_eq!(quad, observation(0).corners_px.to_vec());
    let boxed: Vec<[f64; 2]> = first.points[1].points.iter().map(|p| [p.x, p.y]).collect();
    assert_eq!(boxed, TrackedBox::from(&track(0)).corners_px().to_vec());
    assert_eq!(first.circles[0].position.unwrap().x, track(0).centre_px[0]);
    assert_ne!(first.points[0].outline_color, first.points[1].outline_color);
    assert_eq!(
        annotations[1].points.len(),
        1,
        "odd frames have no detection"
    );

    // Transforms: the scene's fixed transforms, then map → world → body → camera per pose.
    let tf: Vec<FrameTransforms> = log
        .messages_on(topics::TF)
        .map(|m| FrameTransforms::decode(&m.data[..]).unwrap())
        .collect();
    let pairs = |t: &FrameTransforms| -> Vec<(String, String)> {
        t.transforms
            .iter()
            .map(|f| (f.parent_frame_id.clone(), f.child_frame_id.clone()))
            .collect()
    };
    assert_eq!(
        pairs(&tf[0]),
        [
            ("map".into(), "world".into()),
            ("body".into(), "camera".into())
        ]
    );
    assert_eq!(
        pairs(&tf[1]),
        [
            ("map".into(), "world".into()),
            ("world".into(), "body".into()),
            ("body".into(), "camera".into())
        ]
    );
    let body = tf[4].transforms[1].translation.unwrap();
    assert_eq!(
        [body.x, body.y, body.z],
        [0.1 * 3.0, -0.2, -3.5 + 0.025 * 3.0]
    );
    let q = tf[4].transforms[1].rotation.unwrap();
    assert!(
        (q.z - (0.15f64).sin()).abs() < 1e-12 && (q.w - (0.15f64).cos()).abs() < 1e-12,
        "{q:?}"
    );

    // Scene: pad at its place and size, vehicle, frustum.
    let scene =
        SceneUpdate::decode(&log.messages_on(topics::SCENE).next().unwrap().data[..]).unwrap();
    let ids: Vec<&str> = scene.entities.iter().map(|e| e.id.as_str()).collect();
    assert_eq!(ids, ["pad", "vehicle", "camera_frustum"]);
    let pad = &scene.entities[0].cubes[0];
    let position = pad.pose.unwrap().position.unwrap();
    assert_eq!([position.x, position.y], [1.5, -0.5]);
    assert_eq!(pad.size.unwrap().x, 0.9);
    assert_eq!(scene.entities[2].frame_id, "camera");
    assert_eq!(scene.entities[2].lines[0].points.len(), 16);

    // Metadata: the run record as given, the summary as JSON.
    assert_eq!(log.metadata[record::METADATA_RUN], run_metadata());
    let summary: serde_json::Value =
        serde_json::from_str(&log.metadata[record::METADATA_SUMMARY][record::SUMMARY_KEY]).unwrap();
    assert_eq!(
        summary["error_m"].as_f64().unwrap().to_bits(),
        AWKWARD[0].to_bits()
    );

    // scan streams the same messages.
    let mut streamed = Vec::new();
    let scanned = record::scan(&path, |channel, t_ns, data| {
        streamed.push((channel.topic.clone(), t_ns, data.len()))
    })
    .unwrap();
    assert_eq!(scanned.recovery, log.recovery);
    let from_read: Vec<_> = log
        .messages
        .iter()
        .map(|m| {
            (
                log.channels[m.channel].topic.clone(),
                m.log_time_ns,
                m.data.len(),
            )
        })
        .collect();
    assert_eq!(streamed, from_read);
}

#[test]
fn png_and_jpeg_frames_decode_to_their_size() {
    let dir = tempfile::tempdir().unwrap();
    for encoding in [ImageEncoding::Png, ImageEncoding::Jpeg { quality: 90 }] {
        let path = dir.path().join("run.mcap");
        let config = RecordConfig {
            image_encoding: encoding,
            ..RecordConfig::default()
        };
        write_full_log(&path, &config);
        let log = record::read(&path).unwrap();
        assert!(log.recovery.complete);
        assert_eq!(
            log.channel(topics::CAMERA_IMAGE).unwrap().schema_name,
            "foxglove.CompressedImage"
        );
        let images: Vec<_> = log
            .images(topics::CAMERA_IMAGE)
            .collect::<Result<_, _>>()
            .unwrap();
        assert_eq!(images.len() as u64, FRAMES);
        for (i, image) in images.iter().enumerate() {
            assert_eq!(
                (image.width_px, image.height_px, image.format),
                (WIDTH, HEIGHT, PixelFormat::Rgb8)
            );
            let expected = tight(WIDTH, HEIGHT, PixelFormat::Rgb8, i as u64);
            if encoding == ImageEncoding::Png {
                assert_eq!(image.encoding, "png");
                assert_eq!(image.data, expected, "PNG is lossless");
            } else {
                assert_eq!(image.encoding, "jpeg");
                assert_eq!(image.data.len(), expected.len());
            }
        }
        let gray = log.images("/camera/gray").next().unwrap().unwrap();
        assert_eq!(gray.format, PixelFormat::Gray8);
        if encoding == ImageEncoding::Png {
            assert_eq!(gray.data, tight(WIDTH, HEIGHT, PixelFormat::Gray8, 0));
        }
    }
}

#[test]
fn bgr_frames_survive_raw_and_come_back_rgb_from_png() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bgr.mcap");
    let bgr = tight(8, 4, PixelFormat::Bgr8, 3);
    for encoding in [ImageEncoding::Raw, ImageEncoding::Png] {
        let config = RecordConfig {
            image_encoding: encoding,
            ..RecordConfig::default()
        };
        let recorder = Recorder::create(&path, &config, &BTreeMap::new()).unwrap();
        assert!(recorder.image("/c", 1, "camera", 8, 4, 24, PixelFormat::Bgr8, &bgr));
        recorder.finish().unwrap();
        let image = record::read(&path)
            .unwrap()
            .images("/c")
            .next()
            .unwrap()
            .unwrap();
        match encoding {
            ImageEncoding::Raw => {
                assert_eq!(
                    (image.format, image.encoding.as_str()),
                    (PixelFormat::Bgr8, "bgr8")
                );
                assert_eq!(image.data, bgr);
            }
            _ => {
                assert_eq!(image.format, PixelFormat::Rgb8);
                let rgb: Vec<u8> = bgr.chunks(3).flat_map(|p| [p[2], p[1], p[0]]).collect();
                assert_eq!(image.data, rgb);
            }
        }
    }
}

#[test]
fn every_nth_frame_is_kept_per_topic() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("nth.mcap");
    let config = RecordConfig {
        image_every_n: 3,
        ..RecordConfig::default()
    };
    let recorder = Recorder::create(&path, &config, &BTreeMap::new()).unwrap();
    let data = tight(4, 4, PixelFormat::Gray8, 0);
    let mut kept = Vec::new();
    for i in 0..10u64 {
        kept.push(recorder.image("/a", i, "camera", 4, 4, 4, PixelFormat::Gray8, &data));
        // A second topic counts its own frames.
        recorder.image("/b", i, "camera", 4, 4, 4, PixelFormat::Gray8, &data);
    }
    let stats = recorder.finish().unwrap();
    let expected: Vec<bool> = (0..10u64).map(|i| i.is_multiple_of(3)).collect();
    assert_eq!(kept, expected);
    assert_eq!((stats.images_written, stats.images_skipped), (8, 12));
    let log = record::read(&path).unwrap();
    let times: Vec<u64> = log.messages_on("/a").map(|m| m.log_time_ns).collect();
    assert_eq!(times, [0, 3, 6, 9]);
    assert_eq!(log.channel("/b").unwrap().count, 4);
}

#[test]
fn a_slow_writer_drops_frames_but_keeps_every_control_message() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("slow.mcap");
    // PNG of large noisy frames takes the writer tens of ms each; the loop offers a frame
    // every few µs, so the two-frame queue overflows.
    let config = RecordConfig {
        image_encoding: ImageEncoding::Png,
        queue_capacity: 2,
        ..RecordConfig::default()
    };
    let recorder = Recorder::create(&path, &config, &BTreeMap::new()).unwrap();
    let (w, h) = (1280u32, 960u32);
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let noise: Vec<u8> = (0..w as usize * h as usize * 3)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state as u8
        })
        .collect();
    let offered = 40u64;
    let mut accepted = Vec::new();
    for i in 0..offered {
        if recorder.image(
            topics::CAMERA_IMAGE,
            i,
            "camera",
            w,
            h,
            w * 3,
            PixelFormat::Rgb8,
            &noise,
        ) {
            accepted.push(i);
        }
        recorder
            .json(topics::PIPELINE_COMMAND, i, &command(i))
            .unwrap();
        recorder.json(topics::PIPELINE_TRACK, i, &track(i)).unwrap();
    }
    let live = recorder.stats();
    assert!(live.images_dropped > 0, "{live:?}");
    let stats = recorder.finish().unwrap();
    assert_eq!(
        stats.images_written + stats.images_dropped,
        offered,
        "{stats:?}"
    );
    assert_eq!(stats.images_written, accepted.len() as u64);
    assert!(stats.images_dropped > offered / 2, "{stats:?}");
    assert_eq!(stats.images_skipped, 0);

    let log = record::read(&path).unwrap();
    assert!(log.recovery.complete);
    let image_times: Vec<u64> = log
        .messages_on(topics::CAMERA_IMAGE)
        .map(|m| m.log_time_ns)
        .collect();
    assert_eq!(
        image_times, accepted,
        "the file holds exactly the accepted frames"
    );
    let commands: Vec<(u64, Command)> = log.json(topics::PIPELINE_COMMAND).unwrap();
    assert_eq!(
        commands.len() as u64,
        offered,
        "no control message is dropped"
    );
    assert!(
        commands
            .iter()
            .enumerate()
            .all(|(i, (t, c))| *t == i as u64 && *c == command(i as u64))
    );
    assert_eq!(
        log.json::<TrackState>(topics::PIPELINE_TRACK)
            .unwrap()
            .len() as u64,
        offered
    );
}

#[test]
fn malformed_frames_and_topic_type_changes_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.mcap");
    let recorder = Recorder::create(&path, &RecordConfig::default(), &BTreeMap::new()).unwrap();
    let short = vec![0u8; 10];
    assert!(!recorder.image("/c", 0, "camera", 4, 4, 4, PixelFormat::Gray8, &short));
    assert!(!recorder.image("/c", 1, "camera", 4, 4, 2, PixelFormat::Gray8, &[0; 16]));
    recorder.json("/t", 0, &command(0)).unwrap();
    match recorder.json("/t", 1, &telemetry(1)) {
        Err(RecordError::TopicTypeMismatch {
            topic,
            registered,
            given,
        }) => {
            assert_eq!(topic, "/t");
            assert_eq!(registered, "touchdown.Command");
            assert_eq!(given, "touchdown.Telemetry");
        }
        other => panic!("expected a mismatch, got {other:?}"),
    }
    // An image on a JSON topic is refused too.
    assert!(!recorder.image("/t", 2, "camera", 4, 4, 4, PixelFormat::Gray8, &[0; 16]));
    let stats = recorder.finish().unwrap();
    assert_eq!(
        (stats.images_rejected, stats.images_written, stats.messages),
        (3, 0, 1)
    );
}

#[test]
fn create_refuses_bad_config_and_unwritable_paths() {
    let dir = tempfile::tempdir().unwrap();
    let bad = RecordConfig {
        flush_interval_s: 2.0,
        ..RecordConfig::default()
    };
    assert!(matches!(
        Recorder::create(&dir.path().join("x.mcap"), &bad, &BTreeMap::new()),
        Err(RecordError::InvalidConfig {
            field: "flush_interval_s",
            ..
        })
    ));
    let missing = dir.path().join("no/such/dir/x.mcap");
    match Recorder::create(&missing, &RecordConfig::default(), &BTreeMap::new()) {
        Err(e @ RecordError::Io { .. }) => assert!(e.to_string().contains("no/such/dir"), "{e}"),
        other => panic!("expected an I/O error, got {other:?}"),
    }
}

#[test]
fn a_dropped_recorder_still_leaves_a_complete_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("dropped.mcap");
    {
        let recorder = Recorder::create(&path, &RecordConfig::default(), &run_metadata()).unwrap();
        for i in 0..5 {
            recorder
                .json(topics::PIPELINE_COMMAND, i, &command(i))
                .unwrap();
        }
    }
    let log = record::read(&path).unwrap();
    assert!(log.recovery.complete);
    assert_eq!(log.recovery.messages, 5);
}

#[test]
fn not_an_mcap_file_is_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("text.mcap");
    std::fs::write(&path, b"hello, this is not MCAP").unwrap();
    match record::read(&path) {
        Err(e @ RecordError::NotMcap { .. }) => assert!(e.to_string().contains("text.mcap"), "{e}"),
        other => panic!("expected NotMcap, got {other:?}"),
    }
    std::fs::write(&path, b"\x89MC").unwrap();
    assert!(matches!(
        record::read(&path),
        Err(RecordError::NotMcap { .. })
    ));
    assert!(matches!(
        record::read(&dir.path().join("absent.mcap")),
        Err(RecordError::Io { .. })
    ));
}
