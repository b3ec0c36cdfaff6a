//! The preallocated latency histograms of both processes (HdrHistogram: 1 ns – 100 s, 3 significant
//! digits) and their `.hgrm` text, byte for byte as HdrHistogram's own tools write it.

use serde::{Deserialize, Serialize};

/// A latency histogram: ns resolution, 3 significant digits, 1 ns – 100 s, preallocated.
///
/// Its counts are u32 (a bucket saturates at 4.29e9 values: 50 days of one latency at 1 kHz; the
/// total count is u64 all the same). With u64 counts each histogram held 224 KiB, locked in memory:
/// 1.1 MiB of the plant's five, 448 KiB of the controller's two.
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    h: hdrhistogram::Histogram<u32>,
}

/// Percentiles of one histogram (ns).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct Percentiles {
    /// Number of values recorded.
    pub count: u64,
    /// Median.
    pub p50: u64,
    /// 90th percentile.
    pub p90: u64,
    /// 99th percentile.
    pub p99: u64,
    /// 99.9th percentile.
    pub p999: u64,
    /// Maximum.
    pub max: u64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self::new()
    }
}

/// Reporting ticks per half-distance to 100 % in the `.hgrm` (HdrHistogram's default, 5).
const HGRM_TICKS_PER_HALF_DISTANCE: u32 = 5;
/// Values are recorded in ns and printed in µs in the `.hgrm`.
const HGRM_UNIT_SCALING_RATIO: f64 = 1000.0;

/// One row of HdrHistogram's percentile distribution.
#[derive(Debug, Clone, Copy, PartialEq)]
struct HgrmRow {
    /// Highest value equivalent to the bucket the row stopped at (ns).
    value: u64,
    /// The percentile level iterated to (0 – 100).
    level: f64,
    /// Values recorded up to and including that bucket.
    total: u64,
}

impl LatencyHistogram {
    /// A preallocated histogram, its pages touched: recording never allocates or page-faults.
    pub fn new() -> Self {
        // Invariant: these bounds (1 ≤ low, high ≥ 2·low, sigfig 3) are always valid.
        let mut h =
            hdrhistogram::Histogram::<u32>::new_with_bounds(1, 100_000_000_000, 3).expect("valid histogram bounds");
        // Every page of the counts (112 KiB) must be touched before a loop records: under
        // mlockall(MCL_ONFAULT) a first value in a new range (a late tick) would otherwise fault
        // its page in the tick. hdrhistogram 7.6 writes the counts as it makes them (a resize);
        // `clear` writes each again, so that this holds whatever a later version allocates with.
        h.clear();
        Self { h }
    }

    /// Records one value in ns (clamped into the histogram's range).
    #[inline]
    pub fn record(&mut self, ns: u64) {
        self.h.saturating_record(ns.max(1));
    }

    /// The percentiles, as HdrHistogram's `getValueAtPercentile` (50, 90, 99, 99.9) and
    /// `getMaxValue` give them: each the highest value equivalent to its bucket, so each equals
    /// the `.hgrm` row at that percentile where the distribution has one (0.5, 0.9, 1.0).
    pub fn percentiles(&self) -> Percentiles {
        Percentiles {
            count: self.h.len(),
            p50: self.value_at_percentile(50.0),
            p90: self.value_at_percentile(90.0),
            p99: self.value_at_percentile(99.0),
            p999: self.value_at_percentile(99.9),
            max: self.max_value(),
        }
    }

    /// HdrHistogram's `getValueAtPercentile`: the percentile is moved one ulp down (so that a
    /// whole count does not round over into the next bucket), clamped to 0 – 100, turned into a
    /// count with `max(1, ceil(p/100·N))`, and the value is the highest equivalent value of the
    /// first bucket whose running count reaches it (the lowest for percentile 0). 0 when empty.
    fn value_at_percentile(&self, percentile: f64) -> u64 {
        let n = self.h.len();
        if n == 0 {
            return 0;
        }
        let requested = percentile.next_down().clamp(0.0, 100.0);
        let target = ((requested * n as f64 / 100.0).ceil() as u64).max(1);
        let mut total = 0u64;
        for v in self.h.iter_recorded() {
            total += u64::from(v.count_at_value());
            if total >= target {
                let value = v.value_iterated_to();
                return if percentile == 0.0 { self.h.lowest_equivalent(value) } else { value };
            }
        }
        0
    }

    /// HdrHistogram's `getMaxValue`: the highest value equivalent to the largest recorded one.
    fn max_value(&self) -> u64 {
        if self.h.is_empty() {
            return 0;
        }
        self.h.iter_recorded().last().map_or(0, |v| v.value_iterated_to())
    }

    /// HdrHistogram's `getMean` and `getStdDeviation`, summed in its order over the buckets'
    /// median equivalent values.
    fn mean_and_std_deviation(&self) -> (f64, f64) {
        let n = self.h.len();
        if n == 0 {
            return (0.0, 0.0);
        }
        let median = |v: &hdrhistogram::iterators::IterationValue<u32>| self.h.median_equivalent(v.value_iterated_to());
        let mut total = 0.0f64;
        for v in self.h.iter_recorded() {
            total += median(&v) as f64 * v.count_at_value() as f64;
        }
        let mean = total / n as f64;
        let mut deviations = 0.0f64;
        for v in self.h.iter_recorded() {
            let d = median(&v) as f64 - mean;
            deviations += (d * d) * v.count_at_value() as f64;
        }
        (mean, (deviations / n as f64).sqrt())
    }

    /// HdrHistogram's `subBucketCount`: the power of two that gives single-unit resolution up to
    /// 2·10^significant-digits (2048 at 3 digits).
    fn sub_bucket_count(&self) -> u64 {
        (2 * 10u64.pow(u32::from(self.h.sigfig()))).next_power_of_two()
    }

    /// HdrHistogram's `bucketCount`: the buckets needed to cover the highest trackable value,
    /// the k-th covering up to `subBucketCount · 2^(unitMagnitude + k)`.
    fn bucket_count(&self) -> u64 {
        let mut smallest_untrackable = self.sub_bucket_count() << self.h.low().ilog2();
        let mut buckets = 1;
        while smallest_untrackable <= self.h.high() {
            if smallest_untrackable > u64::MAX / 4 {
                // The next doubling would pass i64::MAX: this bucket is the last.
                return buckets + 1;
            }
            smallest_untrackable <<= 1;
            buckets += 1;
        }
        buckets
    }

    /// The rows of HdrHistogram's `PercentileIterator`: walking the buckets in order, a row is
    /// emitted (and the level moved on by one tick) whenever the running percentile of a bucket
    /// with values reaches the level iterated to, possibly several at one bucket; once every value
    /// is counted, one last row at exactly 100 %. The tick is `100 / (ticks · 2^(h+1))`, `h` the
    /// number of whole half-distances to 100 % already covered.
    fn hgrm_rows(&self, ticks_per_half_distance: u32) -> Vec<HgrmRow> {
        let n = self.h.len();
        let mut rows = Vec::new();
        if n == 0 {
            return rows;
        }
        let buckets: Vec<(u64, u64)> =
            self.h.iter_recorded().map(|v| (v.value_iterated_to(), u64::from(v.count_at_value()))).collect();
        let (mut i, mut fresh, mut total) = (0usize, true, 0u64);
        let (mut level, mut reached_last) = (0.0f64, false);
        loop {
            if total >= n {
                if reached_last {
                    return rows;
                }
                level = 100.0;
                reached_last = true;
            }
            loop {
                let Some(&(value, count)) = buckets.get(i) else { return rows };
                if fresh {
                    total += count;
                    fresh = false;
                }
                if 100.0 * total as f64 / n as f64 >= level {
                    rows.push(HgrmRow { value, level, total });
                    level = next_percentile_level(level, ticks_per_half_distance);
                    break;
                }
                i += 1;
                fresh = true;
            }
        }
    }

    /// Writes HdrHistogram's percentile-distribution text (the 4-column `.hgrm` format its
    /// plotter reads), values in µs.
    pub fn write_hgrm(&self, path: &std::path::Path) -> std::io::Result<()> {
        std::fs::write(path, self.hgrm_text())
    }

    /// The `.hgrm` text, values in µs (ns / 1000): byte for byte what HdrHistogram's
    /// `outputPercentileDistribution(out, 5, 1000.0)` prints for the same recorded values.
    pub fn hgrm_text(&self) -> String {
        use std::fmt::Write as _;
        let digits = usize::from(self.h.sigfig());
        let mut s = String::new();
        // Writing into a String cannot fail.
        let _ = write!(s, "{:>12} {:>14} {:>10} {:>14}\n\n", "Value", "Percentile", "TotalCount", "1/(1-Percentile)");
        for r in self.hgrm_rows(HGRM_TICKS_PER_HALF_DISTANCE) {
            push_java_fixed(&mut s, r.value as f64 / HGRM_UNIT_SCALING_RATIO, 12, digits);
            s.push(' ');
            push_java_fixed(&mut s, r.level / 100.0, 2, 12);
            let _ = write!(s, " {:>10}", r.total);
            // The row at 100 % has no 1/(1-Percentile) column.
            if r.level != 100.0 {
                s.push(' ');
                push_java_fixed(&mut s, 1.0 / (1.0 - r.level / 100.0), 14, 2);
            }
            s.push('\n');
        }
        let (mean, sd) = self.mean_and_std_deviation();
        s.push_str("#[Mean    = ");
        push_java_fixed(&mut s, mean / HGRM_UNIT_SCALING_RATIO, 12, digits);
        s.push_str(", StdDeviation   = ");
        push_java_fixed(&mut s, sd / HGRM_UNIT_SCALING_RATIO, 12, digits);
        s.push_str("]\n#[Max     = ");
        push_java_fixed(&mut s, self.max_value() as f64 / HGRM_UNIT_SCALING_RATIO, 12, digits);
        let _ = writeln!(s, ", Total count    = {:>12}]", self.h.len());
        let _ =
            writeln!(s, "#[Buckets = {:>12}, SubBuckets     = {:>12}]", self.bucket_count(), self.sub_bucket_count());
        s
    }

    /// The underlying histogram.
    pub fn inner(&self) -> &hdrhistogram::Histogram<u32> {
        &self.h
    }
}

/// `PercentileIterator`'s next level: one tick of `100 / (ticks · 2^(h+1))` on from `level`,
/// with `h = ⌊log2(100 / (100 − level))⌋`, in Java's arithmetic (the saturating casts included).
fn next_percentile_level(level: f64, ticks_per_half_distance: u32) -> f64 {
    let halvings = ((100.0 / (100.0 - level)).ln() / 2f64.ln()) as i64;
    let exponent = halvings.wrapping_add(1);
    let power = match exponent {
        e if e < 0 => 0,
        e if e >= 63 => i64::MAX,
        e => 1i64 << e,
    };
    level + 100.0 / i64::from(ticks_per_half_distance).wrapping_mul(power) as f64
}

/// Appends `x` as Java's `Formatter` prints `%{width}.{precision}f`: the shortest decimal digits
/// that read back as `x` (those of `Double.toString`), rounded half up at `precision` decimals,
/// right-aligned in `width`; `NaN` and `Infinity` as words. (Rust's `{:.N}` rounds the exact
/// binary value half to even instead, which differs on ties such as 0.9998779296875 at 12 places.)
fn push_java_fixed(out: &mut String, x: f64, width: usize, precision: usize) {
    let text = if x.is_nan() {
        "NaN".to_string()
    } else if x.is_infinite() {
        if x > 0.0 { "Infinity" } else { "-Infinity" }.to_string()
    } else {
        // Shortest round-trip digits d1 d2 … with x = 0.d1d2… · 10^point.
        let sci = format!("{:e}", x.abs());
        let (mantissa, exponent) = sci.split_once('e').unwrap_or((&sci, "0"));
        let mut digits: Vec<u8> = mantissa.bytes().filter(u8::is_ascii_digit).map(|b| b - b'0').collect();
        let mut point = exponent.parse::<i64>().unwrap_or(0) + 1;
        let keep = point + precision as i64;
        if keep < 0 {
            digits.clear();
        } else if (keep as usize) < digits.len() {
            let keep = keep as usize;
            let round_up = digits[keep] >= 5;
            digits.truncate(keep);
            if round_up {
                let mut j = keep;
                loop {
                    if j == 0 {
                        digits.insert(0, 1);
                        point += 1;
                        break;
                    }
                    j -= 1;
                    if digits[j] == 9 {
                        digits[j] = 0;
                    } else {
                        digits[j] += 1;
                        break;
                    }
                }
            }
        }
        let digit = |k: i64| if k >= 0 { digits.get(k as usize).copied().unwrap_or(0) } else { 0 };
        let mut t = String::new();
        if x.is_sign_negative() {
            t.push('-');
        }
        if point <= 0 {
            t.push('0');
        } else {
            t.extend((0..point).map(|k| char::from(b'0' + digit(k))));
        }
        if precision > 0 {
            t.push('.');
            t.extend((0..precision as i64).map(|k| char::from(b'0' + digit(point + k))));
        }
        t
    };
    for _ in text.len()..width {
        out.push(' ');
    }
    out.push_str(&text);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_percentiles() {
        let mut h = LatencyHistogram::new();
        for v in 1..=1000u64 {
            h.record(v * 1000);
        }
        let p = h.percentiles();
        assert_eq!(p.count, 1000);
        assert!((p.p50 as f64 / 500_000.0 - 1.0).abs() < 0.01, "{p:?}");
        assert!(p.max >= 1_000_000 && p.max < 1_002_000);
        let t = h.hgrm_text();
        let rows: Vec<Vec<f64>> = t
            .lines()
            .skip(2)
            .take_while(|l| !l.starts_with('#'))
            .map(|l| l.split_whitespace().map(|x| x.parse().unwrap()).collect())
            .collect();
        assert!(rows.len() > 10 && rows.iter().all(|r| r.len() >= 3));
        assert_eq!(rows.last().unwrap()[2], 1000.0);
        assert!(t.contains("Total count    =         1000"));
    }

    // ---- Reference: HdrHistogram's published definitions, written out independently ----

    /// HdrHistogram's value equivalence for lowest value 1 and 3 significant digits
    /// (subBucketCount 2048, subBucketHalfCountMagnitude 10, unitMagnitude 0): bucket index
    /// `53 − lz(v | 2047)`, equivalent range `2^index`; returns (lowest, highest) equivalent value.
    fn ref_bucket(v: u64) -> (u64, u64) {
        let size = 1u64 << (53 - (v | 2047).leading_zeros());
        let low = v & !(size - 1);
        (low, low + size - 1)
    }

    /// `getValueAtPercentile(p)` over the sorted recorded values: p one ulp down, count
    /// `max(1, ceil(p·N/100))`, the highest equivalent value of the value at that count.
    fn ref_value_at_percentile(sorted: &[u64], p: f64) -> u64 {
        let requested = f64::from_bits(p.to_bits() - 1); // Math.nextAfter(p, -∞) for p > 0
        let k = ((requested * sorted.len() as f64 / 100.0).ceil() as usize).max(1);
        ref_bucket(sorted[k - 1]).1
    }

    /// `outputPercentileDistribution(out, 5, …)`'s rows (value ns, level %, total count) over the
    /// sorted recorded values. Levels start at 0 % and move by 100 / (5·2^(h+1)), h =
    /// (long)(log(100/(100−level))/log(2)). A level's row is at the least count k whose
    /// percentile 100·k/N reaches it: value the highest equivalent of the k-th value, total every
    /// value up to that. After the row that counts all N, one last row at exactly 100 %.
    fn ref_rows(sorted: &[u64]) -> Vec<(u64, f64, u64)> {
        let n = sorted.len();
        let mut rows = Vec::new();
        let mut level = 0.0f64;
        loop {
            let k = (1..=n).find(|&k| 100.0 * k as f64 / n as f64 >= level).expect("level below 100 %");
            let high = ref_bucket(sorted[k - 1]).1;
            let total = sorted.partition_point(|&v| v <= high);
            rows.push((high, level, total as u64));
            if total == n {
                break;
            }
            let h = ((100.0 / (100.0 - level)).ln() / 2f64.ln()) as i32;
            level += 100.0 / (5.0 * 2f64.powi(h + 1));
        }
        rows.push((ref_bucket(sorted[n - 1]).1, 100.0, n as u64));
        rows
    }

    /// The histogram of `values` (ns) and the values sorted.
    fn hist_of(values: &[u64]) -> (LatencyHistogram, Vec<u64>) {
        let mut h = LatencyHistogram::new();
        for &v in values {
            h.record(v);
        }
        let mut sorted = values.to_vec();
        sorted.sort_unstable();
        (h, sorted)
    }

    /// 1 – 1000 µs, one each, and 10 values further out: 5 × 5 ms, 3 × 20 ms, 2 × 50 ms.
    fn thousand_and_ten() -> Vec<u64> {
        let mut v: Vec<u64> = (1..=1000u64).map(|us| us * 1000).collect();
        v.extend([5_000_000; 5]);
        v.extend([20_000_000; 3]);
        v.extend([50_000_000; 2]);
        v
    }

    /// `n` values spread log-uniformly over 1 µs – 100 ms (a fixed LCG, so deterministic).
    fn spread(n: usize) -> Vec<u64> {
        let mut x = 0x2545_f491_4f6c_dd1du64;
        (0..n)
            .map(|_| {
                x = x.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
                let u = (x >> 11) as f64 / (1u64 << 53) as f64;
                (1000.0 * 1e5f64.powf(u)) as u64
            })
            .collect()
    }

    /// The data rows of an `.hgrm` text, split into columns.
    fn hgrm_rows_of(text: &str) -> Vec<Vec<&str>> {
        text.lines().skip(2).take_while(|l| !l.starts_with('#')).map(|l| l.split_whitespace().collect()).collect()
    }

    #[test]
    fn hgrm_footer_is_hdrhistograms_with_bucket_and_sub_bucket_counts() {
        let (h, _) = hist_of(&(1..=1000u64).map(|us| us * 1000).collect::<Vec<_>>());
        let text = h.hgrm_text();
        let footer: Vec<&str> = text.lines().filter(|l| l.starts_with('#')).collect();
        // subBucketCount = 2^ceil(log2(2·10^3)) = 2048; buckets to cover 10^11 from 2048·2^0:
        // 2048·2^26 = 137 438 953 472 > 10^11 ≥ 2048·2^25, so 27. Max = highest value equivalent
        // to 1 000 000 ns (bucket of 512 from 999 936) = 1 000 447 ns. Mean/StdDeviation over the
        // bucket medians, as HdrHistogram 2.2 (Java) prints them for these values.
        assert_eq!(
            footer,
            [
                "#[Mean    =      500.505, StdDeviation   =      288.676]",
                "#[Max     =     1000.447, Total count    =         1000]",
                "#[Buckets =           27, SubBuckets     =         2048]",
            ]
        );
        assert!(text.ends_with("]\n"));
    }

    #[test]
    fn hgrm_lines_never_end_in_a_space_and_the_100_percent_row_has_three_columns() {
        for values in [thousand_and_ten(), spread(5000), vec![42]] {
            let (h, _) = hist_of(&values);
            let text = h.hgrm_text();
            for l in text.lines() {
                assert!(!l.ends_with(' '), "trailing space: {l:?}");
            }
            let rows = hgrm_rows_of(&text);
            let (last, rest) = rows.split_last().unwrap();
            assert_eq!(last.len(), 3, "{last:?}");
            assert_eq!(last[1], "1.000000000000");
            assert!(rest.iter().all(|r| r.len() == 4), "{rest:?}");
        }
    }

    #[test]
    fn hgrm_of_a_small_histogram_is_hdrhistograms_text_byte_for_byte() {
        // 1, 2, 3 µs. 1000 and 2000 ns are exact (< 2048); 3000 ns is in the bucket 3000–3001.
        // Percentiles per value: 33.3 %, 66.7 %, 100 %. Levels 0, 10, … 50 (tick 10), then 55 …
        // (tick 5): 0–30 % stop at 1 µs, 40–65 % at 2 µs, 70 % at 3.001 µs which counts all three,
        // then the 100 % row. Mean of the medians (1000, 2000, 3001) = 2000.33 ns; standard
        // deviation sqrt(2 002 000.67 / 3) = 816.9 ns. "%12.3f %2.12f %10d %14.2f".
        let (h, _) = hist_of(&[1000, 2000, 3000]);
        let want = "       Value     Percentile TotalCount 1/(1-Percentile)\n\
                    \n\
                    \x20      1.000 0.000000000000          1           1.00\n\
                    \x20      1.000 0.100000000000          1           1.11\n\
                    \x20      1.000 0.200000000000          1           1.25\n\
                    \x20      1.000 0.300000000000          1           1.43\n\
                    \x20      2.000 0.400000000000          2           1.67\n\
                    \x20      2.000 0.500000000000          2           2.00\n\
                    \x20      2.000 0.550000000000          2           2.22\n\
                    \x20      2.000 0.600000000000          2           2.50\n\
                    \x20      2.000 0.650000000000          2           2.86\n\
                    \x20      3.001 0.700000000000          3           3.33\n\
                    \x20      3.001 1.000000000000          3\n\
                    #[Mean    =        2.000, StdDeviation   =        0.817]\n\
                    #[Max     =        3.001, Total count    =            3]\n\
                    #[Buckets =           27, SubBuckets     =         2048]\n";
        assert_eq!(h.hgrm_text(), want);
        let empty = LatencyHistogram::new().hgrm_text();
        assert_eq!(
            empty,
            "       Value     Percentile TotalCount 1/(1-Percentile)\n\n\
             #[Mean    =        0.000, StdDeviation   =        0.000]\n\
             #[Max     =        0.000, Total count    =            0]\n\
             #[Buckets =           27, SubBuckets     =         2048]\n"
        );
    }

    #[test]
    fn hgrm_rows_follow_hdrhistograms_percentile_iteration() {
        let mut same = vec![1234u64; 500];
        same.push(10_000_000);
        let sets = [thousand_and_ten(), (1..=1000u64).map(|us| us * 1000).collect(), same, vec![7], spread(20_011)];
        for values in sets {
            let (h, sorted) = hist_of(&values);
            let text = h.hgrm_text();
            let got = hgrm_rows_of(&text);
            let want = ref_rows(&sorted);
            assert_eq!(got.len(), want.len(), "N = {}:\n{text}", values.len());
            for (g, &(value, level, total)) in got.iter().zip(&want) {
                let ctx = format!("N = {}, row {g:?}, want ({value}, {level}, {total})", values.len());
                assert_eq!((g[0].parse::<f64>().unwrap() * 1000.0).round() as u64, value, "{ctx}");
                assert!((g[1].parse::<f64>().unwrap() - level / 100.0).abs() < 1e-12, "{ctx}");
                assert_eq!(g[2].parse::<u64>().unwrap(), total, "{ctx}");
                if level != 100.0 {
                    let inv = 1.0 / (1.0 - level / 100.0);
                    assert!((g[3].parse::<f64>().unwrap() - inv).abs() <= 0.005 + 1e-9 * inv, "{ctx}");
                }
            }
        }
    }

    #[test]
    fn percentiles_are_hdrhistograms_and_equal_the_hgrm_rows() {
        for values in [thousand_and_ten(), (1..=999u64).map(|us| us * 1000).collect(), vec![5, 6, 7], spread(20_011)] {
            let (h, sorted) = hist_of(&values);
            let p = h.percentiles();
            let ctx = format!("N = {}: {p:?}", values.len());
            assert_eq!(p.count, values.len() as u64);
            assert_eq!(p.p50, ref_value_at_percentile(&sorted, 50.0), "{ctx}");
            assert_eq!(p.p90, ref_value_at_percentile(&sorted, 90.0), "{ctx}");
            assert_eq!(p.p99, ref_value_at_percentile(&sorted, 99.0), "{ctx}");
            assert_eq!(p.p999, ref_value_at_percentile(&sorted, 99.9), "{ctx}");
            assert_eq!(p.max, ref_bucket(*sorted.last().unwrap()).1, "{ctx}");
            // The .hgrm rows at 0.5, 0.9 and 1.0 hold the same values (µs, 3 decimals = exact ns);
            // with 3 values the 70 % row already counts all, so there is no 0.9 row.
            let text = h.hgrm_text();
            let row_ns = |pct: &str| {
                let r = hgrm_rows_of(&text).into_iter().find(|r| r[1] == pct)?;
                Some((r[0].parse::<f64>().unwrap() * 1000.0).round() as u64)
            };
            assert_eq!(row_ns("0.500000000000"), Some(p.p50), "{ctx}");
            let p90_row = if values.len() >= 10 { Some(p.p90) } else { None };
            assert_eq!(row_ns("0.900000000000"), p90_row, "{ctx}");
            assert_eq!(row_ns("1.000000000000"), Some(p.max), "{ctx}");
            let max_line = text.lines().find(|l| l.starts_with("#[Max")).unwrap();
            assert!(max_line.contains(&format!("{:.3},", p.max as f64 / 1000.0)), "{max_line}");
        }
        // 1 – 1000 µs and the 10 outliers: 90 % of 1010 is 909 values, the 909th is 909 µs,
        // whose bucket (512 ns wide from 908 800) tops out at 909 311 ns.
        let (h, _) = hist_of(&thousand_and_ten());
        let p = h.percentiles();
        assert_eq!((p.p50, p.p90, p.p99, p.p999, p.max), (505_087, 909_311, 1_000_447, 50_003_967, 50_003_967));
        assert!(h.hgrm_text().contains("\n     909.311 0.900000000000        909          10.00\n"));
        assert_eq!(LatencyHistogram::new().percentiles(), Percentiles::default());
    }

    #[test]
    fn java_fixed_formatting_rounds_half_up_on_the_shortest_digits() {
        // What Java's String.format(Locale.US, …) prints for these (checked on OpenJDK 17).
        let f = |x: f64, w: usize, p: usize| {
            let mut s = String::new();
            push_java_fixed(&mut s, x, w, p);
            s
        };
        assert_eq!(f(0.125, 14, 2), "          0.13");
        assert_eq!(f(2.675, 14, 2), "          2.68");
        assert_eq!(f(0.015, 14, 2), "          0.02");
        assert_eq!(f(1.0005, 12, 3), "       1.001");
        assert_eq!(f(0.9999999999995, 2, 12), "1.000000000000");
        assert_eq!(f(0.9998779296875, 2, 12), "0.999877929688");
        assert_eq!(f(0.0006, 12, 3), "       0.001");
        assert_eq!(f(0.0004, 12, 3), "       0.000");
        assert_eq!(f(999.9996, 12, 3), "    1000.000");
        assert_eq!(f(0.0, 12, 3), "       0.000");
        assert_eq!(f(5e-324, 12, 3), "       0.000");
        assert_eq!(f(123_456_789.0, 12, 3), "123456789.000");
        assert_eq!(f(2.0 / 3.0, 2, 12), "0.666666666667");
        assert_eq!(f(10.000000000000002, 14, 2), "         10.00");
        assert_eq!(f(8191.999999999999, 14, 2), "       8192.00");
        assert_eq!(f(f64::INFINITY, 14, 2), "      Infinity");
        assert_eq!(f(f64::NAN, 12, 3), "         NaN");
    }
}
