//! Exposure, illumination, vignetting, noise statistics and motion blur.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use msgs::CameraModel;
use render::{GrayImage, RenderConfig, Renderer, View};

fn quiet() -> RenderConfig {
    RenderConfig {
        ground_tile_px: 256,
        noise_sigma: 0.0,
        shot_noise: 0.0,
        vignetting: 0.0,
        ..RenderConfig::default()
    }
}

/// A uniform "pad" of `gray` so large that it fills the view: a flat field.
fn flat_field(gray: u8, config: RenderConfig) -> Renderer {
    let pad = GrayImage::new(4, 4, vec![gray; 16]).unwrap();
    Renderer::new(CameraModel::default(), &pad, 1000.0, config).unwrap()
}

fn mean(pixels: &[u8]) -> f64 {
    pixels.iter().map(|&p| f64::from(p)).sum::<f64>() / pixels.len() as f64
}

fn std_dev(pixels: &[u8]) -> f64 {
    let m = mean(pixels);
    (pixels
        .iter()
        .map(|&p| (f64::from(p) - m).powi(2))
        .sum::<f64>()
        / pixels.len() as f64)
        .sqrt()
}

/// Grass only (the pad is elsewhere).
fn grass_mean(config: RenderConfig) -> f64 {
    let pad = GrayImage::new(2, 2, vec![10, 245, 245, 10]).unwrap();
    let mut r = Renderer::new(CameraModel::default(), &pad, 0.9, config).unwrap();
    let (image, truth) = r
        .render_image(&View::level([50.0, 50.0, -3.0], 0.0), 0)
        .unwrap();
    assert!(!truth.in_view);
    mean(&image.pixels)
}

#[test]
fn exposure_and_illumination_scale_brightness() {
    let base = grass_mean(RenderConfig {
        exposure: 0.6,
        ..quiet()
    });
    let double = grass_mean(RenderConfig {
        exposure: 1.2,
        ..quiet()
    });
    let lit = grass_mean(RenderConfig {
        exposure: 0.6,
        illumination: 2.0,
        ..quiet()
    });
    eprintln!("grass mean at exposure 0.6: {base:.2}, 1.2: {double:.2}, lit ×2: {lit:.2}");
    assert!((40.0..80.0).contains(&base), "{base}");
    assert!(
        (double / base - 2.0).abs() < 0.03,
        "doubling exposure: {base} → {double}"
    );
    assert!(
        (lit / base - 2.0).abs() < 0.03,
        "doubling illumination: {base} → {lit}"
    );
    // Saturation: the bright blades clip, so a further doubling no longer doubles.
    let bright = grass_mean(RenderConfig {
        exposure: 2.4,
        ..quiet()
    });
    let glare = grass_mean(RenderConfig {
        exposure: 20.0,
        ..quiet()
    });
    assert!(
        bright < 2.0 * double - 5.0,
        "clipping at 255: {double} → {bright}"
    );
    assert!(glare > 254.0, "{glare}");
    assert_eq!(
        grass_mean(RenderConfig {
            exposure: 0.0,
            ..quiet()
        }),
        0.0
    );
}

#[test]
fn vignetting_darkens_the_corners() {
    let (plain, _) = flat_field(200, quiet())
        .render_image(&View::level([0.0, 0.0, -2.0], 0.0), 0)
        .unwrap();
    assert!(
        plain.pixels.iter().all(|&p| p == 200),
        "no vignetting: a flat field stays flat"
    );
    let mut r = flat_field(
        200,
        RenderConfig {
            vignetting: 0.5,
            ..quiet()
        },
    );
    let (image, _) = r
        .render_image(&View::level([0.0, 0.0, -2.0], 0.0), 0)
        .unwrap();
    let at = |x: u32, y: u32| i32::from(image.get(x, y).unwrap());
    for (x, y) in [(0, 0), (639, 0), (0, 479), (639, 479)] {
        assert!(
            (at(x, y) - 100).abs() <= 1,
            "corner ({x}, {y}) = {}",
            at(x, y)
        );
    }
    assert!((at(319, 239) - 200).abs() <= 1, "centre {}", at(319, 239));
    // Monotonic along the diagonal, and symmetric.
    let diagonal: Vec<i32> = (0..240).map(|k| at(319 - k * 319 / 239, 239 - k)).collect();
    assert!(diagonal.windows(2).all(|w| w[1] <= w[0]), "{diagonal:?}");
    assert_eq!(at(0, 240), at(639, 239));
}

#[test]
fn noise_has_the_configured_statistics() {
    let config = RenderConfig {
        noise_sigma: 2.0,
        shot_noise: 0.3,
        ..quiet()
    };
    let mut r = flat_field(100, config);
    let (image, _) = r
        .render_image(&View::level([0.0, 0.0, -2.0], 0.0), 5)
        .unwrap();
    // Read and shot noise add in variance: 2² + 0.3² · 100, plus 1/12 from rounding.
    let expected = (4.0f64 + 0.09 * 100.0 + 1.0 / 12.0).sqrt();
    let (m, s) = (mean(&image.pixels), std_dev(&image.pixels));
    eprintln!("flat 100: mean {m:.3}, std {s:.3} (expected {expected:.3})");
    assert!((m - 100.0).abs() < 0.1, "mean {m}");
    assert!(
        (s / expected - 1.0).abs() < 0.03,
        "std {s}, expected {expected}"
    );
    // Shot noise grows with the signal.
    let (bright, _) = flat_field(200, config)
        .render_image(&View::level([0.0, 0.0, -2.0], 5.0), 5)
        .unwrap();
    let expected_bright = (4.0f64 + 0.09 * 200.0 + 1.0 / 12.0).sqrt();
    let s_bright = std_dev(&bright.pixels);
    assert!(
        (s_bright / expected_bright - 1.0).abs() < 0.03,
        "{s_bright} vs {expected_bright}"
    );
    // Neighbouring pixels and rows are uncorrelated.
    let d: Vec<f64> = image.pixels.iter().map(|&p| f64::from(p) - m).collect();
    let corr = |offset: usize| {
        let n = d.len() - offset;
        (0..n).map(|i| d[i] * d[i + offset]).sum::<f64>() / n as f64 / (s * s)
    };
    for offset in [1, 5, 640] {
        assert!(
            corr(offset).abs() < 0.02,
            "correlation at {offset}: {}",
            corr(offset)
        );
    }
}

fn gradient_energy(image: &GrayImage) -> (f64, f64) {
    let at = |x: u32, y: u32| f64::from(image.get(x, y).unwrap());
    let (mut ex, mut ey) = (0.0, 0.0);
    for y in 0..image.height_px - 1 {
        for x in 0..image.width_px - 1 {
            ex += (at(x + 1, y) - at(x, y)).powi(2);
            ey += (at(x, y + 1) - at(x, y)).powi(2);
        }
    }
    (ex, ey)
}

#[test]
fn motion_blur_smears_along_the_motion() {
    let pad = GrayImage::new(256, 256, detect::pad::render_default_pad(256)).unwrap();
    let blur = RenderConfig {
        motion_blur: true,
        motion_blur_samples: 8,
        exposure_time_s: 0.02,
        ..quiet()
    };
    let mut sharp = Renderer::new(CameraModel::default(), &pad, 0.9, quiet()).unwrap();
    let mut blurred = Renderer::new(CameraModel::default(), &pad, 0.9, blur).unwrap();
    let still = View::level([0.1, 0.0, -2.0], 0.0);
    // Not moving: blur on is the same image.
    assert_eq!(
        sharp.render_image(&still, 0).unwrap().0,
        blurred.render_image(&still, 0).unwrap().0
    );
    // Moving east at 2 m/s for 20 ms: 4 cm, about 4 px to the right in the image.
    let moving = View {
        velocity_ned_mps: [0.0, 2.0, 0.0],
        ..still
    };
    let (a, truth_a) = sharp.render_image(&moving, 0).unwrap();
    let (b, truth_b) = blurred.render_image(&moving, 0).unwrap();
    assert_eq!(
        truth_a, truth_b,
        "the ground truth is the exposure's centre"
    );
    let (ax, ay) = gradient_energy(&a);
    let (bx, by) = gradient_energy(&b);
    eprintln!(
        "gradient energy x/y sharp {:.3}, blurred {:.3}",
        ax / ay,
        bx / by
    );
    assert!(bx < 0.5 * ax, "horizontal detail is smeared: {ax} → {bx}");
    // Along x more than along y (a horizontal smear also averages vertical differences, but
    // less).
    assert!(
        bx / by < 0.6 * ax / ay,
        "x/y energy {} → {}",
        ax / ay,
        bx / by
    );
    // Yawing: the image turns about its centre, so the corners smear, the centre barely.
    let yawing = View {
        angular_rate_body_radps: [0.0, 0.0, 2.0],
        ..still
    };
    let (c, _) = sharp.render_image(&yawing, 0).unwrap();
    let (d, _) = blurred.render_image(&yawing, 0).unwrap();
    let diff = |x0: u32, y0: u32| {
        let mut sum = 0.0;
        for y in y0..y0 + 40 {
            for x in x0..x0 + 40 {
                sum += f64::from(c.get(x, y).unwrap().abs_diff(d.get(x, y).unwrap()));
            }
        }
        sum / 1600.0
    };
    let (centre, corner) = (diff(300, 220), diff(0, 0));
    eprintln!("yaw blur: mean change centre {centre:.2}, corner {corner:.2}");
    assert!(corner > 3.0 * centre, "centre {centre}, corner {corner}");
}
