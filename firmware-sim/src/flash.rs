//! NOR flash as the device sees it: page erase, word program, memory-mapped reads.
//!
//! [`Flash`] is the interface [`crate::storage::Storage`] is generic over. [`MemFlash`] keeps
//! a flash image in any byte slice (a static RAM region on bare metal, a `Vec` on the host)
//! and enforces NOR semantics in software. On the host, [`SimFlash`] additionally counts
//! operations and cuts the power after a chosen one, optionally tearing the interrupted
//! operation, for power-fail tests.
use core::fmt;

/// Size in bytes of the program unit ([`Flash::program_word`]).
pub const WORD: usize = 4;

/// The value of an erased byte.
pub const ERASED: u8 = 0xFF;

/// Why a flash operation failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FlashError {
    /// The page or offset lies outside the device.
    OutOfRange,
    /// The program offset is not a multiple of [`WORD`].
    Misaligned,
    /// The power failed; the operation did not complete (it may be partially applied).
    PowerLost,
    /// The page size is zero or not a multiple of [`WORD`], or the memory is not a whole
    /// number of pages.
    BadGeometry,
    /// The flash controller reported a failure (for drivers of real hardware).
    Hardware,
}

impl fmt::Display for FlashError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FlashError::OutOfRange => write!(f, "flash address out of range"),
            FlashError::Misaligned => write!(f, "flash program offset is not word-aligned"),
            FlashError::PowerLost => write!(f, "power lost during a flash operation"),
            FlashError::BadGeometry => write!(f, "invalid flash geometry"),
            FlashError::Hardware => write!(f, "flash controller error"),
        }
    }
}

/// A NOR-like flash device: erase sets a whole page to `0xFF`, programming can only clear
/// bits (`new = old & word`), and the whole device is readable as memory.
pub trait Flash {
    /// Size of an erase page in bytes (a multiple of [`WORD`]).
    fn page_size(&self) -> usize;
    /// Size of the device in bytes (a whole number of pages).
    fn capacity(&self) -> usize;
    /// Sets every byte of page `page` (counted from 0) to `0xFF`.
    fn erase_page(&mut self, page: usize) -> Result<(), FlashError>;
    /// Programs the 4 bytes at the word-aligned `offset`: each stored byte becomes
    /// `old & new`, so only 1→0 transitions happen.
    fn program_word(&mut self, offset: usize, word: [u8; 4]) -> Result<(), FlashError>;
    /// The memory-mapped contents of the whole device.
    fn read(&self) -> &[u8];
}

impl<F: Flash + ?Sized> Flash for &mut F {
    fn page_size(&self) -> usize {
        (**self).page_size()
    }
    fn capacity(&self) -> usize {
        (**self).capacity()
    }
    fn erase_page(&mut self, page: usize) -> Result<(), FlashError> {
        (**self).erase_page(page)
    }
    fn program_word(&mut self, offset: usize, word: [u8; 4]) -> Result<(), FlashError> {
        (**self).program_word(offset, word)
    }
    fn read(&self) -> &[u8] {
        (**self).read()
    }
}

/// Checks that `len` bytes split into whole pages of `page_size`, a positive multiple of
/// [`WORD`].
pub(crate) fn check_geometry(len: usize, page_size: usize) -> Result<(), FlashError> {
    if page_size == 0
        || page_size.checked_rem(WORD) != Some(0)
        || len.checked_rem(page_size) != Some(0)
    {
        Err(FlashError::BadGeometry)
    } else {
        Ok(())
    }
}

/// The bytes of page `page`, if it exists.
fn page_mut(mem: &mut [u8], page_size: usize, page: usize) -> Result<&mut [u8], FlashError> {
    let start = page.checked_mul(page_size).ok_or(FlashError::OutOfRange)?;
    let end = start.checked_add(page_size).ok_or(FlashError::OutOfRange)?;
    mem.get_mut(start..end).ok_or(FlashError::OutOfRange)
}

/// The word at `offset`, if it is aligned and inside the memory.
fn word_mut(mem: &mut [u8], offset: usize) -> Result<&mut [u8; 4], FlashError> {
    if offset.checked_rem(WORD) != Some(0) {
        return Err(FlashError::Misaligned);
    }
    let end = offset.checked_add(WORD).ok_or(FlashError::OutOfRange)?;
    mem.get_mut(offset..end)
        .and_then(|w| <&mut [u8; 4]>::try_from(w).ok())
        .ok_or(FlashError::OutOfRange)
}

/// Programs `word` into `target` with NOR semantics.
pub(crate) fn and_into(target: &mut [u8; 4], word: [u8; 4]) {
    for (old, new) in target.iter_mut().zip(word) {
        *old &= new;
    }
}

/// A flash image in a borrowed byte slice, with NOR semantics enforced in software.
#[derive(Debug)]
pub struct MemFlash<'a> {
    mem: &'a mut [u8],
    page_size: usize,
}

impl<'a> MemFlash<'a> {
    /// Wraps `mem` (its current contents are the flash contents) as pages of `page_size`
    /// bytes; fails with [`FlashError::BadGeometry`] unless the length is a whole number of
    /// pages and `page_size` a positive multiple of [`WORD`].
    pub fn new(mem: &'a mut [u8], page_size: usize) -> Result<Self, FlashError> {
        check_geometry(mem.len(), page_size)?;
        Ok(MemFlash { mem, page_size })
    }

    /// Direct mutable access to the image, bypassing NOR semantics (for fault injection).
    pub fn raw_mut(&mut self) -> &mut [u8] {
        self.mem
    }
}

impl Flash for MemFlash<'_> {
    fn page_size(&self) -> usize {
        self.page_size
    }
    fn capacity(&self) -> usize {
        self.mem.len()
    }
    fn erase_page(&mut self, page: usize) -> Result<(), FlashError> {
        page_mut(self.mem, self.page_size, page)?.fill(ERASED);
        Ok(())
    }
    fn program_word(&mut self, offset: usize, word: [u8; 4]) -> Result<(), FlashError> {
        and_into(word_mut(self.mem, offset)?, word);
        Ok(())
    }
    fn read(&self) -> &[u8] {
        self.mem
    }
}

#[cfg(not(target_os = "none"))]
pub use sim::SimFlash;

#[cfg(not(target_os = "none"))]
mod sim {
    use super::{and_into, check_geometry, page_mut, word_mut, Flash, FlashError, ERASED};

    /// A host-side flash simulator: NOR semantics, an operation counter and power-cut
    /// injection.
    ///
    /// After [`SimFlash::cut_power_after`]`(n)` the next `n` erases or programs complete;
    /// the one after is interrupted and every later one fails with [`FlashError::PowerLost`]
    /// until [`SimFlash::restore_power`] (the reboot). An interrupted operation leaves the
    /// flash unchanged, or in torn mode ([`SimFlash::set_torn`]) partially applied: an erase
    /// resets only some bytes of the page, a program clears only some of the bits it would
    /// clear. A torn operation is always strictly partial when the complete one would have
    /// changed anything, so a cut never equals the completed operation. Reads always work.
    #[derive(Clone, Debug)]
    pub struct SimFlash {
        mem: Vec<u8>,
        page_size: usize,
        ops: u64,
        erases: u64,
        /// Operations still allowed before the power fails, if a cut is scheduled.
        budget: Option<u64>,
        powered: bool,
        /// State of the tearing generator, if torn mode is on.
        torn: Option<u64>,
    }

    impl SimFlash {
        /// An erased flash of `pages` pages of `page_size` bytes (a positive multiple of 4).
        pub fn new(page_size: usize, pages: usize) -> Result<Self, FlashError> {
            let len = page_size
                .checked_mul(pages)
                .ok_or(FlashError::BadGeometry)?;
            Self::from_bytes(vec![ERASED; len], page_size)
        }

        /// A flash holding `bytes` (a whole number of pages of `page_size`).
        pub fn from_bytes(bytes: Vec<u8>, page_size: usize) -> Result<Self, FlashError> {
            check_geometry(bytes.len(), page_size)?;
            Ok(SimFlash {
                mem: bytes,
                page_size,
                ops: 0,
                erases: 0,
                budget: None,
                powered: true,
                torn: None,
            })
        }

        /// Erases and programs completed since creation (interrupted ones do not count).
        pub fn ops(&self) -> u64 {
            self.ops
        }

        /// Page erases completed since creation (the rest of [`SimFlash::ops`] are programs).
        pub fn erases(&self) -> u64 {
            self.erases
        }

        /// Lets the next `n` operations complete and cuts the power during the one after.
        pub fn cut_power_after(&mut self, n: u64) {
            self.budget = Some(n);
        }

        /// Powers the device back on (a reboot) and cancels any scheduled cut.
        pub fn restore_power(&mut self) {
            self.powered = true;
            self.budget = None;
        }

        /// Whether the power is on.
        pub fn is_powered(&self) -> bool {
            self.powered
        }

        /// Turns torn mode on with a seed for the choice of applied bytes and bits, or off.
        pub fn set_torn(&mut self, seed: Option<u64>) {
            self.torn = seed;
        }

        /// Direct mutable access to the image, bypassing NOR semantics (for fault injection).
        pub fn raw_mut(&mut self) -> &mut [u8] {
            &mut self.mem
        }

        /// The flash image.
        pub fn into_bytes(self) -> Vec<u8> {
            self.mem
        }

        /// Whether the next operation may run: `Ok(true)` to apply it, `Ok(false)` when it is
        /// the interrupted one, `Err` when the power is already off.
        fn admit(&mut self) -> Result<bool, FlashError> {
            if !self.powered {
                return Err(FlashError::PowerLost);
            }
            match self.budget {
                Some(0) => {
                    self.powered = false;
                    Ok(false)
                }
                Some(n) => {
                    self.budget = Some(n - 1);
                    Ok(true)
                }
                None => Ok(true),
            }
        }

        /// The next pseudo-random word of the tearing generator (SplitMix64).
        fn next_random(&mut self) -> u64 {
            let state = self.torn.unwrap_or(0).wrapping_add(0x9E37_79B9_7F4A_7C15);
            self.torn = Some(state);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        }
    }

    impl Flash for SimFlash {
        fn page_size(&self) -> usize {
            self.page_size
        }

        fn capacity(&self) -> usize {
            self.mem.len()
        }

        fn erase_page(&mut self, page: usize) -> Result<(), FlashError> {
            page_mut(&mut self.mem, self.page_size, page)?;
            if self.admit()? {
                page_mut(&mut self.mem, self.page_size, page)?.fill(ERASED);
                self.ops += 1;
                self.erases += 1;
                return Ok(());
            }
            if self.torn.is_some() {
                // Erase a random share of the bytes, keeping at least one unerased byte.
                let threshold = self.next_random() % 1024;
                let mut choices = Vec::with_capacity(self.page_size);
                for _ in 0..self.page_size {
                    choices.push(self.next_random() % 1024 < threshold);
                }
                let keep_at = self.next_random();
                let bytes = page_mut(&mut self.mem, self.page_size, page)?;
                let unerased = bytes.iter().filter(|&&b| b != ERASED).count() as u64;
                if unerased > 0 {
                    let mut keep = keep_at % unerased;
                    for (byte, erase) in bytes.iter_mut().zip(choices) {
                        if *byte == ERASED {
                            continue;
                        }
                        if keep == 0 {
                            keep = u64::MAX;
                        } else {
                            keep = keep.wrapping_sub(1);
                            if erase {
                                *byte = ERASED;
                            }
                        }
                    }
                }
            }
            Err(FlashError::PowerLost)
        }

        fn program_word(&mut self, offset: usize, word: [u8; 4]) -> Result<(), FlashError> {
            word_mut(&mut self.mem, offset)?;
            if self.admit()? {
                and_into(word_mut(&mut self.mem, offset)?, word);
                self.ops += 1;
                return Ok(());
            }
            if self.torn.is_some() {
                // Clear a random strict subset of the bits the program would clear.
                let random = self.next_random();
                let target = word_mut(&mut self.mem, offset)?;
                let old = u32::from_le_bytes(*target);
                let clear = old & !u32::from_le_bytes(word);
                if clear != 0 {
                    let mut partial = clear & random as u32;
                    if partial == clear {
                        // Leave one of the bits (chosen by the generator) set.
                        let nth = ((random >> 32) as u32) % clear.count_ones();
                        let mut bits = clear;
                        for _ in 0..nth {
                            bits &= bits.wrapping_sub(1);
                        }
                        partial &= !(bits & bits.wrapping_neg());
                    }
                    *target = (old & !partial).to_le_bytes();
                }
            }
            Err(FlashError::PowerLost)
        }

        fn read(&self) -> &[u8] {
            &self.mem
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// Checks that `flash`, two pages of 16 bytes, refuses a misaligned program and programs
    /// and erases beyond its end.
    pub(crate) fn refuses_misaligned_and_out_of_range(flash: &mut impl Flash) {
        assert_eq!(flash.program_word(5, [0; 4]), Err(FlashError::Misaligned));
        assert_eq!(flash.program_word(32, [0; 4]), Err(FlashError::OutOfRange));
        assert_eq!(
            flash.program_word(usize::MAX - 3, [0; 4]),
            Err(FlashError::OutOfRange)
        );
        assert_eq!(flash.erase_page(2), Err(FlashError::OutOfRange));
        assert_eq!(flash.erase_page(usize::MAX), Err(FlashError::OutOfRange));
    }

    #[test]
    fn mem_flash_has_nor_semantics() {
        let mut mem = [0xFFu8; 32];
        let mut flash = MemFlash::new(&mut mem, 16).unwrap();
        assert_eq!((flash.page_size(), flash.capacity()), (16, 32));
        flash.program_word(4, [0x0F, 0xF0, 0x00, 0xFF]).unwrap();
        flash.program_word(4, [0xF3, 0xFF, 0xFF, 0x00]).unwrap();
        assert_eq!(flash.read()[4..8], [0x03, 0xF0, 0x00, 0x00]);
        refuses_misaligned_and_out_of_range(&mut flash);
        flash.program_word(16, [0; 4]).unwrap();
        flash.erase_page(0).unwrap();
        assert!(flash.read()[..16].iter().all(|&b| b == 0xFF));
        assert_eq!(flash.read()[16..20], [0; 4]);
        assert_eq!(
            MemFlash::new(&mut [0u8; 30], 16).err(),
            Some(FlashError::BadGeometry)
        );
        assert_eq!(
            MemFlash::new(&mut [0u8; 30], 6).err(),
            Some(FlashError::BadGeometry)
        );
        assert_eq!(
            MemFlash::new(&mut [0u8; 0], 0).err(),
            Some(FlashError::BadGeometry)
        );
    }

    #[test]
    fn sim_flash_cuts_power_after_n_operations_and_changes_nothing() {
        let mut flash = SimFlash::new(16, 4).unwrap();
        flash.cut_power_after(2);
        flash.program_word(0, [0; 4]).unwrap();
        flash.erase_page(1).unwrap();
        let before = flash.read().to_vec();
        assert_eq!(flash.program_word(4, [0; 4]), Err(FlashError::PowerLost));
        assert_eq!(flash.erase_page(0), Err(FlashError::PowerLost));
        assert_eq!(flash.read(), &before[..]);
        assert!(!flash.is_powered());
        assert_eq!((flash.ops(), flash.erases()), (2, 1));
        // Argument errors are reported as such, power or not.
        assert_eq!(flash.program_word(3, [0; 4]), Err(FlashError::Misaligned));
        flash.restore_power();
        flash.program_word(4, [0; 4]).unwrap();
        assert_eq!(flash.ops(), 3);
        let copy = flash.clone();
        assert_eq!(copy.read(), flash.read());
    }

    #[test]
    fn torn_operations_are_strictly_partial() {
        for seed in 0..200u64 {
            let mut flash = SimFlash::from_bytes(vec![0x00; 64], 32).unwrap();
            flash.set_torn(Some(seed));
            flash.cut_power_after(0);
            assert_eq!(flash.erase_page(1), Err(FlashError::PowerLost));
            let page = &flash.read()[32..];
            assert!(page.contains(&0x00), "seed {seed}: erase completed");
            assert!(flash.read()[..32].iter().all(|&b| b == 0));

            let mut flash = SimFlash::new(32, 2).unwrap();
            flash.set_torn(Some(seed));
            flash.cut_power_after(0);
            let word = [0x12, 0x00, 0xF0, 0x7E];
            assert_eq!(flash.program_word(8, word), Err(FlashError::PowerLost));
            let stored = u32::from_le_bytes(flash.read()[8..12].try_into().unwrap());
            let wanted = u32::from_le_bytes(word);
            assert_eq!(
                stored & wanted,
                wanted,
                "seed {seed}: cleared a bit not asked for"
            );
            assert_ne!(stored, wanted, "seed {seed}: program completed");
            assert_eq!(flash.ops(), 0);
        }
        // Nothing to change: the torn operation equals the full one (a no-op).
        let mut flash = SimFlash::new(16, 1).unwrap();
        flash.set_torn(Some(1));
        flash.cut_power_after(0);
        assert_eq!(flash.erase_page(0), Err(FlashError::PowerLost));
        assert!(flash.read().iter().all(|&b| b == 0xFF));
    }

    #[test]
    fn torn_mode_tears_some_but_not_only_extreme_amounts() {
        let mut partly = 0;
        for seed in 0..100u64 {
            let mut flash = SimFlash::from_bytes(vec![0x00; 256], 256).unwrap();
            flash.set_torn(Some(seed));
            flash.cut_power_after(0);
            let _ = flash.erase_page(0);
            let erased = flash.read().iter().filter(|&&b| b == 0xFF).count();
            if erased > 10 && erased < 245 {
                partly += 1;
            }
        }
        assert!(partly > 50, "{partly}");
    }

    #[test]
    fn errors_display() {
        assert_eq!(
            FlashError::PowerLost.to_string(),
            "power lost during a flash operation"
        );
    }
}
