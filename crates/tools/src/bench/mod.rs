//! `touchdown bench`: each benchmark beside a baseline measured in the same run, interleaved
//! sample by sample so that both see the same machine state.

use std::hint::black_box;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use detect::scene::{PadPose, Scene, SceneSpec, render};
use detect::{Detector, DetectorConfig, DetectorKind, PadTemplate, RoiHint};
use flight::stats::median;
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::{SMatrix, SVector};
use opencv::calib3d;
use opencv::core::{self, DMatch, KeyPoint, Mat, Point2f, Ptr, Vector};
use opencv::features2d::{BFMatcher, Feature2D};
use opencv::prelude::*;
pub mod board;
#[cfg(feature = "sim")]
pub mod logging;
mod result;

pub use result::BenchResult;

use track::{
    ConstantVelocityKalman, KalmanFilter, PAPER_P0_DIAG, PAPER_Q_DIAG, PAPER_R_DIAG,
    ReferenceKalman,
};

/// The benchmarks, in the order they run.
pub(crate) const NAMES: [&str; 12] = [
    "kf_step",
    "kf_step_structured",
    "control_step",
    "render_640",
    "sim_step",
    "detect_sift_640",
    "detect_sift_320",
    "detect_orb_640",
    "detect_roi_640",
    "detect_marker_640",
    "frame_transport",
    "record_overhead",
];

/// Options for a bench run.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    /// Frames per detection benchmark (each timed once for ours and once for the baseline).
    pub frames: usize,
    /// Batches of 1000 steps for the filter benchmark.
    pub kf_batches: usize,
    pub progress: bool,
}

impl Default for BenchOptions {
    fn default() -> Self {
        Self {
            frames: 30,
            kf_batches: 200,
            progress: true,
        }
    }
}

/// Times `ours` and `baseline` alternately, `samples` times each; returns both medians in ns.
fn interleaved(
    samples: usize,
    bar: &ProgressBar,
    mut ours: impl FnMut() -> Result<()>,
    mut baseline: impl FnMut() -> Result<()>,
) -> Result<(f64, f64)> {
    // One untimed round of each: first-call allocations and caches.
    ours()?;
    baseline()?;
    let mut a = Vec::with_capacity(samples);
    let mut b = Vec::with_capacity(samples);
    for _ in 0..samples {
        let t = Instant::now();
        ours()?;
        a.push(t.elapsed().as_nanos() as f64);
        let t = Instant::now();
        baseline()?;
        b.push(t.elapsed().as_nanos() as f64);
        bar.inc(1);
    }
    Ok((median(&a), median(&b)))
}

/// Runs the named benchmarks (all when `names` is empty).
pub fn run(names: &[String], options: &BenchOptions) -> Result<Vec<BenchResult>> {
    for n in names {
        if !NAMES.contains(&n.as_str()) {
            bail!(
                "unknown benchmark {n:?}; the benchmarks are {}",
                NAMES.join(", ")
            );
        }
    }
    let selected: Vec<&'static str> = NAMES
        .into_iter()
        .filter(|n| names.is_empty() || names.iter().any(|m| m == n))
        .collect();
    let total: usize = selected
        .iter()
        .map(|n| {
            if matches!(*n, "kf_step" | "kf_step_structured") {
                options.kf_batches
            } else {
                options.frames
            }
        })
        .sum();
    let bar = if options.progress {
        ProgressBar::new(total as u64)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template("{msg:16} [{bar:30}] {pos}/{len} {elapsed}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    let mut out = Vec::new();
    for name in selected {
        bar.set_message(name);
        let result = match name {
            "kf_step" => bench_kf(options.kf_batches, &bar, KfSubject::Generic)?,
            "kf_step_structured" => bench_kf(options.kf_batches, &bar, KfSubject::Structured)?,
            "control_step" => bench_control(options.kf_batches, &bar)?,
            #[cfg(feature = "sim")]
            "render_640" => bench_render(options.frames, &bar)?,
            #[cfg(feature = "sim")]
            "sim_step" => bench_sim(options.frames, &bar)?,
            #[cfg(not(feature = "sim"))]
            "render_640" | "sim_step" => {
                bail!("{name} needs the simulator: this build was made without the `sim` feature")
            }
            "detect_sift_640" => {
                bench_vs_bare(name, DetectorKind::Sift, 640, options.frames, &bar)?
            }
            "detect_sift_320" => {
                bench_vs_bare(name, DetectorKind::Sift, 320, options.frames, &bar)?
            }
            "detect_orb_640" => bench_vs_bare(name, DetectorKind::Orb, 640, options.frames, &bar)?,
            "detect_roi_640" => bench_roi(options.frames, &bar)?,
            "detect_marker_640" => bench_marker(options.frames, &bar)?,
            "frame_transport" => bench_frame_transport(options.frames, &bar)?,
            #[cfg(feature = "sim")]
            "record_overhead" => logging::bench_record_overhead(options.frames, &bar)?,
            #[cfg(not(feature = "sim"))]
            "record_overhead" => {
                bail!("{name} needs the simulator: this build was made without the `sim` feature")
            }
            _ => unreachable!("names were checked above"),
        };
        out.push(result);
    }
    bar.finish_and_clear();
    Ok(out)
}

const KF_STEPS_PER_BATCH: usize = 1000;

/// Which filter a `kf_step*` result is about; all three filters run in every such benchmark.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum KfSubject {
    /// `KalmanFilter<10, 5>` with the model's A and H as dense matrices (`kf_step`).
    Generic,
    /// `ConstantVelocityKalman<10, 5>`, the same model by blocks (`kf_step_structured`).
    Structured,
}

/// Largest state difference between the two filters, relative to the largest state entry,
/// above which the benchmark refuses to report (they implement the same filter).
const KF_AGREEMENT_REL: f64 = 1e-9;

fn bench_kf(batches: usize, bar: &ProgressBar, subject: KfSubject) -> Result<BenchResult> {
    const DT_S: f64 = 0.1;
    let mut a = SMatrix::<f64, 10, 10>::identity();
    for i in 0..5 {
        a[(i, i + 5)] = DT_S;
    }
    let mut h = SMatrix::<f64, 5, 10>::zeros();
    for i in 0..5 {
        h[(i, i)] = 1.0;
    }
    let z0 = [320.0, 240.0, 80.0, 80.0, 10.0];
    let x0 = SVector::<f64, 10>::from_fn(|i, _| if i < 5 { z0[i] } else { 0.0 });
    let p0 = SMatrix::from_diagonal(&SVector::from(PAPER_P0_DIAG));
    let q = SMatrix::from_diagonal(&SVector::from(PAPER_Q_DIAG));
    let r = SMatrix::from_diagonal(&SVector::from(PAPER_R_DIAG));
    let fresh = || KalmanFilter::<10, 5>::new(x0, p0, a, h, q, r);
    let fresh_structured = || ConstantVelocityKalman::<10, 5>::new(x0, p0, DT_S, q, r);
    let mut generic = fresh()?;
    let mut structured = fresh_structured()?;
    let mut reference = ReferenceKalman::paper(DT_S);
    reference.initialise(&z0);
    // A target drifting at constant speed, with a deterministic wiggle as noise.
    let measurement = |k: usize| {
        let t = k as f64 * DT_S;
        let wiggle = ((k * 7919) % 13) as f64 / 13.0 - 0.5;
        [
            320.0 + 12.0 * t + wiggle,
            240.0 - 7.0 * t - wiggle,
            80.0,
            80.0,
            10.0 + 0.1 * wiggle,
        ]
    };
    let (mut k_generic, mut k_structured, mut k_ref) = (0usize, 0usize, 0usize);
    // Restart each batch so values stay in a realistic range.
    let mut run_generic = || -> Result<()> {
        generic = fresh()?;
        for _ in 0..KF_STEPS_PER_BATCH {
            k_generic += 1;
            generic.predict()?;
            black_box(generic.update(&SVector::from(measurement(k_generic % 1000)))?);
        }
        Ok(())
    };
    let mut run_structured = || -> Result<()> {
        structured = fresh_structured()?;
        for _ in 0..KF_STEPS_PER_BATCH {
            k_structured += 1;
            structured.predict()?;
            black_box(structured.update(&SVector::from(measurement(k_structured % 1000)))?);
        }
        Ok(())
    };
    let mut run_reference = || -> Result<()> {
        reference = ReferenceKalman::paper(DT_S);
        reference.initialise(&z0);
        for _ in 0..KF_STEPS_PER_BATCH {
            k_ref += 1;
            reference.predict();
            reference.update(&measurement(k_ref % 1000))?;
            black_box(reference.state());
        }
        Ok(())
    };
    // Like `interleaved`, with three contestants: one untimed round each, then each timed
    // once per sample, in turn, so all three see the same machine state.
    run_generic()?;
    run_structured()?;
    run_reference()?;
    let (mut t_generic, mut t_structured, mut t_ref) = (
        Vec::with_capacity(batches),
        Vec::with_capacity(batches),
        Vec::with_capacity(batches),
    );
    for _ in 0..batches {
        let t = Instant::now();
        run_generic()?;
        t_generic.push(t.elapsed().as_nanos() as f64);
        let t = Instant::now();
        run_structured()?;
        t_structured.push(t.elapsed().as_nanos() as f64);
        let t = Instant::now();
        run_reference()?;
        t_ref.push(t.elapsed().as_nanos() as f64);
        bar.inc(1);
    }
    // Same measurements, same number of steps: the two filters must end in the same state.
    let scale = generic.state().abs().max();
    let disagreement = (structured.state() - generic.state()).abs().max() / scale;
    // Also refuses NaN.
    if disagreement.is_nan() || disagreement > KF_AGREEMENT_REL {
        bail!(
            "structured and generic filters disagree: state differs by {disagreement:e} (relative)"
        );
    }
    let per = KF_STEPS_PER_BATCH as f64;
    let ns_generic = median(&t_generic) / per;
    let ns_structured = median(&t_structured) / per;
    let ns_ref = median(&t_ref) / per;
    let baseline = "dynamic-matrix filter (heap DMatrix, explicit inverse: the original's Eigen MatrixXd form)";
    Ok(match subject {
        KfSubject::Generic => BenchResult {
            name: "kf_step",
            median_ns: ns_generic,
            baseline,
            baseline_median_ns: ns_ref,
            ratio: ns_generic / ns_ref,
            samples: batches,
            note: Some(format!(
                "predict + update of the 10-state filter; {:.1}x faster than the baseline; \
                 the block-structured filter (kf_step_structured) in the same run: {ns_structured:.0} ns, \
                 {:.1}x faster than the baseline",
                ns_ref / ns_generic,
                ns_ref / ns_structured,
            )),
        },
        KfSubject::Structured => BenchResult {
            name: "kf_step_structured",
            median_ns: ns_structured,
            baseline,
            baseline_median_ns: ns_ref,
            ratio: ns_structured / ns_ref,
            samples: batches,
            note: Some(format!(
                "predict + update of the 10-state constant-velocity filter by blocks; {:.1}x faster \
                 than the baseline; the generic filter (kf_step) in the same run: {ns_generic:.0} ns, \
                 {:.1}x slower than this; states agree to {disagreement:.0e} (relative)",
                ns_ref / ns_structured,
                ns_generic / ns_structured,
            )),
        },
    })
}

fn bench_control(batches: usize, bar: &ProgressBar) -> Result<BenchResult> {
    use control::{ControlConfig, ControlInput, Controller};
    use msgs::{CameraModel, LandedState, PadObservation, Phase, Telemetry};
    use track::{PadTracker, TrackerConfig};

    let camera = CameraModel::default();
    let mut controller = Controller::new(ControlConfig::default(), camera, 0.9)?;
    let mut tracker = PadTracker::new(TrackerConfig::default())?;
    const FRAME_NS: u64 = 100_000_000;
    // A pad wandering a little around the centre, as in a descent.
    let observation = |k: u64| {
        let w = ((k * 7919) % 17) as f64 / 17.0 - 0.5;
        let (cx, cy) = (320.0 + 6.0 * w, 240.0 - 4.0 * w);
        PadObservation {
            t_ns: k * FRAME_NS,
            centre_px: [cx, cy],
            corners_px: [
                [cx - 40.0, cy - 40.0],
                [cx + 40.0, cy - 40.0],
                [cx + 40.0, cy + 40.0],
                [cx - 40.0, cy + 40.0],
            ],
            width_px: 80.0,
            height_px: 80.0,
            theta_deg: 2.0 * w,
            inliers: 40,
        }
    };
    let telemetry = |t_ns: u64| Telemetry {
        t_ns,
        link_ok: true,
        armed: true,
        offboard: true,
        landed: LandedState::InAir,
        height_m: Some(2.3),
        roll_rad: 0.01,
        pitch_rad: -0.02,
        yaw_rad: 0.0,
        velocity_body_mps: None,
        position_ned_m: None,
        fcu_landing: false,
    };
    let mut k_ctl = 1u64;
    let mut k_trk = 1u64;
    let first = tracker.step(0, Some(&observation(0)));
    let mut baseline_tracker = PadTracker::new(TrackerConfig::default())?;
    baseline_tracker.step(0, Some(&observation(0)));
    controller.force_phase(Phase::Descend, 0, Some(2.3));
    let mut track = first;
    let (m, b) = interleaved(
        batches,
        bar,
        || {
            for _ in 0..KF_STEPS_PER_BATCH {
                k_ctl += 1;
                let t_ns = k_ctl * FRAME_NS;
                track.t_ns = t_ns;
                let out = controller.step(&ControlInput {
                    t_ns,
                    track,
                    last_frame_t_ns: Some(t_ns),
                    observed_centre_px: None,
                    observed_theta_deg: None,
                    telemetry: telemetry(t_ns),
                });
                black_box(out);
                // Stay in Descend: the bench measures the servo path, not a landing.
                if controller.phase() != Phase::Descend {
                    controller.force_phase(Phase::Descend, t_ns, Some(2.3));
                }
            }
            Ok(())
        },
        || {
            for _ in 0..KF_STEPS_PER_BATCH {
                k_trk += 1;
                black_box(baseline_tracker.step(k_trk * FRAME_NS, Some(&observation(k_trk))));
            }
            Ok(())
        },
    )?;
    let per = KF_STEPS_PER_BATCH as f64;
    Ok(BenchResult {
        name: "control_step",
        median_ns: m / per,
        baseline: "the tracker's step (PadTracker::step) on the same frames",
        baseline_median_ns: b / per,
        ratio: m / b,
        samples: batches,
        note: Some(
            "one controller step in Descend: attitude compensation, three PIDs, descent logic"
                .into(),
        ),
    })
}

#[cfg(feature = "sim")]
fn bench_render(frames: usize, bar: &ProgressBar) -> Result<BenchResult> {
    use msgs::CameraModel;
    use render::{GrayImage, RenderConfig, Renderer, View};
    let camera = CameraModel::default();
    let side = 1024;
    let pad = GrayImage {
        width_px: side,
        height_px: side,
        pixels: detect::pad::render_default_pad(side),
    };
    let mut with_mips = Renderer::new(camera, &pad, 0.9, RenderConfig::default())?;
    let mut plain = Renderer::new(
        camera,
        &pad,
        0.9,
        RenderConfig {
            mipmapping: false,
            noise_sigma: 0.0,
            shot_noise: 0.0,
            vignetting: 0.0,
            ..RenderConfig::default()
        },
    )?;
    let (s, c) = 0.3f64.sin_cos();
    let view = View {
        camera_position_ned_m: [0.8, -0.5, -3.5],
        body_to_ned: [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]],
        pad_centre_ned_m: [0.0, 0.0],
        pad_yaw_rad: 0.0,
        velocity_ned_mps: [0.0; 3],
        angular_rate_body_radps: [0.0; 3],
    };
    let (mut buf_a, mut buf_b) = (vec![0u8; 640 * 480], vec![0u8; 640 * 480]);
    let (mut ka, mut kb) = (0u64, 0u64);
    let (m, b) = interleaved(
        frames,
        bar,
        || {
            ka += 1;
            black_box(with_mips.render(&view, ka, &mut buf_a, 640)?);
            Ok(())
        },
        || {
            kb += 1;
            black_box(plain.render(&view, kb, &mut buf_b, 640)?);
            Ok(())
        },
    )?;
    Ok(BenchResult {
        name: "render_640",
        median_ns: m,
        baseline: "the same renderer without mip-mapping and sensor noise (bilinear from the full-size textures)",
        baseline_median_ns: b,
        ratio: m / b,
        samples: frames,
        note: Some("640x480 gray frame from 3.5 m: trilinear mip-mapping, vignetting, shot and read noise, one thread".into()),
    })
}

#[cfg(feature = "sim")]
fn bench_sim(frames: usize, bar: &ProgressBar) -> Result<BenchResult> {
    use msgs::VelocityCommand;
    use sim::{FlightMode, SimConfig, Simulator};
    let mut sim = Simulator::new_hovering(SimConfig::default(), [0.0, 0.0, -3.5], 0.0, 1)?;
    let mut calm = Simulator::new_hovering(SimConfig::default(), [0.0, 0.0, -3.5], 0.0, 1)?;
    let sp = VelocityCommand {
        vx_mps: 0.3,
        vy_mps: -0.2,
        vz_mps: 0.0,
        yaw_rate_radps: 0.1,
    };
    sim.set_velocity_setpoint(&sp);
    sim.request_mode(FlightMode::Offboard)?;
    let frame_s = 0.1;
    let (m, b) = interleaved(
        frames,
        bar,
        || {
            sim.set_velocity_setpoint(&sp);
            sim.step(frame_s);
            black_box(sim.state());
            Ok(())
        },
        || {
            calm.step(frame_s);
            black_box(calm.state());
            Ok(())
        },
    )?;
    Ok(BenchResult {
        name: "sim_step",
        median_ns: m,
        baseline: "the same simulator holding position (Hold mode, no setpoints)",
        baseline_median_ns: b,
        ratio: m / b,
        samples: frames,
        note: Some(format!(
            "0.1 s of simulated flight (one camera frame) per sample: {:.1} µs, i.e. {:.4} × real time",
            m / 1e3,
            m / 1e9 / frame_s
        )),
    })
}

/// The benchmark scene: the pad as the paper's camera sees it a few metres up, off centre and
/// turned, on grass.
fn bench_scene(width_px: u32) -> Result<Scene> {
    let scale = width_px as f64 / 640.0;
    let height_px = width_px * 3 / 4;
    let pose = PadPose {
        centre_px: [250.0 * scale, 170.0 * scale],
        size_px: 82.0 * scale,
        yaw_deg: -37.0,
        tilt_deg: 5.0,
        tilt_axis_deg: 20.0,
    };
    let mut spec = SceneSpec::new(width_px, height_px, Some(pose));
    spec.seed = 7;
    Ok(render(&spec, None)?)
}

/// The straightforward pipeline, written directly against OpenCV with the same parameters:
/// detectAndCompute, knnMatch + ratio test, findHomography, perspectiveTransform.
struct BareOpenCv {
    features: Ptr<Feature2D>,
    matcher: Ptr<BFMatcher>,
    template_kp: Vector<KeyPoint>,
    template_desc: Mat,
    template_px: f64,
    ratio: f32,
    config: DetectorConfig,
}

impl BareOpenCv {
    fn new(config: &DetectorConfig) -> Result<Self> {
        let template = detect::pad::render_default_pad(config.template_px);
        let n = config.template_px as i32;
        let tmat = Mat::new_rows_cols_with_data(n, n, &template)?.try_clone()?;
        // The same OpenCV objects our detector builds; everything after this is bare OpenCV.
        let mut features: Ptr<Feature2D> = config.feature2d()?;
        let mut template_kp = Vector::new();
        let mut template_desc = Mat::default();
        features.detect_and_compute(
            &tmat,
            &core::no_array(),
            &mut template_kp,
            &mut template_desc,
            false,
        )?;
        let norm = if config.kind == DetectorKind::Sift {
            core::NORM_L1
        } else {
            core::NORM_HAMMING
        };
        Ok(Self {
            features,
            matcher: BFMatcher::create(norm, false)?,
            template_kp,
            template_desc,
            template_px: n as f64,
            ratio: config.ratio as f32,
            config: config.clone(),
        })
    }

    fn centre(&mut self, gray: &Mat) -> Result<Option<[f64; 2]>> {
        let mut kp = Vector::<KeyPoint>::new();
        let mut desc = Mat::default();
        self.features
            .detect_and_compute(gray, &core::no_array(), &mut kp, &mut desc, false)?;
        let mut knn = Vector::<Vector<DMatch>>::new();
        self.matcher.knn_train_match(
            &self.template_desc,
            &desc,
            &mut knn,
            2,
            &core::no_array(),
            false,
        )?;
        let mut src = Vector::<Point2f>::new();
        let mut dst = Vector::<Point2f>::new();
        for pair in knn.iter() {
            if pair.len() == 2 && pair.get(0)?.distance < self.ratio * pair.get(1)?.distance {
                let m = pair.get(0)?;
                src.push(self.template_kp.get(m.query_idx as usize)?.pt());
                dst.push(kp.get(m.train_idx as usize)?.pt());
            }
        }
        if src.len() < 4 {
            return Ok(None);
        }
        let mut mask = Mat::default();
        let h = calib3d::find_homography_ext(
            &src,
            &dst,
            calib3d::RANSAC,
            self.config.ransac_reproj_px,
            &mut mask,
            self.config.ransac_max_iters,
            self.config.ransac_confidence,
        )?;
        if h.empty() {
            return Ok(None);
        }
        let c = (self.template_px - 1.0) as f32 / 2.0;
        let pts = Vector::<Point2f>::from_iter([Point2f::new(c, c)]);
        let mut out = Vector::<Point2f>::new();
        core::perspective_transform(&pts, &mut out, &h)?;
        let p = out.get(0)?;
        Ok(Some([p.x as f64, p.y as f64]))
    }
}

fn gray_mat(scene: &Scene) -> Result<Mat> {
    Ok(detect::scene::scene_mat(scene)?)
}

fn bench_vs_bare(
    name: &'static str,
    kind: DetectorKind,
    width_px: u32,
    frames: usize,
    bar: &ProgressBar,
) -> Result<BenchResult> {
    let config = DetectorConfig {
        kind,
        ..DetectorConfig::default()
    };
    let scene = bench_scene(width_px)?;
    let template = PadTemplate::generated(config.template_px, 0.9)?;
    let mut ours = Detector::new(&template, config.clone())?;
    let mut bare = BareOpenCv::new(&config)?;
    let frame = scene.frame()?;
    let gray = gray_mat(&scene)?;
    let truth = scene.centre_px.context("bench scene has a pad")?;
    let mut ours_centre = None;
    let mut bare_centre = None;
    let (m, b) = interleaved(
        frames,
        bar,
        || {
            ours_centre = black_box(ours.detect(&frame, 0)?)
                .outcome
                .ok()
                .map(|o| o.centre_px);
            Ok(())
        },
        || {
            bare_centre = black_box(bare.centre(&gray)?);
            Ok(())
        },
    )?;
    let err = |c: Option<[f64; 2]>| centre_error(c, truth);
    Ok(BenchResult {
        name,
        median_ns: m,
        baseline: "bare OpenCV: detectAndCompute + knnMatch + ratio + findHomography + perspectiveTransform",
        baseline_median_ns: b,
        ratio: m / b,
        samples: frames,
        note: Some(format!(
            "{width_px}x{} frame, pad {:.0} px; centre error: ours {}, bare {}; overhead {:+.1} %",
            width_px * 3 / 4,
            82.0 * width_px as f64 / 640.0,
            err(ours_centre),
            err(bare_centre),
            (m / b - 1.0) * 100.0
        )),
    })
}

/// How far a found centre is from the truth, for a bench's note ("miss" when not found).
fn centre_error(found: Option<[f64; 2]>, truth: [f64; 2]) -> String {
    found.map_or("miss".to_string(), |c| {
        format!("{:.2} px", (c[0] - truth[0]).hypot(c[1] - truth[1]))
    })
}

/// The nested marker's search against the feature detector's, on one frame of the marked pad
/// at 320 px (the height at which the pipeline starts looking for the marker is about 160).
fn bench_marker(frames: usize, bar: &ProgressBar) -> Result<BenchResult> {
    let spec = detect::MarkerSpec::default();
    let pattern = detect::MarkerPattern::new(&spec)?;
    let side = 1024;
    let pad = detect::pad::render_pad(side, Some(&pattern));
    let pad_mat = Mat::new_rows_cols_with_data(side as i32, side as i32, &pad)?.try_clone()?;
    let pose = PadPose {
        centre_px: [330.0, 250.0],
        size_px: 320.0,
        yaw_deg: 23.0,
        tilt_deg: 5.0,
        tilt_axis_deg: 20.0,
    };
    let mut scene_spec = SceneSpec::new(640, 480, Some(pose));
    scene_spec.seed = 7;
    let scene = render(&scene_spec, Some(&pad_mat))?;
    let frame = scene.frame()?;
    let truth = scene.centre_px.context("bench scene has a pad")?;
    let config = DetectorConfig::default();
    let template = PadTemplate::generated_with_marker(config.template_px, 0.9, Some(&pattern))?;
    let mut features = Detector::new(&template, config.clone())?;
    let camera = msgs::CameraModel::default();
    let (w, h) = template.size_px();
    let mut marker = detect::MarkerDetector::new(
        &spec,
        &camera,
        [f64::from(w), f64::from(h)],
        config.symmetry_deg,
    )?;
    let (mut marker_centre, mut feature_centre) = (None, None);
    let (m, b) = interleaved(
        frames,
        bar,
        || {
            marker_centre = black_box(marker.detect(&frame, 0)?)
                .outcome
                .ok()
                .map(|s| s.observation.centre_px);
            Ok(())
        },
        || {
            feature_centre = black_box(features.detect(&frame, 0)?)
                .outcome
                .ok()
                .map(|o| o.centre_px);
            Ok(())
        },
    )?;
    let err = |c: Option<[f64; 2]>| centre_error(c, truth);
    Ok(BenchResult {
        name: "detect_marker_640",
        median_ns: m,
        baseline: "the feature detector (SIFT, whole frame) on the same frame",
        baseline_median_ns: b,
        ratio: m / b,
        samples: frames,
        note: Some(format!(
            "640x480 frame, pad 320 px with a 32 px marker; centre error: marker {}, SIFT {}",
            err(marker_centre),
            err(feature_centre)
        )),
    })
}

fn bench_roi(frames: usize, bar: &ProgressBar) -> Result<BenchResult> {
    let config = DetectorConfig::default();
    let scene = bench_scene(640)?;
    let template = PadTemplate::generated(config.template_px, 0.9)?;
    let mut det = Detector::new(&template, config.clone())?;
    // A second, identical detector for the baseline, so both closures can borrow one each.
    let mut det_full = Detector::new(&template, config)?;
    let frame = scene.frame()?;
    let full = det
        .detect(&frame, 0)?
        .outcome
        .map_err(|m| anyhow::anyhow!("bench scene: full-frame detection missed: {m}"))?;
    // The tracker's prediction is never exact: offset the hint by a few pixels.
    let hint = RoiHint {
        centre_px: [full.centre_px[0] + 4.0, full.centre_px[1] - 3.0],
        size_px: full.width_px.max(full.height_px),
    };
    let mut roi_centre = None;
    let mut region = None;
    let (m, b) = interleaved(
        frames,
        bar,
        || {
            let d = black_box(det.detect_with_hint(&frame, 0, Some(hint))?);
            region = Some(d.region);
            roi_centre = d.outcome.ok().map(|o| o.centre_px);
            Ok(())
        },
        || {
            black_box(det_full.detect(&frame, 0)?);
            Ok(())
        },
    )?;
    let diff = roi_centre.map(|c| (c[0] - full.centre_px[0]).hypot(c[1] - full.centre_px[1]));
    Ok(BenchResult {
        name: "detect_roi_640",
        median_ns: m,
        baseline: "the same detector on the full 640x480 frame",
        baseline_median_ns: b,
        ratio: m / b,
        samples: frames,
        note: Some(format!(
            "window {}; centre {} from the full-frame result",
            region.map_or("none".into(), |r| format!(
                "{}x{} at ({}, {})",
                r.width, r.height, r.x, r.y
            )),
            diff.map_or("missed".into(), |d| format!("{d:.3} px"))
        )),
    })
}

/// The child side of `frame_transport`: `touchdown bench-echo`, told what to do through the
/// environment by [`bus::hop::measure_format`].
pub fn frame_echo() -> Result<()> {
    let (transport, name) = bus::hop::echo_params_from_env()?;
    bus::hop::run_echo(transport, &name)?;
    Ok(())
}

/// A camera frame from one process to another and a 16-byte ack back: iceoryx2 (zero copy)
/// against a Unix socket (the frame's bytes written and read), 640×480, Gray8 and RGB8,
/// alternating rounds so that both see the same machine.
fn bench_frame_transport(frames: usize, bar: &ProgressBar) -> Result<BenchResult> {
    use bus::hop::{Transport, measure_format, measure_polled};
    use msgs::PixelFormat;
    let exe = std::env::current_exe().context("finding the touchdown binary for the echo child")?;
    let child = || {
        let mut c = std::process::Command::new(&exe);
        c.arg("bench-echo");
        c
    };
    // Round trips per round; several rounds so that a burst of noise hits both transports.
    let per_round = 100u32;
    let rounds = (frames / 10).clamp(3, 10);
    // Per format: one-way medians of each round with the receiver polling (the transport's
    // own cost) and sleeping until woken (plus the kernel's wake-up), iceoryx2 then the socket.
    type Rounds = (Vec<f64>, Vec<f64>);
    let mut results: Vec<(Rounds, Rounds)> = Vec::new();
    for format in [PixelFormat::Gray8, PixelFormat::Rgb8] {
        let (mut iox, mut unix): (Rounds, Rounds) = Default::default();
        for _ in 0..rounds {
            let a = measure_polled(Transport::Iceoryx2, child(), 640, 480, format, per_round)?;
            let b = measure_polled(Transport::UnixSocket, child(), 640, 480, format, per_round)?;
            iox.0.push(a.one_way_median_us);
            unix.0.push(b.one_way_median_us);
            let a = measure_format(Transport::Iceoryx2, child(), 640, 480, format, per_round)?;
            let b = measure_format(Transport::UnixSocket, child(), 640, 480, format, per_round)?;
            iox.1.push(a.one_way_median_us);
            unix.1.push(b.one_way_median_us);
        }
        results.push((iox, unix));
    }
    bar.inc(frames as u64);
    let us = median;
    let (gray_iox, gray_unix) = &results[0];
    let (rgb_iox, rgb_unix) = &results[1];
    let (m, b) = (us(&gray_iox.0) * 1e3, us(&gray_unix.0) * 1e3);
    Ok(BenchResult {
        name: "frame_transport",
        median_ns: m,
        baseline: "the same 640×480 Gray8 frame over a Unix socket, one way (publish → frame in the polling receiver's hands, CLOCK_MONOTONIC at both ends)",
        baseline_median_ns: b,
        ratio: m / b,
        samples: rounds * per_round as usize * 2,
        note: Some(format!(
            "receiver polling: iceoryx2 {:.1}× faster for Gray8; RGB8 (921,600 B) {:.1} vs {:.1} µs, {:.1}×. Receiver sleeping until woken (adds the kernel's wake-up): Gray8 {:.1} vs {:.1} µs ({:.1}×), RGB8 {:.1} vs {:.1} µs ({:.1}×)",
            b / m,
            us(&rgb_iox.0),
            us(&rgb_unix.0),
            us(&rgb_unix.0) / us(&rgb_iox.0),
            us(&gray_iox.1),
            us(&gray_unix.1),
            us(&gray_unix.1) / us(&gray_iox.1),
            us(&rgb_iox.1),
            us(&rgb_unix.1),
            us(&rgb_unix.1) / us(&rgb_iox.1),
        )),
    })
}
