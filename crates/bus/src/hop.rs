//! Frame hop benchmark: one camera frame from a parent process to a child process and a tiny
//! ack back, over iceoryx2 (zero copy) or over a Unix socket (the frame bytes are written
//! into the socket and read out of it), measured in the same run.
//!
//! What is timed is the round trip: the parent sends frame `n` and waits until the child's
//! ack for `n` arrives. The ack (sequence and a checksum of a few frame bytes, 16 bytes) and
//! the way both ends wait (sleeping in the kernel until woken, no spinning) are the same for
//! both transports, so the difference between them is what carrying the frame costs.
//!
//! - iceoryx2: the parent loans a sample, fills it (not timed: a renderer writes into the
//!   sample anyway), then the clock starts, the sample is sent and the subscriber notified;
//!   the child receives a [`Frame`](crate::Frame) that borrows the shared memory, validates
//!   its header, checksums a few bytes, and acks on an iceoryx2 service.
//! - Unix socket (`SOCK_STREAM`, default buffer sizes): the clock starts, the parent writes a
//!   40-byte prefix (the [`FrameHeader`] and the payload length) and the frame in one
//!   `write_all`; the child reads all of it into its buffer, validates, checksums and writes
//!   the ack.
//!
//! The child is whatever program the caller hands to [`measure`] (the `touchdown` binary's
//! hidden echo subcommand, or a test binary); [`measure`] tells it the transport and the
//! channel name through the environment ([`ENV_TRANSPORT`], [`ENV_NAME`]), which
//! [`echo_params_from_env`] reads back on the child side before calling [`run_echo`].

use std::fmt;
use std::io::{ErrorKind, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use msgs::PixelFormat;
use serde::Serialize;

use crate::frame::wait;
use crate::{Bus, BusError, CAMERA, FrameHeader, IpcService, Qos};

/// Environment variable through which [`measure`] tells the child the transport.
pub const ENV_TRANSPORT: &str = "TOUCHDOWN_HOP_TRANSPORT";
/// Environment variable through which [`measure`] tells the child the channel name.
pub const ENV_NAME: &str = "TOUCHDOWN_HOP_NAME";
/// Environment variable that makes the child poll for frames instead of sleeping until one
/// arrives ([`measure_polled`]).
pub const ENV_POLL: &str = "TOUCHDOWN_HOP_POLL";

/// Sequence number of the frame that tells the child to stop.
const STOP_SEQUENCE: u64 = u64::MAX;
/// Round trips before the measured ones (page faults, first-touch of shared memory, caches).
const WARMUP_ROUND_TRIPS: u32 = 20;
/// How long the parent waits for the child to connect/subscribe.
const READY_TIMEOUT: Duration = Duration::from_secs(20);
/// How long the parent waits for one ack before calling the child stuck.
const ACK_TIMEOUT: Duration = Duration::from_secs(5);
/// How long the child waits for a frame before concluding its parent is gone.
const IDLE_TIMEOUT: Duration = Duration::from_secs(30);
/// How long the parent waits for the child to exit after the stop frame.
const EXIT_TIMEOUT: Duration = Duration::from_secs(5);
/// Topic of the acks on iceoryx2.
const ACK_TOPIC: &str = "hop_ack";
/// Bytes before the frame on the Unix socket: the header (32) and the payload length (8).
const PREFIX_BYTES: usize = 40;

/// How the frame travels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Transport {
    /// iceoryx2 shared memory: the child reads the frame where the parent wrote it.
    Iceoryx2,
    /// A Unix `SOCK_STREAM` socket: the frame is copied into the kernel and out again.
    UnixSocket,
}

impl Transport {
    /// The name used on command lines and in [`ENV_TRANSPORT`].
    pub fn as_str(self) -> &'static str {
        match self {
            Transport::Iceoryx2 => "iceoryx2",
            Transport::UnixSocket => "unix_socket",
        }
    }
}

impl fmt::Display for Transport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Transport {
    type Err = BusError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "iceoryx2" => Ok(Transport::Iceoryx2),
            "unix_socket" | "unix-socket" | "unix" => Ok(Transport::UnixSocket),
            other => Err(BusError::Hop(format!(
                "unknown transport {other:?} (expected iceoryx2 or unix_socket)"
            ))),
        }
    }
}

/// Round-trip latency of frame hops (see the module docs for what is timed).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HopStats {
    pub transport: Transport,
    pub width_px: u32,
    pub height_px: u32,
    pub format: PixelFormat,
    /// Bytes of one frame's pixels.
    pub frame_bytes: usize,
    /// Measured round trips (warm-up excluded).
    pub frames: u32,
    pub median_us: f64,
    pub p95_us: f64,
    pub mean_us: f64,
    pub min_us: f64,
    pub max_us: f64,
    /// One way, camera process → the frame in the subscriber's hands (both ends read
    /// CLOCK_MONOTONIC, one clock per machine): median and 95th percentile, µs.
    pub one_way_median_us: f64,
    pub one_way_p95_us: f64,
}

impl HopStats {
    fn from_samples(
        transport: Transport,
        header: &FrameHeader,
        format: PixelFormat,
        frame_bytes: usize,
        samples: Vec<(f64, f64)>,
    ) -> Result<HopStats, BusError> {
        let (mut samples_us, mut one_way_us): (Vec<f64>, Vec<f64>) = samples.into_iter().unzip();
        one_way_us.sort_by(f64::total_cmp);
        if samples_us.is_empty() {
            return Err(BusError::Hop("no frames measured (frames = 0)".to_owned()));
        }
        samples_us.sort_by(f64::total_cmp);
        let n = samples_us.len();
        // Nearest-rank percentiles: a value that was actually measured.
        let rank = |p: f64| samples_us[((p * n as f64).ceil() as usize).clamp(1, n) - 1];
        Ok(HopStats {
            transport,
            width_px: header.width_px,
            height_px: header.height_px,
            format,
            frame_bytes,
            frames: n as u32,
            median_us: rank(0.5),
            p95_us: rank(0.95),
            mean_us: samples_us.iter().sum::<f64>() / n as f64,
            min_us: samples_us[0],
            max_us: samples_us[n - 1],
            one_way_median_us: one_way_us[((0.5 * n as f64).ceil() as usize).clamp(1, n) - 1],
            one_way_p95_us: one_way_us[((0.95 * n as f64).ceil() as usize).clamp(1, n) - 1],
        })
    }
}

/// The transport and channel name [`measure`] passed to this (child) process.
pub fn echo_params_from_env() -> Result<(Transport, String), BusError> {
    let read = |key: &str| {
        std::env::var(key)
            .map_err(|e| BusError::Hop(format!("environment variable {key} not usable: {e}")))
    };
    Ok((read(ENV_TRANSPORT)?.parse()?, read(ENV_NAME)?))
}

/// Child side: answers every frame on `name` with an ack until the parent sends its stop
/// frame (Ok) or nothing arrives for 30 s (an error: the parent is gone).
pub fn run_echo(transport: Transport, name: &str) -> Result<(), BusError> {
    let poll = std::env::var(ENV_POLL).is_ok_and(|v| v == "1");
    match transport {
        Transport::Iceoryx2 => echo_iceoryx2(name, poll),
        Transport::UnixSocket => echo_unix(name, poll),
    }
}

/// As [`measure_format`], with the child polling for frames (a busy loop) instead of sleeping
/// until woken: the one-way figure is then the transport's own cost, without the kernel's
/// wake-up, which on a virtual machine varies more than the transports differ.
pub fn measure_polled(
    transport: Transport,
    mut child: Command,
    width: u32,
    height: u32,
    format: PixelFormat,
    frames: u32,
) -> Result<HopStats, BusError> {
    child.env(ENV_POLL, "1");
    measure_format(transport, child, width, height, format, frames)
}

/// Parent side, Gray8 frames: spawns `child` (told what to do through the environment; its
/// stdout is discarded), waits until it answers, measures `frames` round trips of
/// `width × height` frames, stops the child and checks that it exited cleanly.
pub fn measure(
    transport: Transport,
    child: Command,
    width: u32,
    height: u32,
    frames: u32,
) -> Result<HopStats, BusError> {
    measure_format(transport, child, width, height, PixelFormat::Gray8, frames)
}

/// As [`measure`], with frames of `format` (RGB8 frames are three times the bytes of Gray8).
pub fn measure_format(
    transport: Transport,
    mut child: Command,
    width: u32,
    height: u32,
    format: PixelFormat,
    frames: u32,
) -> Result<HopStats, BusError> {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let name = format!(
        "touchdown-hop-{}-{}",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    );
    let header = FrameHeader::packed(width, height, format, 0, 0);
    let frame_error = |source| BusError::Frame {
        service: name.clone(),
        source,
    };
    let expected = header.expected_len_bytes().map_err(frame_error)?;
    let frame_bytes = usize::try_from(expected).map_err(|_| {
        BusError::Hop(format!(
            "a {width}×{height} {format:?} frame does not fit in memory"
        ))
    })?;
    child
        .env(ENV_TRANSPORT, transport.as_str())
        .env(ENV_NAME, &name)
        .stdout(Stdio::null());
    let samples = match transport {
        Transport::Iceoryx2 => measure_iceoryx2(&name, child, header, frames)?,
        Transport::UnixSocket => measure_unix(&name, child, header, frame_bytes, frames)?,
    };
    HopStats::from_samples(transport, &header, format, frame_bytes, samples)
}

/// A checksum of the first, middle and last 8 bytes and the length: proves the bytes the
/// child sees are the frame's, without reading all of it (reading it all is not the hop).
fn sample_checksum(bytes: &[u8]) -> u64 {
    let len = bytes.len();
    let window = |start: usize| &bytes[start.min(len)..(start + 8).min(len)];
    let mid = len / 2;
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in window(0)
        .iter()
        .chain(window(mid))
        .chain(window(len.saturating_sub(8)))
        .chain(&(len as u64).to_le_bytes())
    {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// Writes the frame's pattern: every byte depends on its index and the frame's sequence.
fn fill_pattern(buf: &mut [u8], sequence: u64) {
    let s = sequence as u8;
    for (i, b) in buf.iter_mut().enumerate() {
        *b = (i as u8).wrapping_mul(31) ^ s;
    }
}

/// Waits for a freshly spawned child to exit; kills it if it does not, and fails on a bad exit.
fn finish_child(mut child: Child) -> Result<(), BusError> {
    let deadline = Instant::now() + EXIT_TIMEOUT;
    loop {
        match child.try_wait() {
            Ok(Some(status)) if status.success() => return Ok(()),
            Ok(Some(status)) => {
                return Err(BusError::Hop(format!("echo child exited with {status}")));
            }
            Ok(None) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(2)),
            Ok(None) => {
                let _ = child.kill();
                let _ = child.wait();
                return Err(BusError::Hop(format!(
                    "echo child did not exit within {EXIT_TIMEOUT:?} of the stop frame; killed"
                )));
            }
            Err(source) => {
                return Err(BusError::Io {
                    what: "waiting for the echo child".to_owned(),
                    source,
                });
            }
        }
    }
}

/// Kills the child when the parent gives up early (error paths), so none is left behind.
struct ChildGuard(Option<Child>);

impl ChildGuard {
    fn check_alive(&mut self) -> Result<(), BusError> {
        if let Some(child) = self.0.as_mut()
            && let Ok(Some(status)) = child.try_wait()
        {
            self.0 = None;
            return Err(BusError::Hop(format!(
                "echo child exited early with {status}"
            )));
        }
        Ok(())
    }

    fn finish(mut self) -> Result<(), BusError> {
        match self.0.take() {
            Some(child) => finish_child(child),
            None => Ok(()),
        }
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Some(mut child) = self.0.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

fn spawn(mut command: Command) -> Result<ChildGuard, BusError> {
    command
        .spawn()
        .map(|c| ChildGuard(Some(c)))
        .map_err(|source| BusError::Io {
            what: format!("spawning the echo child {:?}", command.get_program()),
            source,
        })
}

// ---------------------------------------------------------------------------------------------
// iceoryx2

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("touchdown::bus::hop::HopAck/v2")]
struct HopAck {
    sequence: u64,
    checksum: u64,
    /// The one-way hop the child measured: publish (sender's CLOCK_MONOTONIC) → the frame in
    /// hand, ns.
    one_way_ns: u64,
}

type AckFactory =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<IpcService, HopAck, ()>;

fn open_ack_service(bus: &Bus) -> Result<(AckFactory, ServiceName, String), BusError> {
    let (name, text) = bus.resolve(ACK_TOPIC)?;
    let qos = Qos::for_topic(ACK_TOPIC);
    let factory = bus
        .node()
        .service_builder(&name)
        .publish_subscribe::<HopAck>()
        .enable_safe_overflow(true)
        .history_size(qos.history)
        .subscriber_max_buffer_size(qos.subscriber_buffer)
        .subscriber_max_borrowed_samples(qos.subscriber_borrowed)
        .max_subscribers(qos.max_subscribers)
        .max_publishers(qos.max_publishers)
        .open_or_create()
        .map_err(|e| BusError::service(&text, "publish-subscribe", e))?;
    Ok((factory, name, text))
}

struct AckSender {
    service: String,
    publisher: Publisher<IpcService, HopAck, ()>,
    notifier: Notifier<IpcService>,
}

impl AckSender {
    fn create(bus: &Bus) -> Result<AckSender, BusError> {
        let (factory, name, text) = open_ack_service(bus)?;
        let publisher = factory
            .publisher_builder()
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| BusError::port(&text, "ack publisher", e))?;
        let notifier = bus.notifier(&name, &text)?;
        Ok(AckSender {
            service: text,
            publisher,
            notifier,
        })
    }

    fn send(&self, ack: HopAck) -> Result<(), BusError> {
        self.publisher
            .send_copy(ack)
            .map_err(|source| BusError::Send {
                service: self.service.clone(),
                source,
            })?;
        self.notifier.notify().map_err(|source| BusError::Notify {
            service: self.service.clone(),
            source,
        })?;
        Ok(())
    }
}

struct AckReceiver {
    service: String,
    subscriber: Subscriber<IpcService, HopAck, ()>,
    listener: Listener<IpcService>,
}

impl AckReceiver {
    fn create(bus: &Bus) -> Result<AckReceiver, BusError> {
        let (factory, name, text) = open_ack_service(bus)?;
        let subscriber = factory
            .subscriber_builder()
            .create()
            .map_err(|e| BusError::port(&text, "ack subscriber", e))?;
        let listener = bus.listener(&name, &text)?;
        Ok(AckReceiver {
            service: text,
            subscriber,
            listener,
        })
    }

    /// Waits until the ack for `sequence` arrives (older acks are skipped) or `timeout` passes.
    fn wait_for(&self, sequence: u64, timeout: Duration) -> Result<Option<HopAck>, BusError> {
        let deadline = Instant::now() + timeout;
        loop {
            while let Some(sample) =
                self.subscriber
                    .receive()
                    .map_err(|source| BusError::Receive {
                        service: self.service.clone(),
                        source,
                    })?
            {
                let ack = *sample.payload();
                if ack.sequence == sequence {
                    return Ok(Some(ack));
                }
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            wait(&self.listener, &self.service, deadline - now)?;
        }
    }
}

fn echo_iceoryx2(name: &str, poll: bool) -> Result<(), BusError> {
    let bus = Bus::open_namespaced("touchdown-hop-echo", name)?;
    let mut frames = bus.frame_subscriber(CAMERA)?;
    let acks = AckSender::create(&bus)?;
    loop {
        let next = if poll {
            let idle_since = Instant::now();
            loop {
                if let Some(frame) = frames.receive()? {
                    break Some(frame);
                }
                if idle_since.elapsed() > IDLE_TIMEOUT {
                    break None;
                }
                std::hint::spin_loop();
            }
        } else {
            frames.receive_timeout(IDLE_TIMEOUT)?
        };
        let Some(frame) = next else {
            return Err(BusError::Hop(format!(
                "no frame on {:?} for {IDLE_TIMEOUT:?}: parent gone?",
                frames.service_name()
            )));
        };
        let one_way_ns = crate::monotonic_ns().saturating_sub(frame.header().published_mono_ns);
        if frame.sequence() == STOP_SEQUENCE {
            return Ok(());
        }
        let ack = HopAck {
            sequence: frame.sequence(),
            checksum: sample_checksum(frame.pixels()),
            one_way_ns,
        };
        drop(frame);
        acks.send(ack)?;
    }
}

fn measure_iceoryx2(
    name: &str,
    child: Command,
    header: FrameHeader,
    frames: u32,
) -> Result<Vec<(f64, f64)>, BusError> {
    let bus = Bus::open_namespaced("touchdown-hop-parent", name)?;
    let format = header.pixel_format().map_err(|source| BusError::Frame {
        service: name.to_owned(),
        source,
    })?;
    let publisher = bus.frame_publisher(
        CAMERA,
        header.width_px,
        header.height_px,
        format.bytes_per_pixel(),
    )?;
    let acks = AckReceiver::create(&bus)?;
    let mut child = spawn(child)?;

    let mut sequence = 0u64;
    // One round trip; `None` when no ack came within `timeout`. Filling is not timed.
    let round_trip = |sequence: u64, timeout: Duration| -> Result<Option<(f64, f64)>, BusError> {
        let mut frame = publisher.loan(FrameHeader {
            sequence,
            t_ns: sequence,
            ..header
        })?;
        fill_pattern(frame.pixels_mut(), sequence);
        let expected = sample_checksum(frame.pixels());
        let start = Instant::now();
        frame.send()?;
        let Some(ack) = acks.wait_for(sequence, timeout)? else {
            return Ok(None);
        };
        let elapsed_us = start.elapsed().as_secs_f64() * 1e6;
        if ack.checksum != expected {
            return Err(BusError::Hop(format!(
                "frame {sequence}: child saw checksum {:#x}, sent {expected:#x}",
                ack.checksum
            )));
        }
        Ok(Some((elapsed_us, ack.one_way_ns as f64 * 1e-3)))
    };

    // Frames sent before the child subscribed are lost (no history): resend until one is acked.
    let ready_deadline = Instant::now() + READY_TIMEOUT;
    loop {
        child.check_alive()?;
        let answered = round_trip(sequence, Duration::from_millis(50))?.is_some();
        sequence += 1;
        if answered {
            break;
        }
        if Instant::now() >= ready_deadline {
            return Err(BusError::Hop(format!(
                "echo child did not answer on {name:?} within {READY_TIMEOUT:?}"
            )));
        }
    }
    let mut samples = Vec::with_capacity(frames as usize);
    for i in 0..WARMUP_ROUND_TRIPS + frames {
        let Some(us) = round_trip(sequence, ACK_TIMEOUT)? else {
            child.check_alive()?;
            return Err(BusError::Hop(format!(
                "no ack for frame {sequence} on {name:?} within {ACK_TIMEOUT:?}"
            )));
        };
        sequence += 1;
        if i >= WARMUP_ROUND_TRIPS {
            samples.push(us);
        }
    }
    let mut stop = publisher.loan(FrameHeader {
        sequence: STOP_SEQUENCE,
        ..header
    })?;
    fill_pattern(stop.pixels_mut(), 0);
    stop.send()?;
    child.finish()?;
    Ok(samples)
}

// ---------------------------------------------------------------------------------------------
// Unix socket

fn socket_path(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("{name}.sock"))
}

fn io_error(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> BusError {
    let what = what.into();
    move |source| BusError::Io { what, source }
}

fn encode_prefix(header: &FrameHeader, len: usize) -> [u8; PREFIX_BYTES] {
    let mut out = [0u8; PREFIX_BYTES];
    out[0..4].copy_from_slice(&header.width_px.to_le_bytes());
    out[4..8].copy_from_slice(&header.height_px.to_le_bytes());
    out[8..12].copy_from_slice(&header.stride_bytes.to_le_bytes());
    out[12..16].copy_from_slice(&header.format.to_le_bytes());
    out[16..24].copy_from_slice(&header.t_ns.to_le_bytes());
    out[24..32].copy_from_slice(&header.sequence.to_le_bytes());
    out[32..40].copy_from_slice(&(len as u64).to_le_bytes());
    out
}

fn decode_prefix(bytes: &[u8; PREFIX_BYTES]) -> (FrameHeader, u64) {
    let u32_at =
        |i: usize| u32::from_le_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]]);
    let u64_at = |i: usize| {
        let mut b = [0u8; 8];
        b.copy_from_slice(&bytes[i..i + 8]);
        u64::from_le_bytes(b)
    };
    (
        FrameHeader {
            width_px: u32_at(0),
            height_px: u32_at(4),
            stride_bytes: u32_at(8),
            format: u32_at(12),
            t_ns: u64_at(16),
            sequence: u64_at(24),
            // The socket's wire header does not carry it: the socket path is timed by the
            // sender's own clock.
            published_mono_ns: 0,
        },
        u64_at(32),
    )
}

/// `read_exact` on a non-blocking socket, polling: WouldBlock means try again.
fn read_exact_polled(stream: &mut UnixStream, mut buf: &mut [u8]) -> std::io::Result<()> {
    let idle_since = Instant::now();
    while !buf.is_empty() {
        match stream.read(buf) {
            Ok(0) => return Err(ErrorKind::UnexpectedEof.into()),
            Ok(n) => buf = &mut buf[n..],
            Err(e) if e.kind() == ErrorKind::WouldBlock || e.kind() == ErrorKind::Interrupted => {
                if idle_since.elapsed() > IDLE_TIMEOUT {
                    return Err(ErrorKind::TimedOut.into());
                }
                std::hint::spin_loop();
            }
            Err(e) => return Err(e),
        }
    }
    Ok(())
}

fn echo_unix(name: &str, poll: bool) -> Result<(), BusError> {
    let path = socket_path(name);
    let what = format!("echo socket {}", path.display());
    let mut stream = UnixStream::connect(&path).map_err(io_error(format!("connecting {what}")))?;
    stream
        .set_read_timeout(Some(IDLE_TIMEOUT))
        .and_then(|()| stream.set_nonblocking(poll))
        .map_err(io_error(format!("configuring {what}")))?;
    let read_exact = |stream: &mut UnixStream, buf: &mut [u8]| {
        if poll {
            read_exact_polled(stream, buf)
        } else {
            stream.read_exact(buf)
        }
    };
    let mut buf = Vec::new();
    loop {
        let mut prefix = [0u8; PREFIX_BYTES];
        match read_exact(&mut stream, &mut prefix) {
            Ok(()) => {}
            // The parent closed the connection: done.
            Err(e) if e.kind() == ErrorKind::UnexpectedEof => return Ok(()),
            Err(e) => return Err(io_error(format!("reading a frame header from {what}"))(e)),
        }
        let (header, len) = decode_prefix(&prefix);
        let len = usize::try_from(len).unwrap_or(usize::MAX);
        header.validate(len).map_err(|source| BusError::Frame {
            service: what.clone(),
            source,
        })?;
        buf.resize(len, 0);
        read_exact(&mut stream, &mut buf).map_err(io_error(format!(
            "reading frame {} from {what}",
            header.sequence
        )))?;
        // The sender put its CLOCK_MONOTONIC in t_ns just before writing.
        let one_way_ns = crate::monotonic_ns().saturating_sub(header.t_ns);
        if header.sequence == STOP_SEQUENCE {
            return Ok(());
        }
        let mut ack = [0u8; UNIX_ACK_BYTES];
        ack[0..8].copy_from_slice(&header.sequence.to_le_bytes());
        ack[8..16].copy_from_slice(&sample_checksum(&buf).to_le_bytes());
        ack[16..24].copy_from_slice(&one_way_ns.to_le_bytes());
        // `write_all`, but a non-blocking socket may say WouldBlock: try again.
        let mut rest = &ack[..];
        while !rest.is_empty() {
            match stream.write(rest) {
                Ok(n) => rest = &rest[n..],
                Err(e)
                    if e.kind() == ErrorKind::WouldBlock || e.kind() == ErrorKind::Interrupted =>
                {
                    std::hint::spin_loop();
                }
                Err(e) => return Err(io_error(format!("writing the ack to {what}"))(e)),
            }
        }
    }
}

/// Removes the socket file however the measurement ends.
struct SocketFile(PathBuf);

impl Drop for SocketFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// The socket's ack: sequence, checksum, one-way ns.
const UNIX_ACK_BYTES: usize = 24;

fn measure_unix(
    name: &str,
    child: Command,
    header: FrameHeader,
    frame_bytes: usize,
    frames: u32,
) -> Result<Vec<(f64, f64)>, BusError> {
    let path = socket_path(name);
    let what = format!("hop socket {}", path.display());
    let _ = std::fs::remove_file(&path);
    let listener = UnixListener::bind(&path).map_err(io_error(format!("binding {what}")))?;
    let _file = SocketFile(path.clone());
    listener
        .set_nonblocking(true)
        .map_err(io_error(format!("configuring {what}")))?;
    let mut child = spawn(child)?;

    let ready_deadline = Instant::now() + READY_TIMEOUT;
    let mut stream = loop {
        match listener.accept() {
            Ok((stream, _)) => break stream,
            Err(e) if e.kind() == ErrorKind::WouldBlock => {
                child.check_alive()?;
                if Instant::now() >= ready_deadline {
                    return Err(BusError::Hop(format!(
                        "echo child did not connect to {what} within {READY_TIMEOUT:?}"
                    )));
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            Err(e) => return Err(io_error(format!("accepting on {what}"))(e)),
        }
    };
    stream
        .set_nonblocking(false)
        .and_then(|()| stream.set_read_timeout(Some(ACK_TIMEOUT)))
        .map_err(io_error(format!("configuring {what}")))?;

    // Prefix and frame in one buffer, one `write_all`: the fairest socket can do.
    let mut message = vec![0u8; PREFIX_BYTES + frame_bytes];
    let mut samples = Vec::with_capacity(frames as usize);
    for i in 0..WARMUP_ROUND_TRIPS + frames {
        let sequence = u64::from(i);
        fill_pattern(&mut message[PREFIX_BYTES..], sequence);
        let expected = sample_checksum(&message[PREFIX_BYTES..]);
        let frame_header = FrameHeader {
            sequence,
            // The send time, for the child's one-way figure (iceoryx2 stamps it at send too).
            t_ns: crate::monotonic_ns(),
            ..header
        };
        message[..PREFIX_BYTES].copy_from_slice(&encode_prefix(&frame_header, frame_bytes));

        let start = Instant::now();
        stream
            .write_all(&message)
            .map_err(io_error(format!("writing frame {sequence} to {what}")))?;
        let mut ack = [0u8; UNIX_ACK_BYTES];
        if let Err(e) = stream.read_exact(&mut ack) {
            child.check_alive()?;
            return Err(io_error(format!(
                "reading the ack of frame {sequence} from {what}"
            ))(e));
        }
        let elapsed_us = start.elapsed().as_secs_f64() * 1e6;

        let mut word = [0u8; 8];
        word.copy_from_slice(&ack[0..8]);
        let acked = u64::from_le_bytes(word);
        word.copy_from_slice(&ack[8..16]);
        let checksum = u64::from_le_bytes(word);
        word.copy_from_slice(&ack[16..24]);
        let one_way_us = u64::from_le_bytes(word) as f64 * 1e-3;
        if acked != sequence || checksum != expected {
            return Err(BusError::Hop(format!(
                "frame {sequence}: ack for {acked} with checksum {checksum:#x}, expected {expected:#x}"
            )));
        }
        if i >= WARMUP_ROUND_TRIPS {
            samples.push((elapsed_us, one_way_us));
        }
    }
    let stop = FrameHeader {
        sequence: STOP_SEQUENCE,
        ..header
    };
    message[..PREFIX_BYTES].copy_from_slice(&encode_prefix(&stop, frame_bytes));
    stream
        .write_all(&message)
        .map_err(io_error(format!("writing the stop frame to {what}")))?;
    drop(stream);
    child.finish()?;
    Ok(samples)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prefix_round_trips() {
        let h = FrameHeader {
            width_px: 640,
            height_px: 480,
            stride_bytes: 1920,
            format: PixelFormat::Rgb8 as u32,
            t_ns: 0x0102_0304_0506_0708,
            sequence: u64::MAX - 3,
            published_mono_ns: 0,
        };
        assert_eq!(decode_prefix(&encode_prefix(&h, 921_600)), (h, 921_600));
    }

    #[test]
    fn checksum_sees_start_middle_end_and_length() {
        let mut a = vec![0u8; 1000];
        fill_pattern(&mut a, 3);
        let base = sample_checksum(&a);
        for i in [0, 7, 500, 507, 992, 999] {
            let mut b = a.clone();
            b[i] ^= 1;
            assert_ne!(sample_checksum(&b), base, "byte {i}");
        }
        assert_ne!(sample_checksum(&a[..999]), base);
        // Tiny inputs do not panic.
        assert_ne!(sample_checksum(&[]), sample_checksum(&[1]));
    }

    #[test]
    fn percentiles_are_nearest_rank() {
        let h = FrameHeader::packed(2, 2, PixelFormat::Gray8, 0, 0);
        let samples: Vec<(f64, f64)> = (1..=100)
            .rev()
            .map(|i| (f64::from(i), f64::from(i) / 10.0))
            .collect();
        let s = HopStats::from_samples(Transport::UnixSocket, &h, PixelFormat::Gray8, 4, samples)
            .unwrap();
        assert_eq!(s.median_us, 50.0);
        assert_eq!(s.p95_us, 95.0);
        assert_eq!(s.mean_us, 50.5);
        assert_eq!((s.min_us, s.max_us, s.frames), (1.0, 100.0, 100));
        assert_eq!((s.one_way_median_us, s.one_way_p95_us), (5.0, 9.5));
        assert!(
            HopStats::from_samples(Transport::Iceoryx2, &h, PixelFormat::Gray8, 4, vec![]).is_err()
        );
    }

    #[test]
    fn transport_names_parse_back() {
        for t in [Transport::Iceoryx2, Transport::UnixSocket] {
            assert_eq!(t.as_str().parse::<Transport>().unwrap(), t);
        }
        assert!("carrier-pigeon".parse::<Transport>().is_err());
    }
}
