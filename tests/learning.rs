//! The TD-learned basis against the closed-form rank-k reference, and the int8 export.

use psm_core::{half, Artifact, QuantScheme};
use psm_integration::fourrooms;
use psm_train::artifact::export::{dequantize, quantize_rows, RowEncoding};
use psm_train::data::codebook::{Codebook, CodebookKind};
use psm_train::eval::demo::{self, DemoConfig};
use psm_train::learn::basis::Basis;
use psm_train::learn::closed_form::{closed_form_basis, code_measures};
use psm_train::learn::training::Learner;
use psm_train::world::grid::N_ACTIONS;
use psm_train::world::model::TabularModel;

/// Relative Frobenius error of the best fits of all columns of `measures`.
fn held_out_error(basis: &Basis, measures: &faer::Mat<f64>) -> f64 {
    let (mut err, mut norm) = (0.0, 0.0);
    for z in 0..measures.ncols() {
        let m: Vec<f64> = (0..measures.nrows()).map(|i| measures[(i, z)]).collect();
        let fit = basis.measure(&basis.fit_weights(&m));
        err += fit
            .iter()
            .zip(&m)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>();
        norm += m.iter().map(|x| x * x).sum::<f64>();
    }
    (err / norm).sqrt()
}

#[test]
fn td_basis_is_within_1_5x_of_the_closed_form_fit_on_held_out_policies() {
    // The paper's learner on the paper's codebook (the default fits goal codes in closed form).
    let fx = fourrooms();
    let config = DemoConfig {
        codebook: CodebookKind::Random,
        learner: Learner::Td,
        ..fx.config.clone()
    };
    let td = demo::train(&fx.world, &config, |_| {}).unwrap();
    let ns = fx.world.n_states();
    let model = TabularModel::from_dataset(&td.dataset);
    let train_codes = Codebook::sample(fx.config.n_codes, ns, N_ACTIONS, fx.config.seed);
    let held_out = Codebook::sample(64, ns, N_ACTIONS, 0xDEAD_BEEF);
    let measures = code_measures(&model, &held_out, td.basis.gamma);
    let (k, gamma) = (td.basis.k, td.basis.gamma);
    // The Frobenius fit (weight 1): the best rank-k fit of the codes' measures.
    let closed = closed_form_basis(&model, &train_codes, k, gamma, 1.0).unwrap();
    let td_err = held_out_error(&td.basis, &measures);
    let cf_err = held_out_error(&closed, &measures);
    // The offset alone (w = 0, the uniform policy's measure) is the floor any basis must beat.
    let (mut b_num, mut b_den) = (0.0, 0.0);
    for z in 0..measures.ncols() {
        for (i, b) in closed.b.iter().enumerate() {
            b_num += (measures[(i, z)] - b).powi(2);
            b_den += measures[(i, z)].powi(2);
        }
    }
    let b_err = (b_num / b_den).sqrt();
    eprintln!("held-out relative error: TD {td_err:.4}, closed form {cf_err:.4}, offset only {b_err:.4}, ratio {:.3}", td_err / cf_err);
    assert!(
        td_err <= 1.5 * cf_err,
        "TD {td_err} vs closed form {cf_err}"
    );
    assert!(
        td_err < b_err - 0.25 * (b_err - cf_err),
        "TD {td_err} barely beats the offset {b_err}"
    );
}

#[test]
fn int8_rows_keep_their_relative_precision() {
    let fx = fourrooms();
    let artifact = Artifact::decode(&fx.trained.artifact).unwrap();
    let deq = dequantize(&artifact);
    let phi = &fx.trained.basis.phi;
    let mut worst = 0.0f64;
    for i in 0..phi.nrows() {
        let max = (0..phi.ncols())
            .map(|j| phi[(i, j)].abs())
            .fold(0.0, f64::max);
        if max == 0.0 {
            continue;
        }
        let err = (0..phi.ncols())
            .map(|j| (phi[(i, j)] - deq.phi[(i, j)]).abs())
            .fold(0.0, f64::max);
        worst = worst.max(err / max);
    }
    eprintln!("worst per-row int8 error: {worst:.5} of the row's largest entry");
    // A binary16 scale is rounded up by at most 2⁻¹⁰ of itself, the coefficients against it.
    let (scale_slack, b_relative, b_floor) = match artifact.quant() {
        QuantScheme::Int8PerRow => (0.0, 1e-6, 0.0),
        QuantScheme::Int8PerRowF16 { b_shift, .. } => (
            1.0 / 1024.0,
            1.0 / 2048.0,
            f64::from(half::unit(b_shift)) / 33_554_432.0,
        ),
    };
    assert!(worst <= 0.5 / 127.0 * (1.0 + scale_slack) + 1e-6, "{worst}");
    for encoding in RowEncoding::ALL {
        let q = quantize_rows(phi, encoding);
        assert_eq!(q.q.len(), phi.nrows() * phi.ncols());
        assert!(q.q.iter().all(|&x| x != i8::MIN));
    }
    // The offsets, to f32 precision or to binary16's half step (absolute below its normal range).
    for (stored, b) in deq.b.iter().zip(&fx.trained.basis.b) {
        let allowed = b_relative * b.abs() + b_floor + 1e-30;
        assert!((stored - b).abs() <= allowed, "b {b} stored as {stored}");
    }
}
