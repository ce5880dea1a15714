//! Latency histograms of the real-time loops: fixed memory, no allocation per sample.

use std::time::Duration;

/// A duration in µs.
pub fn micros(d: Duration) -> f64 {
    d.as_secs_f64() * 1e6
}

/// Median, 99th percentile and maximum of a histogram, µs (as reported in `info`).
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
pub struct Spread {
    /// Median, µs.
    pub p50_us: f64,
    /// 99th percentile, µs.
    pub p99_us: f64,
    /// Maximum, µs.
    pub max_us: f64,
}

/// Latency histogram with 1 µs bins up to 10 ms (the last bin collects the rest): fixed
/// memory, no allocation while the loop runs.
pub struct LatencyHistogram {
    bins: Box<[u32; LatencyHistogram::BINS]>,
    count: u64,
    max: f64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        LatencyHistogram {
            bins: Box::new([0; LatencyHistogram::BINS]),
            count: 0,
            max: 0.0,
        }
    }
}

impl LatencyHistogram {
    const BINS: usize = 10_001;

    /// Adds one latency, µs.
    pub fn record(&mut self, us: f64) {
        let bin = (us.max(0.0) as usize).min(Self::BINS - 1);
        self.bins[bin] += 1;
        self.count += 1;
        self.max = self.max.max(us);
    }

    /// (p50, p99, max), zeros when empty.
    pub fn summary(&self) -> (f64, f64, f64) {
        if self.count == 0 {
            return (0.0, 0.0, 0.0);
        }
        (self.quantile(0.5), self.quantile(0.99), self.max)
    }

    /// The summary as a [`Spread`].
    pub fn spread(&self) -> Spread {
        let (p50_us, p99_us, max_us) = self.summary();
        Spread {
            p50_us,
            p99_us,
            max_us,
        }
    }

    /// Upper edge of the bin holding quantile `p`, µs.
    pub fn quantile(&self, p: f64) -> f64 {
        let target = (p * self.count as f64).ceil().max(1.0) as u64;
        let mut seen = 0;
        for (bin, &n) in self.bins.iter().enumerate() {
            seen += u64::from(n);
            if seen >= target {
                return (bin + 1) as f64;
            }
        }
        self.max
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_are_upper_bin_edges() {
        let mut h = LatencyHistogram::default();
        assert_eq!(h.summary(), (0.0, 0.0, 0.0));
        for us in 0..100 {
            h.record(f64::from(us) + 0.5);
        }
        // 100 samples 0.5 … 99.5 µs: the 50th is in bin 49, the 99th in bin 98.
        assert_eq!(h.summary(), (50.0, 99.0, 99.5));
    }

    #[test]
    fn long_latencies_land_in_the_last_bin_and_keep_their_maximum() {
        let mut h = LatencyHistogram::default();
        h.record(-3.0);
        h.record(25_000.0);
        assert_eq!(h.quantile(0.5), 1.0);
        assert_eq!(h.quantile(1.0), LatencyHistogram::BINS as f64);
        assert_eq!(h.summary().2, 25_000.0);
    }

    #[test]
    fn an_empty_histogram_reports_zeros_not_nan() {
        let h = LatencyHistogram::default();
        assert_eq!(h.summary(), (0.0, 0.0, 0.0));
        assert_eq!(h.spread(), Spread::default());
        assert_eq!(
            h.spread(),
            Spread {
                p50_us: 0.0,
                p99_us: 0.0,
                max_us: 0.0,
            }
        );
        // Any quantile of no samples falls through every bin to the maximum, 0.
        for p in [0.0, 0.5, 0.99, 1.0] {
            assert_eq!(h.quantile(p), 0.0, "p = {p}");
        }
    }

    #[test]
    fn quantiles_of_a_known_distribution_are_the_upper_edges_of_their_bins() {
        let mut h = LatencyHistogram::default();
        // 90 samples in bin 10, 9 in bin 200, 1 in bin 4000.
        for _ in 0..90 {
            h.record(10.25);
        }
        for _ in 0..9 {
            h.record(200.5);
        }
        h.record(4000.75);
        assert_eq!(h.quantile(0.0), 11.0); // at least one sample
        assert_eq!(h.quantile(0.5), 11.0);
        assert_eq!(h.quantile(0.9), 11.0); // the 90th sample is the last of bin 10
        assert_eq!(h.quantile(0.95), 201.0);
        assert_eq!(h.quantile(0.99), 201.0); // the 99th is the last of bin 200
        assert_eq!(h.quantile(1.0), 4001.0);
        assert_eq!(
            h.spread(),
            Spread {
                p50_us: 11.0,
                p99_us: 201.0,
                max_us: 4000.75,
            }
        );
        // Bins are [k, k + 1) µs: a whole number of µs opens its bin.
        let mut whole = LatencyHistogram::default();
        whole.record(7.0);
        assert_eq!(whole.summary(), (8.0, 8.0, 7.0));
    }

    #[test]
    fn micros_converts_durations_exactly() {
        assert_eq!(micros(Duration::ZERO), 0.0);
        assert_eq!(micros(Duration::from_secs(3)), 3e6);
        assert_eq!(micros(Duration::from_millis(1)), 1000.0);
        assert_eq!(micros(Duration::from_micros(1500)), 1500.0);
        assert_eq!(micros(Duration::from_micros(10_000)), 10_000.0);
        assert!((micros(Duration::from_nanos(250)) - 0.25).abs() < 1e-12);
        assert!((micros(Duration::from_nanos(1)) - 1e-3).abs() < 1e-12);
        // Large values: within 1e-12 relative (as_secs_f64 rounds the nanoseconds).
        assert!((micros(Duration::new(2, 500_001_000)) / 2_500_001.0 - 1.0).abs() < 1e-12);
    }
}
