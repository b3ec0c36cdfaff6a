//! The `quadstep` command line: `sim` flies in-process; `fly` launches the two processes;
//! `plant` and `ctrl` are the roles `fly` re-executes this binary in; `bench` measures every
//! transport variant, with its hidden helper roles `shm-echo`, `iox-echo` and `sock-ctrl`.
//!
//! The flags are typed: a choice is the config's own enum (`--controller`, `--pace`, `--wait`
//! take `ControllerKind`, `Pace`, `WaitStrategy`), so clap names the flag and lists the allowed
//! values on bad input. Each command resolves its config once (`fly` and `soak` through
//! [`crate::launcher::resolve_config`]) and passes that one value down.

use std::path::PathBuf;
use std::process::ExitCode;

use crate::launcher::{launch, summary_text, ExitError, FlyOptions, RunReport};
use crate::report::{table3_text, SeedSummary};
use crate::sim::Keep;
use anyhow::{Context, Result};
use clap::builder::PossibleValue;
use clap::{Args, Parser, Subcommand, ValueEnum};
use common::config::{Config, ConfigArgs, ControllerKind, Pace, WaitStrategy};
use runtime::outcome::{EXIT_CONFIG, EXIT_OTHER};

#[derive(Parser)]
#[command(name = "quadstep", version, about = "Planar quadrotor plant and AIBC controller in lockstep")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Launch plant and controller as two processes for one flight and print the results.
    Fly(FlyArgs),
    /// Replay a run folder's recorded samples through its controller and check every command bit for bit.
    Replay {
        /// The run folder (with config.toml and ctrl_record.bin).
        dir: PathBuf,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Fly all three controllers as two processes each and print the Table 3 analogue and latencies.
    Compare(CompareArgs),
    /// A long real-time run that prints ticks, misses and RSS every minute.
    Soak(SoakArgs),
    /// Benchmark every transport variant of the lockstep tick and print one table.
    Bench(crate::benchmarks::BenchArgs),
    /// Echo helper of `bench` over a raw shared page.
    #[command(hide = true)]
    ShmEcho(crate::benchmarks::ShmEchoArgs),
    /// Echo helper of `bench` over iceoryx2.
    #[command(hide = true)]
    IoxEcho(crate::benchmarks::IoxEchoArgs),
    /// Socket controller helper of `bench` (UDS or UDP).
    #[command(hide = true)]
    SockCtrl(crate::benchmarks::SockCtrlArgs),
    /// The plant role (what `plant-proc` runs); used by `fly`.
    #[command(hide = true)]
    Plant(plant_proc::cli::PlantArgs),
    /// The controller role (what `ctrl-proc` runs); used by `fly`.
    #[command(hide = true)]
    Ctrl(ctrl_proc::cli::CtrlArgs),
    /// Betaflight SITL as the flight stack: a controller process that boots and arms the
    /// firmware, hands it each Sample and answers with its motors, a position loop above it.
    Betaflight(flight_stack::cli::BetaflightArgs),
    /// Fly in-process and print the Table 3 analogue beside the paper's numbers.
    Sim(SimArgs),
    /// Play the plant against the controller that joins INSTANCE and check every rule of PROTOCOL.md.
    Conform(ConformArgs),
    /// Run scenario files (faults and pass criteria) over seeds and repeats; a table, JUnit XML.
    Test(TestArgs),
    /// Combine the shards of `sim --shard i/n --out DIR` into the table of one run.
    Merge(MergeArgs),
    /// Print the config a run would use, as TOML (every field, with its value).
    Config {
        #[command(flatten)]
        config: ConfigArgs,
        /// Print the built-in defaults, ignoring --config and --set.
        #[arg(long)]
        defaults: bool,
    },
    /// List this user's instances running now: who is in, since when, how far they are.
    Ls {
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Check whether this computer can hold the loop's deadline, and what to change if not.
    Doctor {
        #[command(flatten)]
        config: ConfigArgs,
        #[command(flatten)]
        args: crate::doctor::DoctorArgs,
    },
}

/// `--controller-cmd`: a shell command, not an empty one (which would run nothing and leave the
/// plant waiting).
fn a_command(s: &str) -> Result<String, String> {
    match s.trim().is_empty() {
        true => Err("an empty command: give the shell command that starts your controller".into()),
        false => Ok(s.to_string()),
    }
}

/// `--seeds` of `test`: N (a count, as in `sim`), A..B (B excluded) or A..=B.
#[derive(Debug, Clone)]
struct SeedList(crate::scenario::Seeds);

fn seed_list(s: &str) -> Result<SeedList, String> {
    crate::scenario::parse_seeds(s).map(SeedList)
}

#[derive(Args)]
struct TestArgs {
    /// Scenario files, or folders of them (every *.toml inside, by name).
    #[arg(required = true, value_name = "FILE|DIR")]
    paths: Vec<PathBuf>,
    /// Runs of each scenario per seed (at free pace they must be the same flight bit for bit).
    #[arg(long, default_value_t = 1)]
    repeat: u32,
    /// Seeds: N (N seeds from each scenario's sim.seed, as `sim --seeds N`), A..B (B excluded) or A..=B (default: sim.seed alone).
    #[arg(long, value_parser = seed_list)]
    seeds: Option<SeedList>,
    /// Flights at once (free pace; real-time flights run one at a time).
    #[arg(long, default_value_t = 1)]
    jobs: usize,
    /// free (the default for commands that fly many flights): in-process, deterministic;
    /// realtime: plant and controller as two processes.
    #[arg(long, value_enum, default_value_t = Pace::Free)]
    pace: Pace,
    /// Your controller instead of each scenario's: a shell command, as for `fly --controller-cmd`
    /// (every run then flies as two processes, at either pace).
    #[arg(long, value_name = "CMD", value_parser = a_command)]
    controller_cmd: Option<String>,
    /// betaflight: Betaflight SITL as every scenario's flight stack instead of its own law (real
    /// time, the quad's scenarios only; docs/betaflight.md).
    #[arg(long, value_enum, value_name = "betaflight")]
    controller: Option<TestController>,
    /// With --controller betaflight: the SITL binary (as for `fly --sitl`).
    #[arg(long, value_name = "PATH")]
    sitl: Option<PathBuf>,
    /// Real-time pace: run the loop SPEED times faster (0.5: half speed); every deadline scaled.
    #[arg(long)]
    speed: Option<f64>,
    /// Write JUnit XML here (a testcase per scenario, seed and repeat).
    #[arg(long, value_name = "OUT.xml")]
    junit: Option<PathBuf>,
    /// Folder of the run folders (default runs/<UTC time>-test).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Override one config field in every scenario (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
    /// Print the report as JSON instead of the table.
    #[arg(long)]
    json: bool,
    /// Only the scenarios that fly this vehicle (planar or quad, each file's sim.vehicle); to fly
    /// a scenario on another vehicle than its own, --set sim.vehicle=quad.
    #[arg(long, value_enum)]
    vehicle: Option<common::vehicle::Kind>,
}

/// `test --controller`: a flight stack in place of each scenario's law.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum TestController {
    /// Betaflight 4.6.0 SITL under the companion computer's position loop.
    Betaflight,
}

fn test_cmd(mut a: TestArgs) -> Result<ExitCode> {
    let refuse = |message: &str| -> Result<ExitCode> {
        Err(ExitError { code: runtime::outcome::EXIT_CONFIG, message: message.into() }.into())
    };
    match a.controller {
        Some(TestController::Betaflight) => {
            if a.controller_cmd.is_some() {
                return refuse("--controller betaflight runs its own controller command; drop --controller-cmd");
            }
            if a.pace != Pace::Realtime {
                return refuse("--controller betaflight: Betaflight runs on the wall clock; add --pace realtime");
            }
            if a.vehicle == Some(common::vehicle::Kind::Planar) {
                return refuse("--controller betaflight flies the quad (Betaflight's quad X): drop --vehicle planar");
            }
            // Betaflight flies the quad: its scenarios only, and 900 µs of the tick for the flight
            // stack, before the user's own --set.
            a.vehicle = Some(common::vehicle::Kind::Quad);
            a.sets.insert(0, "lockstep.budget_us=900".into());
            a.controller_cmd = Some(betaflight_cmd(a.sitl.as_deref(), None, None)?);
        }
        None if a.sitl.is_some() => return refuse("--sitl needs --controller betaflight"),
        None => {}
    }
    let o = crate::scenario::TestOptions {
        paths: a.paths,
        repeat: a.repeat,
        seeds: a.seeds.map(|s| s.0),
        jobs: a.jobs,
        pace: a.pace,
        speed: a.speed,
        sets: a.sets,
        out: a.out.unwrap_or_else(|| crate::launcher::stamped_dir("test")),
        junit: a.junit,
        controller_cmd: a.controller_cmd,
        controller_name: a.controller.map(|_| "betaflight"),
        vehicle: a.vehicle,
    };
    let r = crate::scenario::run_tests(&o)?;
    if a.json {
        crate::tell!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        crate::tell_raw!("{}", r.table());
    }
    Ok(if r.passed() { ExitCode::SUCCESS } else { ExitCode::from(EXIT_OTHER) })
}

#[derive(Args)]
struct ConformArgs {
    /// The iceoryx2 instance your controller joins (services quadstep/<instance>/…).
    #[arg(long, value_parser = common::wire::parse_instance)]
    instance: String,
    /// Free pace (every tick waited for; the default, as for every command that judges) or
    /// real-time pace (the budget judged too).
    #[arg(long, value_enum, default_value_t = Pace::Free)]
    pace: Pace,
    /// Ticks to fly.
    #[arg(long, default_value_t = 2001, value_parser = clap::value_parser!(u64).range(20..=10_000_000))]
    ticks: u64,
    /// The vehicle your controller flies: planar (the paper's) or quad (the 6-DoF quad, protocol
    /// v3's kind 2).
    #[arg(long, value_enum, default_value_t = common::vehicle::Kind::Planar)]
    vehicle: common::vehicle::Kind,
    /// Seconds to wait for a controller to join.
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u64).range(1..=600))]
    wait: u64,
    /// Print JSON instead of the table.
    #[arg(long)]
    json: bool,
    /// The transport your controller joins over (`--transport iceoryx2|zenoh`, `--listen`/`--connect
    /// ENDPOINT`, `--scout`), as for `plant-proc`: over Zenoh conform listens on tcp/0.0.0.0:7447.
    #[command(flatten)]
    transport: transports::TransportArgs,
}

fn conform_cmd(a: ConformArgs) -> Result<ExitCode> {
    let transport = a.transport.choice(runtime::link::Role::Plant)?;
    let o = crate::conform::ConformOptions {
        instance: a.instance,
        pace: a.pace,
        ticks: a.ticks,
        startup: std::time::Duration::from_secs(a.wait),
        transport,
        vehicle: a.vehicle,
    };
    crate::say!(
        "quadstep conform: playing the {} plant on instance `{}` ({} pace, {} ticks); start your controller on it",
        o.vehicle.name(),
        o.instance,
        if o.pace == Pace::Free { "free" } else { "real-time" },
        o.ticks
    );
    let r = crate::conform::conform(&o)?;
    if a.json {
        crate::tell!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        crate::tell_raw!("{}", r.table());
    }
    Ok(if r.passed() { ExitCode::SUCCESS } else { ExitCode::from(runtime::outcome::EXIT_OTHER) })
}

#[derive(Args)]
struct FlyArgs {
    #[command(flatten)]
    cfg: ConfigArgs,
    /// The vehicle the plant flies: planar (the paper's) or quad (the 6-DoF quad of `[quad]` on
    /// `[quad_trajectory]`); default: the config's sim.vehicle, planar.
    #[arg(long, value_enum)]
    vehicle: Option<common::vehicle::Kind>,
    /// Controller: aibc, ibc, cpid (default: the config's controller.kind, aibc), or betaflight
    /// (Betaflight SITL as the flight stack under a companion computer's position loop; the quad,
    /// real time; docs/betaflight.md).
    #[arg(long, value_enum)]
    controller: Option<FlyController>,
    /// With --controller betaflight: the Betaflight 4.6.0 SITL binary (default: $QUADSTEP_SITL,
    /// else target/betaflight-sitl/betaflight_4.6.0_SITL, where `bash .ci/betaflight-sitl` builds it).
    #[arg(long, value_name = "PATH")]
    sitl: Option<PathBuf>,
    /// With --controller betaflight: the receiver loses its link this many seconds into the
    /// flight (its failsafe flag), and Betaflight's own failsafe runs (docs/betaflight.md).
    #[arg(long, value_name = "SECONDS")]
    rc_lost_at: Option<f64>,
    /// With --controller betaflight: how long to wait for another run's SITL to end (one SITL per
    /// host: its ports are fixed) before giving up, naming it (default 60 s).
    #[arg(long, value_name = "SECONDS")]
    lock_wait: Option<f64>,
    /// free (as fast as possible, deterministic) or realtime (1 tick per h); default: the
    /// config's lockstep.pace, realtime.
    #[arg(long)]
    pace: Option<Pace>,
    /// For both processes: spin (busy-poll), block (sleep on the iceoryx2 event) or deadline (sleep
    /// until the message is due, spin a bounded window, then sleep on the event); default: the
    /// config's lockstep.plant_wait/ctrl_wait, deadline.
    #[arg(long)]
    wait: Option<WaitStrategy>,
    /// Flight duration in seconds (default: the config's sim.duration, 10 s).
    #[arg(long, conflicts_with = "ticks")]
    duration: Option<f64>,
    /// Number of ticks instead of a duration.
    #[arg(long)]
    ticks: Option<u64>,
    /// Run folder (default runs/<UTC time>-<controller>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// iceoryx2 instance (default: a fresh one per run).
    #[arg(long, value_parser = common::wire::parse_instance)]
    instance: Option<String>,
    /// Watchdog in seconds: kill both processes after this long.
    #[arg(long)]
    timeout: Option<f64>,
    /// Print report.json instead of the summary.
    #[arg(long)]
    json: bool,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
    #[command(flatten)]
    live: live::LiveArgs,
    /// Transport of the two processes: iceoryx2 (shared memory) or zenoh (TCP over loopback,
    /// on a free port: the plant listens, the controller connects).
    #[arg(long, value_name = "iceoryx2|zenoh", default_value = "iceoryx2", value_parser = transports::parse_transport)]
    transport: transports::Transport,
    /// Zenoh: a Zenoh config file (JSON5) both processes start from, e.g. for transport.unicast.lowlatency.
    #[arg(long, value_name = "FILE")]
    zenoh_config: Option<PathBuf>,
    /// Your controller instead of quadstep's: a shell command; `{instance}` (and `{out}`, `{config}`)
    /// are replaced, QUADSTEP_INSTANCE is set; the plant waits up to 600 s for it to join.
    #[arg(long, value_name = "CMD", value_parser = a_command)]
    controller_cmd: Option<String>,
}

/// The command that runs the Betaflight adapter as a flight's controller (`{instance}`, `{out}`,
/// `{config}` filled in by the launcher), with `--sitl` made whole (the adapter runs in the run
/// folder), `--rc-lost-at` and `--lock-wait`.
fn betaflight_cmd(sitl: Option<&std::path::Path>, rc_lost_at: Option<f64>, lock_wait: Option<f64>) -> Result<String> {
    let exe = std::env::current_exe().context("finding this binary for --controller betaflight")?;
    let q = |v: &str| format!("'{}'", v.replace('\'', "'\\''"));
    let mut cmd = format!(
        "{} betaflight --instance {{instance}} --out {{out}} --config {{config}}",
        q(&exe.display().to_string())
    );
    if let Some(p) = sitl {
        let p = std::path::absolute(p).with_context(|| format!("--sitl {}", p.display()))?;
        cmd.push_str(&format!(" --sitl {}", q(&p.display().to_string())));
    }
    // Refused here, by the front door, rather than by the adapter as "your controller" (the
    // flight's end of --rc-lost-at, sim.duration, is the adapter's check: the config is its).
    let refuse = |message: String| ExitError { code: runtime::outcome::EXIT_CONFIG, message };
    if let Some(t) = rc_lost_at {
        if !(t.is_finite() && t >= 0.0) {
            return Err(refuse(format!("--rc-lost-at {t}: must be a time in the flight, at least 0 s")).into());
        }
        cmd.push_str(&format!(" --rc-lost-at={t}"));
    }
    if let Some(t) = lock_wait {
        if !(t.is_finite() && t > 0.0 && t <= 86_400.0) {
            return Err(refuse(format!("--lock-wait {t}: allowed range is (0, 86400] s")).into());
        }
        cmd.push_str(&format!(" --lock-wait={t}"));
    }
    Ok(cmd)
}

/// What `fly --controller betaflight` sets unless the user's `--config` file says (and before
/// the user's `--set`): the quad, 900 µs of the tick for the flight stack, and the mission on
/// the ground (take-off, the step, the landing: `3 × hold + 2` s with the default 8 s hold).
const BETAFLIGHT_DEFAULTS: [(&str, &str, &str); 5] = [
    ("sim", "vehicle", "quad"),
    ("lockstep", "budget_us", "900"),
    ("quad", "ground", "true"),
    ("quad_trajectory", "kind", "mission"),
    ("sim", "duration", "26"),
];

/// Whether the config file at `path` sets `[section] key` (a file that cannot be read or parsed
/// sets nothing here: loading it refuses it with its own error).
fn file_sets(path: Option<&std::path::Path>, section: &str, key: &str) -> bool {
    let Some(text) = path.and_then(|p| std::fs::read_to_string(p).ok()) else { return false };
    let Ok(table) = text.parse::<toml::Table>() else { return false };
    table.get(section).and_then(|s| s.as_table()).is_some_and(|s| s.contains_key(key))
}

impl FlyArgs {
    /// The typed options of the launcher, which resolves the config from them once; refuses
    /// `--zenoh-config` without `--transport zenoh`.
    fn options(self) -> Result<FlyOptions> {
        let transport = match (self.transport, self.zenoh_config) {
            (transports::Transport::Zenoh(o), config_file) => {
                transports::Transport::Zenoh(transports::zenoh_link::ZenohOptions { config_file, ..o })
            }
            (transports::Transport::Iceoryx2, Some(_)) => {
                return Err(ExitError {
                    code: runtime::outcome::EXIT_CONFIG,
                    message: "--zenoh-config needs --transport zenoh".into(),
                }
                .into())
            }
            (t, None) => t,
        };
        let mut sets = self.cfg.sets;
        let betaflight = self.controller == Some(FlyController::Betaflight);
        let (controller, controller_cmd) = match self.controller {
            Some(FlyController::Betaflight) => {
                let refuse = |message: String| -> Result<FlyOptions> {
                    Err(ExitError { code: runtime::outcome::EXIT_CONFIG, message }.into())
                };
                if self.controller_cmd.is_some() {
                    return refuse(
                        "--controller betaflight runs its own controller command; drop --controller-cmd".into(),
                    );
                }
                if self.vehicle == Some(common::vehicle::Kind::Planar) {
                    return refuse(
                        "--controller betaflight flies the quad (Betaflight's quad X); use --vehicle quad".into(),
                    );
                }
                if self.pace == Some(Pace::Free) {
                    return refuse(
                        "--controller betaflight: Betaflight runs on the wall clock; fly at --pace realtime".into(),
                    );
                }
                if transport.is_zenoh() {
                    return refuse("--controller betaflight joins over iceoryx2; drop --transport zenoh".into());
                }
                // Before the user's own --set, which may override them, and only where the user's
                // --config file does not say: the quad, the flight stack gets 900 µs of the 1 ms
                // tick, and the flight is the mission (take-off, a step, the landing) on the ground.
                let file = self.cfg.config.as_deref();
                for (section, key, value) in BETAFLIGHT_DEFAULTS.iter().rev() {
                    if !file_sets(file, section, key) {
                        sets.insert(0, format!("{section}.{key}={value}"));
                    }
                }
                let cmd = betaflight_cmd(self.sitl.as_deref(), self.rc_lost_at, self.lock_wait)?;
                (None, Some(cmd))
            }
            Some(FlyController::Law(k)) => (Some(k), self.controller_cmd),
            None => (None, self.controller_cmd),
        };
        if self.controller != Some(FlyController::Betaflight) {
            let flag = [
                self.sitl.as_ref().map(|_| "--sitl"),
                self.rc_lost_at.map(|_| "--rc-lost-at"),
                self.lock_wait.map(|_| "--lock-wait"),
            ]
            .into_iter()
            .flatten()
            .next();
            if let Some(flag) = flag {
                return Err(ExitError {
                    code: runtime::outcome::EXIT_CONFIG,
                    message: format!("{flag} needs --controller betaflight"),
                }
                .into());
            }
        }
        if let Some(v) = self.vehicle {
            // As if given with --set: the launcher's one config, checked once, reaches both sides.
            sets.push(format!("sim.vehicle={}", v.name()));
        }
        Ok(FlyOptions {
            config: self.cfg.config,
            sets,
            controller,
            pace: self.pace,
            wait: self.wait,
            duration: self.duration,
            ticks: self.ticks,
            out: self.out,
            instance: self.instance,
            timeout_s: self.timeout,
            progress: !self.json && !self.quiet,
            report_every: None,
            live: self.live,
            transport,
            controller_cmd,
            controller_name: betaflight.then_some("betaflight"),
            events: !self.json,
            ctrl_netns: None,
        })
    }
}

/// `fly --controller`: one of quadstep's laws, or Betaflight SITL as the flight stack.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum FlyController {
    Law(ControllerKind),
    Betaflight,
}

impl FlyController {
    const CHOICES: [FlyController; 4] = {
        let [a, b, c] = ControllerKind::ALL;
        [Self::Law(a), Self::Law(b), Self::Law(c), Self::Betaflight]
    };
}

impl ValueEnum for FlyController {
    fn value_variants<'a>() -> &'a [Self] {
        &Self::CHOICES
    }

    fn to_possible_value(&self) -> Option<PossibleValue> {
        match self {
            Self::Law(k) => k.to_possible_value(),
            Self::Betaflight => {
                Some(PossibleValue::new("betaflight").help("Betaflight SITL as the flight stack (the quad, real time)"))
            }
        }
    }
}

#[derive(Args)]
struct CompareArgs {
    #[command(flatten)]
    cfg: ConfigArgs,
    /// Pace of every flight: free (the default for commands that fly many flights: deterministic,
    /// done in seconds) or realtime (the deadlines a companion computer meets).
    #[arg(long, value_enum, default_value_t = Pace::Free)]
    pace: Pace,
    /// Seeds per controller.
    #[arg(long, default_value_t = 1)]
    seeds: u32,
    /// Output folder (default runs/<UTC time>-compare).
    #[arg(long)]
    out: Option<PathBuf>,
    /// No progress output.
    #[arg(long)]
    quiet: bool,
    /// Your controller too, as the row `yours`: a shell command, as for `fly --controller-cmd`.
    #[arg(long, value_name = "CMD", value_parser = a_command)]
    controller_cmd: Option<String>,
    /// The vehicle: planar (the paper's three laws, Table 3) or quad (AIBC-6 and CPID-6 on
    /// `[quad_trajectory]`); default: the config's sim.vehicle, planar.
    #[arg(long, value_enum)]
    vehicle: Option<common::vehicle::Kind>,
}

#[derive(Args)]
struct SoakArgs {
    #[command(flatten)]
    cfg: ConfigArgs,
    /// Duration in seconds.
    #[arg(long, default_value_t = 600.0)]
    duration: f64,
    /// Status line period in seconds.
    #[arg(long, default_value_t = 60.0)]
    every: f64,
    /// Output folder.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print the final report as JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct SimArgs {
    #[command(flatten)]
    cfg: ConfigArgs,
    /// The vehicle: planar (the paper's) or quad (the 6-DoF quad with four rotors, flown
    /// in-process by AIBC-6 and CPID-6 on a helix and a figure-8 for sim.duration); default: the
    /// config's sim.vehicle, planar.
    #[arg(long, value_enum)]
    vehicle: Option<common::vehicle::Kind>,
    /// One controller or all three (the quad: aibc, cpid or both).
    #[arg(long, value_enum, default_value_t = Controllers::All)]
    controller: Controllers,
    /// Fly seeds seed, seed+1, … and report mean, std, min, max.
    #[arg(long, default_value_t = 1)]
    seeds: u32,
    /// Print JSON instead of the table.
    #[arg(long)]
    json: bool,
    /// Write the per-tick trace as CSV (one controller, first seed; the quad's on the config's
    /// [quad_trajectory], the flight `fly --vehicle quad` flies).
    #[arg(long, value_name = "FILE.csv")]
    trace: Option<PathBuf>,
    /// Beside each controller's row, also fly it beyond the paper: +aw (actuator.allocation =
    /// anti_windup), +kf (controller.observer = kalman) and +kf+ff (with
    /// controller.kalman.compensate = true).
    #[arg(long, conflicts_with = "trace")]
    beyond: bool,
    /// Fly this many flights at once, one thread each (1 to 256).
    #[arg(long, default_value_t = 1, conflicts_with = "trace")]
    jobs: usize,
    /// Fly one slice i/n of the sweep (0 <= i < n: flights j with j mod n = i) and write its
    /// metrics to --out DIR/shard.json for `quadstep merge`.
    #[arg(long, value_name = "i/n", requires = "out", conflicts_with = "trace")]
    shard: Option<String>,
    /// Folder of a shard's shard.json (with --shard).
    #[arg(long, value_name = "DIR", requires = "shard")]
    out: Option<PathBuf>,
}

#[derive(Args)]
struct MergeArgs {
    /// The shards' --out folders (or their shard.json files), every slice of one sweep once.
    #[arg(required = true)]
    dirs: Vec<PathBuf>,
    /// Print JSON instead of the table (what `sim --json` prints).
    #[arg(long)]
    json: bool,
}

/// The configs `sim --beyond` flies for each controller: the given one, then each option beyond the paper.
fn beyond_variants(base: &Config) -> Vec<Config> {
    use common::config::{AllocationPolicy, ObserverKind};
    let mut aw = base.clone();
    aw.actuator.allocation = AllocationPolicy::AntiWindup;
    let mut kf = base.clone();
    kf.controller.observer = ObserverKind::Kalman;
    kf.controller.kalman.compensate = false;
    let mut ff = kf.clone();
    ff.controller.kalman.compensate = true;
    vec![base.clone(), aw, kf, ff]
}

/// `sim --controller`: one of the [`ControllerKind`]s (spelled as they are), `all`, or the empty
/// word (hidden) for the config's `controller.kind`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Controllers {
    One(ControllerKind),
    All,
    Configured,
}

impl Controllers {
    const CHOICES: [Controllers; 5] = {
        let [a, b, c] = ControllerKind::ALL;
        [Self::One(a), Self::One(b), Self::One(c), Self::All, Self::Configured]
    };

    /// The controllers to fly.
    fn kinds(self, cfg: &Config) -> Vec<ControllerKind> {
        match self {
            Self::One(k) => vec![k],
            Self::All => ControllerKind::ALL.to_vec(),
            Self::Configured => vec![cfg.controller.kind],
        }
    }
}

impl ValueEnum for Controllers {
    fn value_variants<'a>() -> &'a [Self] {
        &Self::CHOICES
    }

    fn to_possible_value(&self) -> Option<PossibleValue> {
        match self {
            Self::One(k) => k.to_possible_value(),
            Self::All => Some(PossibleValue::new("all").help("All three, in Table 3 order")),
            Self::Configured => Some(PossibleValue::new("").hide(true)),
        }
    }
}

/// A command-line value of the right type outside its range (clap checks names and types).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
enum ArgError {
    /// `--seeds` of `sim` or `compare`.
    #[error("--seeds {seeds}: allowed range is 1 to {max}")]
    Seeds { seeds: u32, max: u32 },
    /// `--trace` with more than one controller.
    #[error("--trace needs exactly one controller (--controller cpid|ibc|aibc)")]
    TraceNeedsOne,
    /// `--duration` of `soak`.
    #[error("--duration {0}: allowed range is (0, 604800] s")]
    SoakDuration(f64),
    /// `--every` of `soak`.
    #[error("--every {0}: allowed range is at least 1 s")]
    Every(f64),
    /// `soak` asked to fly at free pace.
    #[error("lockstep.pace = free: soak flies at real time only (it measures misses and memory against the wall clock); use `fly --pace free` for a free-pace flight")]
    SoakPace,
}

fn seeds_in(seeds: u32, max: u32) -> Result<(), ArgError> {
    if (1..=max).contains(&seeds) {
        Ok(())
    } else {
        Err(ArgError::Seeds { seeds, max })
    }
}

/// `sim --vehicle quad`: the table of AIBC-6 and CPID-6 on the helix and the figure-8, with the
/// config's noise (`[noise]`, `[quad_sensor]`), disturbances (`[quad_disturbance]`, switched by
/// `[disturbance]`) and sim.duration.
fn sim_quad(a: &SimArgs, base: &Config) -> Result<()> {
    let refused = [
        (a.beyond, "--beyond flies the planar paper's options (+aw, +kf, +kf+ff); for the quad, compare --set actuator.allocation=anti_windup"),
        (a.shard.is_some(), "--shard splits the planar sweep for `quadstep merge`; the quad's table flies in-process in seconds (use --jobs)"),
    ];
    if let Some((_, why)) = refused.iter().find(|(g, _)| *g) {
        return Err(ExitError { code: runtime::outcome::EXIT_CONFIG, message: format!("--vehicle quad: {why}") }.into());
    }
    let laws: Vec<&'static str> = match a.controller {
        Controllers::All => crate::quad::LAWS.to_vec(),
        c => match c.kinds(base)[0] {
            ControllerKind::Cpid => vec!["cpid"],
            ControllerKind::Aibc => vec!["aibc"],
            ControllerKind::Ibc => {
                return Err(ExitError {
                    code: runtime::outcome::EXIT_CONFIG,
                    message: "--controller ibc: the quad flies aibc (AIBC-6) or cpid (CPID-6); ibc has no 6-DoF form"
                        .into(),
                }
                .into())
            }
        },
    };
    if a.trace.is_some() && laws.len() != 1 {
        return Err(ArgError::TraceNeedsOne.into());
    }
    let jobs = crate::sweep::check_jobs(a.jobs)?;
    let on = crate::quad::Conditions::of_config(base);
    if let Some(path) = &a.trace {
        // The first seed on the config's [quad_trajectory], the flight `fly --vehicle quad` flies.
        let mut rows = Vec::with_capacity((base.sim.duration / base.sim.h).round() as usize + 1);
        crate::quad::fly_traced(
            crate::quad::law(laws[0], base)?.as_mut(),
            base.quad,
            base.quad_trajectory.trajectory(),
            &on,
            base.sim.seed,
            base.sim.duration,
            base.sim.h,
            Some(&mut rows),
        );
        runtime::record::write_quad_trace_rows(path, rows)
            .with_context(|| format!("writing trace {}", path.display()))?;
    }
    let rows = crate::quad::table(base, a.seeds, &on, &laws, jobs)?;
    if a.json {
        crate::tell!("{}", serde_json::to_string_pretty(&rows)?);
    } else {
        crate::tell_raw!("{}", crate::quad::table_text(&rows));
    }
    Ok(())
}

fn sim(a: SimArgs) -> Result<()> {
    let base = a.cfg.load()?;
    seeds_in(a.seeds, 10_000)?;
    common::config::check_seeds(base.sim.seed, a.seeds.into())?;
    if a.vehicle.unwrap_or(base.sim.vehicle) == common::vehicle::Kind::Quad {
        return sim_quad(&a, &base);
    }
    let kinds = a.controller.kinds(&base);
    if a.trace.is_some() && kinds.len() != 1 {
        return Err(ArgError::TraceNeedsOne.into());
    }
    let variants = if a.beyond { beyond_variants(&base) } else { vec![base.clone()] };
    let rows = if a.trace.is_some() {
        sim_traced(&a, &base, &kinds, &variants)?
    } else {
        let plan = crate::sweep::Plan { kinds: kinds.clone(), variants, seeds: a.seeds };
        let jobs = crate::sweep::check_jobs(a.jobs)?;
        if let Some(shard) = &a.shard {
            let shard = crate::sweep::Shard::parse(shard)?;
            let dir = a.out.clone().unwrap_or_default();
            let flights = plan.fly(shard, jobs)?;
            let n = flights.len();
            let file = crate::sweep::ShardFile {
                format: crate::sweep::SHARD_FORMAT.to_string(),
                config: base.to_toml(),
                controllers: kinds.iter().map(|k| k.name().to_string()).collect(),
                beyond: a.beyond,
                seeds: a.seeds,
                flights_total: plan.len(),
                shard,
                flights,
            };
            let path = file.write(&dir)?;
            crate::say!(
                "quadstep sim: shard {}/{}: {n} of {} flights written to {}",
                shard.index,
                shard.count,
                plan.len(),
                path.display()
            );
            return Ok(());
        }
        let metrics: Vec<_> = plan.fly(crate::sweep::Shard::ALL, jobs)?.into_iter().map(|(_, m)| m).collect();
        plan.rows(&metrics)
    };
    print_sim(&rows, &base, a.seeds, a.beyond, a.json)
}

/// `sim --trace`: one controller, its first seed's trace written, one flight at a time.
fn sim_traced(a: &SimArgs, base: &Config, kinds: &[ControllerKind], variants: &[Config]) -> Result<Vec<SeedSummary>> {
    let mut rows = Vec::new();
    for &kind in kinds {
        for variant in variants {
            let mut metrics = Vec::new();
            for i in 0..a.seeds as u64 {
                let mut c = variant.clone();
                c.sim.seed = base.sim.seed.wrapping_add(i);
                let keep = if i == 0 && a.trace.is_some() { Keep::Trace } else { Keep::Nothing };
                let f = crate::sim::fly(&c, kind, keep)?;
                if let (0, Some(path)) = (i, &a.trace) {
                    common::metrics::write_trace_csv(path, &f.trace)
                        .with_context(|| format!("writing trace {}", path.display()))?;
                }
                metrics.push(f.metrics);
            }
            rows.push(SeedSummary::new(kind, &metrics).labelled(variant));
        }
    }
    Ok(rows)
}

/// `quadstep merge`: the shards' flights back into the table of one run.
fn merge_cmd(a: MergeArgs) -> Result<ExitCode> {
    let m = crate::sweep::merge(&a.dirs)?;
    let variants = if m.beyond { beyond_variants(&m.base) } else { vec![m.base.clone()] };
    let plan = crate::sweep::Plan { kinds: m.kinds, variants, seeds: m.seeds };
    if plan.len() != m.metrics.len() {
        // Hand-made or mixed shard files: their flights are not this sweep's.
        return Err(ExitError {
            code: runtime::outcome::EXIT_CONFIG,
            message: format!(
                "the shards hold {} flights, but {} controller(s) × {} variant(s) × {} seed(s) make {}: not the shards of one `sim --shard` sweep",
                m.metrics.len(),
                plan.kinds.len(),
                plan.variants.len(),
                plan.seeds,
                plan.len()
            ),
        }
        .into());
    }
    print_sim(&plan.rows(&m.metrics), &m.base, m.seeds, m.beyond, a.json)?;
    Ok(ExitCode::SUCCESS)
}

/// Prints the rows of a sweep as `sim` does: JSON, or the header line and the Table 3 analogue.
fn print_sim(rows: &[SeedSummary], base: &Config, seeds: u32, beyond: bool, json: bool) -> Result<()> {
    if json {
        let v = if rows.len() == 1 { serde_json::to_value(&rows[0])? } else { serde_json::to_value(rows)? };
        crate::tell!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        crate::tell!(
            "quadstep sim: {} s at h = {} s, seeds {}..{}, noise {}, disturbance {}, drag {}, switching {}",
            base.sim.duration,
            base.sim.h,
            base.sim.seed,
            base.sim.seed + seeds as u64 - 1,
            on(base.noise.enabled),
            on(base.disturbance.enabled),
            on(base.disturbance.drag),
            base.controller.switching.name()
        );
        if beyond {
            crate::tell!(
                "beyond the paper: +aw actuator.allocation = anti_windup; +kf controller.observer = kalman; \
                 +kf+ff and controller.kalman.compensate = true"
            );
        }
        crate::tell_raw!("{}", table3_text(rows, base.sim.h));
    }
    Ok(())
}

fn on(b: bool) -> &'static str {
    if b {
        "on"
    } else {
        "off"
    }
}

/// Prints a run: `report.json` as JSON, or the summary.
fn print_run(r: &RunReport, json: bool) -> Result<()> {
    if json {
        crate::tell!("{}", serde_json::to_string_pretty(r)?);
    } else {
        crate::tell_raw!("{}", summary_text(r));
    }
    Ok(())
}

fn fly_cmd(a: FlyArgs) -> Result<ExitCode> {
    let json = a.json;
    // Whatever died, the report is written and printed; the exit code says what happened.
    let r = launch(&a.options()?)?;
    print_run(&r, json)?;
    Ok(ExitCode::from(r.exit_code()))
}

fn replay_cmd(dir: &std::path::Path, json: bool) -> Result<ExitCode> {
    let r = crate::replay::replay(dir)?;
    if json {
        crate::tell!("{}", serde_json::to_string_pretty(&r)?);
    } else if let Some(d) = &r.first_divergence {
        crate::tell!(
            "replay {}: DIVERGED at tick {} (record {}): {} recorded {:e}, replayed {:e}; {} commands matched before it",
            dir.display(),
            d.tick,
            d.index,
            d.field,
            d.recorded,
            d.replayed,
            r.commands
        );
    } else {
        crate::tell!(
            "replay {}: all {} commands of {} reproduced bit for bit",
            dir.display(),
            r.commands,
            r.controller
        );
    }
    Ok(if r.identical { ExitCode::SUCCESS } else { ExitCode::from(1) })
}

fn compare_cmd(a: CompareArgs) -> Result<ExitCode> {
    seeds_in(a.seeds, 100)?;
    let out = a.out.unwrap_or_else(|| {
        let d = crate::launcher::default_out_dir(ControllerKind::Aibc);
        PathBuf::from(d.to_string_lossy().replace("-aibc", "-compare"))
    });
    let mut sets = a.cfg.sets;
    if let Some(v) = a.vehicle {
        sets.push(format!("sim.vehicle={}", v.name()));
    }
    let o = crate::compare::CompareOptions {
        config: a.cfg.config,
        sets,
        pace: Some(a.pace),
        seeds: a.seeds,
        out: out.clone(),
        timeout_s: None,
        controller_cmd: a.controller_cmd,
    };
    use std::io::IsTerminal;
    let show = !a.quiet && std::io::stderr().is_terminal();
    let c = crate::compare::compare(&o, &mut |m| {
        if show {
            crate::say_raw!("\rcompare: {m}        ");
        }
    })?;
    if show {
        crate::say!();
    }
    crate::tell_raw!("{}", c.text);
    let figures =
        if c.quad { "quad_path.png|svg, quad_force.png|svg" } else { "fig10_force.png|svg, fig10_torque.png|svg" };
    crate::tell!("outputs: {}/{{compare.md, {figures}, <controller>-seed<N>/}}", out.display());
    Ok(ExitCode::SUCCESS)
}

fn soak_cmd(a: SoakArgs) -> Result<ExitCode> {
    let (duration, every) = (a.duration, a.every);
    if !(duration.is_finite() && duration > 0.0 && duration <= 7.0 * 86_400.0) {
        return Err(ArgError::SoakDuration(duration).into());
    }
    if !(every.is_finite() && every >= 1.0) {
        return Err(ArgError::Every(every).into());
    }
    // A free pace asked for (a file or a --set) is refused rather than overridden in silence.
    if common::Config::load(a.cfg.config.as_deref(), &a.cfg.sets)?.lockstep.pace == Pace::Free {
        return Err(ArgError::SoakPace.into());
    }
    let mut sets = a.cfg.sets;
    // Records cover the first 10 s (3.4 MB, inside the RSS budget); the rest is accounted, not recorded.
    sets.push("lockstep.record_ticks=10000".into());
    let opts = FlyOptions {
        config: a.cfg.config,
        sets,
        pace: Some(Pace::Realtime),
        duration: Some(duration),
        out: a.out,
        report_every: Some(std::time::Duration::from_secs_f64(every)),
        events: !a.json,
        ..Default::default()
    };
    if !a.json {
        crate::tell!(
            "quadstep soak: {duration} s at real-time pace; a status line after {:.0} s, then every {every} s",
            every.min(crate::launcher::FIRST_STATUS.as_secs_f64())
        );
    }
    let r = launch(&opts)?;
    if a.json {
        print_run(&r, true)?;
    } else {
        crate::tell_raw!("{}", crate::launcher::summary_text_of("soak", &r));
    }
    if !a.json {
        if let (Some(first), Some(last)) = (r.status.first(), r.status.last()) {
            // A process that died has no RSS in the later lines: no number is made up for it.
            let d = |x: Option<u64>, y: Option<u64>| match (x, y) {
                (Some(x), Some(y)) => format!("{:+}", y as i64 - x as i64),
                _ => "unknown".to_string(),
            };
            crate::tell!(
                "soak: RSS change from the first to the last status line: plant {} KiB, ctrl {} KiB",
                d(first.rss_plant_kib, last.rss_plant_kib),
                d(first.rss_ctrl_kib, last.rss_ctrl_kib)
            );
        }
    }
    Ok(ExitCode::from(r.exit_code()))
}

/// The exit code of a failed command, from the type of its error: a process's refusal or death
/// passes its code through ([`ExitError`]: 4 refused to start, 2 refused its config, 3 died), a
/// bad config or an argument out of its range ([`ArgError`], [`crate::launcher::LaunchError`]
/// but its watchdog) is 2, anything else 1. Values clap refuses (a bad name, a wrong type) exit 2 before.
fn exit_code_of(e: &anyhow::Error) -> u8 {
    if let Some(x) = e.chain().find_map(|c| c.downcast_ref::<ExitError>()) {
        return x.code;
    }
    let bad_argument = |c: &(dyn std::error::Error + 'static)| {
        c.is::<ArgError>()
            || c.is::<transports::TransportArgError>()
            || c.is::<crate::replay::ReplayError>()
            || matches!(c.downcast_ref::<live::LiveError>(), Some(live::LiveError::Vehicle(_)))
            // A shard file that is missing, not a shard, of another sweep, or one too few or many
            // is a bad argument of `merge` as much as a bad `--shard` is.
            || matches!(
                c.downcast_ref::<crate::sweep::SweepError>(),
                Some(
                    crate::sweep::SweepError::Jobs(_)
                        | crate::sweep::SweepError::Shard(_)
                        | crate::sweep::SweepError::NotAShard { .. }
                        | crate::sweep::SweepError::Mismatch { .. }
                        | crate::sweep::SweepError::Incomplete(_)
                )
            )
            || matches!(
                c.downcast_ref::<crate::sweep::SweepError>(),
                Some(crate::sweep::SweepError::Io { source, .. }) if source.kind() == std::io::ErrorKind::NotFound
            )
            || matches!(c.downcast_ref::<crate::launcher::LaunchError>(), Some(l) if !matches!(l, crate::launcher::LaunchError::Watchdog { .. }))
    };
    if e.chain().any(|c| c.is::<common::ConfigError>() || c.is::<crate::scenario::ScenarioError>() || bad_argument(c)) {
        EXIT_CONFIG
    } else {
        EXIT_OTHER
    }
}

/// An unknown subcommand, answered from the visible commands only: clap's own tip also offers
/// the hidden roles (`ctrl`, `sock-ctrl`), which are not for people to type.
fn unknown_command(e: &clap::Error) -> String {
    use clap::CommandFactory;
    let given = match e.get(clap::error::ContextKind::InvalidSubcommand) {
        Some(clap::error::ContextValue::String(s)) => s.clone(),
        _ => String::new(),
    };
    let cmd = Cli::command();
    let visible: Vec<&str> = cmd.get_subcommands().filter(|c| !c.is_hide_set()).map(|c| c.get_name()).collect();
    let mut s = format!("quadstep: unknown command `{given}`");
    if let Some(best) = common::config::closest(&given, &visible) {
        s.push_str(&format!("; did you mean `{best}`?"));
    }
    s.push_str(&format!("\nthe commands are: {} (`quadstep --help` says what each does)", visible.join(", ")));
    s
}

/// `quadstep config`: the resolved config (or the defaults) as TOML on stdout.
fn config_cmd(a: &ConfigArgs, defaults: bool) -> Result<ExitCode> {
    let cfg = if defaults { Config::default() } else { a.load()? };
    crate::tell_raw!("{}", cfg.to_toml());
    Ok(ExitCode::SUCCESS)
}

/// `quadstep plant …` alone: the role's own arguments, parsed without building the whole command
/// tree, so its process's start-up touches less code (its resident set is smaller).
#[derive(Parser)]
#[command(name = "quadstep plant", bin_name = "quadstep plant", about = "The plant role (what plant-proc runs); used by fly", long_about = None)]
struct PlantRole {
    #[command(flatten)]
    a: plant_proc::cli::PlantArgs,
}

/// `quadstep ctrl …` alone, as [`PlantRole`].
#[derive(Parser)]
#[command(name = "quadstep ctrl", bin_name = "quadstep ctrl", about = "The controller role (what ctrl-proc runs); used by fly", long_about = None)]
struct CtrlRole {
    #[command(flatten)]
    a: ctrl_proc::cli::CtrlArgs,
}

/// Parses the command line and runs it; returns the process exit code.
pub fn main() -> ExitCode {
    // The two roles `fly` starts go straight to their own parser (the argument after the
    // program's name names the role; the rest is the role's).
    match std::env::args_os().nth(1).as_ref().and_then(|a| a.to_str()) {
        Some("plant") => return plant_proc::cli::main(PlantRole::parse_from(std::env::args_os().skip(1)).a),
        Some("ctrl") => return ctrl_proc::cli::main(CtrlRole::parse_from(std::env::args_os().skip(1)).a),
        _ => {}
    }
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) if e.kind() == clap::error::ErrorKind::InvalidSubcommand => {
            crate::say!("{}", unknown_command(&e));
            return ExitCode::from(EXIT_CONFIG);
        }
        Err(e) => e.exit(),
    };
    let r = match cli.cmd {
        Cmd::Sim(a) => sim(a).map(|_| ExitCode::SUCCESS),
        Cmd::Fly(a) => fly_cmd(a),
        Cmd::Replay { dir, json } => replay_cmd(&dir, json),
        Cmd::Conform(a) => conform_cmd(a),
        Cmd::Test(a) => test_cmd(a),
        Cmd::Merge(a) => merge_cmd(a),
        Cmd::Config { config, defaults } => config_cmd(&config, defaults),
        Cmd::Ls { json } => crate::ls::main(json),
        Cmd::Doctor { config, args } => {
            config.load().map_err(anyhow::Error::from).and_then(|c| crate::doctor::main(&c, &args))
        }
        Cmd::Compare(a) => compare_cmd(a),
        Cmd::Soak(a) => soak_cmd(a),
        Cmd::Bench(a) => crate::benchmarks::main(&a),
        Cmd::ShmEcho(a) => crate::benchmarks::shm::echo_main(&a).map(|_| ExitCode::SUCCESS),
        Cmd::IoxEcho(a) => crate::benchmarks::iox::echo_main(&a).map(|_| ExitCode::SUCCESS),
        Cmd::SockCtrl(a) => crate::benchmarks::sock::ctrl_main(&a).map(|_| ExitCode::SUCCESS),
        Cmd::Plant(a) => return plant_proc::cli::main(a),
        Cmd::Ctrl(a) => return ctrl_proc::cli::main(a),
        Cmd::Betaflight(a) => return flight_stack::cli::main(a),
    };
    r.unwrap_or_else(|e| {
        crate::say!("quadstep: {e:#}");
        ExitCode::from(exit_code_of(&e))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(argv: &[&str]) -> Result<Cmd, clap::Error> {
        Cli::try_parse_from(std::iter::once("quadstep").chain(argv.iter().copied())).map(|c| c.cmd)
    }

    #[test]
    fn fly_flags_are_the_config_enums() {
        let Ok(Cmd::Fly(a)) =
            parse(&["fly", "--controller", "ibc", "--pace", "free", "--wait", "block", "--ticks", "9"])
        else {
            panic!("not a fly");
        };
        let o = a.options().unwrap();
        assert_eq!(
            (o.controller, o.pace, o.wait),
            (Some(ControllerKind::Ibc), Some(Pace::Free), Some(WaitStrategy::Block))
        );
        assert_eq!((o.ticks, o.progress), (Some(9), true));
        let Ok(Cmd::Fly(a)) = parse(&["fly", "--json"]) else { panic!("not a fly") };
        let o = a.options().unwrap();
        assert_eq!((o.controller, o.pace, o.wait, o.progress), (None, None, None, false));
    }

    #[test]
    fn fly_takes_one_transport_with_its_zenoh_config_file() {
        let Ok(Cmd::Fly(a)) = parse(&["fly", "--transport", "zenoh", "--zenoh-config", "z.json5"]) else {
            panic!("not a fly");
        };
        match a.options().unwrap().transport {
            transports::Transport::Zenoh(o) => assert_eq!(o.config_file, Some(PathBuf::from("z.json5"))),
            t => panic!("expected zenoh, got {}", t.name()),
        }
        let Ok(Cmd::Fly(a)) = parse(&["fly", "--zenoh-config", "z.json5"]) else { panic!("not a fly") };
        let e = a.options().expect_err("refused over iceoryx2");
        assert_eq!(format!("{e}"), "--zenoh-config needs --transport zenoh");
        let Ok(Cmd::Fly(a)) = parse(&["fly"]) else { panic!("not a fly") };
        assert_eq!(a.options().unwrap().transport, transports::Transport::Iceoryx2);
    }

    #[test]
    fn a_bad_choice_names_the_flag_and_the_allowed_values() {
        for (argv, flag, allowed) in [
            (&["fly", "--controller", "lqr"][..], "--controller", "cpid, ibc, aibc"),
            (&["fly", "--pace", "fast"][..], "--pace", "free, realtime"),
            (&["fly", "--wait", "sleep"][..], "--wait", "spin, block"),
            (&["compare", "--pace", "fast"][..], "--pace", "free, realtime"),
            (&["sim", "--controller", "lqr"][..], "--controller", "cpid, ibc, aibc, all"),
        ] {
            let e = parse(argv).err().unwrap();
            assert_eq!(e.kind(), clap::error::ErrorKind::InvalidValue, "{argv:?}");
            assert_eq!(e.exit_code(), i32::from(EXIT_CONFIG));
            let e = e.to_string();
            assert!(e.contains(flag) && e.contains(allowed), "{argv:?}: {e}");
        }
    }

    #[test]
    fn sim_flies_one_all_or_the_configured_controller() {
        let sim = |argv: &[&str]| match parse(argv) {
            Ok(Cmd::Sim(a)) => a.controller,
            _ => panic!("not a sim"),
        };
        let cfg = Config {
            controller: common::config::ControllerConfig { kind: ControllerKind::Ibc, ..Default::default() },
            ..Default::default()
        };
        assert_eq!(sim(&["sim"]).kinds(&cfg), ControllerKind::ALL);
        assert_eq!(sim(&["sim", "--controller", "all"]).kinds(&cfg), ControllerKind::ALL);
        assert_eq!(sim(&["sim", "--controller", "cpid"]).kinds(&cfg), [ControllerKind::Cpid]);
        assert_eq!(sim(&["sim", "--controller", ""]).kinds(&cfg), [ControllerKind::Ibc]);
        let Ok(Cmd::Sim(a)) = parse(&["sim", "--beyond"]) else { panic!("not a sim") };
        assert!(a.beyond);
        let labels: Vec<String> = beyond_variants(&cfg).iter().map(crate::report::variant_label).collect();
        assert_eq!(labels, ["", "+aw", "+kf", "+kf+ff"]);
        assert!(parse(&["sim", "--beyond", "--trace", "t.csv"]).is_err(), "--trace is one flight");
        let Ok(Cmd::Compare(a)) = parse(&["compare"]) else { panic!("not a compare") };
        assert_eq!(a.pace, Pace::Free);
    }

    #[test]
    fn an_unknown_command_suggests_only_visible_ones() {
        for (typed, hint) in [("ctr", None), ("doctr", Some("doctor")), ("sock-ctrl2", None), ("flyy", Some("fly"))] {
            let e = parse(&[typed]).err().unwrap();
            assert_eq!(e.kind(), clap::error::ErrorKind::InvalidSubcommand);
            let m = unknown_command(&e);
            assert!(m.starts_with(&format!("quadstep: unknown command `{typed}`")), "{m}");
            match hint {
                Some(h) => assert!(m.contains(&format!("did you mean `{h}`?")), "{m}"),
                None => assert!(!m.contains("did you mean"), "{m}"),
            }
            for hidden in ["`ctrl`", "sock-ctrl,", "shm-echo", "plant,"] {
                assert!(!m.contains(hidden), "{hidden} offered: {m}");
            }
        }
    }

    #[test]
    fn the_exit_code_follows_from_the_error() {
        let cfg = anyhow::Error::from(Config::from_toml_str("[plant]\nm = -1\n").unwrap_err());
        assert_eq!(exit_code_of(&cfg), EXIT_CONFIG);
        assert_eq!(exit_code_of(&cfg.context("loading")), EXIT_CONFIG);
        let refused = anyhow::Error::from(ExitError { code: runtime::outcome::EXIT_STARTUP, message: "no".into() });
        assert_eq!(exit_code_of(&refused), runtime::outcome::EXIT_STARTUP);
        assert_eq!(exit_code_of(&ArgError::Seeds { seeds: 0, max: 100 }.into()), EXIT_CONFIG);
        assert_eq!(exit_code_of(&crate::launcher::LaunchError::Ticks(0).into()), EXIT_CONFIG);
        let dog = crate::launcher::LaunchError::Watchdog { timeout_s: 1.0, killed: vec!["ctrl".into()] };
        assert_eq!(exit_code_of(&dog.into()), EXIT_OTHER);
        assert_eq!(ArgError::Seeds { seeds: 0, max: 10_000 }.to_string(), "--seeds 0: allowed range is 1 to 10000");
    }
}
