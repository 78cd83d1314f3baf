//! The simulators the device is tested against, apart from the device application: the plants
//! (the grid robot and the continuous plants with their cells), the serial wire, the test rig
//! with the host's end of the protocol, closed-loop episodes and small synthetic artifacts.
//!
//! The plants, the wire and the rig are `no_std`, so the host tests and the QEMU binaries drive
//! the device the same way; episodes and the test kit are host-only.

#[cfg(not(target_os = "none"))]
pub mod episode;
pub mod plant;
pub mod rig;
#[cfg(not(target_os = "none"))]
pub mod testkit;
pub mod wire;
