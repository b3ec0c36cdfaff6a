//! What a flight reports: the merged report of both processes (`report.json`), each side's part
//! of it, the periodic status lines, and whether the flight completed.

use super::*;

/// One periodic status line of a long run.
#[derive(Debug, Clone, Serialize)]
pub struct StatusLine {
    /// Seconds since the launch.
    pub t_s: f64,
    /// Ticks run so far.
    pub ticks: u64,
    /// Deadline misses so far.
    pub deadline_misses: u64,
    /// Resident set size of the plant (KiB).
    pub rss_plant_kib: Option<u64>,
    /// Resident set size of the controller (KiB).
    pub rss_ctrl_kib: Option<u64>,
}

/// VmRSS of a process (KiB).
pub fn rss_kib(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines().find(|l| l.starts_with("VmRSS:"))?.split_whitespace().nth(1)?.parse().ok()
}

/// The latency histograms of a run, percentiles in ns (`T = Option<Percentiles>` in `report.json`,
/// where a histogram of a process that died is absent).
#[derive(Debug, Clone, Serialize)]
pub struct Latencies<T = Percentiles> {
    /// Controller: sample received → command published.
    pub compute: T,
    /// Plant: sample published → command received.
    pub round_trip: T,
    /// Controller: sample stamp → receipt.
    pub one_way: T,
    /// Plant: wake − t_k (real-time pace).
    pub wake_lateness: T,
    /// Plant: deadline − command arrival (real-time pace).
    pub slack: T,
}

/// The real-time set-up of both processes (`B = Option<bool>`, `G = Option<Granted>` in
/// `report.json`, where the set-up of a process that died is unknown).
#[derive(Debug, Clone, Serialize)]
pub struct RealtimeReport<B = bool, G = Granted> {
    /// Both processes pinned.
    pub pinned: B,
    /// Both granted SCHED_FIFO.
    pub sched_fifo: B,
    /// Both granted mlockall.
    pub mlockall: B,
    /// The plant's steps.
    pub plant: G,
    /// The controller's steps.
    pub ctrl: G,
}

/// One run in which both processes lived and wrote their results: what `compare` and `bench`
/// read ([`fly`]). `report.json` is a [`RunReport`], which also represents a side that died.
#[derive(Debug, Clone, Serialize)]
pub struct FlyReport {
    /// Controller name.
    pub controller: &'static str,
    /// The vehicle flown: `planar` or `quad`.
    pub vehicle: &'static str,
    /// free or realtime.
    pub pace: &'static str,
    /// Wait strategy (plant/ctrl when they differ, else one word).
    pub wait: String,
    /// The iceoryx2 instance.
    pub instance: String,
    /// Ticks run.
    pub ticks: u64,
    /// x-RMSE of the true flight (m).
    pub rmse_x: f64,
    /// y-RMSE (m), the quad's only.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rmse_y: Option<f64>,
    /// z-RMSE (m).
    pub rmse_z: f64,
    /// Commands that arrived in time.
    pub on_time: u64,
    /// Deadline misses (command held).
    pub deadline_misses: u64,
    /// Stale commands dropped.
    pub stale_commands: u64,
    /// Latency percentiles (ns).
    pub latency_ns: Latencies,
    /// Real-time set-up.
    pub realtime: RealtimeReport,
    /// Ticks per second of the loop.
    pub ticks_per_s: f64,
    /// Simulated time over wall time.
    pub realtime_factor: f64,
    /// The plant's full result.
    pub plant: PlantResult,
    /// The controller's full result.
    pub ctrl: CtrlResult,
    /// Exit code of the plant.
    pub plant_exit: Option<i32>,
    /// Exit code of the controller.
    pub ctrl_exit: Option<i32>,
    /// The run folder.
    pub out: PathBuf,
    /// The launcher was stopped by SIGINT/SIGTERM (and told both processes).
    pub interrupted: bool,
    /// Periodic status lines (`report_every`).
    pub status: Vec<StatusLine>,
}

/// How one child process ended, as the launcher saw it.
#[derive(Debug, Clone, Serialize)]
pub struct ProcessReport {
    /// Its pid.
    pub pid: u32,
    /// Its exit code, when it exited (rather than being killed by a signal).
    pub exit_code: Option<i32>,
    /// The signal that killed it, by name (e.g. "SIGKILL"), when one did.
    pub signal: Option<String>,
    /// That signal was sent by the launcher (its watchdog, forwarding SIGINT/SIGTERM, or stopping
    /// the peer of a process that refused to start).
    pub killed_by_launcher: bool,
    /// Its result file (`plant.json` or `ctrl.json`).
    pub result_file: String,
    /// It left no readable result file.
    pub result_missing: bool,
    /// Why its result file could not be read, when it exists but did not read back.
    pub result_error: Option<String>,
    /// It died: killed by a signal the launcher did not send, or ended without its result.
    pub died: bool,
    /// Its last lines on stderr (forwarded to the launcher's stderr as they came).
    pub stderr_tail: Vec<String>,
}

impl ProcessReport {
    /// "DIED (SIGKILL)", "KILLED by the launcher (SIGKILL)", "DIED (exit 1)", or "exit 0".
    pub fn state(&self) -> String {
        match (&self.signal, self.exit_code) {
            (Some(s), _) if self.killed_by_launcher => format!("KILLED by the launcher ({s})"),
            (Some(s), _) => format!("DIED ({s})"),
            (None, Some(c)) if self.died => format!("DIED (exit {c})"),
            (None, Some(c)) => format!("exit {c}"),
            (None, None) => "DIED".to_string(),
        }
    }

    fn killed_by_foreign_signal(&self) -> bool {
        self.signal.is_some() && !self.killed_by_launcher
    }
}

/// Both children of a run.
#[derive(Debug, Clone, Serialize)]
pub struct Processes {
    /// The plant process.
    pub plant: ProcessReport,
    /// The controller process.
    pub ctrl: ProcessReport,
}

/// `report.json`: one run of both processes. A process that died without its results has
/// `null` results (`plant`/`ctrl`) and `null` in every figure that only it measured: the flight
/// metrics and tick accounting come from what the plant applied and measured, never from the
/// controller's telemetry. `processes` says how each process ended.
#[derive(Debug, Clone, Serialize)]
pub struct RunReport {
    /// Controller name.
    pub controller: &'static str,
    /// Whether `controller` names what `controller_cmd` ran (quadstep's own flight stack).
    #[serde(skip)]
    pub controller_named: bool,
    /// The vehicle flown: `planar` or `quad`.
    pub vehicle: &'static str,
    /// free or realtime.
    pub pace: &'static str,
    /// Wait strategy (plant/ctrl when they differ, else one word).
    pub wait: String,
    /// The iceoryx2 instance.
    pub instance: String,
    /// The host the run was taken on (what `quadstep doctor` reads), to compare two runs' figures.
    pub host: crate::doctor::host::HostProfile,
    /// Ticks run (plant).
    pub ticks: Option<u64>,
    /// x-RMSE of the true flight (m) (plant).
    pub rmse_x: Option<f64>,
    /// y-RMSE (m) (plant), the quad's only.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rmse_y: Option<f64>,
    /// z-RMSE (m) (plant).
    pub rmse_z: Option<f64>,
    /// Commands that arrived in time (plant).
    pub on_time: Option<u64>,
    /// Deadline misses, command held (plant).
    pub deadline_misses: Option<u64>,
    /// Stale commands dropped (plant).
    pub stale_commands: Option<u64>,
    /// Latency percentiles (ns), each from the process that measured it.
    pub latency_ns: Latencies<Option<Percentiles>>,
    /// With Betaflight as the flight stack: its latency, the plant's Sample published → the
    /// firmware's motor packet received by the adapter (ns; from `betaflight.json`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub flight_stack_ns: Option<Percentiles>,
    /// Real-time set-up (`pinned` etc. are null when unknown).
    pub realtime: RealtimeReport<Option<bool>, Option<Granted>>,
    /// Ticks per second of the loop (plant).
    pub ticks_per_s: Option<f64>,
    /// Simulated time over wall time (plant).
    pub realtime_factor: Option<f64>,
    /// The plant's full result; null when it left none.
    pub plant: Option<PlantResult>,
    /// The controller's full result; null when it left none.
    pub ctrl: Option<CtrlResult>,
    /// Exit code of the plant (null when a signal killed it).
    pub plant_exit: Option<i32>,
    /// Exit code of the controller (null when a signal killed it).
    pub ctrl_exit: Option<i32>,
    /// How each process ended.
    pub processes: Processes,
    /// What the launcher drew from the records (null until written).
    pub outputs: Option<RunOutputs>,
    /// The run folder.
    pub out: PathBuf,
    /// The launcher was stopped by SIGINT/SIGTERM (and told both processes).
    pub interrupted: bool,
    /// Your controller's command (`--controller-cmd`), as it was run; null for quadstep's own.
    pub controller_cmd: Option<String>,
    /// Periodic status lines (`report_every`).
    pub status: Vec<StatusLine>,
}

/// Both of a three-valued "and": false when either is known false, unknown when one is unknown.
pub(super) fn and3(a: Option<bool>, b: Option<bool>) -> Option<bool> {
    match (a, b) {
        (Some(false), _) | (_, Some(false)) => Some(false),
        (Some(true), Some(true)) => Some(true),
        _ => None,
    }
}

impl RunReport {
    /// The exit code of `quadstep fly` for this run: 5 when the launcher was interrupted, 3 when a
    /// process died by a signal the launcher did not send, else the worst exit code of the two
    /// (0 done, 3 peer died, 5 signal, 6 peer stopped; 1 for an unknown code or a missing result).
    pub fn exit_code(&self) -> u8 {
        if self.interrupted {
            return EXIT_SIGNAL;
        }
        let procs = [&self.processes.plant, &self.processes.ctrl];
        if procs.iter().any(|p| p.killed_by_foreign_signal()) {
            return EXIT_PEER_DEAD;
        }
        procs
            .iter()
            .map(|p| {
                let c = match p.exit_code {
                    Some(c) if (0..=6).contains(&c) => c as u8,
                    _ => EXIT_OTHER,
                };
                if p.result_missing {
                    c.max(EXIT_OTHER)
                } else {
                    c
                }
            })
            .max()
            .unwrap_or(EXIT_OTHER)
    }

    /// "the plant DIED (SIGKILL), no results" for each process without results; empty when both wrote theirs.
    pub fn dead_sides(&self) -> Vec<String> {
        let mut v = Vec::new();
        for (name, p) in [("the plant", &self.processes.plant), ("the controller", &self.processes.ctrl)] {
            if p.died {
                let what = if p.result_missing { "no results" } else { "after writing its results" };
                v.push(format!("{name} {}, {what}", p.state()));
            }
        }
        v
    }

    /// The run as a [`FlyReport`] when both processes wrote their results; otherwise an
    /// [`ExitError`] with this run's exit code (3 when a process died by a signal) naming the dead side.
    pub fn complete(self) -> Result<FlyReport, ExitError> {
        let code = self.exit_code().max(EXIT_OTHER);
        let dead = self.dead_sides();
        let RunReport {
            controller,
            vehicle,
            pace,
            wait,
            instance,
            ticks_per_s,
            realtime_factor,
            plant,
            ctrl,
            plant_exit,
            ctrl_exit,
            out,
            interrupted,
            status,
            ..
        } = self;
        let (Some(p), Some(c)) = (plant, ctrl) else {
            return Err(ExitError {
                code,
                message: format!(
                    "{controller} flight in {}: {}; report.json and what the other side wrote are there",
                    out.display(),
                    if dead.is_empty() { "a process left no results".to_string() } else { dead.join("; ") }
                ),
            });
        };
        Ok(FlyReport {
            controller,
            vehicle,
            pace,
            wait,
            instance,
            ticks: p.ticks,
            rmse_x: p.metrics.rmse_x,
            rmse_y: p.metrics.rmse_y,
            rmse_z: p.metrics.rmse_z,
            on_time: p.on_time,
            deadline_misses: p.deadline_misses,
            stale_commands: p.stale_commands,
            latency_ns: Latencies {
                compute: c.compute,
                round_trip: p.round_trip,
                one_way: c.one_way,
                wake_lateness: p.wake_lateness,
                slack: p.slack,
            },
            realtime: RealtimeReport {
                pinned: p.realtime.pinned && c.realtime.pinned,
                sched_fifo: p.realtime.sched_fifo && c.realtime.sched_fifo,
                mlockall: p.realtime.mlockall && c.realtime.mlockall,
                plant: p.realtime.clone(),
                ctrl: c.realtime.clone(),
            },
            ticks_per_s: ticks_per_s.unwrap_or(0.0),
            realtime_factor: realtime_factor.unwrap_or(0.0),
            plant: p,
            ctrl: c,
            plant_exit,
            ctrl_exit,
            out,
            interrupted,
            status,
        })
    }
}
