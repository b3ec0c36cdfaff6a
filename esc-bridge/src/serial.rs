//! The byte sink the frames go to: a real serial device (or a pseudo-terminal)
//! opened `O_RDWR | O_NOCTTY`, put in raw mode with `cfmakeraw` and the baud
//! rate set with `cfsetispeed`/`cfsetospeed`, through libc termios (no system
//! library beyond libc).

use std::fs::File;
use std::io::Write;
use std::os::fd::AsRawFd;
use std::os::unix::fs::OpenOptionsExt;
use std::path::Path;

/// Where encoded frames are written.
pub trait ByteSink {
    /// Writes all of `bytes` (blocking until the kernel has taken them).
    fn write_frame(&mut self, bytes: &[u8]) -> std::io::Result<()>;
    /// Waits until everything written has left (serial: `tcdrain`).
    fn drain(&mut self) -> std::io::Result<()> {
        Ok(())
    }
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
        }
        Ok(Self { file, path: p, baud })
    }
}

impl ByteSink for SerialPort {
    #[inline]
    fn write_frame(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        self.file.write_all(bytes)
    }

    fn drain(&mut self) -> std::io::Result<()> {
        // SAFETY: an open descriptor owned by `self.file`.
        if unsafe { libc::tcdrain(self.file.as_raw_fd()) } != 0 {
            return Err(std::io::Error::last_os_error());
        }
        Ok(())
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
        // SAFETY: closing the master we opened.
        unsafe { libc::close(master) };
    }
}
