//! Test support (host only): small synthetic artifacts and a NOR flash driver mock.
//!
//! The artifacts are valid in every respect the device checks (CRC, schema, dimensions,
//! finite values), so flash and protocol code can be exercised on a few kilobytes instead of a
//! trained basis; they are not a meaningful basis to solve on. [`NorMock`] is an
//! `embedded-storage` driver with power cuts, for the [`crate::norflash`] adapter's tests.

// Test support: a failure here is a bug in a test, and panicking is how it reports it.
#![allow(clippy::expect_used)]

use crate::norflash::MappedNorFlash;
use embedded_storage::nor_flash::{
    check_erase, check_read, check_write, ErrorType, NorFlash, NorFlashErrorKind, ReadNorFlash,
};
use psm_core::{ArtifactSpec, QuantScheme};
use std::ptr::NonNull;

/// A valid artifact over a `width × height` grid whose every cell is a state, with
/// `n_actions` actions and dimension `k`; every array depends on `seed`. Scales and offsets
/// are stored as `f32` ([`QuantScheme::Int8PerRow`]).
pub fn synthetic_artifact(width: u16, height: u16, n_actions: u8, k: u16, seed: u32) -> Vec<u8> {
    let n_states = width * height;
    let rows = n_states as usize * n_actions as usize * n_states as usize;
    let cells: Vec<(u16, u16)> = (0..n_states).map(|s| (s / width, s % width)).collect();
    let scales: Vec<f32> = (0..rows)
        .map(|r| (1 + (r as u32 * 3 + seed) % 7) as f32 / 127.0)
        .collect();
    let b: Vec<f32> = (0..rows)
        .map(|r| 0.001 * ((r as u32 * 13) ^ seed) as f32)
        .collect();
    let phibar: Vec<f32> = (0..n_states as usize * k as usize)
        .map(|i| (i as f32 - seed as f32) / 8.0)
        .collect();
    let w: Vec<f32> = (0..k).map(|i| 0.01 * i as f32).collect();
    let phi: Vec<i8> = (0..rows * k as usize)
        .map(|i| (((i as u32 * 37 + seed * 101) % 255) as i32 - 127) as i8)
        .collect();
    let spec = ArtifactSpec {
        n_states,
        n_actions,
        k,
        gamma: 0.95,
        radius: 10.0,
        norm_bound: 3.0,
        quant: QuantScheme::Int8PerRow,
        env: "synthetic",
        width,
        height,
        cells: &cells,
        phi_scales: &scales,
        b: &b,
        phibar: &phibar,
        w_feasible: &w,
        phi: &phi,
    };
    let mut out = vec![0u8; spec.max_encoded_len()];
    let len = spec
        .encode_into(&mut out)
        .expect("synthetic arrays are valid");
    out.truncate(len);
    out
}

/// An `embedded-storage` NOR flash driver in host memory, with power cuts.
///
/// It enforces NOR semantics: erase sets whole `ERASE`-byte pages to `0xFF`, a write must be
/// `WRITE`-aligned in offset and length and may only clear bits (a write that would set a
/// cleared bit is refused with [`NorFlashErrorKind::Other`]), and the memory stays at one
/// address for the mock's life, as a part's memory-mapped flash does ([`NorMock::mapped`]).
///
/// After [`NorMock::cut_power_after`]`(n)` the next `n` erases or writes complete; the one
/// after is interrupted, and it and every later one fail with [`NorFlashErrorKind::Other`]
/// until [`NorMock::restore_power`]. An interrupted operation changes nothing, or in torn mode
/// ([`NorMock::set_torn`]) stops part way through: the part works through the bytes in order,
/// so a torn write has cleared only the first of the bits it would clear (low bits first) and
/// a torn erase has erased only the first of the bytes it would erase. When the whole
/// operation would change at least two bits (or bytes), the torn one changes some, not all.
#[derive(Debug)]
pub struct NorMock<const WRITE: usize, const ERASE: usize> {
    /// The memory, allocated by [`Box`] and reached only through this pointer.
    mem: NonNull<[u8]>,
    ops: u64,
    budget: Option<u64>,
    powered: bool,
    torn: Option<u64>,
}

impl<const WRITE: usize, const ERASE: usize> NorMock<WRITE, ERASE> {
    /// An erased part of `pages` pages of `ERASE` bytes.
    pub fn new(pages: usize) -> Self {
        Self::from_bytes(vec![0xFF; pages * ERASE])
    }

    /// A part holding `bytes` (its capacity is their length).
    pub fn from_bytes(bytes: Vec<u8>) -> Self {
        NorMock {
            mem: NonNull::from(Box::leak(bytes.into_boxed_slice())),
            ops: 0,
            budget: None,
            powered: true,
            torn: None,
        }
    }

    /// Where the memory reads, for [`MappedNorFlash::new`].
    pub fn mapped(&self) -> *const [u8] {
        self.mem.as_ptr()
    }

    /// The mock behind the adapter, reading at [`NorMock::mapped`].
    pub fn into_mapped(self) -> Result<MappedNorFlash<Self>, crate::flash::FlashError> {
        let mapped = self.mapped();
        // SAFETY: `mapped` is this mock's allocation, which moves with it into the adapter
        // and is freed only when the adapter drops it; only the mock writes it.
        unsafe { MappedNorFlash::new(self, mapped) }
    }

    /// The memory's current contents.
    pub fn bytes(&self) -> &[u8] {
        // SAFETY: `mem` is this mock's live allocation, written only through `&mut self`,
        // which this borrow of `self` excludes.
        unsafe { self.mem.as_ref() }
    }

    /// Erases and writes completed since creation (interrupted ones do not count).
    pub fn ops(&self) -> u64 {
        self.ops
    }

    /// Lets the next `n` operations complete and cuts the power during the one after.
    pub fn cut_power_after(&mut self, n: u64) {
        self.budget = Some(n);
    }

    /// Powers the part back on and cancels any scheduled cut.
    pub fn restore_power(&mut self) {
        self.powered = true;
        self.budget = None;
    }

    /// Turns torn mode on with a seed for where interrupted operations stop, or off.
    pub fn set_torn(&mut self, seed: Option<u64>) {
        self.torn = seed;
    }

    /// The bytes `range` of the memory, writable.
    fn bytes_mut(&mut self, range: std::ops::Range<usize>) -> Result<&mut [u8], NorFlashErrorKind> {
        // SAFETY: as in `bytes`; `&mut self` makes this the only reference made from `mem`
        // while it lives (an adapter's reads of `mapped` need a shared borrow of it).
        let mem = unsafe { self.mem.as_mut() };
        mem.get_mut(range).ok_or(NorFlashErrorKind::OutOfBounds)
    }

    /// How many of an operation's `changes` steps to apply: all of them (`Ok`), or, when the
    /// power is or goes off, `Err` with how many the interrupted operation got through.
    fn admit(&mut self, changes: usize) -> Result<(), usize> {
        if !self.powered {
            return Err(0);
        }
        match self.budget {
            Some(0) => {
                self.powered = false;
                match self.torn {
                    Some(seed) if changes >= 2 => {
                        // A linear congruential step (Knuth's MMIX constants).
                        let next = seed
                            .wrapping_mul(6_364_136_223_846_793_005)
                            .wrapping_add(1_442_695_040_888_963_407);
                        self.torn = Some(next);
                        Err(1 + ((next >> 33) % (changes as u64 - 1)) as usize)
                    }
                    _ => Err(0),
                }
            }
            Some(n) => {
                self.budget = Some(n - 1);
                Ok(())
            }
            None => Ok(()),
        }
    }

    /// Counts a completed operation, or reports the interrupted one.
    fn finish(&mut self, admitted: Result<(), usize>) -> Result<(), NorFlashErrorKind> {
        match admitted {
            Ok(()) => {
                self.ops += 1;
                Ok(())
            }
            Err(_) => Err(NorFlashErrorKind::Other),
        }
    }
}

impl<const WRITE: usize, const ERASE: usize> Clone for NorMock<WRITE, ERASE> {
    fn clone(&self) -> Self {
        let mut copy = Self::from_bytes(self.bytes().to_vec());
        copy.ops = self.ops;
        copy.budget = self.budget;
        copy.powered = self.powered;
        copy.torn = self.torn;
        copy
    }
}

impl<const WRITE: usize, const ERASE: usize> Drop for NorMock<WRITE, ERASE> {
    fn drop(&mut self) {
        // SAFETY: `mem` came from `Box::leak` in `from_bytes` and is freed only here.
        drop(unsafe { Box::from_raw(self.mem.as_ptr()) });
    }
}

impl<const WRITE: usize, const ERASE: usize> ErrorType for NorMock<WRITE, ERASE> {
    type Error = NorFlashErrorKind;
}

impl<const WRITE: usize, const ERASE: usize> ReadNorFlash for NorMock<WRITE, ERASE> {
    const READ_SIZE: usize = 1;

    fn read(&mut self, offset: u32, bytes: &mut [u8]) -> Result<(), Self::Error> {
        check_read(self, offset, bytes.len())?;
        let start = offset as usize;
        let from = self
            .bytes()
            .get(start..start + bytes.len())
            .ok_or(NorFlashErrorKind::OutOfBounds)?;
        bytes.copy_from_slice(from);
        Ok(())
    }

    fn capacity(&self) -> usize {
        self.mem.len()
    }
}

impl<const WRITE: usize, const ERASE: usize> NorFlash for NorMock<WRITE, ERASE> {
    const WRITE_SIZE: usize = WRITE;
    const ERASE_SIZE: usize = ERASE;

    fn erase(&mut self, from: u32, to: u32) -> Result<(), Self::Error> {
        check_erase(self, from, to)?;
        let page = self.bytes_mut(from as usize..to as usize)?;
        let changes = page.iter().filter(|&&b| b != 0xFF).count();
        let admitted = self.admit(changes);
        let steps = admitted.err().unwrap_or(changes);
        let page = self.bytes_mut(from as usize..to as usize)?;
        for byte in page.iter_mut().filter(|b| **b != 0xFF).take(steps) {
            *byte = 0xFF;
        }
        self.finish(admitted)
    }

    fn write(&mut self, offset: u32, bytes: &[u8]) -> Result<(), Self::Error> {
        check_write(self, offset, bytes.len())?;
        let range = offset as usize..offset as usize + bytes.len();
        let target = self.bytes_mut(range.clone())?;
        if target
            .iter()
            .zip(bytes)
            .any(|(&old, &new)| old & new != new)
        {
            return Err(NorFlashErrorKind::Other);
        }
        let changes = target
            .iter()
            .zip(bytes)
            .map(|(&old, &new)| (old & !new).count_ones() as usize)
            .sum();
        let admitted = self.admit(changes);
        let mut steps = admitted.err().unwrap_or(changes);
        for (old, &new) in self.bytes_mut(range)?.iter_mut().zip(bytes) {
            for bit in (0..8).map(|i| 1u8 << i) {
                if steps > 0 && *old & bit != 0 && new & bit == 0 {
                    *old &= !bit;
                    steps -= 1;
                }
            }
        }
        self.finish(admitted)
    }
}

#[cfg(test)]
mod tests {
    use super::{synthetic_artifact, NorMock};
    use embedded_storage::nor_flash::{NorFlash, NorFlashErrorKind, ReadNorFlash};
    use psm_core::Artifact;

    #[test]
    fn nor_mock_enforces_nor_semantics() {
        let mut part = NorMock::<4, 16>::new(2);
        assert_eq!(part.capacity(), 32);
        assert!(part.bytes().iter().all(|&b| b == 0xFF));
        part.write(4, &[0x0F, 0xF0, 0x00, 0xFF]).unwrap();
        part.write(4, &[0x03, 0xF0, 0x00, 0x00]).unwrap();
        // Setting a cleared bit, misaligned offsets and lengths, and out of bounds: refused,
        // nothing changes.
        let kind = |r: Result<(), NorFlashErrorKind>| r.err();
        assert_eq!(
            kind(part.write(4, &[0xFF; 4])),
            Some(NorFlashErrorKind::Other)
        );
        assert_eq!(
            kind(part.write(2, &[0; 4])),
            Some(NorFlashErrorKind::NotAligned)
        );
        assert_eq!(
            kind(part.write(4, &[0; 2])),
            Some(NorFlashErrorKind::NotAligned)
        );
        assert_eq!(
            kind(part.write(32, &[0; 4])),
            Some(NorFlashErrorKind::OutOfBounds)
        );
        assert_eq!(kind(part.erase(0, 8)), Some(NorFlashErrorKind::NotAligned));
        assert_eq!(
            kind(part.erase(16, 48)),
            Some(NorFlashErrorKind::OutOfBounds)
        );
        let mut word = [0u8; 4];
        part.read(4, &mut word).unwrap();
        assert_eq!(word, [0x03, 0xF0, 0x00, 0x00]);
        part.write(16, &[0; 4]).unwrap();
        part.erase(0, 16).unwrap();
        assert!(part.bytes()[..16].iter().all(|&b| b == 0xFF));
        assert_eq!(part.bytes()[16..20], [0; 4]);
        assert_eq!(part.ops(), 4);
    }

    #[test]
    fn nor_mock_power_cuts_stop_part_way_in_torn_mode() {
        for seed in 0..50 {
            let mut part = NorMock::<4, 16>::new(2);
            part.write(16, &[0x00, 0x0F, 0xFF, 0xFF]).unwrap();
            let mut clean = part.clone();
            part.set_torn(Some(seed));
            part.cut_power_after(0);
            clean.cut_power_after(0);
            // A torn write clears some, not all, of its 32 bits, lowest first; a clean cut
            // none. Later operations fail until the power is back.
            assert_eq!(part.write(0, &[0; 4]), Err(NorFlashErrorKind::Other));
            assert_eq!(clean.write(0, &[0; 4]), Err(NorFlashErrorKind::Other));
            let cleared = u32::from_le_bytes(part.bytes()[..4].try_into().unwrap());
            assert!(cleared != u32::MAX && cleared != 0, "seed {seed}");
            assert_eq!(!cleared & (!cleared + 1), 0, "low bits first (seed {seed})");
            assert!(clean.bytes()[..4].iter().all(|&b| b == 0xFF));
            assert_eq!(part.erase(16, 32), Err(NorFlashErrorKind::Other));
            part.restore_power();
            part.cut_power_after(0);
            // A torn erase of a page with 12 programmed bits in 2 bytes erases the first.
            assert_eq!(part.erase(16, 32), Err(NorFlashErrorKind::Other));
            assert_eq!(part.bytes()[16..18], [0xFF, 0x0F], "seed {seed}");
            assert_eq!(part.ops(), 1);
        }
    }

    #[test]
    fn synthetic_artifacts_decode_and_differ_by_seed() {
        let (a, b) = (
            synthetic_artifact(3, 3, 5, 4, 1),
            synthetic_artifact(3, 3, 5, 4, 2),
        );
        let art = Artifact::decode(&a).unwrap();
        assert_eq!((art.n_states(), art.n_actions(), art.k()), (9, 5, 4));
        assert_eq!(art.state_at(2, 1), Some(7));
        assert!(Artifact::decode(&b).is_ok());
        assert_eq!(a.len(), b.len());
        assert_ne!(a, b);
    }
}
