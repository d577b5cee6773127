//! Profiling aid: times of single layers at the shapes of the decoder's last block (batch 64, sequential).
//! `cargo run --release -p aif-decoder --example profile_layers`
use aif_decoder::layers::*;
use aif_decoder::Par;
use std::time::Instant;
fn t<F: FnMut()>(name: &str, reps: usize, mut f: F) {
    f();
    let s = Instant::now();
    for _ in 0..reps {
        f();
    }
    println!(
        "{name:<40} {:.2} ms",
        s.elapsed().as_secs_f64() / reps as f64 * 1e3
    );
}
fn main() {
    let n = 64usize;
    let par = Par::Seq;
    let (cin, mid, h) = (64usize, 32usize, 16usize);
    let p = n * h * h;
    let p2 = 4 * p;
    let x = vec![0.3f32; cin * p];
    let ln = LayerNorm::<f32>::new(cin);
    let (mut y, mut xh, mut rs) = (vec![0.0; cin * p], vec![0.0; cin * p], vec![0.0; p]);
    t("LN fwd 64ch 16x16", 5, || {
        ln.forward_fused(&x, p, &mut y, &mut xh, &mut rs, true, par)
            .unwrap()
    });
    let mut dx = vec![0.0; cin * p];
    t("LN bwd 64ch 16x16", 5, || {
        ln.backward_fused(&x, Some(&y), &xh, &rs, p, &mut dx, false, None, par)
            .unwrap()
    });
    let c2 = Conv2d::<f32>::new(cin, mid, 1, 1, 0);
    let mut h1 = vec![0.0; mid * p];
    let mut cols = vec![];
    t("conv 1x1 64->32 16x16", 5, || {
        c2.forward(&y, n, h, h, &mut h1, &mut cols, par).unwrap()
    });
    let tc = ConvTranspose2d::<f32>::new(mid, mid, 4, 2, 1);
    let mut h4 = vec![0.0; mid * p2];
    t("tconv 32->32 16->32 fwd", 5, || {
        tc.forward(&h1, n, h, h, &mut h4, &mut cols, par).unwrap()
    });
    let mut g1 = vec![0.0; mid * p];
    t("tconv 32->32 16->32 vjp", 5, || {
        tc.backward_input(&h4, n, h, h, &mut g1, &mut cols, par)
            .unwrap()
    });
    let ln6 = LayerNorm::<f32>::new(mid);
    let (mut y6, mut xh6, mut rs6) = (vec![0.0; mid * p2], vec![0.0; mid * p2], vec![0.0; p2]);
    t("LN fwd 32ch 32x32", 5, || {
        ln6.forward_fused(&h4, p2, &mut y6, &mut xh6, &mut rs6, true, par)
            .unwrap()
    });
    let mut d6 = vec![0.0; mid * p2];
    t("LN bwd 32ch 32x32", 5, || {
        ln6.backward_fused(&h4, Some(&y6), &xh6, &rs6, p2, &mut d6, false, None, par)
            .unwrap()
    });
    let c8 = Conv2d::<f32>::new(mid, 32, 1, 1, 0);
    let mut o = vec![0.0; 32 * p2];
    t("conv 1x1 32->32 32x32", 5, || {
        c8.forward(&y6, n, 2 * h, 2 * h, &mut o, &mut cols, par)
            .unwrap()
    });
    let cf = Conv2d::<f32>::new(32, 3, 3, 1, 1);
    let mut img = vec![0.0; 3 * p2];
    t("conv 3x3 32->3 32x32 fwd", 5, || {
        cf.forward(&o, n, 2 * h, 2 * h, &mut img, &mut cols, par)
            .unwrap()
    });
    let mut go = vec![0.0; 32 * p2];
    t("conv 3x3 32->3 32x32 vjp", 5, || {
        cf.backward_input(&img, n, 2 * h, 2 * h, &mut go, &mut cols, par)
            .unwrap()
    });
    let mut up = vec![0.0; 32 * p2];
    let s2 = vec![0.0f32; 32 * p];
    t("upsample add 32ch 16->32", 5, || {
        upsample2_nearest(&s2, 32 * n, h, h, &mut up, true).unwrap()
    });
    println!("(n = {n}; per-sample = /{n})");
}
