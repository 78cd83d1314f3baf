//! Inference, the step from a basis and a reward to a policy: [`exact`] solves the reward-weight
//! problem exactly on the host with `clarabel` (the reference), and [`device`] runs psm-core's
//! solver and firmware-sim's controller on an artifact, as the device would, on the host.
//!
//! In flow a basis or an artifact (from `learn`, `artifact`) and a reward; out flow the
//! weights, the greedy policy and closed-loop episodes, to `eval`.

pub mod device;
pub mod exact;
