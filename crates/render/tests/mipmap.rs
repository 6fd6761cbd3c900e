//! Mip-mapping removes the aliasing of minified textures.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use msgs::CameraModel;
use render::{GrayImage, RenderConfig, Renderer, View, body_to_ned_from_euler};

fn config(mipmapping: bool) -> RenderConfig {
    RenderConfig {
        mipmapping,
        noise_sigma: 0.0,
        shot_noise: 0.0,
        vignetting: 0.0,
        ..RenderConfig::default()
    }
}

fn mean_var(pixels: &[u8]) -> (f64, f64) {
    let n = pixels.len() as f64;
    let mean = pixels.iter().map(|&p| f64::from(p)).sum::<f64>() / n;
    let var = pixels
        .iter()
        .map(|&p| (f64::from(p) - mean).powi(2))
        .sum::<f64>()
        / n;
    (mean, var)
}

/// Mean squared difference between each pixel and the mean of its 4 neighbours, over rows
/// `rows`: the high-frequency energy that aliasing inflates.
fn high_pass_energy(image: &GrayImage, rows: std::ops::Range<u32>) -> f64 {
    let at = |x: u32, y: u32| f64::from(image.get(x, y).unwrap());
    let mut sum = 0.0;
    let mut n = 0.0;
    for y in rows.start.max(1)..rows.end.min(image.height_px - 1) {
        for x in 1..image.width_px - 1 {
            let neighbours = 0.25 * (at(x - 1, y) + at(x + 1, y) + at(x, y - 1) + at(x, y + 1));
            sum += (at(x, y) - neighbours).powi(2);
            n += 1.0;
        }
    }
    sum / n
}

/// A checkerboard of 1-texel squares as the "pad", far larger than the view, seen from high
/// up: each pixel covers ~2.6 × 2.6 texels. The true average is uniform gray (127.5); point
/// sampling level 0 gives Moiré.
#[test]
fn mipmapping_removes_checkerboard_moire() {
    let n = 1024usize;
    let checker: Vec<u8> = (0..n * n)
        .map(|i| {
            if (i % n + i / n).is_multiple_of(2) {
                0
            } else {
                255
            }
        })
        .collect();
    let pad = GrayImage::new(n as u32, n as u32, checker).unwrap();
    let camera = CameraModel {
        width_px: 160,
        height_px: 120,
        hfov_rad: 0.6,
        ..CameraModel::default()
    };
    let view = View::level([0.3, 0.2, -40.0], 0.1);
    let render = |mip: bool| {
        let mut r = Renderer::new(
            camera,
            &pad,
            60.0,
            RenderConfig {
                ground_tile_px: 64,
                ..config(mip)
            },
        )
        .unwrap();
        let (image, truth) = r.render_image(&view, 0).unwrap();
        // The view lies inside the pad.
        assert!(!truth.in_view && truth.width_px > 2.0 * 160.0);
        image
    };
    let (mean_mip, var_mip) = mean_var(&render(true).pixels);
    let (mean_raw, var_raw) = mean_var(&render(false).pixels);
    eprintln!(
        "checkerboard: mip mean {mean_mip:.1} var {var_mip:.1}; level 0 mean {mean_raw:.1} var {var_raw:.1}"
    );
    assert!((mean_mip - 127.5).abs() < 2.0, "mip-mapped mean {mean_mip}");
    assert!(
        var_raw > 500.0,
        "without mip-mapping the checkerboard aliases (var {var_raw})"
    );
    assert!(
        var_mip < var_raw / 4.0,
        "mip-mapped variance {var_mip} vs {var_raw}"
    );
    assert!(
        var_mip < 4.0,
        "mip-mapped checkerboard is near uniform gray (var {var_mip})"
    );
}

/// The grass seen from 40 m (about 20 texels per pixel) and at a grazing angle: aliasing turns
/// the fine blades into pixel-to-pixel noise.
#[test]
fn mipmapping_removes_grass_aliasing() {
    let pad = GrayImage::new(2, 2, vec![10, 245, 245, 10]).unwrap();
    let high = View::level([100.0, 100.0, -40.0], 0.3);
    let mut grazing = View::level([100.0, 100.0, -3.0], 0.3);
    grazing.body_to_ned = body_to_ned_from_euler(0.0, 1.2, 0.3);
    for (name, view, rows) in [("high", high, 0..480), ("grazing", grazing, 150..300)] {
        let energy = |mip: bool| {
            let mut r = Renderer::new(CameraModel::default(), &pad, 0.9, config(mip)).unwrap();
            let (image, _) = r.render_image(&view, 0).unwrap();
            high_pass_energy(&image, rows.clone())
        };
        let (mip, raw) = (energy(true), energy(false));
        eprintln!(
            "{name}: high-pass energy mip {mip:.1}, level 0 {raw:.1}, ratio {:.3}",
            mip / raw
        );
        assert!(
            raw > 50.0,
            "{name}: level-0 sampling aliases (energy {raw})"
        );
        assert!(mip < raw / 4.0, "{name}: mip-mapped energy {mip} vs {raw}");
    }
}

/// Close up the texture is magnified: mip-mapping must not blur it (level 0 is used either
/// way in the middle of the image).
#[test]
fn mipmapping_keeps_magnified_detail() {
    let pad = GrayImage::new(2, 2, vec![10, 245, 245, 10]).unwrap();
    let view = View::level([100.0, 100.0, -0.8], 0.3);
    let render = |mip: bool| {
        let mut r = Renderer::new(CameraModel::default(), &pad, 0.9, config(mip)).unwrap();
        r.render_image(&view, 0).unwrap().0
    };
    let (a, b) = (render(true), render(false));
    let mut diff = 0.0;
    let mut n = 0.0;
    for y in 180..300 {
        for x in 240..400 {
            diff += f64::from(a.get(x, y).unwrap().abs_diff(b.get(x, y).unwrap()));
            n += 1.0;
        }
    }
    let energy = high_pass_energy(&a, 180..300);
    eprintln!(
        "magnified: mean |mip − level 0| = {:.3}, high-pass energy {energy:.1}",
        diff / n
    );
    assert!(diff / n < 0.5, "mean difference {}", diff / n);
    assert!(energy > 2.0, "the close-up grass has detail ({energy})");
}
