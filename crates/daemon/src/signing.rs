//! `touchdown signing`: turns MAVLink 2 signing on between the daemon and the flight
//! controller. It makes a key (or takes one), hands it to the autopilot with SETUP_SIGNING
//! over an unsigned link, then reconnects signed and checks that the autopilot's messages
//! verify with the key.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result, bail};
use mavlink_link::{Link, LinkConfig};
use serde::Serialize;

/// Options of `touchdown signing`.
#[derive(Debug, Clone)]
pub struct SigningOptions {
    /// The key file (64 hex characters); made when `generate` is set.
    pub key_file: PathBuf,
    pub generate: bool,
    /// How long to wait for the flight controller at each step, s.
    pub timeout_s: f64,
}

/// What `touchdown signing` found.
#[derive(Debug, Clone, Serialize)]
pub struct SigningReport {
    pub key_file: PathBuf,
    pub generated: bool,
    pub autopilot: String,
    /// Messages from the flight controller accepted on the signed link (each verified).
    pub signed_messages_verified: u64,
    /// Unsigned messages the signed link rejected meanwhile.
    pub unsigned_rejected: u64,
}

/// Writes a new random key to `path` (owner-only), refusing to overwrite one.
pub(crate) fn generate_key(path: &Path) -> Result<[u8; 32]> {
    let mut key = [0u8; 32];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut key))
        .context("reading /dev/urandom for the key")?;
    let hex: String = key.iter().map(|b| format!("{b:02x}")).collect();
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create_new(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        options.mode(0o600);
    }
    let mut file = options.open(path).with_context(|| {
        format!(
            "cannot create the key file {} (an existing key is never overwritten: remove it first, or leave out --generate to use it)",
            path.display()
        )
    })?;
    writeln!(file, "{hex}").with_context(|| format!("writing {}", path.display()))?;
    Ok(key)
}

/// SETUP_SIGNING's clock now: 10 µs units since 2015-01-01 00:00 UTC (the signing spec's
/// epoch). Only the setup reads the wall clock; flights never do.
fn signing_timestamp() -> u64 {
    const EPOCH_2015_S: u64 = 1_420_070_400;
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64 / 10)
        .saturating_sub(EPOCH_2015_S * 100_000)
}

fn wait_for(what: &str, timeout: Duration, mut done: impl FnMut() -> bool) -> Result<()> {
    let start = Instant::now();
    while !done() {
        if start.elapsed() > timeout {
            bail!("{what} within {:.0} s", timeout.as_secs_f64());
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(())
}

/// Runs the setup on `link` (its signing key, if any, is ignored for the first step).
pub fn setup(link: &LinkConfig, options: &SigningOptions) -> Result<SigningReport> {
    if !options.timeout_s.is_finite() || options.timeout_s <= 0.0 {
        bail!(
            "--timeout must be a positive number of seconds, got {}",
            options.timeout_s
        );
    }
    let timeout = Duration::from_secs_f64(options.timeout_s);
    let key = if options.generate {
        generate_key(&options.key_file)?
    } else {
        mavlink_link::load_signing_key(&options.key_file)?
    };
    // 1. Unsigned: find the autopilot, check it is disarmed, hand it the key.
    let mut plain = link.clone();
    plain.signing_key_file = None;
    let unsigned = Link::connect(&plain).with_context(|| format!("opening {}", plain.url))?;
    wait_for(
        &format!("no heartbeat from the flight controller on {}", plain.url),
        timeout,
        || unsigned.telemetry().heartbeat.is_some(),
    )?;
    let heartbeat = unsigned
        .telemetry()
        .heartbeat
        .map(|h| h.value)
        .context("the heartbeat went away")?;
    if heartbeat.armed() {
        bail!(
            "the vehicle is armed: signing is set up on the ground only (ArduPilot refuses it armed)"
        );
    }
    let autopilot = unsigned.autopilot().map_or_else(
        || format!("MAV_AUTOPILOT {}", heartbeat.autopilot),
        |a| a.to_string(),
    );
    unsigned.setup_signing(key, signing_timestamp());
    // Give it a moment to store the key before the unsigned link goes.
    std::thread::sleep(Duration::from_millis(500));
    unsigned.close();
    // 2. Signed: the autopilot's messages must verify with the key (it signs once it has
    // heard a signed message from us: our heartbeats are signed).
    let mut signed_config = link.clone();
    signed_config.signing_key_file = Some(options.key_file.clone());
    let signed =
        Link::connect(&signed_config).with_context(|| format!("opening {} signed", link.url))?;
    let verified = wait_for(
        "no signed message from the flight controller verified with the key",
        timeout,
        || signed.stats().rx.messages_accepted > 0 && signed.telemetry().heartbeat.is_some(),
    );
    let stats = signed.stats().rx;
    signed.close();
    if let Err(e) = verified {
        bail!(
            "{e} ({} unsigned and {} badly signed messages seen): the autopilot did not take the key. PX4 needs firmware built with signing (v1.15 or newer) and MAV_SIGN_CFG = 1; ArduPilot takes it on any link",
            stats.unsigned_rejected,
            stats.bad_signature
        );
    }
    Ok(SigningReport {
        key_file: options.key_file.clone(),
        generated: options.generate,
        autopilot,
        signed_messages_verified: stats.messages_accepted,
        unsigned_rejected: stats.unsigned_rejected,
    })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn a_generated_key_loads_and_is_never_overwritten() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("signing.key");
        let key = generate_key(&path).unwrap();
        assert_eq!(mavlink_link::load_signing_key(&path).unwrap(), key);
        let e = generate_key(&path).unwrap_err();
        assert!(format!("{e:#}").contains("never overwritten"), "{e:#}");
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(&path).unwrap().permissions().mode();
            assert_eq!(mode & 0o077, 0, "the key is the owner's alone");
        }
    }

    #[test]
    fn the_signing_clock_counts_from_2015() {
        // 2026 is about 11 years after 2015: 11 × 3.16e7 s × 1e5 (10 µs units) ≈ 3.5e13.
        let t = signing_timestamp();
        assert!(t > 30_000_000_000_000 && t < 100_000_000_000_000, "{t}");
    }
}
