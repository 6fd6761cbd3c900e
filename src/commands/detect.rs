//! `touchdown detect`: the detector on image files or generated demo scenes, one JSON line each.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use ::config::Config;
use anyhow::{Context, Result, bail};
use clap::Args;
use detect::{Detector, DetectorKind};
use tools::detect::{self as detect_tool, DetectLine, LoadedImage};

#[derive(Args, Debug)]
pub struct DetectArgs {
    /// Config file (TOML); see configs/default.toml.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Pad image to look for (overrides pad.template; default: the built-in pad).
    #[arg(long)]
    template: Option<PathBuf>,
    /// Side of the pad in metres (overrides pad.side_m).
    #[arg(long)]
    pad_size_m: Option<f64>,
    /// Feature detector (overrides detector.kind).
    #[arg(long, value_parser = parse_kind)]
    detector: Option<DetectorKind>,
    /// Run on generated scenes with known ground truth instead of files.
    #[arg(long)]
    demo: bool,
    /// Also write each image with the detection drawn on it into this folder.
    #[arg(long)]
    save: Option<PathBuf>,
    /// Images (PNG, JPEG, anything OpenCV reads).
    images: Vec<PathBuf>,
}

fn parse_kind(s: &str) -> Result<DetectorKind, String> {
    s.parse()
}

pub fn execute(args: DetectArgs) -> Result<ExitCode> {
    let mut loaded = Config::load(args.config.as_deref())?;
    if let Some(t) = args.template {
        // A path on the command line is relative to where the user is, not to the config.
        loaded.config.pad.template = Some(std::path::absolute(&t).unwrap_or(t));
    }
    if let Some(s) = args.pad_size_m {
        loaded.config.pad.side_m = s;
    }
    if let Some(k) = args.detector {
        loaded.config.detector.kind = k;
    }
    loaded.config.validate().context("command-line overrides")?;
    if args.demo != args.images.is_empty() {
        bail!("give either image files or --demo");
    }
    let template = loaded.config.pad.load_template(&loaded.base_dir())?;
    let mut detector = Detector::new(&template, loaded.config.detector.clone())?
        .with_lens(&loaded.config.camera)?;
    if let Some(dir) = &args.save {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let mut failed = 0usize;
    let mut summary = DemoSummary::default();
    let emit = |out: &mut std::io::StdoutLock<'_>, line: &DetectLine| -> Result<()> {
        writeln!(out, "{}", serde_json::to_string(line)?)?;
        Ok(())
    };
    if args.demo {
        for (name, scene) in detect_tool::demo_scenes()? {
            let frame = scene.frame()?;
            let (d, ms) = detect_tool::detect_timed(&mut detector, &frame)?;
            let mut line = DetectLine::from_detection(name.clone(), &d, ms);
            line.truth_centre_px = scene.centre_px;
            if let (Some(t), Some(c)) = (scene.centre_px, line.centre_px) {
                line.centre_error_px = Some((c[0] - t[0]).hypot(c[1] - t[1]));
            }
            summary.add(&line, scene.centre_px.is_some());
            emit(&mut out, &line)?;
            if let Some(dir) = &args.save {
                let mat = detect::scene::scene_mat(&scene)?;
                let path = detect_tool::annotated_path(dir, &name);
                detect_tool::write_image(&path, &detect_tool::annotate(&mat, &line)?)?;
            }
        }
        summary.print();
        return Ok(if summary.all_right() {
            ExitCode::SUCCESS
        } else {
            ExitCode::FAILURE
        });
    }
    for path in &args.images {
        let name = path.display().to_string();
        // Keep going: one bad file (unreadable, too large, one OpenCV fails on) must not lose
        // the results of the others. Each failure names its image.
        let detected = LoadedImage::read(path).and_then(|image| {
            let (d, ms) = image
                .frame()
                .and_then(|frame| detect_tool::detect_timed(&mut detector, &frame))
                .with_context(|| format!("image {name}"))?;
            Ok((image, DetectLine::from_detection(name.clone(), &d, ms)))
        });
        let (image, line) = match detected {
            Ok(done) => done,
            Err(e) => {
                eprintln!("error: {e:#}");
                failed += 1;
                continue;
            }
        };
        emit(&mut out, &line)?;
        if let Some(dir) = &args.save {
            let target = detect_tool::annotated_path(dir, &name);
            let saved = detect_tool::annotate(image.mat(), &line)
                .and_then(|annotated| detect_tool::write_image(&target, &annotated))
                .with_context(|| format!("image {name}: saving the annotated copy"));
            if let Err(e) = saved {
                eprintln!("error: {e:#}");
                failed += 1;
            }
        }
    }
    if failed > 0 {
        eprintln!(
            "{failed} of {} images failed (named above); the others are on stdout",
            args.images.len()
        );
        return Ok(ExitCode::FAILURE);
    }
    Ok(ExitCode::SUCCESS)
}

/// What `touchdown detect --demo` prints at the end, for a person.
#[derive(Default)]
struct DemoSummary {
    with_pad: usize,
    found: usize,
    worst_error_px: f64,
    without_pad: usize,
    rejected: usize,
}

impl DemoSummary {
    fn add(&mut self, line: &DetectLine, has_pad: bool) {
        if has_pad {
            self.with_pad += 1;
            if let Some(e) = line.centre_error_px {
                self.found += 1;
                self.worst_error_px = self.worst_error_px.max(e);
            }
        } else {
            self.without_pad += 1;
            self.rejected += usize::from(!line.found);
        }
    }
    fn all_right(&self) -> bool {
        self.found == self.with_pad && self.rejected == self.without_pad
    }
    fn print(&self) {
        eprintln!(
            "demo: found {}/{} pads (worst centre error {:.2} px); rejected {}/{} scenes without the pad (a mirrored print, bare grass)",
            self.found, self.with_pad, self.worst_error_px, self.rejected, self.without_pad
        );
    }
}
