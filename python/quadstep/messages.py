"""The wire messages of protocol v2 as ctypes structures (PROTOCOL.md section 3).

Every structure is a C struct, naturally aligned, little-endian as the host lays it out. Each one
carries the iceoryx2 payload type name of the contract in its ``type_name()`` class method; the
iceoryx2 Python binding sends that name, ``ctypes.sizeof`` and ``ctypes.alignment`` as the service's
type details, so the three must match what the plant was built with.
"""

import ctypes

#: Protocol version of this package (Header.version, Hello.version, Vehicle.version).
PROTOCOL_VERSION = 2

# Header.flags
FLAG_FAILSAFE = 1 << 0
FLAG_SATURATED = 1 << 1
FLAG_STOP = 1 << 2
FLAG_HELD = 1 << 3
FLAG_SKIPPED = 1 << 4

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


class Vehicle(ctypes.Structure):
    """What the controller is flying (176 bytes), published once by the plant."""

    _fields_ = [
        ("version", _u32),
        ("flags", _u32),
        ("ticks", _u64),
        ("budget_ns", _u64),
        ("h", _f64),
        ("m", _f64),
        ("l", _f64),
        ("j", _f64),
        ("c_t", _f64),
        ("g", _f64),
        ("c_dx", _f64),
        ("c_dz", _f64),
        ("c_dtheta", _f64),
        ("omega_min", _f64),
        ("omega_max", _f64),
        ("f_min", _f64),
        ("f_max", _f64),
        ("noise_var", _f64 * 6),
    ]

    @staticmethod
    def type_name() -> str:
        return "quadstep::Vehicle"

    @property
    def realtime(self) -> bool:
        """True at real-time pace (the plant runs at 1/h Hz and judges deadlines)."""
        return bool(self.flags & VEHICLE_REALTIME)


class Sample(ctypes.Structure):
    """Plant to controller, once per tick (152 bytes): the measured state and the reference."""

    _fields_ = [
        ("header", Header),
        ("x", _f64),
        ("z", _f64),
        ("theta", _f64),
        ("xdot", _f64),
        ("zdot", _f64),
        ("thetadot", _f64),
        ("x_ref", _f64 * 5),
        ("z_ref", _f64 * 5),
    ]

    @staticmethod
    def type_name() -> str:
        return "quadstep::Sample"


class Command(ctypes.Structure):
    """Controller to plant, one per sample (112 bytes). Only header, omega1 and omega2 act."""

    _fields_ = [
        ("header", Header),
        ("omega1", _f64),
        ("omega2", _f64),
        ("f", _f64),
        ("m", _f64),
        ("phi1", _f64),
        ("phi2", _f64),
        ("z1", _f64),
        ("z2", _f64),
        ("x_d", _f64),
        ("z_d", _f64),
        ("compute_ns", _u64),
    ]

    @staticmethod
    def type_name() -> str:
        return "quadstep::Command"


class Truth(ctypes.Structure):
    """Plant to loggers (120 bytes). A controller must not subscribe to it; declared for monitors."""

    _fields_ = [
        ("header", Header),
        ("x", _f64),
        ("z", _f64),
        ("theta", _f64),
        ("xdot", _f64),
        ("zdot", _f64),
        ("thetadot", _f64),
        ("f", _f64),
        ("m", _f64),
        ("omega1", _f64),
        ("omega2", _f64),
        ("on_time", _u64),
        ("deadline_misses", _u64),
    ]

    @staticmethod
    def type_name() -> str:
        return "quadstep::Truth"


#: (size, alignment) of every message, as PROTOCOL.md gives them.
LAYOUT = {
    Header: (24, 8),
    Hello: (24, 4),
    Vehicle: (176, 8),
    Sample: (152, 8),
    Command: (112, 8),
    Truth: (120, 8),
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
