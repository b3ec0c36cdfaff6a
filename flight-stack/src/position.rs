//! The companion computer's position loop: from the reference in each Sample to the sticks of
//! Betaflight's ANGLE mode (roll and pitch angles, throttle, yaw rate), as a companion computer
//! sends them over MSP (`MSP_SET_RAW_RC` with MSP OVERRIDE on those four channels).
//!
//! Per axis, the wanted acceleration is the reference's plus a PID on the position error:
//! a = r̈ + k_p·e + k_d·ė + k_i·∫e (`[position_loop]`). The integral takes out a steady force (a
//! wind, a weak rotor) that a PD leaves as an offset; it is bounded by `integral_limit` and not
//! run while the tilt or the thrust is at its limit, nor near the ground (anti-windup). The errors
//! are taken on the mean of the readings since the last update (`average_readings`: the loop runs
//! every 10th tick, and the mean of 10 readings has a tenth of the noise's variance). Not the
//! paper's law: the paper flies the rotors itself. The thrust is m·(g + a_z) over the
//! tilt's cosine; the roll and pitch angles tilt the thrust toward (a_x, a_y) in the heading
//! frame; yaw is a rate, ψ̇_d + k_ψ·e_ψ. Betaflight turns a stick deflection x into a rate by its
//! ACTUAL rates (`rc.c`, `applyActualRates`, expo 0 by default): r(x) = c·x + (m − c)·|x|·x °/s with
//! the centre sensitivity c = 70 °/s and the top rate m = 670 °/s; the yaw stick is that rate, and
//! ANGLE mode's angle target is `angle_limit`·r(x)/m (`pid.c`), 60° at full deflection. So the sticks
//! are the inverse of r. The throttle stick maps linearly onto the motor range above idle:
//! motor = 1055 + 945·(rc − 1050)/950 µs (PWM, `motor_idle` 5.5 %).

use common::quad::QuadParams;
use common::wire::{QuadReference, QuadState};

/// Gains of the position loop: `[position_loop]` of the config.
pub type PositionGains = common::config::PositionLoopConfig;

/// Betaflight's stick maps (its defaults).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StickMap {
    /// ANGLE mode's `angle_limit` (rad): a full deflection.
    pub angle_limit: f64,
    /// ACTUAL rates' centre sensitivity c (rad/s per unit deflection at the centre).
    pub center_rate: f64,
    /// ACTUAL rates' top rate m (rad/s at full deflection).
    pub max_rate: f64,
    /// The largest tilt the loop asks (rad).
    pub max_tilt: f64,
    /// The largest yaw rate the loop asks (rad/s).
    pub max_yaw_rate: f64,
}

impl Default for StickMap {
    fn default() -> Self {
        Self {
            angle_limit: 60f64.to_radians(),
            center_rate: 70f64.to_radians(),
            max_rate: 670f64.to_radians(),
            max_tilt: 30f64.to_radians(),
            max_yaw_rate: 90f64.to_radians(),
        }
    }
}

impl StickMap {
    /// Betaflight's rate for a deflection x in [−1, 1]: c·x + (m − c)·|x|·x.
    pub fn rate(&self, x: f64) -> f64 {
        let k = (self.max_rate - self.center_rate).max(0.0);
        self.center_rate * x + k * x.abs() * x
    }

    /// The deflection whose rate is `r` (the inverse of [`Self::rate`], within [−1, 1]).
    pub fn deflection_for_rate(&self, r: f64) -> f64 {
        let (c, k) = (self.center_rate, (self.max_rate - self.center_rate).max(0.0));
        let a = r.abs().min(self.max_rate);
        let x = if k == 0.0 { a / c } else { (-c + (c * c + 4.0 * k * a).sqrt()) / (2.0 * k) };
        x.min(1.0).copysign(r)
    }

    /// The deflection of ANGLE mode's angle target `angle` (rad).
    pub fn deflection_for_angle(&self, angle: f64) -> f64 {
        self.deflection_for_rate(angle / self.angle_limit * self.max_rate)
    }
}

/// The four sticks (µs), in Betaflight's raw order AETR: roll, pitch, throttle, yaw.
pub type Sticks = [u16; 4];

/// Below this reading of z (m) the quad is on the ground or nearly: the integrals hold.
pub const GROUND_BAND: f64 = 0.1;

/// The sticks of a level quad at zero throttle.
pub const IDLE_STICKS: Sticks = [1500, 1500, 1000, 1500];

/// What the loop last asked of Betaflight, in quadstep's terms (before the stick maps).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Setpoint {
    /// Roll angle (rad, right wing down positive, as Betaflight's; about quadstep's body x the
    /// same sign: FRD and FLU share x).
    pub roll: f64,
    /// Pitch angle (rad, nose down positive, as Betaflight's; quadstep's pitch about its body y
    /// (left) has the same sign: nose down is positive about a left-pointing axis).
    pub pitch: f64,
    /// Yaw rate (rad/s, quadstep's: counter-clockwise seen from above).
    pub yaw_rate: f64,
    /// Thrust (N).
    pub thrust: f64,
}

/// The position loop's state.
#[derive(Debug, Clone)]
pub struct PositionLoop {
    gains: PositionGains,
    map: StickMap,
    quad: QuadParams,
    integral: [f64; 3],
    /// The last update hit the tilt limit (x, y) or the thrust floor (z): no integration.
    limited: [bool; 3],
    /// Sums of the finite position and velocity readings since the last update, and their count.
    sum_p: [f64; 3],
    sum_v: [f64; 3],
    readings: u32,
    last: Setpoint,
    /// The sticks of the last update, kept when a reading is not finite.
    last_sticks: Sticks,
}

impl PositionLoop {
    /// A loop for `quad` with `gains` and Betaflight's `map`.
    pub fn new(quad: QuadParams, gains: PositionGains, map: StickMap) -> Self {
        let map = StickMap { max_tilt: gains.max_tilt_deg.to_radians(), ..map };
        Self {
            gains,
            map,
            quad,
            integral: [0.0; 3],
            limited: [false; 3],
            sum_p: [0.0; 3],
            sum_v: [0.0; 3],
            readings: 0,
            last: Setpoint::default(),
            last_sticks: IDLE_STICKS,
        }
    }

    /// Takes a reading between updates into the mean the next [`Self::update`] uses
    /// (`average_readings`; a reading with a non-finite position or velocity is left out).
    pub fn observe(&mut self, y: &QuadState) {
        if self.gains.average_readings && y.p.iter().chain(&y.v).all(|v| v.is_finite()) {
            for (s, p) in self.sum_p.iter_mut().zip(&y.p) {
                *s += p;
            }
            for (s, v) in self.sum_v.iter_mut().zip(&y.v) {
                *s += v;
            }
            self.readings += 1;
        }
    }

    /// The position and velocity the update flies on: the mean of the readings since the last
    /// update with `y` among them, or `y` alone (averaging off, or no finite reading); then
    /// starts the next mean.
    fn reading(&mut self, y: &QuadState) -> ([f64; 3], [f64; 3]) {
        self.observe(y);
        let out = if self.readings == 0 {
            (y.p, y.v)
        } else {
            let n = f64::from(self.readings);
            (self.sum_p.map(|s| s / n), self.sum_v.map(|s| s / n))
        };
        (self.sum_p, self.sum_v, self.readings) = ([0.0; 3], [0.0; 3], 0);
        out
    }

    /// The integral of the position error per axis (m·s).
    pub fn integral(&self) -> [f64; 3] {
        self.integral
    }

    /// What the last [`Self::update`] asked.
    pub fn last(&self) -> Setpoint {
        self.last
    }

    /// The throttle stick (µs) that makes the four rotors give `thrust` (N) together, through
    /// the calibration `Ω = Ω_min + v·(Ω_max − Ω_min)` of a motor output v in [0, 1].
    pub fn throttle_for(&self, thrust: f64) -> f64 {
        let q = &self.quad;
        let omega = (thrust.max(0.0) / (4.0 * q.c_t)).sqrt();
        let v = ((omega - q.omega_min) / (q.omega_max - q.omega_min)).clamp(0.0, 1.0);
        let motor_us = 1000.0 + 1000.0 * v;
        1050.0 + (motor_us - 1055.0) * 950.0 / 945.0
    }

    /// One step of `dt` seconds on the reading `y` (with those [`Self::observe`] took since the
    /// last step, when averaging) against the reference `r`.
    pub fn update(&mut self, y: &QuadState, r: &QuadReference, dt: f64) -> Sticks {
        let (g, m) = (self.quad.g, self.quad.m);
        let (p, v) = self.reading(y);
        if !p.iter().chain(&v).chain(&y.q).all(|x| x.is_finite()) {
            // No reading to fly on (no finite one since the last update): the last sticks again,
            // the integrals untouched.
            return self.last_sticks;
        }
        let k = &self.gains;
        let e = [0, 1, 2].map(|a| r.p[a].p - p[a]);
        let de = [0, 1, 2].map(|a| r.p[a].d1 - v[a]);
        // Near the ground the quad rests on it (or is about to): nothing to integrate.
        let airborne = p[2] > GROUND_BAND;
        for ((i, &limited), e) in self.integral.iter_mut().zip(&self.limited).zip(&e) {
            if airborne && !limited {
                *i = (*i + e * dt).clamp(-k.integral_limit, k.integral_limit);
            }
        }
        let ki = [k.ki_xy, k.ki_xy, k.ki_z];
        let kp = [k.kp_xy, k.kp_xy, k.kp_z];
        let kd = [k.kd_xy, k.kd_xy, k.kd_z];
        let [ax, ay, az] = [0, 1, 2].map(|a| r.p[a].d2 + kp[a] * e[a] + kd[a] * de[a] + ki[a] * self.integral[a]);
        let [_, _, psi] = y.euler();
        let (s, c) = psi.sin_cos();
        let (a_fwd, a_left) = (c * ax + s * ay, -s * ax + c * ay);
        let floor = 0.2 * g;
        let up = (g + az).max(floor);
        let lim = self.map.max_tilt;
        // Pitch nose down (Betaflight's positive) to speed up forward; roll right (positive) to
        // speed up to the right, i.e. against a_left.
        let pitch_free = a_fwd.atan2(up);
        let pitch = pitch_free.clamp(-lim, lim);
        let roll_free = (-a_left * pitch.cos()).atan2(up);
        let roll = roll_free.clamp(-lim, lim);
        // Either tilt at its limit stops both horizontal integrals: the heading frame mixes them.
        let tilted = pitch_free.abs() > lim || roll_free.abs() > lim;
        let tilt_cos = (1.0 - 2.0 * (y.q[1] * y.q[1] + y.q[2] * y.q[2])).max(0.5);
        let thrust = m * up / tilt_cos;
        // z stops integrating at the thrust floor and at the rotors' top speed (the throttle stick
        // at its end).
        let top = 4.0 * self.quad.c_t * self.quad.omega_max * self.quad.omega_max;
        self.limited = [tilted, tilted, g + az < floor || thrust >= top];
        let pi = std::f64::consts::PI;
        let e_psi = (r.psi.p - psi + pi).rem_euclid(2.0 * pi) - pi;
        // quadstep's ψ turns counter-clockwise seen from above; Betaflight's yaw stick right turns clockwise.
        let yaw_rate = -(r.psi.d1 + k.kp_psi * e_psi);
        let lim_yaw = self.map.max_yaw_rate;
        self.last = Setpoint { roll, pitch, yaw_rate: -yaw_rate.clamp(-lim_yaw, lim_yaw), thrust };
        let stick = |d: f64| (1500.0 + 500.0 * d.clamp(-1.0, 1.0)).round() as u16;
        self.last_sticks = [
            stick(self.map.deflection_for_angle(roll)),
            stick(self.map.deflection_for_angle(pitch)),
            self.throttle_for(thrust).clamp(1000.0, 2000.0).round() as u16,
            stick(self.map.deflection_for_rate(yaw_rate.clamp(-lim_yaw, lim_yaw))),
        ];
        self.last_sticks
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::wire::Reference1;

    fn at(p: [f64; 3]) -> QuadReference {
        let r = |v: f64| Reference1 { p: v, ..Default::default() };
        QuadReference { p: [r(p[0]), r(p[1]), r(p[2])], psi: r(0.0) }
    }

    #[test]
    fn the_sticks_invert_betaflights_actual_rates() {
        let m = StickMap::default();
        // rc.c's applyActualRates at expo 0: 70·x + 600·|x|·x °/s; half a stick is 185 °/s.
        assert!((m.rate(0.5).to_degrees() - 185.0).abs() < 1e-9);
        assert!((m.rate(-1.0).to_degrees() + 670.0).abs() < 1e-9);
        for r in [-600.0_f64, -90.0, -3.0, 0.0, 0.5, 26.0, 185.0, 669.0] {
            let x = m.deflection_for_rate(r.to_radians());
            assert!((m.rate(x).to_degrees() - r).abs() < 1e-9, "{r} °/s: x = {x}");
        }
        // ANGLE mode's target for that deflection: angle_limit · r(x) / m.
        let x = m.deflection_for_angle(3f64.to_radians());
        let target = 60.0 * m.rate(x) / m.max_rate;
        assert!((target - 3.0).abs() < 1e-9, "{target}");
    }

    #[test]
    fn on_the_point_it_asks_level_sticks_and_the_hover_throttle() {
        let q = QuadParams::default();
        let mut l = PositionLoop::new(q, PositionGains::default(), StickMap::default());
        let y = QuadState { p: [0.0, 0.0, 1.0], ..QuadState::default() };
        let s = l.update(&y, &at([0.0, 0.0, 1.0]), 0.01);
        assert_eq!([s[0], s[1], s[3]], [1500, 1500, 1500]);
        // The hover throttle gives m·g through the calibration: Ω_hover = sqrt(m g / 4 C_T).
        let omega = (q.m * q.g / (4.0 * q.c_t)).sqrt();
        let v = (omega - q.omega_min) / (q.omega_max - q.omega_min);
        let rc = 1050.0 + (1000.0 * v - 55.0) * 950.0 / 945.0;
        assert_eq!(s[2], rc.round() as u16);
    }

    #[test]
    fn a_point_ahead_pitches_nose_down_one_to_the_left_rolls_left_and_one_above_adds_throttle() {
        let mut l = PositionLoop::new(QuadParams::default(), PositionGains::default(), StickMap::default());
        let y = QuadState { p: [0.0, 0.0, 1.0], ..QuadState::default() };
        let hover = l.clone().update(&y, &at([0.0, 0.0, 1.0]), 0.01);
        let ahead = l.clone().update(&y, &at([1.0, 0.0, 1.0]), 0.01);
        assert!(ahead[1] > 1500 && ahead[0] == 1500, "{ahead:?}");
        let left = l.clone().update(&y, &at([0.0, 1.0, 1.0]), 0.01);
        assert!(left[0] < 1500 && left[1] == 1500, "{left:?}");
        let above = l.update(&y, &at([0.0, 0.0, 1.5]), 0.01);
        assert!(above[2] > hover[2], "{above:?} vs {hover:?}");
        // Yawed by 90° (nose along world y), a point along world x lies to the right: roll right.
        let yawed = QuadState { q: [0.5f64.sqrt(), 0.0, 0.0, 0.5f64.sqrt()], ..y };
        let mut l = PositionLoop::new(QuadParams::default(), PositionGains::default(), StickMap::default());
        let s = l.update(&yawed, &at([1.0, 0.0, 1.0]), 0.01);
        assert!(s[0] > 1500, "{s:?}");
        // ψ past its reference (90° against 0: the nose must turn clockwise): yaw stick right.
        assert!(s[3] > 1500, "ψ = 90° over ψ_d = 0: turn clockwise, stick right: {s:?}");
    }

    /// A point mass flown by the loop's own set-points (attitude and thrust as asked, level
    /// attitude read back), under a steady force `d` (m/s²): the position error after 40 s.
    fn offset_under(gains: PositionGains, d: [f64; 3]) -> [f64; 3] {
        let q = QuadParams::default();
        let mut l = PositionLoop::new(q, gains, StickMap::default());
        let target = [0.5, -0.5, 1.0];
        let mut y = QuadState { p: [0.0, 0.0, 1.0], ..QuadState::default() };
        let dt = 0.01;
        for _ in 0..4000 {
            l.update(&y, &at(target), dt);
            let sp = l.last();
            let f = sp.thrust / q.m;
            // Yaw 0: pitch nose down speeds up along x, roll right along −y.
            let acc = [
                f * sp.pitch.sin() + d[0],
                -f * sp.roll.sin() * sp.pitch.cos() + d[1],
                f * sp.roll.cos() * sp.pitch.cos() - q.g + d[2],
            ];
            for ((v, p), acc) in y.v.iter_mut().zip(y.p.iter_mut()).zip(acc) {
                *v += acc * dt;
                *p += *v * dt;
            }
        }
        [0, 1, 2].map(|a| target[a] - y.p[a])
    }

    #[test]
    fn the_integral_takes_out_a_steady_force_that_the_pd_leaves_as_an_offset() {
        let d = [0.6, -0.4, -0.5];
        let pd = PositionGains { ki_xy: 0.0, ki_z: 0.0, ..PositionGains::default() };
        let e = offset_under(pd.clone(), d);
        // The PD's offset is the force over k_p (10 by default): 0.06 m in x, 0.04 in y, 0.05 in z.
        for (a, kp) in [(0, pd.kp_xy), (1, pd.kp_xy), (2, pd.kp_z)] {
            assert!((e[a] + d[a] / kp).abs() < 0.01, "axis {a}: {e:?}");
        }
        let e = offset_under(PositionGains::default(), d);
        assert!(e.iter().all(|v| v.abs() < 0.005), "the PID leaves {e:?}");
    }

    #[test]
    fn the_integral_holds_on_the_ground_and_at_the_tilt_limit() {
        let mut l = PositionLoop::new(QuadParams::default(), PositionGains::default(), StickMap::default());
        let ground = QuadState::default();
        for _ in 0..100 {
            l.update(&ground, &at([0.5, 0.0, 0.05]), 0.01);
        }
        assert_eq!(l.integral(), [0.0; 3], "on the ground");
        // 10 m off: the tilt is at its 30° limit, and x stops integrating after the first step.
        let y = QuadState { p: [0.0, 0.0, 1.0], ..QuadState::default() };
        for _ in 0..100 {
            l.update(&y, &at([10.0, 0.0, 1.0]), 0.01);
        }
        assert!((l.last().pitch.to_degrees() - 30.0).abs() < 1e-9, "{:?}", l.last());
        assert!((l.integral()[0] - 0.1).abs() < 1e-12, "{:?}", l.integral());
        // 4 m below the point: the thrust asked is past the rotors' top, the throttle stick at its
        // end, and z stops integrating after the first step.
        let mut l = PositionLoop::new(QuadParams::default(), PositionGains::default(), StickMap::default());
        for _ in 0..100 {
            l.update(&y, &at([0.0, 0.0, 5.0]), 0.01);
        }
        assert_eq!(l.update(&y, &at([0.0, 0.0, 5.0]), 0.01)[2], 2000, "{:?}", l.last());
        assert!((l.integral()[2] - 0.04).abs() < 1e-12, "{:?}", l.integral());
    }

    /// A reading that is not finite (no finite one since the last update) is not flown on: the
    /// last sticks go again and the integrals stay.
    #[test]
    fn a_reading_that_is_not_finite_keeps_the_last_sticks_and_the_integrals() {
        let mut l = PositionLoop::new(QuadParams::default(), PositionGains::default(), StickMap::default());
        let y = QuadState { p: [0.0, 0.0, 1.0], ..QuadState::default() };
        let r = at([0.2, -0.1, 1.1]);
        let s = l.update(&y, &r, 0.01);
        let held = l.integral();
        let nan = QuadState { p: [f64::NAN, 0.0, 1.0], ..QuadState::default() };
        assert_eq!(l.update(&nan, &r, 0.01), s);
        assert_eq!(l.integral(), held);
        let bad_q = QuadState { q: [f64::NAN, 0.0, 0.0, 0.0], ..y };
        assert_eq!(l.update(&bad_q, &r, 0.01), s);
        assert_eq!(l.integral(), held);
        // Before any update: idle sticks, not a full deflection.
        let mut fresh = PositionLoop::new(QuadParams::default(), PositionGains::default(), StickMap::default());
        assert_eq!(fresh.update(&nan, &r, 0.01), IDLE_STICKS);
    }

    /// The mean of the readings since the last update is what the update flies on; a reading
    /// with a NaN position (a dropout) is left out of it.
    #[test]
    fn an_update_flies_on_the_mean_of_the_readings_since_the_last() {
        let reading = |x: f64, vx: f64| QuadState { p: [x, 0.0, 1.0], v: [vx, 0.0, 0.0], ..QuadState::default() };
        let r = at([0.0, 0.0, 1.0]);
        let mut avg = PositionLoop::new(QuadParams::default(), PositionGains::default(), StickMap::default());
        for i in 0..9 {
            avg.observe(&reading(0.01 * f64::from(i), -0.02 * f64::from(i)));
        }
        avg.observe(&QuadState { p: [f64::NAN, 0.0, 1.0], ..QuadState::default() });
        let s_avg = avg.update(&reading(0.09, -0.18), &r, 0.01);
        // The mean of x = 0, 0.01, ..., 0.09 and vx = 0, -0.02, ..., -0.18; the NaN left out.
        let off = PositionGains { average_readings: false, ..PositionGains::default() };
        let mut one = PositionLoop::new(QuadParams::default(), off.clone(), StickMap::default());
        let s_one = one.update(&reading(0.045, -0.09), &r, 0.01);
        assert_eq!(s_avg, s_one);
        assert!((avg.last().pitch - one.last().pitch).abs() < 1e-12, "{:?} {:?}", avg.last(), one.last());
        assert!(avg.last().pitch < 0.0, "x ahead of the reference: pitch back");
        // The next mean starts afresh: one reading, the update's own.
        let s_avg = avg.update(&reading(0.02, 0.0), &r, 0.01);
        let mut one = PositionLoop::new(QuadParams::default(), off.clone(), StickMap::default());
        one.update(&reading(0.045, -0.09), &r, 0.01);
        assert_eq!(s_avg, one.update(&reading(0.02, 0.0), &r, 0.01));
        // Averaging off: observe takes nothing.
        let mut off_loop = PositionLoop::new(QuadParams::default(), off, StickMap::default());
        off_loop.observe(&reading(5.0, 5.0));
        let mut fresh = PositionLoop::new(QuadParams::default(), off_loop.gains.clone(), StickMap::default());
        assert_eq!(off_loop.update(&reading(0.0, 0.0), &r, 0.01), fresh.update(&reading(0.0, 0.0), &r, 0.01));
    }
}
