//! The messages of the serial link: host → device [`Request`]s and device → host [`Reply`]s.
//!
//! Every message is an owned, fixed-capacity `postcard` value (no heap) and travels in one
//! [`crate::frame`] (COBS, CRC-32, `0x00` delimiter). The host numbers its requests with `seq`
//! and retransmits a request, with the same `seq`, when no reply arrives; the device answers
//! every frame it receives with exactly one reply carrying that `seq` (or `None` when the frame
//! could not be read at all). A basis upload is `BeginUpload`, then `Chunk`s at consecutive
//! offsets, then `Commit`, which verifies the artifact before it is used.
//!
//! The worst-case encoded sizes are fixed at compile time: [`MAX_REQUEST_BYTES`],
//! [`MAX_REPLY_BYTES`] and [`MAX_FRAME_BYTES`], the receive buffer a [`crate::frame::Deframer`]
//! needs on either side.
//!
//! Decoding a request and encoding a reply are on the device's untrusted-input path, which the
//! `panic-never-link` image proves free of panicking branches. Two pieces of the derived serde
//! code would leave one there, so they are written out here with the same bytes on the wire:
//! [`RequestBody`]'s `Deserialize` (the derived one formats an unknown variant index through
//! `serde`'s `Unexpected`, whose float formatting has panicking branches, and reads each
//! reward's `f32` through postcard's fixed-width copy), and the replies' integers, which this
//! module writes as postcard's varints itself (postcard's encoder keeps a bounds check at
//! `opt-level = "s"`).
use core::fmt;

use heapless::Vec as HVec;
use psm_core::MAX_SPARSE_REWARDS;
use serde::de::{EnumAccess, Error as _, SeqAccess, VariantAccess, Visitor};
use serde::ser::SerializeTuple;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::frame::{max_frame_len, FrameError};

/// Basis bytes carried by one upload [`RequestBody::Chunk`] at most.
pub const CHUNK_BYTES: usize = 128;

/// A host → device message: the host's sequence number and what it asks for.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct Request {
    /// The host's sequence number; a retransmission reuses it, so the device can recognize it.
    pub seq: u16,
    /// What the host asks for.
    pub body: RequestBody,
}

/// What a [`Request`] asks the device to do.
// No heap to box into: a request is decoded into one fixed slot (about 530 bytes) at a time.
#[allow(clippy::large_enum_variant)]
#[derive(Serialize, Clone, Debug, PartialEq)]
pub enum RequestBody {
    /// Replace the current task with a sparse reward over cells and start solving it.
    SetTask {
        /// The host's name for the task, reported back in [`DeviceStatus::task_id`].
        task_id: u32,
        /// `(cell index, reward)` pairs; cells not listed have reward 0.
        rewards: HVec<(u16, f32), MAX_SPARSE_REWARDS>,
    },
    /// Start uploading a new basis artifact of `len` bytes into the spare flash slot.
    BeginUpload {
        /// The host's name for the basis, reported back in [`DeviceStatus::basis_id`].
        basis_id: u32,
        /// Length of the whole artifact in bytes.
        len: u32,
        /// CRC-32 ([`psm_core::crc32`]) of the whole artifact's bytes.
        crc: u32,
    },
    /// The artifact bytes starting at `offset`; chunks must arrive in order, without gaps.
    Chunk {
        /// Byte offset of `data` within the artifact.
        offset: u32,
        /// At most [`CHUNK_BYTES`] artifact bytes.
        data: HVec<u8, CHUNK_BYTES>,
    },
    /// Finish the upload: verify the received artifact and switch to it if it is valid.
    Commit,
    /// Report the device's state without changing it.
    Status,
}

/// A device → host message: the sequence number it answers and the outcome.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct Reply {
    /// The `seq` of the request answered, or `None` when the request could not be read at all.
    #[serde(serialize_with = "varint_option")]
    pub seq: Option<u16>,
    /// The outcome.
    pub body: ReplyBody,
}

/// The outcome of a [`Request`].
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub enum ReplyBody {
    /// The request was carried out (or had already been, for a retransmission).
    Ack,
    /// The request was refused, for the given reason; the device state is unchanged.
    Nack(NackReason),
    /// The answer to [`RequestBody::Status`].
    Status(DeviceStatus),
}

/// Why the device refused a request.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq)]
pub enum NackReason {
    /// The frame failed its COBS decoding or CRC check, or overflowed the receive buffer.
    Corrupt,
    /// The frame was intact but did not hold a valid request.
    Malformed,
    /// The task's reward failed validation (cell out of range, non-finite or too large, empty).
    BadTask,
    /// A `Chunk` or `Commit` arrived with no upload in progress.
    NoUpload,
    /// A `Chunk` did not start where the previous one ended.
    OutOfOrder {
        /// The offset the device expects next.
        #[serde(serialize_with = "varint")]
        expected: u32,
    },
    /// The artifact does not fit the flash slot, or a chunk runs past the announced length.
    TooLarge,
    /// The uploaded artifact's CRC or decoding check failed at `Commit`.
    VerifyFailed,
    /// The uploaded artifact's dimensions do not match what the device was built for.
    WrongDimension,
    /// A flash erase or write failed.
    Flash,
    /// The device cannot take the request now (for example, an erase is still running); retry.
    Busy,
    /// A task arrived while the device has no valid basis to solve it on.
    NoBasis,
}

impl From<FrameError> for NackReason {
    /// A frame that failed COBS, CRC or length checks is `Corrupt`; one that was intact but did
    /// not decode to a message is `Malformed`.
    fn from(e: FrameError) -> Self {
        match e {
            FrameError::Malformed | FrameError::TrailingBytes => NackReason::Malformed,
            FrameError::BufferTooSmall
            | FrameError::Overflow
            | FrameError::Cobs
            | FrameError::Crc => NackReason::Corrupt,
        }
    }
}

/// The device's state as reported to the host.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct DeviceStatus {
    /// The id of the basis in use, or `None` when the device has no valid basis.
    #[serde(serialize_with = "varint_option")]
    pub basis_id: Option<u32>,
    /// The id of the current task, or `None` when no task has been set.
    #[serde(serialize_with = "varint_option")]
    pub task_id: Option<u32>,
    /// Where the solve of the current task stands.
    pub solve: SolveState,
    /// The next offset an upload in progress expects, or `None` when no upload is in progress.
    #[serde(serialize_with = "varint_option")]
    pub upload_offset: Option<u32>,
    /// Control ticks run since boot (wrapping).
    #[serde(serialize_with = "varint")]
    pub ticks: u32,
    /// The cell the sensor reported at the last tick, or `None` before the first tick or when
    /// the reading was unusable.
    #[serde(serialize_with = "cell_option")]
    pub cell: Option<(u16, u16)>,
    /// The action applied at the last tick (stay, up, down, left, right as 0 to 4), or `None`
    /// before the first tick.
    pub action: Option<u8>,
}

/// Where the solve of the current task stands.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq)]
pub enum SolveState {
    /// No task is being solved.
    Idle,
    /// The current task is being solved.
    Solving {
        /// Solver passes run so far.
        #[serde(serialize_with = "varint")]
        passes: u32,
    },
    /// The current task's solution is in use.
    Solved {
        /// Solver passes the solve took.
        #[serde(serialize_with = "varint")]
        passes: u32,
        /// Whether the solver met its tolerance (rather than stopping at its pass limit).
        converged: bool,
    },
}

impl<'de> Deserialize<'de> for RequestBody {
    /// Reads postcard's encoding of the derived `Serialize`: a varint variant index, then the
    /// variant's fields in order (each reward's `f32` as its four little-endian bytes).
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        const VARIANTS: &[&str] = &["SetTask", "BeginUpload", "Chunk", "Commit", "Status"];
        deserializer.deserialize_enum("RequestBody", VARIANTS, BodyVisitor)
    }
}

/// Reads a [`RequestBody`]'s variant index and dispatches on it.
struct BodyVisitor;

impl<'de> Visitor<'de> for BodyVisitor {
    type Value = RequestBody;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a request body")
    }

    fn visit_enum<A: EnumAccess<'de>>(self, data: A) -> Result<RequestBody, A::Error> {
        let (index, variant) = data.variant::<u32>()?;
        match index {
            0 => variant.struct_variant(&["task_id", "rewards"], FieldsVisitor(index)),
            1 => variant.struct_variant(&["basis_id", "len", "crc"], FieldsVisitor(index)),
            2 => variant.struct_variant(&["offset", "data"], FieldsVisitor(index)),
            3 => variant.unit_variant().map(|()| RequestBody::Commit),
            4 => variant.unit_variant().map(|()| RequestBody::Status),
            _ => Err(A::Error::custom("unknown request variant")),
        }
    }
}

/// Reads the fields of the struct variant with index 0 (`SetTask`), 1 (`BeginUpload`) or
/// 2 (`Chunk`).
struct FieldsVisitor(u32);

/// The next field of a struct variant; a missing one is an error.
fn field<'de, A: SeqAccess<'de>, T: Deserialize<'de>>(seq: &mut A) -> Result<T, A::Error> {
    seq.next_element()?
        .ok_or_else(|| A::Error::custom("missing field"))
}

impl<'de> Visitor<'de> for FieldsVisitor {
    type Value = RequestBody;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("the fields of a request body")
    }

    // Struct literals evaluate their fields in the order written: the order on the wire.
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<RequestBody, A::Error> {
        match self.0 {
            0 => Ok(RequestBody::SetTask {
                task_id: field(&mut seq)?,
                rewards: field::<_, Rewards>(&mut seq)?.0,
            }),
            1 => Ok(RequestBody::BeginUpload {
                basis_id: field(&mut seq)?,
                len: field(&mut seq)?,
                crc: field(&mut seq)?,
            }),
            _ => Ok(RequestBody::Chunk {
                offset: field(&mut seq)?,
                data: field(&mut seq)?,
            }),
        }
    }
}

/// A `SetTask` reward list as postcard encodes `HVec<(u16, f32), _>`: a length, then per
/// entry the cell's varint and the reward's four little-endian bytes.
struct Rewards(HVec<(u16, f32), MAX_SPARSE_REWARDS>);

impl<'de> Deserialize<'de> for Rewards {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        deserializer.deserialize_seq(RewardsVisitor)
    }
}

/// Reads a [`Rewards`] list, refusing one entry more than it holds.
struct RewardsVisitor;

impl<'de> Visitor<'de> for RewardsVisitor {
    type Value = Rewards;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a reward list")
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Rewards, A::Error> {
        let mut list = HVec::new();
        while let Some((cell, bytes)) = seq.next_element::<(u16, [u8; 4])>()? {
            list.push((cell, f32::from_le_bytes(bytes)))
                .map_err(|_| A::Error::custom("too many rewards"))?;
        }
        Ok(Rewards(list))
    }
}

/// An unsigned integer written as postcard writes it, a LEB128 varint (7 bits a byte, low
/// bits first), but as a tuple of its bytes, which postcard copies as they are.
struct Varint(u32);

impl Serialize for Varint {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let mut bytes = [0u8; U32];
        let mut len = 0;
        let mut rest = self.0;
        for byte in bytes.iter_mut() {
            len += 1;
            // Truncation intended: the low 7 bits.
            *byte = (rest & 0x7F) as u8;
            rest >>= 7;
            if rest == 0 {
                break;
            }
            *byte |= 0x80;
        }
        let mut tuple = serializer.serialize_tuple(len)?;
        for byte in bytes.iter().take(len) {
            tuple.serialize_element(byte)?;
        }
        tuple.end()
    }
}

/// Writes an integer field through [`Varint`].
fn varint<T: Copy + Into<u32>, S: Serializer>(value: &T, serializer: S) -> Result<S::Ok, S::Error> {
    Varint((*value).into()).serialize(serializer)
}

/// Writes an optional integer field through [`Varint`].
fn varint_option<T: Copy + Into<u32>, S: Serializer>(
    value: &Option<T>,
    serializer: S,
) -> Result<S::Ok, S::Error> {
    match value {
        Some(v) => serializer.serialize_some(&Varint((*v).into())),
        None => serializer.serialize_none(),
    }
}

/// Writes an optional `(row, col)` cell through [`Varint`].
fn cell_option<S: Serializer>(
    value: &Option<(u16, u16)>,
    serializer: S,
) -> Result<S::Ok, S::Error> {
    match value {
        Some((row, col)) => {
            serializer.serialize_some(&(Varint((*row).into()), Varint((*col).into())))
        }
        None => serializer.serialize_none(),
    }
}

// Worst-case postcard sizes: unsigned integers are LEB128 varints (7 bits a byte), an enum
// variant index and a sequence length are varints, `f32` is 4 bytes, `bool` and the `Option`
// tag are 1 byte.
const fn varint_max(bits: usize) -> usize {
    bits.div_ceil(7)
}
const U16: usize = varint_max(16);
const U32: usize = varint_max(32);
const U8: usize = 1;
const F32: usize = 4;
const BOOL: usize = 1;
const TAG: usize = 1; // variant indices and `Option` tags, all < 128
const fn seq_len(n: usize) -> usize {
    // A length is a `usize` varint; the count of 7-bit groups needed for `n` (at least one).
    let mut bytes = 1;
    let mut rest = n >> 7;
    while rest != 0 {
        bytes += 1;
        rest >>= 7;
    }
    bytes
}
const fn max(a: usize, b: usize) -> usize {
    if a > b {
        a
    } else {
        b
    }
}

const SET_TASK: usize = TAG + U32 + seq_len(MAX_SPARSE_REWARDS) + MAX_SPARSE_REWARDS * (U16 + F32);
const BEGIN_UPLOAD: usize = TAG + 3 * U32;
const CHUNK: usize = TAG + U32 + seq_len(CHUNK_BYTES) + CHUNK_BYTES;

/// The largest postcard encoding of a [`Request`] (a `SetTask` with a full reward list).
pub const MAX_REQUEST_BYTES: usize = U16 + max(SET_TASK, max(BEGIN_UPLOAD, CHUNK));

const NACK: usize = TAG + TAG + U32; // `Nack(OutOfOrder { expected })`
                                     // `Status(..Solved..)` with every option set.
const STATUS: usize = TAG + (TAG + U32) * 3 + TAG + U32 + BOOL + U32 + TAG + 2 * U16 + TAG + U8;

/// The largest postcard encoding of a [`Reply`] (a full `Status`).
pub const MAX_REPLY_BYTES: usize = TAG + U16 + max(NACK, STATUS);

/// An upper bound of any encoded frame of a [`Request`] or [`Reply`]: payload, CRC, COBS
/// overhead and delimiter. A [`crate::frame::Deframer`] of this size receives every message.
pub const MAX_FRAME_BYTES: usize = max_frame_len(max(MAX_REQUEST_BYTES, MAX_REPLY_BYTES));

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::frame::{decode, encode, Deframer};

    fn full_set_task() -> Request {
        let mut rewards = HVec::new();
        for i in 0..MAX_SPARSE_REWARDS {
            // Rewards whose bytes are all nonzero, so COBS adds its worst-case overhead.
            let r = f32::from_bits(0x3F11_1111 + i as u32);
            rewards.push((u16::MAX - i as u16, r)).unwrap();
        }
        Request {
            seq: u16::MAX,
            body: RequestBody::SetTask {
                task_id: u32::MAX,
                rewards,
            },
        }
    }

    fn full_chunk() -> Request {
        Request {
            seq: u16::MAX,
            body: RequestBody::Chunk {
                offset: u32::MAX,
                data: HVec::from_slice(&[0xA5; CHUNK_BYTES]).unwrap(),
            },
        }
    }

    fn full_status() -> Reply {
        Reply {
            seq: Some(u16::MAX),
            body: ReplyBody::Status(DeviceStatus {
                basis_id: Some(u32::MAX),
                task_id: Some(u32::MAX),
                solve: SolveState::Solved {
                    passes: u32::MAX,
                    converged: true,
                },
                upload_offset: Some(u32::MAX),
                ticks: u32::MAX,
                cell: Some((u16::MAX, u16::MAX)),
                action: Some(u8::MAX),
            }),
        }
    }

    /// One of every request variant.
    pub(crate) fn all_requests() -> [Request; 7] {
        [
            Request {
                seq: 0,
                body: RequestBody::SetTask {
                    task_id: 7,
                    rewards: HVec::from_slice(&[(3, 1.0), (40, 0.5), (17, -1.0)]).unwrap(),
                },
            },
            full_set_task(),
            Request {
                seq: 1,
                body: RequestBody::BeginUpload {
                    basis_id: 0xB0A5,
                    len: 70_000,
                    crc: 0xDEAD_BEEF,
                },
            },
            Request {
                seq: 2,
                body: RequestBody::Chunk {
                    offset: 256,
                    data: HVec::from_slice(&[0, 1, 2, 0, 0, 255]).unwrap(),
                },
            },
            full_chunk(),
            Request {
                seq: 3,
                body: RequestBody::Commit,
            },
            Request {
                seq: 300,
                body: RequestBody::Status,
            },
        ]
    }

    /// One of every reply variant (every `NackReason`, every `SolveState`).
    pub(crate) fn all_replies() -> [Reply; 17] {
        use NackReason::*;
        let nack = |seq, reason| Reply {
            seq,
            body: ReplyBody::Nack(reason),
        };
        let status = |solve, basis_id, upload_offset| Reply {
            seq: Some(9),
            body: ReplyBody::Status(DeviceStatus {
                basis_id,
                task_id: Some(7),
                solve,
                upload_offset,
                ticks: 3,
                cell: Some((2, 5)),
                action: Some(4),
            }),
        };
        [
            Reply {
                seq: Some(0),
                body: ReplyBody::Ack,
            },
            nack(None, Corrupt),
            nack(Some(1), Malformed),
            nack(Some(2), BadTask),
            nack(Some(3), NoUpload),
            nack(Some(4), OutOfOrder { expected: 1024 }),
            nack(Some(5), TooLarge),
            nack(Some(6), VerifyFailed),
            nack(Some(7), WrongDimension),
            nack(Some(8), Flash),
            nack(Some(u16::MAX), Busy),
            nack(Some(10), NoBasis),
            status(SolveState::Idle, None, None),
            status(SolveState::Solving { passes: 12 }, Some(1), Some(128)),
            status(
                SolveState::Solved {
                    passes: 400,
                    converged: false,
                },
                Some(2),
                None,
            ),
            full_status(),
            Reply {
                seq: None,
                body: ReplyBody::Status(DeviceStatus {
                    basis_id: None,
                    task_id: None,
                    solve: SolveState::Idle,
                    upload_offset: None,
                    ticks: 0,
                    cell: None,
                    action: None,
                }),
            },
        ]
    }

    /// Encodes `msg`, pushes the frame through a fresh deframer, and decodes it.
    fn through_the_link<T>(msg: &T) -> (T, usize)
    where
        T: Serialize + for<'de> Deserialize<'de>,
    {
        let mut wire = [0u8; MAX_FRAME_BYTES];
        let n = encode(msg, &mut wire).unwrap();
        let mut rx = Deframer::<MAX_FRAME_BYTES>::new();
        let (last, body) = wire[..n].split_last().unwrap();
        assert_eq!(*last, 0, "a frame ends with its delimiter");
        assert!(
            !body.contains(&0),
            "a frame holds no zero before its delimiter"
        );
        for &b in body {
            assert!(rx.push(b).is_none());
        }
        let payload = rx.push(0).unwrap().unwrap();
        (decode::<T>(payload).unwrap(), n)
    }

    #[test]
    fn every_request_variant_round_trips() {
        for req in all_requests() {
            let (back, n) = through_the_link(&req);
            assert_eq!(back, req);
            assert!(n <= MAX_FRAME_BYTES);
        }
    }

    #[test]
    fn every_reply_variant_round_trips() {
        for reply in all_replies() {
            let (back, n) = through_the_link(&reply);
            assert_eq!(back, reply);
            assert!(n <= MAX_FRAME_BYTES);
        }
    }

    #[test]
    fn the_size_bounds_are_tight() {
        // The hand-derived bounds equal the encodings of the largest messages, byte for byte.
        fn postcard_len<T: Serialize>(msg: &T) -> usize {
            postcard::to_slice(msg, &mut [0u8; 1024]).unwrap().len()
        }
        assert_eq!(postcard_len(&full_set_task()), MAX_REQUEST_BYTES);
        assert_eq!(postcard_len(&full_status()), MAX_REPLY_BYTES);
        assert!(postcard_len(&full_chunk()) <= MAX_REQUEST_BYTES);
        // The largest request's frame (all payload bytes nonzero: COBS's worst case) fits
        // `MAX_FRAME_BYTES`, and needs all of it unless its CRC happens to contain a zero.
        let mut wire = [0u8; MAX_FRAME_BYTES + 8];
        let n = encode(&full_set_task(), &mut wire).unwrap();
        assert!(n <= MAX_FRAME_BYTES && n + 4 >= MAX_FRAME_BYTES, "{n}");
        assert_eq!(MAX_FRAME_BYTES, 465);
    }

    #[test]
    fn over_capacity_lists_are_malformed() {
        // A hand-made `SetTask` announcing one reward more than the list holds.
        let mut bytes = std::vec![0x01, 0x00, 0x07, (MAX_SPARSE_REWARDS + 1) as u8];
        for _ in 0..=MAX_SPARSE_REWARDS {
            bytes.extend_from_slice(&[0x01, 0, 0, 0x80, 0x3F]);
        }
        assert_eq!(decode::<Request>(&bytes), Err(FrameError::Malformed));
        // A `Chunk` of `CHUNK_BYTES + 1` bytes.
        let mut bytes = std::vec![0x01, 0x02, 0x00];
        bytes.extend_from_slice(&[0x81, 0x01]);
        bytes.extend_from_slice(&[7; CHUNK_BYTES + 1]);
        assert_eq!(decode::<Request>(&bytes), Err(FrameError::Malformed));
        // Unknown variant indices (a request body; a nack reason).
        assert_eq!(decode::<Request>(&[0x01, 0x05]), Err(FrameError::Malformed));
        assert_eq!(
            decode::<Reply>(&[0x01, 0x01, 0x01, 0x7F]),
            Err(FrameError::Malformed)
        );
    }

    #[test]
    fn frame_errors_map_to_nack_reasons() {
        assert_eq!(NackReason::from(FrameError::Crc), NackReason::Corrupt);
        assert_eq!(NackReason::from(FrameError::Cobs), NackReason::Corrupt);
        assert_eq!(NackReason::from(FrameError::Overflow), NackReason::Corrupt);
        assert_eq!(
            NackReason::from(FrameError::Malformed),
            NackReason::Malformed
        );
        assert_eq!(
            NackReason::from(FrameError::TrailingBytes),
            NackReason::Malformed
        );
    }

    fn arb_request() -> impl proptest::strategy::Strategy<Value = Request> {
        use proptest::prelude::*;
        let body = prop_oneof![
            (
                any::<u32>(),
                proptest::collection::vec((any::<u16>(), -1.0e3f32..1.0e3), 0..=MAX_SPARSE_REWARDS)
            )
                .prop_map(|(task_id, r)| RequestBody::SetTask {
                    task_id,
                    rewards: HVec::from_slice(&r).unwrap(),
                }),
            (any::<u32>(), any::<u32>(), any::<u32>()).prop_map(|(basis_id, len, crc)| {
                RequestBody::BeginUpload { basis_id, len, crc }
            }),
            (
                any::<u32>(),
                proptest::collection::vec(any::<u8>(), 0..=CHUNK_BYTES)
            )
                .prop_map(|(offset, d)| RequestBody::Chunk {
                    offset,
                    data: HVec::from_slice(&d).unwrap(),
                }),
            Just(RequestBody::Commit),
            Just(RequestBody::Status),
        ];
        (any::<u16>(), body).prop_map(|(seq, body)| Request { seq, body })
    }

    proptest::proptest! {
        #[test]
        fn arbitrary_requests_round_trip_within_the_bound(req in arb_request()) {
            let (back, n) = through_the_link(&req);
            proptest::prop_assert_eq!(back, req);
            proptest::prop_assert!(n <= MAX_FRAME_BYTES);
        }
    }

    fn arb_reply() -> impl proptest::strategy::Strategy<Value = Reply> {
        use proptest::prelude::*;
        let opt_u32 = || proptest::option::of(any::<u32>());
        let solve = prop_oneof![
            Just(SolveState::Idle),
            any::<u32>().prop_map(|passes| SolveState::Solving { passes }),
            (any::<u32>(), any::<bool>())
                .prop_map(|(passes, converged)| SolveState::Solved { passes, converged }),
        ];
        let status = (
            (opt_u32(), opt_u32(), solve, opt_u32()),
            (
                any::<u32>(),
                proptest::option::of((any::<u16>(), any::<u16>())),
                proptest::option::of(any::<u8>()),
            ),
        )
            .prop_map(
                |((basis_id, task_id, solve, upload_offset), (ticks, cell, action))| {
                    ReplyBody::Status(DeviceStatus {
                        basis_id,
                        task_id,
                        solve,
                        upload_offset,
                        ticks,
                        cell,
                        action,
                    })
                },
            );
        let body = prop_oneof![
            Just(ReplyBody::Ack),
            (0usize..11, any::<u32>()).prop_map(|(i, expected)| {
                let reasons: std::vec::Vec<NackReason> = all_replies()
                    .into_iter()
                    .filter_map(|r| match r.body {
                        ReplyBody::Nack(reason) => Some(reason),
                        _ => None,
                    })
                    .collect();
                match reasons[i % reasons.len()] {
                    NackReason::OutOfOrder { .. } => {
                        ReplyBody::Nack(NackReason::OutOfOrder { expected })
                    }
                    reason => ReplyBody::Nack(reason),
                }
            }),
            status,
        ];
        (proptest::option::of(any::<u16>()), body).prop_map(|(seq, body)| Reply { seq, body })
    }

    /// The postcard bytes of `msg`.
    pub(crate) fn to_bytes<T: Serialize>(msg: &T) -> std::vec::Vec<u8> {
        postcard::to_slice(msg, &mut [0u8; 1024]).unwrap().to_vec()
    }

    #[test]
    fn replies_write_postcards_varints() {
        let mut values: std::vec::Vec<u32> = (0..=20).map(|b| 1u32 << b).collect();
        values.extend(values.clone().iter().map(|v| v - 1));
        values.extend([
            u32::MAX,
            u32::MAX - 1,
            0x0FFF_FFFF,
            0x1000_0000,
            300,
            16_383,
        ]);
        for v in values {
            assert_eq!(to_bytes(&Varint(v)), to_bytes(&v), "{v}");
            if let Ok(small) = u16::try_from(v) {
                let reply = Reply {
                    seq: Some(small),
                    body: ReplyBody::Status(DeviceStatus {
                        basis_id: Some(v),
                        task_id: None,
                        solve: SolveState::Solving { passes: v },
                        upload_offset: Some(v),
                        ticks: v,
                        cell: Some((small, small)),
                        action: None,
                    }),
                };
                let bytes = to_bytes(&reply);
                assert_eq!(decode::<Reply>(&bytes), Ok(reply), "{v}");
            }
        }
    }

    /// The kinds of field the reference reader finds on the wire, for targeted mutations.
    #[derive(Clone, Copy, Debug, PartialEq)]
    pub(crate) enum Kind {
        /// An unsigned varint of this many bits (an enum variant index is a `u32`).
        Varint(u32),
        /// An `Option` or `bool` tag byte.
        Tag,
        /// A byte stored as it is (a `u8`, a byte of an `f32`).
        Raw,
    }

    /// Where a field is in a payload and what it is.
    #[derive(Clone, Copy, Debug)]
    pub(crate) struct Field {
        pub(crate) at: usize,
        pub(crate) len: usize,
        pub(crate) kind: Kind,
    }

    /// A reader of the protocol's postcard grammar written from postcard's specification
    /// (varints of at most `ceil(bits / 7)` bytes whose last byte fits, tag bytes 0 or 1,
    /// lengths as `usize` varints), independent of serde. It records the fields it reads and
    /// writes the canonical encoding of what it read (an overlong varint is shortened).
    pub(crate) struct Reader<'a> {
        bytes: &'a [u8],
        at: usize,
        pub(crate) fields: std::vec::Vec<Field>,
        canonical: std::vec::Vec<u8>,
    }

    impl<'a> Reader<'a> {
        pub(crate) fn new(bytes: &'a [u8]) -> Self {
            Reader {
                bytes,
                at: 0,
                fields: std::vec::Vec::new(),
                canonical: std::vec::Vec::new(),
            }
        }

        fn varint(&mut self, bits: u32) -> Option<u64> {
            let max = bits.div_ceil(7) as usize;
            let (start, mut value) = (self.at, 0u64);
            for i in 0..max {
                let byte = *self.bytes.get(self.at)?;
                self.at += 1;
                value |= u64::from(byte & 0x7F) << (7 * i);
                if byte & 0x80 == 0 {
                    if i == max - 1 && u32::from(byte) > (1 << (bits % 7)) - 1 {
                        return None;
                    }
                    self.fields.push(Field {
                        at: start,
                        len: i + 1,
                        kind: Kind::Varint(bits),
                    });
                    let mut rest = value;
                    loop {
                        let low = (rest & 0x7F) as u8;
                        rest >>= 7;
                        self.canonical.push(low | if rest == 0 { 0 } else { 0x80 });
                        if rest == 0 {
                            return Some(value);
                        }
                    }
                }
            }
            None
        }

        fn byte(&mut self, kind: Kind) -> Option<u8> {
            let byte = *self.bytes.get(self.at)?;
            self.fields.push(Field {
                at: self.at,
                len: 1,
                kind,
            });
            self.at += 1;
            self.canonical.push(byte);
            Some(byte)
        }

        /// An `Option` tag: whether a value follows.
        fn some(&mut self) -> Option<bool> {
            match self.byte(Kind::Tag)? {
                0 => Some(false),
                1 => Some(true),
                _ => None,
            }
        }

        /// A list length, refused above `cap`.
        fn len(&mut self, cap: usize) -> Option<usize> {
            usize::try_from(self.varint(64)?).ok().filter(|&n| n <= cap)
        }

        fn request(&mut self) -> Option<()> {
            self.varint(16)?;
            match self.varint(32)? {
                0 => {
                    self.varint(32)?;
                    for _ in 0..self.len(MAX_SPARSE_REWARDS)? {
                        self.varint(16)?;
                        (0..4).try_for_each(|_| self.byte(Kind::Raw).map(drop))?;
                    }
                }
                1 => (0..3).try_for_each(|_| self.varint(32).map(drop))?,
                2 => {
                    self.varint(32)?;
                    for _ in 0..self.len(CHUNK_BYTES)? {
                        self.byte(Kind::Raw)?;
                    }
                }
                3 | 4 => {}
                _ => return None,
            }
            Some(())
        }

        fn option_u32(&mut self) -> Option<()> {
            if self.some()? {
                self.varint(32)?;
            }
            Some(())
        }

        fn reply(&mut self) -> Option<()> {
            if self.some()? {
                self.varint(16)?;
            }
            match self.varint(32)? {
                0 => {}
                1 => match self.varint(32)? {
                    4 => drop(self.varint(32)?),
                    0..=10 => {}
                    _ => return None,
                },
                2 => {
                    self.option_u32()?;
                    self.option_u32()?;
                    match self.varint(32)? {
                        0 => {}
                        1 => drop(self.varint(32)?),
                        2 => {
                            self.varint(32)?;
                            if self.byte(Kind::Tag)? > 1 {
                                return None;
                            }
                        }
                        _ => return None,
                    }
                    self.option_u32()?;
                    self.varint(32)?;
                    if self.some()? {
                        self.varint(16)?;
                        self.varint(16)?;
                    }
                    if self.some()? {
                        self.byte(Kind::Raw)?;
                    }
                }
                _ => return None,
            }
            Some(())
        }

        /// What `frame::decode` must return for these bytes: the canonical encoding of the
        /// message, or the error (`request`: as a [`Request`], else as a [`Reply`]).
        pub(crate) fn expect(mut self, request: bool) -> Expected {
            let read = if request {
                self.request()
            } else {
                self.reply()
            };
            match read {
                None => Err(FrameError::Malformed),
                Some(()) if self.at < self.bytes.len() => Err(FrameError::TrailingBytes),
                Some(()) => Ok(self.canonical),
            }
        }
    }

    /// The canonical bytes of a payload that decodes, or the error it decodes to.
    pub(crate) type Expected = Result<std::vec::Vec<u8>, FrameError>;

    /// How one payload fared against the reference reader, for counts.
    #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
    pub(crate) enum Outcome {
        Canonical,
        Overlong,
        Malformed,
        TrailingBytes,
    }

    /// Decodes `payload` as a request and as a reply with [`decode`] and asserts that each
    /// gives exactly what the reference reader says: the error, or a message whose encoding
    /// is the payload's canonical form (the payload itself, unless it has an overlong varint).
    pub(crate) fn check_payload(payload: &[u8]) -> [Outcome; 2] {
        fn one<T: Serialize + for<'de> Deserialize<'de>>(payload: &[u8], request: bool) -> Outcome {
            let expected = Reader::new(payload).expect(request);
            match (decode::<T>(payload), expected) {
                (Ok(msg), Ok(canonical)) => {
                    assert_eq!(to_bytes(&msg), canonical, "{payload:02x?}");
                    if canonical == payload {
                        Outcome::Canonical
                    } else {
                        Outcome::Overlong
                    }
                }
                (Err(e), Err(want)) => {
                    assert_eq!(e, want, "{payload:02x?}");
                    if e == FrameError::Malformed {
                        Outcome::Malformed
                    } else {
                        Outcome::TrailingBytes
                    }
                }
                (got, want) => panic!(
                    "{payload:02x?}: decoded {:?}, the reference says {want:?}",
                    got.map(|m| to_bytes(&m))
                ),
            }
        }
        [one::<Request>(payload, true), one::<Reply>(payload, false)]
    }

    /// One structure-aware change to a payload: rewrite a field the reference reader found
    /// (a varint as another value, canonical or overlong; a tag as another byte; a raw byte),
    /// cut the payload short, extend it, or drop or insert a byte at a field boundary.
    #[derive(Clone, Copy, Debug)]
    pub(crate) enum Mutation {
        Varint {
            field: usize,
            value: u64,
            overlong: bool,
        },
        Tag {
            field: usize,
            value: u8,
        },
        Raw {
            field: usize,
            value: u8,
        },
        Truncate {
            at: usize,
        },
        Extend {
            byte: u8,
            count: usize,
        },
        Delete {
            field: usize,
        },
        Insert {
            field: usize,
            byte: u8,
        },
    }

    /// Values worth writing into a varint: the edges of every width and of the lists.
    pub(crate) const EDGES: [u64; 16] = [
        0,
        1,
        2,
        4,
        5,
        10,
        11,
        64,
        65,
        127,
        128,
        129,
        0xFFFF,
        0x1_0000,
        0xFFFF_FFFF,
        0x1_0000_0000,
    ];

    fn encode_varint(mut value: u64, overlong: bool, out: &mut std::vec::Vec<u8>) {
        loop {
            let low = (value & 0x7F) as u8;
            value >>= 7;
            if value == 0 {
                if overlong {
                    out.extend_from_slice(&[low | 0x80, 0]);
                } else {
                    out.push(low);
                }
                return;
            }
            out.push(low | 0x80);
        }
    }

    impl Mutation {
        /// Applies the change to `payload`, whose fields (as the reference reader found them,
        /// possibly only up to an error) are `fields`. Field indices count modulo their number.
        pub(crate) fn apply(self, payload: &mut std::vec::Vec<u8>, fields: &[Field]) {
            let pick = |i: usize, kind: fn(Kind) -> bool| {
                let matching: std::vec::Vec<&Field> =
                    fields.iter().filter(|f| kind(f.kind)).collect();
                (!matching.is_empty()).then(|| *matching[i % matching.len()])
            };
            match self {
                Mutation::Varint {
                    field,
                    value,
                    overlong,
                } => {
                    if let Some(f) = pick(field, |k| matches!(k, Kind::Varint(_))) {
                        let mut bytes = std::vec::Vec::new();
                        encode_varint(value, overlong, &mut bytes);
                        payload.splice(f.at..f.at + f.len, bytes);
                    }
                }
                Mutation::Tag { field, value } => {
                    if let Some(f) = pick(field, |k| k == Kind::Tag) {
                        payload[f.at] = value;
                    }
                }
                Mutation::Raw { field, value } => {
                    if let Some(f) = pick(field, |k| k == Kind::Raw) {
                        payload[f.at] = value;
                    }
                }
                Mutation::Truncate { at } => payload.truncate(at % (payload.len() + 1)),
                Mutation::Extend { byte, count } => {
                    payload.extend(std::iter::repeat_n(byte, count));
                }
                Mutation::Delete { field } => {
                    if let Some(f) = pick(field, |_| true) {
                        payload.remove(f.at);
                    }
                }
                Mutation::Insert { field, byte } => {
                    if let Some(f) = pick(field, |_| true) {
                        payload.insert(f.at, byte);
                    }
                }
            }
        }
    }

    pub(crate) fn arb_mutation() -> impl proptest::strategy::Strategy<Value = Mutation> {
        use proptest::prelude::*;
        let value = prop_oneof![
            3 => proptest::sample::select(&EDGES[..]),
            1 => any::<u64>(),
            1 => any::<u32>().prop_map(u64::from),
        ];
        prop_oneof![
            4 => (any::<usize>(), value, any::<bool>()).prop_map(|(field, value, overlong)| {
                Mutation::Varint { field, value, overlong }
            }),
            2 => (any::<usize>(), 0u8..4).prop_map(|(field, value)| Mutation::Tag { field, value }),
            1 => (any::<usize>(), any::<u8>()).prop_map(|(field, value)| Mutation::Raw { field, value }),
            1 => any::<usize>().prop_map(|at| Mutation::Truncate { at }),
            1 => (any::<u8>(), 1usize..6).prop_map(|(byte, count)| Mutation::Extend { byte, count }),
            1 => any::<usize>().prop_map(|field| Mutation::Delete { field }),
            1 => (any::<usize>(), any::<u8>()).prop_map(|(field, byte)| Mutation::Insert { field, byte }),
        ]
    }

    /// The payload of `msg` after `mutations`, each applied to the fields the reference
    /// reader finds in the payload as it stands (as a request when `request`, else a reply).
    pub(crate) fn mutate<T: Serialize>(
        msg: &T,
        request: bool,
        mutations: &[Mutation],
    ) -> std::vec::Vec<u8> {
        let mut payload = to_bytes(msg);
        for m in mutations {
            let mut reader = Reader::new(&payload);
            if request {
                reader.request();
            } else {
                reader.reply();
            }
            let fields = reader.fields;
            m.apply(&mut payload, &fields);
        }
        payload
    }

    #[test]
    fn the_reference_reader_reads_every_variant_canonically() {
        for req in all_requests() {
            let bytes = to_bytes(&req);
            assert_eq!(Reader::new(&bytes).expect(true), Ok(bytes.clone()));
        }
        for reply in all_replies() {
            let bytes = to_bytes(&reply);
            assert_eq!(Reader::new(&bytes).expect(false), Ok(bytes.clone()));
        }
    }

    /// Seeded mutations of every request and reply variant, counted by outcome: the decoder
    /// agrees with the reference reader on each, and every outcome occurs many times (so the
    /// mutations reach the decoder's validation, past any CRC).
    #[test]
    fn mutated_messages_decode_exactly_as_the_grammar_says() {
        use proptest::strategy::{Strategy, ValueTree};
        use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
        let mut runner = TestRunner::new_with_rng(
            Config::default(),
            TestRng::from_seed(RngAlgorithm::ChaCha, &[18; 32]),
        );
        let mutations = proptest::collection::vec(arb_mutation(), 1..4);
        let mut counts = std::collections::HashMap::new();
        let (requests, replies) = (all_requests(), all_replies());
        for round in 0..2_000 {
            for (i, req) in requests.iter().enumerate() {
                let m = mutations.new_tree(&mut runner).unwrap().current();
                for (j, outcome) in check_payload(&mutate(req, true, &m)).iter().enumerate() {
                    *counts.entry((j, *outcome)).or_insert(0) += 1;
                }
                let reply = &replies[(round * requests.len() + i) % replies.len()];
                let m = mutations.new_tree(&mut runner).unwrap().current();
                for (j, outcome) in check_payload(&mutate(reply, false, &m)).iter().enumerate() {
                    *counts.entry((j, *outcome)).or_insert(0) += 1;
                }
            }
        }
        std::eprintln!("mutated payloads by (0 request / 1 reply decoder, outcome): {counts:?}");
        for j in 0..2 {
            for outcome in [
                Outcome::Canonical,
                Outcome::Overlong,
                Outcome::Malformed,
                Outcome::TrailingBytes,
            ] {
                let n = counts.get(&(j, outcome)).copied().unwrap_or(0);
                assert!(n >= 100, "{j} {outcome:?}: {n}");
            }
        }
    }

    proptest::proptest! {
        #[test]
        fn mutated_requests_decode_exactly_as_the_grammar_says(
            req in arb_request(),
            mutations in proptest::collection::vec(arb_mutation(), 1..5),
        ) {
            check_payload(&mutate(&req, true, &mutations));
        }

        #[test]
        fn mutated_replies_decode_exactly_as_the_grammar_says(
            reply in arb_reply(),
            mutations in proptest::collection::vec(arb_mutation(), 1..5),
        ) {
            check_payload(&to_bytes(&reply));
            check_payload(&mutate(&reply, false, &mutations));
        }
    }
}
