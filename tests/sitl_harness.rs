//! The FC harness of tests/fc.rs: Betaflight SITL for real (MSP v1 and v2 over a plain TcpStream
//! client written here, MSP_SET_MOTOR read back, one client at a time, a killed firmware closing
//! the connection, a fresh eeprom at every start) and every FakeFc behaviour.
//!
//! The SITL tests take the host-wide process lock (`serial()`) and then the SITL lock; the FakeFc
//! tests take neither (a port of their own each) and run in parallel. Every test body runs under a
//! watchdog; waits are for events (an answer, a log line, a count), bounded by counts or limits.

use std::io::{ErrorKind, Read, Write};
use std::net::{Ipv4Addr, SocketAddr, TcpStream};
use std::time::{Duration, Instant};

use integration::fc::{
    msp_v1_frame, msp_v2_frame, sitl_binary, under_watchdog, Behaviour, FakeFc, Sitl, BETAFLIGHT_MOTOR_CONFIG,
    BETAFLIGHT_STATUS, MSP_API_VERSION, MSP_FC_VARIANT, MSP_MOTOR, MSP_MOTOR_CONFIG, MSP_SET_MOTOR, MSP_STATUS,
    STATUS_ARMING_DISABLE_OFFSET, STATUS_FLAGS_OFFSET,
};
use integration::serial;

/// The watchdog of a SITL test (the firmware build, if any, happens before it).
const SITL_LIMIT: Duration = Duration::from_secs(120);
/// The watchdog of a FakeFc test.
const FAKE_LIMIT: Duration = Duration::from_secs(60);
/// How long a client read may block before the test fails (never reached when things work).
const READ_LIMIT: Duration = Duration::from_secs(5);
/// A command no Betaflight handles (v1) and one in the unassigned v2 range.
const UNKNOWN_V1: u16 = 63;
const UNKNOWN_V2: u16 = 0x3003;
/// Arming-disable flags that the simulator state clears: CALIBRATING (gyro) and ANGLE (attitude).
const ARMING_DISABLED_CALIBRATING: u32 = 1 << 12;
const ARMING_DISABLED_ANGLE: u32 = 1 << 8;

/// One MSP answer as read off the wire.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Frame {
    /// b'M' (v1) or b'X' (v2).
    version: u8,
    /// b'>' (answer) or b'!' (error).
    dir: u8,
    cmd: u16,
    payload: Vec<u8>,
}

/// A plain MSP client: writes requests, parses answers (checksums checked), skipping and counting
/// any bytes that are not part of a valid answer frame.
struct Client {
    s: TcpStream,
    buf: Vec<u8>,
    /// Bytes dropped before valid frames.
    skipped: u64,
}

impl Client {
    fn connect(port: u16) -> Client {
        let s = TcpStream::connect((Ipv4Addr::LOCALHOST, port)).unwrap_or_else(|e| panic!("connect :{port}: {e}"));
        s.set_read_timeout(Some(READ_LIMIT)).unwrap();
        s.set_nodelay(true).unwrap();
        Client { s, buf: Vec::new(), skipped: 0 }
    }

    fn send_v1(&mut self, cmd: u16, payload: &[u8]) {
        self.s.write_all(&msp_v1_frame(b'<', cmd as u8, payload)).unwrap();
    }

    fn send_v2(&mut self, cmd: u16, payload: &[u8]) {
        self.s.write_all(&msp_v2_frame(b'<', cmd, payload)).unwrap();
    }

    /// The next valid answer frame; Err on EOF (UnexpectedEof), a reset or the read limit.
    fn read_frame(&mut self) -> std::io::Result<Frame> {
        loop {
            if let Some(f) = self.parse() {
                return Ok(f);
            }
            let mut chunk = [0u8; 1024];
            match self.s.read(&mut chunk)? {
                0 => return Err(ErrorKind::UnexpectedEof.into()),
                n => self.buf.extend_from_slice(&chunk[..n]),
            }
        }
    }

    /// Takes a frame out of the buffer if a whole valid one is there (junk before it skipped).
    fn parse(&mut self) -> Option<Frame> {
        loop {
            let b = &self.buf;
            if b.is_empty() {
                return None;
            }
            if b[0] != b'$' {
                self.drop_byte();
                continue;
            }
            if b.len() < 3 {
                return None;
            }
            let header_ok = matches!(b[1], b'M' | b'X') && matches!(b[2], b'>' | b'!');
            if !header_ok {
                self.drop_byte();
                continue;
            }
            let (hdr, size, cmd) = if b[1] == b'M' {
                if b.len() < 5 {
                    return None;
                }
                (5, b[3] as usize, b[4] as u16)
            } else {
                if b.len() < 8 {
                    return None;
                }
                (8, u16::from_le_bytes([b[6], b[7]]) as usize, u16::from_le_bytes([b[4], b[5]]))
            };
            let len = hdr + size + 1;
            if b.len() < len {
                return None;
            }
            let check = if b[1] == b'M' {
                b[3..len - 1].iter().fold(0u8, |a, x| a ^ x)
            } else {
                b[3..len - 1].iter().fold(0u8, |c, &x| crc8(c, x))
            };
            if check != b[len - 1] {
                self.drop_byte();
                continue;
            }
            let f = Frame { version: b[1], dir: b[2], cmd, payload: b[hdr..len - 1].to_vec() };
            self.buf.drain(..len);
            return Some(f);
        }
    }

    fn drop_byte(&mut self) {
        self.buf.remove(0);
        self.skipped += 1;
    }

    /// Sends a v1 request and returns its answer, which must be for `cmd`.
    fn ask_v1(&mut self, cmd: u16, payload: &[u8]) -> Frame {
        self.send_v1(cmd, payload);
        let f = self.read_frame().unwrap_or_else(|e| panic!("v1 cmd {cmd}: {e}"));
        assert_eq!((f.version, f.cmd), (b'M', cmd), "{f:?}");
        f
    }

    /// Sends a v2 request and returns its answer, which must be for `cmd`.
    fn ask_v2(&mut self, cmd: u16, payload: &[u8]) -> Frame {
        self.send_v2(cmd, payload);
        let f = self.read_frame().unwrap_or_else(|e| panic!("v2 cmd {cmd}: {e}"));
        assert_eq!((f.version, f.cmd), (b'X', cmd), "{f:?}");
        f
    }

    /// True once the peer has closed (EOF or reset) within the read limit; false on a timeout.
    fn sees_close(&mut self) -> bool {
        let mut chunk = [0u8; 256];
        loop {
            match self.s.read(&mut chunk) {
                Ok(0) => return true,
                Ok(_) => continue,
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => return false,
                Err(_) => return true,
            }
        }
    }
}

/// CRC-8/DVB-S2, written here again so that the client checks fc.rs's encoder.
fn crc8(crc: u8, byte: u8) -> u8 {
    let mut c = crc ^ byte;
    for _ in 0..8 {
        c = if c & 0x80 != 0 { (c << 1) ^ 0xD5 } else { c << 1 };
    }
    c
}

fn motors_payload(v: [u16; 8]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn u16s(p: &[u8]) -> Vec<u16> {
    p.chunks_exact(2).map(|c| u16::from_le_bytes([c[0], c[1]])).collect()
}

fn u32_at(p: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(p[at..at + 4].try_into().unwrap())
}

/// Runs a SITL test body: the process lock first, the firmware built outside the watchdog.
fn sitl_test(body: impl FnOnce() + Send + 'static) {
    let _g = serial();
    sitl_binary();
    under_watchdog(SITL_LIMIT, body);
}

#[test]
fn sitl_answers_msp_v1_and_v2_and_reads_back_set_motor() {
    sitl_test(|| {
        let t = Instant::now();
        let sitl = Sitl::start();
        eprintln!("SITL ready {:?} after the spawn, in {} boot(s)", t.elapsed(), sitl.boots());
        assert_eq!(sitl.port(), 5761);
        assert_eq!(sitl.endpoint(), "tcp:127.0.0.1:5761");
        let log = sitl.log();
        assert!(log.contains("[FLASH_Unlock] created 'eeprom.bin'"), "a fresh eeprom, factory defaults:\n{log}");
        assert!(sitl.dir().join("eeprom.bin").is_file());

        let mut c = Client::connect(sitl.port());
        assert_eq!(c.ask_v1(MSP_API_VERSION, &[]).payload, [0, 1, 47]);
        assert_eq!(c.ask_v2(MSP_API_VERSION, &[]).payload, [0, 1, 47]);
        assert_eq!(c.ask_v1(MSP_FC_VARIANT, &[]).payload, b"BTFL");
        let v = c.ask_v2(MSP_FC_VARIANT, &[]);
        assert_eq!((v.dir, v.payload.as_slice()), (b'>', &b"BTFL"[..]));
        assert_eq!(c.ask_v1(MSP_MOTOR_CONFIG, &[]).payload, BETAFLIGHT_MOTOR_CONFIG);
        let status = c.ask_v1(MSP_STATUS, &[]).payload;
        assert_eq!(status.len(), BETAFLIGHT_STATUS.len());
        assert_eq!(u32_at(&status, STATUS_FLAGS_OFFSET) & 1, 0, "disarmed: {status:02x?}");
        assert_eq!(c.ask_v1(UNKNOWN_V1, &[]).dir, b'!');
        let e = c.ask_v2(UNKNOWN_V2, &[]);
        assert_eq!((e.dir, e.payload.len()), (b'!', 0));

        // The simulator state arrives and is sane: the gyro calibrates and the attitude is level
        // (the two arming-disable reasons only the state clears), within a bounded number of reads.
        let mut reads = 0;
        loop {
            let s = c.ask_v1(MSP_STATUS, &[]).payload;
            let disabled = u32_at(&s, STATUS_ARMING_DISABLE_OFFSET);
            if disabled & (ARMING_DISABLED_CALIBRATING | ARMING_DISABLED_ANGLE) == 0 {
                break;
            }
            reads += 1;
            assert!(reads < 2000, "still calibrating or not level after {reads} reads: {disabled:#x}");
        }
        eprintln!("calibrated and level {:?} after the start ({reads} status reads)", t.elapsed());
        assert!(sitl.fdm_packets_sent() > 0);

        // Round trips (for the report: the firmware serves MSP from its 100 Hz serial task).
        let mut rtt: Vec<Duration> = (0..20)
            .map(|_| {
                let t = Instant::now();
                c.ask_v1(MSP_API_VERSION, &[]);
                t.elapsed()
            })
            .collect();
        rtt.sort();
        eprintln!("SITL MSP round trip: median {:?}, max {:?}", rtt[10], rtt[19]);

        assert_eq!(u16s(&c.ask_v1(MSP_MOTOR, &[]).payload), [1000, 1000, 1000, 1000, 0, 0, 0, 0]);
        for want in [[1100, 1200, 1300, 1400], [1500, 1600, 1700, 1800]] {
            let ack = c.ask_v1(MSP_SET_MOTOR, &motors_payload([want[0], want[1], want[2], want[3], 0, 0, 0, 0]));
            assert_eq!((ack.dir, ack.payload.len()), (b'>', 0));
            // The mixer writes them on its next cycle: wait for the event, bounded by reads.
            let mut reads = 0;
            loop {
                reads += 1;
                let m = u16s(&c.ask_v1(MSP_MOTOR, &[]).payload);
                if m[..4] == want {
                    assert_eq!(m[4..], [0, 0, 0, 0]);
                    break;
                }
                assert!(reads < 50, "MSP_MOTOR still {m:?} after {reads} reads, want {want:?}");
            }
            eprintln!("MSP_MOTOR showed {want:?} at read {reads} after the ack");
        }
        // And over v2.
        let ack = c.ask_v2(MSP_SET_MOTOR, &motors_payload([1234, 1235, 1236, 1237, 0, 0, 0, 0]));
        assert_eq!(ack.dir, b'>');
        let mut reads = 0;
        while u16s(&c.ask_v2(MSP_MOTOR, &[]).payload)[..4] != [1234, 1235, 1236, 1237] {
            reads += 1;
            assert!(reads < 50, "v2 MSP_MOTOR not read back after {reads} reads");
        }
        assert_eq!(c.skipped, 0, "nothing but valid frames from the firmware");
    });
}

#[test]
fn sitl_serves_one_client_at_a_time_and_the_next_after_a_close() {
    sitl_test(|| {
        let sitl = Sitl::start();
        // Reconnect at once after each close, many times: every new client is served.
        for i in 0..20 {
            let mut c = Client::connect(sitl.port());
            let f = c.ask_v1(MSP_API_VERSION, &[]);
            assert_eq!(f.payload, [0, 1, 47], "client {i}");
        }
        // A second client while one is connected is closed at once; the first one goes on.
        let mut first = Client::connect(sitl.port());
        assert_eq!(first.ask_v1(MSP_FC_VARIANT, &[]).payload, b"BTFL");
        let mut second = Client::connect(sitl.port());
        let _ = second.s.write_all(&msp_v1_frame(b'<', MSP_API_VERSION as u8, &[]));
        assert!(second.sees_close(), "a second concurrent client is dropped");
        assert_eq!(first.ask_v1(MSP_API_VERSION, &[]).payload, [0, 1, 47]);
        drop(first);
        drop(second);
        let mut again = Client::connect(sitl.port());
        assert_eq!(again.ask_v2(MSP_API_VERSION, &[]).payload, [0, 1, 47]);
    });
}

#[test]
fn killed_sitl_closes_the_connection_and_a_new_one_starts_fresh() {
    sitl_test(|| {
        let mut sitl = Sitl::start();
        let mut c = Client::connect(sitl.port());
        assert_eq!(c.ask_v1(MSP_API_VERSION, &[]).payload, [0, 1, 47]);
        // Change a setting in RAM (not saved) to see it gone after the restart.
        c.ask_v1(MSP_SET_MOTOR, &motors_payload([1300, 1300, 1300, 1300, 0, 0, 0, 0]));
        sitl.kill();
        assert!(c.sees_close(), "the client sees EOF or a reset after the kill");
        drop(c); // our end of the old connection closed too, before the next firmware binds
        sitl.kill(); // idempotent
        let addr = SocketAddr::from((Ipv4Addr::LOCALHOST, sitl.port()));
        assert!(TcpStream::connect_timeout(&addr, Duration::from_secs(1)).is_err(), "nothing listens after the kill");
        let first_dir = sitl.dir().to_path_buf();
        drop(sitl);
        assert!(!first_dir.exists(), "the temp dir is removed on drop");

        let sitl = Sitl::start();
        assert_ne!(sitl.dir(), first_dir);
        assert!(sitl.log().contains("[FLASH_Unlock] created 'eeprom.bin'"));
        let mut c = Client::connect(sitl.port());
        assert_eq!(u16s(&c.ask_v1(MSP_MOTOR, &[]).payload), [1000, 1000, 1000, 1000, 0, 0, 0, 0]);
    });
}

/// The capture of Betaflight SITL answering MSP_STATUS that FakeFc reproduces.
const STATUS_CAPTURE: [u8; 31] = [
    0x24, 0x4d, 0x3e, 0x19, 0x65, 0x9c, 0x00, 0x00, 0x00, 0x23, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x1d, 0x04, 0x01, 0x00, 0x00, 0x00, 0x00, 0x00, 0x04, 0xdf,
];

#[test]
fn fake_fc_normal_answers_like_betaflight() {
    under_watchdog(FAKE_LIMIT, || {
        let fake = FakeFc::start(Behaviour::Normal);
        assert_eq!(fake.endpoint(), format!("tcp:127.0.0.1:{}", fake.port()));
        let mut c = Client::connect(fake.port());
        // The raw bytes of the status answer are the capture's.
        c.send_v1(MSP_STATUS, &[]);
        let mut raw = [0u8; 31];
        c.s.read_exact(&mut raw).unwrap();
        assert_eq!(raw, STATUS_CAPTURE);
        assert_eq!(c.ask_v1(MSP_API_VERSION, &[]).payload, [0, 1, 47]);
        assert_eq!(c.ask_v2(MSP_API_VERSION, &[]).payload, [0, 1, 47]);
        assert_eq!(c.ask_v1(MSP_FC_VARIANT, &[]).payload, b"BTFL");
        assert_eq!(c.ask_v2(MSP_FC_VARIANT, &[]).payload, b"BTFL");
        assert_eq!(c.ask_v2(MSP_STATUS, &[]).payload, BETAFLIGHT_STATUS);
        assert_eq!(c.ask_v1(MSP_MOTOR_CONFIG, &[]).payload, BETAFLIGHT_MOTOR_CONFIG);
        assert_eq!(u16s(&c.ask_v1(MSP_MOTOR, &[]).payload), [1000, 1000, 1000, 1000, 0, 0, 0, 0]);
        let ack = c.ask_v1(MSP_SET_MOTOR, &motors_payload([1100, 1200, 1300, 1400, 9, 9, 9, 9]));
        assert_eq!((ack.dir, ack.payload.len()), (b'>', 0));
        assert_eq!(u16s(&c.ask_v1(MSP_MOTOR, &[]).payload), [1100, 1200, 1300, 1400, 0, 0, 0, 0]);
        let ack = c.ask_v2(MSP_SET_MOTOR, &motors_payload([1500, 1501, 1502, 1503, 0, 0, 0, 0])[..8]);
        assert_eq!((ack.dir, ack.payload.len()), (b'>', 0));
        assert_eq!(u16s(&c.ask_v2(MSP_MOTOR, &[]).payload), [1500, 1501, 1502, 1503, 0, 0, 0, 0]);
        let e = c.ask_v1(UNKNOWN_V1, &[]);
        assert_eq!((e.dir, e.payload.len()), (b'!', 0));
        let e = c.ask_v2(UNKNOWN_V2, &[1, 2, 3]);
        assert_eq!((e.dir, e.payload.len()), (b'!', 0));
        // A corrupt request is dropped (no answer); the next one is served.
        let mut bad = msp_v1_frame(b'<', MSP_API_VERSION as u8, &[]);
        *bad.last_mut().unwrap() ^= 0xff;
        c.s.write_all(&bad).unwrap();
        assert_eq!(c.ask_v1(MSP_FC_VARIANT, &[]).payload, b"BTFL");
        assert_eq!(fake.bad_frames(), 1);

        assert_eq!(fake.requests(MSP_STATUS), 2);
        assert_eq!(fake.requests(MSP_SET_MOTOR), 2);
        assert_eq!(fake.requests(MSP_MOTOR), 3);
        assert_eq!(fake.requests(MSP_FC_VARIANT), 3);
        assert_eq!(fake.requests(UNKNOWN_V2), 1);
        assert_eq!(fake.requests_total(), 15);
        assert_eq!(fake.answers(), 15);
        assert_eq!(fake.set_motor_values(), vec![[1100, 1200, 1300, 1400], [1500, 1501, 1502, 1503]]);
        assert_eq!(c.skipped, 0);
        // The record outlives the fake.
        let record = fake.record();
        drop(c);
        drop(fake);
        assert_eq!(record.set_motor.lock().unwrap().len(), 2);
        assert!(record.closed.load(std::sync::atomic::Ordering::SeqCst));
    });
}

#[test]
fn fake_fc_armed_sets_the_armed_bit() {
    under_watchdog(FAKE_LIMIT, || {
        let fake = FakeFc::start(Behaviour::Armed);
        let mut c = Client::connect(fake.port());
        for s in [c.ask_v1(MSP_STATUS, &[]).payload, c.ask_v2(MSP_STATUS, &[]).payload] {
            assert_eq!(u32_at(&s, STATUS_FLAGS_OFFSET), 1);
            let mut rest = s.clone();
            rest[STATUS_FLAGS_OFFSET] &= !1;
            assert_eq!(rest, BETAFLIGHT_STATUS);
        }
    });
}

#[test]
fn fake_fc_garbage_between_answers_is_counted_exactly() {
    under_watchdog(FAKE_LIMIT, || {
        let fake = FakeFc::start(Behaviour::GarbageBetween { bytes_per_answer: 37 });
        let counter = fake.garbage_counter();
        let mut c = Client::connect(fake.port());
        for i in 0..60u16 {
            let f = if i % 2 == 0 { c.ask_v1(MSP_API_VERSION, &[]) } else { c.ask_v2(MSP_FC_VARIANT, &[]) };
            assert_eq!(f.dir, b'>');
            assert!(c.buf.is_empty(), "nothing left over after an answer");
        }
        // Pipelined: 20 requests in one write, 20 answers with junk between them.
        let mut burst = Vec::new();
        for _ in 0..20 {
            burst.extend(msp_v1_frame(b'<', MSP_STATUS as u8, &[]));
        }
        c.s.write_all(&burst).unwrap();
        for _ in 0..20 {
            assert_eq!(c.read_frame().unwrap().payload, BETAFLIGHT_STATUS);
        }
        assert_eq!(fake.garbage_sent(), 80 * 37);
        assert_eq!(c.skipped, 80 * 37, "every junk byte skipped by the client, no answer lost");
        drop(c);
        drop(fake);
        assert_eq!(counter.load(std::sync::atomic::Ordering::SeqCst), 80 * 37);

        // The junk itself: `$`, `M` and `X` among it, but no whole answer header.
        let fake = FakeFc::start(Behaviour::GarbageBetween { bytes_per_answer: 200 });
        let mut c = Client::connect(fake.port());
        c.send_v1(MSP_API_VERSION, &[]);
        let mut raw = vec![0u8; 200 + 9];
        c.s.read_exact(&mut raw).unwrap();
        let junk = &raw[..200];
        assert_eq!(&raw[200..205], b"$M>\x03\x01");
        assert!(junk.iter().filter(|&&b| b == b'$').count() >= 40, "{junk:02x?}");
        assert!(junk.contains(&b'M') && junk.contains(&b'X'));
        for h in [b"$M>", b"$M!", b"$X>", b"$X!"] {
            assert!(!junk.windows(3).any(|w| w == h), "junk holds a header {:?}", h);
        }
    });
}

#[test]
fn fake_fc_silent_reads_but_never_answers() {
    under_watchdog(FAKE_LIMIT, || {
        let fake = FakeFc::start(Behaviour::Silent);
        let mut c = Client::connect(fake.port());
        c.s.set_read_timeout(Some(Duration::from_millis(200))).unwrap();
        c.send_v1(MSP_API_VERSION, &[]);
        c.send_v2(MSP_STATUS, &[]);
        fake.wait_for_requests(2, Duration::from_secs(10));
        assert_eq!(fake.requests(MSP_STATUS), 1);
        assert!(!c.sees_close(), "still open, and nothing to read");
        assert_eq!(fake.answers(), 0);
        assert!(c.buf.is_empty());
    });
}

#[test]
fn fake_fc_stop_answering_after_n_keeps_the_connection_open() {
    under_watchdog(FAKE_LIMIT, || {
        let fake = FakeFc::start(Behaviour::StopAnsweringAfter(3));
        let mut c = Client::connect(fake.port());
        for _ in 0..3 {
            assert_eq!(c.ask_v1(MSP_API_VERSION, &[]).payload, [0, 1, 47]);
        }
        c.s.set_read_timeout(Some(Duration::from_millis(200))).unwrap();
        c.send_v1(MSP_API_VERSION, &[]);
        c.send_v1(MSP_SET_MOTOR, &motors_payload([1111, 1112, 1113, 1114, 0, 0, 0, 0]));
        fake.wait_for_requests(5, Duration::from_secs(10));
        assert!(!c.sees_close(), "open, silent");
        assert_eq!(fake.answers(), 3);
        assert_eq!(fake.set_motor_values(), vec![[1111, 1112, 1113, 1114]], "received, though not answered");
        assert!(!fake.closed());
    });
}

#[test]
fn fake_fc_close_after_n_closes_and_takes_no_second_connection() {
    under_watchdog(FAKE_LIMIT, || {
        let fake = FakeFc::start(Behaviour::CloseAfter(2));
        let mut c = Client::connect(fake.port());
        assert_eq!(c.ask_v1(MSP_API_VERSION, &[]).payload, [0, 1, 47]);
        assert_eq!(c.ask_v2(MSP_FC_VARIANT, &[]).payload, b"BTFL");
        let _ = c.s.write_all(&msp_v1_frame(b'<', MSP_API_VERSION as u8, &[]));
        assert!(
            matches!(c.read_frame(), Err(e) if e.kind() != ErrorKind::WouldBlock && e.kind() != ErrorKind::TimedOut)
        );
        assert_eq!(fake.answers(), 2);
        assert!(fake.closed());
        let addr = SocketAddr::from((Ipv4Addr::LOCALHOST, fake.port()));
        assert!(TcpStream::connect_timeout(&addr, Duration::from_secs(1)).is_err(), "one connection only");

        let fake = FakeFc::start(Behaviour::CloseAfter(0));
        let mut c = Client::connect(fake.port());
        assert!(c.sees_close(), "CloseAfter(0) closes at once");
    });
}

#[test]
fn fake_fc_answer_delay_delays_every_answer() {
    under_watchdog(FAKE_LIMIT, || {
        let delay = Duration::from_millis(50);
        let fake = FakeFc::start(Behaviour::AnswerDelay(delay));
        let mut c = Client::connect(fake.port());
        for _ in 0..3 {
            let t = Instant::now();
            assert_eq!(c.ask_v1(MSP_API_VERSION, &[]).payload, [0, 1, 47]);
            assert!(t.elapsed() >= delay, "{:?}", t.elapsed());
        }
    });
}

#[test]
fn fake_fc_drop_stops_it_before_and_during_a_connection() {
    under_watchdog(FAKE_LIMIT, || {
        // Nobody ever connects.
        drop(FakeFc::start(Behaviour::Normal));
        // A client is connected and idle.
        let fake = FakeFc::start(Behaviour::Silent);
        let mut c = Client::connect(fake.port());
        c.send_v1(MSP_API_VERSION, &[]);
        fake.wait_for_requests(1, Duration::from_secs(10));
        drop(fake);
        assert!(c.sees_close());
    });
}
