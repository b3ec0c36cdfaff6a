//! Second-order Taylor jets: a quantity with its first and second time derivatives along the
//! nominal flow, carried through +, −, ×, ÷ by the product and quotient rules. The 6-DoF AIBC
//! builds its virtual controls from these, so every derivative it uses is the closed form of
//! the chain rule evaluated exactly (to rounding), never a numerical difference of a signal.

use std::ops::{Add, Div, Mul, Neg, Sub};

/// x, ẋ, ẍ.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct J2 {
    /// Value.
    pub v: f64,
    /// First derivative.
    pub d1: f64,
    /// Second derivative.
    pub d2: f64,
}

impl J2 {
    /// A jet from its three parts.
    #[inline]
    pub const fn new(v: f64, d1: f64, d2: f64) -> Self {
        Self { v, d1, d2 }
    }

    /// A constant.
    #[inline]
    pub const fn c(v: f64) -> Self {
        Self { v, d1: 0.0, d2: 0.0 }
    }

    /// The derivative as a jet one order lower, its own second derivative unknown (NaN): use
    /// only its value and first derivative.
    #[inline]
    pub fn dot(self) -> Self {
        Self { v: self.d1, d1: self.d2, d2: f64::NAN }
    }

    /// atan2(self, x): value, (x·y' − y·x')/(x² + y²) and its derivative.
    #[inline]
    pub fn atan2(self, x: J2) -> Self {
        let y = self;
        let n = x.v * y.d1 - y.v * x.d1;
        let d = x.v * x.v + y.v * y.v;
        let n1 = x.v * y.d2 - y.v * x.d2; // the x'·y' terms cancel
        let d1 = 2.0 * (x.v * x.d1 + y.v * y.d1);
        Self { v: y.v.atan2(x.v), d1: n / d, d2: (n1 * d - n * d1) / (d * d) }
    }

    /// k·self.
    #[inline]
    pub fn scale(self, k: f64) -> Self {
        Self { v: k * self.v, d1: k * self.d1, d2: k * self.d2 }
    }
}

impl Div for J2 {
    type Output = J2;
    /// a/b by the quotient rule: (a/b)' = (a' − q·b')/b, (a/b)'' = (a'' − 2q'·b' − q·b'')/b.
    #[inline]
    fn div(self, b: J2) -> J2 {
        let q = self.v / b.v;
        let q1 = (self.d1 - q * b.d1) / b.v;
        let q2 = (self.d2 - 2.0 * q1 * b.d1 - q * b.d2) / b.v;
        J2 { v: q, d1: q1, d2: q2 }
    }
}

impl Add for J2 {
    type Output = J2;
    #[inline]
    fn add(self, o: J2) -> J2 {
        J2 { v: self.v + o.v, d1: self.d1 + o.d1, d2: self.d2 + o.d2 }
    }
}

impl Sub for J2 {
    type Output = J2;
    #[inline]
    fn sub(self, o: J2) -> J2 {
        J2 { v: self.v - o.v, d1: self.d1 - o.d1, d2: self.d2 - o.d2 }
    }
}

impl Neg for J2 {
    type Output = J2;
    #[inline]
    fn neg(self) -> J2 {
        self.scale(-1.0)
    }
}

impl Mul for J2 {
    type Output = J2;
    /// The product rule: (ab)' = a'b + ab', (ab)'' = a''b + 2a'b' + ab''.
    #[inline]
    fn mul(self, o: J2) -> J2 {
        J2 {
            v: self.v * o.v,
            d1: self.d1 * o.v + self.v * o.d1,
            d2: self.d2 * o.v + 2.0 * self.d1 * o.d1 + self.v * o.d2,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each rule against functions of t with known derivatives, at t = 0.7.
    #[test]
    fn the_rules_give_the_derivatives_of_known_functions() {
        let t: f64 = 0.7;
        let sin = J2::new(t.sin(), t.cos(), -t.sin());
        let exp = J2::new(t.exp(), t.exp(), t.exp());
        let close = |a: J2, b: [f64; 3]| {
            for (x, y) in [a.v, a.d1, a.d2].iter().zip(b) {
                assert!((x - y).abs() < 1e-12 * (1.0 + y.abs()), "{a:?} vs {b:?}");
            }
        };
        // sin·exp
        let (s, c, e) = (t.sin(), t.cos(), t.exp());
        close(sin * exp, [s * e, (c + s) * e, 2.0 * c * e]);
        // sin/exp = sin·e^{−t}
        close(sin / exp, [s / e, (c - s) / e, -2.0 * c / e]);
        // atan2(sin, cos) = t
        close(sin.atan2(J2::new(c, -s, -c)), [t, 1.0, 0.0]);
        close(sin - exp.scale(2.0) + J2::c(3.0), [s - 2.0 * e + 3.0, c - 2.0 * e, -s - 2.0 * e]);
        let d = sin.dot();
        assert_eq!((d.v, d.d1), (c, -s));
    }
}
