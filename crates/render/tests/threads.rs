//! Rendering on several threads gives the very frames one thread gives (the lockstep
//! simulation's results must not depend on how many cores rendered them).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use msgs::CameraModel;
use render::{GrayImage, RenderConfig, Renderer, View};

fn frame(threads: usize, config: RenderConfig, view: &View, stride: usize) -> Vec<u8> {
    let pad = GrayImage::new(512, 512, detect::pad::render_default_pad(512)).unwrap();
    let camera = CameraModel::default();
    let mut r = Renderer::new(camera, &pad, 0.9, config).unwrap();
    r.set_threads(threads);
    assert_eq!(r.threads(), threads);
    // Bytes past each row's width are the caller's: they must stay as they were.
    let mut out = vec![7u8; stride * camera.height_px as usize];
    for index in 0..3 {
        r.render(view, index, &mut out, stride).unwrap();
    }
    out
}

#[test]
fn every_thread_count_renders_the_same_bytes_with_noise_and_motion_blur() {
    let mut moving = View::level([0.4, -0.3, -3.0], 0.3);
    moving.velocity_ned_mps = [0.8, -0.4, 0.3];
    moving.angular_rate_body_radps = [0.2, -0.1, 0.5];
    let still = View::level([0.4, -0.3, -3.0], 0.3);
    let blur = RenderConfig {
        motion_blur: true,
        motion_blur_samples: 4,
        exposure_time_s: 0.02,
        ..RenderConfig::default()
    };
    for (what, config, view) in [
        ("still, noisy", RenderConfig::default(), &still),
        ("moving, motion blur", blur, &moving),
    ] {
        for stride in [640, 700] {
            let one = frame(1, config, view, stride);
            for threads in [2, 3, 7] {
                assert!(
                    frame(threads, config, view, stride) == one,
                    "{what}, stride {stride}: {threads} threads differ from one"
                );
            }
            assert!(
                one.chunks(stride)
                    .all(|row| row[640..].iter().all(|&b| b == 7))
            );
        }
    }
}
