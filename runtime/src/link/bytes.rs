//! The wire messages as bytes, for the transports that move bytes (a raw page, sockets).
//!
//! `Sample` and `Command` are `#[repr(C)]` structs of `u32`, `u64` and `f64` with no
//! padding (the layout test in `common::wire` pins their sizes), so every byte pattern
//! of the right length is a valid value and the bytes are exactly what iceoryx2 moves.

use common::wire::{Command, Sample};

/// A wire message that is plain bytes.
///
/// # Safety
/// Implementors are padding-free `#[repr(C)]` structs of integers and floats.
pub unsafe trait WireBytes: Copy {
    /// Its size in bytes.
    const SIZE: usize = std::mem::size_of::<Self>();
}

// SAFETY: padding-free repr(C) structs of u32/u64/f64 (layout test in `wire`).
unsafe impl WireBytes for Sample {}
// SAFETY: as above.
unsafe impl WireBytes for Command {}
// SAFETY: padding-free repr(C) structs of u32/u64/f64 (layout test in `wire`).
unsafe impl WireBytes for common::wire::Truth {}
// SAFETY: as above (u32 fields only).
unsafe impl WireBytes for common::wire::Hello {}
// SAFETY: as above.
unsafe impl WireBytes for common::wire::VehicleInfo {}

/// The bytes of a message.
#[inline]
pub fn as_bytes<T: WireBytes>(v: &T) -> &[u8] {
    // SAFETY: T is one of the padding-free repr(C) wire messages (see the module doc).
    unsafe { std::slice::from_raw_parts(v as *const T as *const u8, T::SIZE) }
}

/// A message from at least `T::SIZE` bytes; `None` when there are fewer.
#[inline]
pub fn from_bytes<T: WireBytes>(b: &[u8]) -> Option<T> {
    if b.len() < T::SIZE {
        return None;
    }
    // SAFETY: enough bytes, unaligned read, and every bit pattern is a valid T.
    Some(unsafe { std::ptr::read_unaligned(b.as_ptr() as *const T) })
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::wire::Header;

    #[test]
    fn round_trip_through_bytes() {
        let mut c = Command { header: Header::new(7, 1, 99), compute_ns: 3, ..Default::default() };
        c.omega[0] = 1.5;
        let b = as_bytes(&c).to_vec();
        assert_eq!(b.len(), 184);
        assert_eq!(from_bytes::<Command>(&b), Some(c));
        assert_eq!(from_bytes::<Sample>(&b[..10]), None);
    }
}
