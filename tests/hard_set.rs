//! The detector on the hard set (`touchdown hard-set`): what it must find, what it must never
//! report, and what each second search (contrast-stretched, levelled by the attitude) adds.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use detect::{Detector, DetectorConfig, PadTemplate};
use tools::hard_set;
use tools::hard_set::{Condition, hard_case};

fn template() -> PadTemplate {
    PadTemplate::generated(config::GENERATED_TEMPLATE_PX, 0.9).unwrap()
}

#[test]
fn the_hard_set_is_found_and_nothing_else_is() {
    let report =
        hard_set::run(&template(), &DetectorConfig::default(), 10, None, |_, _| {}).unwrap();
    let mut text = Vec::new();
    hard_set::print_report(&mut text, &report, true).unwrap();
    eprintln!("{}", String::from_utf8_lossy(&text));
    assert_eq!(
        report.false_positives, 0,
        "a pad reported where there is none"
    );
    for c in &report.conditions {
        assert_eq!(c.cases, 10);
        assert!(
            c.found_fraction >= 0.85,
            "{}: {:.0} %",
            c.condition,
            100.0 * c.found_fraction
        );
        if let Some(m) = c.median_error_px {
            assert!(m <= 0.5, "{}: median {m:.2} px", c.condition);
        }
    }
    assert!(
        report.overall_found_fraction >= 0.95,
        "{:.3}",
        report.overall_found_fraction
    );
}

/// Found within tolerance out of `seeds` cases of `condition`, with the detector as `configure`
/// leaves it.
fn found(condition: Condition, seeds: u64, config: DetectorConfig, attitude: bool) -> usize {
    let mut detector = Detector::new(&template(), config)
        .unwrap()
        .with_lens(&msgs::CameraModel::default())
        .unwrap();
    (1..=seeds)
        .filter(|&seed| {
            let case = hard_case(condition, seed).unwrap();
            detector.set_attitude(if attitude { case.attitude_rad } else { None });
            let obs = detector
                .detect(&case.scene.frame().unwrap(), 0)
                .unwrap()
                .outcome;
            let truth = case.centre_px.unwrap();
            obs.is_ok_and(|o| {
                (o.centre_px[0] - truth[0]).hypot(o.centre_px[1] - truth[1]) <= case.tolerance_px()
            })
        })
        .count()
}

#[test]
fn a_steep_tilt_is_found_again_levelled_by_the_attitude() {
    let with = found(Condition::Tilt, 12, DetectorConfig::default(), true);
    let without = found(Condition::Tilt, 12, DetectorConfig::default(), false);
    eprintln!("tilted 25–45°: {with}/12 found with the attitude, {without}/12 without");
    assert!(with >= 11 && with >= without + 2, "{with} vs {without}");
}

#[test]
fn a_dark_frame_is_found_again_contrast_stretched() {
    let never = DetectorConfig {
        retry_low_contrast_range: 0.0,
        ..DetectorConfig::default()
    };
    let with = found(Condition::Lighting, 30, DetectorConfig::default(), false);
    let without = found(Condition::Lighting, 30, never, false);
    eprintln!("harsh light: {with}/30 found with the stretch, {without}/30 without");
    assert!(with >= 29 && with >= without + 3, "{with} vs {without}");
}
