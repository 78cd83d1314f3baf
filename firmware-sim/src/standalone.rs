//! The device on its own, as `psm device` talks to it: the application on empty flash, a clock,
//! and the simulated grid plant, which appears once a basis gives it a map.
//!
//! [`Standalone::step`] is one turn of the main loop over any [`Link`]. The `serial-device`
//! binary runs it on QEMU's UART; on the host, [`serve`] runs it on a TCP socket, which is how
//! `psm device` is tested without QEMU.

use crate::app::{App, Budget, TickReport};
use crate::flash::Flash;
use crate::hal::Link;
use crate::sim::plant::GridPlant;
use crate::sim::rig::{tick_plant, TickClock};
use psm_core::SolverConfig;

/// The application, its tick clock and its plant.
pub struct Standalone<'w, F: Flash, const K: usize> {
    /// The device application.
    pub app: App<F, K>,
    /// The plant, built from the first basis the application activates.
    pub plant: Option<GridPlant<'w>>,
    walls: Option<&'w mut [bool]>,
    clock: TickClock,
}

impl<'w, F: Flash, const K: usize> Standalone<'w, F, K> {
    /// Boots the application on `flash` with the default solver and budget; `walls` is the
    /// plant's wall grid, which must hold the map of the basis (width × height cells).
    pub fn boot(flash: F, walls: &'w mut [bool]) -> Self {
        Standalone {
            app: App::boot(flash, SolverConfig::DEFAULT, Budget::DEFAULT),
            plant: None,
            walls: Some(walls),
            clock: TickClock(0),
        }
    }

    /// One tick: link, verification and solver work, then one action on the plant (none
    /// before there is a plant). A basis activated by the tick gives the plant its map.
    pub fn step(&mut self, link: &mut impl Link) -> TickReport {
        let report = tick_plant(&mut self.app, link, &mut self.plant, &self.clock);
        self.clock.0 = self.clock.0.wrapping_add(1);
        if self.plant.is_none() {
            if let Some(artifact) = self.app.artifact() {
                self.plant = self
                    .walls
                    .take()
                    .and_then(|walls| GridPlant::of_artifact(&artifact, walls, 1));
            }
        }
        report
    }
}

#[cfg(not(target_os = "none"))]
pub use socket::{serve, TcpLink};

#[cfg(not(target_os = "none"))]
mod socket {
    use super::Standalone;
    use crate::flash::SimFlash;
    use crate::hal::Link;
    use std::io::{ErrorKind, Read, Write};
    use std::net::{TcpListener, TcpStream};
    use std::time::Duration;

    /// Pages of 4 KiB of the served device's flash: two 1 MiB slots, as on QEMU.
    const PAGES: usize = 512;

    /// Cells of the served device's plant map at most.
    const MAX_CELLS: usize = 4096;

    /// A connected socket as the device's link: reads never block, writes wait until sent.
    pub struct TcpLink {
        stream: TcpStream,
        received: Vec<u8>,
        at: usize,
        closed: bool,
    }

    impl TcpLink {
        /// A link over `stream`, which is switched to non-blocking reads.
        pub fn new(stream: TcpStream) -> std::io::Result<Self> {
            stream.set_nonblocking(true)?;
            Ok(TcpLink {
                stream,
                received: Vec::new(),
                at: 0,
                closed: false,
            })
        }

        /// Whether the peer closed the connection (or it failed).
        pub fn closed(&self) -> bool {
            self.closed
        }
    }

    impl Link for TcpLink {
        fn read_byte(&mut self) -> Option<u8> {
            if self.at == self.received.len() {
                let mut buf = [0u8; 4096];
                match self.stream.read(&mut buf) {
                    Ok(0) => self.closed = true,
                    Ok(n) => {
                        self.received = buf.get(..n).unwrap_or_default().to_vec();
                        self.at = 0;
                    }
                    Err(e) if e.kind() == ErrorKind::WouldBlock => {}
                    Err(_) => self.closed = true,
                }
            }
            let byte = self.received.get(self.at).copied();
            self.at += usize::from(byte.is_some());
            byte
        }

        fn write(&mut self, bytes: &[u8]) {
            let sent = self
                .stream
                .set_nonblocking(false)
                .and_then(|()| self.stream.write_all(bytes))
                .and_then(|()| self.stream.set_nonblocking(true));
            self.closed |= sent.is_err();
        }
    }

    /// Serves a device for bases of dimension `K`, booted on empty flash, to the connections of
    /// `listener` one after another (the device keeps its state across them); returns when
    /// the listener fails. A tick that read nothing is followed by a pause of 200 µs.
    pub fn serve<const K: usize>(listener: &TcpListener) -> std::io::Result<()> {
        let flash = SimFlash::new(4096, PAGES).map_err(|e| std::io::Error::other(e.to_string()))?;
        let mut walls = vec![true; MAX_CELLS];
        let mut device = Standalone::<_, K>::boot(flash, &mut walls);
        for stream in listener.incoming() {
            let mut link = TcpLink::new(stream?)?;
            while !link.closed() {
                if device.step(&mut link).link_bytes == 0 {
                    std::thread::sleep(Duration::from_micros(200));
                }
            }
        }
        Ok(())
    }
}
