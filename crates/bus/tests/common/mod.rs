//! Two-process test harness: the test binary re-runs itself as the child (`--exact child_process
//! --ignored`), told its role through the environment. The child talks back through stdout
//! lines prefixed `BUS:`, the parent drives it through stdin lines.
#![allow(dead_code)]

use std::io::{BufRead, BufReader, Write};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::time::Duration;

use msgs::PixelFormat;

pub const ROLE_ENV: &str = "BUS_TEST_ROLE";
pub const NS_ENV: &str = "BUS_TEST_NAMESPACE";
/// Name of the ignored test every test binary provides as its child entry point.
pub const CHILD_TEST: &str = "child_process";
pub const TIMEOUT: Duration = Duration::from_secs(20);

/// A namespace no other test (or test run) uses.
pub fn namespace(tag: &str) -> String {
    format!("bus-test-{}-{tag}", std::process::id())
}

/// The command that runs this test binary's child entry point.
pub fn child_command(role: &str, namespace: &str) -> Command {
    let mut command = Command::new(std::env::current_exe().unwrap());
    command
        .args([
            "--exact",
            CHILD_TEST,
            "--ignored",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(ROLE_ENV, role)
        .env(NS_ENV, namespace);
    command
}

/// In the child: its role and namespace (None when the entry point runs as a plain test).
pub fn child_role() -> Option<(String, String)> {
    Some((std::env::var(ROLE_ENV).ok()?, std::env::var(NS_ENV).ok()?))
}

/// In the child: tells the parent something.
pub fn say(line: &str) {
    let mut out = std::io::stdout().lock();
    writeln!(out, "BUS:{line}").unwrap();
    out.flush().unwrap();
}

/// In the child: waits for the parent's next stdin line (None at EOF).
pub fn hear() -> Option<String> {
    let mut line = String::new();
    match std::io::stdin().read_line(&mut line) {
        Ok(0) | Err(_) => None,
        Ok(_) => Some(line.trim().to_owned()),
    }
}

pub struct ChildProc {
    child: Child,
    stdin: Option<ChildStdin>,
    lines: Receiver<String>,
}

impl ChildProc {
    pub fn spawn(role: &str, namespace: &str, env: &[(&str, String)]) -> ChildProc {
        let mut command = child_command(role, namespace);
        for (k, v) in env {
            command.env(k, v);
        }
        let mut child = command
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let stdout = child.stdout.take().unwrap();
        let stdin = child.stdin.take();
        let (tx, lines) = channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if std::env::var_os("BUS_TEST_DEBUG").is_some() {
                    eprintln!("child: {line}");
                }
                // libtest prints "test child_process ... " without a newline before our line.
                if let Some(at) = line.find("BUS:")
                    && tx.send(line[at + 4..].to_owned()).is_err()
                {
                    break;
                }
            }
        });
        ChildProc {
            child,
            stdin,
            lines,
        }
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// The child's next `BUS:` line; panics if none comes in time.
    pub fn expect(&self, what: &str) -> String {
        match self.lines.recv_timeout(TIMEOUT) {
            Ok(line) => line,
            Err(e) => panic!("child did not say {what:?} within {TIMEOUT:?}: {e}"),
        }
    }

    /// Waits for the child line that starts with `prefix`, returning the rest.
    pub fn expect_prefixed(&self, prefix: &str) -> String {
        let line = self.expect(prefix);
        match line.strip_prefix(prefix) {
            Some(rest) => rest.trim().to_owned(),
            None => panic!("child said {line:?}, expected {prefix:?}"),
        }
    }

    /// The child's next `BUS:` line if it has said one already.
    pub fn try_line(&self) -> Option<String> {
        self.lines.try_recv().ok()
    }

    pub fn tell(&mut self, line: &str) {
        let stdin = self.stdin.as_mut().unwrap();
        writeln!(stdin, "{line}").unwrap();
        stdin.flush().unwrap();
    }

    /// Waits for the child to exit; panics unless it succeeded.
    pub fn wait_success(mut self) {
        self.stdin = None;
        let deadline = std::time::Instant::now() + TIMEOUT;
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                assert!(status.success(), "child exited with {status}");
                return;
            }
            assert!(
                std::time::Instant::now() < deadline,
                "child still running after {TIMEOUT:?}"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// SIGKILL, then reap.
    pub fn kill(&mut self) {
        self.child.kill().unwrap();
        self.child.wait().unwrap();
    }
}

impl Drop for ChildProc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Deterministic frame content from a seed: every byte differs with the index and the seed.
pub fn fill_pattern(buf: &mut [u8], seed: u64) {
    let mut x = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
    for b in buf.iter_mut() {
        // xorshift64
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        *b = (x >> 24) as u8;
    }
}

pub fn pattern(len: usize, seed: u64) -> Vec<u8> {
    let mut v = vec![0; len];
    fill_pattern(&mut v, seed);
    v
}

/// FNV-1a over every byte.
pub fn checksum(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(*b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// The frames the frame tests send: sizes below, at and above the publisher's announced
/// capacity (320×240 Gray8), padded and packed rows, every pixel format.
pub fn test_frames() -> Vec<bus::FrameHeader> {
    let mut padded = bus::FrameHeader::packed(100, 50, PixelFormat::Bgr8, 0, 0);
    padded.stride_bytes = 304;
    let shapes = [
        bus::FrameHeader::packed(320, 240, PixelFormat::Gray8, 0, 0),
        bus::FrameHeader::packed(64, 48, PixelFormat::Gray8, 0, 0),
        padded,
        // Three times the announced capacity: the shared memory has to grow.
        bus::FrameHeader::packed(640, 480, PixelFormat::Rgb8, 0, 0),
        bus::FrameHeader::packed(640, 480, PixelFormat::Gray8, 0, 0),
        bus::FrameHeader::packed(320, 240, PixelFormat::Rgb8, 0, 0),
    ];
    (0..12u64)
        .map(|i| bus::FrameHeader {
            sequence: i,
            t_ns: 1_000_000 + 33_333_333 * i,
            ..shapes[i as usize % shapes.len()]
        })
        .collect()
}

pub fn frame_len(h: &bus::FrameHeader) -> usize {
    h.stride_bytes as usize * h.height_px as usize
}
