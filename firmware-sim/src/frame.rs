//! Frames on the serial link: a `postcard` message, its CRC-32, COBS-encoded, then one `0x00`.
//!
//! On the wire a frame is `COBS(payload ‖ crc32(payload) as 4 little-endian bytes) ‖ 0x00`,
//! where `payload` is the `postcard` encoding of one message. COBS (consistent overhead byte
//! stuffing) removes every zero byte from the encoded part, so `0x00` only ever delimits
//! frames and a receiver resynchronizes at the next delimiter after line noise, a dropped
//! byte or a reset. [`encode`] writes a frame in one pass through `postcard`'s serializer,
//! with no intermediate buffer; a [`Deframer`] receives a byte stream one byte at a time,
//! undoes COBS as the bytes arrive, checks the CRC at the delimiter and hands out the payload,
//! which [`decode`] turns into a message. Nothing here allocates or panics on any input: the
//! `panic-never-link` image (`src/bin/panic_never_link.rs`) links the application's receive →
//! request decode → handling → reply encode, and storage boot, for `thumbv7em-none-eabihf`
//! (release) with no panicking branch.
//!
//! A sender that may have left a partial frame on the line (after a reset, say) can send a
//! lone `0x00` first: the receiver ignores empty frames.
use core::fmt;

use postcard::ser_flavors::Flavor;
use psm_core::{crc32, Crc32};
use serde::{Deserialize, Serialize};

/// Bytes of the CRC-32 that follows the payload inside a frame.
pub const CRC_BYTES: usize = 4;

/// The largest frame, delimiter included, that carries a payload of `payload_len` bytes: the
/// CRC, one COBS code byte per started run of 254 bytes (at least one), and the delimiter.
pub const fn max_frame_len(payload_len: usize) -> usize {
    let stuffed = payload_len + CRC_BYTES;
    stuffed + stuffed / 254 + 1 + 1
}

/// Why a frame could not be written or read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameError {
    /// The output buffer given to [`encode`] cannot hold the frame.
    BufferTooSmall,
    /// More bytes than the [`Deframer`] holds arrived before a delimiter; they were discarded.
    Overflow,
    /// The frame's COBS structure is broken (a run announced more bytes than the frame has).
    Cobs,
    /// The frame is shorter than its CRC or its CRC does not match its payload.
    Crc,
    /// The payload is not a `postcard` encoding of the expected message (or, from [`encode`],
    /// the message cannot be serialized).
    Malformed,
    /// The payload holds a valid message followed by extra bytes.
    TrailingBytes,
}

impl fmt::Display for FrameError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            FrameError::BufferTooSmall => "output buffer too small for the frame",
            FrameError::Overflow => "frame longer than the receive buffer",
            FrameError::Cobs => "broken COBS encoding",
            FrameError::Crc => "CRC mismatch or frame too short",
            FrameError::Malformed => "payload is not a valid message",
            FrameError::TrailingBytes => "trailing bytes after the message",
        })
    }
}

/// A `postcard` output flavor that COBS-encodes into a slice while it checksums the payload;
/// `finalize` appends the CRC (through COBS as well) and the delimiter.
///
/// Its output is byte for byte that of `postcard::ser_flavors::Cobs` (a test checks it), but
/// that flavor writes through `Slice`'s asserting `IndexMut`, which leaves a panicking branch
/// in a bare-metal release build; this one only uses `get_mut`.
struct Framing<'a> {
    out: &'a mut [u8],
    /// Bytes written so far.
    len: usize,
    /// Index of the current run's code byte, written when the run ends.
    code_at: usize,
    /// The current run's code: one more than the nonzero bytes in it so far.
    code: u8,
    crc: Crc32,
}

impl<'a> Framing<'a> {
    fn new(out: &'a mut [u8]) -> Result<Self, FrameError> {
        let mut framing = Framing {
            out,
            len: 0,
            code_at: 0,
            code: 1,
            crc: Crc32::new(),
        };
        framing.put(0)?; // placeholder of the first run's code
        Ok(framing)
    }

    fn put(&mut self, byte: u8) -> Result<(), FrameError> {
        let slot = self
            .out
            .get_mut(self.len)
            .ok_or(FrameError::BufferTooSmall)?;
        *slot = byte;
        self.len += 1;
        Ok(())
    }

    /// Ends the current run: writes its code byte and reserves the next run's.
    fn close_run(&mut self) -> Result<(), FrameError> {
        let slot = self
            .out
            .get_mut(self.code_at)
            .ok_or(FrameError::BufferTooSmall)?;
        *slot = self.code;
        self.code_at = self.len;
        self.code = 1;
        self.put(0)
    }

    /// COBS-encodes one payload byte.
    fn stuff(&mut self, byte: u8) -> Result<(), FrameError> {
        if byte == 0 {
            return self.close_run();
        }
        self.put(byte)?;
        self.code += 1;
        if self.code == 0xFF {
            // A full run of 254 nonzero bytes ends without an implied zero.
            self.close_run()?;
        }
        Ok(())
    }

    fn finish(mut self) -> Result<usize, FrameError> {
        for byte in self.crc.finish().to_le_bytes() {
            self.stuff(byte)?;
        }
        let slot = self
            .out
            .get_mut(self.code_at)
            .ok_or(FrameError::BufferTooSmall)?;
        *slot = self.code;
        self.put(0)?;
        Ok(self.len)
    }
}

impl Flavor for Framing<'_> {
    type Output = usize;

    fn try_push(&mut self, data: u8) -> postcard::Result<()> {
        self.try_extend(&[data])
    }

    fn try_extend(&mut self, data: &[u8]) -> postcard::Result<()> {
        self.crc.update(data);
        for &byte in data {
            self.stuff(byte)
                .map_err(|_| postcard::Error::SerializeBufferFull)?;
        }
        Ok(())
    }

    fn finalize(self) -> postcard::Result<usize> {
        self.finish()
            .map_err(|_| postcard::Error::SerializeBufferFull)
    }
}

/// Writes `msg` as one frame into `out` and returns the number of bytes written (the frame
/// ends with its `0x00` delimiter). On error the contents of `out` are unspecified.
pub fn encode<T: Serialize + ?Sized>(msg: &T, out: &mut [u8]) -> Result<usize, FrameError> {
    let framing = Framing::new(out)?;
    postcard::serialize_with_flavor(msg, framing).map_err(|e| match e {
        postcard::Error::SerializeBufferFull => FrameError::BufferTooSmall,
        _ => FrameError::Malformed,
    })
}

/// Decodes one message from a verified payload (as returned by [`Deframer::push`]), rejecting
/// payloads that hold more than the message.
pub fn decode<'de, T: Deserialize<'de>>(payload: &'de [u8]) -> Result<T, FrameError> {
    let (msg, rest) = postcard::take_from_bytes(payload).map_err(|_| FrameError::Malformed)?;
    if rest.is_empty() {
        Ok(msg)
    } else {
        Err(FrameError::TrailingBytes)
    }
}

/// A streaming frame receiver that accepts frames of at most `N` bytes before the delimiter
/// (`Deframer<{ crate::protocol::MAX_FRAME_BYTES }>` takes every protocol message).
///
/// It holds one frame's decoded bytes and a little state, needs no heap, and recovers at the
/// next delimiter from any input.
pub struct Deframer<const N: usize> {
    buf: [u8; N],
    /// Decoded bytes of the current frame in `buf`.
    len: usize,
    /// Frame bytes received since the last delimiter.
    raw: usize,
    /// Bytes of the current COBS run still to come.
    left: u8,
    /// Whether the current run ends with an implied zero (its code was below `0xFF`); the zero
    /// is written only when another run follows, as the frame's last run implies none.
    zero_due: bool,
    /// Whether the current frame overflowed and is being skipped up to its delimiter.
    skipping: bool,
}

impl<const N: usize> Deframer<N> {
    /// An empty receiver, waiting for the first byte of a frame.
    pub const fn new() -> Self {
        Deframer {
            buf: [0; N],
            len: 0,
            raw: 0,
            left: 0,
            zero_due: false,
            skipping: false,
        }
    }

    /// Forgets any partial frame, as if a delimiter had just arrived.
    pub fn reset(&mut self) {
        self.len = 0;
        self.raw = 0;
        self.left = 0;
        self.zero_due = false;
        self.skipping = false;
    }

    fn store(&mut self, byte: u8) {
        match self.buf.get_mut(self.len) {
            Some(slot) => {
                *slot = byte;
                self.len += 1;
            }
            None => self.skipping = true,
        }
    }

    /// Takes the next byte off the line. Returns `None` while a frame is incomplete (and for
    /// empty frames); at a delimiter, the frame's verified payload (the `postcard` bytes, CRC
    /// removed) or why it was rejected. An overlong frame is reported once, at its delimiter.
    pub fn push(&mut self, byte: u8) -> Option<Result<&[u8], FrameError>> {
        if byte != 0 {
            if !self.skipping {
                self.raw += 1;
                if self.raw > N {
                    self.skipping = true;
                } else if self.left == 0 {
                    // A code byte: the previous run's implied zero (if any) is data after all.
                    if self.zero_due {
                        self.store(0);
                    }
                    self.left = byte - 1;
                    self.zero_due = byte != 0xFF;
                } else {
                    self.store(byte);
                    self.left -= 1;
                }
            }
            return None;
        }
        let (len, raw, left, skipping) = (self.len, self.raw, self.left, self.skipping);
        self.reset();
        if skipping {
            return Some(Err(FrameError::Overflow));
        }
        if raw == 0 {
            return None;
        }
        if left != 0 {
            return Some(Err(FrameError::Cobs));
        }
        let verified = self
            .buf
            .get(..len)
            .and_then(|frame| frame.split_last_chunk::<CRC_BYTES>())
            .filter(|(payload, crc)| crc32(payload) == u32::from_le_bytes(**crc))
            .map(|(payload, _)| payload);
        Some(verified.ok_or(FrameError::Crc))
    }
}

impl<const N: usize> Default for Deframer<N> {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::tests::{all_replies, all_requests};
    use crate::protocol::{Reply, Request, RequestBody, CHUNK_BYTES, MAX_FRAME_BYTES};
    use heapless::Vec as HVec;
    use proptest::prelude::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use std::vec::Vec;

    /// Raw payload bytes, serialized by postcard as they are (a tuple has no length prefix).
    struct Raw<'a>(&'a [u8]);

    impl Serialize for Raw<'_> {
        fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            use serde::ser::SerializeTuple;
            let mut t = s.serialize_tuple(self.0.len())?;
            for b in self.0 {
                t.serialize_element(b)?;
            }
            t.end()
        }
    }

    /// The frame of `payload` as postcard's own COBS flavor writes it (the reference encoder).
    fn postcard_frame(payload: &[u8]) -> Vec<u8> {
        let mut stuffed = payload.to_vec();
        stuffed.extend_from_slice(&crc32(payload).to_le_bytes());
        let mut out = std::vec![0u8; 4096];
        let n = postcard::to_slice_cobs(&Raw(&stuffed), &mut out)
            .unwrap()
            .len();
        out.truncate(n);
        out
    }

    fn frame_of<T: Serialize + ?Sized>(msg: &T) -> Vec<u8> {
        let mut out = std::vec![0u8; 4096];
        let n = encode(msg, &mut out).unwrap();
        out.truncate(n);
        out
    }

    /// Everything a deframer reports for `stream`: payloads (copied) or errors.
    fn receive<const N: usize>(stream: &[u8]) -> Vec<Result<Vec<u8>, FrameError>> {
        let mut rx = Deframer::<N>::new();
        stream
            .iter()
            .filter_map(|&b| rx.push(b).map(|r| r.map(<[u8]>::to_vec)))
            .collect()
    }

    fn all_frames() -> Vec<Vec<u8>> {
        let mut frames: Vec<Vec<u8>> = all_requests().iter().map(frame_of).collect();
        frames.extend(all_replies().iter().map(frame_of));
        frames
    }

    /// The frames of every request and reply variant but the 465-byte full `SetTask` (whose
    /// exhaustive corruption alone would take seconds; the 3-reward `SetTask` stands for it).
    fn corruption_frames() -> Vec<Vec<u8>> {
        let frames = all_frames();
        let longest = frames.iter().map(Vec::len).max().unwrap();
        assert_eq!(longest, MAX_FRAME_BYTES);
        frames.into_iter().filter(|f| f.len() < longest).collect()
    }

    #[test]
    fn cobs_edge_lengths_round_trip() {
        // Runs of nonzero bytes across the 254-byte COBS run limit, zeros at either end,
        // and zero-only payloads.
        let mut cases: Vec<Vec<u8>> = Vec::new();
        for n in [
            0, 1, 2, 249, 250, 251, 253, 254, 255, 256, 507, 508, 509, 1000,
        ] {
            cases.push((0..n).map(|i| (i % 255 + 1) as u8).collect());
            cases.push(std::vec![0; n]);
            let mut z: Vec<u8> = std::vec![0];
            z.extend((0..n).map(|i| (i % 251 + 1) as u8));
            z.push(0);
            cases.push(z);
        }
        for payload in cases {
            let frame = frame_of(&Raw(&payload));
            assert_eq!(frame.last(), Some(&0));
            assert!(!frame[..frame.len() - 1].contains(&0));
            assert!(
                frame.len() <= max_frame_len(payload.len()),
                "{}",
                payload.len()
            );
            assert_eq!(frame, postcard_frame(&payload));
            assert_eq!(receive::<1100>(&frame), std::vec![Ok(payload.clone())]);
        }
    }

    #[test]
    fn frames_among_garbage_yield_exactly_the_valid_frames() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let frames = all_frames();
        let mut stream = Vec::new();
        let mut garbage_runs = 0;
        for frame in &frames {
            stream.extend_from_slice(frame);
            // Garbage (zeros included) closed by a delimiter, as line noise between frames.
            let n = rng.random_range(0..40);
            stream.extend((0..n).map(|_| rng.random::<u8>()));
            stream.push(0);
            garbage_runs += 1;
        }
        // An overlong stretch of noise, and a final frame after it.
        stream.extend(std::iter::repeat_n(0x55, 2 * MAX_FRAME_BYTES));
        stream.push(0);
        stream.extend_from_slice(&frames[0]);
        let got = receive::<MAX_FRAME_BYTES>(&stream);
        let ok: Vec<Vec<u8>> = got.iter().filter_map(|r| r.clone().ok()).collect();
        let mut want: Vec<Vec<u8>> = frames
            .iter()
            .map(|f| receive::<MAX_FRAME_BYTES>(f)[0].clone().unwrap())
            .collect();
        want.push(want[0].clone());
        assert_eq!(ok, want);
        let errors = got.len() - ok.len();
        assert!(errors <= garbage_runs * 40 + 1 && errors > 0);
        assert_eq!(
            got.iter()
                .filter(|r| **r == Err(FrameError::Overflow))
                .count(),
            1
        );
    }

    #[test]
    fn overlong_frames_are_reported_once_and_the_next_frame_survives() {
        let frame = frame_of(&Raw(&[7; 20]));
        assert_eq!(frame.len(), 26);
        // Exactly 25 bytes before the delimiter fit a `Deframer<25>`; a `Deframer<24>` skips them.
        assert_eq!(receive::<25>(&frame), std::vec![Ok(std::vec![7; 20])]);
        let mut stream = frame.clone();
        stream.extend_from_slice(&frame_of(&Raw(&[9; 3])));
        assert_eq!(
            receive::<24>(&stream),
            std::vec![Err(FrameError::Overflow), Ok(std::vec![9; 3])]
        );
        // A receiver with no room reports every nonempty frame as overlong and never panics.
        assert_eq!(
            receive::<0>(&stream),
            std::vec![Err(FrameError::Overflow); 2]
        );
    }

    #[test]
    fn empty_frames_are_ignored_and_short_ones_rejected() {
        let frame = frame_of(&Raw(b"hi"));
        let mut stream = std::vec![0, 0, 0];
        stream.extend_from_slice(&frame);
        stream.extend_from_slice(&[0, 0]);
        assert_eq!(receive::<64>(&stream), std::vec![Ok(b"hi".to_vec())]);
        // Frames too short to hold a CRC, and a run that announces more bytes than it has.
        assert_eq!(
            receive::<64>(&[0x01, 0, 0x03, 1, 2, 0]),
            std::vec![Err(FrameError::Crc); 2]
        );
        assert_eq!(
            receive::<64>(&[0x05, 1, 2, 0]),
            std::vec![Err(FrameError::Cobs)]
        );
    }

    #[test]
    fn encode_reports_every_short_buffer() {
        for frame in all_frames() {
            let msg_len = frame.len();
            let payload = receive::<MAX_FRAME_BYTES>(&frame)[0].clone().unwrap();
            for cap in 0..msg_len {
                let mut out = std::vec![0u8; cap];
                assert_eq!(
                    encode(&Raw(&payload), &mut out),
                    Err(FrameError::BufferTooSmall),
                    "{cap}"
                );
            }
            let mut out = std::vec![0u8; msg_len];
            assert_eq!(encode(&Raw(&payload), &mut out), Ok(msg_len));
            assert_eq!(out, frame);
        }
    }

    #[test]
    fn errors_display_as_plain_words() {
        use FrameError::*;
        for e in [
            BufferTooSmall,
            Overflow,
            Cobs,
            Crc,
            Malformed,
            TrailingBytes,
        ] {
            let text = std::format!("{e}");
            assert!(!text.is_empty() && text.is_ascii(), "{e:?}");
        }
    }

    #[test]
    fn decode_rejects_trailing_bytes() {
        let req = &all_requests()[2];
        let mut payload = receive::<MAX_FRAME_BYTES>(&frame_of(req))[0]
            .clone()
            .unwrap();
        assert_eq!(decode::<Request>(&payload).as_ref(), Ok(req));
        payload.push(0);
        assert_eq!(decode::<Request>(&payload), Err(FrameError::TrailingBytes));
        assert_eq!(decode::<Request>(&[]), Err(FrameError::Malformed));
    }

    /// Feeds one corrupted frame (plus a delimiter, in case the corruption hit the frame's
    /// own) to a fresh deframer; asserts that something was rejected and nothing decodes.
    /// Returns whether any piece got past the CRC.
    fn assert_rejected(stream: &[u8]) -> bool {
        let mut rx = Deframer::<MAX_FRAME_BYTES>::new();
        let (mut errors, mut past_crc) = (0, false);
        for &b in stream.iter().chain(&[0]) {
            match rx.push(b) {
                Some(Err(_)) => errors += 1,
                Some(Ok(payload)) => {
                    past_crc = true;
                    assert!(decode::<Request>(payload).is_err(), "{stream:?}");
                    assert!(decode::<Reply>(payload).is_err(), "{stream:?}");
                }
                None => {}
            }
        }
        assert!(errors > 0 || past_crc, "{stream:?}");
        past_crc
    }

    #[test]
    fn every_single_byte_corruption_is_rejected() {
        let (mut cases, mut past_crc) = (0, 0);
        for frame in corruption_frames() {
            let mut bad = frame.clone();
            for i in 0..frame.len() {
                for v in 0..=255u8 {
                    if v == frame[i] {
                        continue;
                    }
                    bad[i] = v;
                    past_crc += usize::from(assert_rejected(&bad));
                    cases += 1;
                }
                bad[i] = frame[i];
            }
        }
        std::eprintln!("single-byte corruptions: {cases}, past the CRC: {past_crc}");
        assert_eq!(past_crc, 0, "of {cases}");
        assert!(cases > 100_000, "{cases}");
    }

    #[test]
    fn every_single_bit_flip_is_rejected() {
        let mut cases = 0;
        for frame in all_frames() {
            let mut bad = frame.clone();
            for i in 0..frame.len() {
                for bit in 0..8 {
                    bad[i] ^= 1 << bit;
                    assert!(!assert_rejected(&bad));
                    bad[i] ^= 1 << bit;
                    cases += 1;
                }
            }
        }
        std::eprintln!("single-bit flips: {cases}");
        assert!(cases > 7_000, "{cases}");
    }

    /// A random request with sequence number `seq`.
    fn random_request(rng: &mut ChaCha8Rng, seq: u16) -> Request {
        let body = match rng.random_range(0..5) {
            0 => {
                let n = rng.random_range(0..=16);
                let mut rewards = HVec::new();
                for _ in 0..n {
                    let r = rng.random_range(-1.0e3f32..1.0e3);
                    rewards.push((rng.random(), r)).unwrap();
                }
                RequestBody::SetTask {
                    task_id: rng.random(),
                    rewards,
                }
            }
            1 => RequestBody::BeginUpload {
                basis_id: rng.random(),
                len: rng.random(),
                crc: rng.random(),
            },
            2 => {
                let n = rng.random_range(0..=CHUNK_BYTES);
                // Artifact bytes are mostly small numbers and zeros; keep plenty of both.
                let data = (0..n)
                    .map(|_| rng.random::<u8>() & 0x83)
                    .collect::<Vec<_>>();
                RequestBody::Chunk {
                    offset: rng.random(),
                    data: HVec::from_slice(&data).unwrap(),
                }
            }
            3 => RequestBody::Commit,
            _ => RequestBody::Status,
        };
        Request { seq, body }
    }

    /// Figures of one noisy-link run.
    #[derive(Debug, Default)]
    struct LinkRun {
        sent: usize,
        corrupted: usize,
        /// Intact frames lost because the previous frame's delimiter was corrupted.
        merged: usize,
        delivered: usize,
        rejected: usize,
        past_crc_malformed: usize,
        wrongly_accepted: usize,
    }

    /// Sends `frames` random requests through a link that replaces each byte, with
    /// probability `rate`, by a different one; checks that exactly the intact frames arrive
    /// (less those whose predecessor's delimiter was hit) and none arrives changed.
    fn noisy_link(seed: u64, frames: usize, rate: f64) -> LinkRun {
        assert!(frames <= usize::from(u16::MAX) + 1);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let sent: Vec<Request> = (0..frames)
            .map(|i| random_request(&mut rng, i as u16))
            .collect();
        let mut stream = Vec::new();
        let mut corrupted = std::vec![false; frames];
        let mut delimiter_hit = std::vec![false; frames];
        for (i, req) in sent.iter().enumerate() {
            let mut frame = frame_of(req);
            let last = frame.len() - 1;
            for (j, b) in frame.iter_mut().enumerate() {
                if rng.random_bool(rate) {
                    *b ^= rng.random_range(1..=255u8);
                    corrupted[i] = true;
                    delimiter_hit[i] |= j == last;
                }
            }
            stream.extend_from_slice(&frame);
        }
        let mut run = LinkRun {
            sent: frames,
            corrupted: corrupted.iter().filter(|&&c| c).count(),
            ..LinkRun::default()
        };
        let mut got = std::vec![false; frames];
        let mut rx = Deframer::<MAX_FRAME_BYTES>::new();
        for &b in &stream {
            match rx.push(b) {
                None => {}
                Some(Err(_)) => run.rejected += 1,
                Some(Ok(payload)) => match decode::<Request>(payload) {
                    Err(_) => run.past_crc_malformed += 1,
                    Ok(req) => {
                        let i = usize::from(req.seq);
                        if i < frames && sent[i] == req && !corrupted[i] && !got[i] {
                            got[i] = true;
                            run.delivered += 1;
                        } else {
                            run.wrongly_accepted += 1;
                        }
                    }
                },
            }
        }
        for i in 0..frames {
            let expected = !corrupted[i] && (i == 0 || !delimiter_hit[i - 1]);
            run.merged += usize::from(!corrupted[i] && !expected);
            assert_eq!(got[i], expected, "frame {i} of seed {seed}");
        }
        assert_eq!(run.wrongly_accepted, 0, "{run:?}");
        assert_eq!(run.past_crc_malformed, 0, "{run:?}");
        assert_eq!(run.delivered, frames - run.corrupted - run.merged);
        run
    }

    #[test]
    fn random_corruption_never_delivers_a_wrong_message() {
        let run = noisy_link(2025, 20_000, 0.01);
        std::eprintln!("noisy link, 1% byte corruption: {run:?}");
        assert_eq!(run.sent, 20_000);
        assert!(run.corrupted > 2_000 && run.rejected >= run.corrupted / 2);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(16))]

        #[test]
        fn noisy_links_of_any_seed_deliver_only_what_was_sent(seed in any::<u64>()) {
            noisy_link(seed, 1_000, 0.01);
        }
    }

    proptest! {
        #[test]
        fn arbitrary_streams_never_panic(
            stream in proptest::collection::vec(
                prop_oneof![3 => Just(0u8), 1 => Just(0xFFu8), 6 => any::<u8>()],
                0..1500,
            )
        ) {
            let mut small = Deframer::<16>::new();
            let mut full = Deframer::<MAX_FRAME_BYTES>::new();
            for &b in &stream {
                if let Some(Ok(payload)) = small.push(b) {
                    let _ = decode::<Request>(payload);
                    let _ = decode::<Reply>(payload);
                }
                if let Some(Ok(payload)) = full.push(b) {
                    let _ = decode::<Request>(payload);
                    let _ = decode::<Reply>(payload);
                }
            }
        }

        #[test]
        fn arbitrary_payloads_never_panic_the_decoder(
            payload in proptest::collection::vec(any::<u8>(), 0..600)
        ) {
            let _ = decode::<Request>(&payload);
            let _ = decode::<Reply>(&payload);
        }

        #[test]
        fn arbitrary_payloads_survive_the_link(
            payload in proptest::collection::vec(
                prop_oneof![1 => Just(0u8), 4 => any::<u8>()],
                0..1000,
            )
        ) {
            let frame = frame_of(&Raw(&payload));
            prop_assert!(frame.len() <= max_frame_len(payload.len()));
            prop_assert_eq!(&frame, &postcard_frame(&payload));
            prop_assert_eq!(receive::<1100>(&frame), std::vec![Ok(payload)]);
        }
    }

    /// What a receiver of `N` bytes must report for `stream`, by the COBS specification read
    /// directly: per delimited frame, nothing when empty, `Overflow` beyond `N` bytes, else
    /// [`reference_frame`]'s verdict. Bytes after the last delimiter are an unfinished frame.
    fn reference_receive<const N: usize>(stream: &[u8]) -> Vec<Result<Vec<u8>, FrameError>> {
        let mut out = Vec::new();
        let mut frame = Vec::new();
        for &byte in stream {
            if byte != 0 {
                frame.push(byte);
                continue;
            }
            let frame = std::mem::take(&mut frame);
            if frame.is_empty() {
                continue;
            }
            if frame.len() > N {
                out.push(Err(FrameError::Overflow));
                continue;
            }
            out.push(reference_frame(&frame));
        }
        out
    }

    /// One delimited frame of at most the receiver's size, decoded by the COBS specification:
    /// `Cobs` when a run announces more bytes than the frame has, `Crc` when the decoded bytes
    /// are shorter than a CRC or fail it, else the payload.
    fn reference_frame(frame: &[u8]) -> Result<Vec<u8>, FrameError> {
        let (mut decoded, mut at) = (Vec::new(), 0);
        while at < frame.len() {
            let code = usize::from(frame[at]);
            let run = frame.get(at + 1..at + code).ok_or(FrameError::Cobs)?;
            decoded.extend_from_slice(run);
            at += code;
            if code < 0xFF && at < frame.len() {
                decoded.push(0);
            }
        }
        let (payload, crc) = decoded
            .split_last_chunk::<CRC_BYTES>()
            .ok_or(FrameError::Crc)?;
        if crc32(payload) == u32::from_le_bytes(*crc) {
            Ok(payload.to_vec())
        } else {
            Err(FrameError::Crc)
        }
    }

    /// Positions of the COBS code bytes of one frame (delimiter excluded).
    fn code_positions(frame: &[u8]) -> Vec<usize> {
        let mut at = 0;
        let mut positions = Vec::new();
        while at < frame.len() && frame[at] != 0 {
            positions.push(at);
            at += usize::from(frame[at]);
        }
        positions
    }

    /// One change to a frame's COBS structure.
    #[derive(Clone, Copy, Debug)]
    enum CobsMutation {
        /// A code byte replaced by another nonzero value.
        Code { which: usize, value: u8 },
        /// The frame cut short before its delimiter (which then follows at once).
        Cut { at: usize },
        /// A delimiter inserted into the frame.
        Split { at: usize },
        /// A byte removed.
        Drop { at: usize },
        /// The frame's bytes repeated before its delimiter (an overlong frame, or a run past
        /// its announced end).
        Repeat { times: usize },
    }

    fn arb_cobs_mutation() -> impl Strategy<Value = CobsMutation> {
        prop_oneof![
            3 => (any::<usize>(), 1u8..=255).prop_map(|(which, value)| CobsMutation::Code { which, value }),
            2 => any::<usize>().prop_map(|at| CobsMutation::Cut { at }),
            1 => any::<usize>().prop_map(|at| CobsMutation::Split { at }),
            1 => any::<usize>().prop_map(|at| CobsMutation::Drop { at }),
            1 => (1usize..4).prop_map(|times| CobsMutation::Repeat { times }),
        ]
    }

    impl CobsMutation {
        fn apply(self, frame: &mut Vec<u8>) {
            let body = frame.len() - 1;
            if body == 0 {
                return;
            }
            match self {
                CobsMutation::Code { which, value } => {
                    let codes = code_positions(frame);
                    if !codes.is_empty() {
                        frame[codes[which % codes.len()]] = value;
                    }
                }
                CobsMutation::Cut { at } => {
                    frame.truncate(at % body);
                    frame.push(0);
                }
                CobsMutation::Split { at } => frame.insert(at % body, 0),
                CobsMutation::Drop { at } => drop(frame.remove(at % body)),
                CobsMutation::Repeat { times } => {
                    let copy = frame[..body].to_vec();
                    for _ in 0..times {
                        frame.splice(body..body, copy.iter().copied());
                    }
                }
            }
        }
    }

    /// What a frame's receipt amounted to, for counts.
    fn outcome(result: &Result<Vec<u8>, FrameError>) -> &'static str {
        match result {
            Ok(_) => "ok",
            Err(FrameError::Overflow) => "overflow",
            Err(FrameError::Cobs) => "cobs",
            Err(FrameError::Crc) => "crc",
            Err(_) => "other",
        }
    }

    /// Frames of every message with their COBS structure changed, sent back to back: the
    /// deframer reports exactly what the COBS specification says, frame by frame, and the
    /// structural errors (`Cobs`, `Overflow`) occur, not only CRC failures.
    #[test]
    fn cobs_mutations_are_received_as_the_specification_says() {
        use proptest::strategy::ValueTree;
        use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
        let mut runner = TestRunner::new_with_rng(
            Config::default(),
            TestRng::from_seed(RngAlgorithm::ChaCha, &[6; 32]),
        );
        let frames = all_frames();
        let mutations = proptest::collection::vec(arb_cobs_mutation(), 1..3);
        let mut counts = std::collections::BTreeMap::new();
        for round in 0..300 {
            let mut stream = Vec::new();
            for frame in &frames {
                let mut frame = frame.clone();
                if round % 4 != 0 {
                    for m in mutations.new_tree(&mut runner).unwrap().current() {
                        m.apply(&mut frame);
                    }
                }
                stream.extend_from_slice(&frame);
            }
            let got = receive::<MAX_FRAME_BYTES>(&stream);
            assert_eq!(
                got,
                reference_receive::<MAX_FRAME_BYTES>(&stream),
                "round {round}"
            );
            for result in &got {
                *counts.entry(outcome(result)).or_insert(0) += 1;
            }
        }
        std::eprintln!("COBS-mutated frames by outcome: {counts:?}");
        for kind in ["ok", "crc", "cobs", "overflow"] {
            assert!(
                counts.get(kind).copied().unwrap_or(0) >= 50,
                "{kind}: {counts:?}"
            );
        }
    }

    proptest! {
        /// A message's payload mutated by structure (a varint, a tag, a length, cut short or
        /// extended) and framed again, CRC and COBS recomputed: the link delivers exactly the
        /// mutated payload, and decoding it gives exactly what the protocol grammar says.
        #[test]
        fn mutated_payloads_with_a_fresh_crc_reach_the_decoder(
            index in 0usize..24,
            mutations in proptest::collection::vec(crate::protocol::tests::arb_mutation(), 1..4),
        ) {
            use crate::protocol::tests::{check_payload, mutate};
            let (requests, replies) = (all_requests(), all_replies());
            let payload = match requests.get(index) {
                Some(req) => mutate(req, true, &mutations),
                None => mutate(&replies[(index - requests.len()) % replies.len()], false, &mutations),
            };
            let frame = frame_of(&Raw(&payload));
            let expected = if frame.len() - 1 > MAX_FRAME_BYTES {
                Err(FrameError::Overflow)
            } else {
                Ok(payload.clone())
            };
            prop_assert_eq!(receive::<MAX_FRAME_BYTES>(&frame), std::vec![expected]);
            check_payload(&payload);
        }

        /// Random COBS structure changes on random frames, as the seeded test above.
        #[test]
        fn cobs_mutations_of_any_frame_match_the_specification(
            index in 0usize..24,
            mutations in proptest::collection::vec(arb_cobs_mutation(), 1..4),
        ) {
            let frames = all_frames();
            let mut frame = frames[index % frames.len()].clone();
            for m in mutations {
                m.apply(&mut frame);
            }
            prop_assert_eq!(receive::<64>(&frame), reference_receive::<64>(&frame));
            prop_assert_eq!(
                receive::<MAX_FRAME_BYTES>(&frame),
                reference_receive::<MAX_FRAME_BYTES>(&frame)
            );
        }
    }
}
