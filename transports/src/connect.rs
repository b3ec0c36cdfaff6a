//! One way to connect a side over the chosen transport: [`Transport::connect_plant`] and
//! [`Transport::connect_ctrl`] run the handshake (PROTOCOL.md §4, §11) and hand the connected link
//! to the caller's loop. The loop is generic over the link ([`OnPlantLink`], [`OnCtrlLink`]), so it
//! is monomorphised per transport: choosing a transport costs no dispatch on the tick.

use std::time::Duration;

use common::wire::{Hello, VehicleInfo};
use runtime::link::{CtrlEnd, PlantEnd, TransportError};

use crate::iox::{CtrlLink, PlantLink};
use crate::zenoh_link::{ZenohCtrl, ZenohPlant};
use crate::Transport;

/// What every side's handshake needs beside the transport.
#[derive(Clone, Copy)]
pub struct Joining<'a> {
    /// The instance both sides join (services `quadstep/<instance>/…`).
    pub instance: &'a str,
    /// The protocol version we announce in our greeting.
    pub version: u32,
    /// How long the handshake may take.
    pub startup: Duration,
    /// Asked on every poll of the handshake: true gives up (e.g. a signal arrived).
    pub stop: &'a dyn Fn() -> bool,
}

/// What a connected plant's end tells of its handshake, whichever transport carried it.
pub trait PlantHandshake {
    /// The controller's greeting (its version, pid and message sizes).
    fn peer_hello(&self) -> Hello;
    /// Whether the controller read the vehicle description before the data flowed, and the
    /// evidence in words (`quadstep conform`'s R2).
    fn vehicle_read(&self) -> (bool, String);
}

/// What runs on a connected plant's link (the clock master, the ESC bridge, `quadstep conform`).
pub trait OnPlantLink {
    /// What the run gives back.
    type Output;
    /// Runs on the connected link.
    fn go<L: PlantEnd + PlantHandshake>(self, link: L) -> Self::Output;
}

/// What runs on a connected controller's link, given the plant's vehicle description.
pub trait OnCtrlLink {
    /// What the run gives back.
    type Output;
    /// Runs on the connected link.
    fn go<L: CtrlEnd>(self, link: L, vehicle: VehicleInfo) -> Self::Output;
}

impl Transport {
    /// Connects the plant's end, publishing `vehicle`, and runs `f` on the link.
    pub fn connect_plant<F: OnPlantLink>(
        &self,
        j: &Joining,
        vehicle: &VehicleInfo,
        f: F,
    ) -> Result<F::Output, TransportError> {
        Ok(match self {
            Transport::Iceoryx2 => f.go(PlantLink::connect_plant(j.instance, j.version, vehicle, j.startup, j.stop)?),
            Transport::Zenoh(z) => {
                f.go(ZenohPlant::connect_plant(j.instance, z, j.version, vehicle, j.startup, j.stop)?)
            }
        })
    }

    /// Connects the controller's end and runs `f` on the link with the plant's vehicle description.
    /// `node_name` replaces iceoryx2's node name `quadstep-ctrl-<instance>` (a foreign controller's
    /// stand-in in tests); Zenoh has no node names and ignores it.
    pub fn connect_ctrl<F: OnCtrlLink>(
        &self,
        j: &Joining,
        node_name: Option<&str>,
        f: F,
    ) -> Result<F::Output, TransportError> {
        Ok(match self {
            Transport::Iceoryx2 => {
                let link = match node_name {
                    Some(n) => CtrlLink::connect_ctrl_as(j.instance, n, j.version, j.startup, j.stop)?,
                    None => CtrlLink::connect_ctrl(j.instance, j.version, j.startup, j.stop)?,
                };
                let v = link.vehicle();
                f.go(link, v)
            }
            Transport::Zenoh(z) => {
                let link = ZenohCtrl::connect_ctrl(j.instance, z, j.version, j.startup, j.stop)?;
                let v = link.vehicle();
                f.go(link, v)
            }
        })
    }
}

impl PlantHandshake for PlantLink {
    fn peer_hello(&self) -> Hello {
        PlantLink::peer_hello(self)
    }

    fn vehicle_read(&self) -> (bool, String) {
        let readers = self.vehicle_readers();
        (
            readers >= 1,
            format!("{readers} reader(s) of quadstep/{}/vehicle when the data services opened", self.instance()),
        )
    }
}

impl PlantHandshake for ZenohPlant {
    fn peer_hello(&self) -> Hello {
        ZenohPlant::peer_hello(self)
    }

    fn vehicle_read(&self) -> (bool, String) {
        let asked = self.vehicle_queries();
        (
            asked >= 1,
            format!("{asked} quer(ies) of quadstep/{}/vehicle answered before the data flowed", self.instance()),
        )
    }
}
