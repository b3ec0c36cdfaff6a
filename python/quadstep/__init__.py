"""quadstep: write a controller for quadstep's plants (planar or 6-DoF quad) in Python.

Implements the controller side of quadstep's wire protocol v3 (PROTOCOL.md) over iceoryx2 0.10::

    from quadstep import Controller, run

    class Hover(Controller):
        def on_start(self, vehicle):
            self.w = (vehicle.m * vehicle.g / (2 * vehicle.c_t)) ** 0.5

        def update(self, sample):
            return self.w, self.w

    run(Hover(), instance="I")
"""

from .controller import (
    EXIT_FAILURE,
    EXIT_OK,
    EXIT_PEER_DIED,
    EXIT_REFUSED,
    EXIT_SIGNAL,
    EXIT_USAGE,
    Controller,
    run,
)
from .messages import (
    FLAG_FAILSAFE,
    FLAG_HELD,
    FLAG_SATURATED,
    FLAG_SKIPPED,
    FLAG_STOP,
    KIND_PLANAR,
    KIND_QUAD,
    PROTOCOL_VERSION,
    Command,
    Header,
    Hello,
    Sample,
    Truth,
    Vehicle,
)

__version__ = "0.3.0"

__all__ = [
    "Controller",
    "run",
    "Header",
    "Hello",
    "Vehicle",
    "Sample",
    "Command",
    "Truth",
    "PROTOCOL_VERSION",
    "KIND_PLANAR",
    "KIND_QUAD",
    "FLAG_FAILSAFE",
    "FLAG_SATURATED",
    "FLAG_STOP",
    "FLAG_HELD",
    "FLAG_SKIPPED",
    "EXIT_OK",
    "EXIT_FAILURE",
    "EXIT_USAGE",
    "EXIT_PEER_DIED",
    "EXIT_REFUSED",
    "EXIT_SIGNAL",
]
