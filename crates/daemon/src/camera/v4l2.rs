//! V4L2 capture without OpenCV (whose videoio links ffmpeg and gstreamer, about 240 shared
//! libraries): the driver's memory-mapped buffers, each frame copied once, straight into the
//! iceoryx2 sample (only the Y plane when publishing gray), and stamped with the driver's
//! timestamp.
//!
//! Raw single-planar formats only: GREY and the common YUV layouts. A camera that offers only
//! MJPG or H.264 is refused with the list of what it offers.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail};
use msgs::PixelFormat;
use v4l::buffer::{Flags as BufferFlags, Type};
use v4l::capability::Flags as CapabilityFlags;
use v4l::framesize::FrameSizeEnum;
use v4l::io::mmap::Stream as MmapStream;
use v4l::io::traits::{CaptureStream, Stream};
use v4l::video::Capture;
use v4l::video::capture::Parameters;
use v4l::{Device, FourCC};

use super::options::{CameraOptions, CameraSummary, MAX_FAILED_READS_IN_A_ROW};

/// Driver buffers: one being filled, one being copied, two spare so that the driver never
/// waits for us.
const DRIVER_BUFFERS: u32 = 4;
/// A driver stamp further than this from the dequeue time is not trusted, ns.
const MAX_STAMP_AGE_NS: u64 = 1_000_000_000;

/// How a raw V4L2 format lays its pixels out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// 8-bit luma only.
    Grey,
    /// Packed 4:2:2, two pixels in four bytes: Y0 U Y1 V (YUYV), Y0 V Y1 U (YVYU), U Y0 V Y1
    /// (UYVY), V Y0 U Y1 (VYUY).
    Yuyv,
    Yvyu,
    Uyvy,
    Vyuy,
    /// 4:2:0, the Y plane then interleaved chroma at half size: U V (NV12) or V U (NV21).
    Nv12,
    Nv21,
    /// 4:2:0, the Y plane then the U and V planes (YU12, also I420), or V and U (YV12).
    Yu12,
    Yv12,
}

impl Layout {
    pub fn from_fourcc(fourcc: &[u8; 4]) -> Option<Self> {
        Some(match fourcc {
            b"GREY" => Layout::Grey,
            b"YUYV" => Layout::Yuyv,
            b"YVYU" => Layout::Yvyu,
            b"UYVY" => Layout::Uyvy,
            b"VYUY" => Layout::Vyuy,
            b"NV12" => Layout::Nv12,
            b"NV21" => Layout::Nv21,
            b"YU12" => Layout::Yu12,
            b"YV12" => Layout::Yv12,
            _ => return None,
        })
    }

    /// The formats we read, most preferred first: for gray, the fewest bytes per frame to
    /// move; for colour, full-resolution chroma first.
    pub fn preference(gray: bool) -> &'static [&'static [u8; 4]] {
        if gray {
            &[
                b"GREY", b"NV12", b"NV21", b"YU12", b"YV12", b"YUYV", b"YVYU", b"UYVY", b"VYUY",
            ]
        } else {
            &[
                b"YUYV", b"YVYU", b"UYVY", b"VYUY", b"NV12", b"NV21", b"YU12", b"YV12", b"GREY",
            ]
        }
    }

    /// Bytes of a frame of `width × height` with luma rows `stride` bytes apart.
    pub fn frame_bytes(self, stride: usize, height: usize) -> usize {
        match self {
            Layout::Grey | Layout::Yuyv | Layout::Yvyu | Layout::Uyvy | Layout::Vyuy => {
                stride * height
            }
            // Chroma: half the rows of the luma stride (interleaved), or two planes at half
            // stride and half height.
            Layout::Nv12 | Layout::Nv21 | Layout::Yu12 | Layout::Yv12 => {
                stride * height + stride * height.div_ceil(2)
            }
        }
    }

    /// Offset of pixel x's luma in its row, and bytes per luma sample step.
    fn luma(self, x: usize) -> usize {
        match self {
            Layout::Yuyv | Layout::Yvyu => 2 * x,
            Layout::Uyvy | Layout::Vyuy => 2 * x + 1,
            _ => x,
        }
    }

    /// (U, V) of pixel (x, y).
    fn chroma(self, src: &[u8], stride: usize, height: usize, x: usize, y: usize) -> (u8, u8) {
        let row = &src[y * stride..];
        let pair = 4 * (x / 2);
        match self {
            Layout::Grey => (128, 128),
            Layout::Yuyv => (row[pair + 1], row[pair + 3]),
            Layout::Yvyu => (row[pair + 3], row[pair + 1]),
            Layout::Uyvy => (row[pair], row[pair + 2]),
            Layout::Vyuy => (row[pair + 2], row[pair]),
            Layout::Nv12 | Layout::Nv21 => {
                let c = stride * height + (y / 2) * stride + 2 * (x / 2);
                if self == Layout::Nv12 {
                    (src[c], src[c + 1])
                } else {
                    (src[c + 1], src[c])
                }
            }
            Layout::Yu12 | Layout::Yv12 => {
                let half_stride = stride / 2;
                let plane = half_stride * height.div_ceil(2);
                let c = stride * height + (y / 2) * half_stride + x / 2;
                let (first, second) = (src[c], src[c + plane]);
                if self == Layout::Yu12 {
                    (first, second)
                } else {
                    (second, first)
                }
            }
        }
    }
}

/// BT.601 limited range (what UVC cameras send) to 8-bit B, G, R.
fn bgr_from_yuv(y: u8, u: u8, v: u8) -> [u8; 3] {
    let c = f32::from(y) - 16.0;
    let d = f32::from(u) - 128.0;
    let e = f32::from(v) - 128.0;
    let clamp = |x: f32| x.round().clamp(0.0, 255.0) as u8;
    [
        clamp(1.164 * c + 2.018 * d),
        clamp(1.164 * c - 0.391 * d - 0.813 * e),
        clamp(1.164 * c + 1.596 * e),
    ]
}

/// Writes the frame `src` (luma rows `stride` bytes apart) into `dst` as tight `format`
/// pixels: the one copy a frame gets on its way to the daemon.
pub fn convert(
    layout: Layout,
    src: &[u8],
    stride: usize,
    width: usize,
    height: usize,
    format: PixelFormat,
    dst: &mut [u8],
) -> Result<()> {
    let needed = layout.frame_bytes(stride, height);
    if src.len() < needed {
        bail!(
            "the driver handed over {} B for a {width}×{height} {layout:?} frame of {needed} B",
            src.len()
        );
    }
    let min_stride = match layout {
        Layout::Yuyv | Layout::Yvyu | Layout::Uyvy | Layout::Vyuy => 2 * width,
        _ => width,
    };
    if stride < min_stride {
        bail!("a {layout:?} stride of {stride} B is too short for {width} px");
    }
    if layout != Layout::Grey && width % 2 == 1 {
        bail!("a {layout:?} frame {width} px wide: its chroma is shared by pairs of pixels");
    }
    let bpp = format.bytes_per_pixel();
    if dst.len() != width * height * bpp {
        bail!(
            "a sample of {} B for a {width}×{height} frame of {bpp} B a pixel",
            dst.len()
        );
    }
    match format {
        PixelFormat::Gray8 => {
            for (y, out) in dst.chunks_exact_mut(width).enumerate() {
                let row = &src[y * stride..];
                if layout.luma(1) == 1 {
                    out.copy_from_slice(&row[..width]);
                } else {
                    for (x, o) in out.iter_mut().enumerate() {
                        *o = row[layout.luma(x)];
                    }
                }
            }
        }
        PixelFormat::Bgr8 => {
            for (y, out) in dst.chunks_exact_mut(width * 3).enumerate() {
                let row = &src[y * stride..];
                for (x, o) in out.chunks_exact_mut(3).enumerate() {
                    let luma = row[layout.luma(x)];
                    let bgr = if layout == Layout::Grey {
                        [luma; 3]
                    } else {
                        let (u, v) = layout.chroma(src, stride, height, x, y);
                        bgr_from_yuv(luma, u, v)
                    };
                    o.copy_from_slice(&bgr);
                }
            }
        }
        other => bail!("the camera publishes gray or BGR, not {other:?}"),
    }
    Ok(())
}

/// The frame's time on CLOCK_MONOTONIC: the driver's stamp when it says it is monotonic and it
/// is plausible (not in the future, not older than a second), else the dequeue time.
pub(crate) fn frame_stamp_ns(
    driver_ns: u64,
    monotonic_flag: bool,
    dequeued_ns: u64,
) -> (u64, bool) {
    let plausible = monotonic_flag
        && driver_ns > 0
        && driver_ns <= dequeued_ns
        && dequeued_ns - driver_ns < MAX_STAMP_AGE_NS;
    if plausible {
        (driver_ns, true)
    } else {
        (dequeued_ns, false)
    }
}

fn fourcc_name(f: &FourCC) -> String {
    f.str()
        .map_or_else(|_| format!("{:?}", f.repr), str::to_string)
}

/// Captures `options.device` until stopped, the frame count, or a dead device.
pub fn run(options: &CameraOptions, stop: &AtomicBool) -> Result<CameraSummary> {
    let path = &options.device;
    let device = Device::with_path(path).with_context(|| {
        format!("cannot open the camera {path}: is it plugged in, and may this user read it (group video)?")
    })?;
    let caps = device
        .query_caps()
        .with_context(|| format!("{path} is not a V4L2 device"))?;
    if !caps.capabilities.contains(CapabilityFlags::VIDEO_CAPTURE) {
        bail!(
            "{path} ({}, driver {}) is not a single-planar video capture device{}",
            caps.card,
            caps.driver,
            if caps
                .capabilities
                .contains(CapabilityFlags::VIDEO_CAPTURE_MPLANE)
            {
                " (it is multi-planar, which touchdown does not read)"
            } else {
                ""
            }
        );
    }
    if !caps.capabilities.contains(CapabilityFlags::STREAMING) {
        bail!(
            "{path} ({}) does not stream (no memory-mapped capture)",
            caps.card
        );
    }
    let offered: Vec<FourCC> = device
        .enum_formats()
        .with_context(|| format!("listing the formats of {path}"))?
        .into_iter()
        .map(|d| d.fourcc)
        .collect();
    let wanted = Layout::preference(options.gray)
        .iter()
        .find(|w| offered.iter().any(|o| &o.repr == **w))
        .ok_or_else(|| {
            anyhow!(
                "{path} offers {}; touchdown reads the raw formats {} (pick a raw mode; compressed MJPG and H.264 are not read)",
                offered.iter().map(fourcc_name).collect::<Vec<_>>().join(", "),
                Layout::preference(true)
                    .iter()
                    .map(|f| String::from_utf8_lossy(*f).into_owned())
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        })?;
    let mut format = device
        .format()
        .with_context(|| format!("reading the format of {path}"))?;
    format.width = options.width_px;
    format.height = options.height_px;
    format.fourcc = FourCC::new(wanted);
    let format = device
        .set_format(&format)
        .with_context(|| format!("setting the format of {path}"))?;
    let layout = Layout::from_fourcc(&format.fourcc.repr).ok_or_else(|| {
        anyhow!(
            "{path} switched to {} when asked for {}",
            fourcc_name(&format.fourcc),
            String::from_utf8_lossy(*wanted)
        )
    })?;
    if (format.width, format.height) != (options.width_px, options.height_px) {
        // Resizing would change the intrinsics the daemon's camera model holds: refuse.
        let sizes = device
            .enum_framesizes(format.fourcc)
            .map(|sizes| {
                sizes
                    .iter()
                    .flat_map(|s| match &s.size {
                        FrameSizeEnum::Discrete(d) => vec![format!("{}×{}", d.width, d.height)],
                        FrameSizeEnum::Stepwise(s) => vec![format!(
                            "{}–{}×{}–{}",
                            s.min_width, s.max_width, s.min_height, s.max_height
                        )],
                    })
                    .collect::<Vec<_>>()
                    .join(", ")
            })
            .unwrap_or_else(|_| "sizes it does not list".into());
        bail!(
            "{path} gives {}×{} {} for the requested {}×{}; it has {sizes}: ask for one of those (and calibrate the camera at that size)",
            format.width,
            format.height,
            fourcc_name(&format.fourcc),
            options.width_px,
            options.height_px
        );
    }
    let fps = options.rate_hz.round().max(1.0) as u32;
    if let Err(e) = device.set_params(&Parameters::with_fps(fps)) {
        tracing::warn!("{path}: could not ask for {fps} frames per second ({e}); using its rate");
    }
    let (width, height) = (format.width as usize, format.height as usize);
    let stride = format.stride as usize;
    if layout != Layout::Grey && width % 2 == 1 {
        bail!(
            "{path}: {} frames {width} px wide: an odd width has no whole chroma pairs; ask for an even width",
            fourcc_name(&format.fourcc)
        );
    }
    let pixel_format = options.pixel_format();
    tracing::info!(
        "{path}: {} ({}), {width}×{height} {} (stride {stride} B), publishing {pixel_format:?}",
        caps.card,
        caps.driver,
        fourcc_name(&format.fourcc)
    );
    let (_bus, publisher) = options.publisher()?;
    let mut summary = CameraSummary {
        native_size_px: [format.width, format.height],
        format: fourcc_name(&format.fourcc),
        ..CameraSummary::default()
    };
    summary.reason = capture_loop(
        options,
        stop,
        &device,
        &publisher,
        layout,
        stride,
        pixel_format,
        &mut summary,
    )?;
    Ok(summary)
}

fn open_stream(device: &Device, path: &str) -> Result<MmapStream<'static>> {
    let mut stream = MmapStream::with_buffers(device, Type::VideoCapture, DRIVER_BUFFERS)
        .with_context(|| format!("mapping the capture buffers of {path}"))?;
    stream.set_timeout(Duration::from_millis(1000));
    Ok(stream)
}

/// Stops the stream. The crate's Drop panics when the stream cannot be stopped: should that
/// fail, the mapping is left to the process's exit rather than panic.
fn close_stream(stream: MmapStream<'static>, path: &str) {
    let mut stream = stream;
    match stream.stop() {
        Ok(()) => drop(stream),
        Err(e) => {
            tracing::warn!("{path}: stopping the capture: {e}");
            std::mem::forget(stream);
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn capture_loop(
    options: &CameraOptions,
    stop: &AtomicBool,
    device: &Device,
    publisher: &bus::FramePublisher,
    layout: Layout,
    stride: usize,
    pixel_format: PixelFormat,
    summary: &mut CameraSummary,
) -> Result<String> {
    let path = options.device.as_str();
    let mut stream = open_stream(device, path)?;
    let result = loop {
        if stop.load(Ordering::Relaxed) {
            break Ok("stopped by a signal".into());
        }
        if options.max_frames.is_some_and(|n| summary.frames >= n) {
            break Ok("frame count reached".into());
        }
        match next_frame(
            options,
            &mut stream,
            publisher,
            layout,
            stride,
            pixel_format,
            summary,
        ) {
            Ok(true) => summary.failed_in_a_row = 0,
            Ok(false) => {
                summary.failed_reads += 1;
                summary.failed_in_a_row += 1;
            }
            Err(Restart(why)) => {
                summary.failed_reads += 1;
                summary.failed_in_a_row += 1;
                // The crate re-queues the buffer it handed out last before dequeuing; after a
                // failed dequeue that buffer is still queued and every later call fails. A
                // fresh stream starts clean.
                close_stream(stream, path);
                if summary.failed_in_a_row >= MAX_FAILED_READS_IN_A_ROW {
                    bail!(
                        "the camera {path} gave no frame {MAX_FAILED_READS_IN_A_ROW} times in a row: {why}"
                    );
                }
                tracing::warn!("{path}: {why}; restarting the capture");
                stream = open_stream(device, path)?;
                continue;
            }
        }
        if summary.failed_in_a_row >= MAX_FAILED_READS_IN_A_ROW {
            break Err(anyhow!(
                "the camera {path} gave no usable frame {MAX_FAILED_READS_IN_A_ROW} times in a row (marked corrupt, or shorter than a frame)"
            ));
        }
    };
    close_stream(stream, path);
    result
}

/// A dequeue that failed: the stream must be restarted.
struct Restart(String);

/// One frame from the driver into a sample: Ok(true) published, Ok(false) an unusable frame
/// (marked corrupt, or shorter than a frame) skipped.
fn next_frame(
    options: &CameraOptions,
    stream: &mut MmapStream<'static>,
    publisher: &bus::FramePublisher,
    layout: Layout,
    stride: usize,
    pixel_format: PixelFormat,
    summary: &mut CameraSummary,
) -> Result<bool, Restart> {
    let (width, height) = (options.width_px as usize, options.height_px as usize);
    let len = width * height * pixel_format.bytes_per_pixel();
    let next = stream.next();
    let dequeued_ns = bus::monotonic_ns();
    let (buffer, meta) = match next {
        Ok((buffer, meta)) => (buffer, *meta),
        Err(e) => return Err(Restart(e.to_string())),
    };
    if meta.flags.contains(BufferFlags::ERROR) {
        return Ok(false);
    }
    let used = match meta.bytesused as usize {
        0 => buffer.len(),
        n => n.min(buffer.len()),
    };
    if used < layout.frame_bytes(stride, height) {
        return Ok(false);
    }
    {
        let driver_ns = (meta.timestamp.sec as u64)
            .saturating_mul(1_000_000_000)
            .saturating_add(meta.timestamp.usec as u64 * 1000);
        let monotonic =
            meta.flags & BufferFlags::TIMESTAMP_MASK == BufferFlags::TIMESTAMP_MONOTONIC;
        let (t_ns, from_driver) = frame_stamp_ns(driver_ns, monotonic, dequeued_ns);
        summary.driver_stamped += u64::from(from_driver);
        let header = bus::FrameHeader::packed(
            options.width_px,
            options.height_px,
            pixel_format,
            t_ns,
            summary.frames,
        );
        publisher
            .publish_with(header, len, |dst| {
                convert(
                    layout,
                    &buffer[..used],
                    stride,
                    width,
                    height,
                    pixel_format,
                    dst,
                )
            })
            .map_err(|e| Restart(format!("publishing a frame: {e}")))?;
        summary.frames += 1;
    }
    Ok(true)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    /// A 4×2 frame in `layout` whose pixel (x, y) has luma 16 + 10·(x + 4y) and fixed chroma
    /// (U 90, V 200), with `pad` bytes of row padding.
    fn frame(layout: Layout, pad: usize) -> (Vec<u8>, usize) {
        let (w, h) = (4usize, 2usize);
        let luma = |x: usize, y: usize| (16 + 10 * (x + 4 * y)) as u8;
        let (u, v) = (90u8, 200u8);
        let packed = matches!(
            layout,
            Layout::Yuyv | Layout::Yvyu | Layout::Uyvy | Layout::Vyuy
        );
        let stride = if packed { 2 * w } else { w } + pad;
        let mut out = vec![0u8; layout.frame_bytes(stride, h)];
        for y in 0..h {
            for x in 0..w {
                out[y * stride + layout.luma(x)] = luma(x, y);
            }
            for pair in 0..w / 2 {
                let p = y * stride + 4 * pair;
                match layout {
                    Layout::Yuyv => (out[p + 1], out[p + 3]) = (u, v),
                    Layout::Yvyu => (out[p + 3], out[p + 1]) = (u, v),
                    Layout::Uyvy => (out[p], out[p + 2]) = (u, v),
                    Layout::Vyuy => (out[p + 2], out[p]) = (u, v),
                    _ => {}
                }
            }
        }
        let chroma = stride * h;
        match layout {
            Layout::Nv12 | Layout::Nv21 => {
                for pair in 0..w / 2 {
                    let c = chroma + 2 * pair;
                    (out[c], out[c + 1]) = if layout == Layout::Nv12 {
                        (u, v)
                    } else {
                        (v, u)
                    };
                }
            }
            Layout::Yu12 | Layout::Yv12 => {
                let plane = (stride / 2) * h.div_ceil(2);
                for i in 0..w / 2 {
                    (out[chroma + i], out[chroma + plane + i]) = if layout == Layout::Yu12 {
                        (u, v)
                    } else {
                        (v, u)
                    };
                }
            }
            _ => {}
        }
        (out, stride)
    }

    const ALL: [Layout; 9] = [
        Layout::Grey,
        Layout::Yuyv,
        Layout::Yvyu,
        Layout::Uyvy,
        Layout::Vyuy,
        Layout::Nv12,
        Layout::Nv21,
        Layout::Yu12,
        Layout::Yv12,
    ];

    #[test]
    fn every_layout_gives_its_luma_as_gray_with_or_without_row_padding() {
        for layout in ALL {
            for pad in [0, 8] {
                let (src, stride) = frame(layout, pad);
                let mut gray = vec![0u8; 8];
                convert(layout, &src, stride, 4, 2, PixelFormat::Gray8, &mut gray).unwrap();
                assert_eq!(
                    gray,
                    [16, 26, 36, 46, 56, 66, 76, 86],
                    "{layout:?} pad {pad}"
                );
            }
        }
    }

    #[test]
    fn every_layout_gives_the_same_colour_and_grey_gives_gray() {
        let expected: Vec<u8> = [16u8, 26, 36, 46, 56, 66, 76, 86]
            .iter()
            .flat_map(|&y| bgr_from_yuv(y, 90, 200))
            .collect();
        for layout in ALL {
            let (src, stride) = frame(layout, 2);
            let mut bgr = vec![0u8; 24];
            convert(layout, &src, stride, 4, 2, PixelFormat::Bgr8, &mut bgr).unwrap();
            if layout == Layout::Grey {
                assert!(bgr.chunks(3).all(|p| p[0] == p[1] && p[1] == p[2]));
            } else {
                assert_eq!(bgr, expected, "{layout:?}");
            }
        }
        // Reddish: V high, U low.
        let [b, g, r] = bgr_from_yuv(100, 90, 200);
        assert!(r > g && r > b, "{b} {g} {r}");
        assert_eq!(bgr_from_yuv(235, 128, 128), [255, 255, 255]);
        assert_eq!(bgr_from_yuv(16, 128, 128), [0, 0, 0]);
    }

    #[test]
    fn short_buffers_and_strides_are_refused_not_read_past() {
        let (src, stride) = frame(Layout::Nv12, 0);
        let mut gray = vec![0u8; 8];
        let err = convert(
            Layout::Nv12,
            &src[..src.len() - 1],
            stride,
            4,
            2,
            PixelFormat::Gray8,
            &mut gray,
        )
        .unwrap_err();
        assert!(err.to_string().contains("handed over"), "{err}");
        let (src, _) = frame(Layout::Yuyv, 0);
        assert!(convert(Layout::Yuyv, &src, 4, 4, 2, PixelFormat::Gray8, &mut gray).is_err());
        let mut wrong = vec![0u8; 7];
        assert!(convert(Layout::Yuyv, &src, 8, 4, 2, PixelFormat::Gray8, &mut wrong).is_err());
    }

    #[test]
    fn an_odd_width_is_refused_for_shared_chroma_but_not_for_grey() {
        let src = vec![0u8; 64];
        let mut dst = vec![0u8; 3 * 2];
        for layout in [Layout::Yuyv, Layout::Nv12, Layout::Yu12] {
            let err = convert(layout, &src, 8, 3, 2, PixelFormat::Gray8, &mut dst).unwrap_err();
            assert!(err.to_string().contains("3 px wide"), "{layout:?}: {err}");
        }
        convert(Layout::Grey, &src, 3, 3, 2, PixelFormat::Gray8, &mut dst).unwrap();
    }

    #[test]
    fn the_driver_stamp_is_used_only_when_monotonic_and_plausible() {
        let now = 50_000_000_000u64;
        assert_eq!(
            frame_stamp_ns(now - 20_000_000, true, now),
            (now - 20_000_000, true)
        );
        // Not monotonic (a wall-clock or unknown stamp), zero, in the future, or stale.
        assert_eq!(frame_stamp_ns(now - 20_000_000, false, now), (now, false));
        assert_eq!(frame_stamp_ns(0, true, now), (now, false));
        assert_eq!(frame_stamp_ns(now + 1, true, now), (now, false));
        assert_eq!(frame_stamp_ns(now - 2_000_000_000, true, now), (now, false));
    }

    #[test]
    fn the_preferred_formats_are_all_readable() {
        for gray in [true, false] {
            for f in Layout::preference(gray) {
                assert!(Layout::from_fourcc(f).is_some(), "{f:?}");
            }
        }
        assert_eq!(Layout::from_fourcc(b"MJPG"), None);
    }
}
