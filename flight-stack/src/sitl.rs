//! Betaflight SITL as a child process: booted in its own folder (its `eeprom.bin` there), fed
//! nothing until its sensors exist, configured over MSP's non-interactive CLI, and killed on drop.
//!
//! What this relies on, from the firmware's source (Betaflight 4.6.0, `sitl.c`) and measured here:
//! - it listens on fixed ports (MSP on TCP 5761, state on UDP 9003, RC on UDP 9004) and sends its
//!   motors to UDP 9002, so one runs at a time on a host: [`SitlLock`];
//! - a state packet that arrives before its sensors are set up crashes it: nothing is sent until it
//!   answers an MSP request ([`Sitl::boot`]);
//! - its main loop sleeps 50 µs a turn; with the default 50 µs timer slack its 8 kHz gyro and PID
//!   loop ran at 4.5 kHz here, so the child gets a 1 µs slack;
//! - the interactive CLI (`#`) blocks arming until a reboot, and `save` or `exit` end the process:
//!   the configuration goes through the non-interactive CLI (STX, lines, ETX), live.

use std::fs::File;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use esc_bridge::msp::{encode_request, MspParser, MspVersion, MAX_REQUEST};

/// MSP's TCP port (UART1).
pub const MSP_PORT: u16 = 5761;
/// Where the SITL listens for state packets.
pub const FDM_PORT: u16 = 9003;
/// Where the SITL listens for RC packets.
pub const RC_PORT: u16 = 9004;
/// Where the SITL sends its motor packets.
pub const SERVO_PORT: u16 = 9002;

/// MSP_API_VERSION.
pub const MSP_API_VERSION: u16 = 1;
/// MSP_STATUS.
pub const MSP_STATUS: u16 = 101;
/// MSP_BOXIDS: the permanent ids of the active modes, in the order of MSP_STATUS's mode bits.
pub const MSP_BOXIDS: u16 = 119;
/// MSP_SET_RAW_RC.
pub const MSP_SET_RAW_RC: u16 = 200;
/// The permanent id of Betaflight's FAILSAFE mode (`msp_box.c`): its MSP_STATUS bit is set while
/// the firmware's failsafe (`FAILSAFE_MODE`) runs.
pub const BOX_FAILSAFE: u8 = 27;
/// MSP_EEPROM_WRITE: saves and re-activates the settings (the PID gains among them) without a reboot.
pub const MSP_EEPROM_WRITE: u16 = 250;

/// Why the SITL could not be used.
#[derive(Debug, thiserror::Error)]
pub enum SitlError {
    /// The binary is not there.
    #[error("Betaflight SITL binary {0} not found (build it with `bash .ci/betaflight-sitl`, or give --sitl PATH)")]
    Missing(PathBuf),
    /// A system call failed.
    #[error("{what}: {source}")]
    Io {
        /// What was being done.
        what: String,
        /// The error.
        source: std::io::Error,
    },
    /// The SITL did not answer in time.
    #[error("Betaflight SITL did not answer {what} within {secs} s (its log: {log})")]
    Silent {
        /// What was asked.
        what: &'static str,
        /// How long was waited.
        secs: f64,
        /// The log file.
        log: String,
    },
}

fn io(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> SitlError {
    let what = what.into();
    move |source| SitlError::Io { what, source }
}

/// The host-wide lock on the SITL's fixed ports (`$TMPDIR/quadstep-sitl.lock`, an exclusive
/// flock, the one the tests and `bench/esc-sitl.sh` take): held while a SITL runs.
pub struct SitlLock(#[allow(dead_code)] File);

impl SitlLock {
    /// Waits for the lock.
    pub fn take() -> Result<Self, SitlError> {
        let path = std::env::temp_dir().join("quadstep-sitl.lock");
        let f = File::options()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(io("opening the SITL lock"))?;
        // SAFETY: flock on an open descriptor we own.
        if unsafe { libc::flock(std::os::fd::AsRawFd::as_raw_fd(&f), libc::LOCK_EX) } != 0 {
            return Err(SitlError::Io { what: "taking the SITL lock".into(), source: std::io::Error::last_os_error() });
        }
        Ok(Self(f))
    }
}

/// Where and how the SITL's threads run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Placement {
    /// The one core its threads run on (`None`: every core).
    pub core: Option<usize>,
    /// SCHED_FIFO at this priority (`None`: the normal policy).
    pub fifo: Option<i32>,
}

/// A running SITL, killed on drop.
pub struct Sitl {
    child: Child,
    /// Its folder (eeprom.bin, betaflight.log).
    pub dir: PathBuf,
}

impl Sitl {
    /// The log file's path.
    pub fn log(&self) -> PathBuf {
        self.dir.join("betaflight.log")
    }

    /// [`Self::boot_once`] up to `tries` times: a boot that never answers MSP (about one in
    /// twenty here, with nothing sent to it but MSP requests) is killed and booted again.
    pub fn boot(
        binary: &Path,
        dir: &Path,
        limit: Duration,
        tries: u32,
        place: Placement,
    ) -> Result<(Self, Msp), SitlError> {
        let mut last = None;
        for _ in 0..tries.max(1) {
            match Self::boot_once(binary, dir, limit, place) {
                Ok(ok) => return Ok(ok),
                Err(e @ SitlError::Silent { .. }) => last = Some(e),
                Err(e) => return Err(e),
            }
        }
        Err(last.unwrap_or(SitlError::Missing(binary.to_path_buf())))
    }

    /// Starts `binary` in `dir` (created; a fresh eeprom.bin each boot) placed by `place` (its
    /// threads inherit it) with a 1 µs timer slack, and waits until it answers MSP_API_VERSION:
    /// then its sensors exist and state packets may come. Returns it and its MSP line.
    pub fn boot_once(binary: &Path, dir: &Path, limit: Duration, place: Placement) -> Result<(Self, Msp), SitlError> {
        if !binary.is_file() {
            return Err(SitlError::Missing(binary.to_path_buf()));
        }
        std::fs::create_dir_all(dir).map_err(io(format!("creating {}", dir.display())))?;
        let _ = std::fs::remove_file(dir.join("eeprom.bin"));
        let log = File::create(dir.join("betaflight.log")).map_err(io("creating betaflight.log"))?;
        let err = log.try_clone().map_err(io("creating betaflight.log"))?;
        let mut c = Command::new(binary);
        c.current_dir(dir).stdin(Stdio::null()).stdout(log).stderr(err);
        // SAFETY: between fork and exec only async-signal-safe system calls on this process, with
        // valid arguments; failures are ignored (the firmware then runs as it inherits).
        unsafe {
            c.pre_exec(move || {
                libc::prctl(libc::PR_SET_TIMERSLACK, 1000u64, 0u64, 0u64, 0u64);
                // The firmware dies with the adapter, however the adapter ends (a SIGKILL from the
                // launcher's watchdog included): no orphan keeps its fixed ports.
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL as libc::c_ulong, 0u64, 0u64, 0u64);
                let (policy, prio) = match place.fifo {
                    Some(p) => (libc::SCHED_FIFO, p),
                    None => (libc::SCHED_OTHER, 0),
                };
                let p = libc::sched_param { sched_priority: prio };
                libc::sched_setscheduler(0, policy, &p);
                let mut set: libc::cpu_set_t = std::mem::zeroed();
                match place.core {
                    Some(c) => libc::CPU_SET(c, &mut set),
                    None => {
                        for cpu in 0..libc::CPU_SETSIZE as usize {
                            libc::CPU_SET(cpu, &mut set);
                        }
                    }
                }
                libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
                Ok(())
            });
        }
        let child = c.spawn().map_err(io(format!("starting {}", binary.display())))?;
        // Owned before anything else can fail: dropped, it is killed.
        let sitl = Self { child, dir: dir.to_path_buf() };
        // For whoever must find this very firmware process (a test that kills it mid-flight).
        std::fs::write(dir.join("sitl.pid"), format!("{}\n", sitl.child.id())).map_err(io("writing sitl.pid"))?;
        let start = Instant::now();
        let addr = SocketAddr::from(([127, 0, 0, 1], MSP_PORT));
        // One connection, asked again until the firmware's scheduler runs and answers: the port
        // listens before the sensors exist (a new connection per try would leave it closed ones).
        let mut msp = None;
        while start.elapsed() < limit {
            if msp.is_none() {
                if let Ok(s) = TcpStream::connect_timeout(&addr, Duration::from_millis(200)) {
                    msp = Some(Msp::new(s)?);
                } else {
                    std::thread::sleep(Duration::from_millis(50));
                    continue;
                }
            }
            if let Some(mut m) = msp.take() {
                match m.request(MSP_API_VERSION, &[], Duration::from_millis(500)) {
                    Ok(_) => return Ok((sitl, m)),
                    Err(SitlError::Silent { .. }) => msp = Some(m),
                    Err(_) => {}
                }
            }
        }
        Err(SitlError::Silent {
            what: "MSP_API_VERSION",
            secs: limit.as_secs_f64(),
            log: sitl.log().display().to_string(),
        })
    }

    /// CPU seconds the process has used so far (user + system, from /proc; None once it is gone).
    pub fn cpu_seconds(&self) -> Option<f64> {
        let stat = std::fs::read_to_string(format!("/proc/{}/stat", self.child.id())).ok()?;
        // The fields after the command name, which is in parentheses and may hold spaces.
        let rest = stat.rsplit_once(')')?.1;
        let f: Vec<&str> = rest.split_whitespace().collect();
        let (utime, stime): (f64, f64) = (f.get(11)?.parse().ok()?, f.get(12)?.parse().ok()?);
        // SAFETY: sysconf has no preconditions.
        let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
        Some((utime + stime) / hz.max(1.0))
    }

    /// Whether the process is still running.
    pub fn alive(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }
}

impl Drop for Sitl {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The MSP line (TCP), MSP v1.
pub struct Msp {
    stream: TcpStream,
    parser: MspParser,
    /// Frames written whole.
    pub sent: u64,
    /// Frames not written (the line would block): dropped, never queued.
    pub dropped: u64,
    /// Answers read.
    pub answers: u64,
    /// The last MSP_STATUS answer [`Msp::drain`] read, and how many it read.
    pub status: Option<esc_bridge::msp::Status>,
    /// MSP_STATUS answers read by [`Msp::drain`].
    pub statuses: u64,
}

impl Msp {
    /// Over a connected stream (no delay on small writes).
    pub fn new(stream: TcpStream) -> Result<Self, SitlError> {
        stream.set_nodelay(true).map_err(io("MSP: TCP_NODELAY"))?;
        Ok(Self { stream, parser: MspParser::new(), sent: 0, dropped: 0, answers: 0, status: None, statuses: 0 })
    }

    /// A second handle on the same line with its own parser (for the process, once the law that
    /// used the first is done).
    pub fn try_clone(&self) -> Result<Self, SitlError> {
        Self::new(self.stream.try_clone().map_err(io("MSP: cloning the line"))?)
    }

    /// Sends a request and waits up to `limit` for its answer's payload (set-up only: allocates).
    pub fn request(&mut self, cmd: u16, payload: &[u8], limit: Duration) -> Result<Vec<u8>, SitlError> {
        self.stream.set_nonblocking(false).map_err(io("MSP: blocking mode"))?;
        let mut out = [0u8; MAX_REQUEST];
        let n = encode_request(MspVersion::V1, cmd, payload, &mut out).map_err(|e| SitlError::Io {
            what: "MSP: encoding".into(),
            source: std::io::Error::other(e.to_string()),
        })?;
        self.stream.write_all(&out[..n]).map_err(io("MSP: writing"))?;
        let start = Instant::now();
        let mut buf = [0u8; 512];
        while start.elapsed() < limit {
            let left = limit.saturating_sub(start.elapsed()).max(Duration::from_millis(1));
            self.stream.set_read_timeout(Some(left)).map_err(io("MSP: read time-out"))?;
            let got = match self.stream.read(&mut buf) {
                Ok(0) => {
                    return Err(SitlError::Io {
                        what: "MSP: the SITL closed the line".into(),
                        source: std::io::ErrorKind::UnexpectedEof.into(),
                    })
                }
                Ok(n) => n,
                Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => continue,
                Err(e) => return Err(SitlError::Io { what: "MSP: reading".into(), source: e }),
            };
            for &b in &buf[..got] {
                if let Some(f) = self.parser.push(b) {
                    if f.cmd == cmd {
                        self.answers += 1;
                        return Ok(f.payload.to_vec());
                    }
                }
            }
        }
        Err(SitlError::Silent { what: "an MSP request", secs: limit.as_secs_f64(), log: String::new() })
    }

    /// Runs `script`'s lines in Betaflight's non-interactive CLI (STX, the lines, ETX: no reboot, no
    /// arming lock-out; `#` comments and blank lines skipped), then waits for an MSP answer, which
    /// comes after the CLI's own output.
    pub fn cli(&mut self, script: &str, limit: Duration) -> Result<(), SitlError> {
        self.stream.set_nonblocking(false).map_err(io("MSP: blocking mode"))?;
        let mut text = vec![0x02u8];
        for line in script.lines().map(str::trim).filter(|l| !l.is_empty() && !l.starts_with('#')) {
            text.extend_from_slice(line.as_bytes());
            text.push(b'\n');
        }
        text.push(0x03);
        self.stream.write_all(&text).map_err(io("MSP: writing the CLI script"))?;
        self.request(MSP_API_VERSION, &[], limit)?;
        // The settings read once at start-up (PID gains, rates) take effect when saved.
        self.request(MSP_EEPROM_WRITE, &[], limit).map(|_| ())
    }

    /// Writes one request without waiting and without blocking (the loop's path: no allocation);
    /// a frame the line cannot take whole now is dropped and counted. Whether it went whole.
    pub fn send(&mut self, cmd: u16, payload: &[u8]) -> bool {
        let mut out = [0u8; MAX_REQUEST];
        let Ok(n) = encode_request(MspVersion::V1, cmd, payload, &mut out) else {
            self.dropped += 1;
            return false;
        };
        // MSG_DONTWAIT: this write alone never blocks, whatever the socket's mode.
        // SAFETY: a valid descriptor and a buffer of n bytes.
        let w = unsafe {
            libc::send(
                std::os::fd::AsRawFd::as_raw_fd(&self.stream),
                out.as_ptr().cast(),
                n,
                libc::MSG_DONTWAIT | libc::MSG_NOSIGNAL,
            )
        };
        if w == n as isize {
            self.sent += 1;
            true
        } else {
            self.dropped += 1;
            false
        }
    }

    /// Reads what has arrived without waiting: an MSP_STATUS answer is kept in [`Msp::status`],
    /// every other answer counted and discarded; returns how many of those others it read.
    pub fn drain(&mut self) -> u64 {
        let mut buf = [0u8; 256];
        let before = self.answers;
        loop {
            // SAFETY: a valid descriptor and a buffer of its length.
            let n = unsafe {
                libc::recv(
                    std::os::fd::AsRawFd::as_raw_fd(&self.stream),
                    buf.as_mut_ptr().cast(),
                    buf.len(),
                    libc::MSG_DONTWAIT,
                )
            };
            if n <= 0 {
                return self.answers - before;
            }
            for &b in &buf[..n as usize] {
                match self.parser.push(b) {
                    Some(f) if f.cmd == MSP_STATUS => {
                        if let Some(st) = esc_bridge::msp::parse_status(f.payload) {
                            self.status = Some(st);
                            self.statuses += 1;
                        }
                    }
                    Some(_) => self.answers += 1,
                    None => {}
                }
            }
        }
    }

    /// The bit of `box_id` (a permanent id) in MSP_STATUS's mode flags, from MSP_BOXIDS (set-up
    /// only: allocates); `None` when the mode is not active or past the first 32.
    pub fn mode_bit(&mut self, box_id: u8, limit: Duration) -> Result<Option<u32>, SitlError> {
        let ids = self.request(MSP_BOXIDS, &[], limit)?;
        Ok(ids.iter().position(|&id| id == box_id).filter(|&i| i < 32).map(|i| 1u32 << i))
    }
}
