//! The device application on an nRF52840 (the nRF52840 DK, no SoftDevice): the basis slots
//! in the chip's flash through nrf-hal's NVMC driver, the host link on UARTE0 (115200 baud,
//! 8N1, TXD P0.06 and RXD P0.08: the DK's USB virtual COM port), and a 100 Hz control tick
//! from TIMER0.
//!
//! Until you wire your own sensor and actuator, the robot is simulated on the chip: it stands
//! in a cell of the active basis's map and moves one cell per tick, refused by walls (cells
//! that are not states of the basis). Build with
//! `cargo build --profile firmware -p firmware-sim --example nrf52840 --features board-nrf52840 --target thumbv7em-none-eabihf`;
//! the README's "On your board" section says how to flash it and talk to it.
#![cfg_attr(target_os = "none", no_std)]
#![cfg_attr(target_os = "none", no_main)]

/// On the host there is nothing to run: the example exists for the board.
#[cfg(not(target_os = "none"))]
fn main() {
    eprintln!("the nrf52840 example runs on the board: build it for thumbv7em-none-eabihf");
}

#[cfg(target_os = "none")]
mod board {
    use core::ptr::{addr_of, addr_of_mut};
    use cortex_m_rt::entry;
    use embedded_io::{ErrorType, Write, WriteReady};
    use firmware_sim::app::{App, Budget};
    use firmware_sim::hal::{Reading, Recorded};
    use firmware_sim::io_link::{Duplex, IoLink};
    use firmware_sim::norflash::MappedNorFlash;
    use firmware_sim::reference::K;
    use firmware_sim::sim::rig::TickClock;
    use firmware_sim::MOVES;
    use nrf52840_hal::gpio::{p0, Level};
    use nrf52840_hal::nvmc::Nvmc;
    use nrf52840_hal::pac::{self, UARTE0};
    use nrf52840_hal::timer::Timer;
    use nrf52840_hal::uarte::{self, Baudrate, Parity, Uarte, UarteTx};
    use psm_core::SolverConfig;

    /// The two basis slots: the 928 KiB region `SLOTS` of `memory.x`.
    const SLOTS_BYTES: usize = 928 * 1024;
    /// TIMER0 counts at 1 MHz: one control tick every 10 ms.
    const TICK_MICROS: u32 = 10_000;
    /// Bytes the link queues each way (a reply frame is at most a few hundred).
    const LINK_QUEUE: usize = 1024;
    /// The robot's cell at boot.
    const HOME: (u16, u16) = (1, 1);

    #[link_section = ".slots"]
    static mut SLOTS: [u8; SLOTS_BYTES] = [0; SLOTS_BYTES];

    /// nrf-hal 0.19's UARTE transmitter made safe to write between transfers.
    ///
    /// Its `write` appends to the buffer of a transfer that has ended and then recycles that
    /// buffer, losing the new bytes, unless a `flush` cleaned the ended transfer up first. This
    /// calls that `flush` before every write (it returns at once: the transfer has ended, as
    /// `write_ready` said), and after the write waits the few cycles until the UARTE reports
    /// the new transfer started (as the HAL's receiver does after starting a read), so the next
    /// `write_ready` cannot mistake it for an idle one.
    struct Transmitter(UarteTx<UARTE0>);

    impl ErrorType for Transmitter {
        type Error = uarte::Error;
    }

    impl WriteReady for Transmitter {
        fn write_ready(&mut self) -> Result<bool, uarte::Error> {
            self.0.write_ready()
        }
    }

    impl Write for Transmitter {
        fn write(&mut self, buf: &[u8]) -> Result<usize, uarte::Error> {
            self.0.flush()?;
            let n = self.0.write(buf)?;
            // SAFETY: a read of an event register, which the HAL's transmitter also polls.
            let uarte = unsafe { &*UARTE0::ptr() };
            while n > 0 && uarte.events_txstarted.read().bits() == 0 {
                core::hint::spin_loop();
            }
            Ok(n)
        }

        fn flush(&mut self) -> Result<(), uarte::Error> {
            self.0.flush()
        }
    }

    /// The cell one `action` from `cell`, or `cell` when that is not a state of the active
    /// basis (or there is none).
    fn step<F: firmware_sim::flash::Flash>(
        app: &App<F, K>,
        cell: (u16, u16),
        action: usize,
    ) -> (u16, u16) {
        let (dr, dc) = MOVES.get(action).copied().unwrap_or((0, 0));
        let next = (
            cell.0.wrapping_add_signed(dr as i16),
            cell.1.wrapping_add_signed(dc as i16),
        );
        match app.artifact().and_then(|a| a.state_at(next.0, next.1)) {
            Some(_) => next,
            None => cell,
        }
    }

    #[entry]
    fn main() -> ! {
        let p = pac::Peripherals::take().expect("peripherals are taken once, here");

        // Flash: nrf-hal's NVMC driver over the slots, read in place where the chip maps them.
        let mapped: *const [u8] = addr_of!(SLOTS);
        // SAFETY: the only reference made to SLOTS, taken once here at reset.
        let slots: &'static mut [u8] = unsafe { &mut *addr_of_mut!(SLOTS) };
        let nvmc = Nvmc::new(p.NVMC, slots);
        // SAFETY: `mapped` is the memory the NVMC driver erases and programs, at the address
        // the chip maps it, for the program's life; nothing else writes it. The driver touches
        // it only inside its own calls, which need the adapter borrowed mutably, so no read of
        // `mapped` overlaps them.
        let flash = unsafe { MappedNorFlash::new(nvmc, mapped) }
            .expect("4 KiB NVMC pages and word writes suit the adapter");

        // Link: UARTE0 on the DK's virtual COM port pins, no flow control.
        let port0 = p0::Parts::new(p.P0);
        let pins = uarte::Pins {
            txd: port0.p0_06.into_push_pull_output(Level::High).degrade(),
            rxd: port0.p0_08.into_floating_input().degrade(),
            cts: None,
            rts: None,
        };
        let uarte = Uarte::new(p.UARTE0, pins, Parity::EXCLUDED, Baudrate::BAUD115200);
        let tx_buf = cortex_m::singleton!(: [u8; 64] = [0; 64]).expect("taken once");
        let rx_buf = cortex_m::singleton!(: [u8; 1] = [0; 1]).expect("taken once");
        let (tx, rx) = uarte
            .split(tx_buf, rx_buf)
            .expect("the buffers suit EasyDMA");
        let mut link = IoLink::<_, LINK_QUEUE>::new(Duplex {
            rx,
            tx: Transmitter(tx),
        });

        // Clock: TIMER0 restarts every tick; the application counts ticks.
        let mut timer = Timer::periodic(p.TIMER0);
        timer.start(TICK_MICROS);
        let mut clock = TickClock(0);

        let mut app = App::<_, K>::boot(flash, SolverConfig::DEFAULT, Budget::DEFAULT);
        let mut robot = HOME;
        loop {
            // Between ticks, keep the UARTE's few bytes of buffer drained and fed.
            while !timer.reset_if_finished() {
                link.poll();
            }
            let mut action = Recorded(None);
            app.tick(&mut link, &mut Reading(Some(robot)), &mut action, &clock);
            if let Some(action) = action.0 {
                robot = step(&app, robot, action);
            }
            clock.0 = clock.0.wrapping_add(1);
        }
    }

    /// A panic resets the chip, which boots on the newest basis that verifies.
    #[panic_handler]
    fn panic(_: &core::panic::PanicInfo<'_>) -> ! {
        cortex_m::peripheral::SCB::sys_reset()
    }
}
