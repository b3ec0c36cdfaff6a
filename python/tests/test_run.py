"""run() end to end against fake_plant.py (a plant written from PROTOCOL.md) over real iceoryx2.

Each test uses its own QUADSTEP_IOX_ROOT and instance name. Needs the iceoryx2 package.
"""

import json
import os
import signal
import stat
import subprocess
import sys
import tempfile
import time
import unittest

import quadstep

HERE = os.path.dirname(os.path.abspath(__file__))
# The children import the quadstep this test imports (the installed one, or the source tree).
PKG = os.path.dirname(os.path.dirname(os.path.abspath(quadstep.__file__)))
FAKE = os.path.join(HERE, "fake_plant.py")


def load(path: str) -> dict:
    with open(path) as f:
        return json.load(f)


def instance(tag: str) -> str:
    return f"pyut-{tag}-{os.getpid()}-{time.monotonic_ns() % 10**9}"


class Run(unittest.TestCase):
    def setUp(self):
        self.tmp = tempfile.TemporaryDirectory(prefix="quadstep-py-test-")
        self.env = dict(os.environ)
        self.env["QUADSTEP_IOX_ROOT"] = os.path.join(self.tmp.name, "domain")
        self.env["PYTHONPATH"] = PKG + os.pathsep + self.env.get("PYTHONPATH", "")
        self.procs = []

    def tearDown(self):
        for p in self.procs:
            if p.poll() is None:
                p.kill()
            p.communicate()
        self.tmp.cleanup()

    def plant(self, inst, *args):
        out = os.path.join(self.tmp.name, f"{inst}.json")
        p = subprocess.Popen(
            [sys.executable, FAKE, "--instance", inst, "--out", out, *args],
            env=self.env,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.procs.append(p)
        return p, out

    def ctrl(self, inst, *args):
        p = subprocess.Popen(
            [sys.executable, "-m", "quadstep.examples.pd", "--instance", inst, *args],
            env=self.env,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.procs.append(p)
        return p

    def finish(self, p, timeout=20):
        _, err = p.communicate(timeout=timeout)
        return p.returncode, err

    def test_flies_every_tick_and_stops_on_stop(self):
        inst = instance("ok")
        plant, out = self.plant(inst, "--ticks", "500")
        ctrl = self.ctrl(inst)
        code, err = self.finish(ctrl)
        self.assertEqual(code, 0, err)
        self.assertEqual(self.finish(plant)[0], 0)
        r = load(out)
        self.assertEqual(r["answered"], 500)
        self.assertEqual(r["rejected"], {})
        self.assertEqual(r["stale"], 0)
        self.assertEqual(r["after_stop"], 0)  # R10: nothing after the plant's STOP
        self.assertEqual(r["peer_hello"][2:], [[288, 184, 240], 512])
        lines = err.strip().splitlines()
        self.assertIn("role ctrl, protocol 3", lines[0])
        self.assertIn("answered 500 samples", lines[-1])

    def test_controller_first(self):
        inst = instance("first")
        ctrl = self.ctrl(inst)
        time.sleep(0.5)
        plant, out = self.plant(inst, "--ticks", "50")
        code, err = self.finish(ctrl)
        self.assertEqual(code, 0, err)
        self.assertEqual(self.finish(plant)[0], 0)
        self.assertEqual(load(out)["answered"], 50)

    def test_domain_directories_are_private(self):
        inst = instance("dirs")
        plant, _ = self.plant(inst, "--ticks", "5")
        self.assertEqual(self.finish(self.ctrl(inst))[0], 0)
        self.finish(plant)
        base = self.env["QUADSTEP_IOX_ROOT"]
        for d in (base, os.path.join(base, "iceoryx2")):
            st = os.lstat(d)
            self.assertTrue(stat.S_ISDIR(st.st_mode))
            self.assertEqual(stat.S_IMODE(st.st_mode), 0o700, d)
            self.assertEqual(st.st_uid, os.geteuid())

    def test_refuses_an_open_directory(self):
        base = self.env["QUADSTEP_IOX_ROOT"]
        os.makedirs(os.path.join(base, "iceoryx2"))
        os.chmod(base, 0o755)
        os.chmod(os.path.join(base, "iceoryx2"), 0o700)
        code, err = self.finish(self.ctrl(instance("open"), "--timeout", "1"))
        self.assertEqual(code, 4, err)
        self.assertIn("0755", err)
        self.assertIn("chmod 700", err)

    def test_refuses_older_versions_by_name(self):
        for old in ("1", "2"):
            with self.subTest(version=old):
                inst = instance("v" + old)
                plant, out = self.plant(inst, "--version", old)
                code, err = self.finish(self.ctrl(inst))
                self.assertEqual(code, 4, err)
                self.assertIn("version " + old, err)
                self.assertIn("version 3", err)
                self.assertEqual(self.finish(plant)[0], 4)
                self.assertEqual(load(out)["peer_hello"][0], 3)  # our greeting reached it

    def test_a_planar_controller_refuses_a_quad_plant_by_name(self):
        inst = instance("kind")
        self.plant(inst, "--kind", "2")
        code, err = self.finish(self.ctrl(inst))
        self.assertEqual(code, 4, err)
        self.assertIn("quad", err)
        self.assertIn("planar", err)

    def test_no_plant(self):
        t0 = time.monotonic()
        code, err = self.finish(self.ctrl(instance("none"), "--timeout", "0.5"))
        self.assertEqual(code, 4, err)
        self.assertIn("no plant", err)
        self.assertLess(time.monotonic() - t0, 5)

    def test_bad_instance(self):
        code, err = self.finish(self.ctrl("no/slash"))
        self.assertEqual(code, 2, err)

    def test_dead_plant_exit_3(self):
        inst = instance("dead")
        plant, _ = self.plant(inst, "--ticks", "1000", "--die-after", "100")
        code, err = self.finish(self.ctrl(inst))
        self.assertEqual(code, 3, err)
        self.assertIn("died", err)

    def test_pause_is_not_death(self):
        inst = instance("pause")
        plant, out = self.plant(inst, "--ticks", "200", "--pause-at", "100", "--pause-ms", "400")
        code, err = self.finish(self.ctrl(inst))
        self.assertEqual(code, 0, err)
        self.finish(plant)
        self.assertEqual(load(out)["answered"], 200)

    def test_sigterm_sends_one_stop(self):
        inst = instance("term")
        plant, out = self.plant(inst, "--stop-after", "0")
        ctrl = self.ctrl(inst)
        time.sleep(1.0)
        ctrl.send_signal(signal.SIGTERM)
        code, err = self.finish(ctrl)
        self.assertEqual(code, 5, err)
        self.assertEqual(self.finish(plant)[0], 6)
        r = load(out)
        tick, w1, w2 = r["stop_command"]
        self.assertEqual(tick, r["answered"])  # last tick + 1
        self.assertEqual((w1, w2), (0.0, 0.0))
        self.assertIn("SIGTERM", err)

    def test_second_controller_refused(self):
        inst = instance("two")
        plant, _ = self.plant(inst, "--stop-after", "0")
        first = self.ctrl(inst)
        time.sleep(1.0)
        code, err = self.finish(self.ctrl(inst, "--timeout", "1"))
        self.assertEqual(code, 4, err)
        self.assertIn("another controller", err)
        first.send_signal(signal.SIGINT)
        self.assertEqual(self.finish(first)[0], 5)


if __name__ == "__main__":
    unittest.main()
