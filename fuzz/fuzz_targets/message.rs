//! Payload bytes from anywhere, decoded directly as a `Request` and as a `Reply`: a message
//! that decodes re-encodes, within the protocol's size bound, to bytes that decode to the same
//! message and re-encode to themselves (the canonical form: the input itself unless it held an
//! overlong varint).
#![no_main]

use firmware_sim::frame;
use firmware_sim::protocol::{Reply, Request, MAX_REPLY_BYTES, MAX_REQUEST_BYTES};
use libfuzzer_sys::fuzz_target;
use serde::{Deserialize, Serialize};

fn round_trip<T>(data: &[u8], max: usize)
where
    T: Serialize + for<'de> Deserialize<'de> + std::fmt::Debug,
{
    let Ok(msg) = frame::decode::<T>(data) else {
        return;
    };
    let bytes = postcard::to_allocvec(&msg).expect("serializable");
    assert!(bytes.len() <= max, "{} > {max}", bytes.len());
    assert!(bytes.len() <= data.len());
    let again: T = frame::decode(&bytes).expect("a re-encoded message decodes");
    // Compared as bytes: a reward may be NaN, which is not equal to itself.
    assert_eq!(
        postcard::to_allocvec(&again).expect("serializable"),
        bytes,
        "{msg:?}"
    );
}

fuzz_target!(|data: &[u8]| {
    round_trip::<Request>(data, MAX_REQUEST_BYTES);
    round_trip::<Reply>(data, MAX_REPLY_BYTES);
});
