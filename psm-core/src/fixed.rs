//! The fixed-point dot product of the streaming pass: an `i8` basis row against the pass's
//! `w` quantized to `i16`, accumulated exactly in `i32`.
//!
//! A pass over the basis dots every row with the same `w`, so `w` is quantized once per pass
//! ([`PassWeights::quantize`]): `w ≈ s·ŵ` with `ŵⱼ ∈ [−32767, 32767]` and `s = max|wⱼ|/32767`.
//! For a row `φ = σ·q` the product `Σ qⱼŵⱼ` is exact in `i32` (`|qⱼŵⱼ| ≤ 2²²`, so `K ≤ 511`
//! terms cannot overflow), which makes the result the same on every target and in every
//! summation order. [`PassWeights::value`] turns it into `σ·s·Σqⱼŵⱼ + b`, and
//! [`PassWeights::error_bound`] bounds its distance to the row's `f32` value [`Row::value`]
//! (the rounding of `w` to `ŵ` plus the `f32` rounding of both): the solver decides a row from
//! the fixed-point value only where that bound cannot change the decision, and re-reads the
//! row in `f32` otherwise, so a solve gives bit for bit the `w` of the all-`f32` pass.
//!
//! On Cortex-M4/M7 (`thumbv7em`, build script cfg `psm_dsp`) the product runs on the DSP
//! extension's dual 16-bit multiply-accumulate, as Arm's CMSIS-NN `arm_nn_vec_mat_mult_t_s8`
//! does: `SXTB16` unpacks two of a word's four `i8` into `i16` halves and `SMLAD` adds both
//! products, so four multiply-adds take one load, two unpacks and two `SMLAD`. `ŵ` is stored in
//! that order (`ŵ₀, ŵ₂, ŵ₁, ŵ₃` for every four entries). Elsewhere (the host, `thumbv6m`,
//! which has neither DSP nor FPU) a portable loop computes the same `i32`.

use crate::artifact::{ArtifactParts, Row};
use crate::half::Decoder;

/// The kernel [`PassWeights::dot`] runs on this target.
pub const KERNEL: &str = if cfg!(psm_dsp) { "SMLAD" } else { "portable" };

/// Whether `f32` arithmetic is software on this target (an Arm target without the hard-float
/// ABI, such as the Cortex-M0): there [`PassWeights::decided_run`] asks an integer test before
/// the filter's `f32` operations.
pub const SOFT_FLOAT: bool = cfg!(all(target_arch = "arm", not(target_abi = "eabihf")));

/// Whether [`PassWeights::decided_run`] is one assembly loop at this `k` on this target: at
/// `k = 16` and `k = 32` on the DSP extension with an FPU (`thumbv7em-none-eabihf`).
pub const fn assembly_run(k: usize) -> bool {
    cfg!(all(psm_dsp, target_abi = "eabihf")) && (k == 16 || k == 32)
}

/// Unit roundoff of `f32`, `2⁻²⁴`.
const UNIT_ROUNDOFF: f32 = 1.0 / 16_777_216.0;

/// Largest magnitude of an `i8` coefficient (`−128` is a valid `i8`).
const Q_MAX: f32 = 128.0;

/// Largest magnitude of a quantized weight.
const W_MAX: f32 = 32_767.0;

/// `w` quantized for one pass, with the constants of its error bound.
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C, align(4))]
pub struct PassWeights<const K: usize> {
    /// `ŵ`, in groups of four stored as `ŵ₀, ŵ₂, ŵ₁, ŵ₃` (the remainder of `K` in order).
    q: [i16; K],
    /// The step `s` of `w ≈ s·ŵ`.
    step: f32,
    /// Coefficient of `|σ|` in the error bound.
    per_scale: f32,
    /// Coefficient of `|b|` in the error bound.
    per_offset: f32,
}

impl<const K: usize> PassWeights<K> {
    /// All-zero weights (`w = 0`, exact).
    pub const ZERO: Self = PassWeights {
        q: [0; K],
        step: 0.0,
        per_scale: f32::INFINITY,
        per_offset: f32::INFINITY,
    };

    /// Quantizes `w` for a pass. A non-finite `w` gives an infinite error bound, so that
    /// every row is decided in `f32`.
    pub fn quantize(w: &[f32; K]) -> Self {
        let mut weights = Self::ZERO;
        weights.set(w);
        weights
    }

    /// [`PassWeights::quantize`] in place (without moving the struct through the stack).
    pub fn set(&mut self, w: &[f32; K]) {
        const { assert!(K <= 511, "the i32 accumulator holds at most 511 products") };
        let max = w.iter().fold(0.0f32, |m, x| m.max(x.abs()));
        let step = max / W_MAX;
        let inv = if step > 0.0 { 1.0 / step } else { 0.0 };
        let (mut w_l1, mut e_l1) = (0.0f32, 0.0f32);
        for (j, &x) in w.iter().enumerate() {
            // Rounded half away from zero: `as` truncates and saturates (NaN to 0), and the
            // clamp keeps −32768 out.
            let r = (x * inv).clamp(-W_MAX, W_MAX);
            let v = (r + 0.5f32.copysign(r)) as i16;
            if let Some(slot) = self.q.get_mut(slot_of(j, K)) {
                *slot = v;
            }
            w_l1 += x.abs();
            e_l1 += (x - step * f32::from(v)).abs();
        }
        // |Σqⱼwⱼ − s·Σqⱼŵⱼ| ≤ 128·‖w − sŵ‖₁ is the rounding of w. The f32 value of a row (a
        // dot product of K terms, a scale and an offset) and the fixed-point one (a conversion,
        // two products, a sum) are each within γ·(128·|σ|·(‖w‖₁ + ‖w − sŵ‖₁) + |b|) of the
        // exact value, γ = (K + 8)·u/(1 − (K + 8)·u). Twice the sum leaves room for the
        // rounding of the comparisons that use the bound.
        let n = (K + 8) as f32 * UNIT_ROUNDOFF;
        let gamma = n / (1.0 - n);
        let per_scale = 2.0 * (Q_MAX * e_l1 + 2.0 * gamma * Q_MAX * (w_l1 + e_l1));
        self.step = step;
        self.per_scale = if per_scale.is_finite() && max.is_finite() {
            per_scale
        } else {
            f32::INFINITY
        };
        self.per_offset = 2.0 * 2.0 * gamma;
    }

    /// `Σ qⱼŵⱼ` for the `K` coefficients of a row, exact.
    #[inline(always)]
    pub fn dot(&self, q: &[u8; K]) -> i32 {
        #[cfg(psm_dsp)]
        {
            self.dot_dsp(q)
        }
        #[cfg(not(psm_dsp))]
        {
            self.dot_portable(q)
        }
    }

    /// [`PassWeights::dot`] in portable Rust: the reference the DSP kernel must match.
    pub fn dot_portable(&self, q: &[u8; K]) -> i32 {
        let product = |q: u8, w: i16| i32::from(q as i8) * i32::from(w);
        let (rows, _) = q.as_chunks::<4>();
        let (pairs, _) = self.q.as_chunks::<4>();
        let mut acc = 0i32;
        for (&[q0, q1, q2, q3], &[w0, w2, w1, w3]) in rows.iter().zip(pairs) {
            let four = product(q0, w0) + product(q1, w1) + product(q2, w2) + product(q3, w3);
            acc = acc.wrapping_add(four);
        }
        self.dot_tail(q, K - K % 4, acc)
    }

    /// `acc` plus the products of entries `from..K`, in portable Rust.
    #[inline(always)]
    fn dot_tail(&self, q: &[u8; K], from: usize, mut acc: i32) -> i32 {
        for (j, &x) in q.iter().enumerate().skip(from) {
            let w = self.q.get(slot_of(j, K)).copied().unwrap_or(0);
            acc = acc.wrapping_add(i32::from(x as i8) * i32::from(w));
        }
        acc
    }

    /// [`PassWeights::dot`] on the DSP extension: blocks of 32 and 16 multiply-adds, each 8
    /// taking two (unaligned) row words, one four-register load of `ŵ`, four `SXTB16` and four
    /// `SMLAD`; the remainder of `K` in portable Rust.
    #[cfg(psm_dsp)]
    #[inline(always)]
    #[allow(unsafe_code)]
    pub fn dot_dsp(&self, q: &[u8; K]) -> i32 {
        // Four multiply-adds of the row word at `{pq}` against the `ŵ` pairs in `$lo`, `$hi`.
        macro_rules! word {
            ($lo:literal, $hi:literal) => {
                concat!(
                    "ldr {x}, [{pq}], #4\n",
                    "sxtb16 {t}, {x}\n",
                    "smlad {acc}, {t}, ",
                    $lo,
                    ", {acc}\n",
                    "sxtb16 {t}, {x}, ror #8\n",
                    "smlad {acc}, {t}, ",
                    $hi,
                    ", {acc}\n",
                )
            };
        }
        // Eight multiply-adds: `{pw}` advances by 16 bytes, `{pq}` by 8.
        macro_rules! block8 {
            () => {
                concat!(
                    "ldm {pw}!, {{r2, r3, r4, r5}}\n",
                    word!("r2", "r3"),
                    word!("r4", "r5"),
                )
            };
        }
        // SAFETY (each use): the blocks read 2 bytes of `self.q` per byte of `q` from the
        // current pointers, and their counts (`K / 32` of 32, one of 16 when `K % 32 ≥ 16`) keep
        // both inside their arrays. `self.q` is 4-byte aligned (`repr(align(4))`, first field)
        // as LDM needs; the row may be unaligned, which LDR allows on ARMv7-M. Nothing else is
        // read or written, and the flags are not touched.
        macro_rules! run {
            ($pw:ident, $pq:ident, $acc:ident, $($block:expr),+) => {
                unsafe {
                    core::arch::asm!(
                        $($block),+,
                        pw = inout(reg) $pw,
                        pq = inout(reg) $pq,
                        acc = inout(reg) $acc,
                        x = out(reg) _,
                        t = out(reg) _,
                        out("r2") _,
                        out("r3") _,
                        out("r4") _,
                        out("r5") _,
                        options(pure, readonly, nostack, preserves_flags),
                    )
                }
            };
        }
        let mut acc = 0i32;
        let mut pq = q.as_ptr();
        let mut pw = self.q.as_ptr();
        for _ in 0..K / 32 {
            run!(pw, pq, acc, block8!(), block8!(), block8!(), block8!());
        }
        if K % 32 >= 16 {
            run!(pw, pq, acc, block8!(), block8!());
        }
        let _ = (pq, pw);
        self.dot_tail(q, K - K % 16, acc)
    }

    /// How many rows from `start` on (at most `limit`) `filter` decides, before the first it
    /// cannot; the caller reads the rows it does not decide in `f32`. Rows with a negative `σ`
    /// or `b` are never decided here (the exported bases have none); the artifact's validation
    /// keeps both finite. Where [`assembly_run`] holds (`K` of 16 or 32 on the DSP extension
    /// with an FPU) the run is one assembly loop without the sign check, for a filter
    /// [`Filter::for_nonnegative_rows`], and no row is decided otherwise: the portable loop
    /// would cost a kilobyte of flash for bases no exporter writes. Elsewhere it is
    /// [`PassWeights::decided_run_portable`], where [`SOFT_FLOAT`] holds with an integer test
    /// first that decides most rows without `f32` operations, and only rows the filter decides.
    #[inline(never)]
    pub fn decided_run(
        &self,
        parts: &ArtifactParts<'_>,
        start: usize,
        limit: usize,
        filter: &Filter,
    ) -> usize {
        #[cfg(all(psm_dsp, target_abi = "eabihf"))]
        if assembly_run(K) {
            return if filter.nonnegative {
                self.decided_run_dsp(parts, start, limit, filter)
            } else {
                0
            };
        }
        self.run_with(parts, start, limit, filter, SOFT_FLOAT)
    }

    /// [`PassWeights::decided_run`] as a Rust loop over the rows (with [`PassWeights::dot`]) and
    /// the filter's `f32` operations on each: the reference the assembly loop and the integer
    /// test must match.
    pub fn decided_run_portable(
        &self,
        parts: &ArtifactParts<'_>,
        start: usize,
        limit: usize,
        filter: &Filter,
    ) -> usize {
        self.run_with(parts, start, limit, filter, false)
    }

    /// The portable run, with the integer test before the filter when `integer`.
    fn run_with(
        &self,
        parts: &ArtifactParts<'_>,
        start: usize,
        limit: usize,
        filter: &Filter,
        integer: bool,
    ) -> usize {
        let (phi, _) = tail(parts.phi, start, K).as_chunks::<K>();
        // One loop per scheme: a branch on the scheme per row would cost more than the code.
        match parts.quant.half_shifts() {
            None => {
                let (scales, _) = tail(parts.phi_scales, start, 4).as_chunks::<4>();
                let (offsets, _) = tail(parts.b, start, 4).as_chunks::<4>();
                let values = scales
                    .iter()
                    .zip(offsets)
                    .map(|(&s, &b)| (f32::from_le_bytes(s), f32::from_le_bytes(b)));
                self.run_portable(phi, values, limit, filter, self.step, integer)
            }
            Some((scale_shift, b_shift)) => {
                // The stored binary16 values without their shifts, which go into the
                // constants instead: powers of two, so every product rounds as before.
                let (scales, _) = tail(parts.phi_scales, start, 2).as_chunks::<2>();
                let (offsets, _) = tail(parts.b, start, 2).as_chunks::<2>();
                let stored = Decoder::new(0);
                let values = scales.iter().zip(offsets).map(|(&s, &b)| {
                    (
                        stored.get(u16::from_le_bytes(s)),
                        stored.get(u16::from_le_bytes(b)),
                    )
                });
                let (folded, step) = filter.folded(scale_shift, b_shift, self.step);
                self.run_portable(phi, values, limit, &folded, step, integer)
            }
        }
    }

    /// The loop of the portable run over rows and their `(σ, b)`, with the pass's `step`, and
    /// the integer test first when `integer`.
    #[inline(always)]
    fn run_portable(
        &self,
        phi: &[[u8; K]],
        values: impl Iterator<Item = (f32, f32)>,
        limit: usize,
        filter: &Filter,
        step: f32,
        integer: bool,
    ) -> usize {
        let mut n = 0;
        let test = if integer {
            IntegerTest::new(filter, step)
        } else {
            None
        };
        for (q, (scale, b)) in phi.iter().zip(values).take(limit) {
            if (scale.to_bits() | b.to_bits()) >> 31 != 0 {
                break;
            }
            let dot = self.dot(q);
            if test.is_some_and(|t| t.decides(dot, scale, b)) {
                n += 1;
                continue;
            }
            let margin = scale * (step * dot as f32 + filter.per_scale) + b * filter.per_offset;
            // NaN is not decided.
            let decided = margin >= filter.least;
            if !decided {
                break;
            }
            n += 1;
        }
        n
    }

    /// [`PassWeights::decided_run`] at `K` of 16 or 32 on rows known to be nonnegative, in one
    /// assembly loop: per row two `SXTB16` and two `SMLAD` for each row word, `ŵ` reloaded four
    /// words at a time, and the same `f32` decision as the portable loop (the same operations
    /// in the same order). Binary16 scales and offsets are read as halfwords and converted by
    /// `VCVTB.F32.F16`, their `2⁻ˢʰⁱᶠᵗ` folded into the constants ([`Filter::folded`]) as in
    /// the portable loop.
    #[cfg(all(psm_dsp, target_abi = "eabihf"))]
    #[allow(unsafe_code)]
    fn decided_run_dsp(
        &self,
        parts: &ArtifactParts<'_>,
        start: usize,
        limit: usize,
        filter: &Filter,
    ) -> usize {
        // Four words of the row against `ŵ` pairs `$a`..`$d` (loaded by the caller): the first
        // word is unpacked into the second's register before that is loaded.
        macro_rules! words2 {
            ($first:literal, $a:literal, $b:literal, $c:literal, $d:literal) => {
                concat!(
                    "ldr {x0}, [{pq}], #4\n",
                    "sxtb16 {x1}, {x0}\n",
                    $first,
                    " {acc}, {x1}, ",
                    $a,
                    "\n",
                    "sxtb16 {x0}, {x0}, ror #8\n",
                    "smlad {acc}, {x0}, ",
                    $b,
                    ", {acc}\n",
                    "ldr {x1}, [{pq}], #4\n",
                    "sxtb16 {x0}, {x1}\n",
                    "smlad {acc}, {x0}, ",
                    $c,
                    ", {acc}\n",
                    "sxtb16 {x1}, {x1}, ror #8\n",
                    "smlad {acc}, {x1}, ",
                    $d,
                    ", {acc}\n",
                )
            };
        }
        let width = parts.quant.value_bytes();
        let (phi, _) = tail(parts.phi, start, K).as_chunks::<K>();
        let scales = tail(parts.phi_scales, start, width);
        let offsets = tail(parts.b, start, width);
        let n = limit
            .min(phi.len())
            .min(scales.len() / width)
            .min(offsets.len() / width);
        if n == 0 {
            return 0;
        }
        let mut left = n;
        let mut pq = phi.as_ptr().cast::<u8>();
        let mut ps = scales.as_ptr();
        let mut pb = offsets.as_ptr();
        let mut pw = self.q.as_ptr();
        let shifts = parts.quant.half_shifts();
        let (scale_shift, b_shift) = shifts.unwrap_or((0, 0));
        let (folded, step) = filter.folded(scale_shift, b_shift, self.step);
        let consts = [step, folded.per_scale, folded.per_offset, folded.least];
        // Sixteen multiply-adds of the row against `ŵ`: `$first` starts the sum (`smuad`) or
        // adds to it (`smlad`, with `$acc` its accumulator operand).
        macro_rules! sixteen {
            ($first:literal, $acc:literal) => {
                concat!(
                    "ldm {pw}!, {{r2, r3, r4, r5}}\n",
                    words2!($first, $acc, "r3", "r4", "r5"),
                    "ldm {pw}!, {{r2, r3, r4, r5}}\n",
                    words2!("smlad", "r2, {acc}", "r3", "r4", "r5"),
                )
            };
        }
        // The whole row, 32 or 16 multiply-adds, then `pw` back to the start of `ŵ`.
        macro_rules! rows32 {
            () => {
                concat!(
                    sixteen!("smuad", "r2"),
                    sixteen!("smlad", "r2, {acc}"),
                    "sub {pw}, {pw}, #64\n",
                )
            };
        }
        macro_rules! rows16 {
            () => {
                concat!(sixteen!("smuad", "r2"), "sub {pw}, {pw}, #32\n")
            };
        }
        // SAFETY (each use): each pass of the loop reads one row: `K` bytes at `pq` and one
        // value (4 or 2 bytes, by the scheme) at each of `ps` and `pb`, which advance by that
        // amount, and the loop runs at most `n ≥ 1` times, `n` no more than the rows each slice
        // holds; unaligned LDR and LDRH are allowed on ARMv7-M. It reads the `2K` bytes of
        // `self.q` from `pw` with LDM (4-byte aligned: `repr(align(4))`, first field) and steps
        // `pw` back to their start, and the four constants at `consts` through `x0` before the
        // loop; only `K` of 32 and 16 reach it ([`assembly_run`]), each with its row macro. The
        // only memory it writes is the stack below `sp` (`s0`–`s7`, which it uses, pushed and
        // popped: they cannot be declared clobbered on a single-precision FPU); the flags and
        // the named scratch registers are declared clobbered.
        macro_rules! row_loop {
            ($row:ident; $($head:literal),+) => {
                unsafe {
                    core::arch::asm!(
                        "vpush {{s0-s7}}",
                        "vldm {x0}, {{s4-s7}}",
                        "2:",
                        $($head),+,
                        $row!(),
                        "vmov s2, {acc}",
                        "vcvt.f32.s32 s2, s2",
                        "vmul.f32 s2, s2, s4",
                        "vadd.f32 s2, s2, s5",
                        "vmul.f32 s2, s2, s0",
                        "vmla.f32 s2, s1, s6",
                        "vcmp.f32 s2, s7",
                        "vmrs APSR_nzcv, fpscr",
                        "blt 3f",
                        "subs {left}, {left}, #1",
                        "bne 2b",
                        "3:",
                        "vpop {{s0-s7}}",
                        pq = inout(reg) pq,
                        ps = inout(reg) ps,
                        pb = inout(reg) pb,
                        pw = inout(reg) pw,
                        left = inout(reg) left,
                        acc = out(reg) _,
                        x0 = inout(reg) consts.as_ptr() => _,
                        x1 = out(reg) _,
                        out("r2") _,
                        out("r3") _,
                        out("r4") _,
                        out("r5") _,
                    )
                }
            };
        }
        // The row's scale and offset: `f32` words, or binary16 halfwords converted.
        macro_rules! scheme_loop {
            ($row:ident) => {
                if shifts.is_none() {
                    row_loop!(
                        $row;
                        "ldr {x0}, [{ps}], #4",
                        "ldr {x1}, [{pb}], #4",
                        "vmov s0, s1, {x0}, {x1}"
                    );
                } else {
                    row_loop!(
                        $row;
                        "ldrh {x0}, [{ps}], #2",
                        "ldrh {x1}, [{pb}], #2",
                        "vmov s0, s1, {x0}, {x1}",
                        "vcvtb.f32.f16 s0, s0",
                        "vcvtb.f32.f16 s1, s1"
                    );
                }
            };
        }
        if K == 32 {
            scheme_loop!(rows32);
        } else {
            scheme_loop!(rows16);
        }
        let _ = (pq, ps, pb, pw);
        n - left
    }

    /// The filter that decides a row `(σ, b)` when its fixed-point value less the error bound
    /// is at least `least − (α·σ + β·b)`: then the row's `f32` value is too.
    pub fn filter(&self, alpha: f32, beta: f32, least: f32) -> Filter {
        Filter {
            per_scale: alpha - self.per_scale,
            per_offset: 1.0 + beta - self.per_offset,
            least: least + f32::MIN_POSITIVE,
            nonnegative: false,
        }
    }

    /// The fixed-point value `σ·s·Σqⱼŵⱼ + b` of `row` (given its [`PassWeights::dot`]).
    #[inline]
    pub fn value(&self, row: &Row<'_>, dot: i32) -> f32 {
        dot as f32 * (row.scale * self.step) + row.b
    }

    /// A bound on `|value − row.value(w)|`: the fixed-point value is within it of the row's
    /// `f32` value at the `w` this was quantized from (infinite when `w` is not finite).
    #[inline]
    pub fn error_bound(&self, row: &Row<'_>) -> f32 {
        row.scale.abs() * self.per_scale + row.b.abs() * self.per_offset + f32::MIN_POSITIVE
    }
}

/// A test on a row's fixed-point value made by [`PassWeights::filter`]: the row is decided
/// when `σ·(s·Σqⱼŵⱼ + per_scale) + b·per_offset ≥ least`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Filter {
    per_scale: f32,
    per_offset: f32,
    least: f32,
    /// Whether every row is known to have `σ ≥ 0` and `b ≥ 0`.
    nonnegative: bool,
}

impl Filter {
    /// The same test on binary16 values read without their shifts, and the pass's step for it:
    /// the scale's `2⁻ˢʰⁱᶠᵗ` moves into the step and `per_scale`, the offset's into
    /// `per_offset`. Both are powers of two, so every product and sum rounds as on the shifted
    /// values (short of `f32`'s subnormal range).
    fn folded(&self, scale_shift: u8, b_shift: u8, step: f32) -> (Filter, f32) {
        let (scale_unit, b_unit) = (crate::half::unit(scale_shift), crate::half::unit(b_shift));
        let folded = Filter {
            per_scale: self.per_scale * scale_unit,
            per_offset: self.per_offset * b_unit,
            ..*self
        };
        (folded, step * scale_unit)
    }

    /// The same test for rows known ([`rows_nonnegative`]) to have `σ ≥ 0` and `b ≥ 0`, when
    /// `nonnegative`: only then does [`PassWeights::decided_run`] run its assembly loop, which
    /// has no per-row sign check.
    pub fn for_nonnegative_rows(self, nonnegative: bool) -> Filter {
        Filter {
            nonnegative,
            ..self
        }
    }
}

/// A test in integers alone that decides a nonnegative row only when its [`Filter`] (with the
/// pass's `step`) decides it, so that the portable loop spends no `f32` operation on most rows:
/// five of them a row, each a library call of about 60–90 instructions where the target has no
/// FPU (Cortex-M0).
///
/// With `s` the step, `α`, `β` and `ℓ` the filter's per-scale and per-offset terms and its
/// least margin, the filter's five roundings (`u = 2⁻²⁴`) keep its margin at least `ℓ` whenever
/// `(d − D) + R ≥ 3u·(|d| + |d − D| + R) + 3ℓ/(σs)` for the row's dot `d`, `D = −α/s` and
/// `R = (b/σ)·β/s` (short of under- and overflow, which the bounds on the inputs rule out).
/// The test evaluates the left side from below and the right side from above in `i32`: `D`
/// rounded up, `3u` by `2⁻²²`, and `R` from below through the mantissas: `b/σ ≥ 2^(e_b − e_σ)·
/// (16 + f_b)/(17 + f_σ)` for the exponents `e_b`, `e_σ` and the top four fraction bits `f_b`,
/// `f_σ`, times `(β/s)/(17 + f_σ)` rounded down to 14 bits and a power of two (a table of the 16
/// values of `f_σ`). It asks `σ ≥ 3ℓ/s`, so that `3ℓ/(σs) ≤ 1`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct IntegerTest {
    /// At least `−α/s`, and at most `2²⁸ + 2⁸` in magnitude.
    d_high: i32,
    /// At most `2^(−g_shift)·(β/s)/(17 + i)` at `i`, from `2²⁴` to below `2²⁶`.
    g_low: [u32; 16],
    /// The power of two of `g_low`.
    g_shift: i32,
    /// The bits of the least scale the test takes, at least `3ℓ/s`.
    scale_min: u32,
}

impl IntegerTest {
    /// Largest `R` the test works with: a lower bound stays one when cut to it.
    const CAP: i32 = 1 << 29;
    /// Largest `|d|` the test takes: with `CAP` and `d_high`, no sum leaves `i32`.
    const DOT_MAX: u32 = 1 << 28;
    /// Bits of `2⁴⁰`: scales and offsets the test takes are below it, so nothing overflows.
    const VALUE_MAX: u32 = (127 + 40) << 23;
    /// `⌊2¹⁶/(17 + i)⌋` for `i < 16`.
    const RECIPROCALS: [u32; 16] = [
        3855, 3640, 3449, 3276, 3120, 2978, 2849, 2730, 2621, 2520, 2427, 2340, 2259, 2184, 2114,
        2048,
    ];

    /// The test for `filter` at `step`, or `None` when its terms are out of the ranges its
    /// bounds need (then every row takes the filter's `f32` operations).
    fn new(filter: &Filter, step: f32) -> Option<IntegerTest> {
        const BIG: f32 = 1_099_511_627_776.0; // 2⁴⁰
        const TINY: f32 = 1.0 / (BIG * 1_048_576.0); // 2⁻⁶⁰
        const D_MAX: f32 = 268_435_456.0; // 2²⁸
        let (alpha, beta, least) = (filter.per_scale, filter.per_offset, filter.least);
        // Also false for NaN. A step from 2⁻⁶⁰ keeps `s·d` normal for every nonzero `d`.
        let in_range = (TINY..BIG).contains(&step)
            && beta > 0.0
            && beta < BIG
            && (f32::MIN_POSITIVE..BIG).contains(&least)
            && alpha.abs() < BIG * BIG;
        let d = -alpha / step;
        if !in_range || d.is_nan() || d.abs() > D_MAX {
            return None;
        }
        // `as` truncates toward zero: `D ≤ d + u|D| ≤ i + 1 + u(|i| + 2)`, and `|D| ≤ |i| + 2 ≤
        // 2|d_high| + 8`.
        let i = d as i32;
        let d_high = i + (i.abs() >> 21) + 3;
        // `β/s ≥ g(1 − u)` for `g = m·2^(e − 150)`, its 24-bit mantissa `m` and biased
        // exponent `e`: at least `(m − 1)·2^(e − 150)`.
        let g = (beta / step).to_bits();
        let e = (g >> 23) as i32;
        if e == 0 || e == 255 {
            return None;
        }
        // `⌊(m − 1)/2¹⁰⌋·r·2⁻⁶ ≤ (m − 1)/(17 + i)` for `r` the reciprocal at `i`, in `u32` (a
        // single multiplication on a Cortex-M0).
        let m = ((g & 0x7f_ffff | 0x80_0000) - 1) >> 10;
        let g_low = Self::RECIPROCALS.map(|r| m * r);
        let scale_min = (3.0 * least / step * (1.0 + 1.0 / 1_048_576.0)).max(f32::MIN_POSITIVE);
        (scale_min < BIG).then_some(IntegerTest {
            d_high,
            g_low,
            g_shift: e - 156,
            scale_min: scale_min.to_bits(),
        })
    }

    /// Whether the row with dot `dot`, scale `scale` and offset `b` is decided: if so, its
    /// filter decides it too (otherwise the filter has to be asked).
    fn decides(&self, dot: i32, scale: f32, b: f32) -> bool {
        let (scale, b) = (scale.to_bits(), b.to_bits());
        // Positive normal scales from `scale_min` on, nonnegative offsets, both below 2⁴⁰.
        let taken = scale >= self.scale_min && scale < Self::VALUE_MAX && b < Self::VALUE_MAX;
        if !taken || dot.unsigned_abs() >= Self::DOT_MAX {
            return false;
        }
        let (e_scale, e_b) = ((scale >> 23) as i32, (b >> 23) as i32);
        // A subnormal or zero `b` has `R ≥ 0`.
        let r_low = if e_b == 0 {
            0
        } else {
            let g = self
                .g_low
                .get((scale >> 19 & 15) as usize)
                .copied()
                .unwrap_or(0);
            // From 2²⁸ to below 2³¹ (or 0).
            let low = (16 + (b >> 19 & 15)) * g;
            let shift = e_b - e_scale + self.g_shift;
            let cap = Self::CAP as u32;
            if shift >= 1 && low >= cap >> 1 {
                Self::CAP
            } else if shift >= 0 {
                low.min(cap) as i32
            } else {
                (low >> (-shift).min(31)).min(cap) as i32
            }
        };
        // `(d − D) + (1 − 2⁻²²)R` from below against `2⁻²²(|d| + |d − D|) + 1` from above.
        let low = dot - self.d_high + r_low - (r_low >> 22) - 1;
        let high = (2 * dot.unsigned_abs() + 2 * self.d_high.unsigned_abs() + 8) >> 22;
        low >= high as i32 + 3
    }
}

/// Whether no row of `parts` has a negative `σ` or `b` (sign bits clear, as in the exported
/// bases): one pass over the scales and offsets, four words per step.
pub fn rows_nonnegative(parts: &ArtifactParts<'_>) -> bool {
    let mut bits = 0u32;
    for bytes in [parts.phi_scales, parts.b] {
        let (blocks, rest) = bytes.as_chunks::<16>();
        for &[a0, a1, a2, a3, b0, b1, b2, b3, c0, c1, c2, c3, d0, d1, d2, d3] in blocks {
            bits |= u32::from_le_bytes([a0, a1, a2, a3])
                | u32::from_le_bytes([b0, b1, b2, b3])
                | u32::from_le_bytes([c0, c1, c2, c3])
                | u32::from_le_bytes([d0, d1, d2, d3]);
        }
        let (words, rest) = rest.as_chunks::<4>();
        for &word in words {
            bits |= u32::from_le_bytes(word);
        }
        // A last binary16 value, its sign moved to bit 31.
        let (halves, _) = rest.as_chunks::<2>();
        for &[lo, hi] in halves {
            bits |= u32::from_le_bytes([0, 0, lo, hi]);
        }
    }
    // The sign bit of each value: bit 31 of an `f32` word, bits 15 and 31 of two halves.
    let signs = if parts.quant.value_bytes() == 2 {
        0x8000_8000
    } else {
        0x8000_0000
    };
    bits & signs == 0
}

/// `bytes` from entry `start` of `width` bytes on (empty past the end).
#[inline(always)]
fn tail(bytes: &[u8], start: usize, width: usize) -> &[u8] {
    start
        .checked_mul(width)
        .and_then(|at| bytes.get(at..))
        .unwrap_or(&[])
}

/// Where entry `j` of `w` is stored: `0, 2, 1, 3` within each group of four (the two low bits
/// swapped), the remainder of `k` in order.
const fn slot_of(j: usize, k: usize) -> usize {
    if j < k - k % 4 {
        (j & !3) | ((j & 1) << 1) | ((j >> 1) & 1)
    } else {
        j
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use crate::artifact::tests::Owned;
    use crate::half;
    use proptest::prelude::*;
    use std::vec::Vec;

    fn row_of(q: &[u8], scale: f32, b: f32) -> Row<'_> {
        Row { q, scale, b }
    }

    fn exact_dot(q: &[u8], w: &[f32]) -> f64 {
        q.iter()
            .zip(w)
            .map(|(&q, &w)| f64::from(q as i8) * f64::from(w))
            .sum()
    }

    #[test]
    fn the_storage_order_pairs_entries_for_sxtb16() {
        let order: Vec<usize> = (0..10).map(|j| slot_of(j, 10)).collect();
        assert_eq!(order, [0, 2, 1, 3, 4, 6, 5, 7, 8, 9]);
    }

    #[test]
    fn the_product_is_exact_at_the_extremes() {
        let w = [1.0f32; 32];
        let weights = PassWeights::<32>::quantize(&w);
        assert_eq!(weights.step, 1.0 / W_MAX);
        let q = [0x80u8; 32];
        assert_eq!(weights.dot(&q), -128 * 32_767 * 32);
        assert_eq!(weights.dot_portable(&q), -128 * 32_767 * 32);
    }

    #[test]
    fn non_finite_weights_send_every_row_to_f32() {
        let mut w = [0.5f32; 8];
        w[3] = f32::NAN;
        let weights = PassWeights::<8>::quantize(&w);
        let q = [1u8; 8];
        assert!(weights.error_bound(&row_of(&q, 1.0, 0.0)).is_infinite());
    }

    #[test]
    fn one_sign_bit_among_the_scales_or_offsets_makes_the_rows_not_nonnegative() {
        let q = [1i8; 32 * 8];
        let owned = Owned::new(4, 2, 8, &q, &[0.25; 32], &[0.0; 32]);
        assert!(rows_nonnegative(&owned.parts()));
        // The last scale, the first offset, an offset in the middle (−0.0 has its sign bit).
        for (in_scales, row, value) in [(true, 31, -1.0f32), (false, 0, -0.5), (false, 17, -0.0)] {
            let mut changed = owned.clone();
            let bytes = if in_scales {
                &mut changed.scales
            } else {
                &mut changed.b
            };
            bytes[row * 4..row * 4 + 4].copy_from_slice(&value.to_le_bytes());
            assert!(!rows_nonnegative(&changed.parts()), "{in_scales} {row}");
        }
    }

    /// The same rows stored as `f32` and as binary16 (values both hold exactly): the run
    /// decides the same rows from every start (with the integer test first or not), the rows
    /// read back the same, and one sign bit among the halves makes them not nonnegative.
    #[test]
    fn binary16_rows_decide_as_their_f32_twins() {
        use crate::artifact::ArtifactSpec;
        use crate::QuantScheme;
        let (n_states, n_actions, k) = (4u16, 2u8, 8usize);
        let rows = 32;
        let mut state = 0x2545_F491u32;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            state
        };
        let q: Vec<i8> = (0..rows * k).map(|_| (next() % 255) as i32 as i8).collect();
        // Eleven significant bits at most, spread over six binades; b down to subnormal halves.
        let scales: Vec<f32> = (0..rows)
            .map(|_| (1 + next() % 2047) as f32 * libm::ldexpf(1.0, -30 - (next() % 6) as i32))
            .collect();
        let b: Vec<f32> = (0..rows)
            .map(|i| (next() % 2048) as f32 * libm::ldexpf(1.0, -20 - (i % 12) as i32))
            .collect();
        let cells: Vec<(u16, u16)> = (0..n_states).map(|s| (0, s)).collect();
        let phibar = [0.0f32; 32];
        let w0 = [0.0f32; 8];
        let spec = |quant| ArtifactSpec {
            n_states,
            n_actions,
            k: k as u16,
            gamma: 0.9,
            radius: 10.0,
            norm_bound: 2.0,
            quant,
            env: "twins",
            width: n_states,
            height: 1,
            cells: &cells,
            phi_scales: &scales,
            b: &b,
            phibar: &phibar,
            w_feasible: &w0,
            phi: &q,
        };
        let half16 = QuantScheme::Int8PerRowF16 {
            scale_shift: half::shift_for(&scales),
            b_shift: half::shift_for(&b),
        };
        let encode = |quant| {
            let spec = spec(quant);
            let mut out = std::vec![0u8; spec.max_encoded_len()];
            let len = spec.encode_into(&mut out).unwrap();
            out.truncate(len);
            out
        };
        let (wide, narrow) = (encode(QuantScheme::Int8PerRow), encode(half16));
        // Four bytes a row, and a byte of each of the two arrays' varint lengths (128 → 64).
        assert_eq!(wide.len() - narrow.len(), 4 * rows + 2);
        let (wide, narrow) = (
            crate::Artifact::decode(&wide).unwrap(),
            crate::Artifact::decode(&narrow).unwrap(),
        );
        for i in 0..rows {
            let (a, b) = (wide.row(i).unwrap(), narrow.row(i).unwrap());
            assert_eq!(
                (a.scale.to_bits(), a.b.to_bits()),
                (b.scale.to_bits(), b.b.to_bits())
            );
        }
        assert!(rows_nonnegative(wide.parts()) && rows_nonnegative(narrow.parts()));
        let mut w = [0.0f32; 8];
        for (j, x) in w.iter_mut().enumerate() {
            *x = (next() % 2001) as f32 / 1000.0 - 1.0 + j as f32 * 0.01;
        }
        let weights = PassWeights::<8>::quantize(&w);
        let mut decided = 0;
        for (alpha, beta) in [(0.0, 0.0), (1.0e-4, 1.0e-3), (0.1, 0.5)] {
            let filter = weights.filter(alpha, beta, 0.0).for_nonnegative_rows(true);
            for start in 0..rows {
                let run = |art: &crate::Artifact<'_>| {
                    let dispatched = weights.decided_run(art.parts(), start, rows, &filter);
                    let portable = weights.decided_run_portable(art.parts(), start, rows, &filter);
                    let integer = weights.run_with(art.parts(), start, rows, &filter, true);
                    assert_eq!((dispatched, integer), (portable, portable));
                    portable
                };
                let n = run(&wide);
                assert_eq!(n, run(&narrow), "start {start}, filter {alpha} {beta}");
                decided += n;
            }
        }
        assert!(decided > 0);
        // A negative offset among the halves (the first half of a word, then the last value).
        for (field, index) in [("b", 6usize), ("phi_scales", rows - 1)] {
            let mut bytes = std::vec![0u8; 0];
            let mut parts = *narrow.parts();
            let source = if field == "b" {
                parts.b
            } else {
                parts.phi_scales
            };
            bytes.extend_from_slice(source);
            bytes[2 * index + 1] |= 0x80;
            if field == "b" {
                parts.b = &bytes;
            } else {
                parts.phi_scales = &bytes;
            }
            assert!(!rows_nonnegative(&parts), "{field}");
            assert_eq!(
                weights.decided_run_portable(&parts, index, 1, &weights.filter(0.1, 0.5, 0.0)),
                0
            );
        }
    }

    proptest! {
        /// A row the run passes over satisfies the tolerance in `f32` too, so the solver's
        /// decisions are those of an all-`f32` pass; and most rows are passed over.
        #[test]
        fn a_row_the_run_passes_over_is_satisfied_in_f32(
            q in proptest::collection::vec(any::<i8>(), 32 * 8),
            w in proptest::collection::vec(-2.0f32..2.0, 8),
            scales in proptest::collection::vec(1.0e-6f32..1.0e-2, 32),
            b_exp in proptest::collection::vec(-9i32..0, 32),
            tight in any::<bool>(),
        ) {
            let b: Vec<f32> = b_exp.iter().map(|&e| libm::powf(10.0, e as f32)).collect();
            let mut owned = Owned::new(4, 2, 8, &q, &b, &[0.0; 32]);
            owned.scales = scales.iter().flat_map(|s| s.to_le_bytes()).collect();
            let parts = owned.parts();
            let w: [f32; 8] = w.try_into().unwrap();
            let weights = PassWeights::<8>::quantize(&w);
            // Tolerances as the solver's: a rounding floor per unit of σ, a share of b.
            let (alpha, beta) = if tight { (1.0e-5, 1.0e-5) } else { (0.1, 0.5) };
            let filter = weights.filter(alpha, beta, 0.0);
            let l1: f32 = w.iter().map(|x| x.abs()).sum();
            for i in 0..32 {
                let row = Row {
                    q: &owned.phi[i * 8..(i + 1) * 8],
                    scale: scales[i],
                    b: b[i],
                };
                let v = row.value(&w);
                let slack = v + alpha * row.scale + beta * row.b;
                if weights.decided_run(&parts, i, 1, &filter) == 1 {
                    prop_assert!(slack >= 0.0, "row {i}: {v}");
                } else {
                    // Only rows within a few parts in 10⁴ of the row's range are left to f32.
                    prop_assert!(slack < 1.0e-3 * 128.0 * row.scale * l1 + 1.0e-5 * row.b);
                }
            }
            // With the integer test first, every run from every row is the same.
            for i in 0..32 {
                let plain = weights.decided_run_portable(&parts, i, 32 - i, &filter);
                prop_assert_eq!(weights.run_with(&parts, i, 32 - i, &filter, true), plain);
            }
            // The whole run stops at the first row it cannot decide.
            let run = weights.decided_run(&parts, 0, 32, &filter);
            prop_assert!((0..run).all(|i| weights.decided_run(&parts, i, 1, &filter) == 1));
            prop_assert!(run == 32 || weights.decided_run(&parts, run, 1, &filter) == 0);
        }

        #[test]
        fn the_fixed_point_value_is_within_its_bound_of_the_f32_value(
            q in proptest::collection::vec(any::<u8>(), 37),
            w in proptest::collection::vec(-3.0f32..3.0, 37),
            scale_exp in -30i32..4,
            b in -1.0f32..1.0,
            zeros in 0usize..37,
        ) {
            let mut w: [f32; 37] = w.try_into().unwrap();
            // Some exact zeros and one dominant entry, as a solver's `w` may have.
            w.iter_mut().take(zeros).for_each(|x| *x = 0.0);
            let q: [u8; 37] = q.try_into().unwrap();
            let scale = libm::powf(2.0, scale_exp as f32) * 0.7;
            let row = row_of(&q, scale, b * scale);
            let weights = PassWeights::<37>::quantize(&w);
            let dot = weights.dot(&q);
            prop_assert_eq!(dot, weights.dot_portable(&q));
            let fixed = weights.value(&row, dot);
            let float = row.value(&w);
            let bound = weights.error_bound(&row);
            prop_assert!((fixed - float).abs() <= bound, "{fixed} vs {float}, bound {bound}");
            // The bound is tight enough to decide almost every row: a few parts in 10⁴ of the
            // row's range 128·|σ|·‖w‖₁.
            let exact = f64::from(scale) * exact_dot(&q, &w) + f64::from(row.b);
            prop_assert!((f64::from(fixed) - exact).abs() <= f64::from(bound));
            let l1: f32 = w.iter().map(|x| x.abs()).sum();
            prop_assert!(bound <= 1.0e-3 * 128.0 * scale * l1 + 1.0e-5 * row.b.abs() + 1.0e-30);
        }

        /// The integer test decides a row only when the filter's `f32` margin decides it, on
        /// rows drawn around the filter's boundary: at the dot where the exact margin is
        /// `least`, offset by a few units or by a few parts in 2²² of the terms, where the
        /// `f32` roundings decide.
        #[test]
        fn the_integer_test_decides_only_rows_the_filter_decides(
            step_exp in -30i32..10,
            alpha_exp in -30i32..24,
            alpha_sign in prop_oneof![Just(-1.0f64), Just(0.0), Just(1.0)],
            beta_exp in -10i32..20,
            least_exp in prop_oneof![Just(None), (-40i32..4).prop_map(Some)],
            scale_exp in -40i32..30,
            b_exp in prop_oneof![Just(None), (-150i32..30).prop_map(Some)],
            mantissas in proptest::array::uniform5(1.0f64..2.0),
            offset in prop_oneof![-8i64..9, (-8i64..9).prop_map(|k| k << 40)],
        ) {
            let [m_step, m_alpha, m_beta, m_scale, m_b] = mantissas;
            let step = (m_step * 2f64.powi(step_exp)) as f32;
            let alpha = (alpha_sign * m_alpha * 2f64.powi(alpha_exp)) as f32;
            let beta = (m_beta * 2f64.powi(beta_exp)) as f32;
            let least = least_exp.map_or(f32::MIN_POSITIVE, |e| 2f64.powi(e) as f32);
            let scale = (m_scale * 2f64.powi(scale_exp)) as f32;
            let b = b_exp.map_or(0.0, |e| (m_b * 2f64.powi(e)) as f32);
            let filter = Filter { per_scale: alpha, per_offset: beta, least, nonnegative: true };
            let Some(test) = IntegerTest::new(&filter, step) else {
                return Ok(());
            };
            // The exact boundary, and the offset as units or as parts in 2⁴⁰·2⁻²² of its size.
            let (s, a, bb) = (f64::from(step), f64::from(alpha), f64::from(b) * f64::from(beta));
            let boundary = ((f64::from(least) - bb) / f64::from(scale) - a) / s;
            let unit = if offset.abs() >= 1 << 40 { boundary.abs() * 2f64.powi(-62) } else { 1.0 };
            let dot = (boundary.round() + offset as f64 * unit).clamp(-2.0e9, 2.0e9) as i32;
            let margin = scale * (step * dot as f32 + alpha) + b * beta;
            if test.decides(dot, scale, b) {
                prop_assert!(margin >= least, "{test:?} decided {dot}, {scale}, {b}: {margin}");
            }
        }

        /// The same where the roundings matter most: a dot of 2¹⁶ to 2²⁸ cancelling `α/s` and
        /// a small `R` within a few units of `σs`, against roundings of up to `3u·2²⁹` of them.
        #[test]
        fn the_integer_test_decides_only_rows_the_filter_decides_at_cancellation(
            step_exp in -20i32..10,
            d_exp in 16.0f64..28.0,
            d_sign in prop_oneof![Just(-1.0f64), Just(1.0)],
            r in 0.0f64..64.0,
            scale_exp in -30i32..10,
            mantissas in proptest::array::uniform3(1.0f64..2.0),
            offset in -24i64..25,
        ) {
            let dot = |d: f64, r: f64| ((d - r).round() as i64 + offset) as i32;
            check_near_boundary(step_exp, d_sign * 2f64.powf(d_exp), r, scale_exp, mantissas, dot)?;
        }

        /// The same where the bound on `b/σ` matters most: `R` of 2⁻⁴ to 2²⁶ units of `σs`,
        /// the dot within a few 256ths of `R` of the boundary.
        #[test]
        fn the_integer_test_decides_only_rows_the_filter_decides_near_its_r_bound(
            step_exp in -20i32..10,
            d_exp in 0.0f64..28.0,
            d_sign in prop_oneof![Just(-1.0f64), Just(1.0)],
            r_exp in -4.0f64..26.0,
            scale_exp in -30i32..10,
            mantissas in proptest::array::uniform3(1.0f64..2.0),
            offset in -24i64..25,
        ) {
            let dot = |d: f64, r: f64| {
                ((d - r).round() as i64 + (offset as f64 * r / 256.0).round() as i64)
                    .clamp(-(1 << 30), 1 << 30) as i32
            };
            let r = 2f64.powf(r_exp);
            check_near_boundary(step_exp, d_sign * 2f64.powf(d_exp), r, scale_exp, mantissas, dot)?;
        }
    }

    /// A filter with `D = −α/s = d` and a row with `R = r` units of `σs`, at the dot `dot(d, r)`:
    /// if the integer test decides it, the filter's `f32` margin is at least its least.
    fn check_near_boundary(
        step_exp: i32,
        d: f64,
        r: f64,
        scale_exp: i32,
        [m_step, m_beta, m_scale]: [f64; 3],
        dot: impl Fn(f64, f64) -> i32,
    ) -> Result<(), TestCaseError> {
        let step = (m_step * 2f64.powi(step_exp)) as f32;
        let alpha = (-d * f64::from(step)) as f32;
        let beta = m_beta as f32;
        let scale = (m_scale * 2f64.powi(scale_exp)) as f32;
        let b = (r * f64::from(scale) * f64::from(step) / f64::from(beta)) as f32;
        let least = f32::MIN_POSITIVE;
        let filter = Filter {
            per_scale: alpha,
            per_offset: beta,
            least,
            nonnegative: true,
        };
        if let Some(test) = IntegerTest::new(&filter, step) {
            let dot = dot(d, r);
            let margin = scale * (step * dot as f32 + alpha) + b * beta;
            if test.decides(dot, scale, b) {
                prop_assert!(
                    margin >= least,
                    "{test:?} decided {dot}, {scale}, {b}: {margin}"
                );
            }
        }
        Ok(())
    }

    /// Rows whose exact margin is at least half of its terms and 64 units of `σ·s` are all
    /// decided by the integer test, on 20 000 rows of a fixed draw.
    #[test]
    fn the_integer_test_decides_rows_with_room() {
        let mut next = crate::artifact::tests::xorshift64(0x2545_f491_4f6c_dd1d);
        let mut uniform = move || (next() >> 11) as f64 / (1u64 << 53) as f64;
        let (mut roomy, mut decided) = (0, 0);
        while roomy < 20_000 {
            let step = (2f64.powf(-20.0 + 24.0 * uniform())) as f32;
            let alpha = ((uniform() - 0.5) * 2f64.powf(-10.0 + 20.0 * uniform())) as f32;
            let beta = (2f64.powf(-4.0 + 8.0 * uniform())) as f32;
            let scale = (2f64.powf(-20.0 + 20.0 * uniform())) as f32;
            let b = (2f64.powf(-30.0 + 30.0 * uniform())) as f32;
            let dot = ((uniform() - 0.5) * 2f64.powf(27.0 * uniform())) as i32;
            let filter = Filter {
                per_scale: alpha,
                per_offset: beta,
                least: f32::MIN_POSITIVE,
                nonnegative: true,
            };
            let (s, a) = (f64::from(step), f64::from(alpha));
            let (sigma, offset) = (f64::from(scale), f64::from(b) * f64::from(beta));
            let exact = sigma * (s * f64::from(dot) + a) + offset;
            let terms = sigma * (s * f64::from(dot).abs() + a.abs()) + offset;
            if exact < terms / 2.0 || exact < 64.0 * sigma * s {
                continue;
            }
            // Beyond `|α/s| ≤ 2²⁸` the test stands aside.
            let Some(test) = IntegerTest::new(&filter, step) else {
                continue;
            };
            roomy += 1;
            decided += usize::from(test.decides(dot, scale, b));
        }
        assert_eq!(decided, roomy);
    }
}
