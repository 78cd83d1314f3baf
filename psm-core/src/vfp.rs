//! The solver's `f32` inner loops on the Cortex-M4F's FPU (`thumbv7em-none-eabihf`), four
//! entries per step with multi-register loads, as naked functions: the procedure call standard
//! lets them use `s0`–`s15` and `r0`–`r3`, `r12` freely, which an inline `asm!` block cannot
//! declare on a single-precision FPU. Each performs the same `f32` operations in the same order
//! as the portable loop it replaces (`VMLA`/`VMLS` round the product, then the sum, as separate
//! operations do), so results are bit for bit those of the host. The `.fpu` directive names the
//! FPU to the assembler, which does not see the target's features in a naked function.

/// `((a₀ + a₁) + a₂) + a₃` of the four lanes `a_l = Σᵢ q[4i + l] · w[4i + l]` (`i < blocks`,
/// each accumulated from `0.0` in order), `q` as `i8`.
///
/// # Safety
/// `q` must be valid for `4·blocks` bytes, `w` for `4·blocks` `f32` (4-byte aligned), and
/// `blocks ≥ 1`.
#[unsafe(naked)]
pub(crate) unsafe extern "C" fn dot_lanes(q: *const u8, w: *const f32, blocks: usize) -> f32 {
    // SAFETY (of the body): reads only what the caller's contract names; r4, r5 are saved and
    // restored, the rest are caller-saved.
    core::arch::naked_asm!(
        ".fpu fpv4-sp-d16",
        "push {{r4, r5}}",
        "movs r4, #0",
        "vmov s0, s1, r4, r4",
        "vmov s2, s3, r4, r4",
        "2:",
        "ldr r12, [r0], #4",
        "sxtb r4, r12",
        "sxtb r5, r12, ror #8",
        "vmov s4, s5, r4, r5",
        "sxtb r4, r12, ror #16",
        "asr r5, r12, #24",
        "vmov s6, s7, r4, r5",
        "vcvt.f32.s32 s4, s4",
        "vcvt.f32.s32 s5, s5",
        "vcvt.f32.s32 s6, s6",
        "vcvt.f32.s32 s7, s7",
        "vldmia r1!, {{s8-s11}}",
        "vmla.f32 s0, s4, s8",
        "vmla.f32 s1, s5, s9",
        "vmla.f32 s2, s6, s10",
        "vmla.f32 s3, s7, s11",
        "subs r2, r2, #1",
        "bne 2b",
        "vadd.f32 s0, s0, s1",
        "vadd.f32 s0, s0, s2",
        "vadd.f32 s0, s0, s3",
        "pop {{r4, r5}}",
        "bx lr",
    )
}

/// `s − a₀b₀ − a₁b₁ − … − a_{n−1}b_{n−1}`, one product at a time in order (four per step,
/// then the remainder one by one).
///
/// # Safety
/// `a` and `b` must be valid for `n` `f32` each (4-byte aligned).
#[unsafe(naked)]
pub(crate) unsafe extern "C" fn sub_products(
    s: f32,
    a: *const f32,
    b: *const f32,
    n: usize,
) -> f32 {
    // SAFETY (of the body): reads only what the caller's contract names; uses caller-saved
    // registers only.
    core::arch::naked_asm!(
        ".fpu fpv4-sp-d16",
        "lsrs r3, r2, #2",
        "beq 3f",
        "2:",
        "vldmia r0!, {{s2-s5}}",
        "vldmia r1!, {{s6-s9}}",
        "vmls.f32 s0, s2, s6",
        "vmls.f32 s0, s3, s7",
        "vmls.f32 s0, s4, s8",
        "vmls.f32 s0, s5, s9",
        "subs r3, r3, #1",
        "bne 2b",
        "3:",
        "ands r2, r2, #3",
        "beq 5f",
        "4:",
        "vldmia r0!, {{s2}}",
        "vldmia r1!, {{s6}}",
        "vmls.f32 s0, s2, s6",
        "subs r2, r2, #1",
        "bne 4b",
        "5:",
        "bx lr",
    )
}

/// `y[j] += alpha · x[j]` for `j < n` (four entries per step, then the remainder one by one).
///
/// # Safety
/// `y` must be valid for reads and writes of `n` `f32`, `x` for reads of `n` (both 4-byte
/// aligned, not overlapping).
#[unsafe(naked)]
pub(crate) unsafe extern "C" fn add_scaled(alpha: f32, y: *mut f32, x: *const f32, n: usize) {
    // SAFETY (of the body): reads and writes only what the caller's contract names; uses
    // caller-saved registers only.
    core::arch::naked_asm!(
        ".fpu fpv4-sp-d16",
        "lsrs r3, r2, #2",
        "beq 3f",
        "2:",
        "vldmia r1!, {{s2-s5}}",
        "vldm r0, {{s6-s9}}",
        "vmla.f32 s6, s0, s2",
        "vmla.f32 s7, s0, s3",
        "vmla.f32 s8, s0, s4",
        "vmla.f32 s9, s0, s5",
        "vstmia r0!, {{s6-s9}}",
        "subs r3, r3, #1",
        "bne 2b",
        "3:",
        "ands r2, r2, #3",
        "beq 5f",
        "4:",
        "vldmia r1!, {{s2}}",
        "vldr s6, [r0]",
        "vmla.f32 s6, s0, s2",
        "vstmia r0!, {{s6}}",
        "subs r2, r2, #1",
        "bne 4b",
        "5:",
        "bx lr",
    )
}

/// `acc[j] += alpha · q[j]` over `4·blocks` entries, `q` as `i8`.
///
/// # Safety
/// `acc` must be valid for reads and writes of `4·blocks` `f32` (4-byte aligned), `q` for
/// reads of `4·blocks` bytes, and `blocks ≥ 1`.
#[unsafe(naked)]
pub(crate) unsafe extern "C" fn add_row(alpha: f32, acc: *mut f32, q: *const u8, blocks: usize) {
    // SAFETY (of the body): reads and writes only what the caller's contract names; r4, r5
    // are saved and restored, the rest are caller-saved.
    core::arch::naked_asm!(
        ".fpu fpv4-sp-d16",
        "push {{r4, r5}}",
        "2:",
        "ldr r12, [r1], #4",
        "sxtb r4, r12",
        "sxtb r5, r12, ror #8",
        "vmov s2, s3, r4, r5",
        "sxtb r4, r12, ror #16",
        "asr r5, r12, #24",
        "vmov s4, s5, r4, r5",
        "vcvt.f32.s32 s2, s2",
        "vcvt.f32.s32 s3, s3",
        "vcvt.f32.s32 s4, s4",
        "vcvt.f32.s32 s5, s5",
        "vldm r0, {{s6-s9}}",
        "vmla.f32 s6, s0, s2",
        "vmla.f32 s7, s0, s3",
        "vmla.f32 s8, s0, s4",
        "vmla.f32 s9, s0, s5",
        "vstmia r0!, {{s6-s9}}",
        "subs r2, r2, #1",
        "bne 2b",
        "pop {{r4, r5}}",
        "bx lr",
    )
}

/// `√x`, correctly rounded (`VSQRT`), as libm's `sqrtf`.
///
/// # Safety
/// None beyond the call: it reads `s0` and writes `s0`.
#[unsafe(naked)]
pub(crate) unsafe extern "C" fn sqrt(x: f32) -> f32 {
    // SAFETY (of the body): one FPU instruction on the argument register.
    core::arch::naked_asm!(".fpu fpv4-sp-d16", "vsqrt.f32 s0, s0", "bx lr")
}
