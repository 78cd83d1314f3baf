//! Line bytes from anywhere, through `Deframer`s of the protocol's size and of a small one:
//! every verified payload is decoded as a `Request` and as a `Reply`, and a message that
//! decodes re-encodes to a frame that is received as the same payload, canonical bytes aside.
#![no_main]

use firmware_sim::frame::{self, Deframer};
use firmware_sim::protocol::{Reply, Request, MAX_FRAME_BYTES};
use libfuzzer_sys::fuzz_target;

/// Encodes `msg` as a frame, receives it, and checks the payload is `msg`'s encoding.
fn round_trip<T: serde::Serialize>(msg: &T) {
    let mut wire = [0u8; MAX_FRAME_BYTES];
    let n = frame::encode(msg, &mut wire).expect("every message fits MAX_FRAME_BYTES");
    let mut rx = Deframer::<MAX_FRAME_BYTES>::new();
    let mut payloads = wire[..n]
        .iter()
        .filter_map(|&b| rx.push(b).map(|r| r.map(<[u8]>::to_vec)));
    let payload = payloads.next().expect("one frame").expect("a valid frame");
    assert!(payloads.next().is_none());
    let canonical = postcard::to_allocvec(msg).expect("serializable");
    assert_eq!(payload, canonical);
}

fn check(payload: &[u8]) {
    if let Ok(req) = frame::decode::<Request>(payload) {
        round_trip(&req);
    }
    if let Ok(reply) = frame::decode::<Reply>(payload) {
        round_trip(&reply);
    }
}

fuzz_target!(|data: &[u8]| {
    let mut full = Deframer::<MAX_FRAME_BYTES>::new();
    let mut small = Deframer::<16>::new();
    for &byte in data {
        if let Some(Ok(payload)) = full.push(byte) {
            check(payload);
        }
        if let Some(Ok(payload)) = small.push(byte) {
            assert!(payload.len() + 4 <= 16);
            check(payload);
        }
    }
});
