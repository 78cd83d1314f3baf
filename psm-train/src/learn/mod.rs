//! Learning, the third stage: the host's affine basis of successor measures ([`basis`]), learned
//! by temporal differences from the transitions ([`td`]) or fitted in closed form to the exact
//! measures of a model ([`closed_form`]), and [`training`], the one entry that trains, exports
//! and reports on any dataset (`psm train`).
//!
//! In flow a dataset and a codebook (from `data`); out flows a [`basis::Basis`], to `artifact`
//! for export and to `infer` for the exact reference. The Bellman-flow affine set the basis
//! relies on is checked by test code only (`affine`, compiled with the tests).

#[cfg(test)]
mod affine;
pub mod basis;
pub mod closed_form;
pub mod td;
pub mod training;
