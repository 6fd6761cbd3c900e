//! `touchdown replay` and `touchdown log info`: read a run's log back. Replay feeds the logged
//! frames and telemetry through detect → track → control again. With the logged config it must
//! give every logged observation, track state and command bit for bit; with another config it
//! compares the two runs' metrics (against the ground truth when the log has it).

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use detect::Frame;
use msgs::{PadObservation, Phase, TrackState, TrackStatus};
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::pipeline::{FrameInput, Pipeline};
use crate::runlog::{self, CommandRecord, TickRecord, topics};
use config::{Config, LoadedConfig};

/// Where a replay first departed from the log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Difference {
    pub t_ns: u64,
    /// The frame (None: a control tick without a frame).
    pub sequence: Option<u64>,
    pub topic: String,
    /// What the log has (null: nothing).
    pub logged: Value,
    pub replayed: Value,
}

/// Figures of one run of the pipeline over the log's frames.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    pub frames: u64,
    /// Frames with a detection / frames with the pad fully in view, by the ground truth (NaN:
    /// no truth): the `detection_rate` of `touchdown sim` and `campaign`.
    pub detection_rate: f64,
    /// Frames with a detection / frames searched (with or without the pad in view): needs no
    /// ground truth, so it is the figure for real flights.
    #[serde(default)]
    pub search_hit_rate: f64,
    /// Detector centre vs truth over the frames with the pad in view, px (NaN: no truth).
    pub detection_rmse_px: f64,
    /// Tracker centre vs truth, px (NaN: no truth).
    pub track_rmse_px: f64,
    /// Mean horizontal speed commanded, m/s.
    pub mean_speed_command_mps: f64,
    /// The phases reached, in order.
    pub phases: Vec<Phase>,
    pub final_phase: Option<Phase>,
}

/// What `touchdown replay --json` ends with.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ReplayReport {
    pub log: PathBuf,
    /// Frames replayed.
    pub frames: u64,
    /// Control ticks without a frame replayed.
    pub ticks: u64,
    /// Every observation, track state and command equal to the log's.
    pub identical: bool,
    pub first_difference: Option<Difference>,
    /// Differences in all.
    pub differences: u64,
    /// Where the config came from: "log" or a file.
    pub config: String,
    pub logged: Metrics,
    pub replayed: Metrics,
    /// The log was complete (false: cut short, e.g. a killed run, or damaged chunks skipped;
    /// the readable part was used).
    pub log_complete: bool,
    /// The log ends early (a killed run): what follows its last whole chunk is lost.
    #[serde(default)]
    pub log_cut_short: bool,
    /// Damaged chunks of the log that were skipped (their frames and results are lost; the
    /// rest was replayed).
    #[serde(default)]
    pub skipped_chunks: u64,
    /// Frames from the first damaged chunk on: replayed (for the metrics) but not compared,
    /// since the pipeline's state before them went with the chunk.
    #[serde(default)]
    pub frames_not_compared: u64,
    /// Frames the log has inputs for but no image (dropped or subsampled when recording), or no
    /// results (a log cut inside the frame): not replayed.
    pub frames_without_image: u64,
}

/// Loads a log's config (from its metadata) or another one.
pub(crate) fn config_for(
    log: &record::Log,
    path: &Path,
    other: Option<&Path>,
) -> Result<LoadedConfig> {
    if let Some(other) = other {
        return Config::load(Some(other));
    }
    let text = log
        .metadata
        .get("touchdown")
        .and_then(|m| m.get("config"))
        .with_context(|| {
            format!(
                "{} has no config in its metadata: give --config",
                path.display()
            )
        })?;
    Ok(LoadedConfig {
        config: Config::from_toml(text, &format!("{} (its metadata)", path.display()))?,
        path: None,
    })
}

enum Step<'a> {
    Frame(FrameInput, Option<&'a record::DecodedImage>),
    Tick(TickRecord),
}

/// Replays `path` (with `other_config` instead of the logged one, if given).
pub fn replay(path: &Path, other_config: Option<&Path>) -> Result<ReplayReport> {
    let log = record::read(path).context("reading the log")?;
    if let Some(error) = &log.recovery.error {
        tracing::warn!(
            "{} is incomplete ({error}): replaying the {} messages that were readable",
            path.display(),
            log.recovery.messages
        );
    }
    warn_skipped(path, &log.recovery);
    let loaded = config_for(&log, path, other_config)?;
    let config = &loaded.config;
    let template = config.pad.load_template(&loaded.base_dir())?;
    let pipeline = Pipeline::new(config, &template)?;

    let inputs: Vec<(u64, FrameInput)> = log.json(topics::INPUT)?;
    if inputs.is_empty() {
        bail!(
            "{} has no {} messages: nothing to replay",
            path.display(),
            topics::INPUT
        );
    }
    let ticks: Vec<(u64, TickRecord)> = log.json(topics::TICK)?;
    let images: Vec<record::DecodedImage> = log
        .images(topics::IMAGE)
        .collect::<Result<_, _>>()
        .context("decoding the logged camera frames")?;
    let by_time: HashMap<u64, &record::DecodedImage> =
        images.iter().map(|i| (i.log_time_ns, i)).collect();
    let mut steps: Vec<(u64, u8, Step<'_>)> = inputs
        .iter()
        .map(|(_, i)| (i.t_ns, 0, Step::Frame(*i, by_time.get(&i.t_ns).copied())))
        .chain(ticks.iter().map(|(_, t)| (t.t_ns, 1, Step::Tick(*t))))
        .collect();
    steps.sort_by_key(|(t, kind, _)| (*t, *kind));

    let logged = Logged::from_log(&log)?;
    let truth = truth_by_time(&log)?;
    let mut replayer = Replayer {
        pipeline,
        logged,
        replayed_out: Outputs::default(),
        report: ReplayReport::start(path, other_config, &log.recovery),
        compare_until_ns: compare_until_ns(&log.recovery),
        log_complete: log.recovery.complete,
    };
    for (_, _, step) in &steps {
        match step {
            Step::Frame(input, image) => replayer.frame(input, *image)?,
            Step::Tick(tick) => replayer.tick(tick)?,
        }
    }
    let Replayer {
        logged,
        replayed_out,
        mut report,
        ..
    } = replayer;
    report.replayed = replayed_out.metrics(&truth);
    report.logged = logged.outputs()?.metrics(&truth);
    Ok(report)
}

/// From the first damaged chunk on, the replayed pipeline has missed frames the logged one
/// saw: its outputs can no longer be expected to match.
fn compare_until_ns(recovery: &record::Recovery) -> u64 {
    recovery
        .skipped_chunks
        .iter()
        .map(|c| c.message_start_time_ns)
        .min()
        .unwrap_or(u64::MAX)
}

impl ReplayReport {
    /// The report of a replay of `path` before any step: identical so far, no metrics yet.
    fn start(path: &Path, other_config: Option<&Path>, recovery: &record::Recovery) -> Self {
        ReplayReport {
            log: path.to_path_buf(),
            frames: 0,
            ticks: 0,
            identical: true,
            first_difference: None,
            differences: 0,
            config: other_config.map_or("log".into(), |p| p.display().to_string()),
            logged: Metrics::default(),
            replayed: Metrics::default(),
            log_complete: recovery.complete,
            log_cut_short: recovery.error.is_some(),
            skipped_chunks: recovery.skipped_chunks.len() as u64,
            frames_not_compared: 0,
            frames_without_image: 0,
        }
    }

    /// Counts a difference from the log (the first one is kept).
    fn differ(&mut self, d: Difference) {
        self.identical = false;
        self.differences += 1;
        if self.first_difference.is_none() {
            self.first_difference = Some(d);
        }
    }
}

/// The pipeline going through a log's steps, with what it is compared against.
struct Replayer {
    pipeline: Pipeline,
    logged: Logged,
    replayed_out: Outputs,
    report: ReplayReport,
    /// Steps from this time on are replayed but not compared (see [`compare_until_ns`]).
    compare_until_ns: u64,
    /// The log was read to its end with nothing skipped.
    log_complete: bool,
}

impl Replayer {
    /// One logged frame (`image`: None when the log has none) through the pipeline, compared
    /// with what the log has for it.
    fn frame(&mut self, input: &FrameInput, image: Option<&record::DecodedImage>) -> Result<()> {
        let Some(image) = image else {
            self.report.frames_without_image += 1;
            return Ok(());
        };
        let frame = Frame::packed(&image.data, image.width_px, image.height_px, image.format)
            .with_context(|| format!("logged frame {} is not usable", input.sequence))?;
        let t = input.t_ns;
        let seq = Some(input.sequence);
        // A log cut inside a frame (its input and image written, its results not):
        // that frame has nothing to compare with.
        if !self.log_complete && self.logged.get(topics::COMMAND, t, seq) == Value::Null {
            self.report.frames_without_image += 1;
            return Ok(());
        }
        let result = self.pipeline.on_frame(&frame, input);
        self.report.frames += 1;
        let (detection, observation, track, command) = runlog::records_of(&result);
        let mine = [
            (topics::DETECTION, to_value(&detection)?),
            (topics::OBSERVATION, opt_value(observation.as_ref())?),
            (topics::TRACK, to_value(&track)?),
            (topics::COMMAND, to_value(&command)?),
        ];
        let compared = if t < self.compare_until_ns {
            &mine[..]
        } else {
            self.report.frames_not_compared += 1;
            &[]
        };
        for (topic, replayed) in compared.iter().cloned() {
            let theirs = self.logged.get(topic, t, seq);
            if theirs != replayed {
                self.report.differ(Difference {
                    t_ns: t,
                    sequence: seq,
                    topic: topic.into(),
                    logged: theirs,
                    replayed,
                });
            }
        }
        self.replayed_out.add(
            t,
            Some(detection.searched),
            observation.as_ref(),
            Some(&track),
            &command,
        );
        Ok(())
    }

    /// One logged control tick without a frame through the pipeline, its command compared
    /// with the log's.
    fn tick(&mut self, tick: &TickRecord) -> Result<()> {
        let out = self.pipeline.on_tick(tick.t_ns, &tick.telemetry);
        self.report.ticks += 1;
        let command = CommandRecord {
            t_ns: tick.t_ns,
            sequence: None,
            command: out.command,
            phase: out.phase,
            diagnostics: out.diagnostics,
        };
        let replayed = to_value(&command)?;
        let theirs = self.logged.get(topics::COMMAND, tick.t_ns, None);
        if theirs != replayed && tick.t_ns < self.compare_until_ns {
            self.report.differ(Difference {
                t_ns: tick.t_ns,
                sequence: None,
                topic: topics::COMMAND.into(),
                logged: theirs,
                replayed,
            });
        }
        self.replayed_out.add(tick.t_ns, None, None, None, &command);
        Ok(())
    }
}

/// Names each damaged chunk that reading stepped over.
fn warn_skipped(path: &Path, recovery: &record::Recovery) {
    for chunk in &recovery.skipped_chunks {
        tracing::warn!(
            "{}: skipped a damaged chunk ({chunk}); read on after it",
            path.display()
        );
    }
}

fn to_value<T: Serialize>(v: &T) -> Result<Value> {
    Ok(serde_json::to_value(v)?)
}

fn opt_value<T: Serialize>(v: Option<&T>) -> Result<Value> {
    Ok(match v {
        Some(v) => serde_json::to_value(v)?,
        None => Value::Null,
    })
}

/// The logged outputs, by topic and time (and frame, for commands).
struct Logged {
    by_key: HashMap<(&'static str, u64, Option<u64>), Value>,
}

impl Logged {
    fn from_log(log: &record::Log) -> Result<Self> {
        let mut by_key = HashMap::new();
        for topic in [
            topics::DETECTION,
            topics::OBSERVATION,
            topics::TRACK,
            topics::COMMAND,
        ] {
            for m in log.messages_on(topic) {
                let value: Value = serde_json::from_slice(&m.data).with_context(|| {
                    format!("a {topic} message at {} ns is not JSON", m.log_time_ns)
                })?;
                // Commands after a frame and after a tick can share a time: the frame tells.
                let seq = if topic == topics::COMMAND {
                    value.get("sequence").and_then(Value::as_u64)
                } else {
                    None
                };
                by_key.insert((topic, m.log_time_ns, seq), value);
            }
        }
        Ok(Self { by_key })
    }

    fn get(&self, topic: &'static str, t_ns: u64, sequence: Option<u64>) -> Value {
        let key_seq = if topic == topics::COMMAND {
            sequence
        } else {
            None
        };
        self.by_key
            .get(&(topic, t_ns, key_seq))
            .cloned()
            .unwrap_or(Value::Null)
    }

    fn outputs(&self) -> Result<Outputs> {
        let mut out = Outputs::default();
        let mut keys: Vec<_> = self
            .by_key
            .keys()
            .filter(|(topic, _, _)| *topic == topics::COMMAND)
            .copied()
            .collect();
        keys.sort_by_key(|(_, t, s)| (*t, s.is_none()));
        for key in keys {
            let (_, t, seq) = key;
            let command: CommandRecord = serde_json::from_value(self.by_key[&key].clone())?;
            let observation: Option<PadObservation> =
                match self.by_key.get(&(topics::OBSERVATION, t, None)) {
                    Some(v) => Some(serde_json::from_value(v.clone())?),
                    None => None,
                };
            let track: Option<TrackState> = match (seq, self.by_key.get(&(topics::TRACK, t, None)))
            {
                (Some(_), Some(v)) => Some(serde_json::from_value(v.clone())?),
                _ => None,
            };
            let searched = seq.map(|_| {
                self.by_key
                    .get(&(topics::DETECTION, t, None))
                    .and_then(|v| v.get("searched"))
                    .and_then(Value::as_bool)
                    .unwrap_or(true)
            });
            out.add(t, searched, observation.as_ref(), track.as_ref(), &command);
        }
        Ok(out)
    }
}

/// The logged ground truth (simulation logs): pad centre in the image and whether it was in
/// view, by frame time.
fn truth_by_time(log: &record::Log) -> Result<BTreeMap<u64, ([f64; 2], bool)>> {
    let truths: Vec<(u64, Value)> = log.json(topics::TRUTH)?;
    Ok(truths
        .into_iter()
        .filter_map(|(t, v)| {
            let c = v.get("centre_px")?.as_array()?;
            let centre = [c.first()?.as_f64()?, c.get(1)?.as_f64()?];
            let in_view = v.get("in_view")?.as_bool()?;
            Some((t, (centre, in_view)))
        })
        .collect())
}

/// Outputs of one run, to compute its metrics.
#[derive(Debug, Default)]
struct Outputs {
    frames: u64,
    searched: u64,
    /// Every frame: its time and whether the pad was found in it.
    found: Vec<(u64, bool)>,
    detections: Vec<(u64, [f64; 2])>,
    tracks: Vec<(u64, [f64; 2])>,
    speeds: Vec<f64>,
    phases: Vec<Phase>,
}

impl Outputs {
    /// One step: `searched` is None for a tick without a frame.
    fn add(
        &mut self,
        t: u64,
        searched: Option<bool>,
        observation: Option<&PadObservation>,
        track: Option<&TrackState>,
        command: &CommandRecord,
    ) {
        if let Some(searched) = searched {
            self.frames += 1;
            self.searched += u64::from(searched);
            self.found.push((t, observation.is_some()));
        }
        if let Some(o) = observation {
            self.detections.push((t, o.centre_px));
        }
        if let Some(tr) = track
            && matches!(tr.status, TrackStatus::Locked | TrackStatus::Coasting)
        {
            self.tracks.push((t, tr.centre_px));
        }
        if let msgs::Command::Velocity(v) = command.command {
            self.speeds.push(v.vx_mps.hypot(v.vy_mps));
        }
        if self.phases.last() != Some(&command.phase) {
            self.phases.push(command.phase);
        }
    }

    fn metrics(&self, truth: &BTreeMap<u64, ([f64; 2], bool)>) -> Metrics {
        let rmse = |points: &[(u64, [f64; 2])]| {
            let errors: Vec<f64> = points
                .iter()
                .filter_map(|(t, p)| {
                    let (c, in_view) = truth.get(t)?;
                    in_view.then(|| (p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2))
                })
                .collect();
            if errors.is_empty() {
                f64::NAN
            } else {
                (errors.iter().sum::<f64>() / errors.len() as f64).sqrt()
            }
        };
        // As the simulator scores it: over the frames with the pad fully in view.
        let (in_view, found_in_view) = self
            .found
            .iter()
            .filter(|(t, _)| truth.get(t).is_some_and(|(_, in_view)| *in_view))
            .fold((0u64, 0u64), |(n, k), (_, found)| {
                (n + 1, k + u64::from(*found))
            });
        Metrics {
            frames: self.frames,
            detection_rate: if in_view == 0 {
                f64::NAN
            } else {
                found_in_view as f64 / in_view as f64
            },
            search_hit_rate: if self.searched == 0 {
                0.0
            } else {
                self.detections.len() as f64 / self.searched as f64
            },
            detection_rmse_px: rmse(&self.detections),
            track_rmse_px: rmse(&self.tracks),
            mean_speed_command_mps: if self.speeds.is_empty() {
                0.0
            } else {
                self.speeds.iter().sum::<f64>() / self.speeds.len() as f64
            },
            phases: self.phases.clone(),
            final_phase: self.phases.last().copied(),
        }
    }
}

/// The two runs' metrics side by side, for a person.
pub fn print_report(out: &mut impl std::io::Write, r: &ReplayReport) -> Result<()> {
    writeln!(
        out,
        "replayed {} frames and {} ticks of {} (config: {})",
        r.frames,
        r.ticks,
        r.log.display(),
        r.config
    )?;
    if r.log_cut_short {
        writeln!(out, "  the log was cut short: replayed what was readable")?;
    }
    if r.skipped_chunks > 0 {
        writeln!(
            out,
            "  {} damaged chunk{} of the log {} skipped: the frames in {} not replayed, and \
             the {} frames after the first one replayed but not compared (the pipeline's state \
             before them was lost)",
            r.skipped_chunks,
            if r.skipped_chunks == 1 { "" } else { "s" },
            if r.skipped_chunks == 1 { "was" } else { "were" },
            if r.skipped_chunks == 1 { "it" } else { "them" },
            r.frames_not_compared,
        )?;
    }
    if r.frames_without_image > 0 {
        writeln!(
            out,
            "  {} frames have no image in the log (subsampled or dropped): not replayed",
            r.frames_without_image
        )?;
    }
    if r.identical {
        writeln!(
            out,
            "  identical: every observation, track state and command {}matches the log",
            if r.frames_not_compared > 0 {
                "compared "
            } else {
                ""
            }
        )?;
    } else if let Some(d) = &r.first_difference {
        writeln!(
            out,
            "  {} differences; the first at t = {:.3} s (frame {}), on {}:\n    logged   {}\n    replayed {}",
            r.differences,
            d.t_ns as f64 * 1e-9,
            d.sequence.map_or("-".into(), |s| s.to_string()),
            d.topic,
            d.logged,
            d.replayed
        )?;
    }
    writeln!(out, "  {:<26} {:>12} {:>12}", "", "logged", "replayed")?;
    let row = |out: &mut dyn std::io::Write, name: &str, a: String, b: String| {
        writeln!(out, "  {name:<26} {a:>12} {b:>12}")
    };
    let (a, b) = (&r.logged, &r.replayed);
    row(out, "frames", a.frames.to_string(), b.frames.to_string())?;
    row(
        out,
        "detection rate (in view)",
        format!("{:.3}", a.detection_rate),
        format!("{:.3}", b.detection_rate),
    )?;
    row(
        out,
        "search hit rate",
        format!("{:.3}", a.search_hit_rate),
        format!("{:.3}", b.search_hit_rate),
    )?;
    row(
        out,
        "detection rmse (truth), px",
        format!("{:.3}", a.detection_rmse_px),
        format!("{:.3}", b.detection_rmse_px),
    )?;
    row(
        out,
        "track rmse (truth), px",
        format!("{:.3}", a.track_rmse_px),
        format!("{:.3}", b.track_rmse_px),
    )?;
    row(
        out,
        "mean speed command, m/s",
        format!("{:.3}", a.mean_speed_command_mps),
        format!("{:.3}", b.mean_speed_command_mps),
    )?;
    let phase = |p: Option<Phase>| p.map_or_else(|| "none".to_string(), |p| format!("{p:?}"));
    row(
        out,
        "final phase",
        phase(a.final_phase),
        phase(b.final_phase),
    )?;
    Ok(())
}

/// What `touchdown log info` prints.
#[derive(Debug, Clone, Serialize)]
pub struct LogInfo {
    pub log: PathBuf,
    /// Read to its end with no chunk skipped.
    pub complete: bool,
    /// Why reading stopped before the end (a cut file).
    pub error: Option<String>,
    pub messages: u64,
    /// Damaged chunks stepped over (their messages are lost, the rest was read).
    pub skipped_chunks: Vec<SkippedChunkLine>,
    pub duration_s: f64,
    pub channels: Vec<ChannelLine>,
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
}

/// A damaged chunk `log info` reports: where it is in the file and the time it covered.
#[derive(Debug, Clone, Serialize)]
pub struct SkippedChunkLine {
    /// Byte offset of the chunk record in the file.
    pub offset: u64,
    /// Length of the record, bytes.
    pub length: u64,
    /// Log times of its first and last message (from the chunk's header), s.
    pub start_s: f64,
    pub end_s: f64,
    pub reason: String,
}

#[derive(Debug, Clone, Serialize)]
pub struct ChannelLine {
    pub topic: String,
    pub schema: String,
    pub count: u64,
}

pub fn info(path: &Path) -> Result<LogInfo> {
    // Streamed: every chunk is opened and checked (damage is what `log info` is for), none is
    // kept in memory.
    let (mut first, mut last) = (u64::MAX, 0u64);
    let log = record::scan(path, |_, log_time_ns, _| {
        first = first.min(log_time_ns);
        last = last.max(log_time_ns);
    })
    .context("reading the log")?;
    warn_skipped(path, &log.recovery);
    Ok(LogInfo {
        log: path.to_path_buf(),
        complete: log.recovery.complete,
        error: log.recovery.error.clone(),
        messages: log.recovery.messages,
        skipped_chunks: log
            .recovery
            .skipped_chunks
            .iter()
            .map(|c| SkippedChunkLine {
                offset: c.offset,
                length: c.length,
                start_s: c.message_start_time_ns as f64 * 1e-9,
                end_s: c.message_end_time_ns as f64 * 1e-9,
                reason: c.reason.clone(),
            })
            .collect(),
        duration_s: if last >= first {
            (last - first) as f64 * 1e-9
        } else {
            0.0
        },
        channels: log
            .channels
            .iter()
            .map(|c| ChannelLine {
                topic: c.topic.clone(),
                schema: c.schema_name.clone(),
                count: c.count,
            })
            .collect(),
        metadata: log.metadata.clone(),
    })
}

pub fn print_info(out: &mut impl std::io::Write, i: &LogInfo) -> Result<()> {
    writeln!(
        out,
        "{}: {} messages over {:.1} s{}",
        i.log.display(),
        i.messages,
        i.duration_s,
        if i.error.is_some() {
            " (cut short: what was readable)"
        } else {
            ""
        }
    )?;
    if let Some(e) = &i.error {
        writeln!(out, "  reading stopped at: {e}")?;
    }
    if !i.skipped_chunks.is_empty() {
        writeln!(
            out,
            "  {} damaged chunk{} skipped ({} messages are lost; the rest was read):",
            i.skipped_chunks.len(),
            if i.skipped_chunks.len() == 1 { "" } else { "s" },
            if i.skipped_chunks.len() == 1 {
                "its"
            } else {
                "their"
            }
        )?;
        for c in &i.skipped_chunks {
            writeln!(
                out,
                "    bytes {}..{}, messages {:.3}–{:.3} s: {}",
                c.offset,
                c.offset + c.length,
                c.start_s,
                c.end_s,
                c.reason
            )?;
        }
    }
    writeln!(
        out,
        "  {:<24} {:<28} {:>8}",
        "channel", "schema", "messages"
    )?;
    for c in &i.channels {
        writeln!(out, "  {:<24} {:<28} {:>8}", c.topic, c.schema, c.count)?;
    }
    for (name, record) in &i.metadata {
        for (key, value) in record {
            if key == "config" {
                writeln!(
                    out,
                    "  {name}.{key}: {} lines of TOML (--json prints it)",
                    value.lines().count()
                )?;
            } else {
                writeln!(out, "  {name}.{key}: {value}")?;
            }
        }
    }
    Ok(())
}
