//! The device's view of its hardware: small traits the application loop is generic over.
//!
//! Host simulators implement them for tests ([`crate::sim::plant::GridPlant`], [`crate::sim::wire::Wire`], [`crate::sim::rig::TickClock`]);
//! the QEMU binary implements them over semihosting and memory. Flash is
//! [`crate::flash::Flash`]. The ecosystem's drivers plug in through
//! [`crate::io_link::IoLink`] (a serial port as a [`Link`]) and
//! [`crate::norflash::MappedNorFlash`] (a NOR flash driver as a `Flash`). [`Reading`] and
//! [`Recorded`] let one plant be both sensor and actuator of a tick.

/// Where the robot is: a sensor reading already mapped to a grid cell `(row, col)`.
///
/// A continuous plant implements this by discretizing its state into the map's cells.
pub trait Sensor {
    /// The current cell, or `None` when the reading is unusable (the controller then emits
    /// its safe action).
    fn cell(&mut self) -> Option<(u16, u16)>;
}

/// What moves the robot.
pub trait Actuator {
    /// Applies one action (stay, up, down, left, right) for one tick.
    fn apply(&mut self, action: usize);
}

/// A byte-oriented serial link to the host; neither call may block.
pub trait Link {
    /// The next received byte, if one is waiting.
    fn read_byte(&mut self) -> Option<u8>;
    /// Queues `bytes` for sending (a link that cannot keep up drops them; the host retries).
    fn write(&mut self, bytes: &[u8]);
}

/// A monotonic tick counter.
pub trait Clock {
    /// Ticks since boot (wrapping).
    fn now(&self) -> u32;
}

/// A [`Sensor`] that reports a reading taken before the tick.
///
/// For a plant that is both sensor and actuator: read it into a `Reading`, tick with a
/// [`Recorded`] as the actuator, then apply the recorded action to the plant.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Reading(pub Option<(u16, u16)>);

impl Sensor for Reading {
    fn cell(&mut self) -> Option<(u16, u16)> {
        self.0
    }
}

/// An [`Actuator`] that records the action of a tick, to be applied afterwards.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Recorded(pub Option<usize>);

impl Actuator for Recorded {
    fn apply(&mut self, action: usize) {
        self.0 = Some(action);
    }
}

/// A plant that may not exist yet (say, until a basis gives its map): `None` reads as an
/// unusable sensor and ignores actions.
impl<S: Sensor> Sensor for Option<S> {
    fn cell(&mut self) -> Option<(u16, u16)> {
        self.as_mut().and_then(Sensor::cell)
    }
}

/// See the [`Sensor`] implementation of `Option`.
impl<A: Actuator> Actuator for Option<A> {
    fn apply(&mut self, action: usize) {
        if let Some(actuator) = self {
            actuator.apply(action);
        }
    }
}
