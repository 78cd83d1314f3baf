//! The solver's `f32` inner loops on the Cortex-M4F's FPU (`thumbv7em-none-eabihf`), four
//! entries per step with multi-register loads, as naked functions: the procedure call standard
//! lets them use `s0`–`s15` and `r0`–`r3`, `r12` freely, which an inline `asm!` block cannot
//! declare on a single-precision FPU. Each performs the same `f32` operations in the same order
//! as the portable loop it replaces (`VMLA`/`VMLS` round the product, then the sum, as separate
//! operations do), so results are bit for bit those of the host. The `.fpu` directive names the
//! FPU to the assembler, which does not see the target's features in a naked function.

/// The next four `i8` at `[$ptr]` (which advances by 4) as `f32` in `$a`..`$d`, through `r12`,
/// `r4` and `r5` (which the kernel saves).
macro_rules! load_i8x4 {
    ($ptr:literal, $a:literal, $b:literal, $c:literal, $d:literal) => {
        concat!(
            "ldr r12, [",
            $ptr,
            "], #4\n",
            "sxtb r4, r12\n",
            "sxtb r5, r12, ror #8\n",
            "vmov ",
            $a,
            ", ",
            $b,
            ", r4, r5\n",
            "sxtb r4, r12, ror #16\n",
            "asr r5, r12, #24\n",
            "vmov ",
            $c,
            ", ",
            $d,
            ", r4, r5\n",
            "vcvt.f32.s32 ",
            $a,
            ", ",
            $a,
            "\n",
            "vcvt.f32.s32 ",
            $b,
            ", ",
            $b,
            "\n",
            "vcvt.f32.s32 ",
            $c,
            ", ",
            $c,
            "\n",
            "vcvt.f32.s32 ",
            $d,
            ", ",
            $d,
            "\n",
        )
    };
}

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
        load_i8x4!("r0", "s4", "s5", "s6", "s7"),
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

/// [`dot_lanes`] with `x` in `f32`: the lanes `a_l = Σᵢ x[4i + l] · y[4i + l]`, eight entries
/// per step (two blocks), summed as `((a₀ + a₁) + a₂) + a₃`.
///
/// # Safety
/// `x` and `y` must be valid for `4·blocks` `f32` each (4-byte aligned), and `blocks ≥ 1`.
#[unsafe(naked)]
pub(crate) unsafe extern "C" fn dot_lanes_f32(x: *const f32, y: *const f32, blocks: usize) -> f32 {
    // SAFETY (of the body): reads only what the caller's contract names; uses caller-saved
    // registers only (`s0`–`s15`, `r0`–`r3`).
    core::arch::naked_asm!(
        ".fpu fpv4-sp-d16",
        "movs r3, #0",
        "vmov s0, s1, r3, r3",
        "vmov s2, s3, r3, r3",
        "lsrs r3, r2, #1",
        "beq 3f",
        "2:",
        "vldmia r0!, {{s4-s11}}",
        "vldmia r1!, {{s12-s15}}",
        "vmla.f32 s0, s4, s12",
        "vmla.f32 s1, s5, s13",
        "vmla.f32 s2, s6, s14",
        "vmla.f32 s3, s7, s15",
        "vldmia r1!, {{s12-s15}}",
        "vmla.f32 s0, s8, s12",
        "vmla.f32 s1, s9, s13",
        "vmla.f32 s2, s10, s14",
        "vmla.f32 s3, s11, s15",
        "subs r3, r3, #1",
        "bne 2b",
        "3:",
        "lsls r2, r2, #31",
        "beq 4f",
        "vldmia r0!, {{s4-s7}}",
        "vldmia r1!, {{s12-s15}}",
        "vmla.f32 s0, s4, s12",
        "vmla.f32 s1, s5, s13",
        "vmla.f32 s2, s6, s14",
        "vmla.f32 s3, s7, s15",
        "4:",
        "vadd.f32 s0, s0, s1",
        "vadd.f32 s0, s0, s2",
        "vadd.f32 s0, s0, s3",
        "bx lr",
    )
}

/// Two `f32` results returned in `s0` and `s1`.
#[repr(C)]
pub(crate) struct Pair {
    /// The first result.
    pub(crate) x: f32,
    /// The second result.
    pub(crate) y: f32,
}

/// [`dot_lanes`] of `q` against `x` and against `y` in one pass over `q` (each byte converted
/// once), the lanes of each accumulated and summed as there.
///
/// # Safety
/// `q` must be valid for `4·blocks` bytes, `x` and `y` for `4·blocks` `f32` each (4-byte
/// aligned), and `blocks ≥ 1`.
#[unsafe(naked)]
pub(crate) unsafe extern "C" fn dot_lanes2(
    q: *const u8,
    x: *const f32,
    y: *const f32,
    blocks: usize,
) -> Pair {
    // SAFETY (of the body): reads only what the caller's contract names; r4, r5 are saved and
    // restored, the rest are caller-saved (`s0`–`s15`).
    core::arch::naked_asm!(
        ".fpu fpv4-sp-d16",
        "push {{r4, r5}}",
        "movs r4, #0",
        "vmov s0, s1, r4, r4",
        "vmov s2, s3, r4, r4",
        "vmov s4, s5, r4, r4",
        "vmov s6, s7, r4, r4",
        "2:",
        load_i8x4!("r0", "s8", "s9", "s10", "s11"),
        "vldmia r1!, {{s12-s15}}",
        "vmla.f32 s0, s8, s12",
        "vmla.f32 s1, s9, s13",
        "vmla.f32 s2, s10, s14",
        "vmla.f32 s3, s11, s15",
        "vldmia r2!, {{s12-s15}}",
        "vmla.f32 s4, s8, s12",
        "vmla.f32 s5, s9, s13",
        "vmla.f32 s6, s10, s14",
        "vmla.f32 s7, s11, s15",
        "subs r3, r3, #1",
        "bne 2b",
        "vadd.f32 s0, s0, s1",
        "vadd.f32 s0, s0, s2",
        "vadd.f32 s0, s0, s3",
        "vadd.f32 s4, s4, s5",
        "vadd.f32 s4, s4, s6",
        "vadd.f32 s1, s4, s7",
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
        load_i8x4!("r1", "s2", "s3", "s4", "s5"),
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

/// Adds `sign · x xᵀ` to the lower triangle of the row-major `k × k` matrix at `h`: row `i`,
/// entries `j ≤ i`, gets `(sign · xᵢ) · xⱼ` added, four entries per step.
///
/// # Safety
/// `h` must be valid for reads and writes of `k·k` `f32`, `x` for reads of `k` (both 4-byte
/// aligned, not overlapping), and `k ≥ 1`.
#[unsafe(naked)]
pub(crate) unsafe extern "C" fn add_outer_lower(sign: f32, h: *mut f32, x: *const f32, k: usize) {
    // SAFETY (of the body): reads and writes only what the caller's contract names; r4-r6 are
    // saved and restored, the rest are caller-saved.
    core::arch::naked_asm!(
        ".fpu fpv4-sp-d16",
        "push {{r4, r5, r6, lr}}",
        // r0: row i, r1: x, r2: k, r3: entries of row i (i + 1), r4: x[i].
        "movs r3, #1",
        "mov r4, r1",
        "2:",
        "vldmia r4!, {{s1}}",
        "vmul.f32 s1, s0, s1",
        "mov r12, r0",
        "mov lr, r1",
        "lsrs r5, r3, #2",
        "beq 4f",
        "3:",
        "vldmia lr!, {{s2-s5}}",
        "vldm r12, {{s6-s9}}",
        "vmla.f32 s6, s1, s2",
        "vmla.f32 s7, s1, s3",
        "vmla.f32 s8, s1, s4",
        "vmla.f32 s9, s1, s5",
        "vstmia r12!, {{s6-s9}}",
        "subs r5, r5, #1",
        "bne 3b",
        "4:",
        "ands r6, r3, #3",
        "beq 6f",
        "5:",
        "vldmia lr!, {{s2}}",
        "vldr s6, [r12]",
        "vmla.f32 s6, s1, s2",
        "vstmia r12!, {{s6}}",
        "subs r6, r6, #1",
        "bne 5b",
        "6:",
        "add r0, r0, r2, lsl #2",
        "adds r3, r3, #1",
        "cmp r3, r2",
        "bls 2b",
        "pop {{r4, r5, r6, pc}}",
    )
}

/// Factors the symmetric positive definite matrix in the lower triangle of the row-major
/// `k × k` matrix at `h` in place, `H = LLᵀ`, as the portable `cholesky` does: entry `(i, j)`,
/// `j ≤ i` in order, is `hᵢⱼ − Σ_{m<j} lᵢₘlⱼₘ` (subtracted one product at a time), divided by
/// `lⱼⱼ`, or its square root on the diagonal. The entries of a row go in pairs `(i, j)`,
/// `(i, j + 1)` that share one pass over `lᵢ` (four products of each per step), the second
/// then taking its last product `lᵢⱼlⱼ₊₁,ⱼ`; the last pair ends on the diagonal, and a row
/// with an odd number of entries first takes `(i, 0)`, which has no products. Returns 0 at
/// the first pivot that is not positive and finite (the factor is then partial), else 1.
///
/// # Safety
/// `h` must be valid for reads and writes of `k·k` `f32` (4-byte aligned), and `k ≥ 1`.
#[unsafe(naked)]
pub(crate) unsafe extern "C" fn cholesky_lower(h: *mut f32, k: usize) -> u32 {
    // SAFETY (of the body): reads and writes only what the caller's contract names (rows
    // `j, j + 1 ≤ i` of the factor); r4-r11 are saved and restored, the rest are caller-saved.
    core::arch::naked_asm!(
        ".fpu fpv4-sp-d16",
        "push {{r4, r5, r6, r7, r8, r9, r10, r11, lr}}",
        // r0: h, r1: row stride in bytes, r2: row i, r3: i, r4: row j, r5: j, r10: entry
        // (i, j), r11: the bits of the largest finite f32.
        "lsls r1, r1, #2",
        "mov r2, r0",
        "movs r3, #0",
        "movw r11, #0xffff",
        "movt r11, #0x7f7f",
        "2:",
        "mov r4, r0",
        "movs r5, #0",
        "mov r10, r2",
        "vldr s0, [r2]",
        // An even i (odd number of entries): (i, 0) on its own, the pivot when i = 0.
        "tst r3, #1",
        "bne 3f",
        "cmp r3, #0",
        "beq 9f",
        "vldr s6, [r0]",
        "vdiv.f32 s0, s0, s6",
        "vstr s0, [r2]",
        "movs r5, #1",
        "add r4, r0, r1",
        // The pair (i, j), (i, j + 1) with j + 1 ≤ i, against rows j (r7) and j + 1 (r9).
        "3:",
        "add r10, r2, r5, lsl #2",
        "vldmia r10, {{s0-s1}}",
        "mov r6, r2",
        "mov r7, r4",
        "add r9, r4, r1",
        "lsrs r12, r5, #2",
        "beq 5f",
        "4:",
        "vldmia r6!, {{s2-s5}}",
        "vldmia r7!, {{s6-s9}}",
        "vldmia r9!, {{s10-s13}}",
        "vmls.f32 s0, s2, s6",
        "vmls.f32 s1, s2, s10",
        "vmls.f32 s0, s3, s7",
        "vmls.f32 s1, s3, s11",
        "vmls.f32 s0, s4, s8",
        "vmls.f32 s1, s4, s12",
        "vmls.f32 s0, s5, s9",
        "vmls.f32 s1, s5, s13",
        "subs r12, r12, #1",
        "bne 4b",
        "5:",
        "ands lr, r5, #3",
        "beq 7f",
        "6:",
        "vldmia r6!, {{s2}}",
        "vldmia r7!, {{s6}}",
        "vldmia r9!, {{s10}}",
        "vmls.f32 s0, s2, s6",
        "vmls.f32 s1, s2, s10",
        "subs lr, lr, #1",
        "bne 6b",
        "7:",
        // r7 points at l_jj, r9 at l_{j+1,j}: l_ij itself, once stored, when j + 1 = i.
        "vldr s6, [r7]",
        "vdiv.f32 s0, s0, s6",
        "vstr s0, [r10]",
        "vldr s10, [r9]",
        "vmls.f32 s1, s0, s10",
        "adds r5, r5, #1",
        "cmp r5, r3",
        "beq 8f",
        "vldr s11, [r9, #4]",
        "vdiv.f32 s1, s1, s11",
        "vstr s1, [r10, #4]",
        "adds r5, r5, #1",
        "add r4, r4, r1, lsl #1",
        "b 3b",
        "8:",
        "vmov.f32 s0, s1",
        "adds r10, r10, #4",
        // The pivot s0 of entry r10: positive and finite (its bits less one below those of
        // the largest finite f32; zero wraps, negatives, infinity and NaN lie above), then
        // its root.
        "9:",
        "vmov r8, s0",
        "subs r8, r8, #1",
        "cmp r8, r11",
        "bhs 10f",
        "vsqrt.f32 s0, s0",
        "vstr s0, [r10]",
        "add r2, r2, r1",
        "adds r3, r3, #1",
        "lsrs r12, r1, #2",
        "cmp r3, r12",
        "blo 2b",
        "movs r0, #1",
        "pop {{r4, r5, r6, r7, r8, r9, r10, r11, pc}}",
        "10:",
        "movs r0, #0",
        "pop {{r4, r5, r6, r7, r8, r9, r10, r11, pc}}",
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
