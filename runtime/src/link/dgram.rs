//! The loop over a connected datagram socket (Unix datagram or UDP): the baselines
//! `lockstep_uds` and `lockstep_udp` of `quadstep bench`, the `Sample`/`Command`
//! bytes exactly as iceoryx2 moves them.
//!
//! The socket is blocking with a receive timeout: [`Link::wait`] is one blocking
//! `recv` (kept for the next `try_receive`), `try_receive` one non-blocking `recv`,
//! so a tick costs the loop's try, the blocking receive and the send, as on iceoryx2.

use std::marker::PhantomData;
use std::net::UdpSocket;
use std::os::unix::net::UnixDatagram;
use std::time::Duration;

use super::bytes::{as_bytes, from_bytes, WireBytes};
use super::{Link, PlantEnd};
use crate::link::{PeerLiveness, SocketError, TransportError};
use crate::realtime::now_ns;
use common::wire::{Command, Sample};

/// A connected datagram socket.
pub trait Dgram {
    /// Sends one datagram.
    fn send_one(&self, b: &[u8]) -> std::io::Result<usize>;
    /// Receives one datagram (blocking up to the read timeout).
    fn recv_one(&self, b: &mut [u8]) -> std::io::Result<usize>;
    /// Receives one datagram if one is queued.
    fn recv_now(&self, b: &mut [u8]) -> std::io::Result<usize>;
    /// Sets the read timeout of `recv_one`.
    fn set_timeout(&self, t: Duration) -> std::io::Result<()>;
}

/// `recv(2)` with `MSG_DONTWAIT` on a socket's descriptor.
fn recv_dontwait(fd: std::os::fd::RawFd, b: &mut [u8]) -> std::io::Result<usize> {
    // SAFETY: `b` is a valid writable buffer of `b.len()` bytes for the duration of the call.
    let n = unsafe { libc::recv(fd, b.as_mut_ptr().cast(), b.len(), libc::MSG_DONTWAIT) };
    if n < 0 {
        Err(std::io::Error::last_os_error())
    } else {
        Ok(n as usize)
    }
}

macro_rules! dgram {
    ($t:ty) => {
        impl Dgram for $t {
            #[inline]
            fn send_one(&self, b: &[u8]) -> std::io::Result<usize> {
                self.send(b)
            }
            #[inline]
            fn recv_one(&self, b: &mut [u8]) -> std::io::Result<usize> {
                self.recv(b)
            }
            #[inline]
            fn recv_now(&self, b: &mut [u8]) -> std::io::Result<usize> {
                recv_dontwait(std::os::fd::AsRawFd::as_raw_fd(self), b)
            }
            fn set_timeout(&self, t: Duration) -> std::io::Result<()> {
                self.set_read_timeout(Some(t.max(Duration::from_micros(1))))
            }
        }
    };
}
dgram!(UnixDatagram);
dgram!(UdpSocket);

/// Receive buffer of a datagram link: room for the largest message (the 512-byte Vehicle) and more.
const DGRAM_BUF: usize = 1024;

/// One end of a loop over a datagram socket: sends `Out`, receives `In`.
pub struct DgramLink<S, Out, In> {
    sock: S,
    timeout: Option<Duration>,
    kept: Option<In>,
    short: Option<usize>,
    buf: [u8; DGRAM_BUF],
    /// Silence after which the peer counts as gone (a socket has no pid to watch).
    silence_ns: u64,
    last_rx: u64,
    _out: PhantomData<Out>,
}

impl<S: Dgram, Out, In> DgramLink<S, Out, In> {
    /// A link over a connected socket whose peer counts as gone after `silence` without a message.
    pub fn new(sock: S, silence: Duration) -> Self {
        let silence_ns = silence.as_nanos() as u64;
        let (timeout, kept, short, buf) = (None, None, None, [0; DGRAM_BUF]);
        Self { sock, timeout, kept, short, buf, silence_ns, last_rx: now_ns(), _out: PhantomData }
    }

    /// The socket.
    pub fn socket(&self) -> &S {
        &self.sock
    }
}

fn io(what: &'static str) -> impl FnOnce(std::io::Error) -> TransportError {
    move |source| SocketError { what, source }.into()
}

impl<S: Dgram, Out: WireBytes, In: WireBytes> Link for DgramLink<S, Out, In> {
    type Out = Out;
    type In = In;

    #[inline]
    fn send(&mut self, m: Out) -> Result<(), TransportError> {
        self.sock.send_one(as_bytes(&m)).map_err(io("send"))?;
        Ok(())
    }

    #[inline]
    fn try_receive(&mut self) -> Result<Option<In>, TransportError> {
        if let Some(m) = self.kept.take() {
            return Ok(Some(m));
        }
        if let Some(bytes) = self.short.take() {
            return Err(TransportError::ShortDatagram { bytes });
        }
        match self.sock.recv_now(&mut self.buf) {
            Ok(n) => {
                self.last_rx = now_ns();
                from_bytes::<In>(&self.buf[..n]).map(Some).ok_or(TransportError::ShortDatagram { bytes: n })
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => Ok(None),
            Err(e) => Err(io("receive")(e)),
        }
    }

    #[inline]
    fn wait(&mut self, timeout: Duration) {
        if self.kept.is_some() || self.short.is_some() {
            return;
        }
        if self.timeout != Some(timeout) && self.sock.set_timeout(timeout).is_ok() {
            self.timeout = Some(timeout);
        }
        // A timeout keeps nothing; a short datagram is reported by the next `try_receive`.
        if let Ok(n) = self.sock.recv_one(&mut self.buf) {
            self.last_rx = now_ns();
            self.kept = from_bytes::<In>(&self.buf[..n]);
            self.short = self.kept.is_none().then_some(n);
        }
    }

    fn peer_liveness(&mut self) -> PeerLiveness {
        if now_ns().saturating_sub(self.last_rx) > self.silence_ns {
            PeerLiveness::Dead
        } else {
            PeerLiveness::Alive
        }
    }
}

impl<S: Dgram> PlantEnd for DgramLink<S, Sample, Command> {}
