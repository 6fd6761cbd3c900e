//! `touchdown bench --board`: will this board keep up? The daemon's frame path (detect →
//! track → control, with its window search) over a rendered descent at 320×240 and 640×480,
//! on one core with one OpenCV thread, beside the same frames searched whole every time.
//! Prints frames per second, the headroom over the camera's rate, and memory.

use std::time::Instant;

use anyhow::{Context, Result, bail};
use detect::PadTemplate;
use detect::scene::{PadPose, SceneSpec, render};
use msgs::{LandedState, Telemetry};
use serde::Serialize;

use config::Config;
use flight::pipeline::{FrameInput, Pipeline};
use flight::stats::{percentile, proc_status_mb};

/// The sizes a board is checked at.
pub(crate) const BOARD_SIZES_PX: [(u32, u32); 2] = [(320, 240), (640, 480)];
/// Every this many frames the pad is out of view: the window misses and the whole frame is
/// searched, the frame path's worst case.
const MISS_EVERY: usize = 25;

/// One size's figures.
#[derive(Debug, Clone, Serialize)]
pub struct BoardResult {
    pub width_px: u32,
    pub height_px: u32,
    pub frames: usize,
    /// Frames with the pad in view, and how many of them gave it.
    pub frames_with_pad: usize,
    pub found: usize,
    /// Time of one frame through the pipeline, ms.
    pub median_ms: f64,
    pub p95_ms: f64,
    pub max_ms: f64,
    /// 1 / median and 1 / p95.
    pub frames_per_s: f64,
    pub frames_per_s_p95: f64,
    pub camera_rate_hz: f64,
    /// frames_per_s_p95 / camera_rate_hz: above 1 the board keeps up with 19 frames in 20.
    pub headroom: f64,
    pub keeps_up: bool,
    /// The baseline: the same frames, each searched whole (no window around the tracked pad).
    pub baseline_median_ms: f64,
    /// Peak resident memory of this process (VmHWM), MB, since this size's frame path began
    /// (since the start where the kernel cannot reset the peak): the binary's libraries, the
    /// template's features and the frame path.
    pub peak_rss_mb: f64,
    /// What the frame path added at its peak over the memory before the first frame, MB
    /// (None where the kernel cannot reset the peak).
    pub frame_path_peak_mb: Option<f64>,
}

/// What a board check ran on.
#[derive(Debug, Clone, Serialize)]
pub struct BoardReport {
    /// The CPU the check was pinned to (None: pinning failed, all cores were used).
    pub cpu: Option<usize>,
    pub opencv_threads: i32,
    pub detector: String,
    pub results: Vec<BoardResult>,
}

/// Resets VmHWM to the current RSS (Linux ≥ 4.0); false where it cannot.
fn reset_peak_rss() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

/// Pins this thread (the whole check runs on it) to one CPU of those it may use.
fn pin_to_one_cpu() -> Option<usize> {
    // SAFETY: cpu_set_t is plain data; the calls get its size and a valid pointer.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return None;
        }
        let cpu = (0..libc::CPU_SETSIZE as usize).find(|&c| libc::CPU_ISSET(c, &set))?;
        let mut one: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut one);
        (libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &one) == 0)
            .then_some(cpu)
    }
}

/// Frame `i` of a descent of `n` frames at `width × height`: the pad small and off-centre at
/// first (acquired by a whole-frame search), then larger and centred; out of view every
/// `MISS_EVERY` frames.
fn descent_frame(width: u32, height: u32, i: usize, n: usize) -> SceneSpec {
    let u = i as f64 / (n.max(2) - 1) as f64;
    let (w, h) = (f64::from(width), f64::from(height));
    // From about 8 m to about 1 m with the default camera: 8 % to 60 % of the height.
    let size_px = h * 0.08 * (0.6f64 / 0.08).powf(u);
    let off = 0.3 * (1.0 - u);
    let pad = (i % MISS_EVERY != MISS_EVERY - 1).then_some(PadPose {
        centre_px: [w * (0.5 + off), h * (0.5 - off)],
        size_px,
        yaw_deg: 30.0 - 20.0 * u,
        tilt_deg: 5.0,
        tilt_axis_deg: 40.0,
    });
    let mut spec = SceneSpec::new(width, height, pad);
    spec.seed = i as u64 + 1;
    spec
}

/// Runs the board check: `frames` frames at each size in [`BOARD_SIZES_PX`].
pub fn run(config: &Config, template: &PadTemplate, frames: usize) -> Result<BoardReport> {
    if frames < 2 {
        bail!("--frames {frames}: the board check needs at least 2");
    }
    let cpu = pin_to_one_cpu();
    opencv::core::set_num_threads(1).context("setting OpenCV to one thread")?;
    let opencv_threads = opencv::core::get_num_threads().unwrap_or(-1);
    let custom_template = config
        .pad
        .template
        .is_some()
        .then(|| template.gray().clone());
    let mut results = Vec::new();
    for (width_px, height_px) in BOARD_SIZES_PX {
        let mut sized = config.clone();
        sized.camera.width_px = width_px;
        sized.camera.height_px = height_px;
        let mut whole = sized.clone();
        whole.detector.roi.enabled = false;
        let mut ours = Pipeline::new(&sized, template)?;
        let mut baseline = Pipeline::new(&whole, template)?;
        let period_ns = (1e9 / sized.camera.rate_hz).round() as u64;
        let fx_px = sized.camera.focal_x_px();
        let input = |i: usize, size_px: Option<f64>| FrameInput {
            t_ns: (i as u64 + 1) * period_ns,
            sequence: i as u64,
            telemetry: Telemetry {
                t_ns: (i as u64 + 1) * period_ns,
                link_ok: true,
                armed: true,
                offboard: true,
                landed: LandedState::InAir,
                height_m: size_px.map(|s| sized.pad.side_m * fx_px / s),
                ..Telemetry::default()
            },
        };
        let scene_of = |i: usize| -> Result<detect::scene::Scene> {
            Ok(render(
                &descent_frame(width_px, height_px, i, frames),
                custom_template.as_ref(),
            )?)
        };
        // Our frame path alone first, for its memory; then ours and the baseline
        // interleaved frame by frame, for the times.
        // The first frame rendered before the peak is reset: the renderer's own buffers are
        // not the frame path's.
        let mut first = Some(scene_of(0)?);
        let rss_before_mb = proc_status_mb("VmRSS:");
        let can_reset = reset_peak_rss();
        let mut found = 0usize;
        let mut with_pad = 0usize;
        for i in 0..frames {
            let scene = match first.take() {
                Some(scene) => scene,
                None => scene_of(i)?,
            };
            let size = descent_frame(width_px, height_px, i, frames)
                .pad
                .map(|p| p.size_px);
            let result = ours.on_frame(&scene.frame()?, &input(i, size));
            if scene.centre_px.is_some() {
                with_pad += 1;
                found += usize::from(result.observation.is_some());
            }
        }
        let frame_path_peak_mb = match (can_reset, proc_status_mb("VmHWM:"), rss_before_mb) {
            (true, Some(peak), Some(before)) => Some((peak - before).max(0.0)),
            _ => None,
        };
        let mut ours = Pipeline::new(&sized, template)?;
        let (mut ours_ms, mut base_ms) = (Vec::new(), Vec::new());
        for i in 0..frames {
            let scene = scene_of(i)?;
            let size = descent_frame(width_px, height_px, i, frames)
                .pad
                .map(|p| p.size_px);
            let frame = scene.frame()?;
            let start = Instant::now();
            std::hint::black_box(ours.on_frame(&frame, &input(i, size)));
            ours_ms.push(start.elapsed().as_secs_f64() * 1e3);
            let start = Instant::now();
            std::hint::black_box(baseline.on_frame(&frame, &input(i, size)));
            base_ms.push(start.elapsed().as_secs_f64() * 1e3);
        }
        ours_ms.sort_by(f64::total_cmp);
        base_ms.sort_by(f64::total_cmp);
        let median_ms = percentile(&ours_ms, 50.0);
        let p95_ms = percentile(&ours_ms, 95.0);
        let frames_per_s_p95 = 1e3 / p95_ms;
        let headroom = frames_per_s_p95 / sized.camera.rate_hz;
        results.push(BoardResult {
            width_px,
            height_px,
            frames,
            frames_with_pad: with_pad,
            found,
            median_ms,
            p95_ms,
            max_ms: ours_ms.last().copied().unwrap_or(f64::NAN),
            frames_per_s: 1e3 / median_ms,
            frames_per_s_p95,
            camera_rate_hz: sized.camera.rate_hz,
            headroom,
            keeps_up: headroom >= 1.0,
            baseline_median_ms: percentile(&base_ms, 50.0),
            peak_rss_mb: proc_status_mb("VmHWM:").unwrap_or(f64::NAN),
            frame_path_peak_mb,
        });
    }
    Ok(BoardReport {
        cpu,
        opencv_threads,
        detector: config.detector.kind.name().to_string(),
        results,
    })
}

/// The report as a table, with a verdict a user can act on.
pub fn print(out: &mut impl std::io::Write, report: &BoardReport) -> std::io::Result<()> {
    writeln!(
        out,
        "board check: {}, {} OpenCV thread(s), {} detector",
        report
            .cpu
            .map_or("all cores (could not pin to one)".to_string(), |c| format!(
                "one core (CPU {c})"
            )),
        report.opencv_threads,
        report.detector
    )?;
    writeln!(
        out,
        "{:<9} {:>9} {:>9} {:>9} {:>10} {:>9} {:>10} {:>11} {:>13}",
        "size",
        "frames/s",
        "median",
        "p95",
        "headroom",
        "found",
        "peak RSS",
        "frame path",
        "whole-frame"
    )?;
    for r in &report.results {
        writeln!(
            out,
            "{:<9} {:>9.0} {:>6.1} ms {:>6.1} ms {:>7.1}× {:>4}/{:<4} {:>7.1} MB {:>11} {:>10.1} ms",
            format!("{}×{}", r.width_px, r.height_px),
            r.frames_per_s,
            r.median_ms,
            r.p95_ms,
            r.headroom,
            r.found,
            r.frames_with_pad,
            r.peak_rss_mb,
            r.frame_path_peak_mb
                .map_or("?".to_string(), |m| format!("+{m:.1} MB")),
            r.baseline_median_ms
        )?;
    }
    writeln!(
        out,
        "headroom: frames per second at the 95th percentile over the camera's {} Hz; whole-frame: the same frames searched whole every time (the baseline)",
        report
            .results
            .first()
            .map_or(f64::NAN, |r| r.camera_rate_hz)
    )?;
    for r in &report.results {
        let size = format!("{}×{}", r.width_px, r.height_px);
        if r.keeps_up {
            writeln!(
                out,
                "{size}: keeps up, with {:.1}× to spare on one core",
                r.headroom
            )?;
        } else {
            writeln!(
                out,
                "{size}: too slow on one core ({:.1} frames/s at p95 for a {} Hz camera): lower camera.rate_hz, use the smaller size, or detector.kind = \"orb\"",
                r.frames_per_s_p95, r.camera_rate_hz
            )?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn the_descent_starts_far_ends_close_and_misses_on_schedule() {
        let first = descent_frame(640, 480, 0, 100).pad.unwrap();
        // Frame 99 is out of view (the 4th miss); 98 is the closest with the pad.
        let last = descent_frame(640, 480, 98, 100).pad.unwrap();
        assert!(first.size_px < 40.0 && last.size_px > 270.0);
        assert!((last.centre_px[0] - 320.0).abs() < 3.0);
        assert!(descent_frame(640, 480, MISS_EVERY - 1, 100).pad.is_none());
        assert_eq!(
            (0..100)
                .filter(|&i| descent_frame(640, 480, i, 100).pad.is_none())
                .count(),
            4
        );
    }
}
