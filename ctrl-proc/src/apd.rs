//! The approximated differentiator (A4), T(s) = s/(εs + 1), ε = 1/(2π f_c),
//! discretised by backward Euler: y_k = (ε·y_{k−1} + u_k − u_{k−1})/(ε + h),
//! with u_{−1} = u_0 so the first output is 0 instead of a spike.

/// One APD channel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Apd {
    eps: f64,
    h: f64,
    y: f64,
    u_prev: Option<f64>,
}

impl Apd {
    /// An APD with cut-off `fc` (Hz) at sample period `h` (s).
    pub fn new(fc: f64, h: f64) -> Self {
        Self { eps: 1.0 / (2.0 * std::f64::consts::PI * fc), h, y: 0.0, u_prev: None }
    }

    /// Feeds u_k, returns the derivative estimate y_k.
    #[inline]
    pub fn update(&mut self, u: f64) -> f64 {
        let up = self.u_prev.unwrap_or(u);
        self.y = (self.eps * self.y + u - up) / (self.eps + self.h);
        self.u_prev = Some(u);
        self.y
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn differentiates_a_slow_sine_with_a_small_lag() {
        let (fc, h) = (10.0, 1e-3);
        let mut d = Apd::new(fc, h);
        let w = 2.0; // rad/s, far below 2π·10
        let mut worst: f64 = 0.0;
        for k in 0..5000 {
            let t = k as f64 * h;
            let y = d.update((w * t).sin());
            if t > 1.0 {
                worst = worst.max((y - w * (w * t).cos()).abs());
            }
        }
        // The lag of s/(εs+1) at 2 rad/s is ε·w ≈ 3 %: error ≲ w·(εw) plus discretisation.
        assert!(worst < 0.1 * w, "{worst}");
        assert_eq!(Apd::new(fc, h).update(5.0), 0.0);
    }
}
