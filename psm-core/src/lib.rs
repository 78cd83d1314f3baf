//! Device core of PSM-embedded: decode a quantized Proto Successor Measure basis from flash,
//! solve the reward-weight problem for a new task, and act greedily.
//!
//! The crate is `#![no_std]` and never allocates. Every operation on untrusted input
//! (artifact bytes, task rewards) returns a typed error instead of panicking.
//!
//! ```
//! use psm_core::{Artifact, DecodeError};
//! // A blob that is too short for even a header is rejected, not a panic.
//! assert_eq!(Artifact::decode(&[0u8; 3]).unwrap_err(), DecodeError::TooShort);
//! ```
#![no_std]
#![deny(missing_docs)]
// `unsafe` is denied everywhere but in the Cortex-M kernels, the documented exception: the
// naked FPU loops of `vfp`, the DSP row pass of `fixed` (`dot_dsp`, `decided_run_dsp`),
// `VCVTB` in `half`, the key search of the solver's working set and the calls into `vfp`. Each
// is allowed on its function with a SAFETY comment, and each has a portable twin it is checked
// against bit for bit on the device.
#![deny(unsafe_code)]
// No panicking paths outside the tests.
#![cfg_attr(
    not(test),
    deny(
        clippy::indexing_slicing,
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::panic
    )
)]

pub mod artifact;
pub mod crc;
pub mod error;
pub mod fixed;
pub mod half;
pub mod policy;
pub mod reward;
pub mod solver;
#[cfg(all(psm_dsp, target_abi = "eabihf"))]
#[allow(unsafe_code)]
mod vfp;

pub use artifact::{
    Artifact, ArtifactParts, ArtifactSpec, Contents, Header, QuantScheme, Row, FORMAT_VERSION,
    MAGIC, SCHEMA_HASH,
};
pub use crc::{crc32, Crc32};
pub use error::{DecodeError, EncodeError, RewardError, SolveError};
pub use policy::{greedy_action, q_value};
pub use reward::{Reward, MAX_ABS_REWARD, MAX_SPARSE_REWARDS};
pub use solver::{Progress, Solution, SolveStatus, Solver, SolverConfig};
