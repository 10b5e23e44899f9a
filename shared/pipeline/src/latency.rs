//! Latency histograms (hdrhistogram), their percentile summaries, and HdrHistogram's
//! percentile-distribution text (`.hgrm`), as the Java `outputPercentileDistribution` writes
//! it. Values are ns; the `.hgrm` text is in us, the format's usual unit.

use std::fmt::Write as _;

use hdrhistogram::Histogram;

/// Largest latency recorded, ns (values above are clamped to it): 1000 s.
pub const MAX_LATENCY_NS: u64 = 1_000_000_000_000;

/// One latency's histogram, ns, 3 significant digits.
#[derive(Debug, Clone)]
pub struct Latency {
    hist: Histogram<u64>,
}

impl Default for Latency {
    fn default() -> Self {
        Latency {
            // The bounds are constants within the crate's limits: this cannot fail.
            hist: Histogram::new_with_bounds(1, MAX_LATENCY_NS, 3)
                .unwrap_or_else(|_| unreachable!("valid histogram bounds")),
        }
    }
}

/// The percentiles of a latency, ns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Percentiles {
    /// Median.
    pub p50_ns: u64,
    /// 90th percentile.
    pub p90_ns: u64,
    /// 99th percentile.
    pub p99_ns: u64,
    /// 99.9th percentile.
    pub p999_ns: u64,
    /// Largest value.
    pub max_ns: u64,
    /// Number of values.
    pub count: u64,
}

impl Latency {
    /// Records a latency, ns (clamped to 1 ns ..= [`MAX_LATENCY_NS`]).
    pub fn record(&mut self, ns: u64) {
        self.hist.saturating_record(ns.clamp(1, MAX_LATENCY_NS));
    }

    /// Records the same latency `n` times (clamped as [`Latency::record`]).
    pub fn record_n(&mut self, ns: u64, n: u64) {
        let _ = self.hist.record_n(ns.clamp(1, MAX_LATENCY_NS), n);
    }

    /// The number of values recorded.
    pub fn count(&self) -> u64 {
        self.hist.len()
    }

    /// The percentiles (all 0 when empty).
    pub fn percentiles(&self) -> Percentiles {
        if self.hist.is_empty() {
            return Percentiles::default();
        }
        let q = |x: f64| self.hist.value_at_quantile(x);
        Percentiles {
            p50_ns: q(0.50),
            p90_ns: q(0.90),
            p99_ns: q(0.99),
            p999_ns: q(0.999),
            max_ns: self.hist.max(),
            count: self.hist.len(),
        }
    }

    /// HdrHistogram's percentile-distribution text, values in us, 5 ticks per half distance.
    pub fn hgrm(&self) -> String {
        const US: f64 = 1000.0;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "{:>12} {:>14} {:>10} {:>14}\n",
            "Value", "Percentile", "TotalCount", "1/(1-Percentile)"
        );
        let mut total = 0u64;
        for v in self.hist.iter_quantiles(5) {
            total += v.count_since_last_iteration();
            let q = v.quantile_iterated_to();
            let inv = if q < 1.0 {
                format!("{:>14.2}", 1.0 / (1.0 - q))
            } else {
                String::new()
            };
            let _ = writeln!(
                s,
                "{:>12.3} {:>14.12} {:>10} {inv}",
                v.value_iterated_to() as f64 / US,
                q,
                total
            );
        }
        let (mean, sd, max) = if self.hist.is_empty() {
            (0.0, 0.0, 0.0)
        } else {
            (
                self.hist.mean() / US,
                self.hist.stdev() / US,
                self.hist.max() as f64 / US,
            )
        };
        let _ = writeln!(
            s,
            "#[Mean    = {mean:>12.3}, StdDeviation   = {sd:>12.3}]\n\
             #[Max     = {max:>12.3}, Total count    = {:>12}]\n\
             #[Buckets = {:>12}, SubBuckets     = {:>12}]",
            self.hist.len(),
            self.hist.buckets(),
            self.hist.distinct_values()
        );
        s
    }
}

/// The three latencies of the correlator.
#[derive(Debug, Clone, Default)]
pub struct Latencies {
    /// Publish to receive, per batch (IPC).
    pub ipc: Latency,
    /// Processing of one batch: accounting, feeding, and every estimate it completes.
    pub processing: Latency,
    /// End to end: from the publish time of the batch that completed an estimate's data to
    /// that estimate's publication.
    pub end_to_end: Latency,
}

impl Latencies {
    /// The summary line of one latency: `name p50 .. p90 .. p99 .. p99.9 .. max .. (n)`, us.
    pub fn line(name: &str, l: &Latency) -> String {
        let p = l.percentiles();
        let us = |v: u64| v as f64 / 1000.0;
        format!(
            "{name:<12} p50 {:>10.1} us  p90 {:>10.1} us  p99 {:>10.1} us  p99.9 {:>10.1} us  max {:>10.1} us  (n = {})",
            us(p.p50_ns),
            us(p.p90_ns),
            us(p.p99_ns),
            us(p.p999_ns),
            us(p.max_ns),
            p.count
        )
    }

    /// The three summary lines.
    pub fn summary(&self) -> String {
        [
            Self::line("ipc", &self.ipc),
            Self::line("processing", &self.processing),
            Self::line("end_to_end", &self.end_to_end),
        ]
        .join("\n")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_a_known_distribution() {
        let mut l = Latency::default();
        for v in 1..=1000u64 {
            l.record(v * 1000);
        }
        let p = l.percentiles();
        let near = |x: u64, y: u64| x.abs_diff(y) <= y / 500;
        assert!(near(p.p50_ns, 500_000), "{p:?}");
        assert!(near(p.p90_ns, 900_000), "{p:?}");
        assert!(near(p.p99_ns, 990_000), "{p:?}");
        assert!(near(p.p999_ns, 999_000), "{p:?}");
        assert!(near(p.max_ns, 1_000_000), "{p:?}");
        assert_eq!(p.count, 1000);
    }

    #[test]
    fn hgrm_text_ends_at_the_total_count_and_percentile_one() {
        let mut l = Latency::default();
        for v in [1_000, 2_000, 3_000, 50_000] {
            l.record(v);
        }
        let text = l.hgrm();
        let rows: Vec<&str> = text
            .lines()
            .skip(2)
            .take_while(|r| !r.starts_with('#'))
            .collect();
        let last: Vec<&str> = rows.last().unwrap().split_whitespace().collect();
        assert_eq!(last[1].parse::<f64>().unwrap(), 1.0);
        assert_eq!(last[2], "4");
        assert!((last[0].parse::<f64>().unwrap() - 50.0).abs() < 0.1);
        assert!(text.contains("Total count    =            4"));
    }

    #[test]
    fn an_empty_histogram_reports_zeros() {
        let l = Latency::default();
        assert_eq!(l.percentiles(), Percentiles::default());
        assert!(l.hgrm().contains("Total count"));
    }
}
