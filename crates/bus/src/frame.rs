//! Camera frames in shared memory: a `[u8]` payload with a `#[repr(C)]` header.

use std::collections::HashMap;
use std::fmt;
use std::time::{Duration, Instant};

use iceoryx2::identifiers::UniquePublisherId;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::sample_mut::SampleMut;
use msgs::PixelFormat;

use crate::{Bus, BusError, IpcService, Qos};

/// Header of a camera frame, in the same shared-memory sample as its pixels.
///
/// `format` is the `u32` code of [`msgs::PixelFormat`] (`PixelFormat::Gray8 as u32`, ...).
/// Row `y` starts at byte `y × stride_bytes`; a valid frame's payload is exactly
/// `stride_bytes × height_px` bytes ([`FrameHeader::validate`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("touchdown::bus::FrameHeader/v2")]
pub struct FrameHeader {
    pub width_px: u32,
    pub height_px: u32,
    /// Bytes from the start of one row to the start of the next (≥ width × bytes per pixel).
    pub stride_bytes: u32,
    /// [`msgs::PixelFormat`] as `u32`.
    pub format: u32,
    /// Capture time of the frame (sim time in simulation).
    pub t_ns: u64,
    /// Frame counter of the publisher: consecutive frames differ by one, so gaps are drops.
    pub sequence: u64,
    /// CLOCK_MONOTONIC when the frame was sent ([`crate::monotonic_ns`]), ns; set by
    /// [`LoanedFrame::send`]. The same clock in every process, so a subscriber can tell how
    /// long the hop took.
    pub published_mono_ns: u64,
}

/// A frame header that does not describe its payload.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("frame {sequence}: empty frame {width_px}×{height_px} px")]
    ZeroSize {
        sequence: u64,
        width_px: u32,
        height_px: u32,
    },
    #[error("frame {sequence}: unknown pixel format code {code}")]
    UnknownFormat { sequence: u64, code: u32 },
    #[error(
        "frame {sequence}: stride {stride_bytes} bytes is less than a {width_px}-px row of {format:?} ({min_stride_bytes} bytes)"
    )]
    StrideTooSmall {
        sequence: u64,
        stride_bytes: u32,
        width_px: u32,
        format: PixelFormat,
        min_stride_bytes: u64,
    },
    #[error(
        "frame {sequence}: header says {height_px} rows × {stride_bytes} bytes = {expected_bytes} bytes but the payload has {payload_bytes}"
    )]
    LengthMismatch {
        sequence: u64,
        height_px: u32,
        stride_bytes: u32,
        expected_bytes: u64,
        payload_bytes: usize,
    },
}

/// Every pixel format, for decoding codes.
const ALL_FORMATS: [PixelFormat; 3] = [PixelFormat::Gray8, PixelFormat::Rgb8, PixelFormat::Bgr8];

// A format added to `msgs` fails this exhaustive match: add it to ALL_FORMATS too.
const _: () = match PixelFormat::Gray8 {
    PixelFormat::Gray8 | PixelFormat::Rgb8 | PixelFormat::Bgr8 => (),
};

/// The [`PixelFormat`] with this `u32` code, if any.
pub fn pixel_format_from_code(code: u32) -> Option<PixelFormat> {
    ALL_FORMATS.into_iter().find(|f| *f as u32 == code)
}

impl FrameHeader {
    /// A header for tightly packed rows (`stride = width × bytes per pixel`).
    pub fn packed(
        width_px: u32,
        height_px: u32,
        format: PixelFormat,
        t_ns: u64,
        sequence: u64,
    ) -> FrameHeader {
        let stride = u64::from(width_px) * format.bytes_per_pixel() as u64;
        FrameHeader {
            width_px,
            height_px,
            // A width that overflows u32 strides is rejected by `validate` (stride too small).
            stride_bytes: u32::try_from(stride).unwrap_or(u32::MAX),
            format: format as u32,
            t_ns,
            sequence,
            published_mono_ns: 0,
        }
    }

    /// The pixel format, if the code is known.
    pub fn pixel_format(&self) -> Result<PixelFormat, FrameError> {
        pixel_format_from_code(self.format).ok_or(FrameError::UnknownFormat {
            sequence: self.sequence,
            code: self.format,
        })
    }

    /// Payload length this header describes (`stride × height`), after checking the geometry.
    pub fn expected_len_bytes(&self) -> Result<u64, FrameError> {
        if self.width_px == 0 || self.height_px == 0 {
            return Err(FrameError::ZeroSize {
                sequence: self.sequence,
                width_px: self.width_px,
                height_px: self.height_px,
            });
        }
        let format = self.pixel_format()?;
        let min_stride_bytes = u64::from(self.width_px) * format.bytes_per_pixel() as u64;
        if u64::from(self.stride_bytes) < min_stride_bytes {
            return Err(FrameError::StrideTooSmall {
                sequence: self.sequence,
                stride_bytes: self.stride_bytes,
                width_px: self.width_px,
                format,
                min_stride_bytes,
            });
        }
        // u32 × u32 always fits in u64.
        Ok(u64::from(self.stride_bytes) * u64::from(self.height_px))
    }

    /// Checks that this header describes a payload of `payload_bytes` bytes; returns the format.
    pub fn validate(&self, payload_bytes: usize) -> Result<PixelFormat, FrameError> {
        let expected_bytes = self.expected_len_bytes()?;
        if expected_bytes != payload_bytes as u64 {
            return Err(FrameError::LengthMismatch {
                sequence: self.sequence,
                height_px: self.height_px,
                stride_bytes: self.stride_bytes,
                expected_bytes,
                payload_bytes,
            });
        }
        self.pixel_format()
    }
}

/// Publishing a frame failed: on the bus, or in the caller's renderer.
#[derive(Debug, thiserror::Error)]
pub enum PublishError<E> {
    #[error(transparent)]
    Bus(#[from] BusError),
    /// The render/capture closure failed; nothing was sent.
    #[error("rendering frame {sequence} for {service:?} failed: {source}")]
    Render {
        service: String,
        sequence: u64,
        #[source]
        source: E,
    },
}

pub(crate) fn open_frame_service(
    bus: &Bus,
    name: &ServiceName,
    text: &str,
    topic: &str,
) -> Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<IpcService, [u8], FrameHeader>,
    BusError,
> {
    let qos = Qos::for_topic(topic);
    bus.node()
        .service_builder(name)
        .publish_subscribe::<[u8]>()
        .user_header::<FrameHeader>()
        .enable_safe_overflow(true)
        .history_size(qos.history)
        .subscriber_max_buffer_size(qos.subscriber_buffer)
        .subscriber_max_borrowed_samples(qos.subscriber_borrowed)
        .max_subscribers(qos.max_subscribers)
        .max_publishers(qos.max_publishers)
        .open_or_create()
        .map_err(|e| BusError::service(text, "publish-subscribe", e))
}

/// Publishes camera frames into shared memory.
pub struct FramePublisher {
    service: String,
    publisher: Publisher<IpcService, [u8], FrameHeader>,
    notifier: Notifier<IpcService>,
    initial_capacity_bytes: usize,
}

impl fmt::Debug for FramePublisher {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("FramePublisher")
            .field("service", &self.service)
            .field("initial_capacity_bytes", &self.initial_capacity_bytes)
            .finish_non_exhaustive()
    }
}

impl FramePublisher {
    pub(crate) fn create(
        bus: &Bus,
        topic: &str,
        max_width_px: u32,
        max_height_px: u32,
        max_bytes_per_pixel: usize,
    ) -> Result<FramePublisher, BusError> {
        let (name, text) = bus.resolve(topic)?;
        let initial_capacity_bytes = (max_width_px as usize)
            .saturating_mul(max_height_px as usize)
            .saturating_mul(max_bytes_per_pixel)
            .max(1);
        let qos = Qos::for_topic(topic);
        let service = open_frame_service(bus, &name, &text, topic)?;
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(initial_capacity_bytes)
            // The default (static) cannot grow; a larger frame than announced must still go out.
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(qos.publisher_loans)
            // Only used without safe overflow; stated so that nothing can ever block here.
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| BusError::port(&text, "frame publisher", e))?;
        let notifier = bus.notifier(&name, &text)?;
        Ok(FramePublisher {
            service: text,
            publisher,
            notifier,
            initial_capacity_bytes,
        })
    }

    /// The iceoryx2 service name (`touchdown/camera`).
    pub fn service_name(&self) -> &str {
        &self.service
    }

    /// Loans a shared-memory sample for the frame `header` describes (its length is
    /// `stride × height`). Write the pixels through [`LoanedFrame::pixels_mut`], then
    /// [`LoanedFrame::send`]; dropping it unsent returns the memory.
    pub fn loan(&self, header: FrameHeader) -> Result<LoanedFrame<'_>, BusError> {
        let frame_error = |source| BusError::Frame {
            service: self.service.clone(),
            source,
        };
        let expected = header.expected_len_bytes().map_err(frame_error)?;
        let len_bytes = usize::try_from(expected).map_err(|_| {
            frame_error(FrameError::LengthMismatch {
                sequence: header.sequence,
                height_px: header.height_px,
                stride_bytes: header.stride_bytes,
                expected_bytes: expected,
                payload_bytes: usize::MAX,
            })
        })?;
        let mut uninit = self
            .publisher
            .loan_slice_uninit(len_bytes)
            .map_err(|source| BusError::Loan {
                service: self.service.clone(),
                len_bytes,
                source,
            })?;
        *uninit.user_header_mut() = header;
        // SAFETY: the payload is a slice of `u8`, for which every bit pattern is valid, and its
        // bytes live in a shared-memory mapping: they are always defined (zero-filled by the
        // kernel, or left by an earlier frame), never compiler-uninitialised memory. Skipping
        // the zero fill is the point: the renderer overwrites the whole frame.
        let sample = unsafe { uninit.assume_init() };
        Ok(LoanedFrame {
            sample,
            publisher: self,
        })
    }

    /// Loans a sample of `len` bytes for `header`, lets `render` write the pixels straight into
    /// shared memory, and sends it. `len` must equal `header.stride_bytes × header.height_px`.
    /// `render` must write every byte it wants to be seen: the buffer holds an earlier frame's
    /// bytes. Returns how many subscribers received the frame.
    pub fn publish_with<E, F>(
        &self,
        header: FrameHeader,
        len: usize,
        render: F,
    ) -> Result<usize, PublishError<E>>
    where
        F: FnOnce(&mut [u8]) -> Result<(), E>,
    {
        header.validate(len).map_err(|source| BusError::Frame {
            service: self.service.clone(),
            source,
        })?;
        let mut frame = self.loan(header)?;
        render(frame.pixels_mut()).map_err(|source| PublishError::Render {
            service: self.service.clone(),
            sequence: header.sequence,
            source,
        })?;
        Ok(frame.send()?)
    }

    /// Copies `pixels` into a sample and sends it (for sources that already own a buffer).
    pub fn publish_copy(&self, header: FrameHeader, pixels: &[u8]) -> Result<usize, BusError> {
        self.publish_with(header, pixels.len(), |buf| {
            buf.copy_from_slice(pixels);
            Ok::<(), std::convert::Infallible>(())
        })
        .map_err(|e| match e {
            PublishError::Bus(e) => e,
            PublishError::Render { source, .. } => match source {},
        })
    }
}

/// A frame being written in shared memory, not yet sent.
pub struct LoanedFrame<'a> {
    sample: SampleMut<IpcService, [u8], FrameHeader>,
    publisher: &'a FramePublisher,
}

impl fmt::Debug for LoanedFrame<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("LoanedFrame")
            .field("service", &self.publisher.service)
            .field("header", self.sample.user_header())
            .field("len_bytes", &self.sample.payload().len())
            .finish()
    }
}

impl LoanedFrame<'_> {
    /// The header that will be sent.
    pub fn header(&self) -> &FrameHeader {
        self.sample.user_header()
    }

    /// The frame's bytes in shared memory (`stride × height`).
    pub fn pixels(&self) -> &[u8] {
        self.sample.payload()
    }

    /// The frame's bytes in shared memory, to write (`stride × height`).
    pub fn pixels_mut(&mut self) -> &mut [u8] {
        self.sample.payload_mut()
    }

    /// Delivers the frame and wakes waiting subscribers; returns how many subscribers got it.
    pub fn send(mut self) -> Result<usize, BusError> {
        let publisher = self.publisher;
        self.sample.user_header_mut().published_mono_ns = crate::monotonic_ns();
        let delivered = self.sample.send().map_err(|source| BusError::Send {
            service: publisher.service.clone(),
            source,
        })?;
        publisher
            .notifier
            .notify()
            .map_err(|source| BusError::Notify {
                service: publisher.service.clone(),
                source,
            })?;
        Ok(delivered)
    }
}

/// Counts drops from sequence gaps, per publisher (a restarted publisher starts afresh).
#[derive(Debug, Default)]
pub(crate) struct SequenceTracker {
    last: HashMap<UniquePublisherId, u64>,
    pub(crate) received: u64,
    pub(crate) dropped: u64,
}

impl SequenceTracker {
    /// Records `sequence` from `origin`; returns how many were lost just before it.
    pub(crate) fn record(&mut self, origin: UniquePublisherId, sequence: u64) -> u64 {
        // Publishers come and go (restarts): forget them rather than grow without bound.
        if self.last.len() > 64 {
            self.last.clear();
        }
        self.received += 1;
        let lost = match self.last.insert(origin, sequence) {
            Some(last) if sequence > last => sequence - last - 1,
            _ => 0,
        };
        self.dropped += lost;
        lost
    }
}

/// Receives camera frames from shared memory.
pub struct FrameSubscriber {
    service: String,
    subscriber: Subscriber<IpcService, [u8], FrameHeader>,
    listener: Listener<IpcService>,
    sequences: SequenceTracker,
    skipped: u64,
}

impl fmt::Debug for FrameSubscriber {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("FrameSubscriber")
            .field("service", &self.service)
            .field("sequences", &self.sequences)
            .field("skipped", &self.skipped)
            .finish_non_exhaustive()
    }
}

impl FrameSubscriber {
    pub(crate) fn create(bus: &Bus, topic: &str) -> Result<FrameSubscriber, BusError> {
        let (name, text) = bus.resolve(topic)?;
        let service = open_frame_service(bus, &name, &text, topic)?;
        let subscriber = service
            .subscriber_builder()
            .create()
            .map_err(|e| BusError::port(&text, "frame subscriber", e))?;
        let listener = bus.listener(&name, &text)?;
        Ok(FrameSubscriber {
            service: text,
            subscriber,
            listener,
            sequences: SequenceTracker::default(),
            skipped: 0,
        })
    }

    /// The iceoryx2 service name (`touchdown/camera`).
    pub fn service_name(&self) -> &str {
        &self.service
    }

    /// The next frame if one is waiting. A frame whose header does not describe its payload is
    /// released and reported as [`BusError::Frame`]; the next call continues with the next one.
    pub fn receive(&mut self) -> Result<Option<Frame>, BusError> {
        let Some(sample) = self
            .subscriber
            .receive()
            .map_err(|source| BusError::Receive {
                service: self.service.clone(),
                source,
            })?
        else {
            return Ok(None);
        };
        let header = *sample.user_header();
        let format = header
            .validate(sample.payload().len())
            .map_err(|source| BusError::Frame {
                service: self.service.clone(),
                source,
            })?;
        let lost = self.sequences.record(sample.origin(), header.sequence);
        if lost > 0 {
            tracing::debug!(service = %self.service, lost, sequence = header.sequence, "frames dropped before this one");
        }
        Ok(Some(Frame { sample, format }))
    }

    /// The next frame, waiting up to `timeout` for one (sleeping, not spinning).
    pub fn receive_timeout(&mut self, timeout: Duration) -> Result<Option<Frame>, BusError> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(frame) = self.receive()? {
                return Ok(Some(frame));
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            wait(&self.listener, &self.service, deadline - now)?;
        }
    }

    /// The newest waiting frame, releasing older ones (counted in [`Self::skipped_frames`]).
    /// Hold at most one other [`Frame`] while calling this.
    pub fn receive_latest(&mut self) -> Result<Option<Frame>, BusError> {
        let mut latest = None;
        while let Some(frame) = self.receive()? {
            if latest.replace(frame).is_some() {
                self.skipped += 1;
            }
        }
        Ok(latest)
    }

    /// Valid frames received so far.
    pub fn received_frames(&self) -> u64 {
        self.sequences.received
    }

    /// Frames lost before reaching this subscriber (its buffer overflowed while it was busy),
    /// counted from gaps in each publisher's sequence numbers.
    pub fn dropped_frames(&self) -> u64 {
        self.sequences.dropped
    }

    /// Frames received but released unseen by [`Self::receive_latest`].
    pub fn skipped_frames(&self) -> u64 {
        self.skipped
    }
}

/// Longest single sleep of `receive_timeout` between checks for data.
const MAX_SLEEP: Duration = Duration::from_millis(100);

/// Sleeps until a publisher notifies or `timeout` passes. A signal interrupting the wait is a
/// spurious wake-up, not an error: the caller checks for data again.
pub(crate) fn wait(
    listener: &Listener<IpcService>,
    service: &str,
    timeout: Duration,
) -> Result<(), BusError> {
    // Capped so that data from a publisher that never notifies (another program, or one that
    // died between send and notify) is still seen within a tenth of a second.
    match listener.timed_wait(|_| {}, timeout.min(MAX_SLEEP)) {
        Ok(_) | Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => Ok(()),
        Err(source) => Err(BusError::Wait {
            service: service.to_owned(),
            source,
        }),
    }
}

/// A received frame: its header (validated against the payload) and its pixels, read in place
/// from shared memory. Dropping it returns the memory to the publisher.
pub struct Frame {
    sample: Sample<IpcService, [u8], FrameHeader>,
    format: PixelFormat,
}

impl fmt::Debug for Frame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Frame")
            .field("header", self.sample.user_header())
            .field("len_bytes", &self.sample.payload().len())
            .finish()
    }
}

impl Frame {
    /// The header as sent.
    pub fn header(&self) -> &FrameHeader {
        self.sample.user_header()
    }
    pub fn width_px(&self) -> u32 {
        self.header().width_px
    }
    pub fn height_px(&self) -> u32 {
        self.header().height_px
    }
    pub fn stride_bytes(&self) -> u32 {
        self.header().stride_bytes
    }
    pub fn format(&self) -> PixelFormat {
        self.format
    }
    /// Capture time.
    pub fn t_ns(&self) -> u64 {
        self.header().t_ns
    }
    pub fn sequence(&self) -> u64 {
        self.header().sequence
    }
    /// All bytes (`stride × height`), borrowed from shared memory.
    pub fn pixels(&self) -> &[u8] {
        self.sample.payload()
    }
    /// The pixels of row `y` without the stride padding, or `None` past the last row.
    pub fn row(&self, y: u32) -> Option<&[u8]> {
        if y >= self.height_px() {
            return None;
        }
        let start = y as usize * self.stride_bytes() as usize;
        let len = self.width_px() as usize * self.format.bytes_per_pixel();
        self.pixels().get(start..start + len)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_pixel_format_code_round_trips() {
        for f in ALL_FORMATS {
            assert_eq!(pixel_format_from_code(f as u32), Some(f));
        }
        assert_eq!(pixel_format_from_code(3), None);
    }

    #[test]
    fn header_is_plain_40_bytes() {
        assert_eq!(std::mem::size_of::<FrameHeader>(), 40);
        assert_eq!(std::mem::align_of::<FrameHeader>(), 8);
    }

    #[test]
    fn packed_header_validates_its_own_length() {
        let h = FrameHeader::packed(640, 480, PixelFormat::Rgb8, 5, 7);
        assert_eq!(h.stride_bytes, 1920);
        assert_eq!(h.validate(640 * 480 * 3), Ok(PixelFormat::Rgb8));
    }

    #[test]
    fn bad_headers_name_what_is_wrong() {
        let good = FrameHeader::packed(4, 3, PixelFormat::Gray8, 0, 9);

        let short = good.validate(11).unwrap_err();
        assert!(matches!(
            short,
            FrameError::LengthMismatch {
                expected_bytes: 12,
                payload_bytes: 11,
                ..
            }
        ));
        assert!(short.to_string().contains("12 bytes"), "{short}");

        let zero = FrameHeader {
            width_px: 0,
            ..good
        };
        assert!(matches!(
            zero.validate(0),
            Err(FrameError::ZeroSize { width_px: 0, .. })
        ));

        let unknown = FrameHeader { format: 42, ..good };
        let e = unknown.validate(12).unwrap_err();
        assert_eq!(
            e,
            FrameError::UnknownFormat {
                sequence: 9,
                code: 42
            }
        );
        assert!(e.to_string().contains("42"));

        let narrow = FrameHeader {
            format: PixelFormat::Rgb8 as u32,
            ..good
        };
        assert!(matches!(
            narrow.validate(12),
            Err(FrameError::StrideTooSmall {
                min_stride_bytes: 12,
                ..
            })
        ));

        // Padded rows are fine when the payload covers them.
        let padded = FrameHeader {
            stride_bytes: 8,
            ..good
        };
        assert_eq!(padded.validate(24), Ok(PixelFormat::Gray8));
    }

    #[test]
    fn huge_geometry_does_not_overflow() {
        let h = FrameHeader {
            width_px: u32::MAX,
            height_px: u32::MAX,
            stride_bytes: u32::MAX,
            format: PixelFormat::Gray8 as u32,
            t_ns: 0,
            sequence: 0,
            published_mono_ns: 0,
        };
        assert!(matches!(
            h.validate(usize::MAX),
            Err(FrameError::LengthMismatch { .. })
        ));
        let rgb = FrameHeader::packed(u32::MAX, 1, PixelFormat::Rgb8, 0, 0);
        assert!(matches!(
            rgb.validate(1),
            Err(FrameError::StrideTooSmall { .. })
        ));
    }
}
