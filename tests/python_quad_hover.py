#!/usr/bin/env python3
"""A hover controller for quadstep's 6-DoF quad, written from PROTOCOL.md §3 with the Python package.

    python python_quad_hover.py --instance I

Everything it knows of the vehicle comes from the Vehicle on the wire: the kind (2) and rotors (4),
m, g, the inertia, C_T and C_Q, and each rotor's position and spin, from which it builds the
mixer (F, Mx, My, Mz) = sum_i (1, y_i, -x_i, -s_i C_Q/C_T) C_T W_i^2 and inverts it. The law: a PD
on position to a desired tilt and thrust, a PD on attitude (Z-Y-X angles from the quaternion).
"""
import argparse
import math
import sys

from quadstep import KIND_QUAD, Controller, run


def solve(a, b):
    """x with a x = b (Gauss-Jordan with partial pivoting; a is 4x4)."""
    n = len(b)
    m = [row[:] + [b[i]] for i, row in enumerate(a)]
    for c in range(n):
        p = max(range(c, n), key=lambda r: abs(m[r][c]))
        m[c], m[p] = m[p], m[c]
        for r in range(n):
            if r != c:
                f = m[r][c] / m[c][c]
                m[r] = [x - f * y for x, y in zip(m[r], m[c])]
    return [m[i][n] / m[i][i] for i in range(n)]


class Hover(Controller):
    kinds = (KIND_QUAD,)  # a planar plant is refused at start-up (exit 4)

    def on_start(self, v):
        self.v = v
        k = v.c_q / v.c_t
        self.b = [[v.c_t * row[i] for i in range(4)] for row in (
            [1.0] * 4,
            [v.rotor_pos[i][1] for i in range(4)],
            [-v.rotor_pos[i][0] for i in range(4)],
            [-v.rotor_spin[i] * k for i in range(4)],
        )]

    def update(self, s):
        v = self.v
        p, vel = s.state[0:3], s.state[3:6]
        w, x, y, z = s.quat
        roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        ref = [s.reference[i][0] for i in range(4)]
        a = [4.0 * (ref[i] - p[i]) - 3.0 * vel[i] for i in range(3)]
        pitch_d = max(-0.3, min(0.3, a[0] / v.g))
        roll_d = max(-0.3, min(0.3, -a[1] / v.g))
        f = v.m * (v.g + a[2]) / max(0.5, math.cos(roll) * math.cos(pitch))
        rate = s.rates
        torque = [
            v.inertia[0] * (100.0 * (roll_d - roll) - 20.0 * rate[0]),
            v.inertia[1] * (100.0 * (pitch_d - pitch) - 20.0 * rate[1]),
            v.inertia[2] * (25.0 * (ref[3] - yaw) - 10.0 * rate[2]),
        ]
        w2 = solve(self.b, [f] + torque)
        lo, hi = v.omega_min, v.omega_max
        speeds = [min(hi, max(lo, math.sqrt(max(0.0, q)))) for q in w2]
        return (*speeds, {"f": f})


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--instance", required=True)
    a = ap.parse_args(argv)
    return run(Hover(), instance=a.instance, exit=False)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
