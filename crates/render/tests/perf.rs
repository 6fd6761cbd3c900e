//! Render time of a 640 × 480 frame at several views, printed (never asserted: the machine is
//! shared). A measurement, not a test, so it runs only when asked:
//! `cargo test --release -p render --test perf -- --ignored --nocapture`
//! (`touchdown bench render_640` measures the same beside a baseline).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Instant;

use msgs::CameraModel;
use render::{GrayImage, RenderConfig, Renderer, View, body_to_ned_from_euler};

fn median_ms(renderer: &mut Renderer, view: &View) -> f64 {
    let mut buffer = vec![0u8; 640 * 480];
    renderer.render(view, 0, &mut buffer, 640).unwrap();
    let mut batches: Vec<f64> = (0..7)
        .map(|b| {
            let start = Instant::now();
            for i in 0..10 {
                renderer.render(view, b * 10 + i, &mut buffer, 640).unwrap();
            }
            start.elapsed().as_secs_f64() * 1e3 / 10.0
        })
        .collect();
    batches.sort_by(f64::total_cmp);
    batches[batches.len() / 2]
}

#[test]
#[ignore]
fn render_time_640x480() {
    let pad = GrayImage::new(1024, 1024, detect::pad::render_default_pad(1024)).unwrap();
    let camera = CameraModel::default();
    let start = Instant::now();
    let mut renderer = Renderer::new(camera, &pad, 0.9, RenderConfig::default()).unwrap();
    eprintln!(
        "Renderer::new (1024² ground, 1024² pad): {:.1} ms",
        start.elapsed().as_secs_f64() * 1e3
    );
    let mut approach = View::level([0.4, -0.3, -2.5], 0.5);
    approach.pad_yaw_rad = 0.3;
    let mut tilted = View::level([1.0, 0.5, -4.0], -0.7);
    tilted.body_to_ned = body_to_ned_from_euler(0.1, -0.15, -0.7);
    let close = View::level([0.0, 0.0, -0.5], 0.2);
    let mut horizon = View::level([0.0, 0.0, -3.0], 0.0);
    horizon.body_to_ned = body_to_ned_from_euler(0.0, 0.9, 0.0);
    for (name, view) in [
        ("2.5 m, pad in view", approach),
        ("4 m, tilted", tilted),
        ("0.5 m, pad fills the view", close),
        ("pitched 52°, horizon", horizon),
        ("40 m", View::level([3.0, 2.0, -40.0], 1.0)),
    ] {
        eprintln!(
            "render 640x480, default config (mip-mapping, noise), {name}: {:.2} ms (median of 7 × 10)",
            median_ms(&mut renderer, &view)
        );
    }
    let mut blurred = Renderer::new(
        camera,
        &pad,
        0.9,
        RenderConfig {
            motion_blur: true,
            ..RenderConfig::default()
        },
    )
    .unwrap();
    let moving = View {
        velocity_ned_mps: [1.0, 0.5, 0.2],
        angular_rate_body_radps: [0.2, 0.1, 0.5],
        ..approach
    };
    eprintln!(
        "render 640x480 with motion blur (4 sub-exposures): {:.2} ms",
        median_ms(&mut blurred, &moving)
    );
}
