//! `touchdown pad`: the built-in pad as a printable image, with its nested marker if the
//! config gives one.

use std::path::Path;

use anyhow::{Result, bail};
use opencv::core::{self, Mat, Scalar};
use opencv::prelude::*;

use crate::detect::write_image;

/// Largest image side `touchdown pad` writes, margin included, px.
const MAX_IMAGE_SIDE_PX: u32 = 32768;

/// Renders the pad at `pixels` × `pixels` with a white quiet zone of `margin_px` around it and
/// writes it to `out`. Returns the image's side, px: the pad and both margins.
/// `marker`: the nested marker drawn at the pad's centre, if it has one.
pub fn write_pad(
    out: &Path,
    pixels: u32,
    margin_px: u32,
    marker: Option<&detect::MarkerPattern>,
) -> Result<u32> {
    if !(64..=16384).contains(&pixels) {
        bail!("--pixels {pixels}: choose 64 to 16384");
    }
    let total_px = u64::from(pixels) + 2 * u64::from(margin_px);
    if total_px > u64::from(MAX_IMAGE_SIDE_PX) {
        bail!(
            "--margin-px {margin_px}: the image would be {total_px} px a side; at most {MAX_IMAGE_SIDE_PX}"
        );
    }
    let pad = detect::pad::render_pad(pixels, marker);
    let total = total_px as i32;
    let mut canvas =
        Mat::new_rows_cols_with_default(total, total, core::CV_8UC1, Scalar::all(255.0))?;
    for (row, line) in pad.chunks_exact(pixels as usize).enumerate() {
        let y = row as i32 + margin_px as i32;
        let dst = canvas.at_row_mut::<u8>(y)?;
        let x0 = margin_px as usize;
        dst[x0..x0 + pixels as usize].copy_from_slice(line);
    }
    write_image(out, &canvas)?;
    Ok(total_px as u32)
}
