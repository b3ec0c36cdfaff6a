//! The line to the ESCs or the flight controller: a real serial device (or a
//! pseudo-terminal) opened `O_RDWR | O_NOCTTY`, put in raw mode with `cfmakeraw`
//! and the baud rate set with `cfsetispeed`/`cfsetospeed`, through libc termios
//! (no system library beyond libc); or a TCP connection (`tcp:HOST:PORT`:
//! Betaflight SITL's UARTs, ser2net, a Wi-Fi serial bridge) with Nagle off.
//!
//! Both are written blocking (a frame is a few bytes; the kernel takes it at once)
//! and read without ever waiting: [`ByteSink::read_available`] returns what has
//! arrived, or nothing, so the tick never blocks on the line.

use std::fs::File;
use std::io::Write;
use std::net::{TcpStream, ToSocketAddrs};
use std::os::fd::AsRawFd;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Where encoded frames are written, and (for request/answer protocols) answers read.
pub trait ByteSink {
    /// Writes all of `bytes` (blocking until the kernel has taken them).
    fn write_frame(&mut self, bytes: &[u8]) -> std::io::Result<()>;
    /// Waits until everything written has left (serial: `tcdrain`).
    fn drain(&mut self) -> std::io::Result<()> {
        Ok(())
    }
    /// Reads what has arrived into `buf` without waiting: `Ok(0)` when nothing has; an
    /// `UnexpectedEof` error when the peer closed the line. Allocation-free.
    fn read_available(&mut self, _buf: &mut [u8]) -> std::io::Result<usize> {
        Ok(0)
    }
    /// Waits up to `timeout` for bytes to read (poll(2)); true when some are there. Not for the tick.
    fn wait_readable(&mut self, timeout: Duration) -> std::io::Result<bool> {
        std::thread::sleep(timeout);
        Ok(false)
    }
}

/// Reads without waiting from a descriptor: `recv(MSG_DONTWAIT)` on a socket, `read` on a
/// terminal in raw mode with VMIN = VTIME = 0.
fn read_now(fd: i32, buf: &mut [u8], socket: bool) -> std::io::Result<usize> {
    // SAFETY: `buf` is a valid, writable buffer of its length; `fd` is an open descriptor.
    let n = unsafe {
        if socket {
            libc::recv(fd, buf.as_mut_ptr() as *mut libc::c_void, buf.len(), libc::MSG_DONTWAIT)
        } else {
            libc::read(fd, buf.as_mut_ptr() as *mut libc::c_void, buf.len())
        }
    };
    if n > 0 {
        return Ok(n as usize);
    }
    if n == 0 {
        if socket && !buf.is_empty() {
            // A kind only, no message: nothing allocates on the tick, not even when the line dies
            // (`flight_controller::MspFailure` says it in words).
            return Err(std::io::ErrorKind::UnexpectedEof.into());
        }
        return Ok(0);
    }
    let e = std::io::Error::last_os_error();
    match e.kind() {
        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::Interrupted => Ok(0),
        _ => Err(e),
    }
}

/// Waits up to `timeout` for `fd` to be readable.
fn poll_readable(fd: i32, timeout: Duration) -> std::io::Result<bool> {
    let mut p = libc::pollfd { fd, events: libc::POLLIN, revents: 0 };
    let ms = timeout.as_millis().min(i32::MAX as u128) as i32;
    // SAFETY: one valid pollfd.
    let r = unsafe { libc::poll(&mut p, 1, ms) };
    if r < 0 {
        let e = std::io::Error::last_os_error();
        return if e.kind() == std::io::ErrorKind::Interrupted { Ok(false) } else { Err(e) };
    }
    Ok(r > 0)
}

impl ByteSink for Vec<u8> {
    fn write_frame(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        self.extend_from_slice(bytes);
        Ok(())
    }
}

/// A serial port could not be opened or configured.
#[derive(Debug, thiserror::Error)]
pub enum SerialError {
    /// open(2) failed.
    #[error("--serial {path}: cannot open: {source}")]
    Open {
        /// The device path.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The path is not a terminal device.
    #[error("--serial {path}: not a serial device (isatty is false)")]
    NotATty {
        /// The device path.
        path: String,
    },
    /// The baud rate has no termios constant.
    #[error("--baud {0}: allowed are 9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 921600, 1000000, 1500000, 2000000, 3000000")]
    Baud(u32),
    /// `--serial tcp:…` is not `tcp:HOST:PORT`.
    #[error("--serial {0}: expected a device path or tcp:HOST:PORT (e.g. tcp:127.0.0.1:5761)")]
    Endpoint(String),
    /// The TCP endpoint could not be reached.
    #[error("--serial {endpoint}: cannot connect: {source}")]
    Connect {
        /// The endpoint as given.
        endpoint: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// `--baud` with a TCP endpoint.
    #[error("--baud {baud}: applies to a serial device, not to {endpoint} (a TCP connection has no baud rate)")]
    BaudOnTcp {
        /// The rate given.
        baud: u32,
        /// The endpoint.
        endpoint: String,
    },
    /// A termios call failed.
    #[error("--serial {path}: {call} failed: {source}")]
    Termios {
        /// The device path.
        path: String,
        /// The libc call.
        call: &'static str,
        /// The OS error.
        source: std::io::Error,
    },
}

/// The termios speed constant of a baud rate.
pub fn speed_of(baud: u32) -> Option<libc::speed_t> {
    Some(match baud {
        9600 => libc::B9600,
        19200 => libc::B19200,
        38400 => libc::B38400,
        57600 => libc::B57600,
        115200 => libc::B115200,
        230400 => libc::B230400,
        460800 => libc::B460800,
        500000 => libc::B500000,
        921600 => libc::B921600,
        1_000_000 => libc::B1000000,
        1_500_000 => libc::B1500000,
        2_000_000 => libc::B2000000,
        3_000_000 => libc::B3000000,
        _ => return None,
    })
}

/// An open serial port in raw mode at a set baud rate.
#[derive(Debug)]
pub struct SerialPort {
    file: File,
    /// The device path.
    pub path: String,
    /// The baud rate set.
    pub baud: u32,
}

impl SerialPort {
    /// Opens `path` O_RDWR|O_NOCTTY, raw mode (cfmakeraw), 8N1, receiver on, modem lines ignored, `baud`.
    pub fn open(path: &Path, baud: u32) -> Result<Self, SerialError> {
        let p = path.display().to_string();
        let speed = speed_of(baud).ok_or(SerialError::Baud(baud))?;
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .custom_flags(libc::O_NOCTTY)
            .open(path)
            .map_err(|source| SerialError::Open { path: p.clone(), source })?;
        let fd = file.as_raw_fd();
        let fail = |call| SerialError::Termios { path: p.clone(), call, source: std::io::Error::last_os_error() };
        // SAFETY: `fd` is an open descriptor owned by `file`; `t` is a valid termios out-pointer.
        unsafe {
            if libc::isatty(fd) != 1 {
                return Err(SerialError::NotATty { path: p });
            }
            let mut t: libc::termios = std::mem::zeroed();
            if libc::tcgetattr(fd, &mut t) != 0 {
                return Err(fail("tcgetattr"));
            }
            libc::cfmakeraw(&mut t);
            t.c_cflag |= libc::CLOCAL | libc::CREAD;
            t.c_cflag &= !(libc::CSTOPB | libc::CRTSCTS);
            t.c_cc[libc::VMIN] = 0;
            t.c_cc[libc::VTIME] = 0;
            if libc::cfsetispeed(&mut t, speed) != 0 {
                return Err(fail("cfsetispeed"));
            }
            if libc::cfsetospeed(&mut t, speed) != 0 {
                return Err(fail("cfsetospeed"));
            }
            if libc::tcsetattr(fd, libc::TCSANOW, &t) != 0 {
                return Err(fail("tcsetattr"));
            }
            // Read back: tcsetattr succeeds when any one change was applied.
            let mut got: libc::termios = std::mem::zeroed();
            if libc::tcgetattr(fd, &mut got) != 0 {
                return Err(fail("tcgetattr"));
            }
            if libc::cfgetospeed(&got) != speed || got.c_lflag & libc::ICANON != 0 || got.c_oflag & libc::OPOST != 0 {
                return Err(SerialError::Termios {
                    path: p,
                    call: "tcsetattr (read back: raw mode or baud not applied)",
                    source: std::io::Error::other("settings differ after tcsetattr"),
                });
            }
            libc::tcflush(fd, libc::TCIOFLUSH);
            // Writes never block the tick for ever: a device that takes nothing (a board that
            // stopped reading its USB port) is waited for up to WRITE_TIMEOUT, then an error.
            let flags = libc::fcntl(fd, libc::F_GETFL);
            if flags < 0 || libc::fcntl(fd, libc::F_SETFL, flags | libc::O_NONBLOCK) != 0 {
                return Err(fail("fcntl(O_NONBLOCK)"));
            }
        }
        Ok(Self { file, path: p, baud })
    }
}

/// How long a write may wait for a serial device (or a TCP peer) to take a frame.
pub const WRITE_TIMEOUT: Duration = Duration::from_secs(2);

/// Writes all of `bytes` to a non-blocking descriptor, waiting with poll(POLLOUT) while it takes
/// nothing, up to [`WRITE_TIMEOUT`] in all.
fn write_all_within(file: &mut File, mut bytes: &[u8]) -> std::io::Result<()> {
    let deadline = std::time::Instant::now() + WRITE_TIMEOUT;
    while !bytes.is_empty() {
        match file.write(bytes) {
            Ok(0) => return Err(std::io::ErrorKind::WriteZero.into()),
            Ok(n) => bytes = &bytes[n..],
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                let left = deadline.saturating_duration_since(std::time::Instant::now());
                let mut p = libc::pollfd { fd: file.as_raw_fd(), events: libc::POLLOUT, revents: 0 };
                // SAFETY: one valid pollfd.
                let r = unsafe { libc::poll(&mut p, 1, left.as_millis().min(i32::MAX as u128) as i32) };
                if r == 0 || left.is_zero() {
                    return Err(std::io::ErrorKind::TimedOut.into());
                }
            }
            Err(e) => return Err(e),
        }
    }
    Ok(())
}

impl ByteSink for SerialPort {
    #[inline]
    fn write_frame(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        write_all_within(&mut self.file, bytes)
    }

    #[inline]
    fn read_available(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        read_now(self.file.as_raw_fd(), buf, false)
    }

    fn wait_readable(&mut self, timeout: Duration) -> std::io::Result<bool> {
        poll_readable(self.file.as_raw_fd(), timeout)
    }

    fn drain(&mut self) -> std::io::Result<()> {
        // SAFETY: an open descriptor owned by `self.file`.
        if unsafe { libc::tcdrain(self.file.as_raw_fd()) } != 0 {
            return Err(std::io::Error::last_os_error());
        }
        Ok(())
    }
}

/// Where the line goes: `--serial PATH` or `--serial tcp:HOST:PORT`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Endpoint {
    /// A serial device (or a pseudo-terminal's slave).
    Device(PathBuf),
    /// A TCP connection (Betaflight SITL's UART1 is tcp:127.0.0.1:5761).
    Tcp {
        /// Host name or address.
        host: String,
        /// Port.
        port: u16,
    },
}

impl Endpoint {
    /// Parses `tcp:HOST:PORT` (IPv6 in brackets: `tcp:[::1]:5761`), else a device path.
    pub fn parse(s: &str) -> Result<Self, SerialError> {
        let Some(rest) = s.strip_prefix("tcp:") else {
            return Ok(Self::Device(PathBuf::from(s)));
        };
        let bad = || SerialError::Endpoint(s.to_string());
        let (host, port) = rest.rsplit_once(':').ok_or_else(bad)?;
        let host = host.strip_prefix('[').and_then(|h| h.strip_suffix(']')).unwrap_or(host);
        let port: u16 = port.parse().map_err(|_| bad())?;
        if host.is_empty() || port == 0 {
            return Err(bad());
        }
        Ok(Self::Tcp { host: host.to_string(), port })
    }

    /// Whether the line answers over a byte stream a baud rate does not pace.
    pub fn is_tcp(&self) -> bool {
        matches!(self, Self::Tcp { .. })
    }
}

impl std::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Device(p) => write!(f, "{}", p.display()),
            Self::Tcp { host, port } if host.contains(':') => write!(f, "tcp:[{host}]:{port}"),
            Self::Tcp { host, port } => write!(f, "tcp:{host}:{port}"),
        }
    }
}

/// A TCP line: Nagle off (a frame leaves at once), blocking writes with a time-out, reads that never wait.
#[derive(Debug)]
pub struct TcpLine {
    stream: TcpStream,
    /// The endpoint as given.
    pub endpoint: String,
}

/// How long a TCP connect may take before the endpoint is called unreachable.
const TCP_TIMEOUT: Duration = Duration::from_secs(2);

impl TcpLine {
    /// Connects to `host:port` (each resolved address in turn, [`TCP_TIMEOUT`] each).
    pub fn connect(host: &str, port: u16) -> Result<Self, SerialError> {
        let endpoint = Endpoint::Tcp { host: host.to_string(), port }.to_string();
        let fail = |source| SerialError::Connect { endpoint: endpoint.clone(), source };
        let addrs = (host, port).to_socket_addrs().map_err(fail)?;
        let mut last = std::io::Error::new(std::io::ErrorKind::NotFound, "the host has no address");
        for a in addrs {
            match TcpStream::connect_timeout(&a, TCP_TIMEOUT) {
                Ok(stream) => {
                    stream.set_nodelay(true).map_err(fail)?;
                    stream.set_write_timeout(Some(WRITE_TIMEOUT)).map_err(fail)?;
                    return Ok(Self { stream, endpoint });
                }
                Err(e) => last = e,
            }
        }
        Err(fail(last))
    }
}

impl ByteSink for TcpLine {
    #[inline]
    fn write_frame(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        self.stream.write_all(bytes)
    }

    #[inline]
    fn read_available(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        read_now(self.stream.as_raw_fd(), buf, true)
    }

    fn wait_readable(&mut self, timeout: Duration) -> std::io::Result<bool> {
        poll_readable(self.stream.as_raw_fd(), timeout)
    }
}

/// An open line of either kind.
#[derive(Debug)]
pub enum Port {
    /// A serial device.
    Serial(SerialPort),
    /// A TCP connection.
    Tcp(TcpLine),
}

impl Port {
    /// Opens `endpoint`: a device at `baud`, or a TCP connection (a baud rate given for one is refused).
    pub fn open(endpoint: &Endpoint, baud: Option<u32>) -> Result<Self, SerialError> {
        match endpoint {
            Endpoint::Device(p) => Ok(Self::Serial(SerialPort::open(p, baud.unwrap_or(DEFAULT_BAUD))?)),
            Endpoint::Tcp { host, port } => {
                if let Some(baud) = baud {
                    return Err(SerialError::BaudOnTcp { baud, endpoint: endpoint.to_string() });
                }
                Ok(Self::Tcp(TcpLine::connect(host, *port)?))
            }
        }
    }
}

/// The baud rate of a serial device when `--baud` is not given.
pub const DEFAULT_BAUD: u32 = 115_200;

impl ByteSink for Port {
    #[inline]
    fn write_frame(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        match self {
            Self::Serial(s) => s.write_frame(bytes),
            Self::Tcp(t) => t.write_frame(bytes),
        }
    }
    fn drain(&mut self) -> std::io::Result<()> {
        match self {
            Self::Serial(s) => s.drain(),
            Self::Tcp(t) => t.drain(),
        }
    }
    #[inline]
    fn read_available(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        match self {
            Self::Serial(s) => s.read_available(buf),
            Self::Tcp(t) => t.read_available(buf),
        }
    }
    fn wait_readable(&mut self, timeout: Duration) -> std::io::Result<bool> {
        match self {
            Self::Serial(s) => s.wait_readable(timeout),
            Self::Tcp(t) => t.wait_readable(timeout),
        }
    }
}

/// Whether `baud` carries `frame_len`-byte frames at `rate_hz` (10 bits per byte, 8N1).
pub fn fits(baud: u32, frame_len: usize, rate_hz: f64) -> bool {
    frame_len as f64 * 10.0 * rate_hz <= baud as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pty_slave_opens_raw_at_the_baud_rate_and_other_files_are_refused() {
        // SAFETY: plain libc calls on descriptors we own; ptsname_r NUL-terminates within `buf`.
        let (master, slave) = unsafe {
            let m = libc::posix_openpt(libc::O_RDWR | libc::O_NOCTTY);
            assert!(m >= 0);
            assert_eq!(libc::grantpt(m) | libc::unlockpt(m), 0);
            let mut buf = [0 as libc::c_char; 128];
            assert_eq!(libc::ptsname_r(m, buf.as_mut_ptr(), buf.len()), 0);
            (m, std::ffi::CStr::from_ptr(buf.as_ptr()).to_string_lossy().into_owned())
        };
        let mut port = SerialPort::open(Path::new(&slave), 230_400).unwrap();
        // SAFETY: reading the termios of the port's own descriptor.
        unsafe {
            let mut t: libc::termios = std::mem::zeroed();
            assert_eq!(libc::tcgetattr(port.file.as_raw_fd(), &mut t), 0);
            assert_eq!(libc::cfgetospeed(&t), libc::B230400);
            assert_eq!(libc::cfgetispeed(&t), libc::B230400);
            assert_eq!(t.c_lflag & (libc::ICANON | libc::ECHO), 0, "raw: no line discipline, no echo");
            assert_eq!(t.c_oflag & libc::OPOST, 0, "raw: no output processing (no \\n → \\r\\n)");
        }
        // Bytes arrive unchanged at the master, 0x0A included.
        port.write_frame(&[0x44, 0x0A, 0x00, 0xFF]).unwrap();
        port.drain().unwrap();
        let mut got = [0u8; 8];
        // SAFETY: reading into a local buffer of its length.
        let n = unsafe { libc::read(master, got.as_mut_ptr() as *mut libc::c_void, got.len()) };
        assert_eq!(&got[..n as usize], &[0x44, 0x0A, 0x00, 0xFF]);
        let e = SerialPort::open(Path::new("/dev/null"), 115_200).unwrap_err().to_string();
        assert!(e.contains("not a serial device"), "{e}");
        let e = SerialPort::open(Path::new(&slave), 12_345).unwrap_err().to_string();
        assert!(e.contains("--baud 12345"), "{e}");
        let e = SerialPort::open(Path::new("/nonexistent/tty"), 115_200).unwrap_err().to_string();
        assert!(e.contains("/nonexistent/tty") && e.contains("cannot open"), "{e}");
        assert!(fits(115_200, 7, 1000.0) && !fits(115_200, 22, 1000.0) && fits(230_400, 22, 1000.0));
        // Answers written at the master are read by the port without waiting; nothing there is Ok(0).
        let mut buf = [0u8; 16];
        assert_eq!(port.read_available(&mut buf).unwrap(), 0);
        // SAFETY: writing a local buffer of its length to the master we own.
        assert_eq!(unsafe { libc::write(master, b"$M>".as_ptr() as *const libc::c_void, 3) }, 3);
        assert!(port.wait_readable(Duration::from_secs(5)).unwrap());
        assert_eq!(port.read_available(&mut buf).unwrap(), 3);
        assert_eq!(&buf[..3], b"$M>");
        // SAFETY: closing the master we opened.
        unsafe { libc::close(master) };
    }

    #[test]
    fn endpoints_parse_as_device_paths_or_tcp_host_port() {
        assert_eq!(Endpoint::parse("/dev/ttyACM0").unwrap(), Endpoint::Device("/dev/ttyACM0".into()));
        let t = Endpoint::parse("tcp:127.0.0.1:5761").unwrap();
        assert_eq!(t, Endpoint::Tcp { host: "127.0.0.1".into(), port: 5761 });
        assert_eq!(t.to_string(), "tcp:127.0.0.1:5761");
        let v6 = Endpoint::parse("tcp:[::1]:5762").unwrap();
        assert_eq!(v6, Endpoint::Tcp { host: "::1".into(), port: 5762 });
        assert_eq!(v6.to_string(), "tcp:[::1]:5762");
        for bad in ["tcp:", "tcp:host", "tcp::5761", "tcp:host:0", "tcp:host:99999", "tcp:host:x"] {
            let e = Endpoint::parse(bad).unwrap_err().to_string();
            assert!(e.contains(bad) && e.contains("tcp:HOST:PORT"), "{e}");
        }
    }

    #[test]
    fn a_tcp_line_writes_reads_without_waiting_and_sees_the_peer_close() {
        let server = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let port = server.local_addr().unwrap().port();
        let e = Port::open(&Endpoint::parse(&format!("tcp:127.0.0.1:{port}")).unwrap(), Some(115_200)).unwrap_err();
        assert!(e.to_string().contains("--baud 115200: applies to a serial device"), "{e}");
        let (mut peer, mut line) = {
            let l = Port::open(&Endpoint::Tcp { host: "127.0.0.1".into(), port }, None).unwrap();
            (server.accept().unwrap().0, l)
        };
        let mut buf = [0u8; 8];
        assert_eq!(line.read_available(&mut buf).unwrap(), 0, "nothing has arrived: no wait");
        line.write_frame(b"ping").unwrap();
        let mut got = [0u8; 4];
        std::io::Read::read_exact(&mut peer, &mut got).unwrap();
        assert_eq!(&got, b"ping");
        peer.write_all(b"pong").unwrap();
        assert!(line.wait_readable(Duration::from_secs(5)).unwrap());
        assert_eq!(line.read_available(&mut buf).unwrap(), 4);
        drop(peer);
        assert!(line.wait_readable(Duration::from_secs(5)).unwrap());
        let e = line.read_available(&mut buf).unwrap_err();
        assert_eq!(e.kind(), std::io::ErrorKind::UnexpectedEof);
        drop(server);
        let e = Port::open(&Endpoint::Tcp { host: "127.0.0.1".into(), port }, None).unwrap_err().to_string();
        assert!(e.contains(&format!("--serial tcp:127.0.0.1:{port}: cannot connect")), "{e}");
    }
}
