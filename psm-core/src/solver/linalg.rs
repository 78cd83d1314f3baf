//! Dense linear algebra on `K`-vectors and the `K × K` Newton matrix, in `f32` and without
//! bounds panics: dot products, updates, the Cholesky factorization and its solves. On the
//! Cortex-M4F the inner loops run on the FPU kernels of `vfp.rs`, in the same order as the
//! portable loops, so every target rounds alike. The solver's generic code is compiled in the
//! crate that instantiates it (the firmware), where calls across this crate's modules are not
//! inlined by themselves: the functions called from one place carry `#[inline]`, which keeps
//! the device's code as small as when they lived beside their caller.

/// `aᵀb`, summed in order.
pub(super) fn dot(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// `((a₀ + a₁) + a₂) + a₃ + t` of the four lanes `a_l = Σᵢ x[4i + l]·y[4i + l]` over the
/// common blocks of four, each accumulated in order, and the remainder `t` summed in order:
/// the rounding of [`crate::artifact::Row::dot`] before its scale. On the Cortex-M4F's FPU
/// eight entries per step (`vfp.rs`).
#[inline(always)]
#[allow(unsafe_code)]
pub(super) fn dot_lanes(x: &[f32], y: &[f32]) -> f32 {
    let (x4, x_rest) = x.as_chunks::<4>();
    let (y4, y_rest) = y.as_chunks::<4>();
    let blocks = x4.len().min(y4.len());
    #[cfg(all(psm_dsp, target_abi = "eabihf"))]
    let sum = if blocks == 0 {
        0.0
    } else {
        // SAFETY: `x4` and `y4` hold at least `blocks ≥ 1` blocks of four entries each.
        unsafe { crate::vfp::dot_lanes_f32(x4.as_ptr().cast(), y4.as_ptr().cast(), blocks) }
    };
    #[cfg(not(all(psm_dsp, target_abi = "eabihf")))]
    let sum = {
        let mut acc = glam::Vec4::ZERO;
        for (x, y) in x4.iter().zip(y4).take(blocks) {
            acc += glam::Vec4::from_array(*x) * glam::Vec4::from_array(*y);
        }
        acc.element_sum()
    };
    let tail: f32 = x_rest.iter().zip(y_rest).map(|(x, y)| x * y).sum();
    sum + tail
}

/// `‖a‖₂`.
pub(super) fn norm(a: &[f32]) -> f32 {
    sqrtf(dot(a, a))
}

/// `y += alpha · x`.
pub(super) fn axpy(alpha: f32, x: &[f32], y: &mut [f32]) {
    for (y, x) in y.iter_mut().zip(x) {
        *y += alpha * x;
    }
}

/// `‖a − b‖²`.
pub(super) fn distance2(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// The correctly rounded square root: the FPU's `VSQRT` on the Cortex-M4F, libm's (also
/// correctly rounded, so the same value) elsewhere.
#[inline(always)]
#[allow(unsafe_code)]
pub(super) fn sqrtf(x: f32) -> f32 {
    #[cfg(all(psm_dsp, target_abi = "eabihf"))]
    {
        // SAFETY: the kernel reads its argument register and nothing else.
        unsafe { crate::vfp::sqrt(x) }
    }
    #[cfg(not(all(psm_dsp, target_abi = "eabihf")))]
    {
        libm::sqrtf(x)
    }
}

/// `b` if it is larger than `a`, else `a` (libm's `fmaxf` for an `a` that is not NaN, inline,
/// and the same on every target).
#[inline(always)]
pub(super) fn larger(a: f32, b: f32) -> f32 {
    if b > a {
        b
    } else {
        a
    }
}

/// Copies the lower triangle of `h` above the diagonal (transposed) and its diagonal to `diag`.
#[inline]
pub(super) fn save_upper<const K: usize>(h: &mut [[f32; K]; K], diag: &mut [f32; K]) {
    for i in 0..K {
        let (above, rest) = h.split_at_mut(i);
        let Some(hi) = rest.first() else { break };
        for (hj, &x) in above.iter_mut().zip(hi) {
            if let Some(slot) = hj.get_mut(i) {
                *slot = x;
            }
        }
        if let (Some(d), Some(&x)) = (diag.get_mut(i), hi.get(i)) {
            *d = x;
        }
    }
}

/// The inverse of [`save_upper`]: the lower triangle of `h` from above the diagonal and `diag`.
#[inline]
pub(super) fn restore_lower<const K: usize>(h: &mut [[f32; K]; K], diag: &[f32; K]) {
    for i in 0..K {
        let (above, rest) = h.split_at_mut(i);
        let Some(hi) = rest.first_mut() else { break };
        for (x, hj) in hi.iter_mut().zip(above.iter()) {
            *x = hj.get(i).copied().unwrap_or(0.0);
        }
        if let (Some(x), Some(&d)) = (hi.get_mut(i), diag.get(i)) {
            *x = d;
        }
    }
}

/// Adds `sign·xxᵀ` to the lower triangle of `h` (row `i` gets `(sign·xᵢ)·x` on its first
/// `i + 1` entries): on the Cortex-M4F one FPU kernel for the whole triangle.
#[inline]
#[allow(unsafe_code)]
pub(super) fn add_outer<const K: usize>(h: &mut [[f32; K]; K], x: &[f32; K], sign: f32) {
    #[cfg(all(psm_dsp, target_abi = "eabihf"))]
    if K > 0 {
        // SAFETY: `h` holds `K·K` contiguous `f32`, `x` `K`, and they are distinct borrows.
        unsafe { crate::vfp::add_outer_lower(sign, h.as_mut_ptr().cast(), x.as_ptr(), K) };
        return;
    }
    for (i, (hi, &xi)) in h.iter_mut().zip(x).enumerate() {
        let (Some(hi), Some(x)) = (hi.get_mut(..=i), x.get(..=i)) else {
            break;
        };
        add_scaled(hi, x, sign * xi);
    }
}

/// `y += alpha · x` over the common length (each entry one product and one sum, as in the
/// plain loop): four entries per step on the Cortex-M4F's FPU (`vfp.rs`).
#[inline(always)]
#[allow(unsafe_code)]
pub(super) fn add_scaled(y: &mut [f32], x: &[f32], alpha: f32) {
    let n = y.len().min(x.len());
    let (Some(y), Some(x)) = (y.get_mut(..n), x.get(..n)) else {
        return;
    };
    #[cfg(all(psm_dsp, target_abi = "eabihf"))]
    {
        // SAFETY: `y` and `x` hold `n` entries each and are distinct borrows.
        unsafe { crate::vfp::add_scaled(alpha, y.as_mut_ptr(), x.as_ptr(), n) };
    }
    #[cfg(not(all(psm_dsp, target_abi = "eabihf")))]
    {
        let (y4, y_rest) = y.as_chunks_mut::<4>();
        let (x4, x_rest) = x.as_chunks::<4>();
        for ([y0, y1, y2, y3], &[x0, x1, x2, x3]) in y4.iter_mut().zip(x4) {
            *y0 += alpha * x0;
            *y1 += alpha * x1;
            *y2 += alpha * x2;
            *y3 += alpha * x3;
        }
        for (y, &x) in y_rest.iter_mut().zip(x_rest) {
            *y += alpha * x;
        }
    }
}

/// `s − Σ aⱼbⱼ` over the common length, subtracted one product at a time in order `j = 0, 1, …`
/// (the rounding of the plain loop): four products per step on the Cortex-M4F's FPU.
#[inline(always)]
#[allow(unsafe_code)]
pub(super) fn sub_products(mut s: f32, a: &[f32], b: &[f32]) -> f32 {
    let n = a.len().min(b.len());
    let (Some(a), Some(b)) = (a.get(..n), b.get(..n)) else {
        return s;
    };
    #[cfg(all(psm_dsp, target_abi = "eabihf"))]
    {
        // SAFETY: `a` and `b` hold `n` entries each.
        s = unsafe { crate::vfp::sub_products(s, a.as_ptr(), b.as_ptr(), n) };
    }
    #[cfg(not(all(psm_dsp, target_abi = "eabihf")))]
    {
        let (a4, a_rest) = a.as_chunks::<4>();
        let (b4, b_rest) = b.as_chunks::<4>();
        for (&[a0, a1, a2, a3], &[b0, b1, b2, b3]) in a4.iter().zip(b4) {
            s -= a0 * b0;
            s -= a1 * b1;
            s -= a2 * b2;
            s -= a3 * b3;
        }
        for (&a, &b) in a_rest.iter().zip(b_rest) {
            s -= a * b;
        }
    }
    s
}

/// Factors the symmetric positive definite matrix in the lower triangle of `h` in place,
/// `H = LLᵀ` (the upper triangle is left alone); `false` on a pivot that is not positive and
/// finite. On the Cortex-M4F one FPU kernel, the same operations in the same order as
/// [`cholesky_portable`].
#[inline(always)]
#[allow(unsafe_code)]
pub(super) fn cholesky<const K: usize>(h: &mut [[f32; K]; K]) -> bool {
    #[cfg(all(psm_dsp, target_abi = "eabihf"))]
    if K > 0 {
        // SAFETY: `h` holds `K·K` contiguous `f32`.
        return unsafe { crate::vfp::cholesky_lower(h.as_mut_ptr().cast(), K) } != 0;
    }
    cholesky_portable(h)
}

/// The loop [`cholesky`] runs where it has no kernel: entry `(i, j)`, row by row, is
/// `hᵢⱼ − Σ_{m<j} lᵢₘlⱼₘ` (one product at a time, in order) over `lⱼⱼ`, or its root.
#[inline(always)]
pub(super) fn cholesky_portable<const K: usize>(h: &mut [[f32; K]; K]) -> bool {
    for i in 0..K {
        let (done, rest) = h.split_at_mut(i);
        let Some(hi) = rest.first_mut() else {
            return false;
        };
        for j in 0..=i {
            let lj = done.get(j).unwrap_or(hi);
            let s = hi.get(j).copied().unwrap_or(0.0);
            let s = sub_products(s, hi.get(..j).unwrap_or(&[]), lj);
            let pivot = if j == i {
                if !(s > 0.0 && s.is_finite()) {
                    return false;
                }
                sqrtf(s)
            } else {
                s / lj.get(j).copied().unwrap_or(f32::NAN)
            };
            if let Some(x) = hi.get_mut(j) {
                *x = pivot;
            }
        }
    }
    true
}

/// `x = (LLᵀ)⁻¹r` for the factor `L` in the lower triangle of `l`: forward substitution by
/// rows (`xᵢ ← (xᵢ − Σ_{m<i} lᵢₘxₘ)/lᵢᵢ`, the sum in order, formed as `0 − lᵢ₀x₀ − …` whose
/// rounding is the sum's negated), back substitution by columns, both on the FPU kernels.
#[inline]
pub(super) fn solve_cholesky<const K: usize>(l: &[[f32; K]; K], r: &[f32; K]) -> [f32; K] {
    let mut x = *r;
    for (i, li) in l.iter().enumerate() {
        let (done, rest) = x.split_at_mut(i);
        let (Some(xi), Some(&d)) = (rest.first_mut(), li.get(i)) else {
            break;
        };
        *xi = (*xi + sub_products(0.0, li, done)) / d;
    }
    for (i, li) in l.iter().enumerate().rev() {
        let (done, rest) = x.split_at_mut(i);
        let (Some(xi), Some(&d)) = (rest.first_mut(), li.get(i)) else {
            break;
        };
        *xi /= d;
        add_scaled(done, li, -*xi);
    }
    x
}

/// Scales `w` onto the ball `‖w‖ ≤ radius` when it lies outside.
pub(super) fn project_ball(w: &mut [f32], radius: f32) {
    let n = norm(w);
    if n > radius {
        let s = radius / n;
        w.iter_mut().for_each(|x| *x *= s);
    }
}
