//! The PSM device in a simulated controller loop.
//!
//! A [`controller::Controller`] holds the artifact (in "flash"), receives a task, solves the
//! reward-weight problem a bounded number of passes per tick, and then emits one greedy action
//! per tick. On the host, a [`plant::GridPlant`] plays the physical world: it applies actions
//! with slip and reports the robot's grid position as its sensor reading. On bare metal
//! (`target_os = "none"`) the crate is `no_std` and the `device-tests` binary runs the
//! [`reference`] cases on a Cortex-M4.
#![cfg_attr(target_os = "none", no_std)]
#![deny(missing_docs)]

pub mod controller;
#[cfg(not(target_os = "none"))]
pub mod episode;
#[cfg(not(target_os = "none"))]
pub mod plant;
pub mod reference;

/// Grid moves of the five actions (stay, up, down, left, right) as `(d_row, d_col)`.
pub const MOVES: [(i32, i32); 5] = [(0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)];
