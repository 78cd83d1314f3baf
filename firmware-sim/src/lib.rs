//! The PSM device in a simulated controller loop.
//!
//! A [`controller::Controller`] holds the artifact (in "flash"), receives a task, solves the
//! reward-weight problem a bounded number of passes per tick, and then emits one greedy action
//! per tick. A [`plant::GridPlant`] plays the physical world: it applies actions with slip and
//! reports the robot's grid position as its sensor reading.

pub mod controller;
pub mod episode;
pub mod plant;
