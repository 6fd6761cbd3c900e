//! The campaign's picture: touchdown points over the pad (top view) and the error histogram.

use std::path::Path;

use anyhow::{Context, Result};
use config::LoadedConfig;
use opencv::core::{self, Mat, Point, Scalar};
use opencv::imgproc;
use opencv::prelude::*;

/// What the picture shows of a campaign.
#[derive(Debug, Clone, Copy)]
pub struct Landed<'a> {
    /// (north, east, total) touchdown error of the landed episodes shown, m.
    pub points: &'a [(f64, f64, f64)],
    pub landed: u64,
    pub flown: u64,
}

/// Touchdown points over the pad (top view) and the error histogram, of the first
/// `PICTURE_POINTS` landed episodes.
pub fn write_png(loaded: &LoadedConfig, path: &Path, tally: &Landed<'_>) -> Result<()> {
    const SIDE: i32 = 480;
    let side_m = loaded.config.pad.side_m;
    // Show a square of 0.2 m around the pad centre (or the spread, if wider), so centimetres show.
    let spread = tally.points.iter().map(|p| p.2).fold(0.0, f64::max);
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
    for (north_m, east_m, _) in tally.points {
        // North up, east right.
        let p = Point::new(
            centre.x + (east_m * px_per_m).round() as i32,
            centre.y - (north_m * px_per_m).round() as i32,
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
    let errors: Vec<f64> = tally.points.iter().map(|p| p.2).collect();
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
    let shown = if errors.len() as u64 == tally.landed {
        format!("{} landed of {}", tally.landed, tally.flown)
    } else {
        format!(
            "first {} of {} landed, of {}",
            errors.len(),
            tally.landed,
            tally.flown
        )
    };
    text(
        &mut canvas,
        &format!("touchdown error, 0 to {max_e:.3} m ({shown})"),
        x0,
        24,
    )?;
    text(&mut canvas, "0", x0, y0 + 18)?;
    text(&mut canvas, &format!("{max_e:.3} m"), x0 + w - 50, y0 + 18)?;
    // A failure names the OS's reason (ENOSPC) and leaves no half picture behind.
    detect::image_file::write_png(path, &canvas)
        .with_context(|| format!("cannot write {}", path.display()))
}
