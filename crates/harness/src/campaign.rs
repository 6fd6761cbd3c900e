//! `touchdown sim` and `touchdown campaign`.

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use config::LoadedConfig;
use flight::stats::{ErrorPercentiles, RunningStats};
use flight::{RunLog, StopToken};

use crate::episode::{self, Summary};
use crate::picture::{self, Landed};
use crate::pool::{self, Outcome, PoolOptions};

/// One landing with a live progress line; returns its summary.
pub fn run_one(
    loaded: &LoadedConfig,
    seed: u64,
    progress: bool,
    log_path: Option<&Path>,
    live_port: Option<u16>,
    stop: &StopToken,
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
    let mut log_error = None;
    let mut log = match log_path {
        Some(path) => match RunLog::create(path, &loaded.config, "sim", Some(seed), live_port) {
            Ok(log) => Some(log),
            // A log that cannot be written (a full disk) must not stop the landing: fly
            // without it, and say why in the summary.
            Err(e) if e.chain().any(|c| c.is::<std::io::Error>()) => {
                let why = format!("{e:#}");
                tracing::error!("{why}; flying without a log");
                log_error = Some(why);
                None
            }
            Err(e) => return Err(e),
        },
        None => None,
    };
    // One landing: render its frames on every core (the same frames as on one).
    episode::set_render_threads(std::thread::available_parallelism().map_or(1, |n| n.get()));
    let mut summary = episode::run(
        &loaded.config,
        &loaded.base_dir(),
        &episode,
        log.as_mut(),
        stop,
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
    summary.log_error = log_error;
    if let Some(log) = log {
        let (path, error) = log.finish_reporting(&summary);
        summary.log = Some(path);
        summary.log_error = error;
    }
    Ok(summary)
}

/// The summary for a person.
pub fn print_summary(out: &mut impl Write, s: &Summary) -> Result<()> {
    if s.landed {
        // The first ground contact; the FCU's land detector confirms it later (the Landed
        // phase below).
        writeln!(
            out,
            "landed in {:.1} s (to the first ground contact; seed {})",
            s.time_s, s.seed
        )?;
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
    if s.touchdown_speed_over_pad_mps.is_finite() {
        writeln!(
            out,
            "  speed over pad    {:.2} m/s at the first contact",
            s.touchdown_speed_over_pad_mps
        )?;
    }
    // Only the figures this mode has: over SITL the tracking figures come from the daemon
    // (none without one) and the detection time is the daemon's, not measured here.
    let px = |v: f64| {
        if v.is_finite() {
            format!("{v:.2} px")
        } else {
            "none".to_string()
        }
    };
    if s.centroid_rmse_px.is_finite() || s.detection_rmse_px.is_finite() {
        writeln!(
            out,
            "  tracking error    {} RMSE (detector alone {})",
            px(s.centroid_rmse_px),
            px(s.detection_rmse_px)
        )?;
        writeln!(
            out,
            "  detection rate    {:.1} % of the frames with the pad in view ({} frames in all)",
            s.detection_rate * 100.0,
            s.frames
        )?;
    } else {
        writeln!(
            out,
            "  tracking error    none: no tracker output matched the {} frames",
            s.frames
        )?;
    }
    let parts: Vec<String> = [
        ("render", s.frame_ms.render),
        ("detect", s.frame_ms.detect),
        ("rest", s.frame_ms.rest),
    ]
    .iter()
    .filter(|(_, ms)| ms.is_finite() && *ms > 0.0)
    .map(|(what, ms)| format!("{what} {ms:.1} ms"))
    .collect();
    writeln!(
        out,
        "  wall time         {:.1} s ({:.3} × simulated){}",
        s.wall_s,
        s.wall_s / s.time_s.max(1e-9),
        if parts.is_empty() {
            String::new()
        } else {
            format!("; per frame: {}", parts.join(", "))
        }
    )?;
    if !s.phases.is_empty() {
        writeln!(
            out,
            "  phases, s after the start (Landed: when the FCU confirmed the touchdown):"
        )?;
    }
    for (t, phase, reason) in &s.phases {
        writeln!(out, "  {t:6.1} s  {phase:?}: {reason}")?;
    }
    for (t, what) in &s.fcu_events {
        writeln!(out, "  {t:6.1} s  FCU: {what}")?;
    }
    match (&s.log, &s.log_error) {
        (Some(log), None) => writeln!(out, "  log               {}", log.display())?,
        (Some(log), Some(e)) => writeln!(
            out,
            "  log               {} (INCOMPLETE: {e})",
            log.display()
        )?,
        (None, Some(e)) => writeln!(out, "  log               none: {e}")?,
        (None, None) => {}
    }
    Ok(())
}

/// The campaign's numbers, as in the paper's Table III, over the episodes flown.
#[derive(Debug, Clone, Serialize)]
pub struct CampaignStats {
    /// Episodes asked for.
    pub episodes: usize,
    /// Episodes flown to their end (all of them unless interrupted).
    pub flown: u64,
    /// Episodes not flown because SIGINT/SIGTERM stopped the campaign (never counted as
    /// failures).
    pub not_flown: u64,
    pub landed: u64,
    /// Episodes flown that did not land.
    pub failed: u64,
    /// Landed / flown.
    pub success_rate: f64,
    pub error_x_m_mean: f64,
    pub error_x_m_std: f64,
    pub error_y_m_mean: f64,
    pub error_y_m_std: f64,
    pub error_m_mean: f64,
    pub error_m_std: f64,
    /// Exact up to [`EXACT_P95_CAP`] landed episodes, then ±0.05 mm (a 0.1 mm histogram).
    pub error_m_p95: f64,
    pub heading_error_deg_mean: f64,
    pub heading_error_deg_std: f64,
    pub time_s_mean: f64,
    pub time_s_std: f64,
    /// Speed over the pad at the first contact (what the land detector had to take; a
    /// moving deck's), m/s: NaN when none was measured. In the printed table and the CSV;
    /// not (yet) in `--json`, whose keys are those of the wheel's `campaign_stats`.
    #[serde(skip)]
    pub touchdown_speed_over_pad_mps_mean: f64,
    #[serde(skip)]
    pub touchdown_speed_over_pad_mps_std: f64,
    pub wall_s: f64,
    pub csv: String,
    pub png: String,
    /// The signal that stopped the campaign ("SIGINT", "SIGTERM"), if one did.
    pub interrupted: Option<String>,
    /// Outputs that could not be written (a full disk): each names the file and the OS's
    /// reason. The campaign flew on regardless.
    pub output_errors: Vec<String>,
}

/// One episode of a campaign as its CSV row and the Python table carry it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeRow {
    pub seed: u64,
    pub landed: bool,
    pub reason: String,
    pub time_s: f64,
    pub error_x_m: f64,
    pub error_y_m: f64,
    pub error_m: f64,
    pub heading_error_deg: f64,
    pub centroid_rmse_px: f64,
    pub detection_rmse_px: f64,
    pub detection_rate: f64,
    pub frames: u64,
    /// Horizontal speed over the pad's deck at the first contact, m/s (NaN: not landed).
    pub touchdown_speed_over_pad_mps: f64,
}

impl From<&Summary> for EpisodeRow {
    fn from(s: &Summary) -> Self {
        Self {
            seed: s.seed,
            landed: s.landed,
            reason: s.reason.clone(),
            time_s: s.time_s,
            error_x_m: s.error_x_m,
            error_y_m: s.error_y_m,
            error_m: s.error_m,
            heading_error_deg: s.heading_error_deg,
            centroid_rmse_px: s.centroid_rmse_px,
            detection_rmse_px: s.detection_rmse_px,
            detection_rate: s.detection_rate,
            frames: s.frames,
            touchdown_speed_over_pad_mps: s.touchdown_speed_over_pad_mps,
        }
    }
}

/// The campaign CSV's first line.
pub(crate) const CSV_HEADER: &str = "seed,landed,reason,time_s,error_x_m,error_y_m,error_m,heading_error_deg,centroid_rmse_px,detection_rmse_px,detection_rate,frames,touchdown_speed_over_pad_mps";

impl EpisodeRow {
    /// The row as a CSV line (without the newline).
    pub fn csv_line(&self) -> String {
        format!(
            "{},{},\"{}\",{:.3},{:.5},{:.5},{:.5},{:.3},{:.3},{:.3},{:.4},{},{:.3}",
            self.seed,
            self.landed,
            self.reason.replace('"', "'"),
            self.time_s,
            self.error_x_m,
            self.error_y_m,
            self.error_m,
            self.heading_error_deg,
            self.centroid_rmse_px,
            self.detection_rmse_px,
            self.detection_rate,
            self.frames,
            self.touchdown_speed_over_pad_mps
        )
    }
}

/// Failed episodes listed in the table (the CSV has them all).
pub(crate) const LISTED_FAILURES: usize = 20;
/// Landed episodes drawn in the picture (the first ones, in seed order).
pub(crate) const PICTURE_POINTS: usize = 10_000;
/// How far ahead of the oldest unfinished episode a worker may start one: finished episodes
/// wait in a reorder buffer of at most this many rows, so that the CSV comes out in seed order
/// and the statistics (summed in seed order) are the same for any number of workers.
const REORDER_WINDOW: usize = 1024;
/// After SIGINT/SIGTERM, how long the campaign waits for the running episodes to stop at their
/// next frame before it abandons them and prints the table: the stop must take ≤ 2 s, also on
/// a loaded machine.
const ABANDON_AFTER: Duration = Duration::from_millis(750);
/// A plain progress line at least this often when stderr is not a terminal.
const PROGRESS_LINE_EVERY: Duration = Duration::from_secs(5);

/// What `touchdown campaign` runs.
#[derive(Debug, Clone)]
pub struct CampaignOptions {
    pub episodes: usize,
    /// Seed of the first episode; episode i uses `seed + i`.
    pub seed: u64,
    pub workers: usize,
    /// Folder of the CSV and the PNG.
    pub out_dir: PathBuf,
    /// Show progress on stderr (a bar on a terminal, plain lines otherwise).
    pub progress: bool,
    /// One MCAP log per episode.
    pub log_episodes: bool,
}

/// A campaign's outcome: the statistics and what the table lists.
#[derive(Debug, Clone)]
pub struct CampaignReport {
    pub stats: CampaignStats,
    /// The first [`LISTED_FAILURES`] failed episodes: (seed, reason).
    pub failures: Vec<(u64, String)>,
    /// Episodes that were running when the campaign was interrupted (abandoned, not flown).
    pub abandoned: u64,
    /// Workers were still stopping when the table was made (interrupted): the process should
    /// end without running exit handlers, which would tear OpenCV down under them.
    pub workers_still_running: bool,
}

impl CampaignReport {
    /// 128 + the signal when interrupted (130 for SIGINT), 2 when an output could not be
    /// written, else 0 (failed landings are results, not errors).
    pub fn exit_code(&self) -> u8 {
        match self.stats.interrupted.as_deref() {
            Some("SIGTERM") => 143,
            Some(_) => 130,
            None if !self.stats.output_errors.is_empty() => 2,
            None => 0,
        }
    }
}

/// The CSV, written a line at a time and flushed, so that a reader (or a crash) sees every
/// episode finished so far. A write error (a full disk) is kept, said once, and ends the
/// writing; the campaign goes on.
struct CsvSink {
    path: PathBuf,
    file: Option<std::io::BufWriter<std::fs::File>>,
    /// Bytes of whole lines in the file.
    good_bytes: u64,
    error: Option<String>,
}

impl CsvSink {
    fn create(path: &Path) -> Result<Self> {
        let file = std::fs::File::create(path)
            .with_context(|| format!("cannot write {}", path.display()))?;
        let mut sink = Self {
            path: path.to_path_buf(),
            file: Some(std::io::BufWriter::new(file)),
            good_bytes: 0,
            error: None,
        };
        sink.line(CSV_HEADER);
        Ok(sink)
    }

    fn line(&mut self, line: &str) {
        let Some(file) = self.file.as_mut() else {
            return;
        };
        match writeln!(file, "{line}").and_then(|()| file.flush()) {
            Ok(()) => self.good_bytes += line.len() as u64 + 1,
            Err(e) => {
                let error = format!("cannot write {}: {e}", self.path.display());
                eprintln!("error: {error}; the campaign goes on, the table will follow");
                self.error = Some(error);
                // Nothing more, and whole lines only: cut off what a short write left (this
                // needs no space), without the buffer's flush on drop.
                if let Some(writer) = self.file.take() {
                    let (file, _unwritten) = writer.into_parts();
                    let _ = file.set_len(self.good_bytes);
                }
            }
        }
    }
}

/// What the finished episodes add up to, in bounded memory.
#[derive(Debug, Default)]
struct Tally {
    flown: u64,
    landed: u64,
    failed: u64,
    error_x_m: RunningStats,
    error_y_m: RunningStats,
    error_m: RunningStats,
    heading_abs_deg: RunningStats,
    time_s: RunningStats,
    touchdown_speed_mps: RunningStats,
    percentiles: ErrorPercentiles,
    failures: Vec<(u64, String)>,
    /// (north, east, total) error of the first [`PICTURE_POINTS`] landed episodes, m.
    points: Vec<(f64, f64, f64)>,
    log_errors: u64,
    first_log_error: Option<String>,
}

impl Tally {
    fn add(&mut self, row: &EpisodeRow, log_error: Option<String>) {
        self.flown += 1;
        if let Some(e) = log_error {
            self.log_errors += 1;
            self.first_log_error.get_or_insert(e);
        }
        if !row.landed {
            self.failed += 1;
            if self.failures.len() < LISTED_FAILURES {
                self.failures.push((row.seed, row.reason.clone()));
            }
            return;
        }
        self.landed += 1;
        self.error_x_m.push(row.error_x_m);
        self.error_y_m.push(row.error_y_m);
        self.error_m.push(row.error_m);
        self.heading_abs_deg.push(row.heading_error_deg.abs());
        self.time_s.push(row.time_s);
        if row.touchdown_speed_over_pad_mps.is_finite() {
            self.touchdown_speed_mps
                .push(row.touchdown_speed_over_pad_mps);
        }
        self.percentiles.push(row.error_m);
        if self.points.len() < PICTURE_POINTS {
            self.points
                .push((row.error_x_m, row.error_y_m, row.error_m));
        }
    }
}

/// Progress on stderr: a bar that ticks on a terminal, a plain line now and then otherwise.
enum CampaignProgress {
    Hidden,
    Bar(ProgressBar),
    Lines { last: Instant, tenths: u128 },
}

impl CampaignProgress {
    fn new(show: bool, episodes: usize) -> Self {
        if !show {
            return Self::Hidden;
        }
        if !std::io::stderr().is_terminal() {
            // A first line at once (then every 5 s or 10 %), so a log shows it started.
            let now = Instant::now();
            return Self::Lines {
                last: now.checked_sub(PROGRESS_LINE_EVERY).unwrap_or(now),
                tenths: 0,
            };
        }
        let bar = ProgressBar::new(episodes as u64);
        bar.set_style(
            ProgressStyle::with_template(
                "{spinner} {bar:30} {pos}/{len} episodes, {elapsed} ({eta} left) {msg}",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        // Episodes take seconds: tick meanwhile so that the bar does not look stuck.
        bar.enable_steady_tick(Duration::from_millis(250));
        Self::Bar(bar)
    }

    fn update(&mut self, done: u64, failed: u64, episodes: usize, started: Instant) {
        match self {
            Self::Hidden => {}
            Self::Bar(bar) => {
                bar.set_position(done);
                bar.set_message(format!("{failed} failed"));
            }
            Self::Lines { last, tenths } => {
                let now_tenths = u128::from(done) * 10 / (episodes.max(1) as u128);
                if now_tenths > *tenths || last.elapsed() >= PROGRESS_LINE_EVERY {
                    *tenths = now_tenths;
                    *last = Instant::now();
                    let elapsed_s = started.elapsed().as_secs_f64();
                    let left = if done == 0 {
                        String::new()
                    } else {
                        let per_episode_s = elapsed_s / done as f64;
                        let remaining = episodes as f64 - done as f64;
                        format!(", ~{} left", human_duration(per_episode_s * remaining))
                    };
                    eprintln!(
                        "campaign: {done}/{episodes} episodes, {failed} failed, {}{left}",
                        human_duration(elapsed_s)
                    );
                }
            }
        }
    }

    fn finish(&self) {
        if let Self::Bar(bar) = self {
            bar.finish_and_clear();
        }
    }

    fn println(&self, line: &str) {
        match self {
            Self::Bar(bar) => bar.suspend(|| eprintln!("{line}")),
            _ => eprintln!("{line}"),
        }
    }
}

/// "45 s", "5 min", "3.2 h", "12 days", "31.7 years".
fn human_duration(s: f64) -> String {
    if !s.is_finite() {
        return "?".into();
    }
    if s < 90.0 {
        format!("{s:.0} s")
    } else if s < 90.0 * 60.0 {
        format!("{:.0} min", s / 60.0)
    } else if s < 48.0 * 3600.0 {
        format!("{:.1} h", s / 3600.0)
    } else if s < 730.0 * 86400.0 {
        format!("{:.0} days", s / 86400.0)
    } else {
        format!("{:.1} years", s / (365.25 * 86400.0))
    }
}

/// What one episode of a campaign hands back: its row (None: not flown, cut short by a stop)
/// and its log's error.
type Finished = (Option<EpisodeRow>, Option<String>);

/// One episode of a campaign, on a pool worker.
fn campaign_episode(
    loaded: &LoadedConfig,
    options: &CampaignOptions,
    stop: &StopToken,
    i: usize,
) -> Finished {
    let episode_seed = options.seed.wrapping_add(i as u64);
    let log_path = options.log_episodes.then(|| {
        loaded
            .config
            .log
            .path_for("campaign", &format!("seed{episode_seed}"))
    });
    let ran = run_one(loaded, episode_seed, false, log_path.as_deref(), None, stop);
    match ran {
        // Cut short by the stop: not flown, whatever it got to.
        Ok(s) if s.reason == episode::INTERRUPTED_REASON => (None, None),
        Err(_) if stop.is_stopped() => (None, None),
        Ok(s) => {
            let log_error = s.log_error.clone();
            (Some(EpisodeRow::from(&s)), log_error)
        }
        Err(e) => (
            Some(EpisodeRow::from(&Summary::failed(
                episode_seed,
                &format!("{e:#}"),
            ))),
            None,
        ),
    }
}

/// Runs `episodes` landings with seeds `seed`, `seed + 1`, … on `workers` threads, streaming
/// each finished episode to the CSV (in seed order, flushed line by line) and into the
/// statistics, in memory that does not grow with the number of episodes. A stop (the
/// binary's SIGINT/SIGTERM) ends it within about a second: running episodes stop at their
/// next frame or are abandoned, and are not flown.
pub fn campaign(
    loaded: &LoadedConfig,
    options: &CampaignOptions,
    stop: &StopToken,
) -> Result<CampaignReport> {
    let episodes = options.episodes;
    let out_dir = &options.out_dir;
    std::fs::create_dir_all(out_dir)
        .with_context(|| format!("cannot create {}", out_dir.display()))?;
    // Each worker runs its own pipeline; OpenCV's own threads would only fight them.
    opencv::core::set_num_threads(1).context("setting OpenCV threads")?;
    let seed = options.seed;
    let csv_path = out_dir.join(format!("campaign-seed{seed}-n{episodes}.csv"));
    let png_path = out_dir.join(format!("campaign-seed{seed}-n{episodes}.png"));
    let mut csv = CsvSink::create(&csv_path)?;

    let start = Instant::now();
    let mut progress = CampaignProgress::new(options.progress, episodes);
    let mut tally = Tally::default();
    let mut cut_short = 0u64;
    let mut said_stopping = false;
    // (flown, failed) for the progress line: the tick reads what the results wrote.
    let progress_counts = std::cell::Cell::new((0u64, 0u64));
    let job = {
        let (loaded, options, stop) = (loaded.clone(), options.clone(), stop.clone());
        move |i| campaign_episode(&loaded, &options, &stop, i)
    };
    let pool_options = PoolOptions {
        workers: options.workers,
        jobs: episodes,
        reorder_window: REORDER_WINDOW,
        abandon_after: Some(ABANDON_AFTER),
    };
    let end = pool::run(
        pool_options,
        stop,
        job,
        |i, outcome| {
            let (row, log_error) = match outcome {
                Outcome::Done(finished) => finished,
                // A panic is one failed episode, not a campaign that waits for its row.
                Outcome::Panicked(what) => {
                    let failed = Summary::failed(
                        seed.wrapping_add(i as u64),
                        &format!("panicked: {what}"),
                    );
                    (Some(EpisodeRow::from(&failed)), None)
                }
            };
            cut_short += u64::from(row.is_none());
            emit(&mut tally, &mut csv, row, log_error);
            progress_counts.set((tally.flown, tally.failed));
        },
        || {
            if stop.is_stopped() && !said_stopping {
                said_stopping = true;
                progress.println(&format!(
                    "campaign: {}: stopping; the running episodes are not flown (again to quit at once)",
                    signal_name(stop.signal())
                ));
            }
            let (flown, failed) = progress_counts.get();
            progress.update(flown, failed, episodes, start);
        },
    )
    .context("starting a campaign worker")?;
    progress.finish();
    let interrupted = stop.is_stopped();
    // Workers still running are left to stop at their next frame: the process ends with the
    // table.
    let abandoned = (end.started as u64).saturating_sub(end.finished as u64) + cut_short;
    let all_reported = end.all_reported;
    let wall_s = start.elapsed().as_secs_f64();

    let mut output_errors = Vec::new();
    if let Some(e) = csv.error.take() {
        output_errors.push(e);
    }
    let landed = Landed {
        points: &tally.points,
        landed: tally.landed,
        flown: tally.flown,
    };
    if let Err(e) = picture::write_png(loaded, &png_path, &landed) {
        output_errors.push(format!("{e:#}"));
    }
    if let Some(first) = &tally.first_log_error {
        output_errors.push(format!(
            "{} episode logs could not be written in full; the first: {first}",
            tally.log_errors
        ));
    }
    let (exm, exs) = tally.error_x_m.mean_std();
    let (eym, eys) = tally.error_y_m.mean_std();
    let (em, es) = tally.error_m.mean_std();
    let (hm, hs) = tally.heading_abs_deg.mean_std();
    let (tm, ts) = tally.time_s.mean_std();
    let (vm, vs) = tally.touchdown_speed_mps.mean_std();
    let stats = CampaignStats {
        episodes,
        flown: tally.flown,
        not_flown: episodes as u64 - tally.flown,
        landed: tally.landed,
        failed: tally.failed,
        success_rate: tally.landed as f64 / tally.flown.max(1) as f64,
        error_x_m_mean: exm,
        error_x_m_std: exs,
        error_y_m_mean: eym,
        error_y_m_std: eys,
        error_m_mean: em,
        error_m_std: es,
        error_m_p95: tally.percentiles.percentile(95.0),
        heading_error_deg_mean: hm,
        heading_error_deg_std: hs,
        time_s_mean: tm,
        time_s_std: ts,
        touchdown_speed_over_pad_mps_mean: vm,
        touchdown_speed_over_pad_mps_std: vs,
        wall_s,
        csv: csv_path.display().to_string(),
        png: png_path.display().to_string(),
        interrupted: interrupted.then(|| signal_name(stop.signal()).to_string()),
        output_errors,
    };
    Ok(CampaignReport {
        stats,
        failures: std::mem::take(&mut tally.failures),
        abandoned,
        workers_still_running: !all_reported,
    })
}

fn signal_name(signal: Option<usize>) -> &'static str {
    match signal {
        Some(15) => "SIGTERM",
        _ => "SIGINT",
    }
}

/// A finished episode, in seed order, into the CSV and the statistics (None: not flown).
fn emit(tally: &mut Tally, csv: &mut CsvSink, row: Option<EpisodeRow>, log_error: Option<String>) {
    if let Some(row) = row {
        csv.line(&row.csv_line());
        tally.add(&row, log_error);
    }
}

/// The table for a person, like the paper's Table III.
pub fn print_campaign(out: &mut impl Write, report: &CampaignReport) -> Result<()> {
    let s = &report.stats;
    if s.not_flown == 0 {
        writeln!(
            out,
            "{} episodes, {} landed ({:.1} %), {:.0} s wall",
            s.episodes,
            s.landed,
            s.success_rate * 100.0,
            s.wall_s
        )?;
    } else {
        writeln!(
            out,
            "{} of {} episodes flown, {} landed ({:.1} % of those flown), {:.0} s wall",
            s.flown,
            s.episodes,
            s.landed,
            s.success_rate * 100.0,
            s.wall_s
        )?;
        writeln!(
            out,
            "interrupted by {}: {} episodes not flown ({} in flight, abandoned; {} never started), not counted as failures",
            s.interrupted.as_deref().unwrap_or("a signal"),
            s.not_flown,
            report.abandoned,
            s.not_flown.saturating_sub(report.abandoned)
        )?;
    }
    writeln!(
        out,
        "{:<22} {:>10} {:>10}",
        "touchdown (landed)", "mean", "std"
    )?;
    // One line a figure: its label, mean, std and how many decimals it is worth.
    let rows = [
        ("error north (m)", s.error_x_m_mean, s.error_x_m_std, 4),
        ("error east (m)", s.error_y_m_mean, s.error_y_m_std, 4),
        ("error (m)", s.error_m_mean, s.error_m_std, 4),
        (
            "|heading error| (°)",
            s.heading_error_deg_mean,
            s.heading_error_deg_std,
            3,
        ),
        ("time (s)", s.time_s_mean, s.time_s_std, 2),
        (
            "speed over pad (m/s)",
            s.touchdown_speed_over_pad_mps_mean,
            s.touchdown_speed_over_pad_mps_std,
            3,
        ),
    ];
    for (label, mean, std, p) in rows {
        writeln!(out, "{label:<22} {mean:>10.p$} {std:>10.p$}")?;
    }
    writeln!(out, "error p95: {:.4} m", s.error_m_p95)?;
    if s.failed > 0 {
        writeln!(
            out,
            "failed episodes (rerun one with `touchdown sim --seed N`):"
        )?;
        for (seed, reason) in &report.failures {
            writeln!(out, "  seed {seed}: {reason}")?;
        }
        let more = s.failed.saturating_sub(report.failures.len() as u64);
        if more > 0 {
            writeln!(out, "  and {more} more, see the CSV")?;
        }
    }
    writeln!(out, "every episode: {}\npicture: {}", s.csv, s.png)?;
    for e in &s.output_errors {
        writeln!(out, "not written: {e}")?;
    }
    Ok(())
}

/// Where campaign outputs go by default.
pub fn default_out_dir() -> PathBuf {
    PathBuf::from("runs")
}
