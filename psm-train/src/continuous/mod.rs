//! The continuous plants' data, tasks and evaluation, until they join the stage folders; the
//! plants themselves and their [`crate::world::ContinuousEnv`] interface are in [`crate::world`].

pub mod demo;
pub mod reference;
pub mod rollout;
pub mod study;
pub mod tasks;
