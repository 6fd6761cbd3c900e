//! The one place a subcommand's result reaches the user: one JSON line (`--json`) or the text
//! report, on stdout; and the exit codes every subcommand shares.

use std::io::{self, StdoutLock, Write};
use std::process::ExitCode;

use anyhow::Result;
use serde::Serialize;

/// It ran and what was asked succeeded (the pad was found, the vehicle landed).
pub const SUCCESS: u8 = 0;
/// It ran to the end but the outcome failed (not landed, an image that could not be searched,
/// a campaign under its bar).
pub const FAILED: u8 = 1;
/// It could not run, or what it wrote is incomplete (a bad config, a full disk).
pub const ERROR: u8 = 2;

/// Writes `value` as one JSON line when `json`, else the text report `text` writes; then
/// flushes, so that everything is out before an exit code or an error on stderr.
pub fn report<T: Serialize, E: Into<anyhow::Error>>(
    json: bool,
    value: &T,
    text: impl FnOnce(&mut StdoutLock<'static>) -> Result<(), E>,
) -> Result<()> {
    let mut out = io::stdout().lock();
    if json {
        writeln!(out, "{}", serde_json::to_string(value)?)?;
    } else {
        text(&mut out).map_err(Into::into)?;
    }
    out.flush()?;
    Ok(())
}

/// [`SUCCESS`] when `ok`, else [`FAILED`].
pub fn success_if(ok: bool) -> ExitCode {
    ExitCode::from(if ok { SUCCESS } else { FAILED })
}

/// After the whole report: a log that could not be written in full (a full disk) is named on
/// stderr and makes the exit [`ERROR`].
pub fn log_incomplete(log_error: Option<&str>) -> Option<ExitCode> {
    let e = log_error?;
    eprintln!("error: the log is incomplete: {e}");
    Some(ExitCode::from(ERROR))
}
