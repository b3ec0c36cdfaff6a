//! The checks every section's validation uses: a field's error, a range, the nearest allowed word.

use super::ConfigError;

/// An error naming `field`.
pub(super) fn field(field: &str, message: impl Into<String>) -> ConfigError {
    ConfigError::Field { field: field.to_string(), message: message.into() }
}

/// The allowed word nearest to `given` by edit distance, when it is near enough to be a typo.
pub fn closest<'a>(given: &str, allowed: &[&'a str]) -> Option<&'a str> {
    let d = |a: &str, b: &str| {
        let b: Vec<char> = b.chars().collect();
        let mut row: Vec<usize> = (0..=b.len()).collect();
        for (i, ca) in a.chars().enumerate() {
            let mut prev = row[0];
            row[0] = i + 1;
            for (j, &cb) in b.iter().enumerate() {
                let cur = row[j + 1];
                row[j + 1] = (prev + usize::from(ca != cb)).min(row[j] + 1).min(cur + 1);
                prev = cur;
            }
        }
        row[b.len()]
    };
    let (best, dist) = allowed.iter().map(|a| (*a, d(given, a))).min_by_key(|x| x.1)?;
    (dist <= (given.chars().count() / 3).max(1) + 1 && dist < given.chars().count()).then_some(best)
}

/// `v` finite and in [lo, hi], else an error naming `name` and the range.
pub(super) fn range(name: &str, v: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(field(name, format!("must be a finite number in [{}, {}], got {}", num(lo), num(hi), num(v))))
    }
}

/// A number as a person reads it: a huge or tiny one in e-notation (1e300, not its 301 digits),
/// else exactly.
pub(super) fn num(v: f64) -> String {
    let a = v.abs();
    if v.is_finite() && a != 0.0 && !(1e-4..1e15).contains(&a) {
        format!("{v:e}")
    } else {
        v.to_string()
    }
}

/// A derived bound (not a value given) to 6 significant digits: 5.005005005005005 → 5.00501.
pub(super) fn bound(v: f64) -> String {
    let a = v.abs();
    if !v.is_finite() || a == 0.0 || !(1e-4..1e15).contains(&a) || v == v.trunc() {
        return num(v);
    }
    let digits = (5 - a.log10().floor() as i32).clamp(0, 12) as usize;
    let short = format!("{v:.digits$}");
    short.trim_end_matches('0').trim_end_matches('.').to_string()
}

/// `v` in [lo, hi], else an error naming `name` and the range.
pub(super) fn urange(name: &str, v: u64, lo: u64, hi: u64) -> Result<(), ConfigError> {
    if (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(field(name, format!("must be in [{lo}, {hi}], got {v}")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_read_as_a_person_writes_them() {
        assert_eq!(num(1e300), "1e300");
        assert_eq!(num(0.001), "0.001");
        assert_eq!(num(-2.5), "-2.5");
        assert_eq!(num(1e-7), "1e-7");
        assert_eq!(bound(5.005005005005005), "5.00501");
        assert_eq!(bound(500.0), "500");
        let e = range("sim.h", 1e300, 1e-5, 0.1).unwrap_err().to_string();
        assert!(e.contains("got 1e300") && e.len() < 100, "{e}");
    }
}
