//! `touchdown bench record_overhead`: the control loop with and without logging.
use anyhow::Result;
use indicatif::ProgressBar;

use crate::bench::BenchResult;

pub fn bench_record_overhead(_frames: usize, _bar: &ProgressBar) -> Result<BenchResult> {
    anyhow::bail!("record_overhead: not written yet")
}
