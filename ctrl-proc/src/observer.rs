//! Beyond the paper: a discrete Kalman filter that gives the control laws a state estimate
//! instead of the raw noisy sample (`controller.observer = "kalman"`).
//!
//! The paper feeds measured states straight into gains of 242 and more; with its sensor noise
//! (σ² = 1e-3 on x, ẋ, z, ż, 1e-5 on θ, θ̇, a fresh draw per tick) that noise is what limits
//! the AIBC's x-RMSE. The paper declines an observer for its "realization complexities"
//! (Section 1); this is the smallest one that uses what the controller already knows: the
//! model (9)–(11) and its own command.
//!
//! # Model (derived here, the discretisation proved in the tests)
//!
//! Each axis q ∈ {x, z, θ} is a double integrator driven by a known input a_q and an unknown
//! one d_q, the disturbance (8) over m (or J), modelled as a random walk:
//!
//! ```text
//!   ṗ = v,   v̇ = a + d,   ḋ = w,   E[w(t)w(τ)] = q δ(t − τ)
//!   a_x = F sin θ / m  (9),   a_z = F cos θ / m − g  (10),   a_θ = M / J  (11)
//! ```
//!
//! With ξ = [p, v, d], A_c = [[0,1,0],[0,0,1],[0,0,0]] is nilpotent (A_c³ = 0), so over one
//! tick h with a held (the rotor speeds are held, ZOH):
//!
//! ```text
//!   A = e^{A_c h} = [[1, h, h²/2], [0, 1, h], [0, 0, 1]]
//!   B = ∫₀ʰ e^{A_c τ} [0,1,0]ᵀ dτ = [h²/2, h, 0]ᵀ
//!   Q = q ∫₀ʰ e^{A_c τ} g gᵀ e^{A_cᵀ τ} dτ,  e^{A_c τ} g = [τ²/2, τ, 1]ᵀ
//!     = q [[h⁵/20, h⁴/8, h³/6], [h⁴/8, h³/3, h²/2], [h³/6, h²/2, h]]
//! ```
//!
//! The sample measures p and v of every axis, y = H ξ + n, H = [I₂ 0], R = diag(σ², σ²) with
//! the configured variances (`noise.var_translation`, `noise.var_attitude`).
//!
//! # Deviations, named
//! - **Three filters in cascade, not one 6-state EKF.** The θ filter runs on its own (M is
//!   known); x and z take sin θ, cos θ at the mid-tick angle of the θ filter's posterior as if
//!   known. Its error (σ ≈ 1e-3 rad in steady state) puts ≈ 0.01 m/s² into a_x, below what the
//!   random walk of d admits per second, and the cross-covariances it ignores are of that size.
//! - **The input is the wrench of the controller's own rotor command** by (2), i.e. after its
//!   allocation and saturation: what the plant applies unless it held an older command or is in
//!   failsafe; then d absorbs the difference and the measurements pull the estimate back.
//! - **Drag is left to d** (C_d·v/m ≈ 2e-3 m/s² at 1 m/s).
//! - **q from the two disturbance bounds the paper states** (Section 4: max|f_x| = 0.2243 N,
//!   max|ḟ_x| = 0.3321 N/s, …; `controller.kalman`): with D = max|f|/m and ρ = max|ḟ|/m (over J
//!   for θ), a disturbance at its largest rate crosses its range in T_q = D/ρ (0.68 s for x,
//!   0.89 s for z, 0.88 s for θ). The random walk is given the spread of that drift over T_q,
//!   √(q T_q) = ρ T_q, so q = ρ² T_q = ρ·D. (The rule of Bar-Shalom, Li & Kirubarajan,
//!   *Estimation with Applications to Tracking and Navigation*, 2001, for the Wiener-process
//!   acceleration model takes the drift over one sample, T_q = h; for a disturbance that
//!   drifts for seconds that model lags it and biases the estimate: measured over the ten
//!   seeds with `f_max` set to max|ḟ|·h, i.e. T_q = h, the AIBC's x-RMSE is 0.0041 m, against
//!   0.0019 m with the paper's bounds; docs/paper.md has the sweep.)
//! - **The filter is the full discrete Kalman filter** (time-varying P, Joseph form) from
//!   P₀ = diag(σ², σ², (max|f|/m)²) at the first sample; P converges to the steady state of the
//!   Riccati equation within a second. A non-finite sample is not used (the prediction stands).
//!
//! Everything lives on the stack (nalgebra's fixed-size matrices): a tick allocates nothing.

use common::config::Config;
use common::{State, Wrench};
use nalgebra::{Matrix2, Matrix2x3, Matrix3, Matrix3x2, Vector2, Vector3};

/// The transition matrix A = e^{A_c h} and input vector B of one axis over one tick `h` (s).
pub fn discrete_model(h: f64) -> (Matrix3<f64>, Vector3<f64>) {
    let a = Matrix3::new(1.0, h, 0.5 * h * h, 0.0, 1.0, h, 0.0, 0.0, 1.0);
    let b = Vector3::new(0.5 * h * h, h, 0.0);
    (a, b)
}

/// The discrete process noise Q of one tick `h` (s) for a random walk of d with intensity `q`.
pub fn process_noise(h: f64, q: f64) -> Matrix3<f64> {
    let (h2, h3) = (h * h, h * h * h);
    let (h4, h5) = (h3 * h, h3 * h2);
    q * Matrix3::new(h5 / 20.0, h4 / 8.0, h3 / 6.0, h4 / 8.0, h3 / 3.0, h2 / 2.0, h3 / 6.0, h2 / 2.0, h)
}

/// H = [I₂ 0]: the sample measures p and v.
#[inline]
fn h_matrix() -> Matrix2x3<f64> {
    Matrix2x3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0)
}

/// The Kalman filter of one axis: state [p, v, d] and its covariance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisFilter {
    a: Matrix3<f64>,
    b: Vector3<f64>,
    q: Matrix3<f64>,
    r: Matrix2<f64>,
    x: Vector3<f64>,
    p: Matrix3<f64>,
}

impl AxisFilter {
    /// A filter at tick `h` with random-walk intensity `q`, measurement variance `var` on p and
    /// v, and initial disturbance variance `var_d0`; its state is set by [`AxisFilter::start`].
    pub fn new(h: f64, q: f64, var: f64, var_d0: f64) -> Self {
        let (a, b) = discrete_model(h);
        Self {
            a,
            b,
            q: process_noise(h, q),
            r: Matrix2::new(var, 0.0, 0.0, var),
            x: Vector3::zeros(),
            p: Matrix3::from_diagonal(&Vector3::new(var, var, var_d0)),
        }
    }

    /// Starts at a measured p, v with d = 0; P stays P₀.
    pub fn start(&mut self, p: f64, v: f64) {
        self.x = Vector3::new(p, v, 0.0);
    }

    /// Time update over one tick with the known input `u` held: x⁻ = A x + B u, P⁻ = A P Aᵀ + Q.
    #[inline]
    pub fn predict(&mut self, u: f64) {
        self.x = self.a * self.x + self.b * u;
        self.p = self.a * self.p * self.a.transpose() + self.q;
    }

    /// Measurement update with p, v measured: K = P Hᵀ (H P Hᵀ + R)⁻¹, Joseph form for P.
    #[inline]
    pub fn correct(&mut self, p: f64, v: f64) {
        if !(p.is_finite() && v.is_finite()) {
            return; // a non-finite sample carries no information; the prediction stands
        }
        let pht: Matrix3x2<f64> = self.p.fixed_view::<3, 2>(0, 0).into_owned(); // P Hᵀ
        let s = pht.fixed_view::<2, 2>(0, 0) + self.r; // H P Hᵀ + R
                                                       // S is positive definite (R is, by validation, and P is a covariance): the inverse exists.
        let Some(s_inv) = s.try_inverse() else { return };
        let k = pht * s_inv;
        let innovation = Vector2::new(p - self.x[0], v - self.x[1]);
        self.x += k * innovation;
        let i_kh = Matrix3::identity() - k * h_matrix();
        self.p = i_kh * self.p * i_kh.transpose() + k * self.r * k.transpose();
    }

    /// The estimate [p, v, d].
    pub fn state(&self) -> Vector3<f64> {
        self.x
    }

    /// The covariance of the estimate.
    pub fn covariance(&self) -> Matrix3<f64> {
        self.p
    }

    /// The current Kalman gain K = P⁻ Hᵀ (H P⁻ Hᵀ + R)⁻¹ for a prior covariance `p_prior`.
    pub fn gain(&self, p_prior: &Matrix3<f64>) -> Option<Matrix3x2<f64>> {
        let pht: Matrix3x2<f64> = p_prior.fixed_view::<3, 2>(0, 0).into_owned();
        let s = pht.fixed_view::<2, 2>(0, 0) + self.r;
        s.try_inverse().map(|s_inv| pht * s_inv)
    }

    /// A, B, Q, R of this filter.
    pub fn model(&self) -> (Matrix3<f64>, Vector3<f64>, Matrix3<f64>, Matrix2<f64>) {
        (self.a, self.b, self.q, self.r)
    }
}

/// The observer: one [`AxisFilter`] per axis and the input of the last command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kalman {
    x: AxisFilter,
    z: AxisFilter,
    theta: AxisFilter,
    m: f64,
    j: f64,
    g: f64,
    h: f64,
    input: Wrench,
    started: bool,
}

impl Kalman {
    /// The observer of a validated config: R from `noise`, q and P₀ from `controller.kalman`.
    pub fn new(cfg: &Config) -> Self {
        let (p, k, n, h) = (&cfg.plant, &cfg.controller.kalman, &cfg.noise, cfg.sim.h);
        let axis = |scale: f64, i: usize, var: f64| {
            let rate = k.f_rate_max[i] / scale; // ρ = max|ḟ|/m (or /J)
            let range = k.f_max[i] / scale; // D = max|f|/m
                                            // √(q T_q) = ρ T_q with T_q = D/ρ: q = ρ D.
            AxisFilter::new(h, rate * range, var, range * range)
        };
        Self {
            x: axis(p.m, 0, n.var_translation),
            z: axis(p.m, 1, n.var_translation),
            theta: axis(p.j, 2, n.var_attitude),
            m: p.m,
            j: p.j,
            g: p.g,
            h,
            input: Wrench { f: p.m * p.g, m: 0.0 },
            started: false,
        }
    }

    /// Predicts over the last tick with the last command's wrench, corrects with sample `y`, and
    /// returns the estimate (the state the law flies on).
    #[inline]
    pub fn estimate(&mut self, y: &State) -> State {
        if self.started {
            let (th, w, h) = (self.theta.x, self.input, self.h);
            // θ at mid-tick by the θ filter's own model: the x and z inputs over the tick.
            let mid = th[0] + 0.5 * h * th[1] + 0.125 * h * h * (w.m / self.j + th[2]);
            let (s, c) = mid.sin_cos();
            self.x.predict(w.f * s / self.m); // (9)
            self.z.predict(w.f * c / self.m - self.g); // (10)
            self.theta.predict(w.m / self.j); // (11)
        } else {
            self.x.start(y.x, y.xdot);
            self.z.start(y.z, y.zdot);
            self.theta.start(y.theta, y.thetadot);
            self.started = true;
        }
        self.x.correct(y.x, y.xdot);
        self.z.correct(y.z, y.zdot);
        self.theta.correct(y.theta, y.thetadot);
        self.state()
    }

    /// Records the wrench the command of this tick applies (by (2) from its rotor speeds), the
    /// input of the next prediction.
    #[inline]
    pub fn actuated(&mut self, w: Wrench) {
        self.input = w;
    }

    /// The current estimate of the state.
    pub fn state(&self) -> State {
        let (x, z, t) = (self.x.x, self.z.x, self.theta.x);
        State { x: x[0], z: z[0], theta: t[0], xdot: x[1], zdot: z[1], thetadot: t[1] }
    }

    /// The estimated disturbances [d_x/m (m/s²), d_z/m (m/s²), d_θ/J (rad/s²)].
    pub fn disturbance(&self) -> [f64; 3] {
        [self.x.x[2], self.z.x[2], self.theta.x[2]]
    }

    /// The three axis filters (x, z, θ).
    pub fn axes(&self) -> [&AxisFilter; 3] {
        [&self.x, &self.z, &self.theta]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::SMatrix;

    /// A_c, B_c and the noise input g of the continuous model.
    fn continuous() -> (Matrix3<f64>, Vector3<f64>, Vector3<f64>) {
        (Matrix3::new(0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0), Vector3::new(0.0, 1.0, 0.0), Vector3::z())
    }

    fn max_abs<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> f64 {
        m.iter().fold(0.0f64, |a, v| a.max(v.abs()))
    }

    /// The discrete A, B against integrating the continuous model with the input held over
    /// one tick (RK4 in 1000 sub-steps) from arbitrary states and inputs.
    #[test]
    fn discrete_model_equals_the_integrated_continuous_one() {
        let (ac, bc, _) = continuous();
        for h in [1e-3, 0.01, 0.1] {
            let (a, b) = discrete_model(h);
            for (x0, u) in [(Vector3::new(0.3, -1.2, 0.7), 2.5), (Vector3::new(-4.0, 0.5, -9.0), -0.3)] {
                let f = |x: &Vector3<f64>| ac * x + bc * u;
                let n = 1000;
                let dt = h / n as f64;
                let mut x = x0;
                for _ in 0..n {
                    let k1 = f(&x);
                    let k2 = f(&(x + k1 * (dt / 2.0)));
                    let k3 = f(&(x + k2 * (dt / 2.0)));
                    let k4 = f(&(x + k3 * dt));
                    x += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (dt / 6.0);
                }
                let d = a * x0 + b * u - x;
                assert!(max_abs(&d) < 1e-12 * (1.0 + max_abs(&x)), "h = {h}: {d}");
            }
        }
    }

    /// Q against Van Loan's method (C. F. Van Loan, "Computing integrals involving the matrix
    /// exponential", IEEE TAC 23(3), 1978): exp([[−A_c, g q gᵀ], [0, A_cᵀ]] h) = [[·, F₁₂],
    /// [0, F₂₂]] gives A = F₂₂ᵀ and Q = F₂₂ᵀ F₁₂, by nalgebra's general matrix exponential.
    #[test]
    fn process_noise_equals_van_loans_integral() {
        let (ac, _, g) = continuous();
        let q = 0.37;
        for h in [1e-3, 0.05, 0.5] {
            let mut m = SMatrix::<f64, 6, 6>::zeros();
            m.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-ac * h));
            m.fixed_view_mut::<3, 3>(0, 3).copy_from(&(g * g.transpose() * (q * h)));
            m.fixed_view_mut::<3, 3>(3, 3).copy_from(&(ac.transpose() * h));
            let e = m.exp();
            let f12: Matrix3<f64> = e.fixed_view::<3, 3>(0, 3).into_owned();
            let f22: Matrix3<f64> = e.fixed_view::<3, 3>(3, 3).into_owned();
            let (a, _) = discrete_model(h);
            let qd = process_noise(h, q);
            let van_loan = f22.transpose() * f12;
            assert!(max_abs(&(f22.transpose() - a)) < 1e-12, "A at h = {h}");
            assert!(
                max_abs(&(van_loan - qd)) < 1e-12 * max_abs(&qd).max(1e-300) + 1e-18,
                "Q at h = {h}: {van_loan} vs {qd}"
            );
            assert!(max_abs(&(van_loan - qd)) / max_abs(&qd) < 1e-9, "Q at h = {h}");
        }
    }

    /// Run long enough, P reaches the fixed point of the Riccati recursion, and the steady
    /// gain lies strictly inside (0, 1) on the measured components.
    #[test]
    fn covariance_converges_to_the_riccati_fixed_point() {
        let cfg = Config::default();
        let mut kf = Kalman::new(&cfg);
        let y = State::default();
        for _ in 0..20_000 {
            kf.estimate(&y);
            kf.actuated(Wrench { f: cfg.plant.m * cfg.plant.g, m: 0.0 });
        }
        for f in kf.axes() {
            let (a, _, q, r) = f.model();
            let p = f.covariance();
            // One more predict and correct from P must give P back (the DARE in filter form).
            let prior = a * p * a.transpose() + q;
            let k = f.gain(&prior).unwrap();
            let i_kh = Matrix3::identity() - k * h_matrix();
            let next = i_kh * prior * i_kh.transpose() + k * r * k.transpose();
            assert!(max_abs(&(next - p)) < 1e-9 * max_abs(&p), "{p} vs {next}");
            assert!(k[(0, 0)] > 0.0 && k[(0, 0)] < 1.0 && k[(1, 1)] > 0.0 && k[(1, 1)] < 1.0, "{k}");
            // The estimate is tighter than one measurement on p and v.
            assert!(p[(0, 0)] < r[(0, 0)] && p[(1, 1)] < r[(1, 1)], "{p}");
        }
    }

    /// With no disturbance and no noise, a flight of known inputs is followed exactly: the
    /// model and its discretisation are the plant's own.
    #[test]
    fn known_inputs_and_exact_samples_are_followed() {
        let mut cfg = Config::default();
        cfg.noise.enabled = false;
        let mut kf = Kalman::new(&cfg);
        let (m, j, g, h) = (cfg.plant.m, cfg.plant.j, cfg.plant.g, cfg.sim.h);
        // Pure θ axis: θ̈ = M/J with M held per tick, integrated exactly (quadratic in t).
        let mut s = State::default();
        for k in 0..3000 {
            let est = kf.estimate(&s);
            assert!((est.theta - s.theta).abs() < 1e-9 && (est.thetadot - s.thetadot).abs() < 1e-7, "tick {k}");
            let mt = 1e-3 * ((k as f64) * 0.01).sin();
            // Hold θ at 0 in x/z: F vertical, exactly mg + something: ż grows linearly.
            let f = m * g + 0.1;
            kf.actuated(Wrench { f, m: mt });
            let tdd = mt / j;
            s.theta += s.thetadot * h + 0.5 * tdd * h * h;
            s.thetadot += tdd * h;
            let (sn, c) = s.theta.sin_cos();
            let (xdd, zdd) = (f * sn / m, f * c / m - g);
            s.x += s.xdot * h + 0.5 * xdd * h * h;
            s.z += s.zdot * h + 0.5 * zdd * h * h;
            s.xdot += xdd * h;
            s.zdot += zdd * h;
        }
        let d = kf.disturbance();
        assert!(d.iter().all(|v| v.abs() < 1e-3), "no disturbance seen: {d:?}");
    }
}
