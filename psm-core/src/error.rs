//! Typed errors of the core: decoding an artifact, validating a reward, solving a task.

use core::fmt;

/// Why an artifact blob was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DecodeError {
    /// The blob is shorter than its fixed header and checksum.
    TooShort,
    /// The blob does not start with the artifact magic bytes.
    BadMagic,
    /// The format version is not the one this core reads.
    UnsupportedVersion(u16),
    /// The CRC-32 stored at the end does not match the content.
    BadCrc,
    /// The postcard body could not be parsed.
    Malformed,
    /// Bytes remain after the body and checksum.
    TrailingBytes,
    /// The schema hash differs from this core's field layout.
    SchemaMismatch,
    /// The quantization scheme is unknown to this core.
    UnknownQuantization(u8),
    /// A field's length does not match the declared dimensions.
    DimensionMismatch(&'static str),
    /// A dimension or scalar parameter is outside its valid range.
    OutOfRange(&'static str),
    /// A stored floating-point value (scale, offset, parameter) is NaN or infinite.
    NonFinite(&'static str),
    /// The cells are not in strictly increasing row-major order (one repeats or is out of order).
    UnsortedCells,
}

/// Why an artifact could not be encoded into the given buffer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EncodeError {
    /// The output buffer is too small.
    BufferTooSmall,
    /// The parts do not describe a valid artifact (the same checks as decoding).
    Invalid(DecodeError),
    /// A value of the named field is not exactly representable in the scheme's 16-bit
    /// encoding at its shift (round it first).
    NotRepresentable(&'static str),
}

/// Why a task's reward was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RewardError {
    /// A sparse reward names a cell outside `0..n_states`.
    CellOutOfRange {
        /// The offending cell index.
        cell: u16,
    },
    /// The same cell appears twice in a sparse reward.
    DuplicateCell {
        /// The repeated cell index.
        cell: u16,
    },
    /// A reward value is NaN or infinite.
    NonFinite,
    /// A reward value's magnitude exceeds [`crate::MAX_ABS_REWARD`].
    TooLarge,
    /// A sparse reward has more entries than [`crate::MAX_SPARSE_REWARDS`], or none.
    BadLength,
    /// A dense reward's length differs from the artifact's number of states.
    DenseLength {
        /// Expected length (the number of states).
        expected: usize,
    },
}

/// Why a solve could not start.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SolveError {
    /// The reward was rejected.
    Reward(RewardError),
    /// The artifact's `k` differs from the solver's compile-time dimension.
    DimensionMismatch {
        /// The artifact's `k`.
        artifact_k: usize,
        /// The solver's `K`.
        solver_k: usize,
    },
    /// The solver configuration is invalid (non-finite or non-positive parameters).
    BadConfig,
}

impl From<RewardError> for SolveError {
    fn from(e: RewardError) -> Self {
        SolveError::Reward(e)
    }
}

impl fmt::Display for DecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DecodeError::TooShort => write!(f, "artifact is too short"),
            DecodeError::BadMagic => write!(f, "artifact magic bytes are wrong"),
            DecodeError::UnsupportedVersion(v) => write!(f, "unsupported artifact version {v}"),
            DecodeError::BadCrc => write!(f, "artifact CRC-32 mismatch"),
            DecodeError::Malformed => write!(f, "artifact body is malformed"),
            DecodeError::TrailingBytes => write!(f, "trailing bytes after the artifact"),
            DecodeError::SchemaMismatch => write!(f, "artifact schema hash mismatch"),
            DecodeError::UnknownQuantization(q) => write!(f, "unknown quantization scheme {q}"),
            DecodeError::DimensionMismatch(field) => {
                write!(f, "field `{field}` does not match the dimensions")
            }
            DecodeError::OutOfRange(field) => write!(f, "field `{field}` is out of range"),
            DecodeError::NonFinite(field) => write!(f, "field `{field}` holds a non-finite value"),
            DecodeError::UnsortedCells => write!(f, "cells are not in strictly row-major order"),
        }
    }
}

impl fmt::Display for EncodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            EncodeError::BufferTooSmall => write!(f, "output buffer too small"),
            EncodeError::Invalid(e) => write!(f, "invalid artifact parts: {e}"),
            EncodeError::NotRepresentable(field) => {
                write!(
                    f,
                    "a value of `{field}` is not exact in its 16-bit encoding"
                )
            }
        }
    }
}

impl fmt::Display for RewardError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RewardError::CellOutOfRange { cell } => write!(f, "reward cell {cell} out of range"),
            RewardError::DuplicateCell { cell } => write!(f, "reward cell {cell} given twice"),
            RewardError::NonFinite => write!(f, "reward value is not finite"),
            RewardError::TooLarge => write!(f, "reward magnitude too large"),
            RewardError::BadLength => write!(f, "sparse reward has no entry or too many"),
            RewardError::DenseLength { expected } => {
                write!(f, "dense reward must have {expected} entries")
            }
        }
    }
}

impl fmt::Display for SolveError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SolveError::Reward(e) => write!(f, "{e}"),
            SolveError::DimensionMismatch {
                artifact_k,
                solver_k,
            } => write!(
                f,
                "artifact k={artifact_k} but solver built for k={solver_k}"
            ),
            SolveError::BadConfig => write!(f, "invalid solver configuration"),
        }
    }
}

impl core::error::Error for DecodeError {}
impl core::error::Error for EncodeError {}
impl core::error::Error for RewardError {}
impl core::error::Error for SolveError {}
