//! Cross-crate integration tests, in one binary so that the trained fixtures are shared.

mod continuous;
mod controller;
mod device_loop;
mod device_reference;
mod learning;
mod pipeline;
mod uart_device;
