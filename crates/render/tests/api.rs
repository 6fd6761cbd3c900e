//! Determinism, the caller's buffer, and errors instead of panics.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use msgs::CameraModel;
use render::{
    GrayImage, RenderConfig, RenderError, Renderer, SKY_RADIANCE, View, body_to_ned_from_euler,
};

fn pad() -> GrayImage {
    GrayImage::new(256, 256, detect::pad::render_default_pad(256)).unwrap()
}

fn small_config() -> RenderConfig {
    // A small tile keeps the renderer quick to build; everything else is the default
    // (noise on).
    RenderConfig {
        ground_tile_px: 256,
        ..RenderConfig::default()
    }
}

fn renderer(config: RenderConfig) -> Renderer {
    Renderer::new(CameraModel::default(), &pad(), 0.9, config).unwrap()
}

fn view() -> View {
    let mut v = View::level([0.2, -0.1, -2.5], 0.4);
    v.pad_yaw_rad = 0.2;
    v
}

#[test]
fn same_inputs_give_identical_bytes_and_frames_differ() {
    let mut a = renderer(small_config());
    let mut b = renderer(small_config());
    let (first, truth_a) = a.render_image(&view(), 7).unwrap();
    let (again, _) = a.render_image(&view(), 7).unwrap();
    let (other_instance, truth_b) = b.render_image(&view(), 7).unwrap();
    assert_eq!(first, again, "the same renderer twice");
    assert_eq!(
        first, other_instance,
        "a second renderer with the same config"
    );
    assert_eq!(truth_a, truth_b);
    let (next_frame, _) = a.render_image(&view(), 8).unwrap();
    let changed = first
        .pixels
        .iter()
        .zip(&next_frame.pixels)
        .filter(|(x, y)| x != y)
        .count();
    assert!(
        changed > first.pixels.len() / 2,
        "another frame index draws other noise ({changed} pixels changed)"
    );
    // Without noise the frame index does not matter.
    let quiet = RenderConfig {
        noise_sigma: 0.0,
        shot_noise: 0.0,
        ..small_config()
    };
    let mut q = renderer(quiet);
    assert_eq!(
        q.render_image(&view(), 1).unwrap().0,
        q.render_image(&view(), 2).unwrap().0
    );
    // Another ground seed is another ground (and other noise).
    let mut c = renderer(RenderConfig {
        ground_seed: 2,
        ..small_config()
    });
    assert_ne!(c.render_image(&view(), 7).unwrap().0, first);
}

#[test]
fn stride_is_honoured_and_padding_untouched() {
    let mut r = renderer(small_config());
    let (packed, truth) = r.render_image(&view(), 3).unwrap();
    let (w, h) = (640usize, 480usize);
    let stride = w + 13;
    // The last row may end at its last pixel.
    let mut buffer = vec![0xAB_u8; stride * (h - 1) + w];
    let truth_strided = r.render(&view(), 3, &mut buffer, stride).unwrap();
    assert_eq!(truth, truth_strided);
    for y in 0..h {
        let row = &buffer[y * stride..y * stride + w];
        assert_eq!(row, &packed.pixels[y * w..(y + 1) * w], "row {y}");
        if y + 1 < h {
            assert!(
                buffer[y * stride + w..(y + 1) * stride]
                    .iter()
                    .all(|&b| b == 0xAB),
                "padding of row {y} untouched"
            );
        }
    }
}

#[test]
fn bad_buffers_are_errors() {
    let mut r = renderer(small_config());
    let mut small = vec![0u8; 640 * 480 - 1];
    let err = r.render(&view(), 0, &mut small, 640).unwrap_err();
    assert!(matches!(err, RenderError::Buffer(_)), "{err}");
    let mut enough = vec![0u8; 640 * 480];
    let err = r.render(&view(), 0, &mut enough, 639).unwrap_err();
    assert!(matches!(err, RenderError::Buffer(_)), "{err}");
    assert!(err.to_string().contains("stride"), "{err}");
    let err = r.render(&view(), 0, &mut enough, usize::MAX).unwrap_err();
    assert!(matches!(err, RenderError::Buffer(_)), "{err}");
    let err = r.render(&view(), 0, &mut [], 640).unwrap_err();
    assert!(matches!(err, RenderError::Buffer(_)), "{err}");
}

#[test]
fn invalid_configs_name_the_field() {
    let d = small_config();
    let cases: Vec<(&str, RenderConfig)> = vec![
        (
            "ground_texel_m",
            RenderConfig {
                ground_texel_m: 0.0,
                ..d
            },
        ),
        (
            "ground_texel_m",
            RenderConfig {
                ground_texel_m: f64::NAN,
                ..d
            },
        ),
        (
            "ground_texel_m",
            RenderConfig {
                ground_texel_m: -0.01,
                ..d
            },
        ),
        (
            "ground_tile_px",
            RenderConfig {
                ground_tile_px: 1000,
                ..d
            },
        ),
        (
            "ground_tile_px",
            RenderConfig {
                ground_tile_px: 0,
                ..d
            },
        ),
        (
            "ground_tile_px",
            RenderConfig {
                ground_tile_px: 1 << 20,
                ..d
            },
        ),
        (
            "ground_contrast",
            RenderConfig {
                ground_contrast: -1.0,
                ..d
            },
        ),
        (
            "exposure",
            RenderConfig {
                exposure: f64::INFINITY,
                ..d
            },
        ),
        (
            "exposure",
            RenderConfig {
                exposure: -1.0,
                ..d
            },
        ),
        (
            "illumination",
            RenderConfig {
                illumination: f64::NAN,
                ..d
            },
        ),
        (
            "noise_sigma",
            RenderConfig {
                noise_sigma: -2.0,
                ..d
            },
        ),
        (
            "noise_sigma",
            RenderConfig {
                noise_sigma: f64::NAN,
                ..d
            },
        ),
        (
            "shot_noise",
            RenderConfig {
                shot_noise: -0.1,
                ..d
            },
        ),
        (
            "vignetting",
            RenderConfig {
                vignetting: 1.5,
                ..d
            },
        ),
        (
            "vignetting",
            RenderConfig {
                vignetting: f64::NAN,
                ..d
            },
        ),
        (
            "motion_blur_samples",
            RenderConfig {
                motion_blur_samples: 0,
                ..d
            },
        ),
        (
            "motion_blur_samples",
            RenderConfig {
                motion_blur_samples: 1000,
                ..d
            },
        ),
        (
            "exposure_time_s",
            RenderConfig {
                exposure_time_s: -0.01,
                ..d
            },
        ),
        (
            "exposure_time_s",
            RenderConfig {
                exposure_time_s: f64::NAN,
                ..d
            },
        ),
    ];
    for (field, config) in cases {
        let err = Renderer::new(CameraModel::default(), &pad(), 0.9, config).unwrap_err();
        match &err {
            RenderError::Config { field: f, .. } => assert_eq!(*f, field, "{err}"),
            other => panic!("{field}: expected a config error, got {other}"),
        }
        assert!(err.to_string().contains(field), "{err}");
        assert_eq!(config.validate().unwrap_err(), err);
    }
    assert!(RenderConfig::default().validate().is_ok());
}

#[test]
fn invalid_pad_camera_and_view_are_errors() {
    let c = small_config();
    // Pad image.
    assert!(matches!(
        GrayImage::new(4, 4, vec![0; 15]),
        Err(RenderError::Image(_))
    ));
    assert!(matches!(
        GrayImage::new(0, 4, vec![]),
        Err(RenderError::Image(_))
    ));
    let oblong = GrayImage::new(4, 2, vec![0; 8]).unwrap();
    let err = Renderer::new(CameraModel::default(), &oblong, 0.9, c).unwrap_err();
    assert!(matches!(err, RenderError::Pad(_)), "{err}");
    let broken = GrayImage {
        width_px: 4,
        height_px: 4,
        pixels: vec![0; 3],
    };
    let err = Renderer::new(CameraModel::default(), &broken, 0.9, c).unwrap_err();
    assert!(matches!(err, RenderError::Image(_)), "{err}");
    for side in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let err = Renderer::new(CameraModel::default(), &pad(), side, c).unwrap_err();
        assert!(matches!(err, RenderError::Pad(_)), "{err}");
        assert!(err.to_string().contains("pad_side_m"), "{err}");
    }
    // Camera.
    let cams = [
        (
            "width_px",
            CameraModel {
                width_px: 0,
                ..CameraModel::default()
            },
        ),
        (
            "height_px",
            CameraModel {
                height_px: 0,
                ..CameraModel::default()
            },
        ),
        (
            "hfov_rad",
            CameraModel {
                hfov_rad: 0.0,
                ..CameraModel::default()
            },
        ),
        (
            "hfov_rad",
            CameraModel {
                hfov_rad: std::f64::consts::PI,
                ..CameraModel::default()
            },
        ),
        (
            "hfov_rad",
            CameraModel {
                hfov_rad: f64::NAN,
                ..CameraModel::default()
            },
        ),
        (
            "mount_yaw_deg",
            CameraModel {
                mount_yaw_deg: f64::NAN,
                ..CameraModel::default()
            },
        ),
    ];
    for (field, camera) in cams {
        let err = Renderer::new(camera, &pad(), 0.9, c).unwrap_err();
        assert!(
            matches!(&err, RenderError::Camera { field: f, .. } if *f == field),
            "{field}: {err}"
        );
    }
    // View.
    let mut r = renderer(c);
    let mut buffer = vec![0u8; 640 * 480];
    let mut v = view();
    v.camera_position_ned_m[2] = f64::NAN;
    let err = r.render(&v, 0, &mut buffer, 640).unwrap_err();
    assert!(
        matches!(
            &err,
            RenderError::View {
                field: "camera_position_ned_m",
                ..
            }
        ),
        "{err}"
    );
    let mut v = view();
    v.body_to_ned[0][0] = 2.0;
    let err = r.render(&v, 0, &mut buffer, 640).unwrap_err();
    assert!(
        matches!(
            &err,
            RenderError::View {
                field: "body_to_ned",
                ..
            }
        ),
        "{err}"
    );
    let mut v = view();
    v.body_to_ned = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]; // a reflection
    assert!(r.render(&v, 0, &mut buffer, 640).is_err());
    let mut v = view();
    v.velocity_ned_mps[1] = f64::INFINITY;
    assert!(matches!(
        r.render(&v, 0, &mut buffer, 640),
        Err(RenderError::View {
            field: "velocity_ned_mps",
            ..
        })
    ));
}

#[test]
fn config_reads_from_a_render_table() {
    #[derive(serde::Deserialize)]
    struct File {
        render: RenderConfig,
    }
    let file: File = toml::from_str("[render]\nmipmapping = false\nnoise_sigma = 1.5\n").unwrap();
    assert_eq!(
        file.render,
        RenderConfig {
            mipmapping: false,
            noise_sigma: 1.5,
            ..RenderConfig::default()
        }
    );
    let defaults: File = toml::from_str("[render]\n").unwrap();
    assert_eq!(defaults.render, RenderConfig::default());
    let d = RenderConfig::default();
    assert!(d.mipmapping && !d.motion_blur);
    assert_eq!(
        (
            d.ground_texel_m,
            d.ground_tile_px,
            d.ground_seed,
            d.ground_contrast
        ),
        (0.01, 1024, 1, 1.0)
    );
    assert_eq!((d.exposure, d.illumination), (1.0, 1.0));
    assert_eq!((d.noise_sigma, d.shot_noise, d.vignetting), (2.0, 0.3, 0.2));
    assert_eq!((d.motion_blur_samples, d.exposure_time_s), (4, 0.01));
    let err = toml::from_str::<File>("[render]\nmipmaping = false\n")
        .err()
        .expect("a misspelt key is rejected");
    assert!(err.to_string().contains("mipmaping"), "{err}");
    let text = toml::to_string(&d).unwrap();
    assert_eq!(toml::from_str::<RenderConfig>(&text).unwrap(), d);
}

#[test]
fn rays_that_miss_the_ground_see_the_sky() {
    let quiet = RenderConfig {
        noise_sigma: 0.0,
        shot_noise: 0.0,
        vignetting: 0.0,
        ..small_config()
    };
    let mut r = renderer(quiet);
    let sky = SKY_RADIANCE.round() as u8;
    // Upside down: looking up.
    let mut up = view();
    up.body_to_ned = body_to_ned_from_euler(std::f64::consts::PI, 0.0, 0.0);
    let (image, truth) = r.render_image(&up, 0).unwrap();
    assert!(image.pixels.iter().all(|&p| p == sky));
    assert!(!truth.in_view);
    // Under the ground.
    let (image, _) = r
        .render_image(&View::level([0.0, 0.0, 1.0], 0.0), 0)
        .unwrap();
    assert!(image.pixels.iter().all(|&p| p == sky));
    // Pitched up 80°: the sky at the top, the ground at the bottom.
    let mut horizon = view();
    horizon.body_to_ned = body_to_ned_from_euler(0.0, 80f64.to_radians(), 0.0);
    let (image, _) = r.render_image(&horizon, 0).unwrap();
    assert!((0..640).all(|x| image.get(x, 0) == Some(sky)));
    assert!((0..640).filter(|&x| image.get(x, 479) != Some(sky)).count() > 600);
}
