//! Measures what `layers::WeightCopies` (the transposed copy) and `gemm::few_columns_through_scratch`
//! rest on: faer's f32 GFLOP/s for the decoder's products by `W^T` with the
//! weight read transposed in place, with a row-major copy of it, and (the
//! few-column scratch orientation) with a column-major destination. One
//! thread, hot caches, best of 5 rounds of 20 products each.
//! `cargo run --release -p aif-decoder --example gemm_orientation`
use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use std::time::Instant;

fn best_seconds(f: &mut dyn FnMut()) -> f64 {
    f();
    let mut best = f64::MAX;
    for _ in 0..5 {
        let t = Instant::now();
        for _ in 0..20 {
            f();
        }
        best = best.min(t.elapsed().as_secs_f64() / 20.0);
    }
    best
}

fn main() {
    println!("m x n x k: W^T read in place / row-major copy / copy into a column-major destination (GFLOP/s)");
    let shapes = [
        (4096usize, 64usize, 256usize), // block 0 transposed-conv forward, batch 16
        (2048, 128, 128),               // block 1
        (1024, 256, 64),                // block 2
        (512, 128, 256),                // 1x1 VJPs
        (256, 256, 256),
        (32, 2048, 32),
        (4096, 4, 256), // batch 1, few columns
        (512, 4, 256),
        (256, 4, 4096),
    ];
    for (m, n, k) in shapes {
        let w: Vec<f32> = (0..m * k).map(|i| (i % 7) as f32 * 0.1).collect(); // k x m
        let mut wt = vec![0f32; m * k]; // m x k
        for l in 0..k {
            for r in 0..m {
                wt[r * k + l] = w[l * m + r];
            }
        }
        let x: Vec<f32> = (0..k * n).map(|i| (i % 3) as f32 * 0.1).collect();
        let mut c = vec![0f32; m * n];
        let flops = 2.0 * (m * n * k) as f64;
        let in_place = best_seconds(&mut || {
            let d = MatMut::from_row_major_slice_mut(&mut c, m, n);
            let a = MatRef::from_row_major_slice(&w, k, m).transpose();
            let b = MatRef::from_row_major_slice(&x, k, n);
            matmul(d, Accum::Replace, a, b, 1.0, Par::Seq);
        });
        let copy = best_seconds(&mut || {
            let d = MatMut::from_row_major_slice_mut(&mut c, m, n);
            let a = MatRef::from_row_major_slice(&wt, m, k);
            let b = MatRef::from_row_major_slice(&x, k, n);
            matmul(d, Accum::Replace, a, b, 1.0, Par::Seq);
        });
        let column_major = best_seconds(&mut || {
            let d = MatMut::from_column_major_slice_mut(&mut c, m, n);
            let a = MatRef::from_row_major_slice(&wt, m, k);
            let b = MatRef::from_row_major_slice(&x, k, n);
            matmul(d, Accum::Replace, a, b, 1.0, Par::Seq);
        });
        let g = |s: f64| flops / s / 1e9;
        println!(
            "{m} x {n} x {k}: {:.1} / {:.1} / {:.1}",
            g(in_place),
            g(copy),
            g(column_major)
        );
    }
}
