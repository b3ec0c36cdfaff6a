//! The Lyapunov/LMI gain check of Theorems 1–2: A_x (52) Hurwitz, the Lyapunov
//! equation (50), and condition (51) with F_max.
//!
//! Convention: the paper's printed (P, Q) pairs (135)–(140) satisfy
//! PA + AᵀP = −2Q, not −Q (solving with −Q gives P/2); [`solve_lyapunov`]
//! uses the printed convention so that it gives back the printed P.

use nalgebra::{Matrix3, SMatrix, SVector};

/// The closed-loop matrix (52) (also (42), (A11)) of an integral PID with gains (kp, ki, kd).
pub fn closed_loop_matrix(kp: f64, ki: f64, kd: f64) -> Matrix3<f64> {
    Matrix3::new(0.0, 1.0, 0.0, 0.0, 0.0, 1.0, -ki, -kp, -kd)
}

/// Routh–Hurwitz for s³ + kd·s² + kp·s + ki, the characteristic polynomial of (52).
pub fn is_hurwitz(kp: f64, ki: f64, kd: f64) -> bool {
    kp > 0.0 && ki > 0.0 && kd > 0.0 && kp * kd > ki
}

/// Solves PA + AᵀP = −2Q for symmetric P (the paper's convention, see the module doc).
/// Returns `None` when the Kronecker system is singular (A has eigenvalues λᵢ + λⱼ = 0).
pub fn solve_lyapunov(a: &Matrix3<f64>, q: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    // vec(PA + AᵀP) = (Aᵀ ⊗ I + I ⊗ Aᵀ) vec(P), column-major vec.
    let mut k = SMatrix::<f64, 9, 9>::zeros();
    let at = a.transpose();
    for i in 0..3 {
        for j in 0..3 {
            for r in 0..3 {
                for c in 0..3 {
                    // (Aᵀ ⊗ I)[(i,r),(j,c)] = Aᵀ[i][j]·δ(r,c); (I ⊗ Aᵀ)[(i,r),(j,c)] = δ(i,j)·Aᵀ[r][c]
                    let mut v = 0.0;
                    if r == c {
                        v += at[(i, j)];
                    }
                    if i == j {
                        v += at[(r, c)];
                    }
                    k[(i * 3 + r, j * 3 + c)] += v;
                }
            }
        }
    }
    let rhs = SVector::<f64, 9>::from_iterator((0..9).map(|n| -2.0 * q[(n % 3, n / 3)]));
    let x = k.lu().solve(&rhs)?;
    let p = Matrix3::from_fn(|r, c| x[c * 3 + r]);
    Some((p + p.transpose()) * 0.5)
}

/// Smallest eigenvalue of a symmetric 3×3 matrix.
pub fn min_eigenvalue(m: &Matrix3<f64>) -> f64 {
    m.symmetric_eigen().eigenvalues.min()
}

/// Outcome of the gain check of Theorem 2 for one gain set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GainCheck {
    /// P_x solving (50) with equality under the −2Q convention.
    pub p_x: Matrix3<f64>,
    /// Smallest eigenvalue of P_x (must be > 0).
    pub p_min_eig: f64,
    /// Smallest eigenvalue of Q_x − diag(F_max²/(m²k_z1)·p23x², 0, 0), condition (51).
    pub lmi51_min_eig: f64,
}

impl GainCheck {
    /// The lower-right 2×2 block P_3x of P_x (53).
    pub fn p3x(&self) -> [[f64; 2]; 2] {
        [[self.p_x[(1, 1)], self.p_x[(1, 2)]], [self.p_x[(2, 1)], self.p_x[(2, 2)]]]
    }
}

/// Why a gain set fails the check.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum GainError {
    /// A_x (52) has an eigenvalue with non-negative real part.
    #[error("A_x (52) is not Hurwitz: needs kp, ki, kd > 0 and kp·kd > ki")]
    NotHurwitz,
    /// The Lyapunov equation could not be solved or gave a P that is not positive definite.
    #[error("the Lyapunov equation (50) has no positive definite solution for this Q_x (min eig of P = {0:.3e})")]
    NoPositiveP(f64),
    /// Condition (51) fails.
    #[error("condition (51) fails: min eig of Q_x − diag(F_max²p23x²/(m²k_z1), 0, 0) = {0:.4e} ≤ 0")]
    Lmi51(f64),
}

/// Checks Theorem 2 for gains (kp, ki, kd), k_z1 and Q_x with mass `m` and `f_max` (N).
///
/// (51) is checked as printed, with Q_x. Under the −2Q convention of the printed pairs,
/// V̇_x = −2eᵀQ_x e, so the exact Schur condition would be on 2Q_x: checking Q_x is the
/// stricter (conservative) reading, and the one that reproduces PAPER-NOTES' margins.
pub fn check_gains(
    kp: f64,
    ki: f64,
    kd: f64,
    kz1: f64,
    q_x: &Matrix3<f64>,
    m: f64,
    f_max: f64,
) -> Result<GainCheck, GainError> {
    if !is_hurwitz(kp, ki, kd) {
        return Err(GainError::NotHurwitz);
    }
    let a = closed_loop_matrix(kp, ki, kd);
    let p = solve_lyapunov(&a, q_x).ok_or(GainError::NoPositiveP(f64::NAN))?;
    let p_min = min_eigenvalue(&p);
    if p_min.is_nan() || p_min <= 0.0 {
        return Err(GainError::NoPositiveP(p_min));
    }
    let p23 = p[(0, 2)];
    let mut q51 = *q_x;
    q51[(0, 0)] -= f_max * f_max / (m * m * kz1) * p23 * p23;
    let lmi = min_eigenvalue(&q51);
    if lmi.is_nan() || lmi <= 0.0 {
        return Err(GainError::Lmi51(lmi));
    }
    Ok(GainCheck { p_x: p, p_min_eig: p_min, lmi51_min_eig: lmi })
}

/// A 3×3 array as a nalgebra matrix (row-major input).
pub fn mat3(a: &[[f64; 3]; 3]) -> Matrix3<f64> {
    Matrix3::from_fn(|r, c| a[r][c])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::paper::*;

    fn max_abs(m: &Matrix3<f64>) -> f64 {
        m.iter().fold(0.0, |a, v| a.max(v.abs()))
    }

    /// Relative error of `got` against `printed`, in units of printed's largest element.
    fn rel_err(got: &Matrix3<f64>, printed: &[[f64; 3]; 3]) -> f64 {
        let p = mat3(printed);
        max_abs(&(got - p)) / max_abs(&p)
    }

    #[test]
    fn solver_gives_back_the_printed_p_x_of_ibc_137() {
        let p = solve_lyapunov(&closed_loop_matrix(24.0, 18.0, 9.5), &mat3(&Q_X_137)).unwrap();
        let e = rel_err(&p, &P_X_137);
        assert!(e < 5e-4, "P_x (137) off by {e:.2e} of its largest element: {p}");
    }

    #[test]
    fn solver_gives_back_the_printed_p_x_of_aibc_139() {
        let p = solve_lyapunov(&closed_loop_matrix(242.0, 720.0, 27.0), &mat3(&Q_X_139)).unwrap();
        let e = rel_err(&p, &P_X_139);
        assert!(e < 5e-4, "P_x (139) off by {e:.2e}: {p}");
    }

    #[test]
    fn solver_gives_back_the_printed_p_theta_135_to_its_rougher_print() {
        let p = solve_lyapunov(&closed_loop_matrix(36.0, 42.0, 10.5), &mat3(&Q_THETA_135)).unwrap();
        let e = rel_err(&p, &P_THETA_135);
        assert!(e < 0.02, "P_θ (135) off by {e:.2e}: {p}");
    }

    #[test]
    fn the_minus_q_convention_would_give_half_of_the_print() {
        // Documents why the solver uses −2Q: with −Q the answer is P/2, 50 % off.
        let a = closed_loop_matrix(24.0, 18.0, 9.5);
        let half_q = mat3(&Q_X_137) * 0.5;
        let p_half = solve_lyapunov(&a, &half_q).unwrap();
        assert!(rel_err(&p_half, &P_X_137) > 0.4);
    }

    #[test]
    fn residual_is_zero() {
        let a = closed_loop_matrix(242.0, 720.0, 27.0);
        let q = mat3(&Q_X_139);
        let p = solve_lyapunov(&a, &q).unwrap();
        let r = p * a + a.transpose() * p + q * 2.0;
        assert!(max_abs(&r) < 1e-9, "{r}");
    }

    #[test]
    fn lmi51_margins_match_the_paper_notes() {
        let f_max = 3.0 * 0.6 * 9.8;
        let ibc = check_gains(24.0, 18.0, 9.5, 10.0, &mat3(&Q_X_137), 0.6, f_max).unwrap();
        assert!(ibc.lmi51_min_eig > 0.0 && ibc.lmi51_min_eig < 0.02, "{}", ibc.lmi51_min_eig);
        let aibc = check_gains(242.0, 720.0, 27.0, 10.0, &mat3(&Q_X_139), 0.6, f_max).unwrap();
        assert!(aibc.lmi51_min_eig > 0.05, "{}", aibc.lmi51_min_eig);
        // Poles of A_x with the AIBC gains are −8, −9, −10 (PAPER-NOTES).
        let mut ev: Vec<f64> =
            closed_loop_matrix(242.0, 720.0, 27.0).complex_eigenvalues().iter().map(|c| c.re).collect();
        ev.sort_by(f64::total_cmp);
        assert!((ev[0] + 10.0).abs() < 1e-6 && (ev[1] + 9.0).abs() < 1e-6 && (ev[2] + 8.0).abs() < 1e-6);
    }

    #[test]
    fn non_hurwitz_gains_are_refused() {
        let f_max = 17.64;
        let q = mat3(&Q_X_139);
        assert_eq!(check_gains(1.0, 50.0, 1.0, 10.0, &q, 0.6, f_max), Err(GainError::NotHurwitz));
        assert_eq!(check_gains(-1.0, 1.0, 1.0, 10.0, &q, 0.6, f_max), Err(GainError::NotHurwitz));
        assert!(matches!(check_gains(24.0, 18.0, 9.5, 0.01, &q, 0.6, f_max), Err(GainError::Lmi51(_))));
    }
}
