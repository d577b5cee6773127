//! Conformance against the PyTorch reference VAE in
//! `shared/conformance/reference_vae/` (beside the repository root).
//!
//! Tolerance: every quantity must agree to 1e-4 relative to the largest
//! magnitude of the reference tensor. That is ample for float32: PyTorch's
//! own f32 results differ from an exact f64 evaluation by ~1e-6 relative
//! (README section 6: 6.5e-7 on outputs, 7.3e-6 absolute on VJPs of size 13),
//! and a different summation order (our GEMM blocking vs. PyTorch's) adds
//! errors of the same order. Real bugs (layout, padding, epsilon,
//! transposed-conv indexing) give relative errors of 1e-3 or more.
//!
//! When the folder is missing the test prints why and passes.

use aif_decoder::import::{import_reference, reference_architecture};
use aif_decoder::{Architecture, Decoder, DecoderWorkspace, Encoder, EncoderWorkspace, Par};
use serde_json::Value;
use std::path::PathBuf;

const TOL: f64 = 1e-4;

fn ref_dir() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/conformance/reference_vae"
    ))
}

fn load(name: &str) -> Value {
    let p = ref_dir().join(name);
    let bytes = std::fs::read(&p).unwrap_or_else(|e| panic!("reading {}: {e}", p.display()));
    serde_json::from_slice(&bytes).unwrap_or_else(|e| panic!("parsing {}: {e}", p.display()))
}

fn arr(v: &Value) -> Vec<f32> {
    v.as_array()
        .unwrap_or_else(|| panic!("expected an array"))
        .iter()
        .map(|x| x.as_f64().unwrap_or(f64::NAN) as f32)
        .collect()
}

/// Tracks the worst relative error of one quantity over all its cases.
struct Worst {
    name: String,
    rel: f64,
    abs: f64,
    scale: f64,
    case: String,
    count: usize,
}

impl Worst {
    fn new(name: &str) -> Self {
        Worst {
            name: name.into(),
            rel: 0.0,
            abs: 0.0,
            scale: 0.0,
            case: String::new(),
            count: 0,
        }
    }
    fn check(&mut self, case: &str, got: &[f32], want: &[f32]) {
        assert_eq!(got.len(), want.len(), "{} {case}: length", self.name);
        let scale = want
            .iter()
            .fold(0.0f64, |m, &v| m.max((v as f64).abs()))
            .max(1e-30);
        let abs = got
            .iter()
            .zip(want)
            .fold(0.0f64, |m, (&a, &b)| m.max((a as f64 - b as f64).abs()));
        self.count += 1;
        if abs / scale >= self.rel {
            self.rel = abs / scale;
            self.abs = abs;
            self.scale = scale;
            self.case = case.to_string();
        }
    }
    fn report(&self) -> bool {
        let ok = self.rel <= TOL;
        println!(
            "{:<44} {:>3} cases  max rel err {:.2e} (abs {:.2e}, max |ref| {:.3e}, worst case {}) {}",
            self.name,
            self.count,
            self.rel,
            self.abs,
            self.scale,
            self.case,
            if ok { "ok" } else { "FAIL" }
        );
        ok
    }
}

#[test]
fn conformance_reference_vae() {
    let dir = ref_dir();
    if !dir.join("manifest.json").exists() {
        println!(
            "reference VAE folder {} not found: conformance not checked",
            dir.display()
        );
        return;
    }
    let arch = reference_architecture(&dir).expect("architecture from manifest");
    assert_eq!(arch, Architecture::paper());
    let vae = import_reference(&dir, &arch).expect("import");
    assert_eq!(vae.encoder.num_params(), 541_552);
    assert_eq!(vae.decoder.num_params(), 1_970_147);
    // the imported weights survive our own format unchanged
    let bytes = vae.to_weights_bytes(&Default::default()).expect("encode");
    let (back, _) = aif_decoder::Vae::from_weights_bytes_expecting(&bytes, &arch).expect("decode");
    assert!(back == vae, "weights changed in a save/load round trip");
    let dec: &Decoder = &vae.decoder;
    let enc: &Encoder = &vae.encoder;
    let mut all = vec![];

    // ---- decoder cases (batch 1, sequential) and batched (rayon)
    let dc = load("decoder_cases.json");
    let cases = dc["cases"].as_array().expect("cases");
    let mut ws = DecoderWorkspace::new(Par::Seq);
    let (mut w_out, mut w_vjp, mut w_dot) = (
        Worst::new("decoder output"),
        Worst::new("decoder vjp_z"),
        Worst::new("decoder <G, output>"),
    );
    let mut out = vec![0.0f32; 3072];
    let mut gz = vec![0.0f32; 8];
    for c in cases {
        let name = c["name"].as_str().unwrap_or("?").to_string();
        let z = arr(&c["z"]);
        dec.forward(&z, 1, &mut ws, &mut out).expect("forward");
        w_out.check(&name, &out, &arr(&c["output"]));
        let g = arr(&c["upstream_grad"]);
        dec.vjp_input(&mut ws, &g, &mut gz).expect("vjp");
        w_vjp.check(&name, &gz, &arr(&c["vjp_z"]));
        let dot: f64 = g.iter().zip(&out).map(|(&a, &b)| a as f64 * b as f64).sum();
        w_dot.check(
            &name,
            &[dot as f32],
            &[c["dot_upstream_output"].as_f64().unwrap_or(f64::NAN) as f32],
        );
    }
    let b = &dc["batched"];
    let idx: Vec<usize> = b["case_indices"]
        .as_array()
        .expect("indices")
        .iter()
        .map(|v| v.as_u64().unwrap_or(0) as usize)
        .collect();
    let nb = idx.len();
    let mut wsb = DecoderWorkspace::new(Par::rayon(2));
    let mut outb = vec![0.0f32; nb * 3072];
    dec.forward(&arr(&b["z"]), nb, &mut wsb, &mut outb)
        .expect("batched forward");
    let mut gb = vec![];
    for &i in &idx {
        gb.extend(arr(&cases[i]["upstream_grad"]));
    }
    let mut gzb = vec![0.0f32; nb * 8];
    dec.vjp_input(&mut wsb, &gb, &mut gzb).expect("batched vjp");
    let mut w_bo = Worst::new("decoder batched output");
    let mut w_bv = Worst::new("decoder batched vjp_z");
    w_bo.check("batch", &outb, &arr(&b["output"]));
    w_bv.check("batch", &gzb, &arr(&b["vjp_z"]));
    // batched vs. our own single-sample results
    let mut w_bs = Worst::new("decoder batched vs single (ours), output");
    let mut w_bsv = Worst::new("decoder batched vs single (ours), vjp_z");
    for (k, &i) in idx.iter().enumerate() {
        dec.forward(&arr(&cases[i]["z"]), 1, &mut ws, &mut out)
            .expect("forward");
        dec.vjp_input(&mut ws, &arr(&cases[i]["upstream_grad"]), &mut gz)
            .expect("vjp");
        w_bs.check(&format!("{i}"), &outb[k * 3072..(k + 1) * 3072], &out);
        w_bsv.check(&format!("{i}"), &gzb[k * 8..(k + 1) * 8], &gz);
    }
    all.extend([w_out, w_vjp, w_dot, w_bo, w_bv, w_bs, w_bsv]);

    // ---- encoder cases
    let ec = load("encoder_cases.json");
    let ecases = ec["cases"].as_array().expect("cases");
    let mut ews = EncoderWorkspace::new(Par::Seq);
    let (mut w_mu, mut w_ls, mut w_vi) = (
        Worst::new("encoder mu"),
        Worst::new("encoder log_std"),
        Worst::new("encoder vjp_image"),
    );
    let (mut mu, mut ls, mut gi) = (vec![0.0f32; 8], vec![0.0f32; 8], vec![0.0f32; 3072]);
    let (mut imgs, mut gmus, mut glss) = (vec![], vec![], vec![]);
    for c in ecases {
        let name = c["name"].as_str().unwrap_or("?").to_string();
        let img = arr(&c["image"]);
        enc.forward(&img, 1, &mut ews, &mut mu, &mut ls)
            .expect("encoder forward");
        w_mu.check(&name, &mu, &arr(&c["mu"]));
        w_ls.check(&name, &ls, &arr(&c["log_std"]));
        let (gm, gl) = (
            arr(&c["upstream_grad_mu"]),
            arr(&c["upstream_grad_log_std"]),
        );
        enc.vjp_input(&mut ews, &gm, &gl, &mut gi)
            .expect("encoder vjp");
        w_vi.check(&name, &gi, &arr(&c["vjp_image"]));
        imgs.extend(img);
        gmus.extend(gm);
        glss.extend(gl);
    }
    let eb = &ec["batched"];
    let ne = ecases.len();
    let mut ewsb = EncoderWorkspace::new(Par::rayon(2));
    let (mut mub, mut lsb, mut gib) = (
        vec![0.0f32; ne * 8],
        vec![0.0f32; ne * 8],
        vec![0.0f32; ne * 3072],
    );
    enc.forward(&imgs, ne, &mut ewsb, &mut mub, &mut lsb)
        .expect("batched encoder forward");
    enc.vjp_input(&mut ewsb, &gmus, &glss, &mut gib)
        .expect("batched encoder vjp");
    let (mut w_bmu, mut w_bls, mut w_bvi) = (
        Worst::new("encoder batched mu"),
        Worst::new("encoder batched log_std"),
        Worst::new("encoder batched vjp_image"),
    );
    w_bmu.check("batch", &mub, &arr(&eb["mu"]));
    w_bls.check("batch", &lsb, &arr(&eb["log_std"]));
    w_bvi.check("batch", &gib, &arr(&eb["vjp_image"]));
    all.extend([w_mu, w_ls, w_vi, w_bmu, w_bls, w_bvi]);

    // ---- intermediates (batch 1, so our CNHW layout equals CHW)
    let im = load("intermediates.json");
    for c in im["decoder"].as_array().expect("decoder intermediates") {
        let ci = c["case_index"].as_u64().unwrap_or(0) as usize;
        dec.forward(&arr(&c["z"]), 1, &mut ws, &mut out)
            .expect("forward");
        dec.vjp_input(&mut ws, &arr(&cases[ci]["upstream_grad"]), &mut gz)
            .expect("vjp");
        for s in c["stages"].as_array().expect("stages") {
            let ai = s["after_index"].as_u64().unwrap_or(0) as usize;
            let (_, _, act, grad) = ws
                .stage(ai)
                .unwrap_or_else(|| panic!("decoder stage {ai} not stored"));
            let mut wa = Worst::new(&format!("decoder after layer {ai} activation"));
            let mut wg = Worst::new(&format!("decoder after layer {ai} grad"));
            wa.check(&format!("case {ci}"), act, &arr(&s["activation"]));
            wg.check(&format!("case {ci}"), grad, &arr(&s["grad"]));
            all.extend([wa, wg]);
        }
    }
    for c in im["encoder"].as_array().expect("encoder intermediates") {
        let ci = c["case_index"].as_u64().unwrap_or(0) as usize;
        let e = &ecases[ci];
        enc.forward(&arr(&e["image"]), 1, &mut ews, &mut mu, &mut ls)
            .expect("encoder forward");
        enc.vjp_input(
            &mut ews,
            &arr(&e["upstream_grad_mu"]),
            &arr(&e["upstream_grad_log_std"]),
            &mut gi,
        )
        .expect("encoder vjp");
        for s in c["stages"].as_array().expect("stages") {
            let ai = s["after_index"].as_u64().unwrap_or(0) as usize;
            let (_, _, act, grad) = ews
                .stage(ai)
                .unwrap_or_else(|| panic!("encoder stage {ai} not stored"));
            let mut wa = Worst::new(&format!("encoder after layer {ai} activation"));
            let mut wg = Worst::new(&format!("encoder after layer {ai} grad"));
            wa.check(&format!("case {ci}"), act, &arr(&s["activation"]));
            wg.check(&format!("case {ci}"), grad, &arr(&s["grad"]));
            all.extend([wa, wg]);
        }
    }

    let mut ok = true;
    for w in &all {
        ok &= w.report();
    }
    assert!(ok, "conformance failed (see the lines marked FAIL)");
}
