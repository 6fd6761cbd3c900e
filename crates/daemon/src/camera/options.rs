//! What a capture is asked for, and how it went.

use anyhow::{Context, Result};
use serde::Serialize;

/// What to capture and how.
#[derive(Debug, Clone)]
pub struct CameraOptions {
    /// `/dev/videoN` (V4L2), or a video file.
    pub device: String,
    /// Requested capture size. A device must deliver it (its intrinsics are calibrated at
    /// one size); a file's frames are resized to it.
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

impl CameraOptions {
    /// What the frames are published as.
    pub fn pixel_format(&self) -> msgs::PixelFormat {
        if self.gray {
            msgs::PixelFormat::Gray8
        } else {
            msgs::PixelFormat::Bgr8
        }
    }

    /// The bus and the camera's frame publisher on it (the bus must outlive the publisher).
    pub(crate) fn publisher(&self) -> Result<(bus::Bus, bus::FramePublisher)> {
        let bus = bus::Bus::open_namespaced("touchdown-camera", &self.bus_prefix)
            .context("opening the iceoryx2 bus")?;
        let publisher = bus.frame_publisher(
            bus::CAMERA,
            self.width_px,
            self.height_px,
            self.pixel_format().bytes_per_pixel(),
        )?;
        Ok((bus, publisher))
    }
}

/// How a capture run went.
#[derive(Debug, Clone, Default, Serialize)]
pub struct CameraSummary {
    pub frames: u64,
    /// Reads that gave no frame (a device hiccup).
    pub failed_reads: u64,
    /// The size the device delivered (before resizing).
    pub native_size_px: [u32; 2],
    /// The device's pixel format (a V4L2 fourcc), or "file".
    pub format: String,
    /// Frames stamped with the driver's capture time (the rest: when they were dequeued).
    pub driver_stamped: u64,
    /// Reads that failed since the last good frame (not in the summary's JSON).
    #[serde(skip)]
    pub failed_in_a_row: u32,
    pub reason: String,
}

/// A device fails this many reads in a row: it is gone.
pub(crate) const MAX_FAILED_READS_IN_A_ROW: u32 = 50;
