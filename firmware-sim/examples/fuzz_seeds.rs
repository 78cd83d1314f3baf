//! Writes seed inputs for the `cargo fuzz` targets in `fuzz/` (host only): valid artifacts,
//! frames and payloads of every message kind, and two-slot flash images, so the fuzzer starts
//! past the magic numbers and CRCs. Run: `cargo run -p firmware-sim --example fuzz_seeds --
//! fuzz/corpus` (the directory is created; a target's corpus is `fuzz/corpus/TARGET`).
use firmware_sim::flash::SimFlash;
use firmware_sim::frame;
use firmware_sim::protocol::{
    DeviceStatus, NackReason, Reply, ReplyBody, Request, RequestBody, SolveState, MAX_FRAME_BYTES,
};
use firmware_sim::sim::testkit::synthetic_artifact;
use firmware_sim::storage::Storage;
use psm_core::crc32;
use std::path::Path;

fn write(dir: &Path, target: &str, name: &str, bytes: &[u8]) -> std::io::Result<()> {
    let dir = dir.join(target);
    std::fs::create_dir_all(&dir)?;
    std::fs::write(dir.join(name), bytes)
}

/// One request of every kind, with small values and with large ones.
fn requests() -> Vec<Request> {
    let rewards = heapless::Vec::from_slice(&[(0, 1.0), (2, -0.5)]).unwrap_or_default();
    let data = heapless::Vec::from_slice(&[0x50, 0x53, 0x4D, 0x42, 0, 1, 0xFF]).unwrap_or_default();
    [
        RequestBody::SetTask {
            task_id: 7,
            rewards,
        },
        RequestBody::BeginUpload {
            basis_id: 1,
            len: 500,
            crc: 0x2144_DF1C,
        },
        RequestBody::Chunk { offset: 0, data },
        RequestBody::Commit,
        RequestBody::Status,
    ]
    .into_iter()
    .enumerate()
    .map(|(i, body)| Request {
        seq: 300 * i as u16,
        body,
    })
    .collect()
}

/// Replies of every kind.
fn replies() -> Vec<Reply> {
    let status = DeviceStatus {
        basis_id: Some(1),
        task_id: Some(70_000),
        solve: SolveState::Solved {
            passes: 12,
            converged: true,
        },
        upload_offset: None,
        ticks: 1 << 20,
        cell: Some((3, 200)),
        action: Some(4),
    };
    [
        ReplyBody::Ack,
        ReplyBody::Nack(NackReason::OutOfOrder { expected: 1024 }),
        ReplyBody::Nack(NackReason::Busy),
        ReplyBody::Status(status),
    ]
    .into_iter()
    .enumerate()
    .map(|(i, body)| Reply {
        seq: (i % 2 == 0).then_some(i as u16 * 200),
        body,
    })
    .collect()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "fuzz/corpus".into());
    let dir = Path::new(&dir);
    for (i, (w, h, a, k)) in [
        (2, 1, 1, 1),
        (3, 1, 2, 2),
        (2, 2, 2, 3),
        (3, 1, 2, 4),
        (2, 2, 5, 8),
    ]
    .into_iter()
    .enumerate()
    {
        write(
            dir,
            "artifact",
            &format!("synthetic-{i}"),
            &synthetic_artifact(w, h, a, k, i as u32),
        )?;
    }
    let mut stream = Vec::new();
    let mut buf = [0u8; MAX_FRAME_BYTES];
    for (i, req) in requests().iter().enumerate() {
        let payload = postcard::to_slice(req, &mut buf)?;
        write(dir, "message", &format!("request-{i}"), payload)?;
        let n = frame::encode(req, &mut buf).map_err(|e| e.to_string())?;
        stream.extend_from_slice(&buf[..n]);
    }
    for (i, reply) in replies().iter().enumerate() {
        let payload = postcard::to_slice(reply, &mut buf)?;
        write(dir, "message", &format!("reply-{i}"), payload)?;
        let n = frame::encode(reply, &mut buf).map_err(|e| e.to_string())?;
        stream.extend_from_slice(&buf[..n]);
    }
    write(dir, "frame", "all-messages", &stream)?;
    // Two-slot images (the storage target's first byte picks the page size, 1 = 32 and 2 = 64,
    // and with its top bit set has the slots' CRCs recomputed before boot).
    for (selector, page, pages) in [(1u8, 32usize, 40usize), (2, 64, 20)] {
        let mut storage = Storage::boot(SimFlash::new(page, pages).map_err(|e| e.to_string())?);
        for (id, seed) in [(1u32, 1u32), (2, 2)] {
            let bytes = synthetic_artifact(3, 1, 2, 2, seed);
            storage
                .begin_upload(id, bytes.len() as u32, crc32(&bytes))
                .map_err(|e| e.to_string())?;
            for (i, chunk) in bytes.chunks(page).enumerate() {
                storage
                    .write_chunk((i * page) as u32, chunk)
                    .map_err(|e| e.to_string())?;
            }
            storage.commit().map_err(|e| e.to_string())?;
            let activated = loop {
                if let Some(result) = storage.poll_commit(1024) {
                    break result;
                }
            };
            activated.map_err(|e| e.to_string())?;
        }
        let mut image = vec![selector];
        image.extend(storage.into_flash().into_bytes());
        write(dir, "storage", &format!("two-slots-page-{page}"), &image)?;
        image[0] |= 0x80;
        write(
            dir,
            "storage",
            &format!("two-slots-page-{page}-resealed"),
            &image,
        )?;
    }
    Ok(())
}
