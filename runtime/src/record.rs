//! Per-tick records of a run, kept in preallocated memory during the loop and
//! written after it as raw `#[repr(C)]` records: exact bits, so a replay can
//! reproduce every command bit for bit.
//!
//! File layout: 8-byte magic `QSREC1\0\0`, u64 record size, u64 count (native
//! endian), then `count` records. A file still being written ([`crate::spool`]) has the count
//! [`OPEN_COUNT`]: it holds as many whole records as its length says (a killed writer's file).

use std::io::{Read, Write};
use std::path::Path;

use common::wire::{Command, Sample, Truth};

/// The file's first 8 bytes.
pub(crate) const MAGIC: &[u8; 8] = b"QSREC1\0\0";

/// The count of a file whose writer has not finished (or was killed): read its whole records.
pub const OPEN_COUNT: u64 = u64::MAX;

/// What the controller saw and answered, one per sample it processed.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C)]
pub struct CtrlRecord {
    /// The sample as received.
    pub sample: Sample,
    /// The command as sent.
    pub command: Command,
}

/// What the clock master sent, received and did in one tick: the one record of a tick,
/// from which `trace.csv`, the MCAP, the metrics, `esc.csv` and a replay are derived.
/// `F` is what the vehicle adds (the ESC bridge: the frame on the line; the simulated plant:
/// nothing, so a plant record is exactly the sample, command and truth).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C)]
pub struct TickRecord<F = ()> {
    /// The sample published.
    pub sample: Sample,
    /// The command applied this tick (zeroed when it missed its deadline).
    pub command: Command,
    /// The truth and applied wrench of the tick.
    pub truth: Truth,
    /// Round trip of this tick's command (ns; 0 when missed).
    pub round_trip_ns: u64,
    /// Wake-up lateness of this tick (ns; 0 at free pace).
    pub wake_lateness_ns: u64,
    /// Reference x_d at t (m), as the clock master computed it for the metrics.
    pub x_d: f64,
    /// Reference z_d at t (m).
    pub z_d: f64,
    /// What the vehicle adds.
    pub vehicle: F,
}

use common::wire::slot as wire_slot;

/// The simulated plant's record of a tick (`plant_record.bin`).
pub type PlantRecord = TickRecord<()>;

impl<F> TickRecord<F> {
    /// Whether this tick's command arrived in time (a missed tick records a zeroed command).
    pub fn fresh(&self) -> bool {
        self.truth.header.flags & common::wire::FLAG_HELD == 0
    }

    /// The trace row of tick's record for a vehicle of `kind` (the metrics' input).
    #[inline]
    pub fn row(&self, kind: common::vehicle::Kind, h: f64) -> common::metrics::TraceRow {
        match kind {
            common::vehicle::Kind::Planar => self.trace_row(h),
            common::vehicle::Kind::Quad => self.quad_row(h),
        }
    }

    /// The quad's row: true position and its reference, the tilt as θ, F and the pitch torque
    /// My as M, rotors 1 and 2 as Ω₁, Ω₂ (`trace.csv` of the quad has all four).
    #[inline]
    pub fn quad_row(&self, h: f64) -> common::metrics::TraceRow {
        let (r, s) = (self, &self.truth.state);
        let q = &s[wire_slot::QUAT..wire_slot::QUAT + 4];
        let tilt = (1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2])).clamp(-1.0, 1.0).acos();
        let rf = &r.sample.reference;
        common::metrics::TraceRow {
            tick: r.sample.header.tick,
            t: r.truth.header.tick as f64 * h,
            x: s[0],
            y: s[1],
            z: s[2],
            theta: tilt,
            x_d: rf[0][0],
            y_d: rf[1][0],
            z_d: rf[2][0],
            f: r.truth.f,
            m: r.truth.torque[1],
            omega1: r.truth.omega[0],
            omega2: r.truth.omega[1],
            m_computed: if self.fresh() { r.command.torque[1] } else { f64::NAN },
            saturated: r.truth.header.flags & common::wire::FLAG_SATURATED != 0,
        }
    }

    /// The trace row of this tick (`trace.csv`): true state at t, applied F, M and Ω held over [t, t+h).
    pub fn trace_row(&self, h: f64) -> common::metrics::TraceRow {
        let r = self;
        common::metrics::TraceRow {
            tick: r.sample.header.tick,
            t: r.truth.header.tick as f64 * h,
            x: r.truth.state[wire_slot::POS],
            z: r.truth.state[wire_slot::POS + 2],
            theta: r.truth.state[wire_slot::THETA],
            x_d: r.x_d,
            z_d: r.z_d,
            f: r.truth.f,
            m: r.truth.torque[1],
            omega1: r.truth.omega[0],
            omega2: r.truth.omega[1],
            // What the controller computed for this tick; none when its command missed.
            m_computed: if self.fresh() { r.command.torque[1] } else { f64::NAN },
            saturated: r.truth.header.flags & common::wire::FLAG_SATURATED != 0,
            y: 0.0,
            y_d: 0.0,
        }
    }
}

/// The CSV header of the quad's `trace.csv`.
pub const QUAD_TRACE_HEADER: &str = "t,x,y,z,roll,pitch,yaw,x_d,y_d,z_d,psi_d,F,Mx,My,Mz,omega1,omega2,omega3,omega4";

/// One row of the quad's `trace.csv`: the true position and attitude (roll, pitch, yaw, Z-Y-X,
/// rad) at t, the reference (x, y, z, ψ), and the wrench (F, Mx, My, Mz) and four rotor speeds
/// applied over [t, t+h).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuadTraceRow {
    /// Time (s).
    pub t: f64,
    /// Position (m, world, z up).
    pub p: [f64; 3],
    /// Roll, pitch, yaw (rad).
    pub euler: [f64; 3],
    /// Reference x, y, z (m) and ψ (rad).
    pub reference: [f64; 4],
    /// The wrench applied: F (N), Mx, My, Mz (N·m).
    pub wrench: [f64; 4],
    /// The rotor speeds applied (rad/s).
    pub omega: [f64; 4],
}

/// Writes the quad's `trace.csv` ([`QUAD_TRACE_HEADER`], a [`QuadTraceRow`] a line).
pub fn write_quad_trace_rows(path: &Path, rows: impl IntoIterator<Item = QuadTraceRow>) -> std::io::Result<()> {
    use std::io::Write;
    let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(w, "{QUAD_TRACE_HEADER}")?;
    for r in rows {
        let ([x, y, z], [roll, pitch, yaw], [xd, yd, zd, psid]) = (r.p, r.euler, r.reference);
        let ([f, mx, my, mz], [o1, o2, o3, o4]) = (r.wrench, r.omega);
        writeln!(
            w,
            "{},{x},{y},{z},{roll},{pitch},{yaw},{xd},{yd},{zd},{psid},{f},{mx},{my},{mz},{o1},{o2},{o3},{o4}",
            r.t
        )?;
    }
    w.flush()
}

/// Writes the quad's `trace.csv` from a flight's records ([`write_quad_trace_rows`]).
pub fn write_quad_trace_csv<F>(
    path: &Path,
    records: impl IntoIterator<Item = impl std::borrow::Borrow<TickRecord<F>>>,
    h: f64,
) -> std::io::Result<()> {
    write_quad_trace_rows(
        path,
        records.into_iter().map(|r| {
            let r = r.borrow();
            let (tr, rf) = (&r.truth, &r.sample.reference);
            let s = common::wire::QuadState::from_slots(&tr.state);
            QuadTraceRow {
                t: tr.header.tick as f64 * h,
                p: s.p,
                euler: s.euler(),
                reference: [rf[0][0], rf[1][0], rf[2][0], rf[3][0]],
                wrench: [tr.f, tr.torque[0], tr.torque[1], tr.torque[2]],
                omega: [tr.omega[0], tr.omega[1], tr.omega[2], tr.omega[3]],
            }
        }),
    )
}

/// Marker for the plain-old-data records this module writes.
///
/// # Safety
/// Implementors are `#[repr(C)]` and consist of integers and floats only, so
/// every bit pattern is a valid value and there are no pointers.
pub unsafe trait Pod: Copy + Default {}
// SAFETY: repr(C) structs of u32/u64/f64 fields only.
unsafe impl Pod for CtrlRecord {}
// SAFETY: repr(C) of the records above plus a vehicle part that is itself Pod.
unsafe impl<F: Pod> Pod for TickRecord<F> {}
// SAFETY: a zero-sized type has no bytes at all.
unsafe impl Pod for () {}
// SAFETY: repr(C) of u32/u64/f64 fields and arrays, laid out without padding (wire's layout test).
unsafe impl Pod for common::wire::VehicleInfo {}

/// Writes records to `path`.
pub fn write<T: Pod>(path: &Path, records: &[T]) -> std::io::Result<()> {
    let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
    w.write_all(MAGIC)?;
    w.write_all(&(std::mem::size_of::<T>() as u64).to_ne_bytes())?;
    w.write_all(&(records.len() as u64).to_ne_bytes())?;
    // SAFETY: T is Pod (see the trait), so its bytes are plain data.
    let bytes = unsafe { std::slice::from_raw_parts(records.as_ptr() as *const u8, std::mem::size_of_val(records)) };
    w.write_all(bytes)?;
    w.flush()
}

/// Opens a record file of `T` at `path` and reads its header: the reader at the first record, and
/// the count the header says ([`OPEN_COUNT`] for an open file). Refuses another file or record type.
fn open<T: Pod>(path: &Path) -> std::io::Result<(std::io::BufReader<std::fs::File>, u64)> {
    // The caller names the file: these say what is wrong with it.
    let bad = |m: String| std::io::Error::new(std::io::ErrorKind::InvalidData, m);
    let mut f = std::io::BufReader::new(std::fs::File::open(path)?);
    let mut head = [0u8; 24];
    f.read_exact(&mut head).map_err(|e| match e.kind() {
        std::io::ErrorKind::UnexpectedEof => bad("shorter than a record file's 24-byte header".into()),
        _ => e,
    })?;
    if &head[..8] != MAGIC {
        return Err(bad("not a quadstep record file".into()));
    }
    let size = u64::from_ne_bytes(head[8..16].try_into().expect("8 bytes"));
    let count = u64::from_ne_bytes(head[16..24].try_into().expect("8 bytes"));
    if size != std::mem::size_of::<T>() as u64 {
        return Err(bad(format!("record size {size}, expected {}", std::mem::size_of::<T>())));
    }
    Ok((f, count))
}

/// Reads records written by [`write`] or a spool; refuses a file of another record type or a
/// truncated one (an open file, [`OPEN_COUNT`], reads as its whole records).
pub fn read<T: Pod>(path: &Path) -> std::io::Result<Vec<T>> {
    let bad = |m: String| std::io::Error::new(std::io::ErrorKind::InvalidData, m);
    let (mut f, count) = open::<T>(path)?;
    let size = std::mem::size_of::<T>() as u64;
    let mut bytes = Vec::new();
    f.read_to_end(&mut bytes)?;
    // An open file: its whole records (a write cut short leaves part of one at the end).
    let count = if count == OPEN_COUNT && size > 0 {
        let whole = bytes.len() as u64 / size;
        bytes.truncate((whole * size) as usize);
        whole
    } else {
        count
    };
    if size.checked_mul(count) != Some(bytes.len() as u64) {
        return Err(bad(format!("{} bytes for {count} records of {size}", bytes.len())));
    }
    let mut out = vec![T::default(); count as usize];
    // SAFETY: T is Pod; the destination has exactly size·count bytes.
    unsafe { std::ptr::copy_nonoverlapping(bytes.as_ptr(), out.as_mut_ptr() as *mut u8, bytes.len()) };
    Ok(out)
}

/// Reads the records of a file written by [`write`] or a spool one at a time, so a long
/// flight's records never need to be in memory together; an iterator of the records, which
/// stops at the first failure [`Reader::finish`] then tells.
pub struct Reader<T: Pod> {
    file: std::io::BufReader<std::fs::File>,
    path: std::path::PathBuf,
    /// Records still to read (None: an open file, as many whole records as it holds).
    left: Option<u64>,
    error: Option<std::io::Error>,
    _t: std::marker::PhantomData<T>,
}

impl<T: Pod> Reader<T> {
    /// Opens `path`; refuses a file of another record type.
    pub fn open(path: &Path) -> std::io::Result<Self> {
        let (file, count) = open::<T>(path)?;
        let left = (count != OPEN_COUNT).then_some(count);
        Ok(Self { file, path: path.to_path_buf(), left, error: None, _t: std::marker::PhantomData })
    }

    /// Whether every record the header counts was read, or why not.
    pub fn finish(self) -> std::io::Result<()> {
        match (self.error, self.left) {
            (Some(e), _) => Err(e),
            (None, Some(n)) if n > 0 => Err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("{}: {n} records short of its count", self.path.display()),
            )),
            _ => Ok(()),
        }
    }
}

impl<T: Pod> Iterator for Reader<T> {
    type Item = T;
    fn next(&mut self) -> Option<T> {
        if self.error.is_some() || self.left == Some(0) {
            return None;
        }
        let mut out = T::default();
        // SAFETY: T is Pod: any bytes make a valid T, and the slice covers exactly its bytes.
        let bytes = unsafe { std::slice::from_raw_parts_mut(&mut out as *mut T as *mut u8, std::mem::size_of::<T>()) };
        match self.file.read_exact(bytes) {
            Ok(()) => {
                if let Some(n) = &mut self.left {
                    *n -= 1;
                }
                Some(out)
            }
            // An open file ends at its last whole record.
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof && self.left.is_none() => None,
            Err(e) => {
                self.error = Some(e);
                None
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_refusals() {
        let dir = std::env::temp_dir().join(format!("qsrec-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("r.bin");
        let mut recs = vec![CtrlRecord::default(); 3];
        recs[1].command.omega[0] = 1234.5;
        recs[2].sample.header.tick = 7;
        write(&p, &recs).unwrap();
        assert_eq!(read::<CtrlRecord>(&p).unwrap(), recs);
        assert!(read::<PlantRecord>(&p).is_err(), "other record type");
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() - 1]).unwrap();
        assert!(read::<CtrlRecord>(&p).is_err(), "truncated");
    }

    #[test]
    fn the_reader_gives_what_read_gives_and_tells_a_short_file() {
        let dir = std::env::temp_dir().join(format!("qsrec-reader-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("r.bin");
        let recs: Vec<CtrlRecord> = (0..5)
            .map(|i| {
                let mut r = CtrlRecord::default();
                r.sample.header.tick = i;
                r
            })
            .collect();
        write(&p, &recs).unwrap();
        let mut r = Reader::<CtrlRecord>::open(&p).unwrap();
        assert_eq!(r.by_ref().collect::<Vec<_>>(), recs);
        r.finish().unwrap();
        assert!(Reader::<PlantRecord>::open(&p).is_err(), "other record type");
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() - 1]).unwrap();
        let mut r = Reader::<CtrlRecord>::open(&p).unwrap();
        assert_eq!(r.by_ref().count(), 4);
        let e = r.finish().unwrap_err();
        assert_eq!(e.kind(), std::io::ErrorKind::UnexpectedEof, "a closed file cut short is an error: {e}");
    }
}
