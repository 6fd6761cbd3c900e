//! `touchdown pad`: the built-in pad as a PNG, ready to print.

use std::path::PathBuf;

use ::config::Config;
use anyhow::Result;
use clap::Args;
use std::process::ExitCode;

#[derive(Args, Debug)]
pub struct PadArgs {
    /// Where to write the PNG.
    #[arg(long)]
    out: PathBuf,
    /// Side of the pad image in pixels.
    #[arg(long, default_value_t = 2048)]
    pixels: u32,
    /// White margin around the pad, pixels (cut or leave it; it is not part of the pad).
    #[arg(long, default_value_t = 0)]
    margin_px: u32,
    /// Config file (TOML): its [pad] side and nested [pad.marker], if it has one, are printed.
    #[arg(long)]
    config: Option<PathBuf>,
}

pub fn execute(args: PadArgs) -> Result<ExitCode> {
    let loaded = Config::load(args.config.as_deref())?;
    let pad = &loaded.config.pad;
    if pad.template.is_some() {
        eprintln!(
            "note: the config's pad.template is an image of your own pad; this prints \
             the built-in pad"
        );
    }
    let marker = pad
        .marker
        .as_ref()
        .map(detect::MarkerPattern::new)
        .transpose()?;
    let side_px = tools::pad::write_pad(&args.out, args.pixels, args.margin_px, marker.as_ref())?;
    let margin = if args.margin_px > 0 {
        format!(
            ": the pad {} px and a white margin of {} px around it",
            args.pixels, args.margin_px
        )
    } else {
        String::new()
    };
    eprintln!(
        "wrote {} ({side_px} × {side_px} px{margin}). Print it so the black square's outer edge measures {} m (pad.side_m).",
        args.out.display(),
        pad.side_m,
    );
    if let Some(m) = &pad.marker {
        eprintln!(
            "its centre holds marker {} of {} ({} × {} cells), {:.1} cm a side when printed at that size",
            m.id,
            m.dictionary.name(),
            marker.as_ref().map_or(0, |p| p.cells()),
            marker.as_ref().map_or(0, |p| p.cells()),
            m.side_frac * pad.side_m * 100.0
        );
    }
    Ok(ExitCode::SUCCESS)
}
