//! `touchdown camera`: captures a camera and publishes its frames on iceoryx2 for the daemon.
//! A `/dev/videoN` device is read through V4L2 directly ([`v4l2`]); a video file (for
//! bench tests without a camera) through OpenCV's videoio, in builds with the `video-file`
//! feature.

use std::sync::atomic::AtomicBool;

use anyhow::Result;
use flight::StopToken;

mod options;
pub mod v4l2;

pub use options::{CameraOptions, CameraSummary};

/// Captures until `stop`, the frame limit, or the camera is gone.
pub fn run(options: &CameraOptions, stop: &StopToken) -> Result<CameraSummary> {
    if options.device.starts_with("/dev/") {
        v4l2::run(options, stop.flag())
    } else {
        video_file(options, stop.flag())
    }
}

#[cfg(not(feature = "video-file"))]
fn video_file(options: &CameraOptions, _stop: &AtomicBool) -> Result<CameraSummary> {
    anyhow::bail!(
        "{}: this build reads cameras (/dev/videoN) only; video files need the `video-file` feature (cargo build --release --features video-file)",
        options.device
    )
}

/// Plays a video file through OpenCV at the requested rate.
#[cfg(feature = "video-file")]
fn video_file(options: &CameraOptions, stop: &AtomicBool) -> Result<CameraSummary> {
    use std::time::{Duration, Instant};

    use std::sync::atomic::Ordering;

    use anyhow::{Context, bail};
    use opencv::core::{Mat, Size};
    use opencv::prelude::*;
    use opencv::{imgproc, videoio};

    let mut capture = videoio::VideoCapture::from_file(&options.device, videoio::CAP_ANY)
        .with_context(|| format!("opening the video {}", options.device))?;
    if !capture.is_opened().unwrap_or(false) {
        bail!(
            "cannot open the video {}: not a video file OpenCV can read",
            options.device
        );
    }
    let format = options.pixel_format();
    let (_bus, publisher) = options.publisher()?;
    let mut summary = CameraSummary {
        format: "file".into(),
        ..CameraSummary::default()
    };
    let mut raw = Mat::default();
    let mut sized = Mat::default();
    let mut converted = Mat::default();
    let period = Duration::from_secs_f64(1.0 / options.rate_hz);
    let mut next = Instant::now();
    summary.reason = loop {
        if stop.load(Ordering::Relaxed) {
            break "stopped by a signal".into();
        }
        if options.max_frames.is_some_and(|n| summary.frames >= n) {
            break "frame count reached".into();
        }
        // A file has no clock of its own: play it at the requested rate.
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        }
        next += period;
        let ok = capture.read(&mut raw).unwrap_or(false);
        let t_ns = bus::monotonic_ns();
        if !ok || raw.empty() {
            break "end of the video file".into();
        }
        summary.native_size_px = [raw.cols() as u32, raw.rows() as u32];
        let target = Size::new(options.width_px as i32, options.height_px as i32);
        let frame = if raw.size().ok() == Some(target) {
            &raw
        } else {
            imgproc::resize(&raw, &mut sized, target, 0.0, 0.0, imgproc::INTER_AREA)
                .context("resizing the camera frame")?;
            &sized
        };
        let frame = if options.gray && frame.channels() == 3 {
            imgproc::cvt_color_def(frame, &mut converted, imgproc::COLOR_BGR2GRAY)
                .context("converting the camera frame to gray")?;
            &converted
        } else {
            frame
        };
        let expected = format.bytes_per_pixel() as i32;
        if frame.channels() != expected || !frame.is_continuous() {
            bail!(
                "the camera {} delivers {}-channel frames; expected {expected}",
                options.device,
                frame.channels()
            );
        }
        let bytes = frame.data_bytes().context("reading the frame's bytes")?;
        let header = bus::FrameHeader::packed(
            options.width_px,
            options.height_px,
            format,
            t_ns,
            summary.frames,
        );
        publisher.publish_copy(header, bytes)?;
        summary.frames += 1;
    };
    Ok(summary)
}
