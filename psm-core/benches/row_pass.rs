//! The streaming pass over the reference basis (`fourrooms`, `k = 32`, 23 120 rows): in `f32`
//! (every row's [`Row::value`]) against the fixed-point pass (`i8` rows against `w` in `i16`,
//! [`PassWeights::decided_run`], and `f32` only for the rows it cannot decide), both counting the
//! rows violated beyond a tolerance at the same `w`. On the host the fixed-point kernel is the
//! portable one; on Cortex-M4 it is `SMLAD` (instruction counts: `firmware-sim`'s device tests).
//! `cargo bench -p psm-core --bench row_pass` prints the ratio measured in one run.

use criterion::Criterion;
use psm_core::fixed::PassWeights;
use psm_core::{Artifact, Row};
use std::cell::RefCell;
use std::hint::black_box;
use std::time::{Duration, Instant};

const K: usize = 32;

/// A pass over the basis at a point, counting the violated rows.
type Pass = fn(&Artifact<'_>, &[f32; K]) -> usize;
static ARTIFACT: &[u8] = include_bytes!("../../firmware-sim/device/basis.psm");

/// A point of the ball away from the anchor, so that some rows are violated.
fn point(artifact: &Artifact<'_>) -> [f32; K] {
    let mut w = [0.0f32; K];
    for (j, (x, a)) in w.iter_mut().zip(artifact.w_feasible()).enumerate() {
        *x = a + 0.2 * ((j * 7 % 11) as f32 - 5.0);
    }
    w
}

fn tolerance(row: &Row<'_>) -> f32 {
    1.0e-4 * row.b.max(0.0) + 1.0e-3 * row.scale
}

/// Rows violated beyond their tolerance, every row in `f32`.
fn f32_pass(artifact: &Artifact<'_>, w: &[f32; K]) -> usize {
    artifact
        .rows()
        .filter(|row| row.value(w) < -tolerance(row))
        .count()
}

/// The same count, rows decided in fixed point where the error bound allows.
fn fixed_pass(artifact: &Artifact<'_>, w: &[f32; K]) -> usize {
    let pass = PassWeights::<K>::quantize(w);
    let filter = pass.filter(1.0e-3, 1.0e-4, 0.0);
    let (n, mut index, mut violated) = (artifact.n_rows(), 0, 0);
    while index < n {
        index += pass.decided_run(artifact.parts(), index, n - index, &filter);
        if let Some(row) = artifact.row(index) {
            violated += usize::from(row.value(w) < -tolerance(&row));
        }
        index += 1;
    }
    violated
}

fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    values.get(values.len() / 2).copied().unwrap_or(f64::NAN)
}

fn main() {
    let artifact = Artifact::decode(ARTIFACT).expect("the reference artifact decodes");
    let w = point(&artifact);
    let violated = f32_pass(&artifact, &w);
    assert_eq!(
        fixed_pass(&artifact, &w),
        violated,
        "both passes count the same rows"
    );
    let mut c = Criterion::default()
        .sample_size(20)
        .warm_up_time(Duration::from_millis(200))
        .measurement_time(Duration::from_secs(2))
        .configure_from_args();
    let times = [RefCell::new(Vec::new()), RefCell::new(Vec::new())];
    let mut group = c.benchmark_group(format!("row pass, {} rows", artifact.n_rows()));
    let passes: [(&str, Pass); 2] = [("f32", f32_pass), ("fixed point", fixed_pass)];
    for ((name, pass), times) in passes.into_iter().zip(&times) {
        group.bench_function(name, |b| {
            b.iter_custom(|iters| {
                let start = Instant::now();
                for _ in 0..iters {
                    black_box(pass(&artifact, black_box(&w)));
                }
                let elapsed = start.elapsed();
                times
                    .borrow_mut()
                    .push(elapsed.as_secs_f64() / iters as f64);
                elapsed
            })
        });
    }
    group.finish();
    c.final_summary();
    let [f32_time, fixed_time] = times.map(|t| median(t.into_inner()));
    println!(
        "\n{violated} of {} rows violated; f32 pass {:.3} ms, fixed-point pass {:.3} ms: {:.2}x",
        artifact.n_rows(),
        f32_time * 1e3,
        fixed_time * 1e3,
        f32_time / fixed_time
    );
}
