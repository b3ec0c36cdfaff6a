"""The ctypes layouts against PROTOCOL.md's tables (section 3)."""

import ctypes
import unittest

from quadstep import Command, Header, Hello, Sample, Truth, Vehicle
from quadstep.messages import SIZES, VEHICLE_SIZE, own_hello

# (field, offset) as PROTOCOL.md lists them
OFFSETS = {
    Header: [("version", 0), ("flags", 4), ("tick", 8), ("stamp_ns", 16)],
    Hello: [("version", 0), ("pid", 4), ("sizes", 8), ("vehicle_size", 20)],
    Vehicle: [
        ("version", 0), ("flags", 4), ("ticks", 8), ("budget_ns", 16), ("h", 24), ("m", 32),
        ("l", 40), ("j", 48), ("c_t", 56), ("g", 64), ("c_dx", 72), ("c_dz", 80),
        ("c_dtheta", 88), ("omega_min", 96), ("omega_max", 104), ("f_min", 112), ("f_max", 120),
        ("noise_var", 128),
    ],
    Sample: [
        ("header", 0), ("x", 24), ("z", 32), ("theta", 40), ("xdot", 48), ("zdot", 56),
        ("thetadot", 64), ("x_ref", 72), ("z_ref", 112),
    ],
    Command: [
        ("header", 0), ("omega1", 24), ("omega2", 32), ("f", 40), ("m", 48), ("phi1", 56),
        ("phi2", 64), ("z1", 72), ("z2", 80), ("x_d", 88), ("z_d", 96), ("compute_ns", 104),
    ],
    Truth: [
        ("header", 0), ("x", 24), ("z", 32), ("theta", 40), ("xdot", 48), ("zdot", 56),
        ("thetadot", 64), ("f", 72), ("m", 80), ("omega1", 88), ("omega2", 96), ("on_time", 104),
        ("deadline_misses", 112),
    ],
}

SIZE_ALIGN_NAME = {
    Header: (24, 8, "quadstep::Header"),
    Hello: (24, 4, "quadstep::Hello"),
    Vehicle: (176, 8, "quadstep::Vehicle"),
    Sample: (152, 8, "quadstep::Sample"),
    Command: (112, 8, "quadstep::Command"),
    Truth: (120, 8, "quadstep::Truth"),
}


class Layout(unittest.TestCase):
    def test_sizes_alignments_type_names(self):
        for t, (size, align, name) in SIZE_ALIGN_NAME.items():
            with self.subTest(t.__name__):
                self.assertEqual(ctypes.sizeof(t), size)
                self.assertEqual(ctypes.alignment(t), align)
                self.assertEqual(t.type_name(), name)

    def test_offsets(self):
        for t, fields in OFFSETS.items():
            declared = [f[0] for f in t._fields_]
            self.assertEqual(declared, [f for f, _ in fields], t.__name__)
            for field, offset in fields:
                with self.subTest(f"{t.__name__}.{field}"):
                    self.assertEqual(getattr(t, field).offset, offset)

    def test_arrays(self):
        self.assertEqual(Sample.x_ref.size, 40)
        self.assertEqual(len(Sample().z_ref), 5)
        self.assertEqual(len(Vehicle().noise_var), 6)
        self.assertEqual(len(Hello().sizes), 3)

    def test_hello(self):
        h = own_hello(1234)
        self.assertEqual((h.version, h.pid, list(h.sizes), h.vehicle_size), (2, 1234, [152, 112, 120], 176))
        self.assertEqual(SIZES, (152, 112, 120))
        self.assertEqual(VEHICLE_SIZE, 176)

    def test_little_endian_bytes(self):
        c = Command()
        c.header.version = 2
        c.header.flags = 1 << 2
        c.header.tick = 0x0102030405060708
        c.omega1 = 1.0
        raw = bytes(c)
        self.assertEqual(raw[0:4], b"\x02\x00\x00\x00")
        self.assertEqual(raw[4:8], b"\x04\x00\x00\x00")
        self.assertEqual(raw[8:16], bytes([8, 7, 6, 5, 4, 3, 2, 1]))
        self.assertEqual(raw[24:32], b"\x00\x00\x00\x00\x00\x00\xf0\x3f")


if __name__ == "__main__":
    unittest.main()
