"""The wire messages of protocol v3 as ctypes structures (PROTOCOL.md section 3).

Every structure is a C struct, naturally aligned, little-endian as the host lays it out. Each one
carries the iceoryx2 payload type name of the contract in its ``type_name()`` class method; the
iceoryx2 Python binding sends that name, ``ctypes.sizeof`` and ``ctypes.alignment`` as the service's
type details, so the three must match what the plant was built with.
"""

import ctypes

#: Protocol version of this package (Header.version, Hello.version, Vehicle.version).
PROTOCOL_VERSION = 3

# Header.flags
FLAG_FAILSAFE = 1 << 0
FLAG_SATURATED = 1 << 1
FLAG_STOP = 1 << 2
FLAG_HELD = 1 << 3
FLAG_SKIPPED = 1 << 4
FLAG_FAULT = 1 << 5

# Vehicle.flags
VEHICLE_REALTIME = 1 << 0

_u32 = ctypes.c_uint32
_u64 = ctypes.c_uint64
_f64 = ctypes.c_double


class Header(ctypes.Structure):
    """Starts every message but Hello and Vehicle (24 bytes)."""

    _fields_ = [
        ("version", _u32),
        ("flags", _u32),
        ("tick", _u64),
        ("stamp_ns", _u64),
    ]

    @staticmethod
    def type_name() -> str:
        return "quadstep::Header"


class Hello(ctypes.Structure):
    """The greeting (24 bytes, alignment 4): version, pid and the sizes the sender was built with."""

    _fields_ = [
        ("version", _u32),
        ("pid", _u32),
        ("sizes", _u32 * 3),  # Sample, Command, Truth
        ("vehicle_size", _u32),
    ]

    @staticmethod
    def type_name() -> str:
        return "quadstep::Hello"


# Vehicle.kind
KIND_PLANAR = 1
KIND_QUAD = 2

#: Slots of the state vector (Sample.state, Truth.state), PROTOCOL.md section 3.
STATE_SLOTS = 13
#: Rotor-speed slots of a Command and a Truth; Vehicle.rotors of them act.
MAX_ROTORS = 8
#: Slot of the planar vehicle's angle theta (rad) and of its rate (rad/s).
SLOT_THETA = 6
SLOT_THETADOT = 11
#: Reference rows: x, y, z, psi.
ROW_X, ROW_Y, ROW_Z, ROW_PSI = 0, 1, 2, 3


def _slot(i: int, doc: str) -> property:
    def get(self) -> float:
        return self.state[i]

    def put(self, v: float) -> None:
        self.state[i] = v

    return property(get, put, doc=doc)


def _field(name: str, i: int, doc: str) -> property:
    def get(self) -> float:
        return getattr(self, name)[i]

    def put(self, v: float) -> None:
        getattr(self, name)[i] = v

    return property(get, put, doc=doc)


class Vehicle(ctypes.Structure):
    """What the controller is flying and the plant's timing (512 bytes), published once by the plant.

    Per-axis fields are body x, y, z; the planar vehicle keeps its one inertia, rotational drag and
    torque in y (the axis normal to its plane). The planar names ``j``, ``c_dx``, ``c_dz`` and
    ``c_dtheta`` are properties over those slots.
    """

    _fields_ = [
        ("version", _u32),
        ("flags", _u32),
        ("ticks", _u64),
        ("budget_ns", _u64),
        ("h", _f64),
        ("kind", _u32),
        ("rotors", _u32),
        ("peer_timeout_ns", _u64),
        ("failsafe_after_misses", _u64),
        ("max_lag_ticks", _u64),
        ("m", _f64),
        ("g", _f64),
        ("l", _f64),
        ("inertia", _f64 * 3),
        ("c_t", _f64),
        ("c_q", _f64),
        ("drag", _f64 * 3),
        ("drag_rot", _f64 * 3),
        ("omega_min", _f64),
        ("omega_max", _f64),
        ("f_min", _f64),
        ("f_max", _f64),
        ("tau_motor", _f64),
        ("rotor_pos", (_f64 * 2) * MAX_ROTORS),
        ("rotor_spin", _f64 * MAX_ROTORS),
        ("noise_var", _f64 * STATE_SLOTS),
    ]

    @staticmethod
    def type_name() -> str:
        return "quadstep::Vehicle"

    @property
    def realtime(self) -> bool:
        """True at real-time pace (the plant runs at 1/h Hz and judges deadlines)."""
        return bool(self.flags & VEHICLE_REALTIME)

    j = _field("inertia", 1, "planar: the moment of inertia J about the axis normal to the plane (kg m^2)")
    c_dx = _field("drag", 0, "planar: viscous drag in x (N/(m/s))")
    c_dz = _field("drag", 2, "planar: viscous drag in z (N/(m/s))")
    c_dtheta = _field("drag_rot", 1, "planar: viscous drag in theta (N m/(rad/s))")


class Sample(ctypes.Structure):
    """Plant to controller, once per tick (288 bytes): the measured state and the reference.

    ``state`` holds 13 slots (PROTOCOL.md section 3): position x, y, z (0-2), velocity (3-5), then
    for the quad the attitude quaternion w, x, y, z (6-9) and the body rates (10-12); for the planar
    vehicle theta in slot 6 and its rate in slot 11. ``reference`` holds rows x, y, z, psi, each the
    value and its first four derivatives. The planar names ``x, z, theta, xdot, zdot, thetadot,
    x_ref, z_ref`` are properties over those slots.
    """

    _fields_ = [
        ("header", Header),
        ("state", _f64 * STATE_SLOTS),
        ("reference", (_f64 * 5) * 4),
    ]

    x = _slot(0, "measured x (m)")
    y = _slot(1, "measured y (m); planar: 0")
    z = _slot(2, "measured altitude z (m), z up")
    xdot = _slot(3, "measured x velocity (m/s)")
    ydot = _slot(4, "measured y velocity (m/s)")
    zdot = _slot(5, "measured z velocity (m/s)")
    theta = _slot(SLOT_THETA, "planar: the measured angle theta (rad)")
    thetadot = _slot(SLOT_THETADOT, "planar: the measured rate of theta (rad/s)")

    @property
    def x_ref(self):
        """The reference x_d and its first four derivatives."""
        return self.reference[ROW_X]

    @property
    def y_ref(self):
        """The reference y_d and its first four derivatives (planar: 0)."""
        return self.reference[ROW_Y]

    @property
    def z_ref(self):
        """The reference z_d and its first four derivatives."""
        return self.reference[ROW_Z]

    @property
    def psi_ref(self):
        """The reference yaw psi_d and its first four derivatives (planar: 0)."""
        return self.reference[ROW_PSI]

    @property
    def quat(self):
        """Quad: the measured attitude (w, x, y, z), body to world."""
        return tuple(self.state[6:10])

    @property
    def rates(self):
        """Quad: the measured body rates p, q, r (rad/s), body x forward, y left, z up."""
        return tuple(self.state[10:13])

    @staticmethod
    def type_name() -> str:
        return "quadstep::Sample"


class Command(ctypes.Structure):
    """Controller to plant, one per sample (184 bytes). Only header and the first
    ``Vehicle.rotors`` speeds of ``omega`` act; the rest is telemetry.

    The planar names ``omega1, omega2, m, phi1, phi2, z1, z2, x_d, z_d`` are properties over
    ``omega``, ``torque`` (M in y), ``aux`` and ``p_d``.
    """

    _fields_ = [
        ("header", Header),
        ("omega", _f64 * MAX_ROTORS),
        ("f", _f64),
        ("torque", _f64 * 3),
        ("aux", _f64 * 4),
        ("p_d", _f64 * 3),
        ("compute_ns", _u64),
    ]

    omega1 = _field("omega", 0, "rotor 1 (rad/s); planar: the rotor that gives +M")
    omega2 = _field("omega", 1, "rotor 2 (rad/s)")
    m = _field("torque", 1, "telemetry, planar: the torque M the law computed (N m)")
    phi1 = _field("aux", 0, "telemetry: the law's first internal value")
    phi2 = _field("aux", 1, "telemetry: the second")
    z1 = _field("aux", 2, "telemetry: the third")
    z2 = _field("aux", 3, "telemetry: the fourth")
    x_d = _field("p_d", 0, "telemetry: the reference x the law used (m)")
    z_d = _field("p_d", 2, "telemetry: the reference z the law used (m)")

    @staticmethod
    def type_name() -> str:
        return "quadstep::Command"


class Truth(ctypes.Structure):
    """Plant to loggers (240 bytes). A controller must not subscribe to it; declared for monitors."""

    _fields_ = [
        ("header", Header),
        ("state", _f64 * STATE_SLOTS),
        ("f", _f64),
        ("torque", _f64 * 3),
        ("omega", _f64 * MAX_ROTORS),
        ("on_time", _u64),
        ("deadline_misses", _u64),
    ]

    x = _slot(0, "true x (m)")
    z = _slot(2, "true z (m)")
    theta = _slot(SLOT_THETA, "planar: the true theta (rad)")

    @staticmethod
    def type_name() -> str:
        return "quadstep::Truth"


#: (size, alignment) of every message, as PROTOCOL.md gives them.
LAYOUT = {
    Header: (24, 8),
    Hello: (24, 4),
    Vehicle: (512, 8),
    Sample: (288, 8),
    Command: (184, 8),
    Truth: (240, 8),
}

for _t, (_size, _align) in LAYOUT.items():
    assert ctypes.sizeof(_t) == _size, (_t.__name__, ctypes.sizeof(_t), _size)
    assert ctypes.alignment(_t) == _align, (_t.__name__, ctypes.alignment(_t), _align)
del _t, _size, _align

#: Hello.sizes and Hello.vehicle_size of this build.
SIZES = (ctypes.sizeof(Sample), ctypes.sizeof(Command), ctypes.sizeof(Truth))
VEHICLE_SIZE = ctypes.sizeof(Vehicle)


def own_hello(pid: int) -> Hello:
    """The Hello this package greets with."""
    return Hello(PROTOCOL_VERSION, pid, (_u32 * 3)(*SIZES), VEHICLE_SIZE)
