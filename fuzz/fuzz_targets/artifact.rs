//! Artifact bytes from anywhere: `Artifact::decode`, `decode_trusting_crc` and `reopen` must
//! return a typed error or an artifact, never panic, and each accepts what the stricter one
//! accepts. Every artifact that opens is solved for a small reward taken from the input's
//! last bytes (sparse and dense) when its `k` is one the target instantiates, and the greedy
//! action is taken in its first cells; a fully validated artifact must give finite weights
//! and actions in range.
#![no_main]

use libfuzzer_sys::fuzz_target;
use psm_core::{greedy_action, Artifact, DecodeError, Reward, Solver, SolverConfig};

/// Solves `reward` on `artifact` with a `K`-dimensional solver and acts in the first cells.
fn solve<const K: usize>(artifact: &Artifact<'_>, reward: &Reward<'_>, validated: bool) {
    let mut solver = Solver::<K>::new();
    let Ok(solution) = solver.solve(artifact, reward, &SolverConfig::DEFAULT) else {
        return;
    };
    if validated {
        assert!(solution.w.iter().all(|w| w.is_finite()), "{solution:?}");
    }
    for s in 0..artifact.n_states().min(16) {
        if let Some(a) = greedy_action(artifact, &solution.w, reward, s) {
            assert!(a < artifact.n_actions());
        }
    }
}

/// Runs the solver on `artifact` for a sparse and a dense reward made of `tail`.
fn exercise(artifact: &Artifact<'_>, tail: &[u8], validated: bool) {
    let n = artifact.n_states().max(1);
    let sparse: Vec<(u16, f32)> = tail
        .chunks_exact(2)
        .map(|p| ((usize::from(p[0]) % n) as u16, f32::from(p[1] as i8) / 16.0))
        .collect();
    let dense: Vec<f32> = (0..artifact.n_states().min(4096))
        .map(|s| tail.get(s).map_or(0.0, |&b| f32::from(b as i8) / 64.0))
        .collect();
    for reward in [Reward::Sparse(&sparse), Reward::Dense(&dense)] {
        match artifact.k() {
            1 => solve::<1>(artifact, &reward, validated),
            2 => solve::<2>(artifact, &reward, validated),
            3 => solve::<3>(artifact, &reward, validated),
            4 => solve::<4>(artifact, &reward, validated),
            8 => solve::<8>(artifact, &reward, validated),
            _ => {}
        }
    }
}

fuzz_target!(|data: &[u8]| {
    let full = Artifact::decode(data);
    let trusting = Artifact::decode_trusting_crc(data);
    let reopened = Artifact::reopen(data);
    // decode = decode_trusting_crc + the CRC; reopen checks a subset of both.
    match (&full, &trusting) {
        (Ok(_), Ok(_)) | (Err(DecodeError::BadCrc), Ok(_)) => {}
        (Ok(_), Err(e)) => panic!("decode accepts what decode_trusting_crc refuses: {e:?}"),
        (Err(a), Err(b)) if a == b || *a == DecodeError::BadCrc => {}
        (Err(a), r) => panic!(
            "decode says {a:?}, decode_trusting_crc {:?}",
            r.as_ref().err()
        ),
    }
    if let (Ok(_), Err(e)) = (&trusting, &reopened) {
        panic!("reopen refuses what decode_trusting_crc accepts: {e:?}");
    }
    let tail = &data[data.len().saturating_sub(8)..];
    if let Ok(artifact) = &trusting {
        exercise(artifact, tail, true);
    } else if let Ok(artifact) = &reopened {
        exercise(artifact, tail, false);
    }
});
