//! Any NOR flash driver of the embedded ecosystem as the device's [`Flash`].
//!
//! [`MappedNorFlash`] erases and programs through an [`embedded_storage::nor_flash::NorFlash`]
//! driver and reads the same memory directly where the part maps it, so the solver keeps
//! reading the basis in place, without a copy. The driver's geometry is checked once, and its
//! errors become [`FlashError`]s.
use crate::flash::{and_into, check_geometry, Flash, FlashError, WORD};
use embedded_storage::nor_flash::{NorFlash, NorFlashError, NorFlashErrorKind};

/// The [`FlashError`] for a driver error of kind `kind`: out of bounds is
/// [`FlashError::OutOfRange`], not aligned is [`FlashError::Misaligned`], anything else
/// [`FlashError::Hardware`].
pub fn flash_error(kind: NorFlashErrorKind) -> FlashError {
    match kind {
        NorFlashErrorKind::OutOfBounds => FlashError::OutOfRange,
        NorFlashErrorKind::NotAligned => FlashError::Misaligned,
        _ => FlashError::Hardware,
    }
}

/// A [`NorFlash`] driver whose whole memory is also readable at a fixed address.
///
/// Pages are the driver's erase unit (`ERASE_SIZE`). A word is programmed with one driver
/// write of `old & new`, so the driver is never asked to turn a 0 bit into a 1;
/// [`crate::storage::Storage`] programs each word once after the erase of its page, which
/// drivers without [`embedded_storage::nor_flash::MultiwriteNorFlash`] need.
#[derive(Debug)]
pub struct MappedNorFlash<D> {
    driver: D,
    mapped: *const u8,
    len: usize,
}

impl<D: NorFlash> MappedNorFlash<D> {
    /// Wraps `driver`, whose memory reads at `mapped`; fails with [`FlashError::BadGeometry`]
    /// unless `ERASE_SIZE` is a positive multiple of [`WORD`], `WRITE_SIZE` divides [`WORD`],
    /// the capacity is a whole number of pages addressable with `u32` offsets, and `mapped`
    /// has the capacity's length.
    ///
    /// # Safety
    ///
    /// `mapped` must point to the driver's memory as the part maps it (byte `i` is the byte at
    /// driver offset `i`), valid for reads for as long as the adapter lives, and nothing but
    /// this driver may change that memory in that time. The adapter hands out slices of it only
    /// while no erase or write can run (they borrow the adapter), so a read never races a
    /// change.
    pub unsafe fn new(driver: D, mapped: *const [u8]) -> Result<Self, FlashError> {
        let len = driver.capacity();
        check_geometry(len, D::ERASE_SIZE)?;
        if D::WRITE_SIZE == 0
            || WORD.checked_rem(D::WRITE_SIZE) != Some(0)
            || u32::try_from(len).is_err()
            || mapped.len() != len
        {
            return Err(FlashError::BadGeometry);
        }
        Ok(MappedNorFlash {
            driver,
            mapped: mapped.cast::<u8>(),
            len,
        })
    }

    /// The driver.
    pub fn driver(&self) -> &D {
        &self.driver
    }

    /// The driver, mutably (erases and writes through it change what [`Flash::read`] shows).
    ///
    /// # Safety
    ///
    /// The driver must stay the one whose memory is mapped: it may be used, not replaced by
    /// another (whose memory may be elsewhere, or freed with the old one).
    pub unsafe fn driver_mut(&mut self) -> &mut D {
        &mut self.driver
    }

    /// Gives the driver back.
    pub fn into_driver(self) -> D {
        self.driver
    }

    /// The driver offset `offset` as `u32`, if `offset + len` stays inside the memory.
    fn offset(&self, offset: usize, len: usize) -> Result<u32, FlashError> {
        match offset.checked_add(len) {
            Some(end) if end <= self.len => {
                u32::try_from(offset).map_err(|_| FlashError::OutOfRange)
            }
            _ => Err(FlashError::OutOfRange),
        }
    }
}

impl<D: NorFlash> Flash for MappedNorFlash<D> {
    fn page_size(&self) -> usize {
        D::ERASE_SIZE
    }

    fn capacity(&self) -> usize {
        self.len
    }

    fn erase_page(&mut self, page: usize) -> Result<(), FlashError> {
        let start = page
            .checked_mul(D::ERASE_SIZE)
            .ok_or(FlashError::OutOfRange)?;
        let from = self.offset(start, D::ERASE_SIZE)?;
        let to = self.offset(start + D::ERASE_SIZE, 0)?;
        self.driver
            .erase(from, to)
            .map_err(|e| flash_error(e.kind()))
    }

    fn program_word(&mut self, offset: usize, word: [u8; 4]) -> Result<(), FlashError> {
        if offset.checked_rem(WORD) != Some(0) {
            return Err(FlashError::Misaligned);
        }
        let at = self.offset(offset, WORD)?;
        let mut bits = word;
        let old = self.read().get(offset..offset + WORD);
        if let Some(old) = old.and_then(|w| <[u8; 4]>::try_from(w).ok()) {
            and_into(&mut bits, old);
        }
        self.driver
            .write(at, &bits)
            .map_err(|e| flash_error(e.kind()))
    }

    fn read(&self) -> &[u8] {
        // SAFETY: `new`'s contract: `len` readable bytes at `mapped` for the adapter's life,
        // changed only by the driver, which needs `&mut self` while this borrow holds `&self`.
        unsafe { core::slice::from_raw_parts(self.mapped, self.len) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flash::tests::refuses_misaligned_and_out_of_range;
    use crate::flash::{MemFlash, ERASED};
    use crate::sim::testkit::NorMock;

    #[test]
    fn mapped_nor_flash_refuses_a_geometry_it_cannot_serve() {
        let bad = FlashError::BadGeometry;
        // Writes of 8 bytes cannot program one word; pages of 6 bytes are not whole words;
        // zero-sized pages and a capacity of a page and a half are no pages at all.
        assert_eq!(NorMock::<8, 256>::new(2).into_mapped().err(), Some(bad));
        assert_eq!(NorMock::<2, 6>::new(2).into_mapped().err(), Some(bad));
        assert_eq!(NorMock::<4, 0>::new(2).into_mapped().err(), Some(bad));
        let half = NorMock::<4, 256>::from_bytes(vec![ERASED; 384]);
        assert_eq!(half.into_mapped().err(), Some(bad));
        // A mapped region of another length than the driver's capacity.
        let mock = NorMock::<4, 256>::new(2);
        let short = core::ptr::slice_from_raw_parts(mock.mapped().cast::<u8>(), 256);
        // SAFETY: `short` is the first half of the mock's memory, which outlives the call.
        assert_eq!(unsafe { MappedNorFlash::new(mock, short) }.err(), Some(bad));
        // Every write size that divides a word serves.
        assert!(NorMock::<1, 16>::new(2).into_mapped().is_ok());
        assert!(NorMock::<2, 16>::new(2).into_mapped().is_ok());
        assert!(NorMock::<4, 4096>::new(1).into_mapped().is_ok());
    }

    /// The same operations on the adapter (over a driver with write size `W`) and on
    /// [`MemFlash`] leave the same bytes, and the adapter reads the driver's memory in place.
    fn same_as_mem_flash<const W: usize>() {
        let mut flash = NorMock::<W, 16>::new(4).into_mapped().unwrap();
        let mut mem = [ERASED; 64];
        let mut reference = MemFlash::new(&mut mem, 16).unwrap();
        assert_eq!((flash.page_size(), flash.capacity()), (16, 64));
        let ops: [(usize, [u8; 4]); 5] = [
            (4, [0x0F, 0xF0, 0x00, 0xFF]),
            // A second program of the same word clears more bits and sets none back (the
            // driver refuses any write that would set a cleared bit).
            (4, [0xF3, 0xFF, 0xFF, 0x00]),
            (20, [1, 2, 3, 4]),
            (60, [0; 4]),
            (0, [0xAA; 4]),
        ];
        for (offset, word) in ops {
            flash.program_word(offset, word).unwrap();
            reference.program_word(offset, word).unwrap();
        }
        assert_eq!(flash.read()[4..8], [0x03, 0xF0, 0x00, 0x00]);
        flash.erase_page(1).unwrap();
        reference.erase_page(1).unwrap();
        assert_eq!(flash.read(), reference.read());
        assert_eq!(flash.driver().ops(), 6);
        // Zero copy: the adapter's view is the driver's memory.
        assert_eq!(flash.read().as_ptr(), flash.driver().mapped().cast::<u8>());
        assert_eq!(flash.read(), flash.driver().bytes());
    }

    #[test]
    fn mapped_nor_flash_has_nor_semantics_for_every_write_size() {
        same_as_mem_flash::<1>();
        same_as_mem_flash::<2>();
        same_as_mem_flash::<4>();
    }

    #[test]
    fn mapped_nor_flash_maps_driver_errors() {
        assert_eq!(
            flash_error(NorFlashErrorKind::OutOfBounds),
            FlashError::OutOfRange
        );
        assert_eq!(
            flash_error(NorFlashErrorKind::NotAligned),
            FlashError::Misaligned
        );
        assert_eq!(flash_error(NorFlashErrorKind::Other), FlashError::Hardware);
        let mut flash = NorMock::<4, 16>::new(2).into_mapped().unwrap();
        refuses_misaligned_and_out_of_range(&mut flash);
        // A failing driver (here: its power is cut) reports a hardware error, and the
        // memory keeps what the interrupted operation left.
        // SAFETY: the driver is used, not replaced.
        unsafe { flash.driver_mut() }.cut_power_after(1);
        flash.program_word(0, [0; 4]).unwrap();
        assert_eq!(flash.program_word(4, [0; 4]), Err(FlashError::Hardware));
        assert_eq!(flash.erase_page(0), Err(FlashError::Hardware));
        assert_eq!(flash.read()[..8], [0, 0, 0, 0, 0xFF, 0xFF, 0xFF, 0xFF]);
        let mut mock = flash.into_driver();
        mock.restore_power();
        let mut flash = mock.into_mapped().unwrap();
        flash.erase_page(0).unwrap();
        assert!(flash.read().iter().all(|&b| b == ERASED));
    }
}
