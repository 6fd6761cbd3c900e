//! iceoryx2 services of touchdown: camera frames (zero copy) and pipeline messages, named
//! `touchdown/<topic>`.
//!
//! One [`Bus`] per process: [`Bus::open`] creates the iceoryx2 node and first removes what
//! crashed touchdown processes left in shared memory (logged, and kept in
//! [`Bus::cleanup_report`]). From the bus come the ports:
//!
//! - camera frames: [`FramePublisher`] / [`FrameSubscriber`], a `[u8]` payload in shared
//!   memory with a `#[repr(C)]` [`FrameHeader`]. The renderer writes straight into the loaned
//!   sample ([`FramePublisher::publish_with`]) and the subscriber reads the same memory
//!   ([`Frame::pixels`]): no copy on either side.
//! - pipeline messages: [`MessagePublisher`] / [`MessageSubscriber`], any `serde` type as
//!   JSON bytes in a `[u8]` payload. The `msgs` types hold `String`s, `Option`s and tagged
//!   enums, so they cannot be `#[repr(C)]` shared-memory types; they are small (under a
//!   kilobyte) and arrive at frame rate, so encoding them costs microseconds. JSON has no NaN:
//!   a non-finite float does not survive the trip (see [`MessagePublisher`]).
//!
//! # Service configuration
//!
//! All services use safe overflow: a subscriber whose buffer is full loses its oldest sample
//! and the publisher never waits for a reader. Subscribers count what they lost from gaps in
//! the per-publisher sequence numbers ([`FrameSubscriber::dropped_frames`],
//! [`MessageSubscriber::dropped_messages`]). Every publisher also notifies an iceoryx2 event
//! service of the same name, so subscribers can sleep until data arrives
//! (`receive_timeout`) instead of polling.
//!
//! | topic | history | subscriber buffer | why |
//! |---|---|---|---|
//! | [`CAMERA`] | 0 | 2 | a late subscriber takes the next frame; a stale one would be older than its `t_ns` says |
//! | [`OBSERVATIONS`], [`TRACK`] | 0 | 8 | frame-rate data: the next one is at most a frame away |
//! | [`COMMANDS`] | 0 | 8 | a stale command must never be replayed to a newly connected consumer |
//! | [`EVENTS`] | 1 | 16 | rare phase changes: a late subscriber learns the latest one |
//! | anything else | 0 | 8 | |
//!
//! iceoryx2 hands the history to a new subscriber when the publisher next sends or calls
//! `update_connections`: a publisher on a topic with history that sends rarely (events)
//! should call [`MessagePublisher::update_connections`] in its loop.
//!
//! A publisher that restarts (crashed or not) is picked up by running subscribers without
//! any action on their side: its dead predecessor is removed by the next [`Bus::open`].
//!
//! All processes must use this crate (and so the same iceoryx2 version and the same service
//! settings): iceoryx2 refuses to open a service whose settings or types differ. touchdown
//! does not read iceoryx2 config files; it uses iceoryx2's defaults (`/tmp/iceoryx2`, shared
//! memory as `/dev/shm/iox2_*`) so that every process agrees.

#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

mod frame;
pub mod hop;
mod message;

use std::fmt;
use std::sync::Once;
use std::time::Duration;

use iceoryx2::config::Config;
use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;

pub use frame::{
    Frame, FrameError, FrameHeader, FramePublisher, FrameSubscriber, LoanedFrame, PublishError,
    pixel_format_from_code,
};
pub use message::{ENCODING_JSON, MessageHeader, MessagePublisher, MessageSubscriber};

/// The iceoryx2 service flavour every touchdown port uses (inter-process, ports are `Send`).
pub type IpcService = iceoryx2::service::ipc_threadsafe::Service;

/// Namespace of every touchdown service: `touchdown/<topic>`.
pub const NAMESPACE: &str = "touchdown";
/// Camera frames ([`FramePublisher`]).
pub const CAMERA: &str = "camera";
/// Detector output, `msgs::PadObservation`.
pub const OBSERVATIONS: &str = "observations";
/// Tracker output, `msgs::TrackState`.
pub const TRACK: &str = "track";
/// Controller output, `msgs::Command`.
pub const COMMANDS: &str = "commands";
/// Phase changes and failsafes, `msgs::PhaseEvent`.
pub const EVENTS: &str = "events";

/// How long [`Bus::open`] waits for another process that is cleaning up the same dead node.
const CLEANUP_WAIT: Duration = Duration::from_secs(1);

/// What went wrong on the bus. Every variant names the service (or node) involved.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// A node, namespace or topic name that iceoryx2 does not accept.
    #[error("invalid {what} name {name:?}: {reason}")]
    InvalidName {
        what: &'static str,
        name: String,
        reason: String,
    },
    /// The iceoryx2 node could not be created.
    #[error("cannot create iceoryx2 node {node:?}: {source}")]
    Node {
        node: String,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// The service could not be opened or created (wrong type, different settings, ...).
    #[error("cannot open {pattern} service {service:?}: {source}")]
    Service {
        service: String,
        pattern: &'static str,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// A port (publisher, subscriber, notifier, listener) could not be created.
    #[error("cannot create {port} on service {service:?}: {source}")]
    Port {
        service: String,
        port: &'static str,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// No shared memory sample could be loaned for a payload of `len_bytes`.
    #[error("cannot loan a {len_bytes}-byte sample on {service:?}: {source}")]
    Loan {
        service: String,
        len_bytes: usize,
        #[source]
        source: iceoryx2::port::LoanError,
    },
    /// Sending a sample failed.
    #[error("cannot send on {service:?}: {source}")]
    Send {
        service: String,
        #[source]
        source: iceoryx2::port::SendError,
    },
    /// Waking subscribers failed (the sample itself was sent).
    #[error("cannot notify subscribers of {service:?}: {source}")]
    Notify {
        service: String,
        #[source]
        source: iceoryx2::port::notifier::NotifierNotifyError,
    },
    /// Connecting to new subscribers (and handing them the history) failed.
    #[error("cannot connect to the subscribers of {service:?}: {source}")]
    Connect {
        service: String,
        #[source]
        source: iceoryx2::port::update_connections::ConnectionFailure,
    },
    /// Receiving a sample failed.
    #[error("cannot receive on {service:?}: {source}")]
    Receive {
        service: String,
        #[source]
        source: iceoryx2::port::ReceiveError,
    },
    /// Waiting for data failed.
    #[error("cannot wait for data on {service:?}: {source}")]
    Wait {
        service: String,
        #[source]
        source: iceoryx2::port::listener::ListenerWaitError,
    },
    /// A frame whose header does not describe its payload (received or about to be sent).
    #[error("bad frame on {service:?}: {source}")]
    Frame {
        service: String,
        #[source]
        source: FrameError,
    },
    /// A message that could not be encoded as JSON.
    #[error("cannot encode a {type_name} message for {service:?}: {source}")]
    Encode {
        service: String,
        type_name: &'static str,
        #[source]
        source: serde_json::Error,
    },
    /// A received message whose payload is not a valid JSON `type_name`.
    #[error("malformed {type_name} message on {service:?} (sequence {sequence}): {source}")]
    Decode {
        service: String,
        type_name: &'static str,
        sequence: u64,
        #[source]
        source: serde_json::Error,
    },
    /// A received message in an encoding this build does not know.
    #[error("message on {service:?} (sequence {sequence}) has unknown encoding {encoding}")]
    UnknownEncoding {
        service: String,
        sequence: u64,
        encoding: u32,
    },
    /// An I/O error of the hop benchmark (Unix socket, child process).
    #[error("{what}: {source}")]
    Io {
        what: String,
        #[source]
        source: std::io::Error,
    },
    /// The hop benchmark's peer misbehaved (wrong ack, exited early, timed out).
    #[error("hop benchmark: {0}")]
    Hop(String),
}

impl BusError {
    fn service(
        service: &str,
        pattern: &'static str,
        source: impl std::error::Error + Send + Sync + 'static,
    ) -> Self {
        BusError::Service {
            service: service.to_owned(),
            pattern,
            source: Box::new(source),
        }
    }

    fn port(
        service: &str,
        port: &'static str,
        source: impl std::error::Error + Send + Sync + 'static,
    ) -> Self {
        BusError::Port {
            service: service.to_owned(),
            port,
            source: Box::new(source),
        }
    }
}

/// A node that had died without cleaning up, found by [`Bus::open`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DeadNode {
    /// The node's name (empty if it had none or its details were unreadable).
    pub name: String,
    /// Process id of the process that owned it (0 if unknown).
    pub pid: i32,
    /// File name of that process's executable (empty if unknown).
    pub executable: String,
}

/// What [`Bus::open`] removed from shared memory before starting.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CleanupReport {
    /// Dead nodes found before cleaning.
    pub dead_nodes: Vec<DeadNode>,
    /// Dead nodes whose resources were removed (by this call).
    pub cleaned: u64,
    /// Dead nodes that could not be removed (permissions, another iceoryx2 version, ...).
    pub failed: u64,
}

/// Service settings of one topic (see the table in the crate docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Qos {
    pub history: usize,
    pub subscriber_buffer: usize,
    pub subscriber_borrowed: usize,
    pub max_subscribers: usize,
    pub max_publishers: usize,
    pub publisher_loans: usize,
}

impl Qos {
    /// Settings by topic. Every process derives them from the topic name alone, so they agree.
    pub(crate) fn for_topic(topic: &str) -> Qos {
        let messages = Qos {
            history: 0,
            subscriber_buffer: 8,
            subscriber_borrowed: 2,
            max_subscribers: 8,
            // Two: a restarted publisher can come up before its dead predecessor is removed.
            max_publishers: 2,
            publisher_loans: 2,
        };
        match topic {
            // Frames are large: every subscriber slot costs (buffer + borrowed) frames of shared
            // memory. Borrowed 3 lets a reader hold one frame while `receive_latest` drains.
            CAMERA => Qos {
                history: 0,
                subscriber_buffer: 2,
                subscriber_borrowed: 3,
                max_subscribers: 4,
                max_publishers: 2,
                publisher_loans: 2,
            },
            EVENTS => Qos {
                history: 1,
                subscriber_buffer: 16,
                ..messages
            },
            _ => messages,
        }
    }
}

/// One process's connection to the touchdown services.
pub struct Bus {
    node: Node<IpcService>,
    node_name: String,
    namespace: String,
    cleanup: CleanupReport,
}

impl fmt::Debug for Bus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Bus")
            .field("node_name", &self.node_name)
            .field("namespace", &self.namespace)
            .field("cleanup", &self.cleanup)
            .finish_non_exhaustive()
    }
}

impl Bus {
    /// Creates the node `node_name` for services named `touchdown/<topic>`, after removing the
    /// shared-memory leftovers of dead (crashed or killed) processes. What was removed is
    /// logged and kept in [`Bus::cleanup_report`].
    pub fn open(node_name: &str) -> Result<Bus, BusError> {
        Bus::open_namespaced(node_name, NAMESPACE)
    }

    /// As [`Bus::open`], with services named `<namespace>/<topic>`: lets two independent
    /// setups (or parallel tests) share a machine without seeing each other.
    pub fn open_namespaced(node_name: &str, namespace: &str) -> Result<Bus, BusError> {
        install_logger();
        validate_segment("namespace", namespace)?;
        let name = NodeName::new(node_name).map_err(|e| BusError::InvalidName {
            what: "node",
            name: node_name.to_owned(),
            reason: e.to_string(),
        })?;

        let mut config = Config::default();
        // Cleaned below instead, so that what was removed can be reported.
        config.global.node.cleanup_dead_nodes_on_creation = false;

        let node = NodeBuilder::new()
            .name(&name)
            .config(&config)
            // touchdown handles SIGINT/SIGTERM itself; iceoryx2 must not install handlers.
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<IpcService>()
            .map_err(|e| BusError::Node {
                node: node_name.to_owned(),
                source: Box::new(e),
            })?;

        let cleanup = clean_dead_nodes(&node);
        Ok(Bus {
            node,
            node_name: node_name.to_owned(),
            namespace: namespace.to_owned(),
            cleanup,
        })
    }

    /// The node's name.
    pub fn node_name(&self) -> &str {
        &self.node_name
    }

    /// The namespace of this bus's services (`touchdown` unless opened namespaced).
    pub fn namespace(&self) -> &str {
        &self.namespace
    }

    /// What [`Bus::open`] found and removed of dead processes.
    pub fn cleanup_report(&self) -> &CleanupReport {
        &self.cleanup
    }

    /// The iceoryx2 service name of `topic`: `<namespace>/<topic>`.
    pub fn service_name(&self, topic: &str) -> String {
        format!("{}/{}", self.namespace, topic)
    }

    /// A publisher of camera frames on `topic` (normally [`CAMERA`]). Its shared memory is sized
    /// for frames up to `max_width_px × max_height_px × max_bytes_per_pixel` bytes; a larger
    /// frame still goes out (the memory grows by powers of two) but costs an allocation.
    pub fn frame_publisher(
        &self,
        topic: &str,
        max_width_px: u32,
        max_height_px: u32,
        max_bytes_per_pixel: usize,
    ) -> Result<FramePublisher, BusError> {
        FramePublisher::create(
            self,
            topic,
            max_width_px,
            max_height_px,
            max_bytes_per_pixel,
        )
    }

    /// A subscriber of camera frames on `topic` (normally [`CAMERA`]).
    pub fn frame_subscriber(&self, topic: &str) -> Result<FrameSubscriber, BusError> {
        FrameSubscriber::create(self, topic)
    }

    /// A publisher of `T` messages (JSON) on `topic`.
    pub fn message_publisher<T: serde::Serialize>(
        &self,
        topic: &str,
    ) -> Result<MessagePublisher<T>, BusError> {
        MessagePublisher::create(self, topic)
    }

    /// A subscriber of `T` messages (JSON) on `topic`.
    pub fn message_subscriber<T: serde::de::DeserializeOwned>(
        &self,
        topic: &str,
    ) -> Result<MessageSubscriber<T>, BusError> {
        MessageSubscriber::create(self, topic)
    }

    pub(crate) fn node(&self) -> &Node<IpcService> {
        &self.node
    }

    /// Validated `<namespace>/<topic>` as an iceoryx2 name and as text.
    pub(crate) fn resolve(&self, topic: &str) -> Result<(ServiceName, String), BusError> {
        validate_segment("topic", topic)?;
        let text = self.service_name(topic);
        let name = ServiceName::new(&text).map_err(|e| BusError::InvalidName {
            what: "service",
            name: text.clone(),
            reason: e.to_string(),
        })?;
        Ok((name, text))
    }

    /// The event service beside a data service: publishers notify it after each send.
    fn event_service(
        &self,
        name: &ServiceName,
        text: &str,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<IpcService>, BusError> {
        self.node
            .service_builder(name)
            .event()
            .open_or_create()
            .map_err(|e| BusError::service(text, "event", e))
    }

    pub(crate) fn notifier(
        &self,
        name: &ServiceName,
        text: &str,
    ) -> Result<Notifier<IpcService>, BusError> {
        self.event_service(name, text)?
            .notifier_builder()
            .create()
            .map_err(|e| BusError::port(text, "notifier", e))
    }

    pub(crate) fn listener(
        &self,
        name: &ServiceName,
        text: &str,
    ) -> Result<Listener<IpcService>, BusError> {
        self.event_service(name, text)?
            .listener_builder()
            .create()
            .map_err(|e| BusError::port(text, "listener", e))
    }
}

/// Namespaces and topics: non-empty printable ASCII without spaces (`/` allowed, it only
/// nests names).
/// Checks a namespace (service prefix) before use: what [`Bus::open_namespaced`] accepts.
pub fn validate_namespace(namespace: &str) -> Result<(), BusError> {
    validate_segment("namespace", namespace)
}

/// CLOCK_MONOTONIC, ns: one clock for every process on the machine (`std::time::Instant` is
/// the same clock, but opaque).
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    if rc != 0 {
        return 0;
    }
    (ts.tv_sec as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(ts.tv_nsec as u64)
}

fn validate_segment(what: &'static str, value: &str) -> Result<(), BusError> {
    let ok = !value.is_empty() && value.bytes().all(|b| b.is_ascii_graphic());
    if ok {
        Ok(())
    } else {
        Err(BusError::InvalidName {
            what,
            name: value.to_owned(),
            reason: "must be non-empty printable ASCII without spaces".to_owned(),
        })
    }
}

/// Lists the dead nodes (for the log and the report), then removes their resources.
fn clean_dead_nodes(node: &Node<IpcService>) -> CleanupReport {
    let mut dead_nodes = Vec::new();
    let listed = Node::<IpcService>::list(node.config(), |state| {
        if let NodeState::Dead(view) = state {
            let dead = match view.details() {
                Some(d) => DeadNode {
                    name: d.name().as_str().to_owned(),
                    pid: d.process_id().value(),
                    executable: d.executable().to_string(),
                },
                None => DeadNode {
                    name: String::new(),
                    pid: 0,
                    executable: String::new(),
                },
            };
            tracing::info!(
                node = %dead.name,
                pid = dead.pid,
                executable = %dead.executable,
                "iceoryx2: found a dead node, removing its stale resources"
            );
            dead_nodes.push(dead);
        }
        CallbackProgression::Continue
    });
    if let Err(e) = listed {
        tracing::warn!("iceoryx2: cannot list nodes to find dead ones: {e}");
    }
    let state = node.blocking_cleanup_dead_nodes(CLEANUP_WAIT);
    if state.cleanups > 0 || state.failed_cleanups > 0 || !dead_nodes.is_empty() {
        tracing::info!(
            found = dead_nodes.len(),
            cleaned = state.cleanups,
            failed = state.failed_cleanups,
            "iceoryx2: stale resources of dead nodes cleaned up"
        );
    }
    if state.failed_cleanups > 0 {
        tracing::warn!(
            failed = state.failed_cleanups,
            "iceoryx2: some dead nodes could not be cleaned up (permissions or another iceoryx2 version)"
        );
    }
    CleanupReport {
        dead_nodes,
        cleaned: state.cleanups,
        failed: state.failed_cleanups,
    }
}

/// Forwards iceoryx2's own log into `tracing` (target `iceoryx2`), once per process, unless the
/// program installed another iceoryx2 logger first. iceoryx2 filters before forwarding: warnings
/// and above by default, `IOX2_LOG_LEVEL` overrides.
fn install_logger() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        static LOGGER: TracingLogger = TracingLogger;
        if iceoryx2::prelude::set_logger(&LOGGER) {
            iceoryx2::prelude::set_log_level_from_env_or(LogLevel::Warn);
        }
    });
}

struct TracingLogger;

impl iceoryx2_log::Log for TracingLogger {
    fn log(&self, level: LogLevel, origin: fmt::Arguments, message: fmt::Arguments) {
        match level {
            LogLevel::Trace => tracing::trace!(target: "iceoryx2", origin = %origin, "{message}"),
            LogLevel::Debug => tracing::debug!(target: "iceoryx2", origin = %origin, "{message}"),
            LogLevel::Info => tracing::info!(target: "iceoryx2", origin = %origin, "{message}"),
            LogLevel::Warn => tracing::warn!(target: "iceoryx2", origin = %origin, "{message}"),
            LogLevel::Error | LogLevel::Fatal => {
                tracing::error!(target: "iceoryx2", origin = %origin, "{message}")
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_validated() {
        assert!(validate_segment("topic", "camera").is_ok());
        assert!(validate_segment("topic", "a/b-c_1").is_ok());
        for bad in ["", "with space", "tab\t", "ünï"] {
            let err = validate_segment("topic", bad).unwrap_err();
            assert!(err.to_string().contains("topic"), "{err}");
        }
    }

    #[test]
    fn camera_qos_differs_from_messages_and_events_keep_history() {
        let camera = Qos::for_topic(CAMERA);
        let track = Qos::for_topic(TRACK);
        let events = Qos::for_topic(EVENTS);
        assert_eq!(camera.history, 0);
        assert_eq!(Qos::for_topic(COMMANDS).history, 0);
        assert_eq!(events.history, 1);
        assert!(camera.subscriber_buffer < track.subscriber_buffer);
        assert_eq!(Qos::for_topic("something_else"), track);
    }
}
