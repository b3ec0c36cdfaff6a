"""A cascaded PD controller for quadstep, built from the plant's Vehicle alone.

    python -m quadstep.examples.pd --instance I [--timeout SECONDS]

Altitude: the thrust F that gives the reference's vertical acceleration plus a PD correction,
divided by cos(theta). Lateral: with m*xddot = s*F*sin(theta) (s = PD.SIGN_X, see there) and
F*cos(theta) = m*(g + a_z), the lateral acceleration is s*(g + a_z)*tan(theta), so the attitude
that gives a_x is theta_d = atan(s*a_x / (g + a_z)). Attitude: a PD on theta with the
reference's feed-forward (theta_d's rate and acceleration from the reference's jerk and snap) gives
the torque M. The rotor
speeds follow from F = C_T*(W1^2 + W2^2) and M = L*C_T*(W1^2 - W2^2), each W^2 clamped to
[omega_min^2, omega_max^2]. Drag (c_dx, c_dz, c_dtheta) is compensated with the measured rates.

Every answer is finite and within [omega_min, omega_max]: a sample with a non-finite field gets the
hover speeds.
"""

import argparse
import math
import sys
from typing import Dict, Optional, Tuple

from quadstep import Controller, Sample, Vehicle, run


def _clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


class PD(Controller):
    """Cascade PD: altitude and lateral position (outer), attitude (inner)."""

    #: The sign of the lateral force: m*xddot = SIGN_X * F*sin(theta). PROTOCOL.md ("Signs and
    #: units") gives +1: a positive theta accelerates the vehicle towards +x.
    SIGN_X = +1.0

    def __init__(
        self,
        omega_z: float = 4.0,
        omega_x: float = 2.5,
        omega_theta: float = 30.0,
        zeta: float = 0.9,
        theta_max: float = 0.6,
    ):
        # Natural frequencies (rad/s) and damping of each loop: gains independent of the vehicle's
        # mass and inertia, which enter as factors below.
        self.kp_z, self.kd_z = omega_z**2, 2 * zeta * omega_z
        self.kp_x, self.kd_x = omega_x**2, 2 * zeta * omega_x
        self.kp_t, self.kd_t = omega_theta**2, 2 * zeta * omega_theta
        self.theta_max = theta_max
        self.v: Optional[Vehicle] = None

    def on_start(self, vehicle: Vehicle) -> None:
        v = self.v = vehicle
        for name in ("m", "l", "j", "c_t", "g"):
            value = getattr(v, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"Vehicle.{name} = {value}: must be finite and positive")
        if not (0 <= v.omega_min < v.omega_max and math.isfinite(v.omega_max)):
            raise ValueError(f"Vehicle rotor range [{v.omega_min}, {v.omega_max}] is not a range")
        self.w2_min = v.omega_min**2
        self.w2_max = v.omega_max**2
        hover = math.sqrt(v.m * v.g / (2 * v.c_t))
        self.hover = _clamp(hover, v.omega_min, v.omega_max)

    def forces(self, s: Sample) -> Tuple[float, float]:
        """(F, M) of the cascade for one sample."""
        v = self.v
        xr, zr = s.x_ref, s.z_ref
        # Outer loops: the accelerations to fly (reference feed-forward + PD), drag compensated.
        a_z = zr[2] + self.kp_z * (zr[0] - s.z) + self.kd_z * (zr[1] - s.zdot) + v.c_dz * s.zdot / v.m
        a_x = xr[2] + self.kp_x * (xr[0] - s.x) + self.kd_x * (xr[1] - s.xdot) + v.c_dx * s.xdot / v.m
        g_z = max(v.g + a_z, 0.2 * v.g)  # never ask for a free fall to steer
        sx = self.SIGN_X
        theta_d = _clamp(math.atan2(sx * a_x, g_z), -self.theta_max, self.theta_max)
        # Feed-forward of theta_d's rate and acceleration from the reference (small angles).
        thetadot_d = sx * xr[3] / v.g
        thetaddot_d = sx * xr[4] / v.g
        c = max(math.cos(s.theta), 0.5)
        f = v.m * (v.g + a_z) / c
        m = v.j * (
            thetaddot_d
            + self.kp_t * (theta_d - s.theta)
            + self.kd_t * (thetadot_d - s.thetadot)
        ) + v.c_dtheta * s.thetadot
        return f, m

    def speeds(self, f: float, m: float) -> Tuple[float, float]:
        """Rotor speeds for (F, M): each squared speed clamped to the rotor range."""
        v = self.v
        a = f / (2 * v.c_t)
        b = m / (2 * v.l * v.c_t)
        w1 = math.sqrt(_clamp(a + b, self.w2_min, self.w2_max))
        w2 = math.sqrt(_clamp(a - b, self.w2_min, self.w2_max))
        # sqrt of a clamped square may land an ulp outside the range
        return _clamp(w1, v.omega_min, v.omega_max), _clamp(w2, v.omega_min, v.omega_max)

    def update(self, s: Sample) -> Tuple[float, float, Dict[str, float]]:
        try:
            f, m = self.forces(s)
        except (ValueError, OverflowError, ZeroDivisionError):  # e.g. cos(inf)
            f = m = math.nan
        if not (math.isfinite(f) and math.isfinite(m)):
            return self.hover, self.hover, {}
        w1, w2 = self.speeds(f, m)
        return w1, w2, {"f": f, "m": m, "x_d": s.x_ref[0], "z_d": s.z_ref[0]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m quadstep.examples.pd",
        description="A cascaded PD controller flying quadstep's reference (protocol v2).",
    )
    p.add_argument("--instance", required=True, help="the plant's instance (services quadstep/I/...)")
    p.add_argument(
        "--timeout",
        type=float,
        default=10.0,
        metavar="SECONDS",
        help="how long to wait for the plant at start-up (default 10)",
    )
    args = p.parse_args(argv)
    if not (math.isfinite(args.timeout) and args.timeout > 0):
        p.error("--timeout must be a positive number of seconds")
    return run(PD(), instance=args.instance, startup_timeout=args.timeout, exit=False)


if __name__ == "__main__":
    sys.exit(main())
