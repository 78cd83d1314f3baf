//! Quantization and export: a host [`Basis`] becomes the device artifact (`docs/DESIGN.md` §4).
//!
//! Scale granularity: one scale per row `(s, a, s⁺)`. Successor-measure rows span many
//! orders of magnitude (a neighbour gets `≈ 1-γ`, a far cell `≈ 1e-8`), and the greedy action far
//! from a goal depends on the *relative* differences of those tiny values. A per-row scale keeps
//! the relative error of every row at `≤ 1/254` of its largest entry, where a per-column or
//! global scale would round far rows to zero. `b` needs the same range. Both are stored as
//! `f32` or, by default, as binary16 with a power-of-two shift per array ([`RowEncoding`]):
//! 4 bytes per row instead of 8.

use crate::artifact::anchor::chebyshev_centre;
use crate::learn::basis::Basis;
use crate::world::maps::GridMap;
use faer::Mat;
use psm_core::artifact::f32s;
use psm_core::half;
use psm_core::{Artifact, ArtifactSpec, DecodeError, EncodeError, QuantScheme};
use serde::{Deserialize, Serialize};
use std::fmt;

/// Margin applied to the largest code-weight norm to obtain the ball radius `R`.
pub const RADIUS_MARGIN: f64 = 1.2;

/// Why an export failed.
#[derive(Clone, Debug, PartialEq)]
pub enum ExportError {
    /// A dimension does not fit the artifact's integer fields.
    TooLarge(&'static str),
    /// The basis and the map disagree on the number of states.
    MapMismatch,
    /// The core rejected the parts.
    Encode(EncodeError),
    /// The written blob does not decode (a bug, reported instead of shipped).
    Verify(DecodeError),
}

impl fmt::Display for ExportError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ExportError::TooLarge(what) => write!(f, "{what} does not fit the artifact format"),
            ExportError::MapMismatch => write!(f, "basis and map have different numbers of states"),
            ExportError::Encode(e) => write!(f, "encoding failed: {e}"),
            ExportError::Verify(e) => write!(f, "exported artifact does not decode: {e}"),
        }
    }
}

impl std::error::Error for ExportError {}

/// How an artifact stores each row's scale and offset `b` (the `--encoding` of `psm export`
/// and `psm eval`): as `f32` (`k + 8` bytes per row) or as binary16 with a power-of-two shift
/// per array (`k + 4` bytes per row, [`psm_core::half`]).
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "snake_case")]
pub enum RowEncoding {
    /// `f32` scale and offset ([`QuantScheme::Int8PerRow`]).
    F32,
    /// Binary16 scale (rounded up, so that the int8 row absorbs its rounding) and offset
    /// (rounded to nearest) ([`QuantScheme::Int8PerRowF16`]).
    #[default]
    F16,
}

impl RowEncoding {
    /// Both encodings, the larger first.
    pub const ALL: [RowEncoding; 2] = [RowEncoding::F32, RowEncoding::F16];

    /// The name used in reports and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            RowEncoding::F32 => "f32",
            RowEncoding::F16 => "f16",
        }
    }

    /// Bytes of one basis row at dimension `k`.
    pub fn row_bytes(self, k: usize) -> usize {
        self.scheme(0, 0).row_bytes(k)
    }

    fn scheme(self, scale_shift: u8, b_shift: u8) -> QuantScheme {
        match self {
            RowEncoding::F32 => QuantScheme::Int8PerRow,
            RowEncoding::F16 => QuantScheme::Int8PerRowF16 {
                scale_shift,
                b_shift,
            },
        }
    }
}

/// A basis quantized the way the artifact stores it.
#[derive(Clone, Debug, PartialEq)]
pub struct Quantized {
    /// `i8` coefficients, `rows × k`, row-major.
    pub q: Vec<i8>,
    /// One scale per row (exactly representable in `scheme`).
    pub scales: Vec<f32>,
    /// The scheme, with the scales' shift (the offsets' shift is set by [`export`]).
    pub scheme: QuantScheme,
}

/// Quantizes `phi` to symmetric int8 with one scale per row, stored as `encoding` says: the
/// scale is the row's largest magnitude over 127, rounded up to a binary16 value for
/// [`RowEncoding::F16`], and the coefficients are rounded against the stored scale.
pub fn quantize_rows(phi: &Mat<f64>, encoding: RowEncoding) -> Quantized {
    let (rows, k) = (phi.nrows(), phi.ncols());
    let raw: Vec<f64> = (0..rows)
        .map(|i| (0..k).map(|j| phi[(i, j)].abs()).fold(0.0, f64::max) / 127.0)
        .collect();
    let (scales, scheme) = match encoding {
        RowEncoding::F32 => (
            raw.iter().map(|&s| s as f32).collect::<Vec<_>>(),
            QuantScheme::Int8PerRow,
        ),
        RowEncoding::F16 => {
            let shift = half::shift_for(&raw.iter().map(|&s| s as f32).collect::<Vec<_>>());
            let scales = raw.iter().map(|&s| round_half(s, shift, true)).collect();
            (scales, encoding.scheme(shift, 0))
        }
    };
    let mut q = Vec::with_capacity(rows * k);
    for (i, &scale) in scales.iter().enumerate() {
        for j in 0..k {
            let v = if scale > 0.0 {
                (phi[(i, j)] / scale as f64).round().clamp(-127.0, 127.0)
            } else {
                0.0
            };
            q.push(v as i8);
        }
    }
    Quantized { q, scales, scheme }
}

/// `x` rounded to a value that binary16 at `shift` stores exactly ([`half::exact_bits`]):
/// toward `+∞` when `up`, to nearest otherwise (clamped to the largest binary16 value).
pub fn round_half(x: f64, shift: u8, up: bool) -> f32 {
    let unit = f64::from(half::unit(shift));
    let y = x / unit;
    if y == 0.0 || !y.is_finite() {
        return y as f32;
    }
    // The binade of y (f64's exponent field; binary16's subnormals share the quantum of its
    // smallest normal binade, 2⁻¹⁴), and the spacing of binary16 values in it.
    let exponent = (((y.abs().to_bits() >> 52) & 0x7ff) as i32 - 1023).max(-14);
    let quantum = 2f64.powi(exponent - 10);
    let steps = if up {
        (y / quantum).ceil()
    } else {
        (y / quantum).round()
    };
    let rounded = (steps * quantum).clamp(-65_504.0, 65_504.0);
    (rounded * unit) as f32
}

/// `λ_max(AᵀA)` of a matrix, rounded up to an `f32` bound with a small safety margin.
pub fn norm_bound(a: &Mat<f64>) -> f32 {
    let gram = a.transpose() * a;
    let lambda = gram
        .self_adjoint_eigenvalues(faer::Side::Lower)
        .map(|ev| ev.into_iter().fold(0.0, f64::max))
        .unwrap_or_else(|_| (0..gram.nrows()).map(|i| gram[(i, i)]).sum());
    (lambda * (1.0 + 1e-4)) as f32 + f32::MIN_POSITIVE
}

/// Writes the artifact of `basis` (learned on `map`) with its rows stored as `encoding` says,
/// and checks that the core decodes it.
///
/// The basis should be orthonormalized first ([`Basis::orthonormalize`]) so that the device
/// solver's steps are well scaled; the radius is [`RADIUS_MARGIN`] times the largest code norm,
/// and the anchor is the Chebyshev centre of the quantized rows ([`chebyshev_centre`]).
pub fn export(basis: &Basis, map: &GridMap, encoding: RowEncoding) -> Result<Vec<u8>, ExportError> {
    let (ns, na, k) = (basis.n_states, basis.n_actions, basis.k);
    if map.n_states() != ns {
        return Err(ExportError::MapMismatch);
    }
    let n_states = u16::try_from(ns).map_err(|_| ExportError::TooLarge("n_states"))?;
    let n_actions = u8::try_from(na).map_err(|_| ExportError::TooLarge("n_actions"))?;
    let k16 = u16::try_from(k).map_err(|_| ExportError::TooLarge("k"))?;
    let width = u16::try_from(map.width).map_err(|_| ExportError::TooLarge("width"))?;
    let height = u16::try_from(map.height).map_err(|_| ExportError::TooLarge("height"))?;
    let quantized = quantize_rows(&basis.phi, encoding);
    let dequantized = Mat::from_fn(basis.n_rows(), k, |i, j| {
        quantized.scales[i] as f64 * quantized.q[i * k + j] as f64
    });
    let phibar = {
        let deq = Basis {
            phi: dequantized.clone(),
            w_codes: Mat::zeros(0, k),
            ..basis.clone()
        };
        deq.phibar()
    };
    let cells: Vec<(u16, u16)> = map
        .cells
        .iter()
        .map(|&(r, c)| (r as u16, c as u16))
        .collect();
    let b_raw: Vec<f32> = basis.b.iter().map(|&b| b.max(0.0) as f32).collect();
    let (b_stored, quant) = match quantized.scheme {
        QuantScheme::Int8PerRowF16 { scale_shift, .. } => {
            let b_shift = half::shift_for(&b_raw);
            let b = basis
                .b
                .iter()
                .map(|&b| round_half(b.max(0.0), b_shift, false))
                .collect();
            (b, encoding.scheme(scale_shift, b_shift))
        }
        QuantScheme::Int8PerRow => (b_raw, QuantScheme::Int8PerRow),
    };
    let phibar: Vec<f32> = (0..ns)
        .flat_map(|s| (0..k).map(move |j| (s, j)))
        .map(|(s, j)| phibar[(s, j)] as f32)
        .collect();
    let radius = (RADIUS_MARGIN * basis.max_code_norm()) as f32;
    let b_wide: Vec<f64> = b_stored.iter().map(|&b| f64::from(b)).collect();
    let centre = chebyshev_centre(&dequantized, &b_wide, f64::from(radius));
    let mut anchor: Vec<f32> =
        centre.map_or(vec![0.0; k], |c| c.w.iter().map(|&w| w as f32).collect());
    let spec = ArtifactSpec {
        n_states,
        n_actions,
        k: k16,
        gamma: basis.gamma as f32,
        radius,
        norm_bound: norm_bound(&dequantized),
        quant,
        env: &map.name,
        width,
        height,
        cells: &cells,
        phi_scales: &quantized.scales,
        b: &b_stored,
        phibar: &phibar,
        w_feasible: &[],
        phi: &quantized.q,
    };
    // The anchor must satisfy every row as the device evaluates it (in `f32`, on the int8
    // rows). The centre does so with a margin of `ρ‖φᵢ‖`; should rounding still leave a row
    // violated, the anchor moves halfway to `w = 0`, which is feasible since `b ≥ 0`.
    for _ in 0..ANCHOR_HALVINGS {
        let out = encode(&ArtifactSpec {
            w_feasible: &anchor,
            ..spec
        })?;
        let artifact = Artifact::decode(&out).map_err(ExportError::Verify)?;
        if anchor.iter().all(|&w| w == 0.0) || satisfies_every_row(&artifact, &anchor) {
            return Ok(out);
        }
        anchor.iter_mut().for_each(|w| *w *= 0.5);
    }
    let out = encode(&ArtifactSpec {
        w_feasible: &vec![0.0; k],
        ..spec
    })?;
    Artifact::decode(&out).map_err(ExportError::Verify)?;
    Ok(out)
}

/// The exact byte length of the artifact [`export`] writes for a basis of dimension `k` with
/// `n_actions` actions on `map`, stored as `encoding` says, known before any training: the
/// core's [`ArtifactSpec::encoded_len`] of the same header with the arrays left out.
pub fn encoded_len(
    map: &GridMap,
    n_actions: usize,
    k: usize,
    encoding: RowEncoding,
) -> Result<usize, ExportError> {
    let too_large = ExportError::TooLarge;
    let spec = ArtifactSpec {
        n_states: u16::try_from(map.n_states()).map_err(|_| too_large("n_states"))?,
        n_actions: u8::try_from(n_actions).map_err(|_| too_large("n_actions"))?,
        k: u16::try_from(k).map_err(|_| too_large("k"))?,
        gamma: 0.0,
        radius: 0.0,
        norm_bound: 0.0,
        quant: encoding.scheme(0, 0),
        env: &map.name,
        width: u16::try_from(map.width).map_err(|_| too_large("width"))?,
        height: u16::try_from(map.height).map_err(|_| too_large("height"))?,
        cells: &[],
        phi_scales: &[],
        b: &[],
        phibar: &[],
        w_feasible: &[],
        phi: &[],
    };
    spec.encoded_len().ok_or(too_large("the artifact"))
}

/// Halvings of the anchor toward `w = 0` before export settles for `w = 0` itself.
const ANCHOR_HALVINGS: usize = 8;

/// The artifact bytes of `spec`.
fn encode(spec: &ArtifactSpec<'_>) -> Result<Vec<u8>, ExportError> {
    let mut out = vec![0u8; spec.max_encoded_len()];
    let len = spec.encode_into(&mut out).map_err(ExportError::Encode)?;
    out.truncate(len);
    Ok(out)
}

/// Whether `w` satisfies every row of `artifact` as the device computes `φᵢᵀw + bᵢ`.
fn satisfies_every_row(artifact: &Artifact<'_>, w: &[f32]) -> bool {
    (0..artifact.n_rows()).all(|i| artifact.row(i).is_some_and(|row| row.value(w) >= 0.0))
}

/// The basis exactly as the device sees it: dequantized `φ`, the stored `b`, no code weights.
pub fn dequantize(artifact: &Artifact<'_>) -> Basis {
    let (ns, na, k) = (artifact.n_states(), artifact.n_actions(), artifact.k());
    let rows: Vec<_> = artifact.rows().collect();
    let phi = Mat::from_fn(rows.len(), k, |i, j| {
        rows[i].scale as f64 * rows[i].q[j] as i8 as f64
    });
    Basis {
        n_states: ns,
        n_actions: na,
        k,
        gamma: artifact.gamma() as f64,
        phi,
        b: rows.iter().map(|r| r.b as f64).collect(),
        w_codes: Mat::zeros(0, k),
    }
}

/// The artifact's stored `φ̄` as an `nS × k` matrix.
pub fn stored_phibar(artifact: &Artifact<'_>) -> Mat<f64> {
    let k = artifact.k();
    let values: Vec<Vec<f32>> = (0..artifact.n_states())
        .map(|s| artifact.phibar(s).collect())
        .collect();
    Mat::from_fn(artifact.n_states(), k, |s, j| values[s][j] as f64)
}

/// Reads the little-endian `f32` array of an artifact field (e.g. for inspection).
pub fn read_f32s(bytes: &[u8]) -> Vec<f32> {
    f32s(bytes).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::dataset::Dataset;
    use crate::learn::training::{train, TrainConfig};
    use crate::world::grid::{GridWorld, N_ACTIONS};

    /// The size known before training is the length of the artifact training exports, for
    /// both encodings and for a map and `k` of its own.
    #[test]
    fn encoded_len_is_the_exported_length() {
        let room = GridMap::parse("room", "....\n.#..\n....\n").unwrap();
        for (map, k) in [(GridMap::builtin("open8").unwrap(), 16), (room, 8)] {
            let world = GridWorld::new(map, 0.0).unwrap();
            let dataset = Dataset::enumerate(&world);
            for encoding in RowEncoding::ALL {
                let mut config = TrainConfig {
                    encoding,
                    held_out_codes: 0,
                    ..TrainConfig::default()
                };
                config.td.k = k;
                let trained = train(&dataset, &world.map, &config, |_, _| {}).unwrap();
                let len = encoded_len(&world.map, N_ACTIONS, k, encoding).unwrap();
                assert_eq!(
                    trained.artifact.len(),
                    len,
                    "{}, k = {k}, {encoding:?}",
                    world.map.name
                );
            }
        }
        let sizes = RowEncoding::ALL
            .map(|e| encoded_len(&GridMap::builtin("fourrooms").unwrap(), N_ACTIONS, 32, e));
        assert_eq!(sizes, [Ok(933_963), Ok(841_483)]);
    }
}
