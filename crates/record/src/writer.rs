//! The recorder: callers on the control loop hand messages to a writer thread, which encodes,
//! compresses and writes them.
//!
//! One unbounded channel carries everything, in call order. Camera frames go in chunks of
//! their own: the writer thread writes them straight into the open chunk and holds everything
//! else back (at most `flush_interval_s`, or `chunk_size_bytes` of it), then closes the frame
//! chunk and writes what it held as a chunk of its own. A reader of the numbers then skips
//! the frames' chunks, by the message index records after each chunk, without decompressing
//! them; per channel the file's order is the call order, and a killed writer still loses only
//! what `flush_interval_s` allows.
//!
//! Camera frames are the only large items: at most `queue_capacity` of them may be in
//! the channel at once (an atomic counter), and a frame that finds it full is dropped and
//! counted. Control messages (JSON, annotations, poses, scene) are never dropped and never
//! block; they are small (≈ 1 kB), so a writer that falls behind grows the queue by a few kB
//! a second, not by frames.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use foxglove::messages::{
    CompressedImage, FrameTransforms, ImageAnnotations, RawImage, SceneUpdate,
};
use msgs::{CameraModel, PixelFormat};
use serde::Serialize;

use crate::foxglove_msgs::{self, TrackedBox};
use crate::image_codec;
use crate::{
    ImageEncoding, METADATA_RUN, METADATA_SUMMARY, RecordConfig, RecordError, SUMMARY_KEY, topics,
};

/// Counters of a recorder, readable at any time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RecordStats {
    /// Messages written to the file (all topics, images included; messages other than frames
    /// count once the writer thread writes their chunk, within `flush_interval_s`).
    pub messages: u64,
    /// Camera frames written.
    pub images_written: u64,
    /// Camera frames dropped because `queue_capacity` frames were already waiting (or the
    /// writer had stopped).
    pub images_dropped: u64,
    /// Camera frames left out by `image_every_n`.
    pub images_skipped: u64,
    /// Camera frames refused as malformed (sizes that do not add up, encoder errors).
    pub images_rejected: u64,
    /// Payload bytes of the messages written, before chunk compression.
    pub message_bytes: u64,
    /// Bytes in the file so far (reaches the file at each flush).
    pub file_bytes: u64,
    /// Time the writer thread spent working (encoding, compressing, writing) rather than
    /// waiting, ns.
    pub writer_busy_ns: u64,
}

#[derive(Debug, Default)]
struct Shared {
    messages: AtomicU64,
    images_written: AtomicU64,
    images_dropped: AtomicU64,
    images_skipped: AtomicU64,
    images_rejected: AtomicU64,
    message_bytes: AtomicU64,
    file_bytes: Arc<AtomicU64>,
    writer_busy_ns: AtomicU64,
    /// Camera frames sent to the writer and not yet written.
    images_in_flight: AtomicUsize,
    failed: AtomicBool,
    first_error: Mutex<Option<String>>,
}

impl Shared {
    fn stats(&self) -> RecordStats {
        RecordStats {
            messages: self.messages.load(Ordering::Relaxed),
            images_written: self.images_written.load(Ordering::Relaxed),
            images_dropped: self.images_dropped.load(Ordering::Relaxed),
            images_skipped: self.images_skipped.load(Ordering::Relaxed),
            images_rejected: self.images_rejected.load(Ordering::Relaxed),
            message_bytes: self.message_bytes.load(Ordering::Relaxed),
            file_bytes: self.file_bytes.load(Ordering::Relaxed),
            writer_busy_ns: self.writer_busy_ns.load(Ordering::Relaxed),
        }
    }

    fn first_error(&self) -> Option<String> {
        self.first_error
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }

    fn fail(&self, reason: String) {
        let mut first = self
            .first_error
            .lock()
            .unwrap_or_else(PoisonError::into_inner);
        if first.is_none() {
            tracing::error!("recorder stopped writing: {reason}");
            *first = Some(reason);
        }
        self.failed.store(true, Ordering::Release);
    }
}

/// A topic the caller side has registered with the writer thread.
#[derive(Debug)]
struct Topic {
    id: u16,
    schema_name: String,
    /// Frames offered on this topic (for `image_every_n`).
    frames_offered: u64,
}

/// A schema: name, encoding, data.
type SchemaParts = (String, String, Vec<u8>);

#[derive(Debug)]
enum Job {
    AddChannel {
        id: u16,
        topic: String,
        schema: SchemaParts,
        message_encoding: &'static str,
        /// A camera frame channel (its messages go in the frame chunks).
        frames: bool,
    },
    Message {
        id: u16,
        t_ns: u64,
        body: Body,
    },
    Metadata {
        name: String,
        entries: BTreeMap<String, String>,
    },
}

#[derive(Debug)]
enum Body {
    /// Already encoded (JSON).
    Encoded(Vec<u8>),
    /// A tightly packed frame, encoded in the writer thread.
    Image {
        frame_id: String,
        width_px: u32,
        height_px: u32,
        format: PixelFormat,
        data: Vec<u8>,
    },
    Annotations {
        detected_quad_px: Option<[[f64; 2]; 4]>,
        tracked: Option<TrackedBox>,
    },
    Pose {
        position_ned_m: [f64; 3],
        body_to_ned: [[f64; 3]; 3],
    },
    Scene {
        pad_centre_ned_m: [f64; 2],
        pad_yaw_rad: f64,
        pad_side_m: f64,
        camera: CameraModel,
    },
}

/// Writes one run's MCAP file from any thread without blocking it.
///
/// Every method takes `&self` and returns at once: the work happens in a writer thread. Call
/// [`Recorder::finish`] at the end (also after SIGINT/SIGTERM): it writes the summary section
/// and reports errors. Dropping an unfinished recorder finishes it too, but can only log
/// errors.
#[derive(Debug)]
pub struct Recorder {
    path: PathBuf,
    config: RecordConfig,
    tx: Option<mpsc::Sender<Job>>,
    thread: Option<JoinHandle<()>>,
    shared: Arc<Shared>,
    topics: Mutex<HashMap<String, Topic>>,
    /// Wait for room in the queue instead of dropping a frame ([`Recorder::wait_when_full`]).
    wait_when_full: bool,
}

/// A `File` that counts the bytes it has written.
#[derive(Debug)]
struct CountingFile {
    file: File,
    written: Arc<AtomicU64>,
}

impl Write for CountingFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.file.write(buf)?;
        self.written.fetch_add(n as u64, Ordering::Relaxed);
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.file.flush()
    }
}

impl Seek for CountingFile {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.file.seek(pos)
    }
}

type McapWriter = mcap::Writer<BufWriter<CountingFile>>;

impl Recorder {
    /// Creates the file, writes the header and the [`METADATA_RUN`] record (`metadata`: see
    /// [`crate::metadata_keys`]) and flushes them, then starts the writer thread.
    pub fn create(
        path: &Path,
        config: &RecordConfig,
        metadata: &BTreeMap<String, String>,
    ) -> Result<Recorder, RecordError> {
        Self::create_inner(path, config, metadata, None)
    }

    /// Like [`Recorder::create`], and also sends every message to a live Foxglove server.
    #[cfg(feature = "live")]
    pub fn with_live(
        path: &Path,
        config: &RecordConfig,
        metadata: &BTreeMap<String, String>,
        live: &crate::LiveServer,
    ) -> Result<Recorder, RecordError> {
        Self::create_inner(path, config, metadata, Some(live.context()))
    }

    fn create_inner(
        path: &Path,
        config: &RecordConfig,
        metadata: &BTreeMap<String, String>,
        live: Option<LiveContext>,
    ) -> Result<Recorder, RecordError> {
        config.validate()?;
        let io_error = |source| RecordError::Io {
            path: path.to_path_buf(),
            source,
        };
        let mcap_error = |source| RecordError::Mcap {
            path: path.to_path_buf(),
            source,
        };
        let file = File::create(path).map_err(io_error)?;
        let shared = Arc::new(Shared::default());
        let sink = BufWriter::with_capacity(
            256 << 10,
            CountingFile {
                file,
                written: shared.file_bytes.clone(),
            },
        );
        let options = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(config.chunk_size_bytes))
            // Chunks are assembled in memory and written whole, so the file never holds a
            // half-written chunk after a flush.
            .disable_seeking(true)
            // Compress in the writer thread itself: no zstd worker pool beside the pipeline.
            .compression_threads(0)
            .library(concat!("touchdown-record ", env!("CARGO_PKG_VERSION")));
        let mut writer = options.create(sink).map_err(mcap_error)?;
        writer
            .write_metadata(&mcap::records::Metadata {
                name: METADATA_RUN.to_string(),
                metadata: metadata.clone(),
            })
            .map_err(mcap_error)?;
        writer.flush().map_err(mcap_error)?;

        let (tx, rx) = mpsc::channel();
        let mut state = WriterThread {
            path: path.to_path_buf(),
            writer: Some(writer),
            channels: Vec::new(),
            camera: None,
            image_encoding: config.image_encoding,
            pending: Vec::new(),
            pending_bytes: 0,
            chunk_size_bytes: config.chunk_size_bytes,
            flush_interval: Duration::from_secs_f64(config.flush_interval_s),
            unflushed_since: None,
            shared: shared.clone(),
            live,
        };
        let thread = std::thread::Builder::new()
            .name("record-writer".into())
            .spawn(move || state.run(rx))
            .map_err(io_error)?;
        Ok(Recorder {
            path: path.to_path_buf(),
            config: config.clone(),
            tx: Some(tx),
            thread: Some(thread),
            shared,
            topics: Mutex::new(HashMap::new()),
            wait_when_full: false,
        })
    }

    /// A run that is not tied to the clock (the lockstep simulator) can afford to wait for the
    /// writer, and its replay needs every frame: with `true`, [`Recorder::image`] waits for room
    /// in the queue instead of dropping the frame. A real-time loop leaves it off.
    pub fn wait_when_full(&mut self, wait: bool) {
        self.wait_when_full = wait;
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The error to return when the writer thread has stopped, if it has.
    fn failure(&self) -> Option<RecordError> {
        if !self.shared.failed.load(Ordering::Acquire) {
            return None;
        }
        Some(RecordError::WriterFailed {
            path: self.path.clone(),
            reason: self.shared.first_error().unwrap_or_default(),
        })
    }

    fn send(&self, job: Job) -> Result<(), RecordError> {
        let tx = self
            .tx
            .as_ref()
            .ok_or_else(|| RecordError::WriterPanicked {
                path: self.path.clone(),
            })?;
        tx.send(job).map_err(|_| {
            self.failure()
                .unwrap_or_else(|| RecordError::WriterPanicked {
                    path: self.path.clone(),
                })
        })
    }

    /// Finds or creates the channel for `topic`; returns its id and how many frames were
    /// offered on it before this call (counting this one when `count_frame`).
    fn channel(
        &self,
        topic: &str,
        schema_name: &str,
        schema: impl FnOnce() -> SchemaParts,
        message_encoding: &'static str,
        count_frame: bool,
    ) -> Result<(u16, u64), RecordError> {
        let mut topics = self.topics.lock().unwrap_or_else(PoisonError::into_inner);
        if let Some(entry) = topics.get_mut(topic) {
            if entry.schema_name != schema_name {
                return Err(RecordError::TopicTypeMismatch {
                    topic: topic.to_string(),
                    registered: entry.schema_name.clone(),
                    given: schema_name.to_string(),
                });
            }
            let offered = entry.frames_offered;
            entry.frames_offered += u64::from(count_frame);
            return Ok((entry.id, offered));
        }
        let id = u16::try_from(topics.len()).map_err(|_| RecordError::TopicTypeMismatch {
            topic: topic.to_string(),
            registered: "(no room: 65536 topics already)".into(),
            given: schema_name.to_string(),
        })?;
        self.send(Job::AddChannel {
            id,
            topic: topic.to_string(),
            schema: schema(),
            message_encoding,
            // Only frames are counted against image_every_n.
            frames: count_frame,
        })?;
        topics.insert(
            topic.to_string(),
            Topic {
                id,
                schema_name: schema_name.to_string(),
                frames_offered: u64::from(count_frame),
            },
        );
        Ok((id, 0))
    }

    fn foxglove_channel<M: foxglove::Encode>(
        &self,
        topic: &str,
        count_frame: bool,
    ) -> Result<(u16, u64), RecordError> {
        let (name, encoding, data) = foxglove_msgs::schema_of::<M>();
        let schema_name = name.clone();
        self.channel(
            topic,
            &schema_name,
            move || (name, encoding, data),
            "protobuf",
            count_frame,
        )
    }

    /// Offers a camera frame; returns whether it was queued. `false`: left out by
    /// `image_every_n` (counted as skipped), the queue already held `queue_capacity` frames or
    /// the writer has stopped (dropped), or the sizes do not add up (rejected, logged). Never
    /// blocks (unless told to [`Recorder::wait_when_full`]); frames that are kept are copied
    /// (tightly packed) before it returns.
    #[allow(clippy::too_many_arguments)]
    pub fn image(
        &self,
        topic: &str,
        t_ns: u64,
        frame_id: &str,
        width_px: u32,
        height_px: u32,
        stride_bytes: u32,
        format: PixelFormat,
        data: &[u8],
    ) -> bool {
        let counters = &self.shared;
        if self.shared.failed.load(Ordering::Acquire) {
            counters.images_dropped.fetch_add(1, Ordering::Relaxed);
            return false;
        }
        let registered = match self.config.image_encoding {
            ImageEncoding::Raw => self.foxglove_channel::<RawImage>(topic, true),
            ImageEncoding::Png | ImageEncoding::Jpeg { .. } => {
                self.foxglove_channel::<CompressedImage>(topic, true)
            }
        };
        let (id, offered) = match registered {
            Ok(ok) => ok,
            Err(e) => {
                counters.images_rejected.fetch_add(1, Ordering::Relaxed);
                tracing::warn!("image on {topic} refused: {e}");
                return false;
            }
        };
        if offered % u64::from(self.config.image_every_n) != 0 {
            counters.images_skipped.fetch_add(1, Ordering::Relaxed);
            return false;
        }
        let capacity = self.config.queue_capacity;
        loop {
            let reserved = counters
                .images_in_flight
                .fetch_update(Ordering::AcqRel, Ordering::Acquire, |n| {
                    (n < capacity).then_some(n + 1)
                })
                .is_ok();
            if reserved {
                break;
            }
            if !self.wait_when_full || counters.failed.load(Ordering::Acquire) {
                counters.images_dropped.fetch_add(1, Ordering::Relaxed);
                return false;
            }
            std::thread::sleep(std::time::Duration::from_micros(200));
        }
        let data = match image_codec::tight_copy(width_px, height_px, stride_bytes, format, data) {
            Ok(data) => data,
            Err(reason) => {
                counters.images_in_flight.fetch_sub(1, Ordering::AcqRel);
                counters.images_rejected.fetch_add(1, Ordering::Relaxed);
                tracing::warn!("image on {topic} at {t_ns} ns refused: {reason}");
                return false;
            }
        };
        let job = Job::Message {
            id,
            t_ns,
            body: Body::Image {
                frame_id: frame_id.to_string(),
                width_px,
                height_px,
                format,
                data,
            },
        };
        if self.send(job).is_err() {
            counters.images_in_flight.fetch_sub(1, Ordering::AcqRel);
            counters.images_dropped.fetch_add(1, Ordering::Relaxed);
            return false;
        }
        true
    }

    /// Logs a message as JSON on `topic`, with the JSON Schema of `T` (draft 2020-12, all
    /// subschemas inlined) on the channel. Never dropped and never blocks: control messages
    /// travel on the unbounded lane. Errors: `T` does not serialise, the topic already carries
    /// another type, or the writer has stopped after an error.
    ///
    /// JSON has no NaN or infinity: serde_json writes a non-finite float as `null`, which
    /// neither the schema nor `Log::json` accepts as a number.
    pub fn json<T: Serialize + schemars::JsonSchema>(
        &self,
        topic: &str,
        t_ns: u64,
        message: &T,
    ) -> Result<(), RecordError> {
        if let Some(error) = self.failure() {
            return Err(error);
        }
        let data = serde_json::to_vec(message).map_err(|source| RecordError::Serialize {
            topic: topic.to_string(),
            source,
        })?;
        let schema_name = format!("touchdown.{}", T::schema_name());
        let (id, _) = self.channel(
            topic,
            &schema_name,
            || {
                let schema = json_schema_of::<T>();
                (schema_name.clone(), "jsonschema".to_string(), schema)
            },
            "json",
            false,
        )?;
        self.send(Job::Message {
            id,
            t_ns,
            body: Body::Encoded(data),
        })
    }

    fn control(
        &self,
        topic: &str,
        channel: Result<(u16, u64), RecordError>,
        t_ns: u64,
        body: Body,
    ) {
        let sent = channel.and_then(|(id, _)| self.send(Job::Message { id, t_ns, body }));
        if let Err(e) = sent {
            tracing::warn!("{topic} at {t_ns} ns not logged: {e}");
        }
    }

    /// Logs `foxglove.ImageAnnotations` on `topic`: the detected quad (corners TL, TR, BR, BL)
    /// in green, the tracked box and its centre in orange. Either may be absent.
    pub fn annotations(
        &self,
        topic: &str,
        t_ns: u64,
        detected_quad_px: Option<[[f64; 2]; 4]>,
        tracked: Option<TrackedBox>,
    ) {
        let channel = self.foxglove_channel::<ImageAnnotations>(topic, false);
        self.control(
            topic,
            channel,
            t_ns,
            Body::Annotations {
                detected_quad_px,
                tracked,
            },
        );
    }

    /// Logs the vehicle's pose on [`topics::TF`]: map → world (fixed), world → body
    /// (`position_ned_m`, `body_to_ned` row major) and, once [`Recorder::scene`] has named the
    /// camera, body → camera.
    pub fn vehicle_pose(&self, t_ns: u64, position_ned_m: [f64; 3], body_to_ned: [[f64; 3]; 3]) {
        let channel = self.foxglove_channel::<FrameTransforms>(topics::TF, false);
        self.control(
            topics::TF,
            channel,
            t_ns,
            Body::Pose {
                position_ned_m,
                body_to_ned,
            },
        );
    }

    /// Logs the 3D scene on [`topics::SCENE`] (pad, vehicle, camera frustum; entities persist,
    /// so once per run plus on change is enough) and the fixed transforms on [`topics::TF`].
    /// `pad_yaw_rad`: the pad's x axis from north, about down.
    pub fn scene(
        &self,
        t_ns: u64,
        pad_centre_ned_m: [f64; 2],
        pad_yaw_rad: f64,
        pad_side_m: f64,
        camera: &CameraModel,
    ) {
        // The TF channel first so that the writer can emit body → camera with the scene.
        if let Err(e) = self.foxglove_channel::<FrameTransforms>(topics::TF, false) {
            tracing::warn!("{} not logged: {e}", topics::TF);
        }
        let channel = self.foxglove_channel::<SceneUpdate>(topics::SCENE, false);
        let body = Body::Scene {
            pad_centre_ned_m,
            pad_yaw_rad,
            pad_side_m,
            camera: *camera,
        };
        self.control(topics::SCENE, channel, t_ns, body);
    }

    /// Writes `summary` as JSON in a [`METADATA_SUMMARY`] metadata record (key
    /// [`SUMMARY_KEY`]). Call it once, at the end, before [`Recorder::finish`].
    pub fn attach_summary<T: Serialize>(&self, summary: &T) -> Result<(), RecordError> {
        if let Some(error) = self.failure() {
            return Err(error);
        }
        let text = serde_json::to_string(summary).map_err(|source| RecordError::Serialize {
            topic: METADATA_SUMMARY.to_string(),
            source,
        })?;
        self.send(Job::Metadata {
            name: METADATA_SUMMARY.to_string(),
            entries: BTreeMap::from([(SUMMARY_KEY.to_string(), text)]),
        })
    }

    /// Counters so far.
    pub fn stats(&self) -> RecordStats {
        self.shared.stats()
    }

    /// Writes what is queued, the summary section and the footer, syncs the file and stops the
    /// writer thread. Safe to call from the main thread after a signal has set a flag.
    pub fn finish(mut self) -> Result<RecordStats, RecordError> {
        self.finish_inner()?;
        Ok(self.shared.stats())
    }

    fn finish_inner(&mut self) -> Result<(), RecordError> {
        // Closing the channel tells the writer thread to finish once the queue is drained.
        drop(self.tx.take());
        let Some(thread) = self.thread.take() else {
            return Ok(());
        };
        if thread.join().is_err() {
            return Err(RecordError::WriterPanicked {
                path: self.path.clone(),
            });
        }
        match self.failure() {
            Some(error) => Err(error),
            None => Ok(()),
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        if self.thread.is_some() {
            tracing::warn!(
                "{}: recorder dropped without finish(); finishing now",
                self.path.display()
            );
            if let Err(e) = self.finish_inner() {
                tracing::error!("{}: finishing the log failed: {e}", self.path.display());
            }
        }
    }
}

/// An error with its causes, "outer: inner: …": the MCAP writer's I/O error says only "I/O
/// error from writing", and the OS's reason ("No space left on device (os error 28)") is its
/// source.
pub(crate) fn error_chain(error: &dyn std::error::Error) -> String {
    let mut text = error.to_string();
    let mut source = error.source();
    while let Some(cause) = source {
        let more = cause.to_string();
        if !text.contains(&more) {
            text.push_str(": ");
            text.push_str(&more);
        }
        source = cause.source();
    }
    text
}

/// The JSON Schema of `T` as the channels carry it.
pub(crate) fn json_schema_of<T: schemars::JsonSchema>() -> Vec<u8> {
    let generator = schemars::generate::SchemaSettings::draft2020_12()
        .for_serialize()
        // Inline everything: Foxglove's schema reader handles plain nested objects best.
        .with(|settings| settings.inline_subschemas = true)
        .into_generator();
    let schema = generator.into_root_schema_for::<T>();
    // A schemars Schema is a JSON value: serialising it cannot fail.
    serde_json::to_vec(&schema).unwrap_or_default()
}

#[cfg(feature = "live")]
type LiveContext = Arc<foxglove::Context>;
#[cfg(not(feature = "live"))]
type LiveContext = std::convert::Infallible;

/// A channel as the writer thread knows it.
#[derive(Debug)]
struct ChannelSlot {
    /// Its id in the file, once its channel record is written (see [`Pending::Channel`]).
    mcap_id: Option<u16>,
    topic: String,
    sequence: u32,
    #[cfg(feature = "live")]
    live: Option<Arc<foxglove::RawChannel>>,
}

/// Something other than a camera frame, held back to be written in a chunk without frames.
#[derive(Debug)]
enum Pending {
    /// A channel's schema and channel records (caller-side id).
    Channel {
        id: u16,
        schema: SchemaParts,
        message_encoding: &'static str,
    },
    Message {
        id: u16,
        header: mcap::records::MessageHeader,
        data: Vec<u8>,
    },
}

struct WriterThread {
    path: PathBuf,
    /// None once finished (or after a failed finish). Its open chunk, if any, holds only
    /// camera frames: everything else waits in `pending`.
    writer: Option<McapWriter>,
    /// Non-frame records in call order, for the next chunk without frames.
    pending: Vec<Pending>,
    /// Payload bytes in `pending`.
    pending_bytes: u64,
    /// `RecordConfig::chunk_size_bytes`: `pending` is written once it holds this much.
    chunk_size_bytes: u64,
    /// Indexed by the caller side's channel id.
    channels: Vec<Option<ChannelSlot>>,
    /// The camera named by the last scene, for body → camera.
    camera: Option<CameraModel>,
    image_encoding: ImageEncoding,
    flush_interval: Duration,
    /// When the oldest data not yet flushed was written.
    unflushed_since: Option<Instant>,
    shared: Arc<Shared>,
    #[cfg_attr(not(feature = "live"), allow(dead_code))]
    live: Option<LiveContext>,
}

impl WriterThread {
    fn run(&mut self, rx: mpsc::Receiver<Job>) {
        loop {
            let job = match self.unflushed_since {
                None => rx.recv().map_err(|_| RecvTimeoutError::Disconnected),
                Some(since) => rx.recv_timeout(
                    (since + self.flush_interval).saturating_duration_since(Instant::now()),
                ),
            };
            let started = Instant::now();
            match job {
                Ok(job) => self.handle(job),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => break,
            }
            if let Some(since) = self.unflushed_since
                && since.elapsed() >= self.flush_interval
            {
                self.flush();
            }
            self.busy(started);
        }
        let started = Instant::now();
        self.finish();
        self.busy(started);
    }

    fn busy(&self, started: Instant) {
        let ns = u64::try_from(started.elapsed().as_nanos()).unwrap_or(u64::MAX);
        self.shared.writer_busy_ns.fetch_add(ns, Ordering::Relaxed);
    }

    fn fail(&mut self, what: &str, error: &dyn std::error::Error) {
        self.shared.fail(format!(
            "{}: {what}: {}",
            self.path.display(),
            error_chain(error)
        ));
    }

    fn writer(&mut self) -> Option<&mut McapWriter> {
        if self.shared.failed.load(Ordering::Acquire) {
            return None;
        }
        self.writer.as_mut()
    }

    fn handle(&mut self, job: Job) {
        match job {
            Job::AddChannel {
                id,
                topic,
                schema,
                message_encoding,
                frames,
            } => {
                self.add_channel(id, topic, schema, message_encoding);
                // A frame channel's record must precede its frames and stay out of the frame
                // chunks (a reader that skips those must still see it): write it now.
                if frames {
                    self.write_pending();
                }
            }
            Job::Message { id, t_ns, body } => {
                let is_image = matches!(body, Body::Image { .. });
                self.message(id, t_ns, body);
                if is_image {
                    self.shared.images_in_flight.fetch_sub(1, Ordering::AcqRel);
                }
            }
            Job::Metadata { name, entries } => {
                // What came before the metadata goes before it in the file.
                self.write_pending();
                let Some(writer) = self.writer() else { return };
                if let Err(e) = writer.write_metadata(&mcap::records::Metadata {
                    name,
                    metadata: entries,
                }) {
                    self.fail("writing metadata", &e);
                }
                self.mark_unflushed();
            }
        }
    }

    /// Registers a channel; its records are written with the next chunk without frames.
    fn add_channel(
        &mut self,
        id: u16,
        topic: String,
        (name, encoding, data): SchemaParts,
        message_encoding: &'static str,
    ) {
        if self.writer().is_none() {
            return;
        }
        #[cfg(feature = "live")]
        let live = self.live.as_ref().and_then(|context| {
            foxglove::ChannelBuilder::new(&topic)
                .context(context)
                .message_encoding(message_encoding)
                // The file's copy waits in `pending`: the live channel gets its own.
                .schema(foxglove::Schema::new(
                    name.clone(),
                    encoding.clone(),
                    data.clone(),
                ))
                .build_raw()
                .inspect_err(|e| tracing::warn!("live channel {topic}: {e}"))
                .ok()
        });
        self.pending.push(Pending::Channel {
            id,
            schema: (name, encoding, data),
            message_encoding,
        });
        let slot = ChannelSlot {
            mcap_id: None,
            topic,
            sequence: 0,
            #[cfg(feature = "live")]
            live,
        };
        let index = usize::from(id);
        if self.channels.len() <= index {
            self.channels.resize_with(index + 1, || None);
        }
        self.channels[index] = Some(slot);
        self.mark_unflushed();
    }

    /// Encodes a message body to (bytes, is an image).
    fn encode(&mut self, t_ns: u64, body: Body) -> Result<(Vec<u8>, bool), String> {
        Ok(match body {
            Body::Encoded(data) => (data, false),
            Body::Image {
                frame_id,
                width_px,
                height_px,
                format,
                data,
            } => {
                let message = match self.image_encoding {
                    ImageEncoding::Raw => {
                        let step = width_px * format.bytes_per_pixel() as u32;
                        let encoding = image_codec::raw_encoding_name(format);
                        let image = foxglove_msgs::raw_image(
                            t_ns, &frame_id, width_px, height_px, encoding, step, data,
                        );
                        foxglove_msgs::encode(&image)?
                    }
                    ImageEncoding::Png => {
                        let png = image_codec::encode_png(width_px, height_px, format, data)?;
                        foxglove_msgs::encode(&foxglove_msgs::compressed_image(
                            t_ns, &frame_id, "png", png,
                        ))?
                    }
                    ImageEncoding::Jpeg { quality } => {
                        let jpeg =
                            image_codec::encode_jpeg(width_px, height_px, format, &data, quality)?;
                        foxglove_msgs::encode(&foxglove_msgs::compressed_image(
                            t_ns, &frame_id, "jpeg", jpeg,
                        ))?
                    }
                };
                (message, true)
            }
            Body::Annotations {
                detected_quad_px,
                tracked,
            } => (
                foxglove_msgs::encode(&foxglove_msgs::annotations(
                    t_ns,
                    detected_quad_px,
                    tracked,
                ))?,
                false,
            ),
            Body::Pose {
                position_ned_m,
                body_to_ned,
            } => {
                let transforms = foxglove_msgs::transforms(
                    t_ns,
                    Some((position_ned_m, body_to_ned)),
                    self.camera.as_ref(),
                );
                (foxglove_msgs::encode(&transforms)?, false)
            }
            Body::Scene {
                pad_centre_ned_m,
                pad_yaw_rad,
                pad_side_m,
                camera,
            } => {
                self.camera = Some(camera);
                (
                    foxglove_msgs::encode(&foxglove_msgs::scene(
                        t_ns,
                        pad_centre_ned_m,
                        pad_yaw_rad,
                        pad_side_m,
                        &camera,
                    ))?,
                    false,
                )
            }
        })
    }

    fn message(&mut self, id: u16, t_ns: u64, body: Body) {
        if self.writer().is_none() {
            return;
        }
        let is_scene = matches!(body, Body::Scene { .. });
        let (data, is_image) = match self.encode(t_ns, body) {
            Ok(encoded) => encoded,
            Err(reason) => {
                let topic = self.topic_name(id);
                tracing::warn!("{topic} at {t_ns} ns not written: {reason}");
                self.shared.images_rejected.fetch_add(1, Ordering::Relaxed);
                return;
            }
        };
        self.write(id, t_ns, data, is_image);
        if is_image {
            self.shared.images_written.fetch_add(1, Ordering::Relaxed);
        }
        if is_scene {
            // The fixed transforms go with the scene, so the frustum has a frame before the
            // first pose arrives.
            let tf = self.channel_index(topics::TF);
            if let Some(tf_id) = tf {
                match foxglove_msgs::encode(&foxglove_msgs::transforms(
                    t_ns,
                    None,
                    self.camera.as_ref(),
                )) {
                    Ok(data) => self.write(tf_id, t_ns, data, false),
                    Err(reason) => {
                        tracing::warn!("{} at {t_ns} ns not written: {reason}", topics::TF)
                    }
                }
            }
        }
    }

    fn topic_name(&self, id: u16) -> String {
        self.channels
            .get(usize::from(id))
            .and_then(Option::as_ref)
            .map_or_else(|| format!("channel {id}"), |slot| slot.topic.clone())
    }

    fn channel_index(&self, topic: &str) -> Option<u16> {
        self.channels
            .iter()
            .position(|slot| slot.as_ref().is_some_and(|s| s.topic == topic))
            .and_then(|i| u16::try_from(i).ok())
    }

    /// Writes a message: a camera frame (`frame`) into the open frame chunk, anything else
    /// into `pending`, for the next chunk without frames.
    fn write(&mut self, id: u16, t_ns: u64, data: Vec<u8>, frame: bool) {
        let Some(slot) = self
            .channels
            .get_mut(usize::from(id))
            .and_then(Option::as_mut)
        else {
            // The channel's AddChannel failed, and that failure stopped the writer already.
            return;
        };
        let header = mcap::records::MessageHeader {
            channel_id: slot.mcap_id.unwrap_or_default(),
            sequence: slot.sequence,
            log_time: t_ns,
            publish_time: t_ns,
        };
        slot.sequence = slot.sequence.wrapping_add(1);
        // The live view gets it now, even if the file gets it with the next chunk.
        #[cfg(feature = "live")]
        if let Some(live) = &slot.live {
            live.log_with_meta(
                &data,
                foxglove::PartialMetadata {
                    log_time: Some(t_ns),
                },
            );
        }
        let (topic, known) = (slot.topic.clone(), slot.mcap_id.is_some());
        self.mark_unflushed();
        if !frame {
            self.pending_bytes += data.len() as u64;
            self.pending.push(Pending::Message { id, header, data });
            if self.pending_bytes >= self.chunk_size_bytes {
                self.write_pending();
            }
            return;
        }
        if !known {
            // A frame channel's record is written as soon as its AddChannel arrives: only a
            // failure there (which stopped the writer) leaves it unknown.
            return;
        }
        let Some(writer) = self.writer() else { return };
        if let Err(e) = writer.write_to_known_channel(&header, &data) {
            return self.fail(&format!("writing a message on {topic}"), &e);
        }
        self.count_written(data.len());
    }

    fn count_written(&self, bytes: usize) {
        self.shared.messages.fetch_add(1, Ordering::Relaxed);
        self.shared
            .message_bytes
            .fetch_add(bytes as u64, Ordering::Relaxed);
    }

    /// Ends the open frame chunk and writes what `pending` holds as chunks of their own (the
    /// MCAP writer splits them at `chunk_size_bytes`), then ends those too. The file is
    /// flushed.
    fn write_pending(&mut self) {
        if self.pending.is_empty() {
            return;
        }
        let pending = std::mem::take(&mut self.pending);
        self.pending_bytes = 0;
        if self.writer().is_none() {
            return;
        }
        // mcap's flush() ends the open chunk: the frames stay on their own.
        if let Some(Err(e)) = self.writer.as_mut().map(McapWriter::flush) {
            return self.fail("flushing", &e);
        }
        for item in pending {
            match item {
                Pending::Channel {
                    id,
                    schema: (name, encoding, data),
                    message_encoding,
                } => {
                    let topic = self.topic_name(id);
                    let Some(writer) = self.writer() else { return };
                    let added = writer
                        .add_schema(&name, &encoding, &data)
                        .and_then(|schema_id| {
                            writer.add_channel(
                                schema_id,
                                &topic,
                                message_encoding,
                                &BTreeMap::new(),
                            )
                        });
                    match added {
                        Ok(mcap_id) => {
                            if let Some(Some(slot)) = self.channels.get_mut(usize::from(id)) {
                                slot.mcap_id = Some(mcap_id);
                            }
                        }
                        Err(e) => return self.fail(&format!("adding channel {topic}"), &e),
                    }
                }
                Pending::Message {
                    id,
                    mut header,
                    data,
                } => {
                    let Some(Some(slot)) = self.channels.get(usize::from(id)) else {
                        continue;
                    };
                    let Some(mcap_id) = slot.mcap_id else {
                        continue;
                    };
                    let topic = slot.topic.clone();
                    header.channel_id = mcap_id;
                    let Some(writer) = self.writer() else { return };
                    if let Err(e) = writer.write_to_known_channel(&header, &data) {
                        return self.fail(&format!("writing a message on {topic}"), &e);
                    }
                    self.count_written(data.len());
                }
            }
        }
        if let Some(Err(e)) = self.writer.as_mut().map(McapWriter::flush) {
            self.fail("flushing", &e);
        }
    }

    fn mark_unflushed(&mut self) {
        self.unflushed_since.get_or_insert_with(Instant::now);
    }

    fn flush(&mut self) {
        self.unflushed_since = None;
        if !self.pending.is_empty() {
            // Ends the frame chunk too, and flushes.
            return self.write_pending();
        }
        let Some(writer) = self.writer() else { return };
        if let Err(e) = writer.flush() {
            self.fail("flushing", &e);
        }
    }

    fn finish(&mut self) {
        self.write_pending();
        let failed = self.shared.failed.load(Ordering::Acquire);
        let Some(mut writer) = self.writer.take() else {
            return;
        };
        if failed {
            // The file keeps what reached it; the summary section would describe data that
            // was not written.
            return;
        }
        if let Err(e) = writer.finish() {
            return self.fail("writing the summary section", &e);
        }
        let counting = match writer.into_inner().into_inner() {
            Ok(counting) => counting,
            Err(e) => return self.fail("flushing the end of the file", e.error()),
        };
        // The file is complete once finish() returns, even if the power goes next.
        if let Err(e) = counting.file.sync_data() {
            self.fail("syncing", &e);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_chain_names_the_os_reason() {
        let io = std::io::Error::from_raw_os_error(28);
        let mcap = mcap::McapError::Io(std::io::Error::from_raw_os_error(28));
        let text = error_chain(&mcap);
        assert!(text.contains(&io.to_string()), "{text}");
        assert!(text.starts_with("I/O error"), "{text}");
    }

    #[test]
    fn recorder_can_be_shared_between_threads() {
        fn shareable<T: Send + Sync>() {}
        shareable::<Recorder>();
    }

    #[test]
    fn json_schemas_are_self_contained_draft_2020_12() {
        let schema: serde_json::Value =
            serde_json::from_slice(&json_schema_of::<msgs::TrackState>()).unwrap();
        assert_eq!(
            schema["$schema"],
            "https://json-schema.org/draft/2020-12/schema"
        );
        assert_eq!(schema["type"], "object");
        // The nested enum is inlined, not referenced.
        assert!(
            schema["properties"]["status"]["oneOf"].is_array(),
            "{schema}"
        );
        assert!(schema.get("$defs").is_none(), "{schema}");
        let required: Vec<&str> = schema["required"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_str().unwrap())
            .collect();
        assert!(
            required.contains(&"nis") && required.contains(&"t_ns"),
            "{required:?}"
        );
    }
}
