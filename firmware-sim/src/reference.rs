//! The reference artifact the device tests run on, and what the host computed for it.
//!
//! [`ARTIFACT`] is `fourrooms` (slip 0, `k = 32`, seed 0), written by
//! `cargo run --release -p psm-train --bin psm -- export --env fourrooms --k 32 --out firmware-sim/device`.
//! [`CASES`] are generated from it on the host by
//! `UPDATE_EXPECT=1 cargo test -p psm-integration device_reference`, which otherwise checks that
//! they are still what the host computes.

/// Basis dimension of [`ARTIFACT`].
pub const K: usize = 32;

/// The reference artifact, as it would sit in flash.
pub static ARTIFACT: &[u8] = include_bytes!("../device/basis.psm");

/// One task and the host's results for it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Case {
    /// What the task is.
    pub name: &'static str,
    /// The sparse reward, `(cell, reward)`.
    pub rewards: &'static [(u16, f32)],
    /// The exact optimum `cᵀw*` of the reward-weight LP on this artifact (clarabel, `f64`).
    pub exact_objective: f64,
    /// psm-core's solution on the host; IEEE `f32` arithmetic makes the device's bit-identical.
    pub w: [f32; K],
    /// The greedy action of every cell under `w`.
    pub actions: &'static [u8],
    /// Per start cell, the episode horizon: twice the optimal policy's path to a goal.
    pub horizons: &'static [u16],
    /// Start cells from which following `actions` (without slip) reaches a goal in time.
    pub reached: u16,
}

include!("../device/expected.rs");
