//! Link-time proof that the core's decode, solve and act paths cannot panic.
//!
//! The panic handler calls a function that exists nowhere, so the link (`--profile
//! firmware`) for `thumbv7em-none-eabihf` fails if any panicking branch survives optimization
//! (the `panic-never` technique). Inputs come through `black_box` so that nothing is
//! constant-folded away: the proof covers arbitrary artifact bytes and rewards.
//! Build: `cargo build --profile firmware -p firmware-sim --bin panic-never --features panic-never
//! --target thumbv7em-none-eabihf`.
#![cfg_attr(target_os = "none", no_std, no_main)]

#[cfg(not(target_os = "none"))]
compile_error!("panic-never is a bare-metal link check: build it for thumbv7em-none-eabihf");

#[cfg(target_os = "none")]
mod device {
    use core::hint::black_box;
    use cortex_m_rt::entry;
    use firmware_sim::reference::{ARTIFACT, K};
    use psm_core::{greedy_action, Artifact, Reward, Solver, SolverConfig};

    /// Results go to RAM through volatile writes, so the work is not optimized out.
    static mut SINK: [usize; 2] = [0; 2];

    #[entry]
    fn main() -> ! {
        let bytes: &[u8] = black_box(ARTIFACT);
        let rewards: [(u16, f32); 3] = black_box([(3, 1.0), (40, 0.5), (17, -1.0)]);
        let dense: [f32; 8] = black_box([0.0, 1.0, 0.0, 0.0, -0.5, 0.0, 0.0, 0.0]);
        let mut solver = Solver::<K>::new();
        let mut checksum = 0usize;
        if let Ok(artifact) = Artifact::decode(bytes) {
            for reward in [Reward::Sparse(&rewards), Reward::Dense(&dense)] {
                let solved = solver.solve(&artifact, &reward, &SolverConfig::DEFAULT);
                if let Ok(solution) = solved {
                    for s in 0..artifact.n_states() {
                        if let Some(a) = greedy_action(&artifact, &solution.w, &reward, s) {
                            checksum = checksum.wrapping_add(a);
                        }
                    }
                }
            }
        }
        // SAFETY: single-threaded bare metal; nothing else touches SINK.
        unsafe { core::ptr::write_volatile(core::ptr::addr_of_mut!(SINK[0]), checksum) };
        loop {
            cortex_m::asm::wfi();
        }
    }

    extern "C" {
        /// Deliberately undefined: referencing it makes any surviving panic a link error.
        fn psm_core_has_a_panicking_path() -> !;
    }

    #[panic_handler]
    fn panic(_: &core::panic::PanicInfo<'_>) -> ! {
        // SAFETY: never called when the link succeeds, which is the point of this binary.
        unsafe { psm_core_has_a_panicking_path() }
    }
}
