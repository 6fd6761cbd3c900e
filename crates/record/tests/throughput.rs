//! Writer-thread cost per 640×480 frame, raw / PNG / JPEG, and file size per frame.
//! A measurement, not a check: `cargo test --release -p record --test throughput -- --ignored --nocapture`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::collections::BTreeMap;
use std::time::Instant;

use msgs::{CameraModel, PixelFormat};
use record::{ImageEncoding, RecordConfig, Recorder, TrackedBox, topics};

/// A frame like the renderer's: smooth ground texture, a pad, a little noise.
fn scene_frame(width: u32, height: u32, format: PixelFormat, i: u64) -> Vec<u8> {
    let bpp = format.bytes_per_pixel();
    let mut state = 0x9e37_79b9_7f4a_7c15u64 ^ i;
    let mut data = Vec::with_capacity(width as usize * height as usize * bpp);
    for y in 0..height {
        for x in 0..width {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let ground =
                90.0 + 30.0 * ((x as f64 + i as f64) / 37.0).sin() * ((y as f64) / 23.0).cos();
            let on_pad = (x as i64 - 320).abs() < 100 && (y as i64 - 240).abs() < 100;
            let pad = if on_pad && ((x / 20 + y / 20) % 2 == 0) {
                230.0
            } else {
                ground
            };
            let v = (pad + (state % 9) as f64 - 4.0).clamp(0.0, 255.0) as u8;
            for c in 0..bpp {
                data.push(v.saturating_add(c as u8 * 10));
            }
        }
    }
    data
}

#[test]
#[ignore = "measurement: prints writer cost and file size per frame"]
fn writer_cost_per_640x480_frame() {
    let dir = tempfile::tempdir().unwrap();
    let (w, h) = (640u32, 480u32);
    let frames = 60u64;
    for format in [PixelFormat::Gray8, PixelFormat::Rgb8] {
        let images: Vec<Vec<u8>> = (0..frames).map(|i| scene_frame(w, h, format, i)).collect();
        for encoding in [
            ImageEncoding::Raw,
            ImageEncoding::Png,
            ImageEncoding::Jpeg { quality: 85 },
        ] {
            let path = dir.path().join("t.mcap");
            let config = RecordConfig {
                image_encoding: encoding,
                queue_capacity: frames as usize,
                ..RecordConfig::default()
            };
            let recorder = Recorder::create(&path, &config, &BTreeMap::new()).unwrap();
            recorder.scene(0, [0.0, 0.0], 0.0, 0.9, &CameraModel::default());
            let (mut image_ns, mut control_ns) = (0u128, 0u128);
            for (i, image) in images.iter().enumerate() {
                let t_ns = i as u64 * 100_000_000;
                // Frames arrive spaced, as from a camera, so the caller is timed alone.
                std::thread::sleep(std::time::Duration::from_millis(15));
                let call = Instant::now();
                assert!(recorder.image(
                    topics::CAMERA_IMAGE,
                    t_ns,
                    "camera",
                    w,
                    h,
                    w * format.bytes_per_pixel() as u32,
                    format,
                    image
                ));
                image_ns += call.elapsed().as_nanos();
                let call = Instant::now();
                recorder
                    .json(topics::PIPELINE_TRACK, t_ns, &common::track(i as u64))
                    .unwrap();
                recorder.annotations(
                    topics::CAMERA_ANNOTATIONS,
                    t_ns,
                    None,
                    Some(TrackedBox::from(&common::track(i as u64))),
                );
                control_ns += call.elapsed().as_nanos();
            }
            let stats = recorder.finish().unwrap();
            let busy_ms = stats.writer_busy_ns as f64 / 1e6 / frames as f64;
            println!(
                "{format:?} {encoding:?}: writer thread {busy_ms:.2} ms/frame ({:.0} frames/s); caller: image() {:.0} µs, json + annotations {:.1} µs; file {:.1} kB/frame",
                1e3 / busy_ms,
                image_ns as f64 / 1e3 / frames as f64,
                control_ns as f64 / 1e3 / frames as f64,
                stats.file_bytes as f64 / 1e3 / frames as f64,
            );
            if let Some(keep) = std::env::var_os("RECORD_KEEP_DIR") {
                let name = format!(
                    "{format:?}-{}.mcap",
                    match encoding {
                        ImageEncoding::Raw => "raw",
                        ImageEncoding::Png => "png",
                        _ => "jpeg",
                    }
                );
                std::fs::copy(&path, std::path::Path::new(&keep).join(name)).unwrap();
            }
        }
    }
}
