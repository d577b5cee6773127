//! Profiling aid: times of the single layers of every decoder block at the
//! paper's shapes (ms per call at one batch size, ms per sample in brackets).
//! `cargo run --release -p aif-decoder --example profile_layers -- [batch] [threads] [width divisor]`
//! (divisor 8: the eighth-width fast-mode decoder's shapes).
use aif_decoder::layers::*;
use aif_decoder::Par;
use std::time::Instant;

fn t<F: FnMut()>(name: &str, n: usize, total: &mut f64, mut f: F) {
    f();
    let reps = 3;
    let s = Instant::now();
    for _ in 0..reps {
        f();
    }
    let ms = s.elapsed().as_secs_f64() / reps as f64 * 1e3;
    *total += ms;
    println!("  {name:<34} {ms:8.2} ms ({:.4})", ms / n as f64);
}

fn main() {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let n = *args.first().unwrap_or(&256);
    let threads = *args.get(1).unwrap_or(&2);
    let par = if threads > 1 {
        Par::rayon(threads)
    } else {
        Par::Seq
    };
    let div = (*args.get(2).unwrap_or(&1)).max(1);
    let widths = [32usize, 64, 128, 256, 512].map(|w| (w / div).max(1));
    let top = widths[0];
    let mut grand = 0.0;
    for j in 0..4 {
        let (cin, cout) = (widths[4 - j], widths[3 - j]);
        let mid = cin / 2;
        let h = 2usize << j;
        let (p, p2) = (n * h * h, 4 * n * h * h);
        println!(
            "block {j}: {cin}->{cout}, mid {mid}, {h}x{h} -> {}x{}",
            2 * h,
            2 * h
        );
        let mut tot = 0.0;
        let x: Vec<f32> = (0..cin * p).map(|i| ((i * 7) % 13) as f32 - 6.0).collect();
        let ln = LayerNorm::<f32>::new(cin);
        let (mut y, mut mean, mut rs) = (vec![0.0; cin * p], vec![0.0; p], vec![0.0; p]);
        t("LN+relu fwd cin", n, &mut tot, || {
            ln.forward_fused(&x, p, &mut y, &mut mean, &mut rs, true, par)
                .unwrap()
        });
        let mut dx = vec![0.0; cin * p];
        t("LN+relu bwd cin", n, &mut tot, || {
            ln.backward_fused(&x, Some(&y), &x, &mean, &rs, p, &mut dx, false, None, par)
                .unwrap()
        });
        let c2 = Conv2d::<f32>::new(cin, mid, 1, 1, 0);
        let mut h1 = vec![0.0; mid * p];
        let mut cols = vec![];
        t("conv2 1x1 fwd", n, &mut tot, || {
            c2.forward(&y, BatchShape::new(n, h, h), &mut h1, &mut cols, par)
                .unwrap()
        });
        t("conv2 1x1 vjp", n, &mut tot, || {
            c2.backward_input(&h1, BatchShape::new(n, h, h), &mut dx, &mut cols, par)
                .unwrap()
        });
        let tc = ConvTranspose2d::<f32>::new(mid, mid, 4, 2, 1);
        let mut h4 = vec![0.0; mid * p2];
        t("tconv fwd", n, &mut tot, || {
            tc.forward(&h1, BatchShape::new(n, h, h), &mut h4, &mut cols, par)
                .unwrap()
        });
        let mut g1 = vec![0.0; mid * p];
        t("tconv vjp", n, &mut tot, || {
            tc.backward_input(&h4, BatchShape::new(n, h, h), &mut g1, &mut cols, par)
                .unwrap()
        });
        let ln6 = LayerNorm::<f32>::new(mid);
        let (mut y6, mut mean6, mut rs6) = (vec![0.0; mid * p2], vec![0.0; p2], vec![0.0; p2]);
        t("LN+relu fwd mid (x4 px)", n, &mut tot, || {
            ln6.forward_fused(&h4, p2, &mut y6, &mut mean6, &mut rs6, true, par)
                .unwrap()
        });
        let mut d6 = vec![0.0; mid * p2];
        t("LN+relu bwd mid (x4 px)", n, &mut tot, || {
            ln6.backward_fused(
                &h4,
                Some(&y6),
                &h4,
                &mean6,
                &rs6,
                p2,
                &mut d6,
                false,
                None,
                par,
            )
            .unwrap()
        });
        let c8 = Conv2d::<f32>::new(mid, cout, 1, 1, 0);
        let mut o = vec![0.0; cout * p2];
        t("conv8 1x1 fwd", n, &mut tot, || {
            c8.forward(
                &y6,
                BatchShape::new(n, 2 * h, 2 * h),
                &mut o,
                &mut cols,
                par,
            )
            .unwrap()
        });
        t("conv8 1x1 vjp", n, &mut tot, || {
            c8.backward_input(
                &o,
                BatchShape::new(n, 2 * h, 2 * h),
                &mut d6,
                &mut cols,
                par,
            )
            .unwrap()
        });
        let ci = Conv2d::<f32>::new(cin, cout, 1, 1, 0);
        let mut s2 = vec![0.0; cout * p];
        t("id 1x1 fwd", n, &mut tot, || {
            ci.forward(&y, BatchShape::new(n, h, h), &mut s2, &mut cols, par)
                .unwrap()
        });
        t("id 1x1 vjp", n, &mut tot, || {
            ci.backward_input(&s2, BatchShape::new(n, h, h), &mut dx, &mut cols, par)
                .unwrap()
        });
        t("upsample add", n, &mut tot, || {
            upsample2_nearest(&s2, cout * n, h, h, &mut o, true).unwrap()
        });
        t("upsample bwd", n, &mut tot, || {
            upsample2_nearest_backward(&o, cout * n, h, h, &mut s2).unwrap()
        });
        println!(
            "  (block total, id LN counted once: {:.2} ms ({:.4}))",
            tot,
            tot / n as f64
        );
        grand += tot;
    }
    let s = 32usize;
    let p = n * s * s;
    println!("head: LN({top}) + conv 3x3 {top}->3 at 32x32");
    let mut tot = 0.0;
    let x: Vec<f32> = (0..top * p).map(|i| ((i * 7) % 13) as f32 - 6.0).collect();
    let ln = LayerNorm::<f32>::new(top);
    let (mut y, mut mean, mut rs) = (vec![0.0; top * p], vec![0.0; p], vec![0.0; p]);
    t("LN+relu fwd", n, &mut tot, || {
        ln.forward_fused(&x, p, &mut y, &mut mean, &mut rs, true, par)
            .unwrap()
    });
    let mut dx = vec![0.0; top * p];
    t("LN+relu bwd", n, &mut tot, || {
        ln.backward_fused(&x, Some(&y), &x, &mean, &rs, p, &mut dx, false, None, par)
            .unwrap()
    });
    let cf = Conv2d::<f32>::new(top, 3, 3, 1, 1);
    let mut img = vec![0.0; 3 * p];
    let mut cols = vec![];
    t("conv 3x3 fwd", n, &mut tot, || {
        cf.forward(&y, BatchShape::new(n, s, s), &mut img, &mut cols, par)
            .unwrap()
    });
    t("conv 3x3 vjp", n, &mut tot, || {
        cf.backward_input(&img, BatchShape::new(n, s, s), &mut dx, &mut cols, par)
            .unwrap()
    });
    grand += tot;
    println!("total {:.2} ms ({:.4} per sample)", grand, grand / n as f64);
}
