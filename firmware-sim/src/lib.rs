//! The PSM device as a user would deploy it, and the simulators that test it.
//!
//! The data flow on the device: bytes from the host's serial [`hal::Link`] become
//! [`frame`]s (COBS, CRC-32) holding [`protocol`] messages; a basis upload goes into the spare
//! slot of the A/B [`storage`] on NOR [`flash`] and is activated only once it verifies; a task
//! goes to the [`controller`], which solves the reward-weight problem a bounded number of
//! passes per tick and acts greedily. [`app::App`] ties these together into one loop that is
//! generic over the hardware traits of [`hal`] and never blocks. On a real board,
//! [`norflash::MappedNorFlash`] and [`io_link::IoLink`] make any `embedded-storage` NOR flash
//! driver and any `embedded-io` serial port that flash and that link.
//!
//! The simulators that test it are in [`sim`]: [`sim::plant::GridPlant`] plays the physical world
//! (walls, slip), or the continuous [`sim::plant::pointmass`] and [`sim::plant::pendulum`] with
//! their noisy sensors, [`sim::wire::Wire`] the serial line (with seeded corruption), and
//! [`sim::rig::Rig`] the host's end of the protocol; [`flash::SimFlash`] is the flash (with
//! power cuts). On bare metal (`target_os = "none"`) the
//! crate is `no_std` and the `device-tests` binary runs the same application, and the
//! [`reference`](mod@reference) cases, on a Cortex-M4 or, with the `microbit` feature, a Cortex-M0.
//!
//! A request as it travels the link: encoded into one COBS frame, received byte by byte.
//!
//! ```
//! use firmware_sim::frame::{self, Deframer};
//! use firmware_sim::protocol::{Request, RequestBody, MAX_FRAME_BYTES};
//!
//! let mut buf = [0u8; MAX_FRAME_BYTES];
//! let len = frame::encode(&Request { seq: 7, body: RequestBody::Status }, &mut buf).unwrap();
//! // The only zero byte of a frame is its delimiter.
//! assert_eq!(buf[..len].iter().filter(|&&b| b == 0).count(), 1);
//! let mut receiver = Deframer::<MAX_FRAME_BYTES>::new();
//! let mut received = None;
//! for &byte in &buf[..len] {
//!     if let Some(Ok(payload)) = receiver.push(byte) {
//!         received = Some(frame::decode::<Request>(payload).unwrap());
//!     }
//! }
//! assert_eq!(received, Some(Request { seq: 7, body: RequestBody::Status }));
//! ```
#![cfg_attr(target_os = "none", no_std)]
#![deny(missing_docs)]
// The device code has no panicking paths on any input, as in psm-core.
#![cfg_attr(
    not(test),
    deny(
        clippy::indexing_slicing,
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::panic
    )
)]

pub mod app;
pub mod controller;
pub mod flash;
pub mod frame;
pub mod hal;
pub mod io_link;
pub mod norflash;
pub mod protocol;
pub mod reference;
pub mod sim;
pub mod standalone;
pub mod storage;

/// Grid moves of the five actions (stay, up, down, left, right) as `(d_row, d_col)`.
pub const MOVES: [(i32, i32); 5] = [(0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)];
