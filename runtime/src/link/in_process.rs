//! The in-process link of `quadstep sim`: the controller answers inside `send`.
//!
//! The clock master publishes sample k; [`InProcess::send`] runs the controller's
//! per-sample step ([`crate::controller_loop::Responder`], the one the controller
//! process runs) and keeps the command for the next `try_receive`. No clock is read:
//! every stamp is 0 (the loop records no latencies over it), so a flight costs the
//! physics and the control law only and is deterministic by construction.

use std::time::Duration;

use super::{Link, PlantEnd};
use crate::controller_loop::{Respond, Responder};
use crate::link::TransportError;
use common::control::{Controller, Telemetry};
use common::wire::{Command, Sample, FLAG_STOP};

/// The plant's end of an in-process loop, with the controller's per-sample step inside (a
/// planar law's [`Responder`], or any [`Respond`]er, the quad's).
pub struct InProcess<R> {
    resp: R,
    pending: Option<Command>,
    telemetry: Vec<Telemetry>,
}

impl<C: Controller> InProcess<Responder<C>> {
    /// A link whose far end is `ctrl`; keeps the telemetry of the first `keep_telemetry` ticks.
    pub fn new(ctrl: C, keep_telemetry: usize) -> Self {
        Self::with(Responder::new(ctrl), keep_telemetry)
    }
}

impl<R: Respond> InProcess<R> {
    /// A link whose far end is `resp`; keeps the telemetry of the first `keep_telemetry` ticks.
    pub fn with(resp: R, keep_telemetry: usize) -> Self {
        Self { resp, pending: None, telemetry: Vec::with_capacity(keep_telemetry) }
    }

    /// The telemetry kept, one per answered sample.
    pub fn into_telemetry(self) -> Vec<Telemetry> {
        self.telemetry
    }
}

impl<R: Respond> Link for InProcess<R> {
    type Out = Sample;
    type In = Command;
    const TIMED: bool = false;

    #[inline]
    fn send(&mut self, s: Sample) -> Result<(), TransportError> {
        if s.header.flags & FLAG_STOP != 0 {
            return Ok(());
        }
        let (cmd, telemetry) = self.resp.respond(&s, 0, || 0);
        if self.telemetry.len() < self.telemetry.capacity() {
            self.telemetry.push(telemetry);
        }
        self.pending = Some(cmd);
        Ok(())
    }

    #[inline]
    fn try_receive(&mut self) -> Result<Option<Command>, TransportError> {
        Ok(self.pending.take())
    }

    #[inline]
    fn wait(&mut self, _timeout: Duration) {}
}

impl<R: Respond> PlantEnd for InProcess<R> {}
