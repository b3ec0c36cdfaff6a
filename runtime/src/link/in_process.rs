//! The in-process link of `quadstep sim`: the controller answers inside `send`.
//!
//! The clock master publishes sample k; [`InProcess::send`] runs the controller's
//! per-sample step ([`crate::controller_loop::Responder`], the one the controller
//! process runs) and keeps the command for the next `try_receive`. No clock is read:
//! every stamp is 0 (the loop records no latencies over it), so a flight costs the
//! physics and the control law only and is deterministic by construction.

use std::time::Duration;

use super::{Link, PlantEnd};
use crate::controller_loop::Responder;
use crate::link::TransportError;
use common::control::{Controller, Telemetry};
use common::wire::{Command, Sample, FLAG_STOP};

/// The plant's end of an in-process loop, with the controller inside.
pub struct InProcess<C> {
    resp: Responder<C>,
    pending: Option<Command>,
    telemetry: Vec<Telemetry>,
}

impl<C: Controller> InProcess<C> {
    /// A link whose far end is `ctrl`; keeps the telemetry of the first `keep_telemetry` ticks.
    pub fn new(ctrl: C, keep_telemetry: usize) -> Self {
        Self { resp: Responder::new(ctrl), pending: None, telemetry: Vec::with_capacity(keep_telemetry) }
    }

    /// The telemetry kept, one per answered sample.
    pub fn into_telemetry(self) -> Vec<Telemetry> {
        self.telemetry
    }
}

impl<C: Controller> Link for InProcess<C> {
    type Out = Sample;
    type In = Command;
    const TIMED: bool = false;

    #[inline]
    fn send(&mut self, s: Sample) -> Result<(), TransportError> {
        if s.header.flags & FLAG_STOP != 0 {
            return Ok(());
        }
        let (cmd, out) = self.resp.answer(&s, 0, || 0);
        if self.telemetry.len() < self.telemetry.capacity() {
            self.telemetry.push(out.telemetry);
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

impl<C: Controller> PlantEnd for InProcess<C> {}
