//! Sets `cfg(psm_dsp)` on targets with the Armv7E-M DSP extension (Cortex-M4, M7), whose
//! dual multiply-accumulate runs the fixed-point row pass (`src/fixed.rs`). Stable Rust has no
//! `target_feature = "dsp"` cfg, so the target's name decides.

fn main() {
    println!("cargo::rustc-check-cfg=cfg(psm_dsp)");
    println!("cargo::rerun-if-changed=build.rs");
    let target = std::env::var("TARGET").unwrap_or_default();
    if target.starts_with("thumbv7em") {
        println!("cargo::rustc-cfg=psm_dsp");
    }
}
