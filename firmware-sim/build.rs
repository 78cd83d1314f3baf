//! Puts a `memory.x` and the `slots.x` it includes on the linker search path for the bare-metal
//! targets (cortex-m-rt's `link.x` includes `memory.x`): QEMU's mps2-an386 layout (`memory.x`)
//! by default, the 1 MiB-flash profile on the same machine (`memory-1mib.x`) with the
//! `flash-1mib` feature, QEMU's micro:bit (`memory-microbit.x`, nRF51822, `thumbv6m-none-eabi`)
//! with the `microbit` feature, or the nRF52840's (`examples/nrf52840/memory.x`) with the
//! `board-nrf52840` feature, which is for the board example only.

use std::path::PathBuf;

fn main() {
    let layouts = [
        ("CARGO_FEATURE_FLASH_1MIB", "memory-1mib.x"),
        ("CARGO_FEATURE_MICROBIT", "memory-microbit.x"),
        ("CARGO_FEATURE_BOARD_NRF52840", "examples/nrf52840/memory.x"),
    ];
    for file in ["memory.x", "slots.x"]
        .iter()
        .chain(layouts.iter().map(|(_, f)| f))
    {
        println!("cargo:rerun-if-changed={file}");
    }
    println!("cargo:rerun-if-changed=device");
    if std::env::var("CARGO_CFG_TARGET_OS").as_deref() != Ok("none") {
        return;
    }
    let chosen: Vec<&str> = layouts
        .iter()
        .filter(|(feature, _)| std::env::var_os(feature).is_some())
        .map(|&(_, file)| file)
        .collect();
    let memory = match chosen.as_slice() {
        [] => "memory.x",
        [one] => one,
        _ => panic!("the features flash-1mib, microbit and board-nrf52840 exclude each other"),
    };
    let thumbv6m = std::env::var("TARGET").is_ok_and(|t| t.starts_with("thumbv6m"));
    if thumbv6m != (memory == "memory-microbit.x") {
        panic!("the microbit feature and the thumbv6m-none-eabi target go together");
    }
    let out = PathBuf::from(std::env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    std::fs::copy(memory, out.join("memory.x")).expect("memory.x is readable");
    std::fs::copy("slots.x", out.join("slots.x")).expect("slots.x is readable");
    println!("cargo:rustc-link-search={}", out.display());
}
