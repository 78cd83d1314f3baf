//! The device application on a serial line, booting on empty flash slots: `psm device` uploads
//! a basis and sends tasks to it, and it drives the simulated grid plant of the basis's map.
//!
//! On `thumbv7em-none-eabihf` this is a firmware image for QEMU's `mps2-an386` board that
//! speaks the framed protocol on the CMSDK UART0 (QEMU's first `-serial`):
//! `qemu-system-arm -machine mps2-an386 -cpu cortex-m4 -nographic -semihosting-config
//! enable=on,target=native -serial tcp:127.0.0.1:4444,server=on,wait=off -kernel IMAGE`, then
//! `psm device upload firmware-sim/device/basis.psm --tcp 127.0.0.1:4444`. On the host it serves
//! the same device on a TCP port (`cargo run -p firmware-sim --bin serial-device --
//! 127.0.0.1:4444`).
#![cfg_attr(target_os = "none", no_std, no_main)]

#[cfg(not(target_os = "none"))]
fn main() -> std::process::ExitCode {
    use firmware_sim::reference::K;
    use std::process::ExitCode;
    let addr = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "127.0.0.1:4444".into());
    let listener = match std::net::TcpListener::bind(&addr) {
        Ok(listener) => listener,
        Err(e) => {
            eprintln!("error: cannot listen on {addr}: {e}");
            return ExitCode::FAILURE;
        }
    };
    eprintln!("serial-device: k = {K}, empty flash, serving on tcp {addr}");
    match firmware_sim::standalone::serve::<K>(&listener) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(target_os = "none")]
mod device {
    //! The Cortex-M4 side: the CMSDK UART as an `embedded-io` port, a millisecond SysTick
    //! clock, and the main loop.

    use core::convert::Infallible;
    use core::fmt::Write as _;
    use core::sync::atomic::{AtomicU32, Ordering};
    use cortex_m::peripheral::syst::SystClkSource;
    use cortex_m_rt::{entry, exception};
    use cortex_m_semihosting::{debug, hio};
    use embedded_io::{ErrorType, Read, ReadReady, Write, WriteReady};
    use firmware_sim::flash::MemFlash;
    use firmware_sim::io_link::IoLink;
    use firmware_sim::reference::K;
    use firmware_sim::standalone::Standalone;

    /// UART0 of the mps2-an386 board.
    const UART0: usize = 0x4000_4000;
    const DATA: usize = 0x00;
    const STATE: usize = 0x04;
    const CTRL: usize = 0x08;
    const BAUDDIV: usize = 0x10;
    const STATE_TX_FULL: u32 = 1 << 0;
    const STATE_RX_FULL: u32 = 1 << 1;
    const CTRL_TX_ENABLE: u32 = 1 << 0;
    const CTRL_RX_ENABLE: u32 = 1 << 1;
    const CTRL_RX_INTERRUPT: u32 = 1 << 3;
    const INTCLEAR: usize = 0x0C;
    const INT_RX: u32 = 1 << 1;
    /// The 25 MHz peripheral clock divided down to 115200 baud (QEMU sends at any rate).
    const BAUD_DIVISOR: u32 = 25_000_000 / 115_200;

    /// SysTick reload for one interrupt per millisecond at the 25 MHz core clock.
    const RELOAD_1MS: u32 = 25_000 - 1;
    /// Milliseconds between two ticks while the link is quiet: the plant's 50 Hz step.
    const STEP_MS: u32 = 20;

    /// Bytes per page of the basis flash, and its size: two 1 MiB slots.
    const SLOT_PAGE_BYTES: usize = 4096;
    const SLOTS_BYTES: usize = 2 << 20;
    /// Cells of the plant's map at most.
    const MAX_CELLS: usize = 1024;
    /// Bytes of the link's receive and transmit queues.
    const LINK_QUEUE: usize = 1024;

    static MILLIS: AtomicU32 = AtomicU32::new(0);

    /// The basis flash: the upper 2 MiB of SSRAM1 (`.slots` in memory.x), never initialized.
    #[link_section = ".slots"]
    static mut SLOTS: [u8; SLOTS_BYTES] = [0; SLOTS_BYTES];

    #[exception]
    fn SysTick() {
        MILLIS.fetch_add(1, Ordering::Relaxed);
    }

    /// UART0's receive interrupt, number 0 on the mps2-an386.
    #[derive(Clone, Copy)]
    struct UartRx;

    // SAFETY: 0 is UART0's receive interrupt on this board.
    unsafe impl cortex_m::interrupt::InterruptNumber for UartRx {
        fn number(self) -> u16 {
            0
        }
    }

    /// Every device interrupt; only UART0's receive interrupt is enabled. It is acknowledged
    /// here and has woken the main loop.
    #[exception]
    unsafe fn DefaultHandler(_irqn: i16) {
        Uart::set(INTCLEAR, INT_RX);
    }

    /// The CMSDK APB UART at [`UART0`], one byte each way at a time.
    struct Uart;

    impl Uart {
        /// Sets the baud divisor, enables the transmitter, the receiver and its interrupt (which
        /// only wakes the core: the main loop reads the byte).
        fn enable() -> Uart {
            Uart::set(BAUDDIV, BAUD_DIVISOR);
            Uart::set(CTRL, CTRL_TX_ENABLE | CTRL_RX_ENABLE | CTRL_RX_INTERRUPT);
            // SAFETY: the handler of this interrupt only acknowledges it.
            unsafe { cortex_m::peripheral::NVIC::unmask(UartRx) };
            Uart
        }

        fn set(offset: usize, value: u32) {
            // SAFETY: a register of UART0, which only this module touches.
            unsafe { core::ptr::write_volatile((UART0 + offset) as *mut u32, value) }
        }

        fn get(offset: usize) -> u32 {
            // SAFETY: as in `set`.
            unsafe { core::ptr::read_volatile((UART0 + offset) as *const u32) }
        }
    }

    impl ErrorType for Uart {
        type Error = Infallible;
    }

    impl ReadReady for Uart {
        fn read_ready(&mut self) -> Result<bool, Infallible> {
            Ok(Uart::get(STATE) & STATE_RX_FULL != 0)
        }
    }

    impl Read for Uart {
        fn read(&mut self, buf: &mut [u8]) -> Result<usize, Infallible> {
            let Some(slot) = buf.first_mut() else {
                return Ok(0);
            };
            while Uart::get(STATE) & STATE_RX_FULL == 0 {}
            *slot = Uart::get(DATA) as u8;
            Ok(1)
        }
    }

    impl WriteReady for Uart {
        fn write_ready(&mut self) -> Result<bool, Infallible> {
            Ok(Uart::get(STATE) & STATE_TX_FULL == 0)
        }
    }

    impl Write for Uart {
        fn write(&mut self, buf: &[u8]) -> Result<usize, Infallible> {
            let Some(&byte) = buf.first() else {
                return Ok(0);
            };
            while Uart::get(STATE) & STATE_TX_FULL != 0 {}
            Uart::set(DATA, u32::from(byte));
            Ok(1)
        }

        fn flush(&mut self) -> Result<(), Infallible> {
            while Uart::get(STATE) & STATE_TX_FULL != 0 {}
            Ok(())
        }
    }

    #[entry]
    fn main() -> ! {
        if let Some(mut p) = cortex_m::Peripherals::take() {
            p.SYST.set_clock_source(SystClkSource::Core);
            p.SYST.set_reload(RELOAD_1MS);
            p.SYST.clear_current();
            p.SYST.enable_interrupt();
            p.SYST.enable_counter();
        }
        // SAFETY: the only reference ever made to SLOTS, taken once here at reset.
        let slots = unsafe { &mut *core::ptr::addr_of_mut!(SLOTS) };
        let Ok(flash) = MemFlash::new(slots, SLOT_PAGE_BYTES) else {
            fail("the slots are not a whole number of pages");
        };
        let mut walls = [true; MAX_CELLS];
        let mut device = Standalone::<_, K>::boot(flash, &mut walls);
        let mut link = IoLink::<_, LINK_QUEUE>::new(Uart::enable());
        if let Ok(mut out) = hio::hstdout() {
            let _ = writeln!(
                out,
                "serial-device: k = {K}, empty flash, protocol on UART0"
            );
        }
        // A tick whenever a frame is complete (so an upload runs at the link's speed) or the
        // receive queue is full, else one every STEP_MS.
        let mut last = MILLIS.load(Ordering::Relaxed);
        loop {
            link.poll();
            let now = MILLIS.load(Ordering::Relaxed);
            if link.delimiters() > 0
                || link.received() == LINK_QUEUE
                || now.wrapping_sub(last) >= STEP_MS
            {
                device.step(&mut link);
                last = now;
            } else if link.queued() == 0 {
                // Sleep until the next byte or millisecond: a core that polls the UART back to
                // back leaves QEMU's I/O thread too little time to deliver bytes. With
                // interrupts masked, a byte that arrived since the poll still ends the wait.
                cortex_m::interrupt::free(|_| {
                    if Uart::get(STATE) & STATE_RX_FULL == 0 {
                        cortex_m::asm::wfi();
                    }
                });
            }
        }
    }

    /// Reports `why` through semihosting and exits with failure.
    fn fail(why: &str) -> ! {
        if let Ok(mut out) = hio::hstdout() {
            let _ = writeln!(out, "serial-device: {why}");
        }
        debug::exit(debug::EXIT_FAILURE);
        loop {
            cortex_m::asm::wfi();
        }
    }

    #[panic_handler]
    fn panic(_: &core::panic::PanicInfo<'_>) -> ! {
        fail("panic")
    }
}
