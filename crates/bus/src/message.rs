//! Pipeline messages: serde types as JSON bytes in a `[u8]` shared-memory payload.
//!
//! The `msgs` types hold `String`s, `Option`s and tagged enums, so they cannot be `#[repr(C)]`
//! shared-memory types; JSON keeps them readable in `iox2` tools and decodes in microseconds.
//!
//! JSON has no NaN or infinity: serde_json writes them as `null`, which a subscriber cannot read
//! back into an `f64` (a [`BusError::Decode`], not a panic) and reads back as `None` into an
//! `Option<f64>`. Publish finite numbers.

use std::fmt;
use std::marker::PhantomData;
use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::service::attribute::{AttributeKey, AttributeValue};
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::frame::{SequenceTracker, wait};
use crate::{Bus, BusError, IpcService, Qos};

/// [`MessageHeader::encoding`] of a JSON payload (the only one so far).
pub const ENCODING_JSON: u32 = 1;

/// Service attribute naming the Rust type of a message topic, so that a subscriber of another
/// type is refused when it opens the service rather than failing on every message.
const TYPE_ATTRIBUTE: &str = "touchdown.message_type";

/// Initial payload capacity of a message publisher; larger messages grow it (powers of two).
const INITIAL_MESSAGE_BYTES: usize = 4096;

/// Header of every message sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("touchdown::bus::MessageHeader/v1")]
pub struct MessageHeader {
    /// Counter of the publisher, from 0: gaps are drops.
    pub sequence: u64,
    /// How the payload is encoded: [`ENCODING_JSON`].
    pub encoding: u32,
    /// Zero.
    pub reserved: u32,
}

type MessageFactory = iceoryx2::service::port_factory::publish_subscribe::PortFactory<
    IpcService,
    [u8],
    MessageHeader,
>;

fn open_message_service<T>(
    bus: &Bus,
    name: &ServiceName,
    text: &str,
    topic: &str,
) -> Result<MessageFactory, BusError> {
    let qos = Qos::for_topic(topic);
    let type_name = std::any::type_name::<T>();
    let attribute_error = |what: &str| BusError::InvalidName {
        what: "message type",
        name: type_name.to_owned(),
        reason: format!("cannot be a service attribute: {what}"),
    };
    let key = AttributeKey::new(TYPE_ATTRIBUTE.as_bytes())
        .map_err(|e| attribute_error(&e.to_string()))?;
    // Attribute values hold at most 256 bytes; long generic type names are cut (on a char
    // boundary), still the same in every process.
    let mut cut = type_name.len().min(256);
    while !type_name.is_char_boundary(cut) {
        cut -= 1;
    }
    let value = AttributeValue::new(&type_name.as_bytes()[..cut])
        .map_err(|e| attribute_error(&e.to_string()))?;
    let verifier = AttributeVerifier::new()
        .require(&key, &value)
        .map_err(|e| attribute_error(&format!("{e:?}")))?;
    bus.node()
        .service_builder(name)
        .publish_subscribe::<[u8]>()
        .user_header::<MessageHeader>()
        .enable_safe_overflow(true)
        .history_size(qos.history)
        .subscriber_max_buffer_size(qos.subscriber_buffer)
        .subscriber_max_borrowed_samples(qos.subscriber_borrowed)
        .max_subscribers(qos.max_subscribers)
        .max_publishers(qos.max_publishers)
        .open_or_create_with_attributes(&verifier)
        .map_err(|e| BusError::service(text, "publish-subscribe", e))
}

/// Publishes `T` messages as JSON.
///
/// JSON has no NaN or infinity: serde_json writes them as `null`, which the subscriber cannot
/// read back into an `f64` (a [`BusError::Decode`] there, not a panic) and reads back as `None`
/// into an `Option<f64>`. Publish finite numbers.
pub struct MessagePublisher<T> {
    service: String,
    factory: MessageFactory,
    publisher: Publisher<IpcService, [u8], MessageHeader>,
    notifier: Notifier<IpcService>,
    next_sequence: u64,
    scratch: Vec<u8>,
    _type: PhantomData<fn(&T)>,
}

impl<T> fmt::Debug for MessagePublisher<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("MessagePublisher")
            .field("service", &self.service)
            .field("type", &std::any::type_name::<T>())
            .field("next_sequence", &self.next_sequence)
            .finish_non_exhaustive()
    }
}

impl<T: Serialize> MessagePublisher<T> {
    pub(crate) fn create(bus: &Bus, topic: &str) -> Result<Self, BusError> {
        let (name, text) = bus.resolve(topic)?;
        let qos = Qos::for_topic(topic);
        let service = open_message_service::<T>(bus, &name, &text, topic)?;
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(INITIAL_MESSAGE_BYTES)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(qos.publisher_loans)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| BusError::port(&text, "message publisher", e))?;
        let notifier = bus.notifier(&name, &text)?;
        Ok(MessagePublisher {
            service: text,
            factory: service,
            publisher,
            notifier,
            next_sequence: 0,
            scratch: Vec::with_capacity(INITIAL_MESSAGE_BYTES),
            _type: PhantomData,
        })
    }

    /// The iceoryx2 service name (`touchdown/<topic>`).
    pub fn service_name(&self) -> &str {
        &self.service
    }

    /// Publishers on this topic now, this one included, in every process: more than one on a
    /// topic that should have a single writer (a second daemon's commands) is worth a warning.
    pub fn publishers(&self) -> usize {
        self.factory.dynamic_config().number_of_publishers()
    }

    /// Connects subscribers that joined since the last send and hands them the topic's
    /// history (the last event, on [`EVENTS`](crate::EVENTS)). Sending does this too; call
    /// it regularly (once per loop) on a topic that has history but sends rarely.
    pub fn update_connections(&self) -> Result<(), BusError> {
        self.publisher
            .update_connections()
            .map_err(|source| BusError::Connect {
                service: self.service.clone(),
                source,
            })
    }

    /// Sends `message`; returns how many subscribers received it.
    pub fn publish(&mut self, message: &T) -> Result<usize, BusError> {
        self.scratch.clear();
        serde_json::to_writer(&mut self.scratch, message).map_err(|source| BusError::Encode {
            service: self.service.clone(),
            type_name: std::any::type_name::<T>(),
            source,
        })?;
        let len_bytes = self.scratch.len();
        let mut sample = self
            .publisher
            .loan_slice_uninit(len_bytes)
            .map_err(|source| BusError::Loan {
                service: self.service.clone(),
                len_bytes,
                source,
            })?;
        *sample.user_header_mut() = MessageHeader {
            sequence: self.next_sequence,
            encoding: ENCODING_JSON,
            reserved: 0,
        };
        let delivered = sample
            .write_from_slice(&self.scratch)
            .send()
            .map_err(|source| BusError::Send {
                service: self.service.clone(),
                source,
            })?;
        self.next_sequence += 1;
        self.notifier.notify().map_err(|source| BusError::Notify {
            service: self.service.clone(),
            source,
        })?;
        Ok(delivered)
    }
}

/// Receives `T` messages sent as JSON.
pub struct MessageSubscriber<T> {
    service: String,
    subscriber: Subscriber<IpcService, [u8], MessageHeader>,
    listener: Listener<IpcService>,
    sequences: SequenceTracker,
    _type: PhantomData<fn() -> T>,
}

impl<T> fmt::Debug for MessageSubscriber<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("MessageSubscriber")
            .field("service", &self.service)
            .field("type", &std::any::type_name::<T>())
            .field("sequences", &self.sequences)
            .finish_non_exhaustive()
    }
}

impl<T: DeserializeOwned> MessageSubscriber<T> {
    pub(crate) fn create(bus: &Bus, topic: &str) -> Result<Self, BusError> {
        let (name, text) = bus.resolve(topic)?;
        let service = open_message_service::<T>(bus, &name, &text, topic)?;
        let subscriber = service
            .subscriber_builder()
            .create()
            .map_err(|e| BusError::port(&text, "message subscriber", e))?;
        let listener = bus.listener(&name, &text)?;
        Ok(MessageSubscriber {
            service: text,
            subscriber,
            listener,
            sequences: SequenceTracker::default(),
            _type: PhantomData,
        })
    }

    /// The iceoryx2 service name (`touchdown/<topic>`).
    pub fn service_name(&self) -> &str {
        &self.service
    }

    /// The next message if one is waiting. A malformed one is released and reported as
    /// [`BusError::Decode`] (or [`BusError::UnknownEncoding`]); the next call goes on.
    pub fn receive(&mut self) -> Result<Option<T>, BusError> {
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
        if header.encoding != ENCODING_JSON {
            return Err(BusError::UnknownEncoding {
                service: self.service.clone(),
                sequence: header.sequence,
                encoding: header.encoding,
            });
        }
        let message =
            serde_json::from_slice(sample.payload()).map_err(|source| BusError::Decode {
                service: self.service.clone(),
                type_name: std::any::type_name::<T>(),
                sequence: header.sequence,
                source,
            })?;
        let lost = self.sequences.record(sample.origin(), header.sequence);
        if lost > 0 {
            tracing::debug!(service = %self.service, lost, sequence = header.sequence, "messages dropped before this one");
        }
        Ok(Some(message))
    }

    /// The next message, waiting up to `timeout` for one (sleeping, not spinning).
    pub fn receive_timeout(&mut self, timeout: Duration) -> Result<Option<T>, BusError> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(message) = self.receive()? {
                return Ok(Some(message));
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            wait(&self.listener, &self.service, deadline - now)?;
        }
    }

    /// Messages decoded so far.
    pub fn received_messages(&self) -> u64 {
        self.sequences.received
    }

    /// Messages lost before reaching this subscriber (its buffer overflowed), from sequence gaps.
    pub fn dropped_messages(&self) -> u64 {
        self.sequences.dropped
    }
}
