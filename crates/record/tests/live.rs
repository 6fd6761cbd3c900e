//! The live Foxglove server: a WebSocket client on localhost sees the recorder's channels and
//! messages as they are written (`--features live`).
#![cfg(feature = "live")]
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::collections::BTreeMap;
use std::net::TcpStream;
use std::time::{Duration, Instant};

use common::*;
use msgs::{Command, PixelFormat};
use record::{LiveServer, RecordConfig, Recorder, topics};
use tungstenite::client::IntoClientRequest;
use tungstenite::stream::MaybeTlsStream;
use tungstenite::{Message, WebSocket};

type Socket = WebSocket<MaybeTlsStream<TcpStream>>;

fn connect(port: u16) -> Socket {
    let mut request = format!("ws://127.0.0.1:{port}")
        .into_client_request()
        .unwrap();
    request
        .headers_mut()
        .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    let (mut socket, _) = tungstenite::connect(request).unwrap();
    if let MaybeTlsStream::Plain(stream) = socket.get_mut() {
        stream
            .set_read_timeout(Some(Duration::from_millis(50)))
            .unwrap();
    }
    socket
}

/// The next message, or None after the read timeout.
fn poll(socket: &mut Socket) -> Option<Message> {
    match socket.read() {
        Ok(message) => Some(message),
        Err(tungstenite::Error::Io(e))
            if matches!(
                e.kind(),
                std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
            ) =>
        {
            None
        }
        Err(e) => panic!("websocket: {e}"),
    }
}

#[test]
fn a_live_client_sees_channels_and_messages_as_they_are_written() {
    let live = LiveServer::start(0).unwrap();
    assert_ne!(live.port(), 0);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("live.mcap");
    let recorder =
        Recorder::with_live(&path, &RecordConfig::default(), &BTreeMap::new(), &live).unwrap();
    recorder
        .json(topics::PIPELINE_COMMAND, 1, &command(0))
        .unwrap();
    let frame = tight(WIDTH, HEIGHT, PixelFormat::Gray8, 0);
    assert!(recorder.image(
        topics::CAMERA_IMAGE,
        1,
        "camera",
        WIDTH,
        HEIGHT,
        WIDTH,
        PixelFormat::Gray8,
        &frame
    ));

    let mut socket = connect(live.port());
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut channels: BTreeMap<String, (u64, String, String)> = BTreeMap::new();
    let mut subscribed = false;
    let mut received: Option<(u64, Vec<u8>)> = None;
    let mut t_ns = 100u64;
    while received.is_none() {
        assert!(
            Instant::now() < deadline,
            "no message arrived; channels {channels:?}"
        );
        match poll(&mut socket) {
            Some(Message::Text(text)) => {
                let value: serde_json::Value = serde_json::from_str(text.as_str()).unwrap();
                if value["op"] == "advertise" {
                    for c in value["channels"].as_array().unwrap() {
                        channels.insert(
                            c["topic"].as_str().unwrap().to_string(),
                            (
                                c["id"].as_u64().unwrap(),
                                c["schemaName"].as_str().unwrap().to_string(),
                                c["encoding"].as_str().unwrap().to_string(),
                            ),
                        );
                    }
                }
            }
            // Message data: opcode 1, subscription id u32, log time u64, payload.
            Some(Message::Binary(data))
                if data[0] == 1 && u32::from_le_bytes(data[1..5].try_into().unwrap()) == 7 =>
            {
                let time = u64::from_le_bytes(data[5..13].try_into().unwrap());
                received = Some((time, data[13..].to_vec()));
            }
            _ => {}
        }
        if !subscribed && let Some((id, _, _)) = channels.get(topics::PIPELINE_COMMAND) {
            let subscribe = serde_json::json!({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": id}]});
            socket.send(Message::text(subscribe.to_string())).unwrap();
            subscribed = true;
        }
        if subscribed {
            // Keep logging until the subscription has taken effect.
            t_ns += 1;
            recorder
                .json(topics::PIPELINE_COMMAND, t_ns, &command(t_ns))
                .unwrap();
        }
    }
    assert_eq!(channels[topics::PIPELINE_COMMAND].1, "touchdown.Command");
    assert_eq!(channels[topics::PIPELINE_COMMAND].2, "json");
    assert_eq!(channels[topics::CAMERA_IMAGE].1, "foxglove.RawImage");
    assert_eq!(channels[topics::CAMERA_IMAGE].2, "protobuf");
    let (time, payload) = received.unwrap();
    assert!(time > 100 && time <= t_ns, "{time}");
    let command_back: Command = serde_json::from_slice(&payload).unwrap();
    assert_eq!(command_back, command(time));
    assert_eq!(live.client_count(), 1);

    let stats = recorder.finish().unwrap();
    let log = record::read(&path).unwrap();
    assert!(log.recovery.complete);
    assert_eq!(log.recovery.messages, stats.messages);
    assert_eq!(
        log.json::<Command>(topics::PIPELINE_COMMAND).unwrap().len() as u64,
        t_ns - 100 + 1
    );
    drop(socket);
    live.stop();
}

#[test]
fn two_servers_cannot_share_a_port() {
    let first = LiveServer::start(0).unwrap();
    match LiveServer::start(first.port()) {
        Err(e @ record::RecordError::Live { .. }) => {
            assert!(e.to_string().contains(&first.port().to_string()), "{e}")
        }
        other => panic!("expected a Live error, got {other:?}"),
    }
}
