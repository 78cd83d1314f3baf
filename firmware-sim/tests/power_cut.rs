//! Power cuts at every single flash operation of a basis upload (in the manner of MCUboot's
//! simulator): after each cut and reboot the device runs exactly the old or exactly the new
//! basis, the new one iff its activation completed, and it accepts a fresh upload.
//!
//! Every scenario runs twice: on [`SimFlash`], and on an `embedded-storage` NOR flash driver
//! ([`NorMock`]) behind the [`MappedNorFlash`] adapter a real board uses.

use firmware_sim::flash::{Flash, FlashError, SimFlash};
use firmware_sim::norflash::MappedNorFlash;
use firmware_sim::sim::testkit::{synthetic_artifact, NorMock};
use firmware_sim::storage::{SlotInfo, Storage, StorageError};
use psm_core::{crc32, Artifact};
use std::time::Instant;

const PAGE: usize = 256;
const CHUNK: usize = 128;
const VERIFY_BYTES: usize = 1024;

/// A real-shaped artifact (9 states on a 3×3 grid, 5 actions, k = 4) whose every array
/// depends on `seed`.
fn artifact(seed: u32) -> Vec<u8> {
    let out = synthetic_artifact(3, 3, 5, 4, seed);
    assert!(Artifact::decode(&out).is_ok());
    out
}

/// A flash whose power can be cut after a number of operations.
trait CutFlash: Flash + Sized {
    /// The error an operation reports when the power fails during it.
    const POWER_LOST: FlashError;
    /// An erased flash of `pages` pages of [`PAGE`] bytes.
    fn blank_pages(pages: usize) -> Self;
    /// An independent copy (contents, counters and power state).
    fn duplicate(&self) -> Self;
    /// Erases and programs completed so far.
    fn ops(&self) -> u64;
    /// Lets the next `n` operations complete and cuts the power during the one after.
    fn cut_power_after(&mut self, n: u64);
    /// Powers the flash back on (the reboot).
    fn restore_power(&mut self);
    /// Turns torn operations on with a seed, or off.
    fn set_torn(&mut self, seed: Option<u64>);
}

impl CutFlash for SimFlash {
    const POWER_LOST: FlashError = FlashError::PowerLost;
    fn blank_pages(pages: usize) -> Self {
        SimFlash::new(PAGE, pages).unwrap()
    }
    fn duplicate(&self) -> Self {
        self.clone()
    }
    fn ops(&self) -> u64 {
        SimFlash::ops(self)
    }
    fn cut_power_after(&mut self, n: u64) {
        SimFlash::cut_power_after(self, n)
    }
    fn restore_power(&mut self) {
        SimFlash::restore_power(self)
    }
    fn set_torn(&mut self, seed: Option<u64>) {
        SimFlash::set_torn(self, seed)
    }
}

/// A NOR driver with 4-byte writes and pages of [`PAGE`] bytes, behind the adapter.
type Adapted = MappedNorFlash<NorMock<4, PAGE>>;

impl CutFlash for Adapted {
    /// A driver has no power-loss error of its own; the mock reports a hardware failure.
    const POWER_LOST: FlashError = FlashError::Hardware;
    fn blank_pages(pages: usize) -> Self {
        NorMock::new(pages).into_mapped().unwrap()
    }
    fn duplicate(&self) -> Self {
        self.driver().clone().into_mapped().unwrap()
    }
    fn ops(&self) -> u64 {
        self.driver().ops()
    }
    fn cut_power_after(&mut self, n: u64) {
        // SAFETY: the driver is used, not replaced.
        unsafe { self.driver_mut() }.cut_power_after(n)
    }
    fn restore_power(&mut self) {
        // SAFETY: the driver is used, not replaced.
        unsafe { self.driver_mut() }.restore_power()
    }
    fn set_torn(&mut self, seed: Option<u64>) {
        // SAFETY: the driver is used, not replaced.
        unsafe { self.driver_mut() }.set_torn(seed)
    }
}

/// Runs a complete upload: begin, 128-byte chunks, commit, bounded verification steps.
fn upload<F: Flash>(
    storage: &mut Storage<F>,
    id: u32,
    bytes: &[u8],
) -> Result<SlotInfo, StorageError> {
    storage.begin_upload(id, bytes.len() as u32, crc32(bytes))?;
    for (i, chunk) in bytes.chunks(CHUNK).enumerate() {
        storage.write_chunk((i * CHUNK) as u32, chunk)?;
    }
    storage.commit()?;
    loop {
        if let Some(result) = storage.poll_commit(VERIFY_BYTES) {
            return result;
        }
    }
}

/// Outcomes of the reboots after every cut.
#[derive(Debug, Default, PartialEq, Eq)]
struct Outcomes {
    old: usize,
    new: usize,
    mixed: usize,
    unbootable: usize,
    /// Cuts whose torn operation left the flash different from a clean cut.
    torn_changed: usize,
}

/// Enumerates a power cut after every operation `n` in `0..=T` of uploading `new` onto
/// `start` (whose active basis is `old`), reboots, and classifies what runs.
fn enumerate<F: CutFlash>(
    name: &str,
    start: &F,
    old: (&[u8], u32),
    new: (&[u8], u32),
    torn: bool,
) -> (u64, Outcomes) {
    // The operation count of an undisturbed upload and activation.
    let mut storage = Storage::boot(start.duplicate());
    assert_eq!(storage.active_bytes(), Some(old.0));
    let ops_before = storage.flash().ops();
    let info = upload(&mut storage, new.1, new.0).unwrap();
    let total = storage.flash().ops() - ops_before;
    let old_slot = Storage::boot(start.duplicate()).active().unwrap().slot;
    assert_eq!(
        info.slot,
        1 - old_slot,
        "the upload targets the inactive slot"
    );

    let mut outcomes = Outcomes::default();
    for n in 0..=total {
        let mut flash = start.duplicate();
        if torn {
            flash.set_torn(Some(0x5EED_0000 + n));
        }
        flash.cut_power_after(n);
        let mut storage = Storage::boot(flash);
        let completed = match upload(&mut storage, new.1, new.0) {
            Ok(_) => true,
            Err(StorageError::Flash(e)) if e == F::POWER_LOST => false,
            Err(e) => panic!("{name}: cut after {n}: unexpected {e}"),
        };
        assert_eq!(completed, n == total, "{name}: cut after {n}");
        // While the power was failing, the device kept the old basis.
        if !completed {
            assert_eq!(storage.active_bytes(), Some(old.0), "{name}: cut after {n}");
        }
        let mut flash = storage.into_flash();
        if torn {
            let mut clean = start.duplicate();
            clean.cut_power_after(n);
            let _ = upload(&mut Storage::boot(&mut clean), new.1, new.0);
            if clean.read() != flash.read() {
                outcomes.torn_changed += 1;
            }
        }
        flash.restore_power();
        let mut storage = Storage::boot(flash);
        let active = storage.active();
        match storage.active_bytes() {
            None => outcomes.unbootable += 1,
            Some(bytes) if bytes == old.0 => {
                assert!(
                    !completed,
                    "{name}: cut after {n}: old basis after activation"
                );
                assert_eq!(active.map(|a| a.basis_id), Some(old.1));
                outcomes.old += 1;
            }
            Some(bytes) if bytes == new.0 => {
                assert!(
                    completed,
                    "{name}: cut after {n}: new basis before activation"
                );
                assert_eq!(active.map(|a| a.basis_id), Some(new.1));
                outcomes.new += 1;
            }
            Some(_) => outcomes.mixed += 1,
        }
        if let Some(bytes) = storage.active_bytes() {
            assert!(Artifact::decode(bytes).is_ok(), "{name}: cut after {n}");
        }
        // Not bricked: a fresh upload of the new basis succeeds and survives a reboot.
        if n % 7 == 0 || n == total {
            let info = upload(&mut storage, new.1, new.0)
                .unwrap_or_else(|e| panic!("{name}: cut after {n}: re-upload failed: {e}"));
            let storage = Storage::boot(storage.into_flash());
            assert_eq!(storage.active(), Some(info));
            assert_eq!(storage.active_bytes(), Some(new.0));
        }
    }
    println!(
        "{name}{}: T = {total} operations; outcomes {outcomes:?}",
        if torn { " (torn)" } else { "" }
    );
    (total, outcomes)
}

/// A flash of two slots of `slot_pages` pages each, large enough for the test artifacts.
fn blank<F: CutFlash>(len: usize) -> F {
    let slot_pages = len.div_ceil(PAGE) + 1;
    F::blank_pages(2 * slot_pages)
}

fn check(name: &str, total: u64, outcomes: &Outcomes, torn: bool) {
    assert_eq!(outcomes.mixed, 0, "{name}");
    assert_eq!(outcomes.unbootable, 0, "{name}");
    assert_eq!(
        outcomes.new, 1,
        "{name}: only the uninterrupted upload activates"
    );
    assert_eq!(outcomes.old as u64, total, "{name}");
    if torn {
        // Nearly every operation changes the flash, so nearly every torn cut leaves a trace.
        assert!(
            outcomes.torn_changed as u64 > total * 9 / 10,
            "{name}: {outcomes:?}"
        );
    } else {
        assert_eq!(outcomes.torn_changed, 0);
    }
}

/// A cut at every operation of an upload onto one valid slot.
fn every_operation_of_an_upload<F: CutFlash>(flash: &str) {
    let timer = Instant::now();
    let (old, new) = (artifact(1), artifact(2));
    assert_ne!(old, new);
    assert_eq!(old.len(), new.len());
    let mut storage = Storage::boot(blank::<F>(old.len().max(new.len())));
    upload(&mut storage, 10, &old).unwrap();
    let start = storage.into_flash();
    let pages = new.len().div_ceil(PAGE);
    assert!(
        pages >= 4,
        "the upload spans several pages ({} bytes)",
        new.len()
    );
    for torn in [false, true] {
        let name = &format!("{flash}, one slot");
        let (total, outcomes) = enumerate(name, &start, (&old, 10), (&new, 20), torn);
        // Header erase, data page erases, one program per word, six header words.
        assert_eq!(total as usize, 1 + pages + new.len().div_ceil(4) + 6);
        check(name, total, &outcomes, torn);
    }
    println!(
        "artifact {} bytes over {pages} pages of {PAGE}; {:.2?}",
        new.len(),
        timer.elapsed()
    );
}

/// A cut at every operation of an upload when both slots hold a valid basis.
fn both_slots_full<F: CutFlash>(flash: &str) {
    let timer = Instant::now();
    let (a, b, c) = (artifact(1), artifact(2), artifact(3));
    assert!(a != b && b != c && a != c);
    let mut storage = Storage::boot(blank::<F>(a.len()));
    assert_eq!(upload(&mut storage, 1, &a).unwrap().sequence, 1);
    assert_eq!(upload(&mut storage, 2, &b).unwrap().sequence, 2);
    let start = storage.into_flash();
    let booted = Storage::boot(start.duplicate());
    assert_eq!(booted.active().map(|s| (s.slot, s.sequence)), Some((1, 2)));
    assert_eq!(booted.verify_slot(0).map(|s| s.sequence), Some(1));
    for torn in [false, true] {
        let name = &format!("{flash}, two slots");
        let (total, outcomes) = enumerate(name, &start, (&b, 2), (&c, 3), torn);
        check(name, total, &outcomes, torn);
    }
    // After a completed upload of C, B remains the valid fallback.
    let mut storage = Storage::boot(start.duplicate());
    let info = upload(&mut storage, 3, &c).unwrap();
    assert_eq!((info.slot, info.sequence), (0, 3));
    assert_eq!(storage.verify_slot(1).map(|s| s.basis_id), Some(2));
    println!("{:.2?}", timer.elapsed());
}

/// Verification only reads: a device that loses power while checking an upload (no flash
/// operation pending) reboots to the old basis and the upload restarts cleanly.
fn during_verification<F: CutFlash>() {
    let (old, new) = (artifact(4), artifact(5));
    let mut storage = Storage::boot(blank::<F>(old.len()));
    upload(&mut storage, 1, &old).unwrap();
    storage
        .begin_upload(2, new.len() as u32, crc32(&new))
        .unwrap();
    for (i, chunk) in new.chunks(CHUNK).enumerate() {
        storage.write_chunk((i * CHUNK) as u32, chunk).unwrap();
    }
    storage.commit().unwrap();
    assert!(storage.poll_commit(VERIFY_BYTES).is_none());
    let mut storage = Storage::boot(storage.into_flash());
    assert_eq!(storage.active_bytes(), Some(&old[..]));
    assert_eq!(storage.upload_offset(), None);
    upload(&mut storage, 2, &new).unwrap();
    assert_eq!(
        Storage::boot(storage.into_flash()).active_bytes(),
        Some(&new[..])
    );
}

#[test]
fn power_cut_at_every_operation_of_an_upload_boots_old_or_new() {
    every_operation_of_an_upload::<SimFlash>("SimFlash");
}

#[test]
fn power_cut_with_both_slots_full_overwrites_only_the_older() {
    both_slots_full::<SimFlash>("SimFlash");
}

#[test]
fn power_cut_during_verification_has_no_effect() {
    during_verification::<SimFlash>();
}

#[test]
fn power_cut_through_the_norflash_adapter_at_every_operation_boots_old_or_new() {
    every_operation_of_an_upload::<Adapted>("NorFlash adapter");
}

#[test]
fn power_cut_through_the_norflash_adapter_with_both_slots_full_overwrites_only_the_older() {
    both_slots_full::<Adapted>("NorFlash adapter");
}

#[test]
fn power_cut_through_the_norflash_adapter_during_verification_has_no_effect() {
    during_verification::<Adapted>();
}
