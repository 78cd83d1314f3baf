//! Small synthetic artifacts for the storage, link and power-cut tests (host only).
//!
//! They are valid in every respect the device checks (CRC, schema, dimensions, finite
//! values), so flash and protocol code can be exercised on a few kilobytes instead of a
//! trained basis; they are not a meaningful basis to solve on.

// Test support: a failure here is a bug in a test, and panicking is how it reports it.
#![allow(clippy::expect_used)]

use psm_core::{ArtifactParts, QuantScheme};

fn le(values: impl IntoIterator<Item = f32>) -> Vec<u8> {
    values.into_iter().flat_map(f32::to_le_bytes).collect()
}

/// A valid artifact over a `width × height` grid whose every cell is a state, with
/// `n_actions` actions and dimension `k`; every array depends on `seed`.
pub fn synthetic_artifact(width: u16, height: u16, n_actions: u8, k: u16, seed: u32) -> Vec<u8> {
    let n_states = width * height;
    let rows = n_states as usize * n_actions as usize * n_states as usize;
    let cells: Vec<u8> = (0..n_states)
        .flat_map(|s| {
            [s / width, s % width]
                .into_iter()
                .flat_map(u16::to_le_bytes)
        })
        .collect();
    let scales = le((0..rows).map(|r| (1 + (r as u32 * 3 + seed) % 7) as f32 / 127.0));
    let b = le((0..rows).map(|r| 0.001 * ((r as u32 * 13) ^ seed) as f32));
    let phibar = le((0..n_states as usize * k as usize).map(|i| (i as f32 - seed as f32) / 8.0));
    let w = le((0..k).map(|i| 0.01 * i as f32));
    let phi: Vec<u8> = (0..rows * k as usize)
        .map(|i| ((i as u32 * 37 + seed * 101) % 255) as i32 - 127)
        .map(|q| q as i8 as u8)
        .collect();
    let parts = ArtifactParts {
        n_states,
        n_actions,
        k,
        gamma: 0.95,
        radius: 10.0,
        norm_bound: 3.0,
        quant: QuantScheme::Int8PerRow,
        env: "synthetic",
        width,
        height,
        cells: &cells,
        phi_scales: &scales,
        b: &b,
        phibar: &phibar,
        w_feasible: &w,
        phi: &phi,
    };
    let mut out = vec![0u8; parts.max_encoded_len()];
    let len = parts
        .encode_into(&mut out)
        .expect("synthetic parts are valid");
    out.truncate(len);
    out
}

#[cfg(test)]
mod tests {
    use super::synthetic_artifact;
    use psm_core::Artifact;

    #[test]
    fn synthetic_artifacts_decode_and_differ_by_seed() {
        let (a, b) = (
            synthetic_artifact(3, 3, 5, 4, 1),
            synthetic_artifact(3, 3, 5, 4, 2),
        );
        let art = Artifact::decode(&a).unwrap();
        assert_eq!((art.n_states(), art.n_actions(), art.k()), (9, 5, 4));
        assert_eq!(art.state_at(2, 1), Some(7));
        assert!(Artifact::decode(&b).is_ok());
        assert_eq!(a.len(), b.len());
        assert_ne!(a, b);
    }
}
