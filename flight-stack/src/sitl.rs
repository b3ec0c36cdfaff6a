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
    /// Another run held the SITL's ports for longer than the wait.
    #[error("another Betaflight SITL run ({holder}) has held {path} for {secs} s (--lock-wait SECONDS waits longer)")]
    LockBusy {
        /// The lock file.
        path: String,
        /// Who holds it, as the lock file says.
        holder: String,
        /// How long was waited.
        secs: f64,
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
    /// Betaflight's CLI refused lines of the set-up file.
    #[error("Betaflight's CLI refused {count} line(s) of the set-up file (its whole reply: {reply}): {lines}")]
    CliRefused {
        /// How many lines it refused.
        count: usize,
        /// Its error lines, joined by " | ".
        lines: String,
        /// Where its whole reply was written.
        reply: String,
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
    /// Waits up to `limit` for the lock (polled every 20 ms), then writes this process's id in
    /// its file, which a run that waits names when it gives up.
    pub fn take(limit: Duration) -> Result<Self, SitlError> {
        Self::take_at(&std::env::temp_dir().join("quadstep-sitl.lock"), limit)
    }

    /// [`Self::take`] on the lock file `path`.
    pub fn take_at(path: &std::path::Path, limit: Duration) -> Result<Self, SitlError> {
        use std::io::{Seek, SeekFrom};
        let mut f = File::options()
            .create(true)
            .truncate(false)
            .read(true)
            .write(true)
            .open(path)
            .map_err(io("opening the SITL lock"))?;
        let start = Instant::now();
        loop {
            // SAFETY: flock on an open descriptor we own.
            if unsafe { libc::flock(std::os::fd::AsRawFd::as_raw_fd(&f), libc::LOCK_EX | libc::LOCK_NB) } == 0 {
                break;
            }
            let e = std::io::Error::last_os_error();
            if !matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::Interrupted) {
                return Err(SitlError::Io { what: "taking the SITL lock".into(), source: e });
            }
            if start.elapsed() >= limit {
                let said = std::fs::read_to_string(path).unwrap_or_default();
                let holder = match said.trim() {
                    "" => "a process that did not say which".to_string(),
                    s => s.to_string(),
                };
                return Err(SitlError::LockBusy {
                    path: path.display().to_string(),
                    holder,
                    secs: limit.as_secs_f64(),
                });
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        // Who holds it, for whoever waits (the tests' holders write nothing: "did not say").
        let who = format!("pid {}, {}", std::process::id(), std::env::args().next().unwrap_or_default());
        let _ = f.set_len(0).and_then(|_| f.seek(SeekFrom::Start(0))).and_then(|_| f.write_all(who.as_bytes()));
        Ok(Self(f))
    }
}

impl Drop for SitlLock {
    fn drop(&mut self) {
        // The next holder writes its own; an empty file says nobody told.
        let _ = self.0.set_len(0);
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
    /// Frames written (whole, or begun with the rest pending in [`Msp::flush`]).
    pub sent: u64,
    /// Frames not written at all (the line would block, or an earlier frame's rest is still
    /// pending): dropped, never queued.
    pub dropped: u64,
    /// Frames the line took only in part at first; their rest went out by [`Msp::flush`] before
    /// any other byte, so the firmware's parser never sees two frames interleaved.
    pub partial: u64,
    /// The rest of a frame the line took in part.
    tail: Tail,
    /// Answers read.
    pub answers: u64,
    /// The last MSP_STATUS answer [`Msp::drain`] read, and how many it read.
    pub status: Option<esc_bridge::msp::Status>,
    /// MSP_STATUS answers read by [`Msp::drain`].
    pub statuses: u64,
}

impl Drop for Msp {
    fn drop(&mut self) {
        // A handle cloned from this one (`try_clone`) writes next: no half frame before it.
        let _ = self.stream.set_write_timeout(Some(Duration::from_millis(100)));
        let _ = self.finish_tail();
    }
}

impl Msp {
    /// Over a connected stream (no delay on small writes).
    pub fn new(stream: TcpStream) -> Result<Self, SitlError> {
        stream.set_nodelay(true).map_err(io("MSP: TCP_NODELAY"))?;
        Ok(Self {
            stream,
            parser: MspParser::new(),
            sent: 0,
            dropped: 0,
            partial: 0,
            tail: Tail::new(),
            answers: 0,
            status: None,
            statuses: 0,
        })
    }

    /// A second handle on the same line with its own parser (for the process, once the law that
    /// used the first is done).
    pub fn try_clone(&self) -> Result<Self, SitlError> {
        Self::new(self.stream.try_clone().map_err(io("MSP: cloning the line"))?)
    }

    /// Sends a request and waits up to `limit` for its answer's payload (set-up only: allocates).
    pub fn request(&mut self, cmd: u16, payload: &[u8], limit: Duration) -> Result<Vec<u8>, SitlError> {
        self.request_seen(cmd, payload, limit, None)
    }

    /// [`Self::request`], keeping every byte read before the answer's end in `seen` (the CLI's
    /// text reply comes so).
    fn request_seen(
        &mut self,
        cmd: u16,
        payload: &[u8],
        limit: Duration,
        mut seen: Option<&mut Vec<u8>>,
    ) -> Result<Vec<u8>, SitlError> {
        self.finish_tail()?;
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
            if let Some(seen) = seen.as_deref_mut() {
                seen.extend_from_slice(&buf[..got]);
            }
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
    /// comes after the CLI's own output. That reply is written to `reply`; a line the CLI refused
    /// (its `###ERROR` lines) is an error naming it.
    pub fn cli(&mut self, script: &str, limit: Duration, reply: &std::path::Path) -> Result<(), SitlError> {
        self.finish_tail()?;
        self.stream.set_nonblocking(false).map_err(io("MSP: blocking mode"))?;
        let mut text = vec![0x02u8];
        for line in script.lines().map(str::trim).filter(|l| !l.is_empty() && !l.starts_with('#')) {
            text.extend_from_slice(line.as_bytes());
            text.push(b'\n');
        }
        text.push(0x03);
        self.stream.write_all(&text).map_err(io("MSP: writing the CLI script"))?;
        let mut seen = Vec::new();
        self.request_seen(MSP_API_VERSION, &[], limit, Some(&mut seen))?;
        // The text before the answer's frame; MSP's own bytes ('$M>') are not text.
        let end = seen.windows(3).rposition(|w| w == b"$M>").unwrap_or(seen.len());
        let said = String::from_utf8_lossy(&seen[..end]).into_owned();
        std::fs::write(reply, &said).map_err(io(format!("writing {}", reply.display())))?;
        let refused: Vec<&str> = said.lines().map(str::trim).filter(|l| l.contains("###ERROR")).collect();
        if !refused.is_empty() {
            return Err(SitlError::CliRefused {
                count: refused.len(),
                lines: refused.join(" | "),
                reply: reply.display().to_string(),
            });
        }
        // The settings read once at start-up (PID gains, rates) take effect when saved.
        self.request(MSP_EEPROM_WRITE, &[], limit).map(|_| ())
    }

    /// Writes one request without waiting and without blocking (the loop's path: no allocation).
    /// A frame the line takes only in part keeps its rest for [`Self::flush`]; a frame is dropped
    /// and counted when the line takes none of it or a rest is still pending. Whether it went
    /// (whole or begun).
    pub fn send(&mut self, cmd: u16, payload: &[u8]) -> bool {
        let mut out = [0u8; MAX_REQUEST];
        let Ok(n) = encode_request(MspVersion::V1, cmd, payload, &mut out) else {
            self.dropped += 1;
            return false;
        };
        let stream = &self.stream;
        match self.tail.send(&out[..n], |b| write_now(stream, b)) {
            Sent::Dropped => {
                self.dropped += 1;
                false
            }
            Sent::Whole => {
                self.sent += 1;
                true
            }
            Sent::Begun => {
                self.sent += 1;
                self.partial += 1;
                true
            }
        }
    }

    /// Writes what is left of a frame the line took in part, without blocking; whether nothing
    /// is left. Called before every write, and by the loop each tick so the rest does not wait.
    pub fn flush(&mut self) -> bool {
        let stream = &self.stream;
        self.tail.flush(|b| write_now(stream, b))
    }

    /// Writes what is left of a frame the line took in part, waiting for it (set-up and the end,
    /// never the loop's path), so that a blocking request never follows half a frame.
    fn finish_tail(&mut self) -> Result<(), SitlError> {
        if !self.tail.rest().is_empty() {
            self.stream.set_nonblocking(false).map_err(io("MSP: blocking mode"))?;
            self.stream.write_all(self.tail.rest()).map_err(io("MSP: writing a frame's rest"))?;
            self.tail.clear();
        }
        Ok(())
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

/// One non-blocking write on `stream`: the bytes the line took (0 when it took none or failed).
fn write_now(stream: &TcpStream, bytes: &[u8]) -> usize {
    // MSG_DONTWAIT: this write alone never blocks, whatever the socket's mode.
    // SAFETY: a valid descriptor and a buffer of bytes.len() bytes.
    let w = unsafe {
        libc::send(
            std::os::fd::AsRawFd::as_raw_fd(stream),
            bytes.as_ptr().cast(),
            bytes.len(),
            libc::MSG_DONTWAIT | libc::MSG_NOSIGNAL,
        )
    };
    usize::try_from(w).unwrap_or(0)
}

/// What [`Tail::send`] did with a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Sent {
    /// None of it went (the line took nothing, or an earlier frame's rest is still pending).
    Dropped,
    /// All of it went.
    Whole,
    /// Part of it went; the rest is kept for [`Tail::flush`].
    Begun,
}

/// The rest of one frame a non-blocking line took only in part, sent before any other byte so
/// that the reader never sees two frames interleaved (no allocation: a fixed buffer).
#[derive(Debug, Clone)]
struct Tail {
    /// `buf[at..len]` is still to go.
    buf: [u8; MAX_REQUEST],
    at: usize,
    len: usize,
}

impl Tail {
    /// Nothing pending.
    fn new() -> Self {
        Self { buf: [0; MAX_REQUEST], at: 0, len: 0 }
    }

    /// What is still to go.
    fn rest(&self) -> &[u8] {
        &self.buf[self.at..self.len]
    }

    /// Forgets the rest (it went by other means).
    fn clear(&mut self) {
        (self.at, self.len) = (0, 0);
    }

    /// Writes what is left by `write` (which returns the bytes the line took); whether nothing is.
    fn flush(&mut self, mut write: impl FnMut(&[u8]) -> usize) -> bool {
        if self.at < self.len {
            self.at += write(&self.buf[self.at..self.len]).min(self.len - self.at);
        }
        self.at >= self.len
    }

    /// Writes `frame` by `write` after any rest; keeps the part the line did not take.
    fn send(&mut self, frame: &[u8], mut write: impl FnMut(&[u8]) -> usize) -> Sent {
        if !self.flush(&mut write) {
            return Sent::Dropped;
        }
        let w = write(frame).min(frame.len());
        if w == 0 {
            return Sent::Dropped;
        }
        if w == frame.len() {
            return Sent::Whole;
        }
        let rest = frame.len() - w;
        self.buf[..rest].copy_from_slice(&frame[w..]);
        (self.at, self.len) = (0, rest);
        Sent::Begun
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::net::TcpListener;
    use std::os::fd::AsRawFd;

    fn small_buffer(fd: i32, opt: i32) {
        let size: libc::c_int = 2048;
        // SAFETY: a valid descriptor and an int option.
        let r = unsafe {
            libc::setsockopt(fd, libc::SOL_SOCKET, opt, (&size as *const libc::c_int).cast(), size_of_val(&size) as u32)
        };
        assert_eq!(r, 0, "setsockopt: {}", std::io::Error::last_os_error());
    }

    /// What a scripted line has taken.
    type Taken = std::rc::Rc<std::cell::RefCell<Vec<u8>>>;

    /// A line that takes `budget[k]` bytes at its k-th write (then everything), in `got`.
    fn scripted(budget: &[usize]) -> (impl FnMut(&[u8]) -> usize + '_, Taken) {
        let got = std::rc::Rc::new(std::cell::RefCell::new(Vec::new()));
        let sink = got.clone();
        let mut k = 0;
        let write = move |b: &[u8]| {
            let take = budget.get(k).copied().unwrap_or(usize::MAX).min(b.len());
            k += 1;
            sink.borrow_mut().extend_from_slice(&b[..take]);
            take
        };
        (write, got)
    }

    fn frame(i: u8) -> Vec<u8> {
        let mut out = [0u8; MAX_REQUEST];
        let p = [i, 0xA5, 0x5A, 1, 2, 3, 4, i];
        let n = encode_request(MspVersion::V1, MSP_SET_RAW_RC, &p, &mut out).unwrap();
        out[..n].to_vec()
    }

    /// Frames through a line that takes some in part, some not at all: what arrives is exactly
    /// the frames said sent, whole and in order; a frame offered while a rest is pending is dropped.
    #[test]
    fn a_frame_the_line_takes_in_part_is_finished_before_the_next_and_none_interleave() {
        let n = frame(0).len();
        // Writes: frame 0 whole; frame 1 takes 5 bytes; its rest takes 3 (frame 2 dropped: rest
        // pending); the rest again takes 0 (frame 3 dropped); then the rest whole and frame 4
        // whole; frame 5 takes nothing (dropped); frame 6: whole.
        let budget = [n, 5, 3, 0, n, n, 0, n];
        let (mut write, got) = scripted(&budget);
        let mut tail = Tail::new();
        let said: Vec<Sent> = (0..7).map(|i| tail.send(&frame(i), &mut write)).collect();
        use Sent::*;
        assert_eq!(said, [Whole, Begun, Dropped, Dropped, Whole, Dropped, Whole]);
        assert!(tail.rest().is_empty());
        let expected: Vec<u8> = [0, 1, 4, 6].iter().flat_map(|&i| frame(i)).collect();
        assert_eq!(*got.borrow(), expected, "frames 0, 1, 4 and 6, each whole, in order");
        let mut parser = MspParser::new();
        let ids: Vec<u8> = got.borrow().iter().filter_map(|&b| parser.push(b).map(|f| f.payload[0])).collect();
        assert_eq!(ids, [0, 1, 4, 6]);
        assert_eq!(parser.garbage_bytes + parser.bad_checksums, 0);
    }

    /// The rest goes out by `flush` alone (the loop's call each tick), a little at a time.
    #[test]
    fn a_rest_is_finished_by_flush_alone() {
        let n = frame(9).len();
        let (mut write, got) = scripted(&[2, 0, 4, 1]);
        let mut tail = Tail::new();
        assert_eq!(tail.send(&frame(9), &mut write), Sent::Begun);
        assert_eq!(tail.rest().len(), n - 2);
        assert!(!tail.flush(&mut write), "took nothing");
        assert!(!tail.flush(&mut write), "took 4");
        assert!(!tail.flush(&mut write), "took 1");
        assert!(tail.flush(&mut write), "took the rest");
        assert!(tail.flush(&mut write), "nothing left: no write");
        assert_eq!(*got.borrow(), frame(9));
    }

    /// A real local TCP line whose reader stops reading: frames are written until the line is
    /// full (then dropped, never blocking), and the reader then gets every frame said sent, whole
    /// and in order, whether or not the kernel took one in part (here it seldom does).
    #[test]
    fn a_full_tcp_line_drops_frames_and_every_frame_sent_arrives_whole() {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        small_buffer(listener.as_raw_fd(), libc::SO_RCVBUF);
        let client = TcpStream::connect(listener.local_addr().unwrap()).unwrap();
        small_buffer(client.as_raw_fd(), libc::SO_SNDBUF);
        let (mut server, _) = listener.accept().unwrap();
        let mut msp = Msp::new(client).unwrap();
        let mut got = Vec::new();
        for round in 0..3u8 {
            let mut refused = 0;
            let mut i = 0u8;
            while refused < 3 {
                let p = [i, round, 0xA5, 0x5A, 1, 2, 3, 4];
                if !msp.send(MSP_SET_RAW_RC, &p) {
                    refused += 1;
                }
                i = i.wrapping_add(1);
            }
            server.set_read_timeout(Some(Duration::from_millis(200))).unwrap();
            let mut buf = [0u8; 4096];
            loop {
                msp.flush();
                match server.read(&mut buf) {
                    Ok(0) => break,
                    Ok(n) => got.extend_from_slice(&buf[..n]),
                    Err(_) if msp.flush() => break,
                    Err(_) => {}
                }
            }
        }
        assert!(msp.dropped >= 9, "the line was full three times: {} dropped", msp.dropped);
        let n = frame(0).len();
        assert_eq!(got.len(), n * msp.sent as usize, "bytes for {} frames, {} partial", msp.sent, msp.partial);
        let mut parser = MspParser::new();
        let frames = got.iter().filter(|&&b| parser.push(b).is_some_and(|f| f.cmd == MSP_SET_RAW_RC)).count();
        assert_eq!(frames as u64, msp.sent, "every frame sent arrived whole");
        assert_eq!(parser.garbage_bytes + parser.bad_checksums, 0);
    }

    #[test]
    fn a_lock_held_by_another_is_waited_for_then_refused_naming_the_holder() {
        let dir = std::env::temp_dir().join(format!("quadstep-lock-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("sitl.lock");
        let held = SitlLock::take_at(&path, Duration::from_secs(1)).unwrap();
        let said = std::fs::read_to_string(&path).unwrap();
        assert!(said.starts_with(&format!("pid {}", std::process::id())), "{said}");
        // flock locks belong to the open file description: a second open in this process waits.
        let e = SitlLock::take_at(&path, Duration::from_millis(100)).err().expect("the lock is held");
        let msg = e.to_string();
        assert!(msg.contains(&said) && msg.contains("--lock-wait") && msg.contains("0.1 s"), "{msg}");
        drop(held);
        assert!(SitlLock::take_at(&path, Duration::from_millis(100)).is_ok(), "free again");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
