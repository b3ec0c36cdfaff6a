//! The trajectory pre-filter: a 5th-order critically damped low-pass
//! ωn⁵/(s+ωn)⁵ on a step, evaluated in closed form.
//!
//! The paper (Section 4) only says that a "command pre-filter" produces x_d, z_d
//! and their derivatives up to the fourth (Figure 2). A 5th-order filter is the
//! lowest order whose fourth derivative is continuous at t = 0, so the
//! reference the controllers differentiate analytically never jumps.
//!
//! The step response of (a/(s+a))ⁿ is y(t) = 1 − e^{−τ} Σ_{k<n} τᵏ/k! with τ = a·t,
//! and its derivatives are e^{−τ}·aʲ·Pⱼ(τ) for polynomials Pⱼ with
//! P₁ = τⁿ⁻¹/(n−1)! and Pⱼ₊₁ = Pⱼ′ − Pⱼ; all are exact.

/// Filter order; the reference has continuous derivatives up to order 4.
const ORDER: usize = 5;

pub use wire::{Reference, Reference1};

/// Closed-form pre-filtered step from 0 to `target` with natural frequency `omega_n`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepPrefilter {
    target: f64,
    omega_n: f64,
    /// Coefficients of P₁..P₄ in τ (index = power), precomputed.
    poly: [[f64; ORDER]; 4],
}

impl StepPrefilter {
    /// A pre-filter for a step of `target` (m) at t = 0 with natural frequency `omega_n` (rad/s).
    pub fn new(target: f64, omega_n: f64) -> Self {
        let mut poly = [[0.0; ORDER]; 4];
        // P₁ = τ⁴/4!
        poly[0][ORDER - 1] = 1.0 / 24.0;
        for j in 1..4 {
            let prev = poly[j - 1];
            let mut next = [0.0; ORDER];
            for (k, c) in prev.iter().enumerate() {
                if k > 0 {
                    next[k - 1] += k as f64 * c; // Pⱼ′
                }
                next[k] -= c; // −Pⱼ
            }
            poly[j] = next;
        }
        Self { target, omega_n, poly }
    }

    /// e^{−τ} and Σ_{k<5} τᵏ/k! at τ = ω_n·t.
    #[inline]
    fn exp_and_sum(tau: f64) -> (f64, f64) {
        let e = (-tau).exp();
        let mut sum = 0.0;
        let mut term = 1.0;
        for k in 0..ORDER {
            if k > 0 {
                term *= tau / k as f64;
            }
            sum += term;
        }
        (e, sum)
    }

    /// 1 − e^{−τ} Σ_{k<5} τᵏ/k! at τ = ω_n·t: the step response, shared by every target of one ω_n.
    #[inline]
    fn unit_step(omega_n: f64, t: f64) -> f64 {
        let (e, sum) = Self::exp_and_sum(omega_n * t);
        1.0 - e * sum
    }

    /// The reference and its four derivatives at time `t` (s); zero before the step.
    pub fn at(&self, t: f64) -> Reference1 {
        if t <= 0.0 {
            return Reference1::default();
        }
        let a = self.omega_n;
        let tau = a * t;
        // y = 1 − e^{−τ} Σ_{k<5} τᵏ/k!
        let (e, sum) = Self::exp_and_sum(tau);
        let eval = |c: &[f64; ORDER]| c.iter().rev().fold(0.0, |acc, ci| acc * tau + ci);
        let s = self.target;
        Reference1 {
            p: s * (1.0 - e * sum),
            d1: s * a * e * eval(&self.poly[0]),
            d2: s * a * a * e * eval(&self.poly[1]),
            d3: s * a.powi(3) * e * eval(&self.poly[2]),
            d4: s * a.powi(4) * e * eval(&self.poly[3]),
        }
    }
}

/// The (x_d, z_d) trajectory generator of Section 4: steps from (0, 0) to the target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trajectory {
    x: StepPrefilter,
    z: StepPrefilter,
}

impl Trajectory {
    /// Steps to (`x_final`, `z_final`) (m), each through the pre-filter with `omega_n` (rad/s).
    pub fn new(x_final: f64, z_final: f64, omega_n: f64) -> Self {
        Self { x: StepPrefilter::new(x_final, omega_n), z: StepPrefilter::new(z_final, omega_n) }
    }

    /// The desired position (x_d, z_d) at `t` (s), bit for bit `at(t).x.p`, `at(t).z.p`, with one
    /// `exp` when both axes share ω_n (what the clock master needs for the metrics).
    #[inline]
    pub fn position_at(&self, t: f64) -> (f64, f64) {
        if t <= 0.0 {
            return (0.0, 0.0);
        }
        if self.x.omega_n == self.z.omega_n {
            let u = StepPrefilter::unit_step(self.x.omega_n, t);
            (self.x.target * u, self.z.target * u)
        } else {
            (self.x.at(t).p, self.z.at(t).p)
        }
    }

    /// The desired trajectory at time `t` (s).
    pub fn at(&self, t: f64) -> Reference {
        Reference { x: self.x.at(t), z: self.z.at(t) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn position_is_bit_for_bit_that_of_the_full_reference() {
        let t = Trajectory::new(1.0, 0.6, 3.0);
        for k in 0..20_000 {
            let s = k as f64 * 1e-3 - 0.5;
            let r = t.at(s);
            assert_eq!(t.position_at(s), (r.x.p, r.z.p), "t = {s}");
        }
        assert!(t.at(2.0).x.p > 0.5, "the comparison compared a moving reference");
    }

    #[test]
    fn derivatives_match_finite_differences() {
        let f = StepPrefilter::new(1.0, 2.0);
        let h = 1e-5;
        for &t in &[0.05, 0.3, 1.0, 2.5, 4.0, 7.0] {
            let (a, b) = (f.at(t - h), f.at(t + h));
            let r = f.at(t);
            let cd = |u: f64, v: f64| (v - u) / (2.0 * h);
            assert!((cd(a.p, b.p) - r.d1).abs() < 1e-7, "d1 at {t}");
            assert!((cd(a.d1, b.d1) - r.d2).abs() < 1e-6, "d2 at {t}");
            assert!((cd(a.d2, b.d2) - r.d3).abs() < 1e-5, "d3 at {t}");
            assert!((cd(a.d3, b.d3) - r.d4).abs() < 1e-4, "d4 at {t}");
        }
    }

    #[test]
    fn starts_at_rest_and_settles_on_target() {
        let f = StepPrefilter::new(1.0, 2.0);
        let r0 = f.at(0.0);
        assert_eq!(r0, Reference1::default());
        // Continuity at 0+: everything up to the 4th derivative starts from zero.
        let r = f.at(1e-6);
        assert!(r.p.abs() < 1e-12 && r.d1.abs() < 1e-12 && r.d4.abs() < 1e-4);
        let end = f.at(10.0);
        assert!((end.p - 1.0).abs() < 1e-3, "p(10) = {}", end.p);
        assert!(end.d1.abs() < 5e-3);
    }
}
