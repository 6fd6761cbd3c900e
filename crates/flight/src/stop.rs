//! The stop token a run watches. The binary installs the one signal handler that sets it
//! (SIGINT, SIGTERM); the Python wheel sets it from its own Ctrl-C check; a test sets it
//! by hand. Nothing below the binary installs a handler.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

/// Set once to stop a run at its next frame (or tick), so that its log is finished. Cheap to
/// clone: the clones share one flag.
#[derive(Debug, Clone, Default)]
pub struct StopToken {
    stopped: Arc<AtomicBool>,
    /// The signal that stopped the run (SIGINT = 2, SIGTERM = 15; 0: none, or not a signal).
    signal: Arc<AtomicUsize>,
}

impl StopToken {
    pub fn new() -> Self {
        Self::default()
    }

    /// Asks the run to stop.
    pub fn stop(&self) {
        self.stopped.store(true, Ordering::Relaxed);
    }

    pub fn is_stopped(&self) -> bool {
        self.stopped.load(Ordering::Relaxed)
    }

    /// The signal that stopped the run, if a signal did.
    pub fn signal(&self) -> Option<usize> {
        match self.signal.load(Ordering::Relaxed) {
            0 => None,
            s => Some(s),
        }
    }

    /// The shared flag, for the signal handler and for APIs that take an `AtomicBool`.
    pub fn flag(&self) -> &Arc<AtomicBool> {
        &self.stopped
    }

    /// The shared signal number, for the signal handler.
    pub fn signal_slot(&self) -> &Arc<AtomicUsize> {
        &self.signal
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_clone_sees_the_stop_and_the_signal() {
        let token = StopToken::new();
        let seen = token.clone();
        assert!(!seen.is_stopped());
        assert_eq!(seen.signal(), None);
        token.signal_slot().store(15, Ordering::Relaxed);
        token.stop();
        assert!(seen.is_stopped());
        assert_eq!(seen.signal(), Some(15));
    }
}
