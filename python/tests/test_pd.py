"""The PD example against the model of PROTOCOL.md's "Signs and units", without a plant.

The lateral sign is the PD's own (PD.SIGN_X): PROTOCOL.md says m*xddot = -F*sin(theta), the plant
of protocol v2 flies +F*sin(theta). Everything else is as PROTOCOL.md has it: F = C_T*(W1^2 + W2^2),
M = L*C_T*(W1^2 - W2^2), J*thetaddot = M - C_dtheta*thetadot.
"""

import math
import random
import unittest

from quadstep import Sample, Vehicle
from quadstep.examples.pd import PD

SIGN_X = PD.SIGN_X


def vehicle(**kw) -> Vehicle:
    v = Vehicle()
    v.version = 3
    v.kind, v.rotors = 1, 2
    # the plant's defaults as its Vehicle carries them
    v.h = 0.001
    v.m = 0.6
    v.l = 0.25
    v.j = 0.003544
    v.c_t = 1.339e-6
    v.g = 9.8
    v.c_dx = v.c_dz = 0.001
    v.c_dtheta = 0.00012
    v.omega_min = 400.0
    v.omega_max = 3629.601969302399
    v.f_min = v.m * v.g / 2
    v.f_max = 3 * v.m * v.g
    for k, val in kw.items():
        setattr(v, k, val)
    return v


def sample(tick=0, state=(0.0,) * 6, x_ref=(0.0,) * 5, z_ref=(0.0,) * 5) -> Sample:
    s = Sample()
    s.header.version = 3
    s.header.tick = tick
    s.x, s.z, s.theta, s.xdot, s.zdot, s.thetadot = state
    s.x_ref[:] = list(x_ref)
    s.z_ref[:] = list(z_ref)
    return s


def started(v=None) -> PD:
    c = PD()
    c.on_start(v or vehicle())
    return c


def wave(a, w, t):
    """a*sin(w t)^2 = a/2 (1 - cos 2wt) and its first four derivatives: at rest at 0 for t = 0."""
    W = 2 * w
    c, s = math.cos(W * t), math.sin(W * t)
    return (a / 2 * (1 - c), a / 2 * W * s, a / 2 * W**2 * c, -a / 2 * W**3 * s, -a / 2 * W**4 * c)


def fly(ctrl, v, seconds=10.0, noise=False, seed=1):
    """RK4 of the model with the speeds held over each step; returns (rmse_x, rmse_z, speeds seen)."""
    rng = random.Random(seed)
    sd = [math.sqrt(1e-3), math.sqrt(1e-3), math.sqrt(1e-5), math.sqrt(1e-3), math.sqrt(1e-3), math.sqrt(1e-5)]
    state = [0.0] * 6  # x, z, theta, xdot, zdot, thetadot

    def deriv(st, f, m):
        x, z, th, xd, zd, thd = st
        return [
            xd, zd, thd,
            (SIGN_X * f * math.sin(th) - v.c_dx * xd) / v.m,
            (f * math.cos(th) - v.m * v.g - v.c_dz * zd) / v.m,
            (m - v.c_dtheta * thd) / v.j,
        ]

    n = int(round(seconds / v.h))
    se_x = se_z = 0.0
    speeds = []
    for k in range(n + 1):
        t = k * v.h
        xr, zr = wave(1.0, 0.5, t), wave(1.0, 0.3, t)
        se_x += (state[0] - xr[0]) ** 2
        se_z += (state[1] - zr[0]) ** 2
        meas = [s + (rng.gauss(0, d) if noise else 0.0) for s, d in zip(state, sd)]
        # the plant's order of fields: x, z, theta, xdot, zdot, thetadot
        w1, w2, _ = ctrl.update(sample(k, meas, xr, zr))
        speeds.append((w1, w2))
        f = v.c_t * (w1 * w1 + w2 * w2)
        m = v.l * v.c_t * (w1 * w1 - w2 * w2)
        h = v.h
        k1 = deriv(state, f, m)
        k2 = deriv([s + h / 2 * d for s, d in zip(state, k1)], f, m)
        k3 = deriv([s + h / 2 * d for s, d in zip(state, k2)], f, m)
        k4 = deriv([s + h * d for s, d in zip(state, k3)], f, m)
        state = [s + h / 6 * (a + 2 * b + 2 * c + d) for s, a, b, c, d in zip(state, k1, k2, k3, k4)]
    return math.sqrt(se_x / (n + 1)), math.sqrt(se_z / (n + 1)), speeds


class Law(unittest.TestCase):
    def test_hover(self):
        v = vehicle()
        w1, w2, _ = started(v).update(sample())
        hover = math.sqrt(v.m * v.g / (2 * v.c_t))
        self.assertAlmostEqual(w1, hover, delta=1e-9 * hover)
        self.assertAlmostEqual(w2, hover, delta=1e-9 * hover)

    def test_climb_is_more_thrust_on_both(self):
        c = started()
        w1, w2, t = c.update(sample(z_ref=(1.0, 0, 0, 0, 0)))
        h1, h2, th = c.update(sample())
        self.assertGreater(w1, h1)
        self.assertAlmostEqual(w1, w2)
        self.assertGreater(t["f"], th["f"])

    def test_going_right_tilts_towards_the_lateral_force(self):
        # m xddot = SIGN_X F sin(theta): to go to +x the vehicle needs SIGN_X theta > 0, so M has
        # the sign of SIGN_X at theta = 0, and rotor 1 (which gives +M) turns faster if it is +.
        c = started()
        w1, w2, t = c.update(sample(x_ref=(1.0, 0, 0, 0, 0)))
        self.assertEqual(math.copysign(1.0, t["m"]), SIGN_X)
        self.assertEqual(w1 > w2, SIGN_X > 0)

    def test_tilted_right_rights_itself(self):
        c = started()
        w1, w2, t = c.update(sample(state=(0, 0, 0.1, 0, 0, 0)))
        self.assertLess(t["m"], 0)  # theta > 0 wants a negative torque back to 0
        self.assertLess(w1, w2)

    def test_speeds_always_in_range_and_finite(self):
        v = vehicle()
        c = started(v)
        rng = random.Random(7)
        bad = [math.nan, math.inf, -math.inf, 1e300, -1e300]
        for _ in range(5000):
            vals = [rng.choice(bad) if rng.random() < 0.1 else rng.uniform(-50, 50) for _ in range(16)]
            w1, w2, _ = c.update(sample(0, vals[:6], vals[6:11], vals[11:16]))
            for w in (w1, w2):
                self.assertTrue(math.isfinite(w))
                self.assertGreaterEqual(w, v.omega_min)
                self.assertLessEqual(w, v.omega_max)

    def test_rejects_a_nonsense_vehicle(self):
        with self.assertRaises(ValueError):
            PD().on_start(vehicle(c_t=0.0))
        with self.assertRaises(ValueError):
            PD().on_start(vehicle(omega_min=5000.0))


class Flight(unittest.TestCase):
    def test_tracks_without_noise(self):
        v = vehicle()
        rx, rz, speeds = fly(started(v), v)
        self.assertLess(rx, 0.05, rx)
        self.assertLess(rz, 0.05, rz)

    def test_tracks_with_noise_in_range(self):
        v = vehicle()
        rx, rz, speeds = fly(started(v), v, noise=True)
        self.assertLess(rx, 0.1, rx)
        self.assertLess(rz, 0.1, rz)
        for w1, w2 in speeds:
            self.assertTrue(v.omega_min <= w1 <= v.omega_max and v.omega_min <= w2 <= v.omega_max)


if __name__ == "__main__":
    unittest.main()
