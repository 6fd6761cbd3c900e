//! The default landing pad: a printable, high-contrast pattern with features at several scales
//! (so it is found from 40 px to full frame) and no rotational or mirror symmetry (so a
//! homography has one right answer and a mirrored print is rejected).

/// Fraction of the side taken by the black border on each edge.
const BORDER: f64 = 0.1;

use crate::marker::MarkerPattern;

/// 1 for white, 0 for black, at pad coordinates `u` (right) and `v` (down), both in [0, 1]:
/// the marker (with its quiet zone) where there is one, the pattern elsewhere.
fn pad_is_white(u: f64, v: f64, marker: Option<&MarkerPattern>) -> bool {
    if let Some(white) = marker.and_then(|m| m.is_white(u, v)) {
        return white;
    }
    if !(BORDER..=1.0 - BORDER).contains(&u) || !(BORDER..=1.0 - BORDER).contains(&v) {
        return false;
    }
    let inside =
        |x0: f64, x1: f64, y0: f64, y1: f64| (x0..x1).contains(&u) && (y0..y1).contains(&v);
    // Every element below lacks the symmetries of the square (and the diagonals), so that no
    // rotation or reflection of the pad resembles the pad.
    // Top left: a black disc with an off-centre white hole.
    let (du, dv) = (u - 0.30, v - 0.31);
    let (hu, hv) = (u - 0.35, v - 0.265);
    if du * du + dv * dv < 0.12 * 0.12 {
        return hu * hu + hv * hv < 0.045 * 0.045;
    }
    // Top right: a black right triangle (not isosceles), with a white notch.
    if inside(0.55, 0.85, 0.17, 0.40) && (v - 0.17) < (u - 0.55) * (0.23 / 0.30) {
        return inside(0.76, 0.82, 0.20, 0.25);
    }
    // Bottom left: a 3 × 3 block code with no symmetry of its own.
    const CODE: [[bool; 3]; 3] = [
        [true, false, true],
        [true, true, false],
        [false, true, true],
    ];
    if inside(0.17, 0.44, 0.56, 0.83) {
        let col = (((u - 0.17) / 0.09) as usize).min(2);
        let row = (((v - 0.56) / 0.09) as usize).min(2);
        return !CODE[row][col];
    }
    // Bottom right: an L with a thick and a thin arm, and a bar.
    if inside(0.56, 0.84, 0.56, 0.63) || inside(0.56, 0.61, 0.63, 0.84) {
        return false;
    }
    if inside(0.69, 0.82, 0.72, 0.78) {
        return false;
    }
    // Inside the border: a ring of small squares at irregular spacing, a different run on each
    // side, for fine-scale features when the camera is close.
    const TICKS: [u16; 4] = [
        0b1011_0010_1101,
        0b1100_1011_0001,
        0b1001_1101_0110,
        0b1110_0100_1011,
    ];
    let tick = 0.68 / 12.0;
    let along = |t: f64| -> Option<usize> {
        let k = (t - 0.16) / tick;
        (0.0..12.0)
            .contains(&k)
            .then_some(k as usize)
            .filter(|_| (t - 0.16) % tick < tick * 0.6)
    };
    let band = |d: f64| (0.115..0.145).contains(&d);
    for (side, code) in TICKS.iter().enumerate() {
        let (t, d) = match side {
            0 => (u, v),
            1 => (v, 1.0 - u),
            2 => (1.0 - u, 1.0 - v),
            _ => (1.0 - v, u),
        };
        if band(d)
            && let Some(k) = along(t)
            && code >> k & 1 == 1
        {
            return false;
        }
    }
    // Centre: a small triangle pointing up.
    if (0.455..0.545).contains(&v) {
        let half_width = (v - 0.455) * 0.5;
        if (u - 0.5).abs() < half_width {
            return false;
        }
    }
    true
}

/// Renders the default pad as an 8-bit grayscale image of `side_px` × `side_px`, antialiased
/// by 4 × 4 supersampling so that small renderings keep their edges where they belong.
///
/// Sizes up to [`CACHED_PAD_MAX_PX`] are rendered once per process and copied after: every
/// simulated episode builds its template and its renderer's pad from it.
pub fn render_default_pad(side_px: u32) -> Vec<u8> {
    render_pad(side_px, None)
}

/// The built-in pad with `marker` nested at its centre (none: the plain pad), rendered and
/// cached as [`render_default_pad`].
pub fn render_pad(side_px: u32, marker: Option<&MarkerPattern>) -> Vec<u8> {
    if side_px > CACHED_PAD_MAX_PX {
        return supersample_pad(side_px, marker);
    }
    type Cached = (u32, Option<MarkerPattern>, std::sync::Arc<[u8]>);
    static CACHE: std::sync::Mutex<Vec<Cached>> = std::sync::Mutex::new(Vec::new());
    let cached = {
        let cache = CACHE.lock().unwrap_or_else(|p| p.into_inner());
        cache
            .iter()
            .find(|(n, m, _)| *n == side_px && m.as_ref() == marker)
            .map(|(_, _, p)| std::sync::Arc::clone(p))
    };
    let pixels = cached.unwrap_or_else(|| {
        let fresh: std::sync::Arc<[u8]> = supersample_pad(side_px, marker).into();
        let mut cache = CACHE.lock().unwrap_or_else(|p| p.into_inner());
        if cache.len() >= CACHED_PADS {
            cache.remove(0);
        }
        cache.push((side_px, marker.cloned(), std::sync::Arc::clone(&fresh)));
        fresh
    });
    pixels.to_vec()
}

/// Largest pad side kept by [`render_default_pad`]'s cache, px (4 MB).
pub const CACHED_PAD_MAX_PX: u32 = 2048;
/// Sizes it keeps.
const CACHED_PADS: usize = 4;

fn supersample_pad(side_px: u32, marker: Option<&MarkerPattern>) -> Vec<u8> {
    let n = side_px as usize;
    let mut out = vec![0u8; n * n];
    if n == 0 {
        return out;
    }
    // Rows in bands on every core: each pixel depends only on where it is, so the image is
    // the same whatever the split (16 samples a pixel: the 512 px template is 4 M of them).
    let threads = std::thread::available_parallelism()
        .map_or(1, |t| t.get())
        .clamp(1, n);
    let rows_per_band = n.div_ceil(threads);
    std::thread::scope(|scope| {
        for (band, rows) in out.chunks_mut(rows_per_band * n).enumerate() {
            scope.spawn(move || {
                for (i, out_row) in rows.chunks_exact_mut(n).enumerate() {
                    supersample_row(band * rows_per_band + i, n, out_row, marker);
                }
            });
        }
    });
    out
}

fn supersample_row(row: usize, n: usize, out_row: &mut [u8], marker: Option<&MarkerPattern>) {
    const SS: usize = 4;
    for (col, px) in out_row.iter_mut().enumerate() {
        let mut white = 0usize;
        for sy in 0..SS {
            for sx in 0..SS {
                let u = (col as f64 + (sx as f64 + 0.5) / SS as f64) / n as f64;
                let v = (row as f64 + (sy as f64 + 0.5) / SS as f64) / n as f64;
                white += usize::from(pad_is_white(u, v, marker));
            }
        }
        // Print black as 10 and white as 245: what ink and paper give, and what a camera sees.
        *px = (10 + white * 235 / (SS * SS)) as u8;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pad_has_border_and_is_not_symmetric() {
        let n = 64usize;
        let img = render_default_pad(n as u32);
        assert!(
            img[0] < 30 && img[n * n - 1] < 30,
            "corners are border black"
        );
        let at = |x: usize, y: usize| img[y * n + x];
        let mut rot_equal = 0;
        let mut mirror_equal = 0;
        for y in 0..n {
            for x in 0..n {
                rot_equal += usize::from(at(x, y).abs_diff(at(n - 1 - y, x)) < 60);
                mirror_equal += usize::from(at(x, y).abs_diff(at(n - 1 - x, y)) < 60);
            }
        }
        let total = n * n;
        assert!(
            rot_equal < total * 9 / 10,
            "90° rotation must change the pad"
        );
        assert!(mirror_equal < total * 9 / 10, "a mirror image must differ");
    }
}
