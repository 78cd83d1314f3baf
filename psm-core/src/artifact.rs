//! The artifact: a versioned, CRC-protected `postcard` blob holding the quantized basis.
//!
//! Layout: the postcard encoding of the fields below, followed by the CRC-32 (little endian) of
//! those bytes. Numeric arrays are stored as byte strings (`f32` little endian, `i8` raw) so that
//! decoding borrows them straight from flash without copying or alignment requirements.
//! Row `i = (s·nA + a)·nS + s⁺` of the dequantized basis is `φ(s,a,s⁺) = scale[i] · q[i, ·]` with
//! offset `b[i]`; `φ̄(s⁺) = Σ_{s,a} ρ(s,a) φ(s,a,s⁺)` for the uniform `ρ`.

use crate::crc::crc32;
use crate::error::{DecodeError, EncodeError};
use crate::half;
use core::cmp::Ordering;
use serde::{Deserialize, Serialize};

/// The four bytes every artifact starts with.
pub const MAGIC: [u8; 4] = *b"PSMB";
/// The format version this core reads and writes.
pub const FORMAT_VERSION: u16 = 2;
/// Largest basis dimension `k` an artifact may declare.
pub const MAX_K: usize = 1024;

const SCHEMA: &str = "magic:[u8;4] version:u16 schema:u32 n_states:u16 n_actions:u8 k:u16 \
gamma:f32 radius:f32 norm_bound:f32 quant:u8 scale_shift:u8 b_shift:u8 env:bytes width:u16 \
height:u16 cells:[u16le;2nS] phi_scales:[v;R] b:[v;R] phibar:[f32le;nS*k] w_feasible:[f32le;k] \
phi:[i8;R*k] crc32:u32le v=f32le(quant=1)|f16le(quant=2)";

// Evaluated at compile time only, where an out-of-bounds index is a build error.
#[allow(clippy::indexing_slicing)]
const fn fnv1a(bytes: &[u8]) -> u32 {
    let mut hash = 0x811C_9DC5u32;
    let mut i = 0;
    while i < bytes.len() {
        hash ^= bytes[i] as u32;
        hash = hash.wrapping_mul(0x0100_0193);
        i += 1;
    }
    hash
}

/// FNV-1a hash of the field layout, stored in every artifact so a layout change is detected.
pub const SCHEMA_HASH: u32 = fnv1a(SCHEMA.as_bytes());

/// How `φ` is quantized, and how each row's scale and offset `b` are stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum QuantScheme {
    /// Symmetric int8 with one `f32` scale and one `f32` offset per row `(s, a, s⁺)`:
    /// `φ = scale · q`, `|q| ≤ 127`; `k + 8` bytes per row.
    Int8PerRow,
    /// Int8 as [`QuantScheme::Int8PerRow`], with the scale and the offset stored as binary16
    /// values shifted by a power of two each ([`crate::half`]): `k + 4` bytes per row.
    Int8PerRowF16 {
        /// A stored scale `h` is `f16(h) · 2^-scale_shift`.
        scale_shift: u8,
        /// A stored offset `h` is `f16(h) · 2^-b_shift`.
        b_shift: u8,
    },
}

impl QuantScheme {
    /// The scheme's code on the wire.
    pub const fn code(self) -> u8 {
        match self {
            QuantScheme::Int8PerRow => 1,
            QuantScheme::Int8PerRowF16 { .. } => 2,
        }
    }

    /// The scale and offset shifts stored in the header (both 0 for `f32` values).
    pub const fn shifts(self) -> (u8, u8) {
        match self {
            QuantScheme::Int8PerRow => (0, 0),
            QuantScheme::Int8PerRowF16 {
                scale_shift,
                b_shift,
            } => (scale_shift, b_shift),
        }
    }

    /// Bytes of one stored scale or offset: 4 or 2.
    pub const fn value_bytes(self) -> usize {
        match self {
            QuantScheme::Int8PerRow => 4,
            QuantScheme::Int8PerRowF16 { .. } => 2,
        }
    }

    /// Bytes of one basis row in flash: `k` coefficients, a scale and an offset.
    pub const fn row_bytes(self, k: usize) -> usize {
        k + 2 * self.value_bytes()
    }

    fn from_wire(code: u8, scale_shift: u8, b_shift: u8) -> Result<Self, DecodeError> {
        let scheme = match code {
            1 => QuantScheme::Int8PerRow,
            2 => QuantScheme::Int8PerRowF16 {
                scale_shift,
                b_shift,
            },
            other => return Err(DecodeError::UnknownQuantization(other)),
        };
        if scheme.shifts() != (scale_shift, b_shift) || scale_shift > half::MAX_SHIFT {
            return Err(DecodeError::OutOfRange("scale_shift"));
        }
        if b_shift > half::MAX_SHIFT {
            return Err(DecodeError::OutOfRange("b_shift"));
        }
        Ok(scheme)
    }

    /// How a stored value is read: `Some` shifts of the scale and the offset for binary16,
    /// `None` for `f32`.
    pub(crate) fn half_shifts(self) -> Option<(u8, u8)> {
        match self {
            QuantScheme::Int8PerRow => None,
            QuantScheme::Int8PerRowF16 {
                scale_shift,
                b_shift,
            } => Some((scale_shift, b_shift)),
        }
    }
}

/// An `f32` field as its four little-endian bytes, which postcard writes as they are: the same
/// bytes as postcard's own `f32`, read without its fixed-width copy, whose length check is not
/// optimized away at `opt-level = "s"` and would leave a panicking branch in the device build.
mod le_f32 {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    /// Writes `x` as `[u8; 4]`.
    pub fn serialize<S: Serializer>(x: &f32, serializer: S) -> Result<S::Ok, S::Error> {
        x.to_le_bytes().serialize(serializer)
    }

    /// Reads an `[u8; 4]` as an `f32`.
    pub fn deserialize<'de, D: Deserializer<'de>>(deserializer: D) -> Result<f32, D::Error> {
        <[u8; 4]>::deserialize(deserializer).map(f32::from_le_bytes)
    }
}

/// The artifact on the wire: the header, then the arrays (postcard lays nested structs out
/// inline, so the header is also a prefix of the bytes). [`write_artifact`] writes the same
/// layout from typed arrays.
#[derive(Deserialize)]
struct Wire<'a> {
    #[serde(borrow)]
    header: Header<'a>,
    #[serde(borrow)]
    cells: &'a [u8],
    #[serde(borrow)]
    phi_scales: &'a [u8],
    #[serde(borrow)]
    b: &'a [u8],
    #[serde(borrow)]
    phibar: &'a [u8],
    #[serde(borrow)]
    w_feasible: &'a [u8],
    #[serde(borrow)]
    phi: &'a [u8],
}

/// The scalar fields that open an artifact, read without checking the CRC or the arrays.
///
/// For host tools that describe damaged files; a device uses [`Artifact::decode`], which
/// verifies everything.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Header<'a> {
    /// Magic bytes, [`MAGIC`].
    pub magic: [u8; 4],
    /// Format version.
    pub version: u16,
    /// Schema hash; [`SCHEMA_HASH`] for artifacts this core reads.
    pub schema: u32,
    /// Number of states (free cells).
    pub n_states: u16,
    /// Number of actions.
    pub n_actions: u8,
    /// Basis dimension.
    pub k: u16,
    /// Discount factor.
    #[serde(with = "le_f32")]
    pub gamma: f32,
    /// Radius `R` of the weight ball.
    #[serde(with = "le_f32")]
    pub radius: f32,
    /// Bound on the matrix norm of the dequantized basis.
    #[serde(with = "le_f32")]
    pub norm_bound: f32,
    /// Quantization scheme code (see [`QuantScheme::code`]).
    pub quant: u8,
    /// Shift of the binary16 scales (0 for `f32` ones).
    pub scale_shift: u8,
    /// Shift of the binary16 offsets (0 for `f32` ones).
    pub b_shift: u8,
    /// Environment name (UTF-8 as written by the host; the device does not check it).
    #[serde(borrow)]
    pub env: &'a [u8],
    /// Map width in cells.
    pub width: u16,
    /// Map height in cells.
    pub height: u16,
}

impl<'a> Header<'a> {
    /// Reads the header of `bytes`: magic, version (this core's) and the scalar fields.
    pub fn read(bytes: &'a [u8]) -> Result<Self, DecodeError> {
        if bytes.get(..4) != Some(&MAGIC[..]) {
            return Err(DecodeError::BadMagic);
        }
        let (version, _): (u16, _) =
            postcard::take_from_bytes(bytes.get(MAGIC.len()..).unwrap_or(&[]))
                .map_err(|_| DecodeError::TooShort)?;
        if version != FORMAT_VERSION {
            return Err(DecodeError::UnsupportedVersion(version));
        }
        let (header, _): (Header<'a>, _) =
            postcard::take_from_bytes(bytes).map_err(|_| DecodeError::TooShort)?;
        Ok(header)
    }

    /// The header of an artifact with these scalar fields, this core's magic, version and
    /// schema.
    #[allow(clippy::too_many_arguments)]
    fn new(
        n_states: u16,
        n_actions: u8,
        k: u16,
        [gamma, radius, norm_bound]: [f32; 3],
        quant: QuantScheme,
        env: &'a [u8],
        width: u16,
        height: u16,
    ) -> Self {
        let (scale_shift, b_shift) = quant.shifts();
        Header {
            magic: MAGIC,
            version: FORMAT_VERSION,
            schema: SCHEMA_HASH,
            n_states,
            n_actions,
            k,
            gamma,
            radius,
            norm_bound,
            quant: quant.code(),
            scale_shift,
            b_shift,
            env,
            width,
            height,
        }
    }
}

/// Everything an artifact holds, generic in how its arrays are held: as wire bytes
/// ([`ArtifactParts`]) or as typed values ([`ArtifactSpec`]).
#[derive(Clone, Copy, Debug)]
pub struct Contents<Text, Cells, Values, Coefficients> {
    /// Number of cells (states).
    pub n_states: u16,
    /// Number of actions.
    pub n_actions: u8,
    /// Basis dimension.
    pub k: u16,
    /// Discount factor of the successor measures, in `(0, 1)`.
    pub gamma: f32,
    /// Radius `R` of the ball constraint `‖w‖ ≤ R`.
    pub radius: f32,
    /// Upper bound on `λ_max(AᵀA)` of the dequantized basis rows (a step-size bound for
    /// first-order solvers; the current solver does not need it).
    pub norm_bound: f32,
    /// Quantization scheme of `phi`, and how `phi_scales` and `b` are stored; for a typed
    /// binary16 spec each value must be exactly representable at its shift
    /// ([`crate::half::exact_bits`]).
    pub quant: QuantScheme,
    /// Name of the environment the basis was learned on (UTF-8).
    pub env: Text,
    /// Width of the environment's cell grid.
    pub width: u16,
    /// Height of the environment's cell grid.
    pub height: u16,
    /// `(row, col)` grid position of every state, in row-major order (on the wire as
    /// little-endian `u16` pairs).
    pub cells: Cells,
    /// One scale per row (on the wire [`QuantScheme::value_bytes`] bytes each).
    pub phi_scales: Values,
    /// One offset `b` per row (on the wire as the scales).
    pub b: Values,
    /// `φ̄`, `n_states × k`, row-major (`f32`).
    pub phibar: Values,
    /// A strictly feasible `w` (`k` values, `f32`), the anchor of feasibility repair.
    pub w_feasible: Values,
    /// Quantized `φ`, `rows × k`, row-major (`i8`).
    pub phi: Coefficients,
}

/// An artifact as borrowed slices of its wire bytes: what decoding returns (zero-copy), and
/// the input of [`ArtifactParts::encode_into`], which writes those bytes as they are.
pub type ArtifactParts<'a> = Contents<&'a [u8], &'a [u8], &'a [u8], &'a [u8]>;

/// A new artifact as typed arrays, the input of [`ArtifactSpec::encode_into`], which packs
/// them into the wire layout itself (without allocating).
pub type ArtifactSpec<'a> = Contents<&'a str, &'a [(u16, u16)], &'a [f32], &'a [i8]>;

/// A decoded artifact: validated header fields and zero-copy views into the blob.
#[derive(Clone, Copy, Debug)]
pub struct Artifact<'a> {
    parts: ArtifactParts<'a>,
}

/// One dequantizable basis row `φ(s,a,s⁺) = scale · q` with offset `b`.
#[derive(Clone, Copy, Debug)]
pub struct Row<'a> {
    /// Quantized coefficients (`i8` stored as bytes), `k` of them.
    pub q: &'a [u8],
    /// Dequantization scale of this row.
    pub scale: f32,
    /// Offset `b(s,a,s⁺)`.
    pub b: f32,
}

impl Row<'_> {
    /// Returns `φᵀw + b`, the row's successor-measure value at `w`.
    #[inline]
    pub fn value(&self, w: &[f32]) -> f32 {
        self.dot(w) + self.b
    }

    /// Returns `φᵀw` (without the offset).
    ///
    /// Never inlined: the solver calls it from a dozen places, and one copy keeps the device's
    /// flash small for a call per row of `k` multiply-adds.
    #[inline(never)]
    pub fn dot(&self, w: &[f32]) -> f32 {
        let (q4, q_rest) = self.q.as_chunks::<4>();
        let (w4, w_rest) = w.as_chunks::<4>();
        self.scale * (lane_sum(q4, w4) + tail_sum(q_rest, w_rest))
    }

    /// Returns `(φᵀx + b, φᵀy + b)`, each rounded as [`Row::value`], in one pass over the row
    /// (never inlined, as [`Row::dot`]): the streaming pass values a violated row at both ends
    /// of its segment.
    #[inline(never)]
    pub fn values(&self, x: &[f32], y: &[f32]) -> (f32, f32) {
        let (q4, q_rest) = self.q.as_chunks::<4>();
        let (x4, x_rest) = x.as_chunks::<4>();
        let (y4, y_rest) = y.as_chunks::<4>();
        let (sx, sy) = lane_sums(q4, x4, y4);
        (
            self.scale * (sx + tail_sum(q_rest, x_rest)) + self.b,
            self.scale * (sy + tail_sum(q_rest, y_rest)) + self.b,
        )
    }

    /// Returns `‖φ‖²`.
    pub fn norm_squared(&self) -> f32 {
        let sum: i32 = self
            .q
            .iter()
            .map(|&q| (q as i8 as i32) * (q as i8 as i32))
            .sum();
        self.scale * self.scale * sum as f32
    }

    /// Adds `alpha · φ` to `acc` (never inlined, as [`Row::dot`]).
    #[inline(never)]
    #[allow(unsafe_code)]
    pub fn add_scaled_to(&self, alpha: f32, acc: &mut [f32]) {
        let a = alpha * self.scale;
        let n = acc.len().min(self.q.len());
        let (Some(acc), Some(q)) = (acc.get_mut(..n), self.q.get(..n)) else {
            return;
        };
        #[cfg(all(psm_dsp, target_abi = "eabihf"))]
        let (acc, q) = {
            let blocks = n / 4;
            if blocks > 0 {
                // SAFETY: `acc` and `q` hold `n ≥ 4·blocks` entries each; the kernel does the
                // loop below's operations.
                unsafe { crate::vfp::add_row(a, acc.as_mut_ptr(), q.as_ptr(), blocks) };
            }
            (
                acc.get_mut(4 * blocks..).unwrap_or(&mut []),
                q.get(4 * blocks..).unwrap_or(&[]),
            )
        };
        for (x, &q) in acc.iter_mut().zip(q) {
            *x += a * (q as i8 as f32);
        }
    }
}

/// `((a₀ + a₁) + a₂) + a₃` of the four lanes `a_l = Σᵢ q[4i + l]·w[4i + l]` of [`Row::dot`]
/// over the common blocks, each lane accumulated in order (on the Cortex-M4F's FPU by the
/// kernels of `vfp.rs`).
#[inline(always)]
#[allow(unsafe_code)]
fn lane_sum(q4: &[[u8; 4]], w4: &[[f32; 4]]) -> f32 {
    #[cfg(all(psm_dsp, target_abi = "eabihf"))]
    {
        let blocks = q4.len().min(w4.len());
        if blocks == 0 {
            return glam::Vec4::ZERO.element_sum();
        }
        // SAFETY: `q4` and `w4` hold at least `blocks ≥ 1` blocks of four entries each.
        unsafe { crate::vfp::dot_lanes(q4.as_ptr().cast(), w4.as_ptr().cast(), blocks) }
    }
    #[cfg(not(all(psm_dsp, target_abi = "eabihf")))]
    {
        let mut acc = glam::Vec4::ZERO;
        for (&[q0, q1, q2, q3], &[w0, w1, w2, w3]) in q4.iter().zip(w4) {
            let qv = glam::Vec4::new(
                q0 as i8 as f32,
                q1 as i8 as f32,
                q2 as i8 as f32,
                q3 as i8 as f32,
            );
            acc += qv * glam::Vec4::new(w0, w1, w2, w3);
        }
        acc.element_sum()
    }
}

/// `Σ q[j]·w[j]` over the entries after the last whole block of four, summed in order.
#[inline(always)]
fn tail_sum(q_rest: &[u8], w_rest: &[f32]) -> f32 {
    q_rest
        .iter()
        .zip(w_rest)
        .map(|(&q, &w)| q as i8 as f32 * w)
        .sum()
}

/// [`lane_sum`] of `q` against `x` and against `y` at once, over the blocks the three share.
#[inline(always)]
#[allow(unsafe_code)]
fn lane_sums(q4: &[[u8; 4]], x4: &[[f32; 4]], y4: &[[f32; 4]]) -> (f32, f32) {
    #[cfg(all(psm_dsp, target_abi = "eabihf"))]
    {
        let blocks = q4.len().min(x4.len()).min(y4.len());
        if blocks == 0 {
            let zero = glam::Vec4::ZERO.element_sum();
            return (zero, zero);
        }
        // SAFETY: `q4`, `x4` and `y4` hold at least `blocks ≥ 1` blocks of four entries each.
        let pair = unsafe {
            crate::vfp::dot_lanes2(
                q4.as_ptr().cast(),
                x4.as_ptr().cast(),
                y4.as_ptr().cast(),
                blocks,
            )
        };
        (pair.x, pair.y)
    }
    #[cfg(not(all(psm_dsp, target_abi = "eabihf")))]
    {
        // Each byte converted once (on the Cortex-M0 a library call).
        let (mut ax, mut ay) = (glam::Vec4::ZERO, glam::Vec4::ZERO);
        for ((&[q0, q1, q2, q3], &x), &y) in q4.iter().zip(x4).zip(y4) {
            let qv = glam::Vec4::new(
                q0 as i8 as f32,
                q1 as i8 as f32,
                q2 as i8 as f32,
                q3 as i8 as f32,
            );
            ax += qv * glam::Vec4::from_array(x);
            ay += qv * glam::Vec4::from_array(y);
        }
        (ax.element_sum(), ay.element_sum())
    }
}

fn le4(c: &[u8]) -> [u8; 4] {
    <[u8; 4]>::try_from(c).unwrap_or_default()
}

/// Reads little-endian `f32` values from a byte slice (a trailing partial value is ignored).
pub fn f32s(bytes: &[u8]) -> impl Iterator<Item = f32> + '_ {
    Words(bytes).map(f32::from_le_bytes)
}

/// The 4-byte words of a slice, without the runtime chunk size (and its division) of
/// `chunks_exact`, so that no panicking branch reaches the device build.
struct Words<'a>(&'a [u8]);

impl Iterator for Words<'_> {
    type Item = [u8; 4];

    #[inline]
    fn next(&mut self) -> Option<[u8; 4]> {
        let (word, rest) = self.0.split_first_chunk::<4>()?;
        self.0 = rest;
        Some(*word)
    }
}

/// The stored scales or offsets of a slice, as `f32`: little-endian `f32` words, or binary16
/// halves read by a decoder of their shift ([`crate::half`]).
pub(crate) struct Values<'a> {
    bytes: &'a [u8],
    shift: Option<half::Decoder>,
}

impl Values<'_> {
    /// The values from entry `start` on (none past the end).
    pub(crate) fn skip_to(self, start: usize) -> Self {
        let width = if self.shift.is_some() { 2 } else { 4 };
        let bytes = start
            .checked_mul(width)
            .and_then(|at| self.bytes.get(at..))
            .unwrap_or(&[]);
        Values { bytes, ..self }
    }
}

impl Iterator for Values<'_> {
    type Item = f32;

    #[inline]
    fn next(&mut self) -> Option<f32> {
        match self.shift {
            None => {
                let (word, rest) = self.bytes.split_first_chunk::<4>()?;
                self.bytes = rest;
                Some(f32::from_le_bytes(*word))
            }
            Some(decoder) => {
                let (h, rest) = self.bytes.split_first_chunk::<2>()?;
                self.bytes = rest;
                Some(decoder.get(u16::from_le_bytes(*h)))
            }
        }
    }
}

/// The rows of an artifact, streamed: `k` quantized entries, a scale and an offset each.
struct Rows<'a> {
    phi: &'a [u8],
    scales: Values<'a>,
    b: Values<'a>,
    k: usize,
}

impl<'a> Iterator for Rows<'a> {
    type Item = Row<'a>;

    #[inline]
    fn next(&mut self) -> Option<Row<'a>> {
        let (q, rest) = self.phi.split_at_checked(self.k)?;
        let (scale, b) = (self.scales.next()?, self.b.next()?);
        self.phi = rest;
        Some(Row { q, scale, b })
    }
}

/// `(row, col)` of a 4-byte cell entry.
fn cell_of([r0, r1, c0, c1]: [u8; 4]) -> (u16, u16) {
    (u16::from_le_bytes([r0, r1]), u16::from_le_bytes([c0, c1]))
}

/// Stored value `index` of a scale or offset array (`shift` as in [`Values`]).
fn value_at(bytes: &[u8], index: usize, shift: Option<half::Decoder>) -> Option<f32> {
    let width = if shift.is_some() { 2 } else { 4 };
    let start = index.checked_mul(width)?;
    Values {
        bytes: bytes.get(start..start.checked_add(width)?)?,
        shift,
    }
    .next()
}

fn check_len(
    actual: usize,
    expected: Option<usize>,
    field: &'static str,
) -> Result<(), DecodeError> {
    if Some(actual) == expected {
        Ok(())
    } else {
        Err(DecodeError::DimensionMismatch(field))
    }
}

/// Whether every stored value of `bytes` is finite: `f32` words when `width` is 4, binary16
/// halves otherwise (a finite half stays finite at every shift). One loop for every array.
fn all_finite(bytes: &[u8], width: usize) -> bool {
    if width == 4 {
        Words(bytes).all(|word| f32::from_le_bytes(word).is_finite())
    } else {
        let (halves, _) = bytes.as_chunks::<2>();
        halves
            .iter()
            .all(|&h| half::is_finite(u16::from_le_bytes(h)))
    }
}

impl<Text: AsRef<[u8]>, Cells, Values, Coefficients> Contents<Text, Cells, Values, Coefficients> {
    /// Number of basis rows, `nS · nA · nS`.
    pub fn n_rows(&self) -> Option<usize> {
        (self.n_states as usize)
            .checked_mul(self.n_actions as usize)?
            .checked_mul(self.n_states as usize)
    }

    /// Bytes of the six arrays on the wire, in wire order (cells, scales, offsets, `φ̄`,
    /// anchor, `φ`), as the dimensions fix them; `None` where a length overflows.
    fn array_lens(&self) -> [Option<usize>; 6] {
        let (n_states, k) = (self.n_states as usize, self.k as usize);
        let rows = self.n_rows();
        let values = rows.and_then(|r| r.checked_mul(self.quant.value_bytes()));
        [
            n_states.checked_mul(4),
            values,
            values,
            n_states.checked_mul(k).and_then(|x| x.checked_mul(4)),
            k.checked_mul(4),
            rows.and_then(|r| r.checked_mul(k)),
        ]
    }

    /// The header that opens the encoded artifact.
    fn header(&self) -> Header<'_> {
        Header::new(
            self.n_states,
            self.n_actions,
            self.k,
            [self.gamma, self.radius, self.norm_bound],
            self.quant,
            self.env.as_ref(),
            self.width,
            self.height,
        )
    }

    /// The exact length of the encoded artifact (header, the six arrays with their length
    /// prefixes, CRC), from the scalar fields alone: the arrays are not read, so a spec with
    /// empty arrays sizes an artifact before its basis exists. `None` if a length overflows.
    pub fn encoded_len(&self) -> Option<usize> {
        let header = self.header();
        let header =
            postcard::serialize_with_flavor(&header, postcard::ser_flavors::Size::default())
                .ok()?;
        self.array_lens()
            .into_iter()
            .try_fold(header + CRC_BYTES, |total, len| {
                total.checked_add(varint_len(len?))?.checked_add(len?)
            })
    }
}

/// Bytes of the CRC-32 that closes an artifact.
const CRC_BYTES: usize = 4;

/// Bytes of `value` as an unsigned LEB128 varint ([`Writer::varint`]).
fn varint_len(value: usize) -> usize {
    let bits = usize::BITS - value.leading_zeros();
    (bits as usize).div_ceil(7).max(1)
}

impl<'a> ArtifactParts<'a> {
    /// The stored scales, as `f32`.
    pub(crate) fn scales(&self) -> Values<'a> {
        Values {
            bytes: self.phi_scales,
            shift: self
                .quant
                .half_shifts()
                .map(|(scale, _)| half::Decoder::new(scale)),
        }
    }

    /// The stored offsets, as `f32`.
    pub(crate) fn offsets(&self) -> Values<'a> {
        Values {
            bytes: self.b,
            shift: self.quant.half_shifts().map(|(_, b)| half::Decoder::new(b)),
        }
    }

    /// Checks dimensions, ranges and finiteness: everything decoding checks after the CRC.
    pub fn validate(&self) -> Result<(), DecodeError> {
        self.validate_shape()?;
        let width = self.quant.value_bytes();
        for (bytes, width, field) in [
            (self.phi_scales, width, "phi_scales"),
            (self.b, width, "b"),
            (self.phibar, 4, "phibar"),
            (self.w_feasible, 4, "w_feasible"),
        ] {
            if !all_finite(bytes, width) {
                return Err(DecodeError::NonFinite(field));
            }
        }
        // In the grid and in row-major order, which state numbering follows and
        // `Artifact::state_at` searches by.
        let mut previous = None;
        for c in Words(self.cells) {
            let (row, col) = cell_of(c);
            if row >= self.height || col >= self.width {
                return Err(DecodeError::OutOfRange("cells"));
            }
            if previous >= Some((row, col)) {
                return Err(DecodeError::UnsortedCells);
            }
            previous = Some((row, col));
        }
        Ok(())
    }

    /// The checks of [`ArtifactParts::validate`] that take constant time: dimensions, scalar
    /// fields and array lengths, but not the values stored in the arrays.
    fn validate_shape(&self) -> Result<(), DecodeError> {
        let n_states = self.n_states as usize;
        let k = self.k as usize;
        if n_states == 0 {
            return Err(DecodeError::OutOfRange("n_states"));
        }
        if self.n_actions == 0 {
            return Err(DecodeError::OutOfRange("n_actions"));
        }
        if k == 0 || k > MAX_K {
            return Err(DecodeError::OutOfRange("k"));
        }
        let (scale_shift, b_shift) = self.quant.shifts();
        QuantScheme::from_wire(self.quant.code(), scale_shift, b_shift)?;
        for (value, field) in [
            (self.gamma, "gamma"),
            (self.radius, "radius"),
            (self.norm_bound, "norm_bound"),
        ] {
            if !value.is_finite() {
                return Err(DecodeError::NonFinite(field));
            }
        }
        if !(self.gamma > 0.0 && self.gamma < 1.0) {
            return Err(DecodeError::OutOfRange("gamma"));
        }
        if self.radius <= 0.0 {
            return Err(DecodeError::OutOfRange("radius"));
        }
        if self.norm_bound <= 0.0 {
            return Err(DecodeError::OutOfRange("norm_bound"));
        }
        let [cells, phi_scales, b, phibar, w_feasible, phi] = self.array_lens();
        check_len(self.cells.len(), cells, "cells")?;
        check_len(self.phi_scales.len(), phi_scales, "phi_scales")?;
        check_len(self.b.len(), b, "b")?;
        check_len(self.phibar.len(), phibar, "phibar")?;
        check_len(self.w_feasible.len(), w_feasible, "w_feasible")?;
        check_len(self.phi.len(), phi, "phi")?;
        Ok(())
    }

    /// Validates the parts and writes their bytes as they are into `out` (postcard body, then
    /// CRC-32); returns the length used.
    pub fn encode_into(&self, out: &mut [u8]) -> Result<usize, EncodeError> {
        self.validate().map_err(EncodeError::Invalid)?;
        let header = self.header();
        write_artifact(
            &header,
            [
                &self.cells,
                &self.phi_scales,
                &self.b,
                &self.phibar,
                &self.w_feasible,
                &self.phi,
            ],
            out,
        )
    }

    /// An upper bound on the encoded size, for sizing the output buffer.
    pub fn max_encoded_len(&self) -> usize {
        let slices = self.env.len()
            + self.cells.len()
            + self.phi_scales.len()
            + self.b.len()
            + self.phibar.len()
            + self.w_feasible.len()
            + self.phi.len();
        slices + HEADER_AND_LENGTHS
    }
}

/// More than the header's scalars, the six array lengths and the CRC take.
const HEADER_AND_LENGTHS: usize = 8 * 10 + 64;

impl ArtifactSpec<'_> {
    /// An upper bound on the encoded size, for sizing the output buffer.
    pub fn max_encoded_len(&self) -> usize {
        let values = self.phi_scales.len() + self.b.len();
        self.env.len()
            + 4 * self.cells.len()
            + self.quant.value_bytes() * values
            + 4 * (self.phibar.len() + self.w_feasible.len())
            + self.phi.len()
            + HEADER_AND_LENGTHS
    }

    /// Packs the arrays into `out` in the wire layout (postcard body, then CRC-32), checks the
    /// result as decoding does, and returns the length used.
    pub fn encode_into(&self, out: &mut [u8]) -> Result<usize, EncodeError> {
        let header = self.header();
        let (scale_shift, b_shift) = self.quant.shifts();
        let (scales, b) = match self.quant {
            QuantScheme::Int8PerRow => (Stored::F32(self.phi_scales), Stored::F32(self.b)),
            QuantScheme::Int8PerRowF16 { .. } => (
                Stored::F16(self.phi_scales, scale_shift, "phi_scales"),
                Stored::F16(self.b, b_shift, "b"),
            ),
        };
        let len = write_artifact(
            &header,
            [
                &Cells(self.cells),
                &scales,
                &b,
                &Stored::F32(self.phibar),
                &Stored::F32(self.w_feasible),
                &Coefficients(self.phi),
            ],
            out,
        )?;
        let written = out.get(..len).ok_or(EncodeError::BufferTooSmall)?;
        Artifact::decode_trusting_crc(written).map_err(EncodeError::Invalid)?;
        Ok(len)
    }
}

/// Where [`write_artifact`] puts the bytes.
struct Writer<'o> {
    out: &'o mut [u8],
    at: usize,
}

impl Writer<'_> {
    fn put(&mut self, bytes: &[u8]) -> Result<(), EncodeError> {
        let end = self.at + bytes.len();
        self.out
            .get_mut(self.at..end)
            .ok_or(EncodeError::BufferTooSmall)?
            .copy_from_slice(bytes);
        self.at = end;
        Ok(())
    }

    /// An unsigned LEB128 varint, as postcard writes lengths.
    fn varint(&mut self, mut value: usize) -> Result<(), EncodeError> {
        loop {
            let low = (value & 0x7f) as u8;
            value >>= 7;
            if value == 0 {
                return self.put(&[low]);
            }
            self.put(&[low | 0x80])?;
        }
    }
}

/// One array of the wire layout: postcard's byte string, a varint length then the bytes.
trait Field {
    /// Bytes of the content.
    fn len(&self) -> usize;
    /// Writes the content.
    fn write(&self, w: &mut Writer<'_>) -> Result<(), EncodeError>;
}

impl Field for &[u8] {
    fn len(&self) -> usize {
        <[u8]>::len(self)
    }

    fn write(&self, w: &mut Writer<'_>) -> Result<(), EncodeError> {
        w.put(self)
    }
}

/// Cells as pairs of little-endian `u16`.
struct Cells<'a>(&'a [(u16, u16)]);

impl Field for Cells<'_> {
    fn len(&self) -> usize {
        4 * self.0.len()
    }

    fn write(&self, w: &mut Writer<'_>) -> Result<(), EncodeError> {
        self.0.iter().try_for_each(|&(row, col)| {
            w.put(&row.to_le_bytes())?;
            w.put(&col.to_le_bytes())
        })
    }
}

/// `i8` coefficients, one byte each.
struct Coefficients<'a>(&'a [i8]);

impl Field for Coefficients<'_> {
    fn len(&self) -> usize {
        self.0.len()
    }

    fn write(&self, w: &mut Writer<'_>) -> Result<(), EncodeError> {
        self.0.iter().try_for_each(|&q| w.put(&q.to_le_bytes()))
    }
}

/// `f32` values, little endian, or binary16 values stored exactly at a shift.
enum Stored<'a> {
    F32(&'a [f32]),
    F16(&'a [f32], u8, &'static str),
}

impl Field for Stored<'_> {
    fn len(&self) -> usize {
        match self {
            Stored::F32(values) => 4 * values.len(),
            Stored::F16(values, _, _) => 2 * values.len(),
        }
    }

    fn write(&self, w: &mut Writer<'_>) -> Result<(), EncodeError> {
        match *self {
            Stored::F32(values) => values.iter().try_for_each(|x| w.put(&x.to_le_bytes())),
            Stored::F16(values, shift, field) => values.iter().try_for_each(|&x| {
                if !x.is_finite() {
                    return Err(EncodeError::Invalid(DecodeError::NonFinite(field)));
                }
                let h = half::exact_bits(x, shift).ok_or(EncodeError::NotRepresentable(field))?;
                w.put(&h.to_le_bytes())
            }),
        }
    }
}

/// Writes an artifact: `header` (postcard), the six arrays in wire order (cells, scales,
/// offsets, `φ̄`, anchor, `φ`), each a byte string, then the CRC-32 of everything before it.
/// The one writer of the layout that [`Wire`] reads.
fn write_artifact(
    header: &Header<'_>,
    fields: [&dyn Field; 6],
    out: &mut [u8],
) -> Result<usize, EncodeError> {
    let at = postcard::to_slice(header, out)
        .map_err(|_| EncodeError::BufferTooSmall)?
        .len();
    let mut w = Writer { out, at };
    for field in fields {
        w.varint(field.len())?;
        field.write(&mut w)?;
    }
    let body = w.at;
    let crc = crc32(w.out.get(..body).ok_or(EncodeError::BufferTooSmall)?);
    w.put(&crc.to_le_bytes())?;
    Ok(w.at)
}

/// How much [`Artifact`] decoding checks.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Checks {
    All,
    AllButCrc,
    Shape,
}

impl<'a> Artifact<'a> {
    /// Decodes and validates an artifact, borrowing its arrays from `bytes`.
    pub fn decode(bytes: &'a [u8]) -> Result<Self, DecodeError> {
        Self::decode_inner(bytes, Checks::All)
    }

    /// Decodes like [`Artifact::decode`] but trusts the closing CRC-32, for bytes the caller has
    /// already checked (e.g. piecewise with [`crate::crc::Crc32`]) and not changed since.
    ///
    /// Every structural check still runs, so arbitrary bytes give an error, never a panic.
    pub fn decode_trusting_crc(bytes: &'a [u8]) -> Result<Self, DecodeError> {
        Self::decode_inner(bytes, Checks::AllButCrc)
    }

    /// Decodes bytes that already passed [`Artifact::decode`] (or
    /// [`Artifact::decode_trusting_crc`]) and have not changed since, in constant time: for a
    /// device that re-opens its active flash slot every control tick.
    ///
    /// It checks the structure (dimensions, scalar fields, array lengths) but neither the CRC
    /// nor the values stored in the arrays; on other bytes it still returns an error or an
    /// artifact whose use cannot panic, but whose results are meaningless.
    pub fn reopen(bytes: &'a [u8]) -> Result<Self, DecodeError> {
        Self::decode_inner(bytes, Checks::Shape)
    }

    fn decode_inner(bytes: &'a [u8], checks: Checks) -> Result<Self, DecodeError> {
        let check_crc = checks == Checks::All;
        if bytes.len() < 4 + 1 + 4 {
            return Err(DecodeError::TooShort);
        }
        if bytes.get(..4) != Some(&MAGIC[..]) {
            return Err(DecodeError::BadMagic);
        }
        let version = bytes.get(MAGIC.len()..).unwrap_or(&[]);
        let (version, _): (u16, _) =
            postcard::take_from_bytes(version).map_err(|_| DecodeError::Malformed)?;
        if version != FORMAT_VERSION {
            return Err(DecodeError::UnsupportedVersion(version));
        }
        let Some((body, crc_bytes)) = bytes.split_last_chunk::<4>() else {
            return Err(DecodeError::TooShort);
        };
        let stored = u32::from_le_bytes(*crc_bytes);
        if check_crc && crc32(body) != stored {
            return Err(DecodeError::BadCrc);
        }
        let (wire, rest): (Wire<'a>, _) =
            postcard::take_from_bytes(body).map_err(|_| DecodeError::Malformed)?;
        if !rest.is_empty() {
            return Err(DecodeError::TrailingBytes);
        }
        let header = wire.header;
        if header.schema != SCHEMA_HASH {
            return Err(DecodeError::SchemaMismatch);
        }
        let parts = ArtifactParts {
            n_states: header.n_states,
            n_actions: header.n_actions,
            k: header.k,
            gamma: header.gamma,
            radius: header.radius,
            norm_bound: header.norm_bound,
            quant: QuantScheme::from_wire(header.quant, header.scale_shift, header.b_shift)?,
            env: header.env,
            width: header.width,
            height: header.height,
            cells: wire.cells,
            phi_scales: wire.phi_scales,
            b: wire.b,
            phibar: wire.phibar,
            w_feasible: wire.w_feasible,
            phi: wire.phi,
        };
        if checks == Checks::Shape {
            parts.validate_shape()?;
        } else {
            parts.validate()?;
        }
        Ok(Artifact { parts })
    }

    /// The validated fields as borrowed parts.
    pub fn parts(&self) -> &ArtifactParts<'a> {
        &self.parts
    }

    /// Number of states (cells).
    pub fn n_states(&self) -> usize {
        self.parts.n_states as usize
    }

    /// Number of actions.
    pub fn n_actions(&self) -> usize {
        self.parts.n_actions as usize
    }

    /// Basis dimension `k`.
    pub fn k(&self) -> usize {
        self.parts.k as usize
    }

    /// Discount factor.
    pub fn gamma(&self) -> f32 {
        self.parts.gamma
    }

    /// Radius of the ball constraint on `w`.
    pub fn radius(&self) -> f32 {
        self.parts.radius
    }

    /// Upper bound on `λ_max(AᵀA)` of the dequantized rows.
    pub fn norm_bound(&self) -> f32 {
        self.parts.norm_bound
    }

    /// Name of the environment, as the bytes the host wrote (UTF-8 from `psm export`; the
    /// device compares them, it does not need to check them).
    pub fn env(&self) -> &'a [u8] {
        self.parts.env
    }

    /// Name of the environment as text, or `None` when its bytes are not UTF-8 (for the
    /// host's display: the device does not link the check).
    pub fn env_str(&self) -> Option<&'a str> {
        core::str::from_utf8(self.parts.env).ok()
    }

    /// How the basis is quantized and its scales and offsets are stored.
    pub fn quant(&self) -> QuantScheme {
        self.parts.quant
    }

    /// Number of basis rows `nS · nA · nS` (validated not to overflow).
    pub fn n_rows(&self) -> usize {
        self.parts.n_rows().unwrap_or(0)
    }

    /// Index of row `(s, a, s⁺)`, or `None` when out of range.
    pub fn row_index(&self, s: usize, a: usize, s_plus: usize) -> Option<usize> {
        let (n_s, n_a) = (self.n_states(), self.n_actions());
        if s >= n_s || a >= n_a || s_plus >= n_s {
            return None;
        }
        Some((s * n_a + a) * n_s + s_plus)
    }

    /// Row `index` of the basis, or `None` when out of range (out of line: the solver reads
    /// rows by index in many places, one copy keeps the device's code small).
    #[inline(never)]
    pub fn row(&self, index: usize) -> Option<Row<'a>> {
        let k = self.k();
        let start = index.checked_mul(k)?;
        let (scales, offsets) = (self.parts.scales(), self.parts.offsets());
        Some(Row {
            q: self.parts.phi.get(start..start.checked_add(k)?)?,
            scale: value_at(scales.bytes, index, scales.shift)?,
            b: value_at(offsets.bytes, index, offsets.shift)?,
        })
    }

    /// All rows in order, streamed from the blob.
    pub fn rows(&self) -> impl Iterator<Item = Row<'a>> + 'a {
        self.rows_from(0)
    }

    /// The rows from index `start` on, streamed (none when `start` is past the last row).
    pub fn rows_from(&self, start: usize) -> impl Iterator<Item = Row<'a>> + 'a {
        let k = self.k().max(1);
        let tail = |bytes: &'a [u8], width: usize| {
            start
                .checked_mul(width)
                .and_then(|at| bytes.get(at..))
                .unwrap_or(&[])
        };
        Rows {
            phi: tail(self.parts.phi, k),
            scales: self.parts.scales().skip_to(start),
            b: self.parts.offsets().skip_to(start),
            k,
        }
    }

    /// `φ̄(s⁺)` as `k` values, or an empty iterator when `s_plus` is out of range.
    pub fn phibar(&self, s_plus: usize) -> impl Iterator<Item = f32> + 'a {
        let k = self.k();
        let bytes = s_plus
            .checked_mul(k * 4)
            .and_then(|start| self.parts.phibar.get(start..start + k * 4))
            .unwrap_or(&[]);
        f32s(bytes)
    }

    /// The strictly feasible anchor `w` shipped with the basis.
    pub fn w_feasible(&self) -> impl Iterator<Item = f32> + 'a {
        f32s(self.parts.w_feasible)
    }

    /// Grid `(row, col)` of state `s`.
    pub fn cell(&self, s: usize) -> Option<(u16, u16)> {
        let start = s.checked_mul(4)?;
        let c = self.parts.cells.get(start..start.checked_add(4)?)?;
        Some(cell_of(le4(c)))
    }

    /// State at grid position `(row, col)`, or `None` for a wall or outside the grid: a binary
    /// search over the cells, which decoding checked to be in strictly row-major order.
    pub fn state_at(&self, row: u16, col: u16) -> Option<usize> {
        let (mut lo, mut hi) = (0, self.n_states());
        while lo < hi {
            let mid = lo + (hi - lo) / 2;
            match self.cell(mid)?.cmp(&(row, col)) {
                Ordering::Less => lo = mid + 1,
                Ordering::Greater => hi = mid,
                Ordering::Equal => return Some(mid),
            }
        }
        None
    }
}

#[cfg(test)]
pub(crate) mod tests {
    extern crate std;
    use super::*;
    use std::vec;
    use std::vec::Vec;

    /// Owned byte arrays for a small artifact, so tests can build [`ArtifactParts`] from them.
    #[derive(Clone)]
    pub(crate) struct Owned {
        pub n_states: u16,
        pub n_actions: u8,
        pub k: u16,
        pub cells: Vec<u8>,
        pub scales: Vec<u8>,
        pub b: Vec<u8>,
        pub phibar: Vec<u8>,
        pub w_feasible: Vec<u8>,
        pub phi: Vec<u8>,
    }

    fn le(values: &[f32]) -> Vec<u8> {
        values.iter().flat_map(|v| v.to_le_bytes()).collect()
    }

    impl Owned {
        /// An artifact whose rows are `q / 127` with per-row scale `1/127`.
        pub(crate) fn new(
            n_states: u16,
            n_actions: u8,
            k: u16,
            q: &[i8],
            b: &[f32],
            phibar: &[f32],
        ) -> Owned {
            let rows = n_states as usize * n_actions as usize * n_states as usize;
            let cells = (0..n_states)
                .flat_map(|s| [0u16, s].into_iter().flat_map(u16::to_le_bytes))
                .collect();
            Owned {
                n_states,
                n_actions,
                k,
                cells,
                scales: le(&vec![1.0 / 127.0; rows]),
                b: le(b),
                phibar: le(phibar),
                w_feasible: le(&vec![0.0; k as usize]),
                phi: q.iter().map(|&x| x as u8).collect(),
            }
        }

        pub(crate) fn parts(&self) -> ArtifactParts<'_> {
            ArtifactParts {
                n_states: self.n_states,
                n_actions: self.n_actions,
                k: self.k,
                gamma: 0.9,
                radius: 10.0,
                norm_bound: 2.0,
                quant: QuantScheme::Int8PerRow,
                env: b"test",
                width: self.n_states,
                height: 1,
                cells: &self.cells,
                phi_scales: &self.scales,
                b: &self.b,
                phibar: &self.phibar,
                w_feasible: &self.w_feasible,
                phi: &self.phi,
            }
        }

        pub(crate) fn encode(&self) -> Vec<u8> {
            let parts = self.parts();
            let mut out = vec![0u8; parts.max_encoded_len()];
            let len = parts.encode_into(&mut out).unwrap();
            out.truncate(len);
            out
        }
    }

    /// A xorshift generator of 64-bit words from `state` (nonzero): the tests' fixed draws.
    pub(crate) fn xorshift64(mut state: u64) -> impl FnMut() -> u64 {
        move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        }
    }

    /// Two states, one action, k = 2: rows bound `w` to the box `[-1, 1]²`.
    pub(crate) fn box_artifact() -> Owned {
        let q = [-127, 0, 0, -127, 0, 127, 127, 0];
        Owned::new(2, 1, 2, &q, &[1.0; 4], &[1.0, 0.0, 0.0, 1.0])
    }

    /// The box of [`box_artifact`] as typed arrays in `quant`, with values every scheme holds
    /// exactly (scales `1/128`, offsets `1`, `0.75`, `2⁻²⁰`, `3`).
    fn box_spec<'a>(
        quant: QuantScheme,
        cells: &'a [(u16, u16)],
        arrays: &'a BoxArrays,
    ) -> ArtifactSpec<'a> {
        ArtifactSpec {
            n_states: 2,
            n_actions: 1,
            k: 2,
            gamma: 0.9,
            radius: 10.0,
            norm_bound: 2.0,
            quant,
            env: "box",
            width: 2,
            height: 1,
            cells,
            phi_scales: &arrays.scales,
            b: &arrays.b,
            phibar: &arrays.phibar,
            w_feasible: &arrays.w,
            phi: &arrays.q,
        }
    }

    struct BoxArrays {
        scales: [f32; 4],
        b: [f32; 4],
        phibar: [f32; 4],
        w: [f32; 2],
        q: [i8; 8],
    }

    const BOX: BoxArrays = BoxArrays {
        scales: [1.0 / 128.0; 4],
        b: [1.0, 0.75, 1.0 / 1_048_576.0, 3.0],
        phibar: [1.0, 0.0, 0.0, 1.0],
        w: [0.25, -0.5],
        q: [-127, 0, 0, -127, 0, 127, 127, 0],
    };

    const BOX_CELLS: [(u16, u16); 2] = [(0, 0), (0, 1)];

    const F16: QuantScheme = QuantScheme::Int8PerRowF16 {
        scale_shift: 17,
        b_shift: 13,
    };

    fn encode_spec(spec: &ArtifactSpec<'_>) -> Vec<u8> {
        let mut out = vec![0u8; spec.max_encoded_len()];
        let len = spec.encode_into(&mut out).unwrap();
        out.truncate(len);
        out
    }

    /// `encoded_len` is the length `encode_into` returns, with or without the arrays: on the
    /// golden box and on a spec whose length prefixes and name take several varint bytes.
    #[test]
    fn encoded_len_is_the_encoded_length() {
        for quant in [QuantScheme::Int8PerRow, F16] {
            let spec = box_spec(quant, &BOX_CELLS, &BOX);
            let len = encode_spec(&spec).len();
            assert_eq!(spec.encoded_len(), Some(len));
            let empty = ArtifactSpec {
                cells: &[],
                phi_scales: &[],
                b: &[],
                phibar: &[],
                w_feasible: &[],
                phi: &[],
                ..spec
            };
            assert_eq!(empty.encoded_len(), Some(len));
            let (n_states, n_actions, k) = (300u16, 2u8, 8u16);
            let rows = 300 * 2 * 300;
            let cells: Vec<(u16, u16)> = (0..n_states).map(|c| (0, c)).collect();
            let env = "x".repeat(130);
            let big = ArtifactSpec {
                n_states,
                n_actions,
                k,
                env: &env,
                width: n_states,
                height: 1,
                cells: &cells,
                phi_scales: &vec![1.0 / 128.0; rows],
                b: &vec![1.0; rows],
                phibar: &vec![0.0; 300 * 8],
                w_feasible: &[0.0; 8],
                phi: &vec![1; rows * 8],
                ..spec
            };
            let len = encode_spec(&big).len();
            assert!(len > 1_000_000 + rows * quant.value_bytes() * 2);
            assert_eq!(big.encoded_len(), Some(len), "{quant:?}");
        }
        assert_eq!(
            [0, 127, 128, 16_383, 16_384].map(varint_len),
            [1, 1, 2, 2, 3]
        );
    }

    /// The wire layout, pinned: a change to the fields, their order or their encodings changes
    /// these bytes, and must come with a new `FORMAT_VERSION` and `SCHEMA` (then update the
    /// bytes here and the worked example of `docs/ARTIFACT.md`).
    #[test]
    fn the_wire_layout_is_pinned_by_golden_bytes() {
        assert_eq!((FORMAT_VERSION, SCHEMA_HASH), (2, GOLDEN_SCHEMA));
        for (quant, golden) in [
            (QuantScheme::Int8PerRow, &GOLDEN_F32[..]),
            (F16, &GOLDEN_F16[..]),
        ] {
            let bytes = encode_spec(&box_spec(quant, &BOX_CELLS, &BOX));
            assert_eq!(bytes, golden, "{quant:?}: {bytes:02x?}");
            // The decoded view re-encodes to the same bytes, and reads back every value.
            let art = Artifact::decode(golden).unwrap();
            let mut again = vec![0u8; art.parts().max_encoded_len()];
            let len = art.parts().encode_into(&mut again).unwrap();
            assert_eq!(&again[..len], golden);
            assert_eq!(art.quant(), quant);
            let rows: Vec<(f32, f32)> = art.rows().map(|r| (r.scale, r.b)).collect();
            let expected: Vec<(f32, f32)> = BOX.scales.iter().copied().zip(BOX.b).collect();
            assert_eq!(rows, expected);
            assert_eq!(art.row(3).map(|r| (r.scale, r.b)), Some(expected[3]));
            assert_eq!(art.rows_from(2).next().map(|r| r.b), Some(BOX.b[2]));
            assert_eq!(art.w_feasible().collect::<Vec<_>>(), BOX.w);
            assert_eq!(art.cell(1), Some((0, 1)));
            assert_eq!(art.parts().phi, BOX.q.map(|q| q as u8));
        }
        // Four bytes per row fewer with binary16 scales and offsets.
        assert_eq!(GOLDEN_F32.len() - GOLDEN_F16.len(), 4 * 4);
        assert_eq!(
            (QuantScheme::Int8PerRow.row_bytes(32), F16.row_bytes(32)),
            (40, 36)
        );
    }

    const GOLDEN_SCHEMA: u32 = 0x90ce_0ed9;
    const GOLDEN_F32: [u8; 116] = [
        0x50, 0x53, 0x4d, 0x42, 0x02, 0xd9, 0x9d, 0xb8, 0x86, 0x09, 0x02, 0x01, 0x02, 0x66, 0x66,
        0x66, 0x3f, 0x00, 0x00, 0x20, 0x41, 0x00, 0x00, 0x00, 0x40, 0x01, 0x00, 0x00, 0x03, 0x62,
        0x6f, 0x78, 0x02, 0x01, 0x08, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x01, 0x00, 0x10, 0x00,
        0x00, 0x00, 0x3c, 0x00, 0x00, 0x00, 0x3c, 0x00, 0x00, 0x00, 0x3c, 0x00, 0x00, 0x00, 0x3c,
        0x10, 0x00, 0x00, 0x80, 0x3f, 0x00, 0x00, 0x40, 0x3f, 0x00, 0x00, 0x80, 0x35, 0x00, 0x00,
        0x40, 0x40, 0x10, 0x00, 0x00, 0x80, 0x3f, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
        0x00, 0x00, 0x80, 0x3f, 0x08, 0x00, 0x00, 0x80, 0x3e, 0x00, 0x00, 0x00, 0xbf, 0x08, 0x81,
        0x00, 0x00, 0x81, 0x00, 0x7f, 0x7f, 0x00, 0x6f, 0x21, 0xa2, 0x5f,
    ];
    const GOLDEN_F16: [u8; 100] = [
        0x50, 0x53, 0x4d, 0x42, 0x02, 0xd9, 0x9d, 0xb8, 0x86, 0x09, 0x02, 0x01, 0x02, 0x66, 0x66,
        0x66, 0x3f, 0x00, 0x00, 0x20, 0x41, 0x00, 0x00, 0x00, 0x40, 0x02, 0x11, 0x0d, 0x03, 0x62,
        0x6f, 0x78, 0x02, 0x01, 0x08, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x01, 0x00, 0x08, 0x00,
        0x64, 0x00, 0x64, 0x00, 0x64, 0x00, 0x64, 0x08, 0x00, 0x70, 0x00, 0x6e, 0x00, 0x20, 0x00,
        0x76, 0x10, 0x00, 0x00, 0x80, 0x3f, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
        0x00, 0x80, 0x3f, 0x08, 0x00, 0x00, 0x80, 0x3e, 0x00, 0x00, 0x00, 0xbf, 0x08, 0x81, 0x00,
        0x00, 0x81, 0x00, 0x7f, 0x7f, 0x00, 0x65, 0x4e, 0x3e, 0x46,
    ];

    #[test]
    fn the_typed_encoder_rejects_what_decoding_would_and_inexact_halves() {
        let encode = |spec: &ArtifactSpec<'_>| {
            let mut out = vec![0u8; spec.max_encoded_len()];
            spec.encode_into(&mut out).map(|_| ())
        };
        let spec = box_spec(F16, &BOX_CELLS, &BOX);
        let inexact = BoxArrays {
            b: [1.0, 0.75, 1.0e-7, 3.0],
            ..BOX
        };
        assert_eq!(
            encode(&box_spec(F16, &BOX_CELLS, &inexact)),
            Err(EncodeError::NotRepresentable("b"))
        );
        let nan = BoxArrays {
            scales: [1.0 / 128.0, f32::NAN, 0.0, 0.0],
            ..BOX
        };
        for quant in [F16, QuantScheme::Int8PerRow] {
            assert_eq!(
                encode(&box_spec(quant, &BOX_CELLS, &nan)),
                Err(EncodeError::Invalid(DecodeError::NonFinite("phi_scales")))
            );
        }
        assert_eq!(
            encode(&ArtifactSpec {
                phi: &BOX.q[..6],
                ..spec
            }),
            Err(EncodeError::Invalid(DecodeError::DimensionMismatch("phi")))
        );
        assert_eq!(
            encode(&ArtifactSpec {
                cells: &[(0, 1), (0, 0)],
                ..spec
            }),
            Err(EncodeError::Invalid(DecodeError::UnsortedCells))
        );
        assert_eq!(
            encode(&ArtifactSpec {
                quant: QuantScheme::Int8PerRowF16 {
                    scale_shift: 17,
                    b_shift: half::MAX_SHIFT + 1,
                },
                ..spec
            }),
            Err(EncodeError::NotRepresentable("b"))
        );
        let mut small = [0u8; 40];
        assert_eq!(
            spec.encode_into(&mut small),
            Err(EncodeError::BufferTooSmall)
        );
    }

    #[test]
    fn header_reads_past_a_bad_crc_but_decode_does_not() {
        let owned = box_artifact();
        let good = owned.encode();
        let art = Artifact::decode(&good).unwrap();
        let header = Header::read(&good).unwrap();
        assert_eq!(
            (header.n_states, header.n_actions, header.k),
            (art.n_states() as u16, art.n_actions() as u8, art.k() as u16)
        );
        assert_eq!((header.gamma, header.radius), (art.gamma(), art.radius()));
        assert_eq!((header.schema, header.env), (SCHEMA_HASH, art.env()));
        let mut bytes = good.clone();
        let last = bytes.len() - 1;
        bytes[last] ^= 0x01;
        assert_eq!(Artifact::decode(&bytes).err(), Some(DecodeError::BadCrc));
        let trusted = Artifact::decode_trusting_crc(&bytes).unwrap();
        assert_eq!(trusted.parts().phi, art.parts().phi);
        assert_eq!(
            Artifact::reopen(&bytes).unwrap().parts().phi,
            art.parts().phi
        );
        assert_eq!(Header::read(&bytes), Ok(header));
        assert_eq!(
            Header::read(&bytes[..12]).err(),
            Some(DecodeError::TooShort)
        );
        assert_eq!(Header::read(b"PSMX1234").err(), Some(DecodeError::BadMagic));
    }

    #[test]
    fn round_trips_every_field() {
        let owned = box_artifact();
        let bytes = owned.encode();
        let art = Artifact::decode(&bytes).unwrap();
        assert_eq!(
            (art.n_states(), art.n_actions(), art.k(), art.n_rows()),
            (2, 1, 2, 4)
        );
        assert_eq!((art.env(), art.env_str()), (&b"test"[..], Some("test")));
        assert_eq!(art.gamma(), 0.9);
        assert_eq!(art.cell(1), Some((0, 1)));
        assert_eq!(art.state_at(0, 1), Some(1));
        assert_eq!(art.state_at(1, 0), None);
        let row = art.row(art.row_index(0, 0, 1).unwrap()).unwrap();
        assert_eq!(row.value(&[0.5, -0.25]), 1.25);
        assert_eq!(art.rows().count(), 4);
        assert_eq!(art.rows_from(3).count(), 1);
        assert_eq!(
            art.rows_from(3).next().map(|r| r.q),
            art.row(3).map(|r| r.q)
        );
        assert_eq!(art.rows_from(5).count(), 0);
        assert_eq!(art.rows_from(usize::MAX).count(), 0);
        for (i, streamed) in art.rows().enumerate() {
            let indexed = art.row(i).unwrap();
            assert_eq!(
                (streamed.q, streamed.scale, streamed.b),
                (indexed.q, indexed.scale, indexed.b)
            );
        }
        assert_eq!(art.phibar(1).collect::<Vec<_>>(), vec![0.0, 1.0]);
        // A trailing partial word is not read.
        assert_eq!(f32s(&[0, 0, 128, 63, 1, 2]).collect::<Vec<_>>(), vec![1.0]);
        assert_eq!(art.row(4).map(|r| r.b), None);
    }

    #[test]
    fn rejects_each_kind_of_damage_with_its_error() {
        let bytes = box_artifact().encode();
        assert_eq!(
            Artifact::decode(&bytes[..5]).unwrap_err(),
            DecodeError::TooShort
        );
        let mut bad = bytes.clone();
        bad[0] = b'X';
        assert_eq!(Artifact::decode(&bad).unwrap_err(), DecodeError::BadMagic);
        let mut bad = bytes.clone();
        bad[4] = 9;
        assert_eq!(
            Artifact::decode(&bad).unwrap_err(),
            DecodeError::UnsupportedVersion(9)
        );
        let mut bad = bytes.clone();
        let mid = bad.len() / 2;
        bad[mid] ^= 0x40;
        assert_eq!(Artifact::decode(&bad).unwrap_err(), DecodeError::BadCrc);
        // Extra bytes inside the checksummed region are trailing bytes, not a bad CRC.
        let mut body = bytes[..bytes.len() - 4].to_vec();
        body.push(0);
        let crc = crate::crc::crc32(&body);
        body.extend(crc.to_le_bytes());
        assert_eq!(
            Artifact::decode(&body).unwrap_err(),
            DecodeError::TrailingBytes
        );
    }

    #[test]
    fn validation_catches_dimension_and_value_errors() {
        let owned = box_artifact();
        let mut parts = owned.parts();
        parts.phi = &owned.phi[..7];
        assert_eq!(parts.validate(), Err(DecodeError::DimensionMismatch("phi")));
        let nan = le(&[f32::NAN, 1.0, 1.0, 1.0]);
        let mut parts = owned.parts();
        parts.phi_scales = &nan;
        assert_eq!(parts.validate(), Err(DecodeError::NonFinite("phi_scales")));
        let mut parts = owned.parts();
        parts.gamma = 1.0;
        assert_eq!(parts.validate(), Err(DecodeError::OutOfRange("gamma")));
        let mut parts = owned.parts();
        parts.k = 0;
        assert_eq!(parts.validate(), Err(DecodeError::OutOfRange("k")));
        let mut out = [0u8; 16];
        assert_eq!(
            owned.parts().encode_into(&mut out),
            Err(EncodeError::BufferTooSmall)
        );
    }

    #[test]
    fn cells_must_be_strictly_row_major_and_state_at_finds_each_one() {
        let mut owned = Owned::new(5, 1, 2, &[0; 50], &[0.0; 25], &[0.0; 10]);
        let cells = [(0u16, 1u16), (0, 3), (1, 0), (2, 2), (2, 3)];
        owned.cells = cells
            .iter()
            .flat_map(|&(r, c)| [r, c].into_iter().flat_map(u16::to_le_bytes))
            .collect();
        let grid = |owned: &Owned| -> Vec<u8> {
            let parts = ArtifactParts {
                width: 4,
                height: 3,
                ..owned.parts()
            };
            let mut out = vec![0u8; parts.max_encoded_len()];
            let len = parts.encode_into(&mut out).unwrap();
            out.truncate(len);
            out
        };
        let bytes = grid(&owned);
        let art = Artifact::decode(&bytes).unwrap();
        for row in 0..4 {
            for col in 0..5 {
                let linear = cells.iter().position(|&c| c == (row, col));
                assert_eq!(art.state_at(row, col), linear, "({row}, {col})");
            }
        }
        // Swapping two cells, or repeating one, in otherwise valid bytes (CRC recomputed).
        let at = bytes
            .windows(owned.cells.len())
            .position(|w| w == owned.cells.as_slice())
            .unwrap();
        let with_cells = |order: [usize; 5]| {
            let mut bad = bytes.clone();
            for (i, &j) in order.iter().enumerate() {
                let src = owned.cells[4 * j..4 * j + 4].to_vec();
                bad[at + 4 * i..at + 4 * i + 4].copy_from_slice(&src);
            }
            let body = bad.len() - 4;
            let crc = crc32(&bad[..body]);
            bad[body..].copy_from_slice(&crc.to_le_bytes());
            bad
        };
        for order in [[0, 1, 3, 2, 4], [0, 0, 2, 3, 4], [4, 3, 2, 1, 0]] {
            let bad = with_cells(order);
            assert_eq!(
                Artifact::decode(&bad).err(),
                Some(DecodeError::UnsortedCells)
            );
            assert_eq!(
                Artifact::decode_trusting_crc(&bad).err(),
                Some(DecodeError::UnsortedCells)
            );
        }
        assert!(Artifact::decode(&with_cells([0, 1, 2, 3, 4])).is_ok());
        owned.cells[..8].rotate_left(4);
        let parts = ArtifactParts {
            width: 4,
            height: 3,
            ..owned.parts()
        };
        assert_eq!(parts.validate(), Err(DecodeError::UnsortedCells));
    }

    /// A valid artifact taken apart: its header and its six arrays as wire bytes, put back
    /// together (CRC recomputed) by the one writer of the layout, without validation.
    #[derive(Clone)]
    struct Raw<'a> {
        header: Header<'a>,
        arrays: [Vec<u8>; 6],
    }

    /// Indices of [`Raw::arrays`].
    const CELLS: usize = 0;
    const SCALES: usize = 1;
    const B: usize = 2;
    const PHIBAR: usize = 3;
    const W: usize = 4;
    const PHI: usize = 5;

    impl<'a> Raw<'a> {
        fn of(bytes: &'a [u8]) -> Raw<'a> {
            let (wire, rest): (Wire<'a>, _) =
                postcard::take_from_bytes(&bytes[..bytes.len() - 4]).unwrap();
            assert!(rest.is_empty());
            let arrays = [
                wire.cells,
                wire.phi_scales,
                wire.b,
                wire.phibar,
                wire.w_feasible,
                wire.phi,
            ]
            .map(<[u8]>::to_vec);
            Raw {
                header: wire.header,
                arrays,
            }
        }

        fn bytes(&self) -> Vec<u8> {
            let fields: Vec<&[u8]> = self.arrays.iter().map(Vec::as_slice).collect();
            let fields: [&dyn Field; 6] = [
                &fields[0], &fields[1], &fields[2], &fields[3], &fields[4], &fields[5],
            ];
            let mut out = vec![0u8; 256 + self.arrays.iter().map(Vec::len).sum::<usize>()];
            let len = write_artifact(&self.header, fields, &mut out).unwrap();
            out.truncate(len);
            out
        }
    }

    /// Writes value `index` of an array of `f32` or binary16 values.
    fn set_value(array: &mut [u8], index: usize, quant: QuantScheme, value: f32) {
        match quant.half_shifts() {
            None => array[4 * index..4 * index + 4].copy_from_slice(&value.to_le_bytes()),
            Some(_) => {
                let h: u16 = if value.is_nan() { 0x7e00 } else { 0x7c00 };
                array[2 * index..2 * index + 2].copy_from_slice(&h.to_le_bytes());
            }
        }
    }

    /// One structural change to a valid artifact and the error each decoder must return
    /// (`reopen` checks the structure only, so value errors pass it).
    struct Mutation {
        name: &'static str,
        apply: fn(&mut Raw<'_>),
        decode: DecodeError,
        reopen: Option<DecodeError>,
    }

    /// A mutation's name, change, and errors of `decode` and `reopen`.
    type Case = (
        &'static str,
        fn(&mut Raw<'_>),
        (DecodeError, Option<DecodeError>),
    );

    fn mutations() -> Vec<Mutation> {
        use DecodeError::*;
        let same = |e: DecodeError| (e, Some(e));
        let cases: Vec<Case> = vec![
            (
                "version 1",
                |r| r.header.version = 1,
                same(UnsupportedVersion(1)),
            ),
            (
                "version 3",
                |r| r.header.version = 3,
                same(UnsupportedVersion(3)),
            ),
            (
                "schema",
                |r| r.header.schema ^= 1 << 20,
                same(SchemaMismatch),
            ),
            (
                "unknown quant",
                |r| r.header.quant = 7,
                same(UnknownQuantization(7)),
            ),
            (
                "f32 with a scale shift",
                |r| {
                    r.header.quant = 1;
                    r.header.scale_shift = 3;
                },
                same(OutOfRange("scale_shift")),
            ),
            (
                "b shift too large",
                |r| {
                    r.header.quant = 2;
                    r.header.b_shift = half::MAX_SHIFT + 1;
                },
                same(OutOfRange("b_shift")),
            ),
            (
                "other scheme, same arrays",
                |r| {
                    r.header.quant = 3 - r.header.quant;
                    (r.header.scale_shift, r.header.b_shift) = (0, 0);
                },
                same(DimensionMismatch("phi_scales")),
            ),
            (
                "no states",
                |r| r.header.n_states = 0,
                same(OutOfRange("n_states")),
            ),
            (
                "one state more",
                |r| r.header.n_states += 1,
                same(DimensionMismatch("cells")),
            ),
            (
                "no actions",
                |r| r.header.n_actions = 0,
                same(OutOfRange("n_actions")),
            ),
            (
                "one action more",
                |r| r.header.n_actions += 1,
                same(DimensionMismatch("phi_scales")),
            ),
            ("k = 0", |r| r.header.k = 0, same(OutOfRange("k"))),
            (
                "k too large",
                |r| r.header.k = MAX_K as u16 + 1,
                same(OutOfRange("k")),
            ),
            (
                "k one more",
                |r| r.header.k += 1,
                same(DimensionMismatch("phibar")),
            ),
            (
                "gamma 1",
                |r| r.header.gamma = 1.0,
                same(OutOfRange("gamma")),
            ),
            (
                "gamma NaN",
                |r| r.header.gamma = f32::NAN,
                same(NonFinite("gamma")),
            ),
            (
                "radius 0",
                |r| r.header.radius = 0.0,
                same(OutOfRange("radius")),
            ),
            (
                "norm bound infinite",
                |r| r.header.norm_bound = f32::INFINITY,
                same(NonFinite("norm_bound")),
            ),
            (
                "norm bound negative",
                |r| r.header.norm_bound = -1.0,
                same(OutOfRange("norm_bound")),
            ),
            (
                "cells short",
                |r| {
                    r.arrays[CELLS].pop();
                },
                same(DimensionMismatch("cells")),
            ),
            (
                "scales short",
                |r| {
                    r.arrays[SCALES].pop();
                },
                same(DimensionMismatch("phi_scales")),
            ),
            (
                "b long",
                |r| r.arrays[B].extend([0, 0]),
                same(DimensionMismatch("b")),
            ),
            (
                "phibar short",
                |r| {
                    r.arrays[PHIBAR].truncate(4);
                },
                same(DimensionMismatch("phibar")),
            ),
            (
                "anchor long",
                |r| r.arrays[W].extend([0; 4]),
                same(DimensionMismatch("w_feasible")),
            ),
            (
                "phi short",
                |r| {
                    r.arrays[PHI].pop();
                },
                same(DimensionMismatch("phi")),
            ),
            (
                "scale NaN",
                |r| {
                    let quant = r.quant();
                    set_value(&mut r.arrays[SCALES], 1, quant, f32::NAN);
                },
                (NonFinite("phi_scales"), None),
            ),
            (
                "b infinite",
                |r| {
                    let quant = r.quant();
                    set_value(&mut r.arrays[B], 3, quant, f32::INFINITY);
                },
                (NonFinite("b"), None),
            ),
            (
                "phibar infinite",
                |r| {
                    r.arrays[PHIBAR][4..8].copy_from_slice(&f32::NEG_INFINITY.to_le_bytes());
                },
                (NonFinite("phibar"), None),
            ),
            (
                "anchor NaN",
                |r| {
                    r.arrays[W][..4].copy_from_slice(&f32::NAN.to_le_bytes());
                },
                (NonFinite("w_feasible"), None),
            ),
            (
                "cell below the grid",
                |r| {
                    r.arrays[CELLS][4..6].copy_from_slice(&1u16.to_le_bytes());
                },
                (OutOfRange("cells"), None),
            ),
            (
                "cells swapped",
                |r| {
                    let cells = &mut r.arrays[CELLS];
                    let first: Vec<u8> = cells[..4].to_vec();
                    cells.copy_within(4..8, 0);
                    cells[4..8].copy_from_slice(&first);
                },
                (UnsortedCells, None),
            ),
            (
                "cell repeated",
                |r| {
                    r.arrays[CELLS].copy_within(0..4, 4);
                },
                (UnsortedCells, None),
            ),
        ];
        cases
            .into_iter()
            .map(|(name, apply, (decode, reopen))| Mutation {
                name,
                apply,
                decode,
                reopen,
            })
            .collect()
    }

    impl Raw<'_> {
        fn quant(&self) -> QuantScheme {
            QuantScheme::from_wire(
                self.header.quant,
                self.header.scale_shift,
                self.header.b_shift,
            )
            .unwrap()
        }
    }

    /// Structure-aware mutations of valid artifacts in both schemes, the CRC recomputed, so
    /// that validation itself answers: each gives its own error from `decode`,
    /// `decode_trusting_crc` and (for structural ones) `reopen`.
    #[test]
    fn mutated_artifacts_with_a_valid_crc_fail_validation_with_their_error() {
        for quant in [QuantScheme::Int8PerRow, F16] {
            let good = encode_spec(&box_spec(quant, &BOX_CELLS, &BOX));
            let raw = Raw::of(&good);
            // The writer alone changes nothing: the control decodes.
            assert_eq!(raw.bytes(), good);
            for mutation in mutations() {
                let mut bad = raw.clone();
                (mutation.apply)(&mut bad);
                let bytes = bad.bytes();
                let what = std::format!("{quant:?}, {}", mutation.name);
                assert_eq!(
                    Artifact::decode(&bytes).err(),
                    Some(mutation.decode),
                    "{what}"
                );
                assert_eq!(
                    Artifact::decode_trusting_crc(&bytes).err(),
                    Some(mutation.decode),
                    "{what}"
                );
                assert_eq!(Artifact::reopen(&bytes).err(), mutation.reopen, "{what}");
                // The same bytes with a stale CRC are caught before validation.
                if mutation.decode != DecodeError::UnsupportedVersion(bad.header.version) {
                    let mut stale = bytes.clone();
                    let n = stale.len();
                    stale[n - 4..].copy_from_slice(&good[good.len() - 4..]);
                    if stale != good {
                        assert_eq!(
                            Artifact::decode(&stale).err(),
                            Some(DecodeError::BadCrc),
                            "{what}"
                        );
                    }
                }
            }
        }
    }

    /// A body cut inside a field, or followed by a byte, with the CRC recomputed.
    #[test]
    fn a_cut_or_extended_body_with_a_valid_crc_is_malformed_or_trailing() {
        let good = encode_spec(&box_spec(F16, &BOX_CELLS, &BOX));
        let body = &good[..good.len() - 4];
        let with_crc = |body: &[u8]| {
            let mut bytes = body.to_vec();
            bytes.extend(crc32(body).to_le_bytes());
            bytes
        };
        for cut in [20, 40, body.len() - 1] {
            let bytes = with_crc(&body[..cut]);
            assert_eq!(
                Artifact::decode(&bytes).err(),
                Some(DecodeError::Malformed),
                "{cut}"
            );
            assert_eq!(
                Artifact::reopen(&bytes).err(),
                Some(DecodeError::Malformed),
                "{cut}"
            );
        }
        let mut longer = body.to_vec();
        longer.push(0);
        assert_eq!(
            Artifact::decode_trusting_crc(&with_crc(&longer)).err(),
            Some(DecodeError::TrailingBytes)
        );
    }

    proptest::proptest! {
        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(proptest::num::u8::ANY, 0..256)) {
            let _ = Artifact::decode(&bytes);
            let _ = Artifact::decode_trusting_crc(&bytes);
            let _ = Artifact::reopen(&bytes);
        }

        #[test]
        fn any_single_byte_change_is_rejected(index in 0usize..1000, flip in 1u8..=255) {
            let mut bytes = box_artifact().encode();
            let i = index % bytes.len();
            bytes[i] ^= flip;
            proptest::prop_assert!(Artifact::decode(&bytes).is_err());
        }

        #[test]
        fn any_truncation_or_extension_is_rejected(cut in 1usize..40, extra in proptest::collection::vec(proptest::num::u8::ANY, 1..8)) {
            let bytes = box_artifact().encode();
            let cut = cut.min(bytes.len());
            proptest::prop_assert!(Artifact::decode(&bytes[..bytes.len() - cut]).is_err());
            let mut longer = bytes.clone();
            longer.extend(extra);
            proptest::prop_assert!(Artifact::decode(&longer).is_err());
        }
    }
}
