//! `touchdown hard-set`: the detector on the hard set (see [`scenes`]), per condition:
//! how often it finds the pad within tolerance, how far off, and how often it reports a pad
//! that is not there.

use std::time::Instant;

use anyhow::{Context, Result};
use detect::{Detector, DetectorConfig, PadTemplate};
use flight::stats::median;
use serde::Serialize;

mod scenes;

pub use scenes::{Condition, HardCase, hard_case, wide_angle_camera};

/// One condition's figures.
#[derive(Debug, Clone, Serialize)]
pub struct ConditionReport {
    pub condition: &'static str,
    pub cases: usize,
    /// Found within max(3 px, 2 % of the side) (pad conditions).
    pub found: usize,
    /// A pad reported where there is none, or more than the tolerance off.
    pub wrong: usize,
    pub found_fraction: f64,
    /// Median centre error of the detections within tolerance, px.
    pub median_error_px: Option<f64>,
    pub mean_ms: f64,
    /// Seeds that missed, with what was done and why.
    pub misses: Vec<String>,
}

/// The whole set.
#[derive(Debug, Clone, Serialize)]
pub struct HardSetReport {
    pub seeds: u64,
    pub conditions: Vec<ConditionReport>,
    /// Over every pad condition but the easy one.
    pub overall_found_fraction: f64,
    pub false_positives: usize,
}

/// Runs `seeds` cases of every condition (or of `only`).
pub fn run(
    template: &PadTemplate,
    config: &DetectorConfig,
    seeds: u64,
    only: Option<Condition>,
    mut on_case: impl FnMut(&HardCase, bool),
) -> Result<HardSetReport> {
    // The paper's camera (the tilted scenes' renderer's); the lens's for the distorted ones.
    let mut plain =
        Detector::new(template, config.clone())?.with_lens(&msgs::CameraModel::default())?;
    let mut conditions = Vec::new();
    let (mut hard_found, mut hard_cases, mut false_positives) = (0, 0, 0);
    for condition in Condition::ALL
        .into_iter()
        .filter(|c| only.is_none_or(|o| o == *c))
    {
        let mut lensed = None;
        let (mut found, mut wrong, mut errors, mut misses, mut ms) =
            (0, 0, Vec::new(), Vec::new(), 0.0);
        for seed in 1..=seeds {
            let case = hard_case(condition, seed)
                .with_context(|| format!("building hard case {} seed {seed}", condition.name()))?;
            let detector = match &case.lens {
                Some(lens) => {
                    if lensed.is_none() {
                        lensed = Some(Detector::new(template, config.clone())?.with_lens(lens)?);
                    }
                    lensed.as_mut().context("the lens detector")?
                }
                None => &mut plain,
            };
            detector.set_attitude(case.attitude_rad);
            let frame = case.scene.frame()?;
            let start = Instant::now();
            let detection = detector.detect(&frame, 0)?;
            ms += start.elapsed().as_secs_f64() * 1e3;
            let ok = match (&detection.outcome, case.centre_px) {
                (Ok(obs), Some(truth)) => {
                    let e = (obs.centre_px[0] - truth[0]).hypot(obs.centre_px[1] - truth[1]);
                    if e <= case.tolerance_px() {
                        found += 1;
                        errors.push(e);
                        true
                    } else {
                        wrong += 1;
                        misses.push(format!("seed {seed} ({}): {e:.1} px off", case.detail));
                        false
                    }
                }
                (Err(miss), Some(_)) => {
                    misses.push(format!("seed {seed} ({}): {}", case.detail, miss.code()));
                    false
                }
                (Ok(obs), None) => {
                    wrong += 1;
                    misses.push(format!(
                        "seed {seed} ({}): a pad reported at ({:.0}, {:.0})",
                        case.detail, obs.centre_px[0], obs.centre_px[1]
                    ));
                    false
                }
                (Err(_), None) => true,
            };
            on_case(&case, ok);
        }
        if condition.has_pad() {
            if condition != Condition::Easy {
                hard_found += found;
                hard_cases += seeds as usize;
            }
        } else {
            false_positives += wrong;
        }
        conditions.push(ConditionReport {
            condition: condition.name(),
            cases: seeds as usize,
            found,
            wrong,
            found_fraction: if condition.has_pad() {
                found as f64 / seeds.max(1) as f64
            } else {
                1.0 - wrong as f64 / seeds.max(1) as f64
            },
            median_error_px: (!errors.is_empty()).then(|| median(&errors)),
            mean_ms: ms / seeds.max(1) as f64,
            misses,
        });
    }
    Ok(HardSetReport {
        seeds,
        conditions,
        overall_found_fraction: hard_found as f64 / hard_cases.max(1) as f64,
        false_positives,
    })
}

/// The table a person reads.
pub fn print_report(
    out: &mut dyn std::io::Write,
    report: &HardSetReport,
    verbose: bool,
) -> std::io::Result<()> {
    writeln!(out, "condition     found   median error   wrong   ms/frame")?;
    for c in &report.conditions {
        let median = c
            .median_error_px
            .map_or_else(|| "—".to_string(), |m| format!("{m:.2} px"));
        writeln!(
            out,
            "{:<12} {:>5.0} %   {:>12}   {:>5}   {:>8.1}",
            c.condition,
            100.0 * c.found_fraction,
            median,
            c.wrong,
            c.mean_ms
        )?;
        if verbose {
            for m in &c.misses {
                writeln!(out, "    {m}")?;
            }
        }
    }
    writeln!(
        out,
        "hard conditions overall: {:.0} % found ({} seeds each); false positives: {}",
        100.0 * report.overall_found_fraction,
        report.seeds,
        report.false_positives
    )
}
