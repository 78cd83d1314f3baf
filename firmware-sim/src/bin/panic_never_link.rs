//! Link-time proof that the firmware's untrusted-input paths cannot panic: link bytes, flash.
//!
//! The same `panic-never` technique as `panic_never.rs` (a panic handler that calls an
//! undefined symbol, so the link (`--profile firmware`) for `thumbv7em-none-eabihf` fails if
//! any panicking branch survives optimization), over the device application instead of the
//! core alone:
//! [`App::boot`] runs [`firmware_sim::storage::Storage::boot`] on a flash image, and
//! [`App::tick`] pushes the link's bytes through a `Deframer`, decodes every payload as a
//! request, handles it (task, upload chunks into the other slot, commit and its verification,
//! status) and encodes the reply. The image, its page size, the link bytes, the sensor
//! reading and the clock all come through `black_box`, so the proof covers arbitrary values of
//! each. Build: `cargo build --profile firmware -p firmware-sim --bin panic-never-link --features
//! panic-never --target thumbv7em-none-eabihf`.
#![cfg_attr(target_os = "none", no_std, no_main)]

#[cfg(not(target_os = "none"))]
compile_error!("panic-never-link is a bare-metal link check: build it for thumbv7em-none-eabihf");

#[cfg(target_os = "none")]
mod device {
    use core::hint::black_box;
    use cortex_m_rt::entry;
    use firmware_sim::app::{App, Budget};
    use firmware_sim::flash::MemFlash;
    use firmware_sim::hal::{Actuator, Clock, Link, Sensor};
    use psm_core::{Artifact, SolverConfig};

    /// The basis dimension the application is built for (any `K` proves the same paths).
    const K: usize = 8;

    /// The flash image the storage boots on: two slots of a few pages.
    static mut FLASH: [u8; 4096] = [0xFF; 4096];

    /// Bytes "received" on the link, read back through `black_box`.
    static LINE: [u8; 512] = [0; 512];

    /// Results go to RAM through volatile writes, so the work is not optimized out.
    static mut SINK: [usize; 2] = [0; 2];

    /// A link that delivers `black_box`ed bytes and sinks what the device writes.
    struct Line<'a> {
        bytes: &'a [u8],
        at: usize,
        written: usize,
    }

    impl Link for Line<'_> {
        fn read_byte(&mut self) -> Option<u8> {
            let byte = self.bytes.get(self.at).copied();
            self.at += 1;
            byte
        }

        fn write(&mut self, bytes: &[u8]) {
            self.written = self
                .written
                .wrapping_add(black_box(bytes).iter().map(|&b| usize::from(b)).sum());
        }
    }

    /// A sensor, an actuator and a clock whose values are opaque to the optimizer.
    struct Board {
        actions: usize,
    }

    impl Sensor for Board {
        fn cell(&mut self) -> Option<(u16, u16)> {
            black_box(Some((3, 4)))
        }
    }

    impl Actuator for Board {
        fn apply(&mut self, action: usize) {
            self.actions = self.actions.wrapping_add(action);
        }
    }

    impl Clock for Board {
        fn now(&self) -> u32 {
            black_box(7)
        }
    }

    #[entry]
    fn main() -> ! {
        // SAFETY: single-threaded bare metal; this is the only reference ever made to FLASH.
        let image: &mut [u8] = black_box(unsafe { &mut *core::ptr::addr_of_mut!(FLASH) });
        let mut checksum = 0usize;
        if let Ok(flash) = MemFlash::new(image, black_box(256)) {
            let budget = black_box(Budget::DEFAULT);
            let mut app = App::<_, K>::boot(flash, SolverConfig::DEFAULT, budget);
            if let Some(bytes) = app.storage().active_bytes() {
                if let Ok(artifact) = Artifact::reopen(bytes) {
                    checksum = checksum.wrapping_add(artifact.n_rows());
                }
            }
            let mut line = Line {
                bytes: black_box(&LINE[..]),
                at: 0,
                written: 0,
            };
            let (mut sensor, mut actuator, clock) = (
                Board { actions: 0 },
                Board { actions: 0 },
                Board { actions: 0 },
            );
            for _ in 0..black_box(4) {
                let report = app.tick(&mut line, &mut sensor, &mut actuator, &clock);
                checksum = checksum.wrapping_add(report.action);
            }
            checksum = checksum
                .wrapping_add(line.written)
                .wrapping_add(actuator.actions);
        }
        // SAFETY: single-threaded bare metal; nothing else touches SINK.
        unsafe { core::ptr::write_volatile(core::ptr::addr_of_mut!(SINK[0]), checksum) };
        loop {
            cortex_m::asm::wfi();
        }
    }

    extern "C" {
        /// Deliberately undefined: referencing it makes any surviving panic a link error.
        fn firmware_has_a_panicking_path() -> !;
    }

    #[panic_handler]
    fn panic(_: &core::panic::PanicInfo<'_>) -> ! {
        // SAFETY: never called when the link succeeds, which is the point of this binary.
        unsafe { firmware_has_a_panicking_path() }
    }
}
