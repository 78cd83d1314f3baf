//! Power-fail-safe basis storage: two A/B slots in flash, each verified before it is used.
//!
//! # Layout
//!
//! The flash's pages are split into two equal slots (slot 0 first; with an odd page count the
//! last page is unused). Each slot is one header page followed by data pages; the artifact
//! starts at the first data page, so a slot holds at most `(slot_pages - 1) · page_size` bytes
//! ([`Layout`] computes the offsets). The header occupies the first [`HEADER_LEN`] bytes of
//! its page as six little-endian words:
//!
//! | word | field |
//! |---|---|
//! | 0 | magic [`SLOT_MAGIC`] (`"PSMS"`) |
//! | 1 | sequence number (`u32`, the newer slot has the larger one) |
//! | 2 | basis id |
//! | 3 | artifact length in bytes |
//! | 4 | CRC-32 of the artifact's bytes |
//! | 5 | CRC-32 of bytes 0..20 of the header |
//!
//! A slot is valid iff its header verifies, the CRC-32 of its `len` data bytes equals the
//! header's, and the bytes are an artifact ([`Artifact::decode`] accepts them). Boot activates
//! the valid slot with the larger sequence number.
//!
//! # Power-fail safety
//!
//! An upload goes into the inactive slot (the older or invalid one) and never touches the
//! active one. It first erases the target's header page, so a half-written slot cannot
//! verify; it then erases data pages as the write reaches them and programs every word exactly
//! once. After commit the data is checked in bounded steps, and only then is the header
//! written, words 1–5 first and the magic last: until the magic's program completes the new
//! slot is invalid and the old one stays in use, afterwards the new one wins. A power cut at
//! any point therefore boots either the old or the new basis, never a mixture.
//!
//! A complete artifact ends in the CRC-32 of the rest, so the CRC-32 of all its bytes is the
//! constant [`ARTIFACT_CRC_RESIDUE`]. Checking that constant together with the header's CRC
//! in one pass and then [`Artifact::decode_trusting_crc`] is exactly what
//! [`Artifact::decode`] checks, with a single pass over the bytes.
use crate::flash::{Flash, FlashError, ERASED, WORD};
use core::fmt;
use psm_core::{crc32, Artifact, Crc32, DecodeError};

/// The magic bytes opening a slot header.
pub const SLOT_MAGIC: [u8; 4] = *b"PSMS";

/// Bytes of a slot header at the start of its header page.
pub const HEADER_LEN: usize = 24;

/// The CRC-32 of any byte string followed by its own little-endian CRC-32, so of every
/// well-formed artifact.
pub const ARTIFACT_CRC_RESIDUE: u32 = 0x2144_DF1C;

/// Where the two slots lie in a flash of a given geometry.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layout {
    page_size: usize,
    slot_pages: usize,
}

impl Layout {
    /// The layout for `capacity` bytes of pages of `page_size` bytes, or `None` when the page
    /// size is not a multiple of 4 that holds a header, or a slot would have no data page.
    pub const fn new(capacity: usize, page_size: usize) -> Option<Layout> {
        // `WORD` is a power of two.
        if page_size < HEADER_LEN || page_size & (WORD - 1) != 0 {
            return None;
        }
        let slot_pages = capacity / page_size / 2;
        if slot_pages < 2 {
            return None;
        }
        Some(Layout {
            page_size,
            slot_pages,
        })
    }

    /// Size of a flash page in bytes.
    pub const fn page_size(&self) -> usize {
        self.page_size
    }

    /// Pages per slot, the header page included.
    pub const fn slot_pages(&self) -> usize {
        self.slot_pages
    }

    /// The first page (the header page) of `slot` (0 or 1; other values count modulo 2).
    pub const fn header_page(&self, slot: u8) -> usize {
        (slot & 1) as usize * self.slot_pages
    }

    /// Byte offset of `slot`'s header.
    pub const fn header_offset(&self, slot: u8) -> usize {
        self.header_page(slot) * self.page_size
    }

    /// Byte offset of `slot`'s artifact (its first data page).
    pub const fn data_offset(&self, slot: u8) -> usize {
        (self.header_page(slot) + 1) * self.page_size
    }

    /// The largest artifact a slot holds, in bytes.
    pub const fn max_len(&self) -> u32 {
        let bytes = (self.slot_pages - 1) * self.page_size;
        if bytes > u32::MAX as usize {
            u32::MAX
        } else {
            bytes as u32
        }
    }
}

/// A valid slot: where it is and what it holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SlotInfo {
    /// Slot index, 0 or 1.
    pub slot: u8,
    /// Sequence number; the newer of two valid slots has the larger one.
    pub sequence: u32,
    /// The basis id given at upload.
    pub basis_id: u32,
    /// Artifact length in bytes.
    pub len: u32,
}

/// Why a storage operation was refused or failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StorageError {
    /// No upload is in progress.
    NoUpload,
    /// The artifact does not fit a slot, a chunk is longer than a flash page, or a chunk runs
    /// past the announced length.
    TooLarge,
    /// A chunk does not start where the previous one ended.
    OutOfOrder {
        /// The offset the next chunk must have (the bytes received so far).
        expected: u32,
    },
    /// Commit before all announced bytes arrived.
    Incomplete {
        /// Bytes received.
        written: u32,
        /// Bytes announced.
        len: u32,
    },
    /// [`Storage::poll_commit`] without a preceding [`Storage::commit`].
    NotCommitted,
    /// The committed upload is being verified; chunks and a second commit are refused.
    Verifying,
    /// The CRC-32 of the stored bytes differs from the one announced.
    CrcMismatch {
        /// The announced CRC.
        expected: u32,
        /// The CRC of the bytes in flash.
        actual: u32,
    },
    /// The stored bytes are not a valid artifact.
    Invalid(DecodeError),
    /// A flash operation failed; the upload is abandoned.
    Flash(FlashError),
    /// The active slot's sequence number is `u32::MAX`, so no newer slot can be written.
    SequenceExhausted,
    /// The header read back after writing does not verify.
    ReadBack,
}

impl fmt::Display for StorageError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            StorageError::NoUpload => write!(f, "no upload in progress"),
            StorageError::TooLarge => write!(f, "artifact or chunk too large"),
            StorageError::OutOfOrder { expected } => {
                write!(f, "chunk out of order, expected offset {expected}")
            }
            StorageError::Incomplete { written, len } => {
                write!(f, "upload incomplete: {written} of {len} bytes")
            }
            StorageError::NotCommitted => write!(f, "upload not committed"),
            StorageError::Verifying => write!(f, "upload is being verified"),
            StorageError::CrcMismatch { expected, actual } => write!(
                f,
                "CRC mismatch: announced {expected:#010x}, stored {actual:#010x}"
            ),
            StorageError::Invalid(e) => write!(f, "invalid artifact: {e}"),
            StorageError::Flash(e) => write!(f, "flash: {e}"),
            StorageError::SequenceExhausted => write!(f, "slot sequence numbers exhausted"),
            StorageError::ReadBack => write!(f, "slot header did not verify after writing"),
        }
    }
}

impl From<FlashError> for StorageError {
    fn from(e: FlashError) -> Self {
        StorageError::Flash(e)
    }
}

/// The fields of a slot header.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct SlotHeader {
    sequence: u32,
    basis_id: u32,
    len: u32,
    crc: u32,
}

impl SlotHeader {
    /// The six header words, magic first and the header's CRC last.
    fn words(&self) -> [[u8; 4]; 6] {
        let fields = [
            SLOT_MAGIC,
            self.sequence.to_le_bytes(),
            self.basis_id.to_le_bytes(),
            self.len.to_le_bytes(),
            self.crc.to_le_bytes(),
        ];
        let [magic, sequence, basis_id, len, crc] = fields;
        let check = crc32(fields.as_flattened()).to_le_bytes();
        [magic, sequence, basis_id, len, crc, check]
    }

    /// Parses and checks (magic and CRC) the header at the start of `bytes`.
    fn parse(bytes: &[u8]) -> Option<SlotHeader> {
        let header = bytes.get(..HEADER_LEN)?;
        let (fields, check) = header.split_last_chunk::<4>()?;
        if fields.get(..4)? != SLOT_MAGIC || crc32(fields) != u32::from_le_bytes(*check) {
            return None;
        }
        let word = |i: usize| -> Option<u32> {
            let bytes = fields.get(i * 4..i * 4 + 4)?;
            Some(u32::from_le_bytes(bytes.try_into().ok()?))
        };
        Some(SlotHeader {
            sequence: word(1)?,
            basis_id: word(2)?,
            len: word(3)?,
            crc: word(4)?,
        })
    }

    fn info(&self, slot: u8) -> SlotInfo {
        SlotInfo {
            slot,
            sequence: self.sequence,
            basis_id: self.basis_id,
            len: self.len,
        }
    }
}

/// Progress of the bounded verification after commit.
#[derive(Clone, Copy, Debug)]
struct Verify {
    checked: u32,
    crc: Crc32,
}

/// An upload into the inactive slot.
#[derive(Clone, Copy, Debug)]
struct Upload {
    slot: u8,
    header: SlotHeader,
    /// Bytes received (including those still in `tail`).
    written: u32,
    /// Data pages erased so far, from the slot's first.
    erased_pages: usize,
    /// Received bytes of a word not yet programmed.
    tail: [u8; 4],
    tail_len: usize,
    verify: Option<Verify>,
}

/// Two A/B basis slots on a flash: the active artifact, and an upload into the other slot.
#[derive(Debug)]
pub struct Storage<F: Flash> {
    flash: F,
    layout: Option<Layout>,
    active: Option<SlotInfo>,
    upload: Option<Upload>,
}

/// The byte range `offset..offset + len`, if it does not overflow.
fn span(offset: usize, len: u32) -> Option<core::ops::Range<usize>> {
    Some(offset..offset.checked_add(usize::try_from(len).ok()?)?)
}

/// Checks `slot` completely: header, CRC of the data, artifact structure.
fn check_slot<F: Flash>(flash: &F, layout: Layout, slot: u8) -> Option<SlotInfo> {
    let memory = flash.read();
    let header = SlotHeader::parse(memory.get(layout.header_offset(slot)..)?)?;
    if header.len > layout.max_len() {
        return None;
    }
    let bytes = memory.get(span(layout.data_offset(slot), header.len)?)?;
    let crc = crc32(bytes);
    if crc != header.crc || crc != ARTIFACT_CRC_RESIDUE {
        return None;
    }
    Artifact::decode_trusting_crc(bytes).ok()?;
    Some(header.info(slot))
}

impl<F: Flash> Storage<F> {
    /// Boots on `flash`: verifies both slots completely and activates the valid one with the
    /// larger sequence number (slot 0 on a tie), or none. Any flash content is accepted.
    pub fn boot(flash: F) -> Self {
        let capacity = flash.capacity().min(flash.read().len());
        let layout = Layout::new(capacity, flash.page_size());
        let active = layout.and_then(|layout| {
            match (check_slot(&flash, layout, 0), check_slot(&flash, layout, 1)) {
                (Some(a), Some(b)) if b.sequence > a.sequence => Some(b),
                (Some(a), _) => Some(a),
                (None, b) => b,
            }
        });
        Storage {
            flash,
            layout,
            active,
            upload: None,
        }
    }

    /// The slot layout, or `None` when the flash is too small for two slots.
    pub fn layout(&self) -> Option<Layout> {
        self.layout
    }

    /// The largest artifact that fits a slot, in bytes (0 without a layout).
    pub fn max_len(&self) -> u32 {
        self.layout.map_or(0, |layout| layout.max_len())
    }

    /// The slot in use, if any slot was valid at boot or an upload has been activated since.
    pub fn active(&self) -> Option<SlotInfo> {
        self.active
    }

    /// Exactly the active artifact's bytes, verified at boot or commit; no work beyond slicing.
    pub fn active_bytes(&self) -> Option<&[u8]> {
        let active = self.active?;
        let layout = self.layout?;
        self.flash
            .read()
            .get(span(layout.data_offset(active.slot), active.len)?)
    }

    /// Checks `slot` completely now (a full pass over its data) and describes it if valid.
    pub fn verify_slot(&self, slot: u8) -> Option<SlotInfo> {
        check_slot(&self.flash, self.layout?, slot & 1)
    }

    /// Starts an upload of `len` bytes with CRC-32 `crc` (of all `len` bytes; for any
    /// well-formed artifact [`ARTIFACT_CRC_RESIDUE`]) into the inactive slot, replacing an
    /// upload in progress, and erases that slot's header page (one erase).
    /// A `len` over [`Storage::max_len`] is refused with [`StorageError::TooLarge`] and
    /// changes nothing.
    pub fn begin_upload(&mut self, basis_id: u32, len: u32, crc: u32) -> Result<(), StorageError> {
        let layout = self.layout.ok_or(StorageError::TooLarge)?;
        if len > layout.max_len() {
            return Err(StorageError::TooLarge);
        }
        let sequence = match self.active {
            Some(active) => active
                .sequence
                .checked_add(1)
                .ok_or(StorageError::SequenceExhausted)?,
            None => 1,
        };
        let slot = self.active.map_or(0, |active| 1 - (active.slot & 1));
        self.upload = None;
        self.flash.erase_page(layout.header_page(slot))?;
        self.upload = Some(Upload {
            slot,
            header: SlotHeader {
                sequence,
                basis_id,
                len,
                crc,
            },
            written: 0,
            erased_pages: 0,
            tail: [ERASED; 4],
            tail_len: 0,
            verify: None,
        });
        Ok(())
    }

    /// Appends `data` (at most one page) at `offset`, which must equal the bytes received so
    /// far, erasing the data pages the write reaches (at most 2) and programming at most
    /// `data.len() / 4 + 1` words (a trailing partial word waits in RAM for the next chunk or
    /// the commit). Refusals change nothing; a flash error abandons the upload.
    pub fn write_chunk(&mut self, offset: u32, data: &[u8]) -> Result<(), StorageError> {
        let (Some(layout), Some(upload)) = (self.layout, self.upload.as_mut()) else {
            return Err(StorageError::NoUpload);
        };
        if upload.verify.is_some() {
            return Err(StorageError::Verifying);
        }
        if offset != upload.written {
            return Err(StorageError::OutOfOrder {
                expected: upload.written,
            });
        }
        if data.len() > layout.page_size() {
            return Err(StorageError::TooLarge);
        }
        let end = u32::try_from(data.len())
            .ok()
            .and_then(|n| upload.written.checked_add(n))
            .filter(|&end| end <= upload.header.len)
            .ok_or(StorageError::TooLarge)?;
        let result = write_into(&mut self.flash, layout, upload, data, end);
        if let Err(e) = result {
            self.upload = None;
            return Err(StorageError::Flash(e));
        }
        Ok(())
    }

    /// Ends the transfer: requires all announced bytes, programs the trailing partial word
    /// (padded with `0xFF`) and starts the verification run by [`Storage::poll_commit`].
    pub fn commit(&mut self) -> Result<(), StorageError> {
        let (Some(layout), Some(upload)) = (self.layout, self.upload.as_mut()) else {
            return Err(StorageError::NoUpload);
        };
        if upload.verify.is_some() {
            return Err(StorageError::Verifying);
        }
        if upload.written < upload.header.len {
            return Err(StorageError::Incomplete {
                written: upload.written,
                len: upload.header.len,
            });
        }
        if upload.tail_len > 0 {
            let offset =
                layout.data_offset(upload.slot) + (upload.written as usize - upload.tail_len);
            if let Err(e) = self.flash.program_word(offset, upload.tail) {
                self.upload = None;
                return Err(StorageError::Flash(e));
            }
            upload.tail = [ERASED; 4];
            upload.tail_len = 0;
        }
        upload.verify = Some(Verify {
            checked: 0,
            crc: Crc32::new(),
        });
        Ok(())
    }

    /// Advances the verification of a committed upload by at most `max_bytes` bytes of CRC,
    /// returning `None` while bytes remain (and an error when nothing is committed).
    /// The call that finishes the CRC also runs [`Artifact::decode_trusting_crc`], writes the
    /// six header words and activates the slot; on any error the upload is abandoned and the
    /// active slot is unchanged.
    pub fn poll_commit(&mut self, max_bytes: usize) -> Option<Result<SlotInfo, StorageError>> {
        let (Some(layout), Some(upload)) = (self.layout, self.upload.as_mut()) else {
            return Some(Err(StorageError::NoUpload));
        };
        let Some(verify) = upload.verify.as_mut() else {
            return Some(Err(StorageError::NotCommitted));
        };
        let remaining = upload.header.len - verify.checked;
        let step = u32::try_from(max_bytes.max(1))
            .unwrap_or(u32::MAX)
            .min(remaining);
        let start = layout.data_offset(upload.slot) + verify.checked as usize;
        let Some(bytes) = span(start, step).and_then(|range| self.flash.read().get(range)) else {
            self.upload = None;
            return Some(Err(StorageError::Flash(FlashError::OutOfRange)));
        };
        verify.crc.update(bytes);
        verify.checked += step;
        if verify.checked < upload.header.len {
            return None;
        }
        let crc = verify.crc.finish();
        let (slot, header) = (upload.slot, upload.header);
        self.upload = None;
        Some(self.activate(layout, slot, header, crc))
    }

    /// Checks the verified bytes' structure, writes the header and activates the slot.
    fn activate(
        &mut self,
        layout: Layout,
        slot: u8,
        header: SlotHeader,
        crc: u32,
    ) -> Result<SlotInfo, StorageError> {
        if crc != header.crc {
            return Err(StorageError::CrcMismatch {
                expected: header.crc,
                actual: crc,
            });
        }
        let bytes = span(layout.data_offset(slot), header.len)
            .and_then(|range| self.flash.read().get(range))
            .ok_or(StorageError::Flash(FlashError::OutOfRange))?;
        Artifact::decode_trusting_crc(bytes).map_err(StorageError::Invalid)?;
        if crc != ARTIFACT_CRC_RESIDUE {
            return Err(StorageError::Invalid(DecodeError::BadCrc));
        }
        let base = layout.header_offset(slot);
        let [magic, rest @ ..] = header.words();
        for (i, word) in rest.into_iter().enumerate() {
            self.flash.program_word(base + WORD * (i + 1), word)?;
        }
        // The magic goes last: the slot becomes valid with this one program.
        self.flash.program_word(base, magic)?;
        let written = self
            .flash
            .read()
            .get(base..)
            .and_then(SlotHeader::parse)
            .ok_or(StorageError::ReadBack)?;
        if written != header {
            return Err(StorageError::ReadBack);
        }
        let info = header.info(slot);
        self.active = Some(info);
        Ok(info)
    }

    /// Bytes received so far while an upload (transfer or verification) is in progress.
    pub fn upload_offset(&self) -> Option<u32> {
        self.upload.map(|upload| upload.written)
    }

    /// Whether a committed upload is being verified.
    pub fn is_verifying(&self) -> bool {
        self.upload.is_some_and(|upload| upload.verify.is_some())
    }

    /// Abandons the upload in progress, if any; the target slot stays invalid.
    pub fn abort_upload(&mut self) {
        self.upload = None;
    }

    /// The flash, for reading.
    pub fn flash(&self) -> &F {
        &self.flash
    }

    /// Gives the flash back (e.g. to simulate a reboot with [`Storage::boot`]).
    pub fn into_flash(self) -> F {
        self.flash
    }
}

/// Erases the data pages up to byte `end` of the upload and programs the complete words of
/// its tail followed by `data`.
fn write_into<F: Flash>(
    flash: &mut F,
    layout: Layout,
    upload: &mut Upload,
    data: &[u8],
    end: u32,
) -> Result<(), FlashError> {
    let first_data_page = layout.header_page(upload.slot) + 1;
    while upload.erased_pages * layout.page_size() < end as usize {
        flash.erase_page(first_data_page + upload.erased_pages)?;
        upload.erased_pages += 1;
    }
    let mut offset = layout.data_offset(upload.slot) + (upload.written as usize - upload.tail_len);
    for &byte in data {
        if let Some(slot) = upload.tail.get_mut(upload.tail_len) {
            *slot = byte;
        }
        upload.tail_len += 1;
        if upload.tail_len == WORD {
            flash.program_word(offset, upload.tail)?;
            offset += WORD;
            upload.tail = [ERASED; 4];
            upload.tail_len = 0;
        }
    }
    upload.written = end;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flash::{MemFlash, SimFlash};
    use proptest::prelude::*;

    const PAGE: usize = 64;

    /// A valid artifact of `n_states` cells in one row whose contents depend on `seed`.
    fn artifact(n_states: u16, n_actions: u8, k: u16, seed: u32) -> Vec<u8> {
        crate::sim::testkit::synthetic_artifact(n_states, 1, n_actions, k, seed)
    }

    /// About 500 bytes: eight data pages of [`PAGE`].
    fn small(seed: u32) -> Vec<u8> {
        artifact(3, 2, 4, seed)
    }

    /// Two slots of 10 pages of [`PAGE`] bytes.
    fn flash() -> SimFlash {
        SimFlash::new(PAGE, 20).unwrap()
    }

    fn upload_chunked<F: Flash>(
        storage: &mut Storage<F>,
        id: u32,
        bytes: &[u8],
        chunk: usize,
    ) -> Result<SlotInfo, StorageError> {
        storage.begin_upload(id, bytes.len() as u32, crc32(bytes))?;
        let mut offset = 0;
        for piece in bytes.chunks(chunk) {
            storage.write_chunk(offset, piece)?;
            offset += piece.len() as u32;
        }
        storage.commit()?;
        loop {
            if let Some(result) = storage.poll_commit(100) {
                return result;
            }
        }
    }

    fn upload<F: Flash>(
        storage: &mut Storage<F>,
        id: u32,
        bytes: &[u8],
    ) -> Result<SlotInfo, StorageError> {
        upload_chunked(storage, id, bytes, 32)
    }

    fn reboot(storage: Storage<SimFlash>) -> Storage<SimFlash> {
        Storage::boot(storage.into_flash())
    }

    #[test]
    fn a_complete_artifact_has_the_crc_residue() {
        for seed in 0..5 {
            let bytes = small(seed);
            assert_eq!(crc32(&bytes), ARTIFACT_CRC_RESIDUE);
        }
    }

    #[test]
    fn layout_is_as_documented() {
        let layout = Layout::new(21 * PAGE, PAGE).unwrap();
        assert_eq!(layout.slot_pages(), 10);
        assert_eq!(layout.header_offset(0), 0);
        assert_eq!(layout.data_offset(0), PAGE);
        assert_eq!(layout.header_offset(1), 10 * PAGE);
        assert_eq!(layout.data_offset(1), 11 * PAGE);
        assert_eq!(layout.max_len(), 9 * PAGE as u32);
        assert_eq!(Layout::new(3 * PAGE, PAGE), None);
        assert_eq!(Layout::new(4 * PAGE, 20), None);
        assert_eq!(Layout::new(4 * 22, 22), None);
        assert_eq!(Layout::new(0, 0), None);
        let storage = Storage::boot(SimFlash::new(PAGE, 3).unwrap());
        assert_eq!((storage.layout(), storage.max_len()), (None, 0));
    }

    #[test]
    fn upload_then_boot_picks_it() {
        let bytes = small(1);
        let mut storage = Storage::boot(flash());
        assert_eq!(storage.active(), None);
        assert_eq!(storage.active_bytes(), None);
        let info = upload(&mut storage, 7, &bytes).unwrap();
        let expected = SlotInfo {
            slot: 0,
            sequence: 1,
            basis_id: 7,
            len: bytes.len() as u32,
        };
        assert_eq!(info, expected);
        assert_eq!(storage.active(), Some(expected));
        assert_eq!(storage.active_bytes(), Some(&bytes[..]));
        assert_eq!(storage.upload_offset(), None);
        let storage = reboot(storage);
        assert_eq!(storage.active(), Some(expected));
        assert_eq!(storage.active_bytes(), Some(&bytes[..]));
        assert!(Artifact::decode(storage.active_bytes().unwrap()).is_ok());
    }

    #[test]
    fn two_uploads_alternate_slots_and_boot_picks_the_newest() {
        let mut storage = Storage::boot(flash());
        for (i, seed) in [1u32, 2, 3, 4].into_iter().enumerate() {
            let bytes = small(seed);
            let info = upload(&mut storage, 100 + seed, &bytes).unwrap();
            assert_eq!((info.slot, info.sequence), ((i % 2) as u8, i as u32 + 1));
            storage = reboot(storage);
            assert_eq!(storage.active(), Some(info));
            assert_eq!(storage.active_bytes(), Some(&bytes[..]));
            // The previous basis is still intact in the other slot.
            if i > 0 {
                let other = storage.verify_slot(1 - info.slot).unwrap();
                assert_eq!(other.basis_id, 100 + seed - 1);
            }
        }
    }

    #[test]
    fn the_active_slot_is_untouched_during_an_upload() {
        let old = small(1);
        let new = small(2);
        let mut storage = Storage::boot(flash());
        upload(&mut storage, 1, &old).unwrap();
        let slot0: Vec<u8> = storage.flash().read()[..10 * PAGE].to_vec();
        storage
            .begin_upload(2, new.len() as u32, crc32(&new))
            .unwrap();
        for (i, piece) in new.chunks(40).enumerate() {
            storage.write_chunk(40 * i as u32, piece).unwrap();
            assert_eq!(storage.active_bytes(), Some(&old[..]));
        }
        storage.commit().unwrap();
        while storage.poll_commit(50).is_none() {
            assert_eq!(storage.active_bytes(), Some(&old[..]));
        }
        assert_eq!(storage.active_bytes(), Some(&new[..]));
        assert_eq!(&storage.flash().read()[..10 * PAGE], &slot0[..]);
    }

    #[test]
    fn refusals_are_typed_and_change_nothing() {
        let old = small(1);
        let new = small(2);
        let mut storage = Storage::boot(flash());
        upload(&mut storage, 1, &old).unwrap();
        let active = storage.active();
        assert_eq!(storage.write_chunk(0, &new), Err(StorageError::NoUpload));
        assert_eq!(storage.commit(), Err(StorageError::NoUpload));
        assert_eq!(storage.poll_commit(10), Some(Err(StorageError::NoUpload)));

        let snapshot = |s: &Storage<SimFlash>| (s.flash().read().to_vec(), s.flash().ops());
        let before = snapshot(&storage);
        let max = storage.max_len();
        assert_eq!(
            storage.begin_upload(2, max + 1, 0),
            Err(StorageError::TooLarge)
        );
        assert_eq!(snapshot(&storage), before);
        assert_eq!(storage.upload_offset(), None);

        storage
            .begin_upload(2, new.len() as u32, crc32(&new))
            .unwrap();
        storage.write_chunk(0, &new[..40]).unwrap();
        let before = snapshot(&storage);
        assert_eq!(
            storage.write_chunk(41, &new[41..60]),
            Err(StorageError::OutOfOrder { expected: 40 })
        );
        assert_eq!(
            storage.write_chunk(0, &new[..40]),
            Err(StorageError::OutOfOrder { expected: 40 })
        );
        assert_eq!(
            storage.write_chunk(40, &[0; PAGE + 1]),
            Err(StorageError::TooLarge)
        );
        let n = new.len();
        assert_eq!(
            storage.begin_upload(3, max + 1, 0),
            Err(StorageError::TooLarge)
        );
        assert_eq!(
            storage.commit(),
            Err(StorageError::Incomplete {
                written: 40,
                len: n as u32
            })
        );
        assert_eq!(
            storage.poll_commit(10),
            Some(Err(StorageError::NotCommitted))
        );
        assert_eq!(snapshot(&storage), before);
        assert_eq!(storage.upload_offset(), Some(40));
        assert_eq!(storage.active(), active);
        // The upload continues where it was.
        let mut offset = 40;
        while offset < n {
            let end = (offset + PAGE).min(n);
            storage
                .write_chunk(offset as u32, &new[offset..end])
                .unwrap();
            offset = end;
        }
        assert_eq!(
            storage.write_chunk(n as u32, &[0]),
            Err(StorageError::TooLarge)
        );
        storage.commit().unwrap();
        assert!(storage.is_verifying());
        assert_eq!(storage.commit(), Err(StorageError::Verifying));
        assert_eq!(
            storage.write_chunk(n as u32, &[]),
            Err(StorageError::Verifying)
        );
        while storage.poll_commit(64).is_none() {}
        assert_eq!(storage.active_bytes(), Some(&new[..]));
    }

    #[test]
    fn a_bad_crc_or_artifact_is_rejected_and_the_old_basis_stays() {
        let old = small(1);
        let new = small(2);
        let mut storage = Storage::boot(flash());
        upload(&mut storage, 1, &old).unwrap();
        let info = storage.active();

        storage.begin_upload(2, new.len() as u32, 0x1234).unwrap();
        storage.write_chunk(0, &new[..PAGE]).unwrap();
        let mut offset = PAGE;
        for piece in new[PAGE..].chunks(PAGE) {
            storage.write_chunk(offset as u32, piece).unwrap();
            offset += piece.len();
        }
        storage.commit().unwrap();
        let result = loop {
            if let Some(r) = storage.poll_commit(1000) {
                break r;
            }
        };
        assert_eq!(
            result,
            Err(StorageError::CrcMismatch {
                expected: 0x1234,
                actual: ARTIFACT_CRC_RESIDUE
            })
        );
        assert_eq!(storage.active(), info);

        // Self-consistent garbage: the announced CRC matches, the structure does not.
        let garbage = vec![0x5Au8; 300];
        let result = upload(&mut storage, 3, &garbage);
        assert!(
            matches!(result, Err(StorageError::Invalid(_))),
            "{result:?}"
        );
        // A structurally valid artifact whose own CRC is wrong, announced with the right CRC.
        let mut bad = new.clone();
        let last = bad.len() - 1;
        bad[last] ^= 1;
        let result = upload(&mut storage, 4, &bad);
        assert_eq!(result, Err(StorageError::Invalid(DecodeError::BadCrc)));
        assert_eq!(storage.active(), info);
        let storage = reboot(storage);
        assert_eq!(storage.active(), info);
        assert_eq!(storage.active_bytes(), Some(&old[..]));
    }

    #[test]
    fn begin_and_abort_restart_cleanly() {
        let old = small(1);
        let new = small(2);
        let mut storage = Storage::boot(flash());
        upload(&mut storage, 1, &old).unwrap();
        storage
            .begin_upload(2, new.len() as u32, crc32(&new))
            .unwrap();
        storage.write_chunk(0, &new[..50]).unwrap();
        storage.abort_upload();
        assert_eq!(storage.upload_offset(), None);
        assert_eq!(
            storage.write_chunk(50, &new[50..60]),
            Err(StorageError::NoUpload)
        );
        storage.begin_upload(2, 10, 0).unwrap();
        storage.write_chunk(0, &new[..5]).unwrap();
        // A new begin replaces the upload in progress.
        let info = upload(&mut storage, 2, &new).unwrap();
        assert_eq!((info.slot, info.sequence), (1, 2));
        let storage = reboot(storage);
        assert_eq!(storage.active_bytes(), Some(&new[..]));
    }

    #[test]
    fn odd_chunks_program_each_word_once_within_the_work_bound() {
        let bytes = small(5);
        for chunk in [1usize, 3, 5, 7, 13, 63, 64] {
            let mut storage = Storage::boot(flash());
            storage
                .begin_upload(9, bytes.len() as u32, crc32(&bytes))
                .unwrap();
            let mut offset = 0;
            for piece in bytes.chunks(chunk) {
                let (ops, erases) = (storage.flash().ops(), storage.flash().erases());
                storage.write_chunk(offset as u32, piece).unwrap();
                let erased = storage.flash().erases() - erases;
                let programs = storage.flash().ops() - ops - erased;
                assert!(erased <= 2, "chunk {chunk}: {erased} erases");
                assert!(programs as usize <= piece.len() / 4 + 1, "chunk {chunk}");
                offset += piece.len();
            }
            storage.commit().unwrap();
            let mut polls = 0;
            let info = loop {
                polls += 1;
                if let Some(r) = storage.poll_commit(10) {
                    break r.unwrap();
                }
            };
            assert_eq!(polls, bytes.len().div_ceil(10));
            assert_eq!(info.len as usize, bytes.len());
            let flash = storage.flash();
            let data_pages = bytes.len().div_ceil(PAGE) as u64;
            let words = bytes.len().div_ceil(4) as u64;
            assert_eq!(flash.erases(), 1 + data_pages);
            assert_eq!(flash.ops(), 1 + data_pages + words + 6, "chunk {chunk}");
            // The padding of the last word stays erased.
            let stop = PAGE + data_pages as usize * PAGE;
            assert!(flash.read()[PAGE + bytes.len()..stop]
                .iter()
                .all(|&b| b == 0xFF));
            assert_eq!(storage.active_bytes(), Some(&bytes[..]));
        }
    }

    #[test]
    fn a_flash_error_abandons_the_upload() {
        let old = small(1);
        let new = small(2);
        let mut storage = Storage::boot(flash());
        upload(&mut storage, 1, &old).unwrap();
        let mut sim = storage.into_flash();
        sim.cut_power_after(3);
        let mut storage = Storage::boot(sim);
        let result = upload(&mut storage, 2, &new);
        assert_eq!(result, Err(StorageError::Flash(FlashError::PowerLost)));
        assert_eq!(storage.upload_offset(), None);
        assert_eq!(storage.active_bytes(), Some(&old[..]));
        let mut sim = storage.into_flash();
        sim.restore_power();
        let mut storage = Storage::boot(sim);
        assert_eq!(storage.active_bytes(), Some(&old[..]));
        upload(&mut storage, 2, &new).unwrap();
    }

    #[test]
    fn sequence_exhaustion_is_refused() {
        let bytes = small(1);
        let mut storage = Storage::boot(flash());
        upload(&mut storage, 1, &bytes).unwrap();
        // Rewrite slot 0's header with sequence u32::MAX.
        let mut sim = storage.into_flash();
        let header = SlotHeader {
            sequence: u32::MAX,
            basis_id: 1,
            len: bytes.len() as u32,
            crc: ARTIFACT_CRC_RESIDUE,
        };
        for (i, word) in header.words().into_iter().enumerate() {
            sim.raw_mut()[4 * i..4 * i + 4].copy_from_slice(&word);
        }
        let mut storage = Storage::boot(sim);
        assert_eq!(storage.active().map(|a| a.sequence), Some(u32::MAX));
        assert_eq!(
            storage.begin_upload(2, 10, 0),
            Err(StorageError::SequenceExhausted)
        );
    }

    /// Flash with A (seed 1) in slot 0 at sequence 1 and B (seed 2) in slot 1 at sequence 2.
    fn two_slots() -> (Vec<u8>, Vec<u8>, Vec<u8>) {
        let (a, b) = (small(1), small(2));
        let mut storage = Storage::boot(flash());
        upload(&mut storage, 1, &a).unwrap();
        upload(&mut storage, 2, &b).unwrap();
        (storage.into_flash().into_bytes(), a, b)
    }

    /// Byte positions of a slot that must be intact: its header and its data.
    fn guarded(layout: Layout, slot: u8, len: usize) -> Vec<usize> {
        let header = layout.header_offset(slot);
        let data = layout.data_offset(slot);
        (header..header + HEADER_LEN)
            .chain(data..data + len)
            .collect()
    }

    #[test]
    fn a_bit_flip_in_the_active_slot_falls_back_to_the_other() {
        let (image, a, b) = two_slots();
        let layout = Layout::new(image.len(), PAGE).unwrap();
        let boot = |mut image: Vec<u8>| {
            let flash = MemFlash::new(&mut image, PAGE).unwrap();
            let storage = Storage::boot(flash);
            (storage.active(), storage.active_bytes().map(<[u8]>::to_vec))
        };
        let (active, bytes) = boot(image.clone());
        assert_eq!(active.map(|a| a.slot), Some(1));
        assert_eq!(bytes.as_deref(), Some(&b[..]));
        let positions_b = guarded(layout, 1, b.len());
        let positions_a = guarded(layout, 0, a.len());
        let mut flips = 0;
        for (i, &pos) in positions_b.iter().enumerate() {
            // Every byte; three bit positions per byte, rotating.
            for bit in [i % 8, (i + 3) % 8, (i + 6) % 8] {
                let mut damaged = image.clone();
                damaged[pos] ^= 1 << bit;
                let (active, bytes) = boot(damaged.clone());
                assert_eq!(
                    active.map(|a| (a.slot, a.sequence)),
                    Some((0, 1)),
                    "{pos}/{bit}"
                );
                assert_eq!(bytes.as_deref(), Some(&a[..]));
                // Damage in A too: nothing valid remains.
                let pos_a = positions_a[(i * 7 + bit) % positions_a.len()];
                damaged[pos_a] ^= 1 << (bit ^ 5);
                assert_eq!(boot(damaged).0, None, "{pos}/{bit} and {pos_a}");
                flips += 1;
            }
        }
        // Damage in the inactive slot alone leaves B active.
        for (i, &pos) in positions_a.iter().enumerate() {
            let mut damaged = image.clone();
            damaged[pos] ^= 1 << (i % 8);
            let (active, bytes) = boot(damaged);
            assert_eq!(active.map(|a| a.slot), Some(1), "{pos}");
            assert_eq!(bytes.as_deref(), Some(&b[..]));
        }
        // Outside the guarded bytes (the header page's unused rest, past the data) nothing matters.
        let header = layout.header_offset(1);
        for pos in [
            header + HEADER_LEN,
            header + PAGE - 1,
            layout.data_offset(1) + b.len(),
        ] {
            let mut damaged = image.clone();
            damaged[pos] ^= 0x81;
            assert_eq!(boot(damaged).0.map(|a| a.slot), Some(1), "{pos}");
        }
        assert!(flips > 1000, "{flips}");
    }

    fn reseal(image: &mut [u8], offset: usize, header: SlotHeader) {
        for (i, word) in header.words().into_iter().enumerate() {
            image[offset + 4 * i..offset + 4 * i + 4].copy_from_slice(&word);
        }
    }

    /// A change to one slot of the two-slot image, each field optional. Header fields are
    /// written with the header's CRC recomputed, so only the field's own check can reject it.
    #[derive(Clone, Copy, Debug, Default)]
    struct SlotEdit {
        sequence: Option<u32>,
        basis_id: Option<u32>,
        /// A length other than the artifact's, announced with the CRC of that many bytes.
        len: Option<u32>,
        /// A data CRC other than the residue.
        crc: Option<u32>,
        /// A magic byte (index, xor mask) changed.
        magic: Option<(usize, u8)>,
        /// A byte of the header's own CRC changed (not recomputed).
        check: Option<(usize, u8)>,
        /// An artifact byte (index, xor mask) changed, and then (mode 1) the artifact's closing
        /// CRC-32 recomputed, or (mode 2) the header's data CRC set to that of the changed
        /// bytes, whose own closing CRC is stale; mode 0 changes the byte alone.
        data: Option<(usize, u8, u8)>,
    }

    fn arb_slot_edit(max_len: u32) -> impl Strategy<Value = SlotEdit> {
        let len = prop_oneof![
            Just(0u32),
            Just(1),
            Just(max_len),
            Just(max_len + 1),
            Just(u32::MAX),
            0..max_len + 8,
        ];
        let mask = 1u8..=255;
        (
            (
                proptest::option::weighted(0.5, any::<u32>()),
                proptest::option::weighted(0.3, any::<u32>()),
                proptest::option::weighted(0.15, len),
                proptest::option::weighted(0.1, any::<u32>()),
            ),
            (
                proptest::option::weighted(0.05, (0usize..4, mask.clone())),
                proptest::option::weighted(0.05, (0usize..4, mask.clone())),
                proptest::option::weighted(0.4, (any::<usize>(), mask, 0u8..3)),
            ),
        )
            .prop_map(
                |((sequence, basis_id, len, crc), (magic, check, data))| SlotEdit {
                    sequence,
                    basis_id,
                    len,
                    crc,
                    magic,
                    check,
                    data,
                },
            )
    }

    /// `artifact` with byte `at` (modulo its length) changed by `mask`, and its closing CRC-32
    /// recomputed in mode 1.
    fn edited(artifact: &[u8], (at, mask, mode): (usize, u8, u8)) -> Vec<u8> {
        let mut bytes = artifact.to_vec();
        let at = at % bytes.len();
        bytes[at] ^= mask;
        let body = bytes.len() - 4;
        if mode == 1 {
            let crc = crc32(&bytes[..body]).to_le_bytes();
            bytes[body..].copy_from_slice(&crc);
        }
        bytes
    }

    /// What one slot should hold after its edit: `Some((sequence, basis_id, artifact))` when
    /// the slot is valid by the module's rules, `None` when one of its checks must fail.
    type Expected = Option<(u32, u32, Vec<u8>)>;

    /// Applies `edit` to `slot` of `image` (holding `artifact` at `sequence` under `basis_id`)
    /// and says what boot must make of the slot.
    fn edit_slot(
        image: &mut [u8],
        layout: Layout,
        slot: u8,
        (sequence, basis_id, artifact): (u32, u32, &[u8]),
        edit: SlotEdit,
    ) -> Expected {
        let mut artifact = artifact.to_vec();
        let mut valid = true;
        if let Some(data_edit) = edit.data {
            artifact = edited(&artifact, data_edit);
            // Without the recomputed CRC, the residue check fails (a change of a CRC byte
            // itself included); with it, the slot is valid exactly when the bytes decode.
            valid &= Artifact::decode(&artifact).is_ok();
            let data = layout.data_offset(slot);
            image[data..data + artifact.len()].copy_from_slice(&artifact);
        }
        let mut header = SlotHeader {
            sequence: edit.sequence.unwrap_or(sequence),
            basis_id: edit.basis_id.unwrap_or(basis_id),
            len: artifact.len() as u32,
            crc: ARTIFACT_CRC_RESIDUE,
        };
        if edit.data.is_some_and(|(_, _, mode)| mode == 2) {
            // The header vouches for the bytes, but they are not a complete artifact: only
            // the residue check refuses them.
            header.crc = crc32(&artifact);
            valid = false;
        }
        if let Some(len) = edit.len.filter(|&len| len != header.len) {
            header.len = len;
            let data = layout.data_offset(slot);
            if let Some(bytes) = span(data, len).and_then(|range| image.get(range)) {
                header.crc = crc32(bytes);
            }
            valid = false;
        }
        if let Some(crc) = edit.crc.filter(|&crc| crc != ARTIFACT_CRC_RESIDUE) {
            header.crc = crc;
            valid = false;
        }
        let offset = layout.header_offset(slot);
        reseal(image, offset, header);
        if let Some((at, mask)) = edit.magic {
            image[offset + at] ^= mask;
            let fields = offset..offset + HEADER_LEN - 4;
            let check = crc32(&image[fields]).to_le_bytes();
            image[offset + HEADER_LEN - 4..offset + HEADER_LEN].copy_from_slice(&check);
            valid = false;
        }
        if let Some((at, mask)) = edit.check {
            image[offset + HEADER_LEN - 4 + at] ^= mask;
            valid = false;
        }
        valid.then_some((header.sequence, header.basis_id, artifact))
    }

    /// Boots the two-slot image with `edits` applied to slots 0 and 1 and asserts the slot
    /// boot activates, with its sequence number, basis id and bytes. Returns the active slot.
    fn boot_edited(edits: [SlotEdit; 2]) -> Result<Option<u8>, TestCaseError> {
        let (mut image, a, b) = two_slots();
        let layout = Layout::new(image.len(), PAGE).unwrap();
        let expected = [
            edit_slot(&mut image, layout, 0, (1, 1, &a), edits[0]),
            edit_slot(&mut image, layout, 1, (2, 2, &b), edits[1]),
        ];
        let want = match (&expected[0], &expected[1]) {
            (Some(x), Some(y)) if y.0 > x.0 => Some(1),
            (Some(_), _) => Some(0),
            (None, Some(_)) => Some(1),
            (None, None) => None,
        };
        let flash = MemFlash::new(&mut image, PAGE).unwrap();
        let storage = Storage::boot(flash);
        let active = storage.active();
        prop_assert_eq!(active.map(|a| a.slot), want, "{:?}", edits);
        if let Some(slot) = want {
            let (sequence, basis_id, bytes) = expected[usize::from(slot)].clone().unwrap();
            let info = active.unwrap();
            prop_assert_eq!((info.sequence, info.basis_id), (sequence, basis_id));
            prop_assert_eq!(info.len as usize, bytes.len());
            let active_bytes = storage.active_bytes().unwrap();
            prop_assert_eq!(active_bytes, &bytes[..]);
            prop_assert!(Artifact::reopen(active_bytes).is_ok());
        } else {
            prop_assert_eq!(storage.active_bytes(), None);
        }
        for slot in 0..2u8 {
            let verified = storage
                .verify_slot(slot)
                .map(|info| (info.sequence, info.basis_id));
            let wanted = expected[usize::from(slot)].as_ref().map(|e| (e.0, e.1));
            prop_assert_eq!(verified, wanted, "slot {}", slot);
        }
        Ok(want)
    }

    /// Seeded edits of both slots, counted: every boot choice occurs, and data edits with the
    /// artifact's CRC recomputed are both accepted (an edit of the basis values) and refused
    /// (an edit of the structure), so validation past the CRC is what decides.
    #[test]
    fn edited_slot_headers_and_data_boot_the_slot_the_rules_say() {
        use proptest::strategy::ValueTree;
        use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
        let mut runner = TestRunner::new_with_rng(
            Config::default(),
            TestRng::from_seed(RngAlgorithm::ChaCha, &[7; 32]),
        );
        let max_len = Layout::new(20 * PAGE, PAGE).unwrap().max_len();
        let strategy = (arb_slot_edit(max_len), arb_slot_edit(max_len));
        let (_, a, b) = two_slots();
        let mut boots = [0usize; 3];
        let (mut decoded, mut refused) = (0, 0);
        for _ in 0..3_000 {
            let (e0, e1) = strategy.new_tree(&mut runner).unwrap().current();
            let slot = boot_edited([e0, e1]).unwrap();
            boots[slot.map_or(2, usize::from)] += 1;
            for (edit, artifact) in [(e0, &a), (e1, &b)] {
                if let Some(data_edit @ (_, _, 1)) = edit.data {
                    match Artifact::decode(&edited(artifact, data_edit)) {
                        Ok(_) => decoded += 1,
                        Err(_) => refused += 1,
                    }
                }
            }
        }
        std::eprintln!(
            "edited images: slot 0 / slot 1 / none booted {boots:?}; data edits with a fresh \
             CRC: {decoded} still an artifact, {refused} refused by validation"
        );
        assert!(boots.iter().all(|&n| n >= 100), "{boots:?}");
        assert!(decoded >= 100 && refused >= 20, "{decoded} {refused}");
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        #[test]
        fn boot_never_panics_on_arbitrary_flash(
            bytes in proptest::collection::vec(any::<u8>(), 0..2048),
            page in prop_oneof![Just(0usize), Just(3), Just(4), Just(24), Just(32), Just(64), 1usize..200],
        ) {
            let mut bytes = bytes;
            if let Ok(flash) = MemFlash::new(&mut bytes, page.max(1)) {
                let storage = Storage::boot(flash);
                prop_assert!(storage.active().is_none() || storage.active_bytes().is_some());
            }
        }

        #[test]
        fn boot_never_panics_on_damaged_slots(
            edits in proptest::collection::vec((0usize..20 * PAGE, any::<u8>()), 0..20),
            fields in proptest::option::of((any::<u32>(), any::<u32>(), any::<u32>(), any::<bool>(), any::<bool>())),
        ) {
            let (mut image, a, b) = two_slots();
            let layout = Layout::new(image.len(), PAGE).unwrap();
            for (pos, value) in edits.iter().copied() {
                image[pos] = value;
            }
            if let Some((sequence, len, crc, residue, slot1)) = fields {
                // A header that verifies over data that may not.
                let slot = slot1 as u8;
                let len = if residue { len % (layout.max_len() + 100) } else { len };
                let crc = if residue { ARTIFACT_CRC_RESIDUE } else { crc };
                reseal(&mut image, layout.header_offset(slot), SlotHeader { sequence, basis_id: 0, len, crc });
            }
            let flash = MemFlash::new(&mut image, PAGE).unwrap();
            let storage = Storage::boot(flash);
            if let Some(bytes) = storage.active_bytes() {
                prop_assert!(Artifact::decode(bytes).is_ok());
                if edits.is_empty() && fields.is_none() {
                    prop_assert_eq!(bytes, &b[..]);
                }
                prop_assert!(bytes == &a[..] || bytes == &b[..] || fields.is_some());
            }
        }

        #[test]
        fn edited_slots_boot_the_slot_the_rules_say(
            e0 in arb_slot_edit(9 * PAGE as u32),
            e1 in arb_slot_edit(9 * PAGE as u32),
        ) {
            boot_edited([e0, e1])?;
        }

        #[test]
        fn arbitrary_call_sequences_never_panic_or_touch_the_active_slot(
            calls in proptest::collection::vec((0u8..6, any::<u32>(), 0usize..80), 0..60),
        ) {
            let old = small(1);
            let new = small(2);
            let mut storage = Storage::boot(flash());
            upload(&mut storage, 1, &old).unwrap();
            for (kind, x, n) in calls {
                let before = storage.active();
                match kind {
                    0 => { let _ = storage.begin_upload(x % 4, x % 900, crc32(&new)); }
                    1 => {
                        let offset = storage.upload_offset().unwrap_or(0);
                        let offset = if x % 5 == 0 { x % 700 } else { offset };
                        let start = (offset as usize).min(new.len());
                        let end = (start + n).min(new.len());
                        let _ = storage.write_chunk(offset, &new[start..end]);
                    }
                    2 => { let _ = storage.commit(); }
                    3 => {
                        if let Some(Ok(info)) = storage.poll_commit(n) {
                            prop_assert_eq!(storage.active(), Some(info));
                            prop_assert!(Artifact::decode(storage.active_bytes().unwrap()).is_ok());
                            continue;
                        }
                    }
                    4 => storage.abort_upload(),
                    _ => { storage = reboot(storage); }
                }
                prop_assert_eq!(storage.active(), before);
                let bytes = storage.active_bytes().unwrap();
                prop_assert!(Artifact::decode(bytes).is_ok());
            }
        }
    }
}
