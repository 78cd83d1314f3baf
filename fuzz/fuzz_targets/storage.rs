//! Flash images from anywhere: the first byte picks the page size (some too small for a
//! header), the rest, cut to whole pages, is the image of a simulated NOR flash. Boot must
//! activate a slot only if it verifies and its bytes open as an artifact; then an upload of a
//! small artifact into the other slot must succeed, leave the active slot's bytes as they
//! were, and be what a reboot activates.
#![no_main]

use firmware_sim::flash::{Flash, SimFlash};
use firmware_sim::storage::Storage;
use firmware_sim::testkit::synthetic_artifact;
use libfuzzer_sys::fuzz_target;
use psm_core::{crc32, Artifact};
use std::sync::OnceLock;

/// The artifact uploaded after boot (about 500 bytes).
fn upload_bytes() -> &'static [u8] {
    static BYTES: OnceLock<Vec<u8>> = OnceLock::new();
    BYTES.get_or_init(|| synthetic_artifact(3, 1, 2, 4, 9))
}

fuzz_target!(|data: &[u8]| {
    let Some((&selector, image)) = data.split_first() else {
        return;
    };
    let page = [16, 32, 64, 128][usize::from(selector % 4)];
    let image = image[..image.len() - image.len() % page].to_vec();
    let Ok(flash) = SimFlash::from_bytes(image, page) else {
        return;
    };
    let mut storage = Storage::boot(flash);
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
