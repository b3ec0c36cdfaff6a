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
        ("version", 0), ("flags", 4), ("ticks", 8), ("budget_ns", 16), ("h", 24), ("kind", 32),
        ("rotors", 36), ("peer_timeout_ns", 40), ("failsafe_after_misses", 48), ("max_lag_ticks", 56),
        ("m", 64), ("g", 72), ("l", 80), ("inertia", 88), ("c_t", 112), ("c_q", 120), ("drag", 128),
        ("drag_rot", 152), ("omega_min", 176), ("omega_max", 184), ("f_min", 192), ("f_max", 200),
        ("tau_motor", 208), ("rotor_pos", 216), ("rotor_spin", 344), ("noise_var", 408),
    ],
    Sample: [("header", 0), ("state", 24), ("reference", 128)],
    Command: [
        ("header", 0), ("omega", 24), ("f", 88), ("torque", 96), ("aux", 120), ("p_d", 152),
        ("compute_ns", 176),
    ],
    Truth: [
        ("header", 0), ("state", 24), ("f", 128), ("torque", 136), ("omega", 160), ("on_time", 224),
        ("deadline_misses", 232),
    ],
}

SIZE_ALIGN_NAME = {
    Header: (24, 8, "quadstep::Header"),
    Hello: (24, 4, "quadstep::Hello"),
    Vehicle: (512, 8, "quadstep::Vehicle"),
    Sample: (288, 8, "quadstep::Sample"),
    Command: (184, 8, "quadstep::Command"),
    Truth: (240, 8, "quadstep::Truth"),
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
        self.assertEqual(Sample.reference.size, 160)
        self.assertEqual(len(Sample().z_ref), 5)
        self.assertEqual(len(Vehicle().noise_var), 13)
        self.assertEqual(len(Hello().sizes), 3)

    def test_planar_names_are_the_slots(self):
        s = Sample()
        s.x, s.z, s.theta, s.xdot, s.zdot, s.thetadot = 1.0, 2.0, 3.0, 4.0, 5.0, 6.0
        self.assertEqual(list(s.state), [1.0, 0.0, 2.0, 4.0, 0.0, 5.0, 3.0, 0.0, 0.0, 0.0, 0.0, 6.0, 0.0])
        s.z_ref[1] = 7.0
        self.assertEqual(s.reference[2][1], 7.0)
        c = Command()
        c.omega2, c.m, c.z2, c.z_d = 1.0, 2.0, 3.0, 4.0
        self.assertEqual((c.omega[1], c.torque[1], c.aux[3], c.p_d[2]), (1.0, 2.0, 3.0, 4.0))
        v = Vehicle()
        v.j, v.c_dtheta, v.c_dz = 1.0, 2.0, 3.0
        self.assertEqual((v.inertia[1], v.drag_rot[1], v.drag[2]), (1.0, 2.0, 3.0))

    def test_hello(self):
        h = own_hello(1234)
        self.assertEqual((h.version, h.pid, list(h.sizes), h.vehicle_size), (3, 1234, [288, 184, 240], 512))
        self.assertEqual(SIZES, (288, 184, 240))
        self.assertEqual(VEHICLE_SIZE, 512)

    def test_little_endian_bytes(self):
        c = Command()
        c.header.version = 3
        c.header.flags = 1 << 2
        c.header.tick = 0x0102030405060708
        c.omega1 = 1.0
        raw = bytes(c)
        self.assertEqual(raw[0:4], b"\x03\x00\x00\x00")
        self.assertEqual(raw[4:8], b"\x04\x00\x00\x00")
        self.assertEqual(raw[8:16], bytes([8, 7, 6, 5, 4, 3, 2, 1]))
        self.assertEqual(raw[24:32], b"\x00\x00\x00\x00\x00\x00\xf0\x3f")


if __name__ == "__main__":
    unittest.main()
