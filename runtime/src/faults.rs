//! The injection of a scenario's faults by the clock master: the timed faults that
//! `common::faults` describes, resolved to ticks, with the rings the delays need and the signals
//! a controller stall or kill sends (the description, its validation and its counts live in the
//! contract, so a config is checked wherever it is loaded).
//!
//! The tick path ([`Faults`]'s methods) allocates nothing: windows and rings are made in
//! [`Faults::new`].

use common::config::VehicleKind;
pub use common::faults::*;
use common::wire::{Command, Slots};

#[derive(Debug, Clone, Copy)]
struct Active {
    kind: FaultKind,
    k0: u64,
    k1: u64,
    t0: f64,
    /// The wire slots a sensor fault acts on (empty for the rest).
    slots: &'static [usize],
    value: Option<f64>,
    rotor: usize,
    ticks: u64,
    force: [f64; 3],
    /// `sensor_stuck` without a value: the reading at onset, per slot.
    stuck: Option<Slots>,
    /// A real signal was sent at onset (SIGCONT is owed at the end of a stall).
    signalled: bool,
}

impl Active {
    #[inline]
    fn on(&self, k: u64) -> bool {
        k >= self.k0 && k < self.k1
    }
}

/// The faults of one run, resolved to ticks, with the rings the delays need.
#[derive(Debug, Clone)]
pub struct Faults {
    items: Vec<Active>,
    /// Real-time pace: a stall or kill of a controller process is done with signals.
    realtime: bool,
    h: f64,
    /// `delay_samples`: the last readings, by tick modulo the length.
    readings: Vec<Slots>,
    /// `delay_commands`: the withheld commands, by tick modulo the length.
    withheld: Vec<Option<Command>>,
    counts: FaultCounts,
}

impl Faults {
    /// The faults of `faults` (validated) for the planar vehicle, steps of `h`; `realtime`:
    /// real-time pace.
    pub fn new(faults: &[FaultConfig], h: f64, realtime: bool) -> Self {
        Self::for_vehicle(faults, h, realtime, VehicleKind::Planar)
    }

    /// [`Faults::new`] for a vehicle of `kind`: a sensor fault acts on the wire slots its
    /// `state` names on that vehicle (`StateField::slots`).
    pub fn for_vehicle(faults: &[FaultConfig], h: f64, realtime: bool, kind: VehicleKind) -> Self {
        let items: Vec<Active> = faults
            .iter()
            .map(|f| {
                let (k0, k1) = f.window(h);
                Active {
                    kind: f.kind,
                    k0,
                    k1,
                    t0: k0 as f64 * h,
                    // Validated (`FaultConfig::validate_with`): the field is one of this vehicle's.
                    slots: f.state.and_then(|s| s.slots(kind)).unwrap_or(&[]),
                    value: f.value,
                    // Validated (`FaultConfig::validate_with`): 1 to the vehicle's rotor count for the
                    // rotor faults (numbered from 1, as the config and Betaflight number motors).
                    rotor: f.rotor.map_or(0, |r| usize::from(r.max(1)) - 1).min(3),
                    ticks: f.ticks.unwrap_or(0),
                    force: f.force.unwrap_or([0.0; 3]),
                    stuck: None,
                    signalled: false,
                }
            })
            .collect();
        let delay = |kind| items.iter().filter(|a| a.kind == kind).map(|a| a.ticks).max().unwrap_or(0);
        let (ds, dc) = (delay(FaultKind::DelaySamples), delay(FaultKind::DelayCommands));
        Self {
            realtime,
            h,
            readings: vec![Slots::default(); if ds > 0 { ds as usize + 1 } else { 0 }],
            withheld: vec![None; if dc > 0 { dc as usize + 1 } else { 0 }],
            items,
            counts: FaultCounts::default(),
        }
    }

    /// No faults.
    pub fn none() -> Self {
        Self::new(&[], 1e-3, false)
    }

    /// Whether there are any.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// What they did so far.
    pub fn counts(&self) -> FaultCounts {
        self.counts
    }

    /// Whether a fault is active at tick k (counted once per tick by [`Faults::begin`]).
    #[inline]
    pub fn active(&self, k: u64) -> bool {
        self.items.iter().any(|a| a.on(k))
    }

    /// Starts tick k: counts it, and at real-time pace with a controller process `peer_pid`,
    /// sends the signals of a stall or kill starting or ending now. True when a fault is active.
    #[inline]
    pub fn begin(&mut self, k: u64, peer_pid: Option<u32>) -> bool {
        let mut any = false;
        for a in self.items.iter_mut() {
            let on = a.on(k);
            any |= on;
            if !matches!(a.kind, FaultKind::ControllerStall | FaultKind::ControllerKill) {
                continue;
            }
            if on && !a.signalled && self.realtime {
                if let Some(pid) = peer_pid {
                    let sig = if a.kind == FaultKind::ControllerStall { libc::SIGSTOP } else { libc::SIGKILL };
                    // SAFETY: kill(2) with a pid from the controller's greeting and a constant signal.
                    if unsafe { libc::kill(pid as libc::pid_t, sig) } == 0 {
                        a.signalled = true;
                        self.counts.signals_sent += 1;
                    }
                }
            } else if !on && a.signalled && a.kind == FaultKind::ControllerStall {
                a.signalled = false;
                if let Some(pid) = peer_pid {
                    // SAFETY: as above.
                    if unsafe { libc::kill(pid as libc::pid_t, libc::SIGCONT) } == 0 {
                        self.counts.signals_sent += 1;
                    }
                }
            }
        }
        if any {
            self.counts.fault_ticks += 1;
        }
        any
    }

    /// The run ends: a controller stopped by a stall is let go (SIGCONT).
    pub fn release(&mut self, peer_pid: Option<u32>) {
        for a in self.items.iter_mut().filter(|a| a.signalled && a.kind == FaultKind::ControllerStall) {
            a.signalled = false;
            if let Some(pid) = peer_pid {
                // SAFETY: kill(2) with a pid from the controller's greeting and a constant signal.
                if unsafe { libc::kill(pid as libc::pid_t, libc::SIGCONT) } == 0 {
                    self.counts.signals_sent += 1;
                }
            }
        }
    }

    /// Whether the faults need the vehicle's truth at sample time (`sensor_noise`).
    pub fn needs_truth(&self) -> bool {
        self.items.iter().any(|a| a.kind == FaultKind::SensorNoise)
    }

    /// The sensor faults and `delay_samples` of tick k at t on the reading `y`; `truth` is the
    /// true state at t when the vehicle knows it (`sensor_noise` needs it).
    #[inline]
    pub fn measure(&mut self, k: u64, t: f64, truth: Option<&Slots>, y: &mut Slots) {
        for a in self.items.iter_mut() {
            if !a.kind.is_sensor() {
                continue;
            }
            if !a.on(k) {
                if k >= a.k1 {
                    a.stuck = None;
                }
                continue;
            }
            if a.kind == FaultKind::SensorStuck && a.value.is_none() && a.stuck.is_none() {
                a.stuck = Some(*y);
            }
            for &i in a.slots {
                let v = y[i];
                let w = match a.kind {
                    FaultKind::SensorStuck => a.value.unwrap_or_else(|| a.stuck.map_or(v, |s| s[i])),
                    FaultKind::SensorDrift => v + a.value.unwrap_or(0.0) * (t - a.t0),
                    FaultKind::SensorBias => v + a.value.unwrap_or(0.0),
                    FaultKind::SensorDropout => f64::NAN,
                    // Without the truth (a vehicle that cannot know it) the reading is left as it is.
                    _ => truth.map_or(v, |x| x[i] + a.value.unwrap_or(1.0) * (v - x[i])),
                };
                y[i] = w;
            }
        }
        if !self.readings.is_empty() {
            let n = self.readings.len() as u64;
            self.readings[(k % n) as usize] = *y;
            if let Some(d) =
                self.items.iter().filter(|a| a.kind == FaultKind::DelaySamples && a.on(k)).map(|a| a.ticks).max()
            {
                // Before tick `d` there is no older reading than tick 0's.
                let j = k.saturating_sub(d);
                *y = self.readings[(j % n) as usize];
            }
        }
    }

    /// Whether tick k's sample is not published (`drop_samples`; a stall or kill not done with a
    /// signal: free pace, or a link with no controller process), counted.
    #[inline]
    pub fn drop_sample(&mut self, k: u64) -> bool {
        let drop = self.items.iter().any(|a| {
            a.on(k)
                && match a.kind {
                    FaultKind::DropSamples => true,
                    FaultKind::ControllerStall | FaultKind::ControllerKill => !a.signalled,
                    _ => false,
                }
        });
        if drop {
            self.counts.samples_dropped += 1;
        }
        drop
    }

    /// The link faults of tick k on the accepted command `got`: `None` when it is lost or withheld.
    /// Also returns the command withheld `ticks` before, arriving now (to be applied late).
    #[inline]
    pub fn command<T: Copy>(&mut self, k: u64, got: Option<(Command, T)>) -> (Option<(Command, T)>, Option<Command>) {
        let mut released = None;
        if !self.withheld.is_empty() {
            let n = self.withheld.len() as u64;
            // What was withheld n − 1.. ticks ago by the longest delay is released at its time.
            for a in self.items.iter().filter(|a| a.kind == FaultKind::DelayCommands) {
                if let Some(j) = k.checked_sub(a.ticks) {
                    if a.on(j) {
                        released = self.withheld[(j % n) as usize].take();
                    }
                }
            }
        }
        let Some((c, at)) = got else { return (None, released) };
        let mut lost = false;
        let mut delayed = false;
        for a in self.items.iter().filter(|a| a.on(k)) {
            match a.kind {
                FaultKind::DropCommands => lost = true,
                FaultKind::DelayCommands => delayed = true,
                _ => {}
            }
        }
        if released.is_some() {
            self.counts.commands_applied_late += 1;
        }
        if lost {
            self.counts.commands_lost += 1;
            return (None, released);
        }
        if delayed {
            let n = self.withheld.len() as u64;
            self.withheld[(k % n) as usize] = Some(c);
            self.counts.commands_delayed += 1;
            return (None, released);
        }
        (Some((c, at)), released)
    }

    /// What the faults of tick k do to the vehicle.
    #[inline]
    pub fn effects(&self, k: u64) -> Effects {
        let mut e = Effects::NONE;
        for a in self.items.iter().filter(|a| a.on(k)) {
            match a.kind {
                FaultKind::RotorLoss => e.thrust[a.rotor] *= 1.0 - a.value.unwrap_or(0.0),
                FaultKind::RotorStop => e.thrust[a.rotor] = 0.0,
                FaultKind::Gust => {
                    for (g, f) in e.gust.iter_mut().zip(a.force) {
                        *g += f;
                    }
                }
                _ => {}
            }
        }
        e
    }

    /// The step these faults were resolved for (s).
    pub fn h(&self) -> f64 {
        self.h
    }
}
#[cfg(test)]
mod tests {
    use super::*;
    use common::State;

    #[test]
    fn windows_are_by_tick_and_sensor_faults_do_what_they_say() {
        let h = 1e-3;
        let f = |kind, state, value| FaultConfig {
            state: Some(state),
            value,
            ..FaultConfig::new(kind, 0.010, Some(0.005))
        };
        let mut fs = Faults::new(
            &[
                f(FaultKind::SensorStuck, StateField::X, None),
                f(FaultKind::SensorBias, StateField::Z, Some(0.5)),
                f(FaultKind::SensorDropout, StateField::Theta, None),
                f(FaultKind::SensorNoise, StateField::Xdot, Some(0.0)),
            ],
            h,
            false,
        );
        let truth = State { xdot: 7.0, ..State::default() }.to_slots();
        let mut stuck_at = None;
        for k in 0..30u64 {
            let mut slots = State { x: k as f64, z: 1.0, theta: 0.1, xdot: 7.5, ..State::default() }.to_slots();
            let on = fs.begin(k, None);
            fs.measure(k, k as f64 * h, Some(&truth), &mut slots);
            let y = State::from_slots(&slots);
            assert_eq!(on, (10..15).contains(&k), "tick {k}");
            if on {
                let s = *stuck_at.get_or_insert(y.x);
                assert_eq!((y.x, y.z, y.xdot), (s, 1.5, 7.0), "tick {k}");
                assert!(y.theta.is_nan());
            } else {
                assert_eq!((y.x, y.z, y.theta, y.xdot), (k as f64, 1.0, 0.1, 7.5), "tick {k}");
            }
        }
        assert_eq!(stuck_at, Some(10.0));
        assert_eq!(fs.counts().fault_ticks, 5);
    }

    #[test]
    fn the_quads_sensor_faults_act_on_its_own_slots() {
        let h = 1e-3;
        let f = |kind, state, value| FaultConfig {
            state: Some(state),
            value,
            ..FaultConfig::new(kind, 0.002, Some(0.002))
        };
        let quad = VehicleKind::Quad;
        let mut fs = Faults::for_vehicle(
            &[
                f(FaultKind::SensorBias, StateField::Y, Some(0.25)),
                f(FaultKind::SensorDropout, StateField::Attitude, None),
                f(FaultKind::SensorDrift, StateField::R, Some(10.0)),
                f(FaultKind::SensorStuck, StateField::Velocity, None),
            ],
            h,
            false,
            quad,
        );
        for k in 0..6u64 {
            let mut y: Slots = std::array::from_fn(|i| i as f64 + k as f64 * 100.0);
            fs.begin(k, None);
            fs.measure(k, k as f64 * h, None, &mut y);
            let base: Slots = std::array::from_fn(|i| i as f64 + k as f64 * 100.0);
            if (2..4).contains(&k) {
                assert_eq!(y[1], base[1] + 0.25, "y biased, tick {k}");
                assert!(y[6..10].iter().all(|q| q.is_nan()), "the quaternion dropped out whole, tick {k}");
                assert_eq!(y[3..6], [203.0, 204.0, 205.0], "the velocity held at its onset reading, tick {k}");
                let drift = 10.0 * (k as f64 - 2.0) * h;
                assert!((y[12] - (base[12] + drift)).abs() < 1e-12, "r drifts, tick {k}");
                // The rest reads as it is: x, z, p, q.
                for i in [0, 2, 10, 11] {
                    assert_eq!(y[i], base[i], "slot {i}, tick {k}");
                }
            } else {
                assert_eq!(y, base, "tick {k}");
            }
        }
        // A planar name on the quad acts on nothing (its config refuses it by field first).
        let mut none = Faults::for_vehicle(&[f(FaultKind::SensorBias, StateField::Theta, Some(1.0))], h, false, quad);
        let mut y = Slots::default();
        none.begin(2, None);
        none.measure(2, 0.002, None, &mut y);
        assert_eq!(y, Slots::default());
    }

    #[test]
    fn delayed_samples_carry_old_readings_and_delayed_commands_come_back_stale() {
        let h = 1e-3;
        let mut fs = Faults::new(
            &[
                FaultConfig { ticks: Some(3), ..FaultConfig::new(FaultKind::DelaySamples, 0.005, Some(0.010)) },
                FaultConfig { ticks: Some(2), ..FaultConfig::new(FaultKind::DelayCommands, 0.020, Some(0.004)) },
            ],
            h,
            false,
        );
        let mut released = Vec::new();
        for k in 0..40u64 {
            let mut slots = State { x: k as f64, ..State::default() }.to_slots();
            fs.begin(k, None);
            fs.measure(k, k as f64 * h, None, &mut slots);
            let y = State::from_slots(&slots);
            let want = if (5..15).contains(&k) { k - 3 } else { k };
            assert_eq!(y.x, want as f64, "tick {k}");
            let c = Command { header: common::wire::Header::new(k, 0, 0), ..Command::default() };
            let (got, back) = fs.command(k, Some((c, ())));
            assert_eq!(got.is_none(), (20..24).contains(&k), "tick {k}");
            if let Some(b) = back {
                released.push((k, b.header.tick));
            }
        }
        assert_eq!(released, vec![(22, 20), (23, 21), (24, 22), (25, 23)]);
        assert_eq!(fs.counts().commands_delayed, 4);
    }

    #[test]
    fn rotor_faults_and_gusts_add_up_only_inside_their_windows() {
        let mut fs = Faults::new(
            &[
                FaultConfig { rotor: Some(2), value: Some(0.3), ..FaultConfig::new(FaultKind::RotorLoss, 0.0, None) },
                FaultConfig { force: Some([1.0, -2.0, 0.1]), ..FaultConfig::new(FaultKind::Gust, 0.002, Some(0.001)) },
            ],
            1e-3,
            false,
        );
        assert_eq!(fs.effects(0), Effects { thrust: [1.0, 0.7, 1.0, 1.0], gust: [0.0; 3] });
        assert_eq!(fs.effects(2), Effects { thrust: [1.0, 0.7, 1.0, 1.0], gust: [1.0, -2.0, 0.1] });
        assert_eq!(fs.effects(3).gust, [0.0; 3]);
        // Each of the quad's four rotors is its own: rotor 3 and rotor 4 are not rotor 1.
        for (n, want) in [(1u8, [0.5, 1.0, 1.0, 1.0]), (3, [1.0, 1.0, 0.5, 1.0]), (4, [1.0, 1.0, 1.0, 0.5])] {
            let r =
                FaultConfig { rotor: Some(n), value: Some(0.5), ..FaultConfig::new(FaultKind::RotorLoss, 0.0, None) };
            assert_eq!(Faults::new(&[r], 1e-3, false).effects(0).thrust, want, "rotor {n}");
        }
        let stop = FaultConfig { rotor: Some(4), ..FaultConfig::new(FaultKind::RotorStop, 0.0, None) };
        assert_eq!(Faults::new(&[stop], 1e-3, false).effects(0).thrust, [1.0, 1.0, 1.0, 0.0]);
        // A stall at free pace is flown as samples the controller never gets.
        let mut st = Faults::new(&[FaultConfig::new(FaultKind::ControllerStall, 0.001, Some(0.002))], 1e-3, false);
        let lost: Vec<u64> = (0..5)
            .filter(|&k| {
                st.begin(k, Some(1));
                st.drop_sample(k)
            })
            .collect();
        assert_eq!(lost, vec![1, 2]);
        assert_eq!(st.counts().signals_sent, 0, "no signal at free pace");
        fs.release(None);
    }
}
