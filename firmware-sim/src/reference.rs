//! The reference artifacts the device tests run on, one per memory profile, and what the host
//! computed for each.
//!
//! The default profile (this module's [`ARTIFACT`], [`CASES`] and [`K`]) is `fourrooms` (slip 0,
//! `k = 32`, seed 0), written by
//! `cargo run --release -p psm-train --bin psm -- export --env fourrooms --k 32 --codebook random --learner td --out firmware-sim/device`.
//! [`flash_1mib`] and [`microbit`] are the smaller bases of the 1 MiB-flash profile and of the
//! Cortex-M0. Every profile's cases are generated from its artifact on the host by
//! `UPDATE_EXPECT=1 cargo test -p psm-integration device_reference`, which otherwise checks that
//! they are still what the host computes.

/// Basis dimension of [`ARTIFACT`].
pub const K: usize = 32;

/// The world [`ARTIFACT`] was trained on.
pub const ENV: &str = "fourrooms";

/// The reference artifact, as it would sit in flash.
pub static ARTIFACT: &[u8] = include_bytes!("../device/basis.psm");

/// One task and the host's results for it, for a basis of dimension `N`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Case<const N: usize = K> {
    /// What the task is.
    pub name: &'static str,
    /// The sparse reward, `(cell, reward)`.
    pub rewards: &'static [(u16, f32)],
    /// The exact optimum `cᵀw*` of the reward-weight LP on this artifact (clarabel, `f64`).
    pub exact_objective: f64,
    /// psm-core's solution on the host; IEEE `f32` arithmetic makes the device's bit-identical.
    pub w: [f32; N],
    /// The greedy action of every cell under `w`.
    pub actions: &'static [u8],
    /// Per start cell, the episode horizon: twice the optimal policy's path to a goal.
    pub horizons: &'static [u16],
    /// Start cells from which following `actions` (without slip) reaches a goal in time.
    pub reached: u16,
}

include!("../device/expected.rs");

/// The 1 MiB-flash profile (feature `flash-1mib`): the largest `fourrooms` basis whose two slots
/// fit beside the application in 1 MiB, `k = 16` (467 146 bytes), written by
/// `cargo run --release -p psm-train --bin psm -- export --env fourrooms --k 16 --codebook random --learner td --out firmware-sim/device/1mib`.
pub mod flash_1mib {
    /// Basis dimension of [`ARTIFACT`].
    pub const K: usize = 16;

    /// The world [`ARTIFACT`] was trained on.
    pub const ENV: &str = "fourrooms";

    /// The reference artifact; on bare metal in the `.fixture` section, which this profile's
    /// `memory-1mib.x` places outside the part's flash (it is the host's copy).
    pub static ARTIFACT: &[u8] = &BYTES;

    #[cfg_attr(
        all(target_os = "none", feature = "flash-1mib"),
        link_section = ".fixture"
    )]
    static BYTES: [u8; include_bytes!("../device/1mib/basis.psm").len()] =
        *include_bytes!("../device/1mib/basis.psm");

    type Case = super::Case<K>;

    include!("../device/1mib/expected.rs");
}

/// The Cortex-M0 profile (feature `microbit`, QEMU's micro:bit): a basis small enough that
/// it and the application's two slots fit the nRF51822's 256 KiB of flash beside the
/// application, written by
/// `cargo run --release -p psm-train --bin psm -- export --map firmware-sim/device/microbit/tworooms.txt --k 8 --codebook random --learner td --out firmware-sim/device/microbit`.
pub mod microbit {
    /// Basis dimension of [`ARTIFACT`].
    pub const K: usize = 8;

    /// The world [`ARTIFACT`] was trained on (the map file's name).
    pub const ENV: &str = "tworooms";

    /// The reference artifact; on bare metal in the `.fixture` section, which
    /// `memory-microbit.x` places in the part's flash.
    pub static ARTIFACT: &[u8] = &BYTES;

    #[cfg_attr(
        all(target_os = "none", feature = "microbit"),
        link_section = ".fixture"
    )]
    static BYTES: [u8; include_bytes!("../device/microbit/basis.psm").len()] =
        *include_bytes!("../device/microbit/basis.psm");

    type Case = super::Case<K>;

    include!("../device/microbit/expected.rs");
}
