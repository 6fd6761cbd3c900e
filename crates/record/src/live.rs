//! A Foxglove WebSocket server on localhost that a [`crate::Recorder`] also sends to.

use std::sync::Arc;

use crate::RecordError;

/// A Foxglove WebSocket server on `127.0.0.1`. Open Foxglove, "Open connection",
/// `ws://127.0.0.1:<port>`; a recorder made with [`crate::Recorder::with_live`] sends every
/// message it writes here too. Slow clients lose messages (foxglove's per-client queue), never
/// the recorder.
pub struct LiveServer {
    context: Arc<foxglove::Context>,
    handle: Option<foxglove::WebSocketServerHandle>,
    port: u16,
}

impl std::fmt::Debug for LiveServer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveServer")
            .field("port", &self.port)
            .finish_non_exhaustive()
    }
}

impl LiveServer {
    /// Starts the server on `127.0.0.1:port` (0 picks a free port; see [`LiveServer::port`]).
    /// foxglove runs it on a tokio runtime of its own (2 worker threads here).
    pub fn start(port: u16) -> Result<LiveServer, RecordError> {
        let context = foxglove::Context::new();
        let handle = foxglove::WebSocketServer::new()
            .name("touchdown")
            .bind("127.0.0.1", port)
            .context(&context)
            .start_blocking()
            .map_err(|e| RecordError::Live {
                port,
                reason: e.to_string(),
            })?;
        let port = handle.port();
        Ok(LiveServer {
            context,
            handle: Some(handle),
            port,
        })
    }

    /// The port the server listens on.
    pub fn port(&self) -> u16 {
        self.port
    }

    /// Clients connected now.
    pub fn client_count(&self) -> usize {
        self.handle.as_ref().map_or(0, |h| h.client_count())
    }

    pub(crate) fn context(&self) -> Arc<foxglove::Context> {
        self.context.clone()
    }

    /// Disconnects the clients and stops the server.
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        if let Some(handle) = self.handle.take() {
            handle.stop().wait_blocking();
        }
    }
}

impl Drop for LiveServer {
    fn drop(&mut self) {
        self.shutdown();
    }
}
