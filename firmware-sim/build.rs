//! Puts a `memory.x` on the linker search path for the bare-metal targets (cortex-m-rt's
//! `link.x` includes it): QEMU's mps2-an386 layout (`memory.x`) for the device binaries, or the
//! nRF52840's (`examples/nrf52840/memory.x`) with the `board-nrf52840` feature, which is for
//! the board example only (the QEMU binaries are built without it).

use std::path::PathBuf;

fn main() {
    println!("cargo:rerun-if-changed=memory.x");
    println!("cargo:rerun-if-changed=examples/nrf52840/memory.x");
    println!("cargo:rerun-if-changed=device/basis.psm");
    if std::env::var("CARGO_CFG_TARGET_OS").as_deref() != Ok("none") {
        return;
    }
    let memory = if std::env::var_os("CARGO_FEATURE_BOARD_NRF52840").is_some() {
        "examples/nrf52840/memory.x"
    } else {
        "memory.x"
    };
    let out = PathBuf::from(std::env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    std::fs::copy(memory, out.join("memory.x")).expect("memory.x is readable");
    println!("cargo:rustc-link-search={}", out.display());
}
