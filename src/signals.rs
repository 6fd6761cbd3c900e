//! The process's one signal handler: the first SIGINT or SIGTERM sets the stop token that the
//! running subcommand watches (a landing stops at its next frame and finishes its log); a
//! second one exits at once, with 128 + the signal (130 for Ctrl-C), so that a stop that takes
//! too long can always be cut short. Installed by the subcommands that run until stopped.

use std::sync::Arc;

use anyhow::{Context, Result};
use flight::StopToken;

/// Installs the handler and returns the token it sets.
pub fn install() -> Result<StopToken> {
    let token = StopToken::new();
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        // Registered before the flag is set, so that it sees the flag of an earlier signal
        // only.
        signal_hook::flag::register_conditional_shutdown(
            signal,
            128 + signal,
            Arc::clone(token.flag()),
        )
        .context("installing the signal handler")?;
        signal_hook::flag::register_usize(signal, Arc::clone(token.signal_slot()), signal as usize)
            .context("installing the signal handler")?;
        signal_hook::flag::register(signal, Arc::clone(token.flag()))
            .context("installing the signal handler")?;
    }
    Ok(token)
}
