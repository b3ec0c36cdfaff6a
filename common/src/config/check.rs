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
        Err(field(name, format!("must be a finite number in [{lo}, {hi}], got {v}")))
    }
}

/// `v` in [lo, hi], else an error naming `name` and the range.
pub(super) fn urange(name: &str, v: u64, lo: u64, hi: u64) -> Result<(), ConfigError> {
    if (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(field(name, format!("must be in [{lo}, {hi}], got {v}")))
    }
}
