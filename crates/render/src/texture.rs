//! Mip-mapped textures and the procedural ground.
//!
//! Texture coordinates are normalised: `(0, 0)` is the top-left edge of the texture and
//! `(1, 1)` the bottom-right edge, so texel `i` of a level `n` texels wide is centred at
//! `u = (i + 0.5) / n` on every level (OpenCV's pixel-centre convention per level).
//!
//! All levels live in one buffer, each with one extra column and one extra row (a copy of the
//! first column/row for repeating textures, of the last for clamped ones), so that a bilinear
//! footprint never needs its second index wrapped or clamped.

use crate::noise::{SplitMix64, seed_from};

/// Fixed-point bits of repeating-texture coordinates: one tile is `1 << WRAP_BITS` units, so
/// integer wrap-around is a mask. 23 bits: the conversion adds 2^23 and reads the mantissa.
pub(crate) const WRAP_BITS: u32 = 23;
/// Mask of one tile in fixed point.
pub(crate) const WRAP_MASK: i32 = (1 << WRAP_BITS) - 1;

/// An unpadded image: one level while the pyramid is built.
#[derive(Debug, Clone)]
struct Level {
    width: usize,
    height: usize,
    texels: Vec<f32>,
}

/// Where one level sits in [`MipChain::texels`] and how to address it.
#[derive(Debug, Clone, Copy)]
struct LevelInfo {
    offset: usize,
    width: usize,
    /// Row pitch in the buffer: `width + 1`.
    stride: usize,
    width_f: f32,
    height_f: f32,
    /// Repeating textures: right shift from the fixed-point coordinate to the texel index
    /// (`WRAP_BITS - log2(side)`), per axis.
    shift_x: u32,
    shift_y: u32,
    /// `2^-shift`, per axis: the weight of one fixed-point unit within a texel.
    inv_unit_x: f32,
    inv_unit_y: f32,
}

/// How a texture is addressed outside [0, 1].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Addressing {
    /// The edge texels extend outward (the pad: its border is its edge).
    Clamp,
    /// The texture tiles (the ground); sides must be powers of two, at most
    /// `2^(WRAP_BITS - 1)`.
    Wrap,
}

/// A mip pyramid: level 0 is the full texture, each next level halves both sides (box
/// filtered) down to 1 × 1.
#[derive(Debug, Clone)]
pub(crate) struct MipChain {
    texels: Vec<f32>,
    levels: Vec<LevelInfo>,
    max_lod: f32,
    /// log2 of level 0's width: the level of detail is log2(texels per pixel).
    log2_width: f32,
}

impl MipChain {
    /// Builds the pyramid of `texels` (row major, `width × height`). With `Wrap` the sides
    /// must be powers of two (so that every level halves exactly and still tiles).
    pub(crate) fn build(
        width: usize,
        height: usize,
        texels: Vec<f32>,
        addressing: Addressing,
    ) -> Self {
        let mut levels = vec![Level {
            width,
            height,
            texels,
        }];
        while let Some(last) = levels.last() {
            if last.width == 1 && last.height == 1 {
                break;
            }
            let next = downsample(last);
            levels.push(next);
        }
        debug_assert!(
            addressing == Addressing::Clamp
                || levels
                    .iter()
                    .all(|l| l.width.is_power_of_two() && l.height.is_power_of_two())
        );
        let mut buffer =
            Vec::with_capacity(levels.iter().map(|l| (l.width + 1) * (l.height + 1)).sum());
        let infos = levels
            .iter()
            .map(|l| {
                let offset = buffer.len();
                let pad_x = if addressing == Addressing::Wrap {
                    0
                } else {
                    l.width - 1
                };
                let pad_y = if addressing == Addressing::Wrap {
                    0
                } else {
                    l.height - 1
                };
                for y in (0..l.height).chain(std::iter::once(pad_y)) {
                    let row = &l.texels[y * l.width..(y + 1) * l.width];
                    buffer.extend_from_slice(row);
                    buffer.push(row[pad_x]);
                }
                let shift = |side: usize| WRAP_BITS.saturating_sub(side.trailing_zeros());
                let (shift_x, shift_y) = (shift(l.width), shift(l.height));
                LevelInfo {
                    offset,
                    width: l.width,
                    stride: l.width + 1,
                    width_f: l.width as f32,
                    height_f: l.height as f32,
                    shift_x,
                    shift_y,
                    inv_unit_x: 1.0 / (1u32 << shift_x) as f32,
                    inv_unit_y: 1.0 / (1u32 << shift_y) as f32,
                }
            })
            .collect();
        Self {
            texels: buffer,
            max_lod: (levels.len() - 1) as f32,
            levels: infos,
            log2_width: (width as f32).log2(),
        }
    }

    /// log2 of level 0's width in texels.
    pub(crate) fn log2_width(&self) -> f32 {
        self.log2_width
    }

    /// Number of levels.
    #[cfg(test)]
    fn level_count(&self) -> usize {
        self.levels.len()
    }

    /// Texel `(x, y)` of `level` (no addressing), for tests.
    #[cfg(test)]
    fn texel(&self, level: usize, x: usize, y: usize) -> f32 {
        let l = &self.levels[level];
        self.texels[l.offset + y * l.stride + x]
    }

    /// Samples a run of pixels that share one mip level (and whether they blend with the
    /// next): `out[i] = weight[i] · trilinear(u[i], v[i])` with blend `frac[i]`, repeating
    /// addressing, fixed-point coordinates (`1 << WRAP_BITS` per tile).
    ///
    /// Runs because the level changes slowly across an image row: the level's constants stay
    /// in registers and the per-pixel work is a few integer operations and four loads per
    /// level.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn wrap_run(
        &self,
        level: usize,
        trilinear: bool,
        u: &[i32],
        v: &[i32],
        frac: &[f32],
        weight: &[f32],
        out: &mut [f32],
    ) {
        let Some(&a) = self.levels.get(level) else {
            out.fill(0.0);
            return;
        };
        let b = self.levels.get(level + 1).copied().unwrap_or(a);
        let t = self.texels.as_slice();
        let n = out
            .len()
            .min(u.len())
            .min(v.len())
            .min(frac.len())
            .min(weight.len());
        // In chunks: first the texel addresses and weights of the whole chunk (uniform shifts
        // and masks, vectorised), then the loads and blends.
        const CHUNK: usize = 64;
        let mut start = 0;
        while start < n {
            let end = (start + CHUNK).min(n);
            let m = end - start;
            let (u, v, frac, weight) = (
                &u[start..end],
                &v[start..end],
                &frac[start..end],
                &weight[start..end],
            );
            let out = &mut out[start..end];
            let mut fa = Footprints::default();
            fa.compute(&a, u, v);
            if trilinear {
                let mut fb = Footprints::default();
                fb.compute(&b, u, v);
                for i in 0..m {
                    let g0 = fa.blend(t, &a, i);
                    let g1 = fb.blend(t, &b, i);
                    out[i] = weight[i] * (g0 + (g1 - g0) * frac[i]);
                }
            } else {
                for i in 0..m {
                    out[i] = weight[i] * fa.blend(t, &a, i);
                }
            }
            start = end;
        }
    }

    /// As [`MipChain::wrap_run`] with clamp-to-edge addressing and normalised coordinates;
    /// adds to `out`.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn clamp_run_add(
        &self,
        level: usize,
        trilinear: bool,
        u: &[f32],
        v: &[f32],
        frac: &[f32],
        weight: &[f32],
        out: &mut [f32],
    ) {
        let Some(&a) = self.levels.get(level) else {
            return;
        };
        let b = self.levels.get(level + 1).copied().unwrap_or(a);
        let t = self.texels.as_slice();
        let n = out
            .len()
            .min(u.len())
            .min(v.len())
            .min(frac.len())
            .min(weight.len());
        const CHUNK: usize = 64;
        let mut start = 0;
        while start < n {
            let end = (start + CHUNK).min(n);
            let m = end - start;
            let (u, v, frac, weight) = (
                &u[start..end],
                &v[start..end],
                &frac[start..end],
                &weight[start..end],
            );
            let out = &mut out[start..end];
            let mut fa = Footprints::default();
            fa.compute_clamp(&a, u, v);
            if trilinear {
                let mut fb = Footprints::default();
                fb.compute_clamp(&b, u, v);
                for i in 0..m {
                    let p0 = fa.blend(t, &a, i);
                    let p1 = fb.blend(t, &b, i);
                    out[i] += weight[i] * (p0 + (p1 - p0) * frac[i]);
                }
            } else {
                for i in 0..m {
                    out[i] += weight[i] * fa.blend(t, &a, i);
                }
            }
            start = end;
        }
    }

    /// The finer level and the blend fraction towards the next one, for a level of detail
    /// (log2 of level-0 texels per pixel); `lod <= 0` is level 0 (magnification).
    #[inline(always)]
    pub(crate) fn level_of(&self, lod: f32) -> (i32, f32) {
        let lod = if lod > 0.0 { lod } else { 0.0 };
        let lod = if lod < self.max_lod {
            lod
        } else {
            self.max_lod
        };
        let li = floor_small(lod);
        (li, lod - li as f32)
    }

    /// One trilinear sample, clamp-to-edge (tests).
    #[cfg(test)]
    fn trilinear_clamp(&self, u: f32, v: f32, level: i32, frac: f32) -> f32 {
        let mut out = [0.0];
        self.clamp_run_add(
            level as usize,
            frac > 0.0,
            &[u],
            &[v],
            &[frac],
            &[1.0],
            &mut out,
        );
        out[0]
    }

    /// One trilinear sample, repeating (tests).
    #[cfg(test)]
    fn trilinear_wrap(&self, u: i32, v: i32, level: i32, frac: f32) -> f32 {
        let mut out = [0.0];
        self.wrap_run(
            level as usize,
            frac > 0.0,
            &[u],
            &[v],
            &[frac],
            &[1.0],
            &mut out,
        );
        out[0]
    }

    /// Trilinear sample at normalised `(u, v)` and level of detail `lod`, clamp-to-edge.
    #[cfg(test)]
    fn sample_clamp(&self, u: f32, v: f32, lod: f32) -> f32 {
        let (li, frac) = self.level_of(lod);
        self.trilinear_clamp(u, v, li, frac)
    }

    /// Trilinear sample at normalised `(u, v)` and level of detail `lod`, repeating.
    #[cfg(test)]
    fn sample_wrap(&self, u: f32, v: f32, lod: f32) -> f32 {
        let (li, frac) = self.level_of(lod);
        self.trilinear_wrap(wrap_fixed(u), wrap_fixed(v), li, frac)
    }
}

/// Bilinear footprints of up to 64 pixels in one level: the index of each footprint's
/// top-left texel in [`MipChain::texels`] and the blend weights.
#[derive(Debug, Clone, Copy)]
struct Footprints {
    index: [u32; 64],
    fx: [f32; 64],
    fy: [f32; 64],
}

impl Default for Footprints {
    fn default() -> Self {
        Self {
            index: [0; 64],
            fx: [0.0; 64],
            fy: [0.0; 64],
        }
    }
}

impl Footprints {
    /// Addresses and weights at fixed-point `(u, v)` (at most 64 of them).
    #[inline(always)]
    fn compute(&mut self, l: &LevelInfo, u: &[i32], v: &[i32]) {
        let n = u.len().min(v.len()).min(64);
        let (u, v) = (&u[..n], &v[..n]);
        let (index, fx, fy) = (&mut self.index[..n], &mut self.fx[..n], &mut self.fy[..n]);
        let (sx, sy) = (l.shift_x, l.shift_y);
        let (half_x, half_y) = ((1i32 << sx) >> 1, (1i32 << sy) >> 1);
        let (mask_x, mask_y) = ((1i32 << sx) - 1, (1i32 << sy) - 1);
        let log2_width = l.width.trailing_zeros();
        let offset = l.offset as u32;
        for i in 0..n {
            // Texel centres are half a texel in: shift the coordinate back, then wrap.
            let x = (u[i] - half_x) & WRAP_MASK;
            let y = (v[i] - half_y) & WRAP_MASK;
            let (x0, y0) = ((x >> sx) as u32, (y >> sy) as u32);
            // y0 · stride with stride = width + 1, as a shift (SSE2 has no 32-bit multiply).
            index[i] = offset + (y0 << log2_width) + y0 + x0;
            fx[i] = (x & mask_x) as f32 * l.inv_unit_x;
            fy[i] = (y & mask_y) as f32 * l.inv_unit_y;
        }
    }

    /// Addresses and weights at normalised `(u, v)`, clamp-to-edge (at most 64 of them).
    #[inline(always)]
    fn compute_clamp(&mut self, l: &LevelInfo, u: &[f32], v: &[f32]) {
        let n = u.len().min(v.len()).min(64);
        let (u, v) = (&u[..n], &v[..n]);
        let (index, fx, fy) = (&mut self.index[..n], &mut self.fx[..n], &mut self.fy[..n]);
        let (w, h) = (l.width_f, l.height_f);
        let (offset, stride) = (l.offset as u32, l.stride as u32);
        for i in 0..n {
            // Comparisons rather than f32::clamp: cheaper, never panic, NaN goes to 0.
            let x = u[i] * w - 0.5;
            let x = if x > 0.0 { x } else { 0.0 };
            let x = if x < w - 1.0 { x } else { w - 1.0 };
            let y = v[i] * h - 0.5;
            let y = if y > 0.0 { y } else { 0.0 };
            let y = if y < h - 1.0 { y } else { h - 1.0 };
            let (x0, y0) = (floor_small(x), floor_small(y));
            index[i] = offset + y0 as u32 * stride + x0 as u32;
            fx[i] = x - x0 as f32;
            fy[i] = y - y0 as f32;
        }
    }

    /// The blended footprint of pixel `i`.
    #[inline(always)]
    fn blend(&self, t: &[f32], l: &LevelInfo, i: usize) -> f32 {
        let (Some(&index), Some(&fx), Some(&fy)) =
            (self.index.get(i), self.fx.get(i), self.fy.get(i))
        else {
            return 0.0;
        };
        let index = index as usize;
        // One slice covering the footprint: its length makes the four reads provably in
        // bounds, one check instead of four.
        let Some(q) = t.get(index..index + l.stride + 2) else {
            return 0.0;
        };
        let top = q[0] + (q[1] - q[0]) * fx;
        let bottom = q[l.stride] + (q[l.stride + 1] - q[l.stride]) * fx;
        top + (bottom - top) * fy
    }
}

/// A normalised repeating-texture coordinate in fixed point, wrapped into one tile.
///
/// Float → int conversions with Rust's saturating `as` do not vectorise; this uses only
/// float arithmetic and bit casts. Valid for |u| < 2^22 tiles; beyond (or NaN) the result
/// is still a valid coordinate, just not a meaningful one.
#[inline(always)]
pub(crate) fn wrap_fixed(u: f32) -> i32 {
    let frac = u - floor_small(u) as f32;
    // frac · 2^23 + 2^23 lies in [2^23, 2^24), where the f32 spacing is 1: the mantissa
    // bits are frac · 2^23 rounded, and a frac that rounds up to one tile wraps to 0.
    const ONE_TILE: f32 = (1u32 << WRAP_BITS) as f32;
    ((frac * ONE_TILE + ONE_TILE).to_bits() as i32) & WRAP_MASK
}

/// Floor of `x` for |x| < 2^22, vectorisable (no saturating `as`): adding 1.5 · 2^23 rounds
/// to an integer that the mantissa holds.
#[inline(always)]
pub(crate) fn floor_small(x: f32) -> i32 {
    const MAGIC: f32 = 12_582_912.0; // 1.5 · 2^23
    let rounded = (x + MAGIC).to_bits() as i32 - MAGIC.to_bits() as i32;
    rounded - i32::from(rounded as f32 > x)
}

/// Floor for the f32 → i32 range without a libm call; saturates outside it.
#[inline(always)]
pub(crate) fn fast_floor(x: f32) -> i32 {
    let t = x as i32;
    t - i32::from((t as f32) > x)
}

/// The next level: each side halved (rounded down, at least 1). Even sides average 2 × 2
/// blocks exactly; an odd side is resampled by area so that the level still covers the same
/// square (a dropped row would shift the texture).
fn downsample(src: &Level) -> Level {
    let w = (src.width / 2).max(1);
    let h = (src.height / 2).max(1);
    let wx = area_weights(src.width, w);
    let wy = area_weights(src.height, h);
    // Separable: rows first, then columns.
    let mut tmp = vec![0.0f32; w * src.height];
    for y in 0..src.height {
        let row = &src.texels[y * src.width..(y + 1) * src.width];
        for (x, taps) in wx.iter().enumerate() {
            tmp[y * w + x] = taps.iter().map(|&(i, wt)| row[i] * wt).sum();
        }
    }
    let mut out = vec![0.0f32; w * h];
    for (y, taps) in wy.iter().enumerate() {
        for x in 0..w {
            out[y * w + x] = taps.iter().map(|&(j, wt)| tmp[j * w + x] * wt).sum();
        }
    }
    Level {
        width: w,
        height: h,
        texels: out,
    }
}

/// For each of `n_out` output texels, the input texels it covers and their area weights.
fn area_weights(n_in: usize, n_out: usize) -> Vec<Vec<(usize, f32)>> {
    let ratio = n_in as f64 / n_out as f64;
    (0..n_out)
        .map(|i| {
            let (a, b) = (i as f64 * ratio, (i + 1) as f64 * ratio);
            let first = a.floor() as usize;
            let last = (b.ceil() as usize).min(n_in);
            (first..last)
                .filter_map(|j| {
                    let overlap = (b.min((j + 1) as f64) - a.max(j as f64)) / ratio;
                    (overlap > 1e-12).then_some((j, overlap as f32))
                })
                .collect()
        })
        .collect()
}

/// The procedural grass-like ground tile, `tile_px × tile_px` texels (a power of two),
/// seamlessly repeating, mean ≈ 100 gray levels, clamped to [45, 185] so a black (≈ 10) pad
/// border always stands out from it; then its deviations from the mean are scaled by
/// `contrast` (0: flat gray).
///
/// Value noise at cell sizes from 256 down to 2 texels (pink-ish amplitudes) gives structure at
/// every scale; short dark and bright strokes (blades) give corner-like features that a
/// feature detector can latch on to; a little per-texel noise gives fine grain.
pub(crate) fn ground_texture(tile_px: usize, seed: u64, contrast: f32) -> Vec<f32> {
    let n = tile_px;
    let mask = n - 1;
    let mut tex = vec![100.0f32; n * n];
    let mut rng = SplitMix64::new(seed_from(&[seed, 0x6772_6f75_6e64])); // "ground"
    const OCTAVES: [(usize, f32); 8] = [
        (256, 26.0),
        (128, 20.0),
        (64, 16.0),
        (32, 13.0),
        (16, 11.0),
        (8, 10.0),
        (4, 9.0),
        (2, 7.0),
    ];
    for &(cell, amplitude) in OCTAVES.iter().filter(|(c, _)| *c <= n / 2) {
        let m = n / cell;
        let lattice: Vec<f32> = (0..m * m)
            .map(|_| (rng.next_f64() * 2.0 - 1.0) as f32 * amplitude)
            .collect();
        // Per-column interpolation indices and weights are shared by all rows.
        let axis: Vec<(usize, usize, f32)> = (0..n)
            .map(|x| {
                let f = (x as f32 + 0.5) / cell as f32 - 0.5;
                let i = fast_floor(f);
                let t = f - i as f32;
                let s = t * t * (3.0 - 2.0 * t);
                let i0 = i.rem_euclid(m as i32) as usize;
                (i0, (i0 + 1) % m, s)
            })
            .collect();
        for (y, row) in tex.chunks_exact_mut(n).enumerate() {
            let (j0, j1, sy) = axis[y];
            let (l0, l1) = (
                &lattice[j0 * m..(j0 + 1) * m],
                &lattice[j1 * m..(j1 + 1) * m],
            );
            for (texel, &(i0, i1, sx)) in row.iter_mut().zip(&axis) {
                let top = l0[i0] + (l0[i1] - l0[i0]) * sx;
                let bottom = l1[i0] + (l1[i1] - l1[i0]) * sx;
                *texel += top + (bottom - top) * sy;
            }
        }
    }
    // Blades: short strokes pulled towards a dark or a bright value.
    let blades = n * n / 20;
    for _ in 0..blades {
        let x0 = rng.next_f64() * n as f64;
        let y0 = rng.next_f64() * n as f64;
        let angle = rng.next_f64() * std::f64::consts::PI;
        let length = 3.0 + rng.next_f64() * 9.0;
        let target = if rng.next_f64() < 0.6 {
            50.0 + rng.next_f64() * 20.0
        } else {
            135.0 + rng.next_f64() * 30.0
        } as f32;
        let (dy, dx) = angle.sin_cos();
        let steps = (length * 2.0) as usize;
        let mut last = usize::MAX;
        for k in 0..=steps {
            let t = k as f64 * 0.5;
            // + n keeps the coordinates positive so truncation is floor before wrapping.
            let x = (x0 + dx * t + n as f64) as usize & mask;
            let y = (y0 + dy * t + n as f64) as usize & mask;
            let idx = y * n + x;
            if idx != last {
                tex[idx] += (target - tex[idx]) * 0.65;
                last = idx;
            }
        }
    }
    for texel in &mut tex {
        let grain = (rng.next_f64() * 2.0 - 1.0) as f32 * 5.0;
        *texel = (*texel + grain).clamp(45.0, 185.0);
    }
    if contrast != 1.0 {
        // f64 sum: a million f32 additions would drift.
        let mean = (tex.iter().map(|&t| f64::from(t)).sum::<f64>() / tex.len() as f64) as f32;
        for texel in &mut tex {
            *texel = (mean + (*texel - mean) * contrast).clamp(0.0, 255.0);
        }
    }
    tex
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mip_levels_preserve_the_mean_and_halve() {
        let tex: Vec<f32> = (0..64 * 64).map(|i| ((i * 37) % 256) as f32).collect();
        let mean0 = tex.iter().sum::<f32>() / tex.len() as f32;
        let chain = MipChain::build(64, 64, tex, Addressing::Wrap);
        assert_eq!(chain.level_count(), 7);
        let top = &chain.levels[6];
        assert_eq!((top.width, top.stride), (1, 2));
        assert!((chain.texel(6, 0, 0) - mean0).abs() < 1e-2);
        assert_eq!(chain.levels[1].width, 32);
    }

    #[test]
    fn odd_sizes_resample_by_area() {
        let tex = vec![1.0f32; 5 * 5];
        let chain = MipChain::build(5, 5, tex, Addressing::Clamp);
        assert_eq!(chain.level_count(), 3); // 5, 2, 1
        assert!(chain.texels.iter().all(|v| (v - 1.0).abs() < 1e-6));
    }

    #[test]
    fn sampling_hits_texel_centres() {
        let tex: Vec<f32> = (0..16).map(|i| i as f32).collect();
        let chain = MipChain::build(4, 4, tex, Addressing::Clamp);
        // Texel (2, 1) is centred at u = 2.5 / 4, v = 1.5 / 4.
        assert!((chain.sample_clamp(2.5 / 4.0, 1.5 / 4.0, 0.0) - 6.0).abs() < 1e-5);
        // Clamp: far outside gives the corner texel.
        assert!((chain.sample_clamp(-3.0, -3.0, 0.0) - 0.0).abs() < 1e-6);
        let wrap = MipChain::build(4, 4, (0..16).map(|i| i as f32).collect(), Addressing::Wrap);
        // Wrap: one tile to the right is the same texel.
        assert!((wrap.sample_wrap(1.0 + 2.5 / 4.0, 1.5 / 4.0, 0.0) - 6.0).abs() < 1e-4);
        assert!((wrap.sample_wrap(-1.0 + 2.5 / 4.0, 1.5 / 4.0, 0.0) - 6.0).abs() < 1e-4);
        // Halfway between texel 3 and texel 0 (wrapped) of row 0.
        assert!((wrap.sample_wrap(0.0, 0.5 / 4.0, 0.0) - 1.5).abs() < 1e-4);
    }

    #[test]
    fn trilinear_blends_two_levels() {
        // A 1-texel checkerboard: level 1 is uniform 127.5.
        let n = 8;
        let tex: Vec<f32> = (0..n * n)
            .map(|i| if (i % n + i / n) % 2 == 0 { 0.0 } else { 255.0 })
            .collect();
        for addressing in [Addressing::Clamp, Addressing::Wrap] {
            let chain = MipChain::build(n, n, tex.clone(), addressing);
            // Texel (3, 2) (255) at its centre.
            let (u, v) = (3.5 / n as f32, 2.5 / n as f32);
            let sample = |lod: f32| match addressing {
                Addressing::Clamp => chain.sample_clamp(u, v, lod),
                Addressing::Wrap => chain.sample_wrap(u, v, lod),
            };
            assert!((sample(-1.0) - 255.0).abs() < 1e-3, "{addressing:?}");
            assert!((sample(0.0) - 255.0).abs() < 1e-3, "{addressing:?}");
            assert!((sample(0.25) - (0.75 * 255.0 + 0.25 * 127.5)).abs() < 1e-2);
            assert!((sample(1.0) - 127.5).abs() < 1e-3, "{addressing:?}");
            assert!((sample(99.0) - 127.5).abs() < 1e-3, "{addressing:?}");
            assert!(sample(f32::NAN).is_finite());
        }
    }

    #[test]
    fn ground_is_grass_gray_and_seeded() {
        let a = ground_texture(256, 1, 1.0);
        let b = ground_texture(256, 1, 1.0);
        let c = ground_texture(256, 2, 1.0);
        let flat = ground_texture(256, 1, 0.0);
        assert!(flat.iter().all(|&v| v == flat[0]));
        assert_eq!(a, b);
        assert_ne!(a, c);
        let mean = a.iter().sum::<f32>() / a.len() as f32;
        let var = a.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / a.len() as f32;
        assert!((85.0..115.0).contains(&mean), "mean {mean}");
        assert!(var.sqrt() > 12.0, "std {}", var.sqrt());
        assert!(a.iter().all(|v| (45.0..=185.0).contains(v)));
    }

    #[test]
    fn fast_floor_matches_floor() {
        for x in [-2.5f32, -1.0, -0.2, 0.0, 0.5, 0.7, 1.0, 1.5, 2.5, 3.9, 1e6] {
            assert_eq!(fast_floor(x), x.floor() as i32, "{x}");
            assert_eq!(floor_small(x), x.floor() as i32, "{x}");
        }
        assert_eq!(wrap_fixed(0.25), 1 << (WRAP_BITS - 2));
        assert_eq!(wrap_fixed(-0.75), 1 << (WRAP_BITS - 2));
        assert_eq!(wrap_fixed(3.0), 0);
        assert_eq!(wrap_fixed(-1e-9), 0);
    }
}
