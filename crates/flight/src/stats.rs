//! The statistics every report uses, in one convention: percentiles by nearest rank on
//! `p/100 · (n − 1)`, rounded (the median is the 50th: the upper of the two middle values
//! for an even count), NaN for no values. And this process's memory figures.

/// Mean and (population) standard deviation; NaN for no values.
pub fn mean_std(v: &[f64]) -> (f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n;
    (m, var.sqrt())
}

/// The `p`-th percentile (nearest rank on `p/100 · (n − 1)`, rounded); NaN for no values.
pub fn percentile(v: &[f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let idx = ((p / 100.0) * (s.len() - 1) as f64).round() as usize;
    s[idx.min(s.len() - 1)]
}

/// Mean and population standard deviation in constant memory (Welford's update).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RunningStats {
    n: u64,
    mean: f64,
    m2: f64,
}

impl RunningStats {
    pub fn push(&mut self, x: f64) {
        self.n += 1;
        let d = x - self.mean;
        self.mean += d / self.n as f64;
        self.m2 += d * (x - self.mean);
    }

    /// As [`mean_std`]: NaN for no values.
    pub fn mean_std(&self) -> (f64, f64) {
        if self.n == 0 {
            return (f64::NAN, f64::NAN);
        }
        (self.mean, (self.m2 / self.n as f64).sqrt())
    }
}

/// Landed episodes whose touchdown errors are kept exactly for the p95 (8 bytes each: 0.8 MB).
pub const EXACT_P95_CAP: usize = 100_000;
/// Resolution of the error histogram beyond [`EXACT_P95_CAP`], m.
const P95_BIN_M: f64 = 1e-4;
/// Range of that histogram, m (errors beyond it are counted, and only their maximum kept).
const P95_RANGE_M: f64 = 10.0;

/// Percentiles of the touchdown error in bounded memory (1.6 MB whatever the count): every
/// value up to [`EXACT_P95_CAP`] of them (then [`percentile`] exactly), beyond that a histogram
/// of 0.1 mm bins over 0–10 m (a bin's centre: within 0.05 mm).
#[derive(Debug, Clone)]
pub struct ErrorPercentiles {
    exact: Vec<f64>,
    bins: Vec<u64>,
    /// Values beyond the histogram's range: how many, and the largest.
    over: (u64, f64),
    n: u64,
}

impl Default for ErrorPercentiles {
    fn default() -> Self {
        Self {
            exact: Vec::new(),
            bins: vec![0; (P95_RANGE_M / P95_BIN_M).round() as usize],
            over: (0, f64::NAN),
            n: 0,
        }
    }
}

impl ErrorPercentiles {
    pub fn push(&mut self, error_m: f64) {
        if !error_m.is_finite() || error_m < 0.0 {
            return;
        }
        self.n += 1;
        if self.exact.len() < EXACT_P95_CAP && self.exact.len() as u64 + 1 == self.n {
            self.exact.push(error_m);
        } else if !self.exact.is_empty() {
            // From here on the histogram answers: give the memory back.
            self.exact = Vec::new();
        }
        let bin = (error_m / P95_BIN_M) as usize;
        match self.bins.get_mut(bin) {
            Some(count) => *count += 1,
            None => {
                self.over.0 += 1;
                self.over.1 = self.over.1.max(error_m);
            }
        }
    }

    /// The `p`-th percentile as [`percentile`] defines it; NaN for no values.
    pub fn percentile(&self, p: f64) -> f64 {
        if self.n == 0 {
            return f64::NAN;
        }
        if self.exact.len() as u64 == self.n {
            return percentile(&self.exact, p);
        }
        let rank = ((p / 100.0) * (self.n - 1) as f64).round() as u64;
        let mut below = 0u64;
        for (i, count) in self.bins.iter().enumerate() {
            below += count;
            if below > rank {
                return (i as f64 + 0.5) * P95_BIN_M;
            }
        }
        // Beyond 10 m: the largest seen (an upper bound).
        self.over.1
    }
}

/// The median as [`percentile`] defines it (the upper middle value for an even count).
pub fn median(v: &[f64]) -> f64 {
    percentile(v, 50.0)
}

/// A memory figure of this process from /proc/self/status (`VmHWM:`, `RssAnon:`, ...), MB.
pub fn proc_status_mb(key: &str) -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with(key))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_are_nearest_rank() {
        let v = [4.0, 1.0, 3.0, 2.0];
        assert_eq!(percentile(&v, 0.0), 1.0);
        assert_eq!(median(&v), 3.0);
        assert_eq!(percentile(&v, 95.0), 4.0);
        assert_eq!(median(&[2.0, 9.0, 5.0]), 5.0);
        assert!(median(&[]).is_nan());
    }

    #[test]
    fn running_stats_agree_with_mean_std() {
        let v = [1.0, 2.0, 4.0, 8.0];
        let mut r = RunningStats::default();
        v.iter().for_each(|&x| r.push(x));
        let (a, b) = (mean_std(&v), r.mean_std());
        assert!((a.0 - b.0).abs() < 1e-12 && (a.1 - b.1).abs() < 1e-12);
    }

    #[test]
    fn error_percentiles_are_exact_below_the_cap() {
        let mut p = ErrorPercentiles::default();
        let v: Vec<f64> = (0..1000).map(|i| f64::from(i) * 1e-3).collect();
        v.iter().for_each(|&x| p.push(x));
        assert_eq!(p.percentile(95.0), percentile(&v, 95.0));
    }
}
