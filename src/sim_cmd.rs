//! `touchdown sim` and `touchdown campaign`.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use opencv::core::{self, Mat, Point, Scalar};
use opencv::imgproc;
use opencv::prelude::*;
use serde::Serialize;

use crate::config::LoadedConfig;
use crate::episode::{self, Summary};
use crate::runlog::RunLog;

/// One landing with a live progress line; returns its summary.
pub fn run_one(
    loaded: &LoadedConfig,
    seed: u64,
    progress: bool,
    log_path: Option<&Path>,
    live_port: Option<u16>,
) -> Result<Summary> {
    let episode = loaded.config.scenario.sample(seed);
    let bar = if progress {
        ProgressBar::new_spinner()
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template("{spinner} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_spinner()),
    );
    let start = Instant::now();
    let mut log = match log_path {
        Some(path) => Some(RunLog::create(
            path,
            &loaded.config,
            "sim",
            Some(seed),
            live_port,
        )?),
        None => None,
    };
    let mut summary = episode::run(
        &loaded.config,
        &loaded.base_dir(),
        &episode,
        log.as_mut(),
        |p| {
            bar.set_message(format!(
                "t {:5.1} s  {:<8}  height {:4.2} m  error {:5.3} m",
                p.t_s,
                format!("{:?}", p.phase),
                p.height_m,
                p.error_m
            ));
            bar.tick();
        },
    )?;
    bar.finish_and_clear();
    summary.wall_s = start.elapsed().as_secs_f64();
    if let Some(log) = log {
        summary.log = Some(log.finish(&summary)?);
    }
    Ok(summary)
}

/// The summary for a person.
pub fn print_summary(out: &mut impl Write, s: &Summary) -> Result<()> {
    if s.landed {
        writeln!(out, "landed in {:.1} s (seed {})", s.time_s, s.seed)?;
    } else {
        writeln!(
            out,
            "did not land: {} (seed {}, after {:.1} s)",
            s.reason, s.seed, s.time_s
        )?;
    }
    writeln!(
        out,
        "  touchdown error   {:.3} m (north {:+.3} m, east {:+.3} m)",
        s.error_m, s.error_x_m, s.error_y_m
    )?;
    writeln!(out, "  heading error     {:+.2}°", s.heading_error_deg)?;
    writeln!(
        out,
        "  tracking error    {:.2} px RMSE (detector alone {:.2} px)",
        s.centroid_rmse_px, s.detection_rmse_px
    )?;
    writeln!(
        out,
        "  detection rate    {:.1} % of {} frames with the pad in view",
        s.detection_rate * 100.0,
        s.frames
    )?;
    writeln!(
        out,
        "  wall time         {:.1} s ({:.3} × simulated); per frame: render {:.1} ms, detect {:.1} ms, rest {:.1} ms",
        s.wall_s,
        s.wall_s / s.time_s.max(1e-9),
        s.frame_ms.render,
        s.frame_ms.detect,
        s.frame_ms.rest
    )?;
    for (t, phase, reason) in &s.phases {
        writeln!(out, "  {t:6.1} s  {phase:?}: {reason}")?;
    }
    for (t, what) in &s.fcu_events {
        writeln!(out, "  {t:6.1} s  FCU: {what}")?;
    }
    if let Some(log) = &s.log {
        writeln!(out, "  log               {}", log.display())?;
    }
    Ok(())
}

/// The campaign's numbers, as in the paper's Table III.
#[derive(Debug, Clone, Serialize)]
pub struct CampaignStats {
    pub episodes: usize,
    pub landed: usize,
    pub success_rate: f64,
    pub error_x_m_mean: f64,
    pub error_x_m_std: f64,
    pub error_y_m_mean: f64,
    pub error_y_m_std: f64,
    pub error_m_mean: f64,
    pub error_m_std: f64,
    pub error_m_p95: f64,
    pub heading_error_deg_mean: f64,
    pub heading_error_deg_std: f64,
    pub time_s_mean: f64,
    pub time_s_std: f64,
    pub wall_s: f64,
    pub csv: String,
    pub png: String,
}

/// Mean and (population) standard deviation; NaN for no values.
pub fn mean_std(v: &[f64]) -> (f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n;
    (m, var.sqrt())
}

/// The `p`-th percentile (nearest rank on `p/100 · (n − 1)`, rounded); NaN for no values.
pub fn percentile(v: &[f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let idx = ((p / 100.0) * (s.len() - 1) as f64).round() as usize;
    s[idx.min(s.len() - 1)]
}

/// Runs `episodes` landings with seeds `seed`, `seed + 1`, … on `workers` threads.
pub fn campaign(
    loaded: &LoadedConfig,
    episodes: usize,
    seed: u64,
    workers: usize,
    out_dir: &Path,
    progress: bool,
    log_episodes: bool,
) -> Result<(Vec<Summary>, CampaignStats)> {
    std::fs::create_dir_all(out_dir)
        .with_context(|| format!("cannot create {}", out_dir.display()))?;
    // Each worker runs its own pipeline; OpenCV's own threads would only fight them.
    opencv::core::set_num_threads(1).context("setting OpenCV threads")?;
    let bar = if progress {
        ProgressBar::new(episodes as u64)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} episodes, {elapsed} ({eta} left) {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Result<Summary, String>>>> = Mutex::new(vec![None; episodes]);
    let failures = AtomicUsize::new(0);
    let start = Instant::now();
    std::thread::scope(|scope| {
        for _ in 0..workers.max(1) {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    if i >= episodes {
                        break;
                    }
                    let episode_seed = seed.wrapping_add(i as u64);
                    let log_path = log_episodes.then(|| {
                        loaded
                            .config
                            .log
                            .path_for("campaign", &format!("seed{episode_seed}"))
                    });
                    let r = run_one(loaded, episode_seed, false, log_path.as_deref(), None)
                        .map_err(|e| format!("{e:#}"));
                    if !matches!(&r, Ok(s) if s.landed) {
                        failures.fetch_add(1, Ordering::Relaxed);
                    }
                    if let Ok(mut all) = results.lock() {
                        all[i] = Some(r);
                    }
                    bar.set_message(format!("{} failed", failures.load(Ordering::Relaxed)));
                    bar.inc(1);
                }
            });
        }
    });
    bar.finish_and_clear();
    let wall_s = start.elapsed().as_secs_f64();
    let results = results
        .into_inner()
        .map_err(|_| anyhow::anyhow!("a campaign worker panicked"))?;
    let mut summaries = Vec::with_capacity(episodes);
    for (i, r) in results.into_iter().enumerate() {
        match r {
            Some(Ok(s)) => summaries.push(s),
            Some(Err(e)) => summaries.push(Summary::failed(seed.wrapping_add(i as u64), &e)),
            None => anyhow::bail!("episode {i} did not run"),
        }
    }
    let ok: Vec<&Summary> = summaries.iter().filter(|s| s.landed).collect();
    let col = |f: fn(&Summary) -> f64| ok.iter().map(|s| f(s)).collect::<Vec<f64>>();
    let (exm, exs) = mean_std(&col(|s| s.error_x_m));
    let (eym, eys) = mean_std(&col(|s| s.error_y_m));
    let (em, es) = mean_std(&col(|s| s.error_m));
    let (hm, hs) = mean_std(&col(|s| s.heading_error_deg.abs()));
    let (tm, ts) = mean_std(&col(|s| s.time_s));
    let csv = out_dir.join(format!("campaign-seed{seed}-n{episodes}.csv"));
    write_csv(&csv, &summaries)?;
    let png = out_dir.join(format!("campaign-seed{seed}-n{episodes}.png"));
    write_png(loaded, &png, &summaries)?;
    let stats = CampaignStats {
        episodes,
        landed: ok.len(),
        success_rate: ok.len() as f64 / episodes.max(1) as f64,
        error_x_m_mean: exm,
        error_x_m_std: exs,
        error_y_m_mean: eym,
        error_y_m_std: eys,
        error_m_mean: em,
        error_m_std: es,
        error_m_p95: percentile(&col(|s| s.error_m), 95.0),
        heading_error_deg_mean: hm,
        heading_error_deg_std: hs,
        time_s_mean: tm,
        time_s_std: ts,
        wall_s,
        csv: csv.display().to_string(),
        png: png.display().to_string(),
    };
    Ok((summaries, stats))
}

/// The table for a person, like the paper's Table III.
pub fn print_campaign(
    out: &mut impl Write,
    summaries: &[Summary],
    s: &CampaignStats,
) -> Result<()> {
    writeln!(
        out,
        "{} episodes, {} landed ({:.1} %), {:.0} s wall",
        s.episodes,
        s.landed,
        s.success_rate * 100.0,
        s.wall_s
    )?;
    writeln!(
        out,
        "{:<22} {:>10} {:>10}",
        "touchdown (landed)", "mean", "std"
    )?;
    writeln!(
        out,
        "{:<22} {:>10.4} {:>10.4}",
        "error north (m)", s.error_x_m_mean, s.error_x_m_std
    )?;
    writeln!(
        out,
        "{:<22} {:>10.4} {:>10.4}",
        "error east (m)", s.error_y_m_mean, s.error_y_m_std
    )?;
    writeln!(
        out,
        "{:<22} {:>10.4} {:>10.4}",
        "error (m)", s.error_m_mean, s.error_m_std
    )?;
    writeln!(
        out,
        "{:<22} {:>10.3} {:>10.3}",
        "|heading error| (°)", s.heading_error_deg_mean, s.heading_error_deg_std
    )?;
    writeln!(
        out,
        "{:<22} {:>10.2} {:>10.2}",
        "time (s)", s.time_s_mean, s.time_s_std
    )?;
    writeln!(out, "error p95: {:.4} m", s.error_m_p95)?;
    let failed: Vec<&Summary> = summaries.iter().filter(|x| !x.landed).collect();
    if !failed.is_empty() {
        writeln!(
            out,
            "failed episodes (rerun one with `touchdown sim --seed N`):"
        )?;
        for f in failed {
            writeln!(out, "  seed {}: {}", f.seed, f.reason)?;
        }
    }
    writeln!(out, "every episode: {}\npicture: {}", s.csv, s.png)?;
    Ok(())
}

fn write_csv(path: &Path, summaries: &[Summary]) -> Result<()> {
    let mut f = std::io::BufWriter::new(
        std::fs::File::create(path).with_context(|| format!("cannot write {}", path.display()))?,
    );
    writeln!(
        f,
        "seed,landed,reason,time_s,error_x_m,error_y_m,error_m,heading_error_deg,centroid_rmse_px,detection_rmse_px,detection_rate,frames"
    )?;
    for s in summaries {
        let reason = s.reason.replace('"', "'");
        writeln!(
            f,
            "{},{},\"{}\",{:.3},{:.5},{:.5},{:.5},{:.3},{:.3},{:.3},{:.4},{}",
            s.seed,
            s.landed,
            reason,
            s.time_s,
            s.error_x_m,
            s.error_y_m,
            s.error_m,
            s.heading_error_deg,
            s.centroid_rmse_px,
            s.detection_rmse_px,
            s.detection_rate,
            s.frames
        )?;
    }
    f.flush()?;
    Ok(())
}

/// Touchdown points over the pad (top view) and the error histogram.
fn write_png(loaded: &LoadedConfig, path: &Path, summaries: &[Summary]) -> Result<()> {
    const SIDE: i32 = 480;
    let side_m = loaded.config.pad.side_m;
    // Show a square of 0.2 m around the pad centre (or the spread, if wider), so centimetres show.
    let spread = summaries
        .iter()
        .filter(|s| s.landed)
        .map(|s| s.error_m)
        .fold(0.0, f64::max);
    let half_view_m = (spread * 1.2).clamp(0.1, side_m.max(0.1));
    let px_per_m = SIDE as f64 / (2.0 * half_view_m);
    let mut canvas = Mat::new_rows_cols_with_default(
        SIDE + 40,
        SIDE * 2 + 20,
        core::CV_8UC3,
        Scalar::all(255.0),
    )?;
    // The pad itself, to scale, behind the points.
    let template = loaded.config.pad.load_template(&loaded.base_dir())?;
    let pad_px = (side_m * px_per_m).round() as i32;
    if pad_px >= 2 {
        let mut scaled = Mat::default();
        imgproc::resize(
            template.gray(),
            &mut scaled,
            core::Size::new(pad_px, pad_px),
            0.0,
            0.0,
            imgproc::INTER_AREA,
        )?;
        let mut colour = Mat::default();
        imgproc::cvt_color_def(&scaled, &mut colour, imgproc::COLOR_GRAY2BGR)?;
        // Paste the part of the pad that falls inside the view.
        let origin = SIDE / 2 - pad_px / 2;
        for y in 0..pad_px {
            let cy = origin + y + 40;
            if !(40..SIDE + 40).contains(&cy) {
                continue;
            }
            for x in 0..pad_px {
                let cx = origin + x;
                if !(0..SIDE).contains(&cx) {
                    continue;
                }
                let v = *colour.at_2d::<core::Vec3b>(y, x)?;
                // Faded, so the points stand out.
                let faded = core::Vec3b::from([v[0] / 2 + 127, v[1] / 2 + 127, v[2] / 2 + 127]);
                *canvas.at_2d_mut::<core::Vec3b>(cy, cx)? = faded;
            }
        }
    }
    let centre = Point::new(SIDE / 2, SIDE / 2 + 40);
    imgproc::draw_marker(
        &mut canvas,
        centre,
        Scalar::new(0.0, 0.0, 0.0, 0.0),
        imgproc::MARKER_CROSS,
        20,
        1,
        imgproc::LINE_AA,
    )?;
    for s in summaries.iter().filter(|s| s.landed) {
        // North up, east right.
        let p = Point::new(
            centre.x + (s.error_y_m * px_per_m).round() as i32,
            centre.y - (s.error_x_m * px_per_m).round() as i32,
        );
        imgproc::circle(
            &mut canvas,
            p,
            3,
            Scalar::new(200.0, 60.0, 20.0, 0.0),
            -1,
            imgproc::LINE_AA,
            0,
        )?;
    }
    let text = |c: &mut Mat, s: &str, x: i32, y: i32| {
        imgproc::put_text(
            c,
            s,
            Point::new(x, y),
            imgproc::FONT_HERSHEY_SIMPLEX,
            0.5,
            Scalar::all(0.0),
            1,
            imgproc::LINE_AA,
            false,
        )
    };
    text(
        &mut canvas,
        &format!(
            "touchdown points (north up), view {:.2} m across",
            2.0 * half_view_m
        ),
        8,
        24,
    )?;
    // Histogram of the touchdown error.
    let errors: Vec<f64> = summaries
        .iter()
        .filter(|s| s.landed)
        .map(|s| s.error_m)
        .collect();
    let max_e = errors.iter().copied().fold(0.0, f64::max).max(0.01);
    const BINS: usize = 20;
    let mut counts = [0usize; BINS];
    for e in &errors {
        counts[((e / max_e) * (BINS as f64 - 1.0)).round() as usize] += 1;
    }
    let top = counts.iter().copied().max().unwrap_or(1).max(1);
    let (x0, y0, w, h) = (SIDE + 40, SIDE + 10, SIDE - 40, SIDE - 60);
    for (i, c) in counts.iter().enumerate() {
        let bw = w / BINS as i32;
        let bh = (*c as f64 / top as f64 * h as f64) as i32;
        let r = core::Rect::new(x0 + i as i32 * bw, y0 - bh, bw - 2, bh);
        imgproc::rectangle(
            &mut canvas,
            r,
            Scalar::new(200.0, 60.0, 20.0, 0.0),
            -1,
            imgproc::LINE_8,
            0,
        )?;
    }
    imgproc::line(
        &mut canvas,
        Point::new(x0, y0),
        Point::new(x0 + w, y0),
        Scalar::all(0.0),
        1,
        imgproc::LINE_8,
        0,
    )?;
    text(
        &mut canvas,
        &format!(
            "touchdown error, 0 to {:.3} m ({} landed of {})",
            max_e,
            errors.len(),
            summaries.len()
        ),
        x0,
        24,
    )?;
    text(&mut canvas, "0", x0, y0 + 18)?;
    text(&mut canvas, &format!("{max_e:.3} m"), x0 + w - 50, y0 + 18)?;
    crate::detect_cmd::write_image(path, &canvas)
}

/// Where campaign outputs go by default.
pub fn default_out_dir() -> PathBuf {
    PathBuf::from("runs")
}
