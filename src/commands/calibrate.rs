//! `touchdown calibrate`: a camera's intrinsics and distortion from views of a chessboard or a ChArUco board.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::Args;

#[derive(Args, Debug)]
pub struct CalibrateArgs {
    /// Inner corners of the board, COLUMNSxROWS (where four squares meet), like 9x6; with
    /// --charuco, its squares, like 7x5.
    #[arg(long)]
    board: tools::calibrate::BoardSize,
    /// Side of one square, m (sets the scale of the views' poses, not the intrinsics).
    #[arg(long)]
    square_m: f64,
    /// A ChArUco board with markers of this dictionary (like 4x4_50; OpenCV's CharucoBoard
    /// layout) instead of a chessboard: views may show part of it.
    #[arg(long, requires = "marker_m")]
    charuco: Option<detect::MarkerDictionary>,
    /// With --charuco: side of one marker, m.
    #[arg(long, requires = "charuco")]
    marker_m: Option<f64>,
    /// Images of the board (files or quoted patterns).
    images: Vec<String>,
    /// Calibrate from a live camera instead (/dev/video0; needs the video-file feature).
    #[arg(long, conflicts_with = "images")]
    device: Option<String>,
    /// With --device: views to collect.
    #[arg(long, default_value_t = 20)]
    views: usize,
    /// With --device: save the accepted views here as PNGs.
    #[arg(long)]
    save: Option<PathBuf>,
    /// Reject views whose edges are wider than this, px (10–90 % rise; OpenCV advises < 3).
    #[arg(long, default_value_t = 4.0)]
    max_edge_px: f64,
    /// Write the [camera] section to this file as well as printing it.
    #[arg(long)]
    out: Option<PathBuf>,
    /// End with the result as one JSON object.
    #[arg(long)]
    json: bool,
}

pub fn execute(args: CalibrateArgs) -> Result<ExitCode> {
    use tools::calibrate as cal;
    let kind = match (args.charuco, args.marker_m) {
        (Some(dictionary), Some(marker_m)) => cal::BoardKind::Charuco {
            dictionary,
            marker_m,
        },
        _ => cal::BoardKind::Chessboard,
    };
    let options = cal::CalibrateOptions {
        board: args.board,
        square_m: args.square_m,
        kind,
        max_edge_px: args.max_edge_px,
    };
    let calibration = match &args.device {
        #[cfg(feature = "video-file")]
        Some(device) => cal::calibrate_device(
            device,
            args.views,
            args.save.as_deref(),
            &options,
            &mut std::io::stderr(),
        )?,
        #[cfg(not(feature = "video-file"))]
        Some(_) => bail!("--device needs a build with the video-file feature (OpenCV's videoio)"),
        None => {
            if args.images.is_empty() {
                bail!("give images of the chessboard, or --device for a live camera");
            }
            cal::calibrate_files(&cal::expand_inputs(&args.images)?, &options)?
        }
    };
    let section = calibration.camera_toml();
    if let Some(path) = &args.out {
        std::fs::write(path, &section)
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    calibration.write_report(&mut out)?;
    writeln!(out)?;
    write!(out, "{section}")?;
    if args.json {
        writeln!(out, "{}", calibration.json())?;
    }
    Ok(ExitCode::SUCCESS)
}
