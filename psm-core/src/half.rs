//! IEEE 754 binary16 (`f16`) values with a power-of-two shift: the 16-bit encoding of the
//! per-row scale and offset ([`crate::QuantScheme::Int8PerRowF16`]).
//!
//! A stored value `h` with shift `e` means `f16(h) · 2⁻ᵉ`. The shift moves the 30 binades of
//! `f16`'s normal range onto the values at hand (row scales of `10⁻⁷ … 10⁻³`, offsets of
//! `10⁻⁸ … 1`), and both conversions here are exact: decoding is [`to_f32`] (the same result as
//! the Cortex-M4F's `VCVTB.F32.F16` followed by a multiplication by `2⁻ᵉ`), and encoding
//! ([`exact_bits`]) accepts only values that the format holds exactly, so the rounding (on the
//! host) is the producer's choice.

/// Largest shift an artifact may declare: `f16`'s smallest subnormal `2⁻²⁴` times `2⁻¹⁰⁰` is
/// still a normal `f32`, so every decoded value is exact.
pub const MAX_SHIFT: u8 = 100;

/// The value of the binary16 bits `h` as an `f32` (exact; infinities and NaN included). On
/// the Cortex-M4F one `VCVTB.F32.F16` (IEEE half precision, subnormals kept: the reset state of
/// `FPSCR`), elsewhere [`f16_to_f32_portable`].
#[inline]
#[allow(unsafe_code)]
pub fn f16_to_f32(h: u16) -> f32 {
    #[cfg(all(psm_dsp, target_abi = "eabihf"))]
    {
        let x: u32;
        // SAFETY: register operations on the FPU, with `s0` saved and restored on the stack
        // (an `s` register cannot be declared clobbered on a single-precision FPU); no other
        // memory is touched, and neither are the flags.
        unsafe {
            core::arch::asm!(
                "vpush {{s0}}",
                "vmov s0, {h}",
                "vcvtb.f32.f16 s0, s0",
                "vmov {x}, s0",
                "vpop {{s0}}",
                h = in(reg) u32::from(h),
                x = lateout(reg) x,
                options(pure, readonly, preserves_flags),
            );
        }
        f32::from_bits(x)
    }
    #[cfg(not(all(psm_dsp, target_abi = "eabihf")))]
    {
        f16_to_f32_portable(h)
    }
}

/// [`f16_to_f32`] in portable Rust: the exponent rebiased, subnormals as `m · 2⁻²⁴`.
pub fn f16_to_f32_portable(h: u16) -> f32 {
    let sign = u32::from(h & 0x8000) << 16;
    let exponent = u32::from((h >> 10) & 0x1f);
    let mantissa = u32::from(h & 0x3ff);
    let magnitude = match exponent {
        // Subnormal: mantissa · 2⁻²⁴, both factors exact in f32.
        0 => mantissa as f32 * (1.0 / 16_777_216.0),
        31 if mantissa == 0 => f32::INFINITY,
        31 => f32::NAN,
        _ => f32::from_bits(((exponent + 112) << 23) | (mantissa << 13)),
    };
    f32::from_bits(magnitude.to_bits() | sign)
}

/// `2⁻ˢʰⁱᶠᵗ` (for `shift ≤ MAX_SHIFT`; larger shifts give `2⁻¹⁰⁰`).
pub fn unit(shift: u8) -> f32 {
    let shift = u32::from(shift.min(MAX_SHIFT));
    f32::from_bits((127 - shift) << 23)
}

/// The stored value `h` with shift `shift` as an `f32`: `f16(h) · 2⁻ˢʰⁱᶠᵗ`, exact.
#[inline]
pub fn to_f32(h: u16, shift: u8) -> f32 {
    Decoder::new(shift).get(h)
}

/// Reads stored values at one shift, with `2⁻ˢʰⁱᶠᵗ` computed once for a loop over many.
#[derive(Clone, Copy, Debug)]
pub struct Decoder {
    shift: u8,
    unit: f32,
}

impl Decoder {
    /// A decoder of values stored with `shift`.
    #[inline]
    pub fn new(shift: u8) -> Decoder {
        Decoder {
            shift,
            unit: unit(shift),
        }
    }

    /// The value of the bits `h`, [`to_f32`]: on the Cortex-M4F `VCVTB` and one
    /// multiplication, elsewhere [`to_f32_portable`] (no floating-point multiplication, which
    /// the Cortex-M0 does in software).
    #[inline(always)]
    pub fn get(self, h: u16) -> f32 {
        #[cfg(all(psm_dsp, target_abi = "eabihf"))]
        {
            let _ = self.shift;
            f16_to_f32(h) * self.unit
        }
        #[cfg(not(all(psm_dsp, target_abi = "eabihf")))]
        {
            let _ = self.unit;
            to_f32_portable(h, self.shift)
        }
    }
}

/// [`to_f32`] in integer arithmetic (no floating-point operation but for subnormal `h`, which
/// the soft-float Cortex-M0 would spend a library call on): the shift is subtracted from the
/// rebiased exponent, which stays that of a normal `f32` for every shift up to [`MAX_SHIFT`].
pub fn to_f32_portable(h: u16, shift: u8) -> f32 {
    let shift = u32::from(shift.min(MAX_SHIFT));
    let sign = u32::from(h & 0x8000) << 16;
    let exponent = u32::from((h >> 10) & 0x1f);
    let mantissa = u32::from(h & 0x3ff);
    let magnitude = match exponent {
        // mantissa · 2⁻²⁴⁻ˢʰⁱᶠᵗ, a normal f32 factor.
        0 => mantissa as f32 * f32::from_bits((127 - 24 - shift) << 23),
        31 if mantissa == 0 => f32::INFINITY,
        31 => f32::NAN,
        _ => f32::from_bits(((exponent + 112 - shift) << 23) | (mantissa << 13)),
    };
    f32::from_bits(magnitude.to_bits() | sign)
}

/// Whether the bits `h` hold a finite value (not an infinity, not NaN).
pub fn is_finite(h: u16) -> bool {
    h & 0x7c00 != 0x7c00
}

/// The bits that store `x` with shift `shift` exactly, or `None` when `x` is not finite, the
/// shift exceeds [`MAX_SHIFT`] or `x · 2ˢʰⁱᶠᵗ` is not a binary16 value.
pub fn exact_bits(x: f32, shift: u8) -> Option<u16> {
    if shift > MAX_SHIFT || !x.is_finite() {
        return None;
    }
    let y = x / unit(shift);
    let bits = y.to_bits();
    let sign = ((bits >> 16) & 0x8000) as u16;
    let magnitude = y.abs();
    if magnitude == 0.0 {
        return Some(sign);
    }
    let exponent = ((bits >> 23) & 0xff) as i32 - 127;
    let mantissa = bits & 0x7f_ffff;
    let h = if exponent > 15 {
        return None;
    } else if exponent >= -14 {
        if mantissa & 0x1fff != 0 {
            return None;
        }
        (((exponent + 15) as u16) << 10) | (mantissa >> 13) as u16
    } else {
        // A subnormal binary16 is m · 2⁻²⁴ for an integer m < 1024.
        let m = magnitude * 16_777_216.0;
        let whole = m as u16;
        if f32::from(whole) != m {
            return None;
        }
        whole
    };
    let h = sign | h;
    (to_f32(h, shift).to_bits() == x.to_bits()).then_some(h)
}

/// The shift that maps the largest magnitude of `values` to at most `2¹⁵` (the top of `f16`'s
/// range, less one binade of headroom), as large as that allows, at most [`MAX_SHIFT`].
pub fn shift_for(values: &[f32]) -> u8 {
    let max = values
        .iter()
        .filter(|x| x.is_finite())
        .fold(0.0f32, |m, x| m.max(x.abs()));
    (0..=MAX_SHIFT)
        .rev()
        .find(|&shift| max / unit(shift) <= 32_768.0)
        .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;

    #[test]
    fn every_finite_binary16_value_round_trips_at_every_shift() {
        for shift in [0u8, 1, 17, 25, MAX_SHIFT] {
            for h in 0..=u16::MAX {
                let x = to_f32(h, shift);
                let y = f16_to_f32_portable(h) * unit(shift);
                let z = to_f32_portable(h, shift);
                if !is_finite(h) {
                    assert!(!x.is_finite() && !z.is_finite(), "{h:#06x}");
                    assert_eq!(exact_bits(x, shift), None);
                    continue;
                }
                assert_eq!(z.to_bits(), y.to_bits(), "{h:#06x} << {shift}");
                assert_eq!(exact_bits(x, shift), Some(h), "{h:#06x} << {shift}");
            }
        }
    }

    #[test]
    fn known_values_decode_as_ieee_binary16() {
        // 1.0, the largest finite, the smallest normal and subnormal, −2, −0.
        for (h, x) in [
            (0x3c00u16, 1.0f32),
            (0x7bff, 65_504.0),
            (0x0400, 6.103_515_6e-5),
            (0x0001, 5.960_464_5e-8),
            (0xc000, -2.0),
        ] {
            assert_eq!(f16_to_f32(h), x, "{h:#06x}");
        }
        assert_eq!(f16_to_f32(0x8000).to_bits(), (-0.0f32).to_bits());
        assert!(f16_to_f32(0x7e00).is_nan());
        assert_eq!(to_f32(0x3c00, 20), 1.0 / 1_048_576.0);
    }

    #[test]
    fn values_between_binary16_steps_or_out_of_range_are_not_exact() {
        assert_eq!(exact_bits(1.0 + 1.0 / 4096.0, 0), None);
        assert_eq!(exact_bits(65_536.0, 0), None);
        assert_eq!(exact_bits(1.0e-9, 0), None);
        assert_eq!(exact_bits(f32::NAN, 3), None);
        assert_eq!(exact_bits(1.0, MAX_SHIFT + 1), None);
        assert_eq!(exact_bits(1.0e-9, 40), None);
        assert_eq!(exact_bits(0.75 / 1_048_576.0, 20), Some(0x3a00));
    }

    #[test]
    fn the_shift_puts_the_largest_value_in_the_top_binade() {
        assert_eq!(shift_for(&[1.0]), 15);
        assert_eq!(shift_for(&[1.0e-3, 2.0e-7]), 24);
        assert_eq!(shift_for(&[0.2, 1.0e-4]), 17);
        assert_eq!(shift_for(&[1.0e6]), 0);
        assert_eq!(shift_for(&[]), MAX_SHIFT);
        let s = shift_for(&[1.0e-3]);
        assert!(1.0e-3 / unit(s) <= 32_768.0 && 1.0e-3 / unit(s) > 16_384.0);
    }
}
