"""quadstep: write a controller for quadstep's planar quadrotor plant in Python.

Implements the controller side of quadstep's wire protocol v2 (PROTOCOL.md) over iceoryx2 0.10::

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
    PROTOCOL_VERSION,
    Command,
    Header,
    Hello,
    Sample,
    Truth,
    Vehicle,
)

__version__ = "0.2.0"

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
