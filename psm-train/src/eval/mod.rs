//! Evaluation, the last stage: the exact [`oracle`] everything is measured against, the seeded
//! task suites ([`tasks`], [`task_spec`] for tasks written on the command line), [`scoring`] of
//! a policy against the optimum, [`stats`] (bootstrap intervals, paired tests), the artifact
//! [`harness`] of `psm eval`, the [`demo`] of `psm demo` and the replication [`study`].
//!
//! The continuous plants are evaluated beside the grid worlds: [`continuous_tasks`] (rewards on
//! regions of the continuous state space, projected to cells), [`continuous_rollout`] (returns
//! in the continuous simulator) against [`continuous_reference`] (value iteration on a fine
//! discretization), [`continuous_demo`] and the study's [`study::continuous`] part.
//!
//! In flow the policies or Q tables of `infer` and `methods` and the worlds' exact models; out
//! flow normalized returns, success rates, reports and the figures' data.

pub mod continuous_demo;
pub mod continuous_reference;
pub mod continuous_rollout;
pub mod continuous_tasks;
pub mod demo;
pub mod harness;
pub mod oracle;
pub mod scoring;
pub mod stats;
pub mod study;
pub mod task_spec;
pub mod tasks;
