//! What a benchmark reports.

use serde::Serialize;

/// One benchmark's result.
#[derive(Debug, Clone, Serialize)]
pub struct BenchResult {
    pub name: &'static str,
    pub median_ns: f64,
    pub baseline: &'static str,
    pub baseline_median_ns: f64,
    /// `median_ns / baseline_median_ns`: below 1 is faster than the baseline.
    pub ratio: f64,
    pub samples: usize,
    /// What else was checked on the way (e.g. agreement with the baseline's answer).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}
