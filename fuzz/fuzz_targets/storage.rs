//! Flash images from anywhere: the first byte's low bits pick the page size (some too small
//! for a header), the rest, cut to whole pages, is the image of a simulated NOR flash. With
//! the first byte's top bit set, each slot whose header opens with the magic is resealed
//! first (the artifact's closing CRC-32 over the header's `len` bytes, the data CRC, the
//! header's CRC), so that changes to the slots reach the checks behind the CRCs. Each slot
//! must verify exactly when the storage rules say; boot must activate the newer valid one;
//! then an upload of a small artifact into the other slot must succeed, leave the active
//! slot's bytes as they were, and be what a reboot activates.
#![no_main]

use firmware_sim::flash::{Flash, SimFlash};
use firmware_sim::sim::testkit::synthetic_artifact;
use firmware_sim::storage::{Layout, Storage, ARTIFACT_CRC_RESIDUE, HEADER_LEN, SLOT_MAGIC};
use libfuzzer_sys::fuzz_target;
use psm_core::{crc32, Artifact};
use std::sync::OnceLock;

/// The artifact uploaded after boot (about 500 bytes).
fn upload_bytes() -> &'static [u8] {
    static BYTES: OnceLock<Vec<u8>> = OnceLock::new();
    BYTES.get_or_init(|| synthetic_artifact(3, 1, 2, 4, 9))
}

/// The little-endian word at `at`.
fn word(image: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(image[at..at + 4].try_into().expect("four bytes"))
}

/// The bytes a slot's header announces, if its length fits the slot.
fn announced(image: &[u8], layout: Layout, slot: u8) -> Option<std::ops::Range<usize>> {
    let len = word(image, layout.header_offset(slot) + 12);
    let start = layout.data_offset(slot);
    (len <= layout.max_len()).then(|| start..start + len as usize)
}

/// Rewrites `slot`'s CRCs so that they match its contents, if its header has the magic.
fn reseal(image: &mut [u8], layout: Layout, slot: u8) {
    let header = layout.header_offset(slot);
    if image[header..header + 4] != SLOT_MAGIC {
        return;
    }
    if let Some(range) = announced(image, layout, slot).filter(|r| r.len() >= 4) {
        let body = range.start..range.end - 4;
        let crc = crc32(&image[body]).to_le_bytes();
        image[range.end - 4..range.end].copy_from_slice(&crc);
        image[header + 16..header + 20].copy_from_slice(&ARTIFACT_CRC_RESIDUE.to_le_bytes());
    }
    let check = crc32(&image[header..header + HEADER_LEN - 4]).to_le_bytes();
    image[header + HEADER_LEN - 4..header + HEADER_LEN].copy_from_slice(&check);
}

/// Whether `slot` is valid by the rules of `firmware_sim::storage`: magic and header CRC,
/// a length that fits, the data's CRC equal to the header's and to the residue, an artifact.
fn valid(image: &[u8], layout: Layout, slot: u8) -> bool {
    let header = layout.header_offset(slot);
    let fields = &image[header..header + HEADER_LEN - 4];
    if fields[..4] != SLOT_MAGIC || crc32(fields) != word(image, header + HEADER_LEN - 4) {
        return false;
    }
    let Some(range) = announced(image, layout, slot) else {
        return false;
    };
    let crc = crc32(&image[range.clone()]);
    crc == word(image, header + 16)
        && crc == ARTIFACT_CRC_RESIDUE
        && Artifact::decode(&image[range]).is_ok()
}

fuzz_target!(|data: &[u8]| {
    let Some((&selector, image)) = data.split_first() else {
        return;
    };
    let page = [16, 32, 64, 128][usize::from(selector % 4)];
    let mut image = image[..image.len() - image.len() % page].to_vec();
    let layout = Layout::new(image.len(), page);
    if let Some(layout) = layout {
        if selector & 0x80 != 0 {
            reseal(&mut image, layout, 0);
            reseal(&mut image, layout, 1);
        }
    }
    let expected = layout.map(|layout| [valid(&image, layout, 0), valid(&image, layout, 1)]);
    let Ok(flash) = SimFlash::from_bytes(image, page) else {
        return;
    };
    let mut storage = Storage::boot(flash);
    assert_eq!(storage.layout(), layout);
    for slot in 0..2u8 {
        let verified = storage.verify_slot(slot).is_some();
        let wanted = expected.is_some_and(|e| e[usize::from(slot)]);
        assert_eq!(verified, wanted, "slot {slot}");
    }
    let want = match expected {
        Some([true, true]) => {
            let sequence = |slot| storage.verify_slot(slot).map(|info| info.sequence);
            Some(u8::from(sequence(1) > sequence(0)))
        }
        Some([true, false]) => Some(0),
        Some([false, true]) => Some(1),
        _ => None,
    };
    assert_eq!(storage.active().map(|info| info.slot), want);
    let before = storage
        .active()
        .zip(storage.active_bytes().map(<[u8]>::to_vec));
    match &before {
        Some((info, bytes)) => {
            assert_eq!(storage.verify_slot(info.slot), Some(*info));
            assert!(Artifact::decode(bytes).is_ok());
            assert!(Artifact::reopen(bytes).is_ok());
        }
        None => assert!(storage.active().is_none() && storage.active_bytes().is_none()),
    }
    let new = upload_bytes();
    let len = new.len() as u32;
    if storage.begin_upload(7, len, crc32(new)).is_err() {
        return;
    }
    for (i, chunk) in new.chunks(page).enumerate() {
        storage
            .write_chunk((i * page) as u32, chunk)
            .expect("in-order chunks fit the slot");
    }
    storage.commit().expect("all bytes arrived");
    let info = loop {
        if let Some(result) = storage.poll_commit(256) {
            break result.expect("a valid artifact activates");
        }
    };
    let active_slot = storage.active().map(|a| a.slot);
    assert_eq!(active_slot, Some(info.slot));
    assert_eq!(storage.active_bytes(), Some(new));
    if let Some((old, bytes)) = before {
        // The upload went to the other slot and left the old one as it was.
        assert_ne!(old.slot, info.slot);
        assert_eq!(storage.verify_slot(old.slot), Some(old));
        let start = storage.layout().expect("a layout").data_offset(old.slot);
        assert_eq!(
            &storage.flash().read()[start..start + bytes.len()],
            &bytes[..]
        );
    }
    let rebooted = Storage::boot(storage.into_flash());
    assert_eq!(rebooted.active(), Some(info));
});
