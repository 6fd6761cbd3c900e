//! `touchdown camera`: captures a camera with OpenCV (V4L2 on Linux) and publishes its frames on
//! iceoryx2 for the daemon. A video file works too (for bench tests without a camera).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use msgs::PixelFormat;
use opencv::core::{Mat, Size};
use opencv::prelude::*;
use opencv::{imgproc, videoio};
use serde::Serialize;

/// What to capture and how.
#[derive(Debug, Clone)]
pub struct CameraOptions {
    /// `/dev/videoN` (V4L2), or a video file.
    pub device: String,
    /// Requested capture size (the driver may give another; frames are resized to this).
    pub width_px: u32,
    pub height_px: u32,
    /// Requested rate; a file is played at this rate.
    pub rate_hz: f64,
    /// Publish gray (the detector's input; a third of the bytes) or BGR.
    pub gray: bool,
    /// Stop after this many frames.
    pub max_frames: Option<u64>,
    pub bus_prefix: String,
}

/// How a capture run went.
#[derive(Debug, Clone, Default, Serialize)]
pub struct CameraSummary {
    pub frames: u64,
    /// Reads that gave no frame (a device hiccup).
    pub failed_reads: u64,
    /// The size the device delivered (before resizing).
    pub native_size_px: [u32; 2],
    pub reason: String,
}

/// A device fails this many reads in a row: it is gone.
const MAX_FAILED_READS_IN_A_ROW: u32 = 50;

/// Nanoseconds of CLOCK_MONOTONIC: the capture stamp, the same clock in every process.
fn monotonic_ns() -> u64 {
    bus::monotonic_ns()
}

pub fn run(options: &CameraOptions) -> Result<CameraSummary> {
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, Arc::clone(&stop))
            .context("installing the signal handler")?;
    }
    let is_device = options.device.starts_with("/dev/");
    let api = if is_device {
        videoio::CAP_V4L2
    } else {
        videoio::CAP_ANY
    };
    let mut capture = videoio::VideoCapture::from_file(&options.device, api)
        .with_context(|| format!("opening the camera {}", options.device))?;
    if !capture.is_opened().unwrap_or(false) {
        bail!(
            "cannot open the camera {}: {}",
            options.device,
            if is_device {
                "is it plugged in, and may this user read it (group video)?"
            } else {
                "not a video file OpenCV can read"
            }
        );
    }
    if is_device {
        // Requests; the driver picks the nearest mode it has.
        let _ = capture.set(videoio::CAP_PROP_FRAME_WIDTH, f64::from(options.width_px));
        let _ = capture.set(videoio::CAP_PROP_FRAME_HEIGHT, f64::from(options.height_px));
        let _ = capture.set(videoio::CAP_PROP_FPS, options.rate_hz);
        // One buffered frame: the daemon wants the newest frame, not a queue of old ones.
        let _ = capture.set(videoio::CAP_PROP_BUFFERSIZE, 1.0);
    }
    let format = if options.gray {
        PixelFormat::Gray8
    } else {
        PixelFormat::Bgr8
    };
    let bus = bus::Bus::open_namespaced("touchdown-camera", &options.bus_prefix)
        .context("opening the iceoryx2 bus")?;
    let publisher = bus.frame_publisher(
        bus::CAMERA,
        options.width_px,
        options.height_px,
        format.bytes_per_pixel(),
    )?;
    let mut summary = CameraSummary::default();
    let mut raw = Mat::default();
    let mut sized = Mat::default();
    let mut converted = Mat::default();
    let period = Duration::from_secs_f64(1.0 / options.rate_hz);
    let mut next = Instant::now();
    let mut failed_in_a_row = 0u32;
    summary.reason = loop {
        if stop.load(Ordering::Relaxed) {
            break "stopped by a signal".into();
        }
        if options.max_frames.is_some_and(|n| summary.frames >= n) {
            break "frame count reached".into();
        }
        if !is_device {
            // A file has no clock of its own: play it at the requested rate.
            let now = Instant::now();
            if next > now {
                std::thread::sleep(next - now);
            }
            next += period;
        }
        let ok = capture.read(&mut raw).unwrap_or(false);
        let t_ns = monotonic_ns();
        if !ok || raw.empty() {
            if !is_device {
                break "end of the video file".into();
            }
            summary.failed_reads += 1;
            failed_in_a_row += 1;
            if failed_in_a_row >= MAX_FAILED_READS_IN_A_ROW {
                bail!(
                    "the camera {} gave no frame {MAX_FAILED_READS_IN_A_ROW} times in a row",
                    options.device
                );
            }
            std::thread::sleep(Duration::from_millis(5));
            continue;
        }
        failed_in_a_row = 0;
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
