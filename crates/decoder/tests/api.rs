//! API behaviour: errors instead of panics, workspace reuse, agreement of
//! sequential and parallel runs, and no heap allocation per call once a
//! workspace is warm (checked with a counting global allocator).

use aif_decoder::rng::Rng;
use aif_decoder::{
    Architecture, ChunkedDecoderWorkspace, DecoderWorkspace, EncoderWorkspace, Error, Par, Vae,
};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;
thread_local! {
    static ALLOCS: Cell<usize> = const { Cell::new(0) };
}
// SAFETY: every method forwards its arguments unchanged to `System`; the
// counter is a const-initialised thread-local `Cell`, which never allocates.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCS.with(|c| c.set(c.get() + 1));
        // SAFETY: the caller upholds `alloc`'s contract for `l`, which we
        // pass to `System` unchanged.
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        // SAFETY: `p` was allocated by `System` (every allocation is
        // forwarded there) with this same layout `l`.
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        ALLOCS.with(|c| c.set(c.get() + 1));
        // SAFETY: `p` was allocated by `System` with layout `l` (all
        // allocations are forwarded there); the caller guarantees `n`.
        unsafe { System.realloc(p, l, n) }
    }
}
#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocs() -> usize {
    ALLOCS.with(|c| c.get())
}

fn setup() -> (Vae<f32>, Architecture) {
    let arch = Architecture::new(vec![8, 16, 16], 16, 8).unwrap();
    (Vae::<f32>::random(&arch, &mut Rng::new(3)).unwrap(), arch)
}

#[test]
fn no_allocation_after_warm_up() {
    let (vae, arch) = setup();
    for batch in [1usize, 5] {
        let z = vec![0.3f32; batch * arch.latent];
        let g = vec![0.5f32; batch * arch.image_len()];
        let (mut out, mut gz) = (vec![0.0f32; g.len()], vec![0.0f32; z.len()]);
        // one warm-up call, then no allocation (counted on this thread)
        let assert_warm_calls_allocate_nothing = |what: &str, call: &mut dyn FnMut()| {
            call();
            let before = allocs();
            for _ in 0..3 {
                call();
            }
            assert_eq!(
                allocs() - before,
                0,
                "{what} allocated after warm-up (batch {batch})"
            );
        };
        let mut ws = DecoderWorkspace::new(Par::Seq);
        assert_warm_calls_allocate_nothing("decoder", &mut || {
            vae.decoder.forward(&z, batch, &mut ws, &mut out).unwrap();
            vae.decoder.vjp_input(&mut ws, &g, &mut gz).unwrap();
        });
        if batch == 1 {
            // two threads at batch 1 (this small decoder stays on one core;
            // the paper's shares its work with the workspace's helper
            // thread, checked below). Larger batches on two threads go
            // through rayon, whose job queue allocates now and then.
            let mut ws = DecoderWorkspace::new(Par::rayon(2));
            assert_warm_calls_allocate_nothing("decoder on two threads", &mut || {
                vae.decoder.forward(&z, batch, &mut ws, &mut out).unwrap();
                vae.decoder.vjp_input(&mut ws, &g, &mut gz).unwrap();
            });
        }
        // chunked, sequential: chunks of 2
        let mut cws = ChunkedDecoderWorkspace::new(Par::Seq, 2).unwrap();
        assert_warm_calls_allocate_nothing("chunked decoder", &mut || {
            vae.decoder
                .forward_chunked(&z, batch, &mut cws, &mut out)
                .unwrap();
            vae.decoder
                .vjp_input_chunked(&mut cws, &g, &mut gz)
                .unwrap();
        });

        let img = vec![0.5f32; batch * arch.image_len()];
        let (mut mu, mut ls) = (vec![0.0f32; z.len()], vec![0.0f32; z.len()]);
        let mut gi = vec![0.0f32; img.len()];
        let mut ews = EncoderWorkspace::new(Par::Seq);
        vae.encoder
            .forward(&img, batch, &mut ews, &mut mu, &mut ls)
            .unwrap();
        vae.encoder.vjp_input(&mut ews, &z, &z, &mut gi).unwrap();
        let before = allocs();
        vae.encoder
            .forward(&img, batch, &mut ews, &mut mu, &mut ls)
            .unwrap();
        vae.encoder.vjp_input(&mut ews, &z, &z, &mut gi).unwrap();
        assert_eq!(
            allocs() - before,
            0,
            "encoder allocated after warm-up (batch {batch})"
        );
    }
}

#[test]
fn errors_not_panics() {
    let (vae, arch) = setup();
    let mut ws = DecoderWorkspace::new(Par::Seq);
    let mut gz = vec![0.0f32; arch.latent];
    // VJP before any forward
    let r = vae
        .decoder
        .vjp_input(&mut ws, &vec![0.0; arch.image_len()], &mut gz);
    assert!(matches!(r, Err(Error::Workspace(_))), "{r:?}");
    let mut out = vec![0.0f32; arch.image_len()];
    assert!(matches!(
        vae.decoder.forward(&[0.0; 7], 1, &mut ws, &mut out),
        Err(Error::ShapeMismatch { .. })
    ));
    assert!(vae
        .decoder
        .forward(&[0.0; 8], 1, &mut ws, &mut out[..10])
        .is_err());
    assert!(vae.decoder.forward(&[], 0, &mut ws, &mut []).is_err());
    vae.decoder
        .forward(&[0.0; 8], 1, &mut ws, &mut out)
        .unwrap();
    assert!(vae.decoder.vjp_input(&mut ws, &[0.0; 5], &mut gz).is_err());
    assert!(vae
        .decoder
        .vjp_input(&mut ws, &out.clone(), &mut gz[..3])
        .is_err());
    // a workspace filled by another architecture's decoder is refused
    let other = Vae::<f32>::random(
        &Architecture::new(vec![8, 16, 16], 12, 8).unwrap(),
        &mut Rng::new(1),
    )
    .unwrap();
    assert!(other
        .decoder
        .vjp_input(&mut ws, &out.clone(), &mut gz)
        .is_err());
    // gradient buffers of another architecture are refused
    let mut grads = Vae::<f32>::zeros(&other.arch).unwrap();
    assert!(matches!(
        vae.decoder
            .backward(&mut ws, &out.clone(), None, &mut grads.decoder),
        Err(Error::ArchitectureMismatch { .. })
    ));
    assert!(Architecture::new(vec![8], 4, 2).is_err());
    assert!(Architecture::new(vec![0, 4], 4, 2).is_err());
}

#[test]
fn batch_sizes_and_parallelism_agree() {
    let (vae, arch) = setup();
    let n = 6;
    let (z, g) = random_inputs(&arch, n, 9);
    let run = |par: Par, zs: &[f32], gs: &[f32], b: usize| {
        let mut ws = DecoderWorkspace::new(par);
        let (mut out, mut gz) = (vec![0.0f32; gs.len()], vec![0.0f32; zs.len()]);
        vae.decoder.forward(zs, b, &mut ws, &mut out).unwrap();
        vae.decoder.vjp_input(&mut ws, gs, &mut gz).unwrap();
        (out, gz)
    };
    let (o_seq, g_seq) = run(Par::Seq, &z, &g, n);
    let (o_par, g_par) = run(Par::rayon(2), &z, &g, n);
    let close = |a: &[f32], b: &[f32]| {
        let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-6);
        a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 1e-5 * scale)
    };
    assert!(close(&o_par, &o_seq) && close(&g_par, &g_seq));
    for i in 0..n {
        let (il, l) = (arch.image_len(), arch.latent);
        let (o1, g1) = run(
            Par::Seq,
            &z[i * l..(i + 1) * l],
            &g[i * il..(i + 1) * il],
            1,
        );
        assert!(close(&o1, &o_seq[i * il..(i + 1) * il]));
        assert!(close(&g1, &g_seq[i * l..(i + 1) * l]));
    }
    // one workspace reused across batch sizes
    let mut ws = DecoderWorkspace::new(Par::Seq);
    for b in [3usize, 1, 6, 2] {
        let mut out = vec![0.0f32; b * arch.image_len()];
        vae.decoder
            .forward(&z[..b * arch.latent], b, &mut ws, &mut out)
            .unwrap();
        assert!(close(&out, &o_seq[..b * arch.image_len()]));
    }
}

/// Random latents (`n x latent`) and upstream gradients (`n x image`).
fn random_inputs(arch: &Architecture, n: usize, seed: u64) -> (Vec<f32>, Vec<f32>) {
    let mut rng = Rng::new(seed);
    let z = (0..n * arch.latent).map(|_| rng.normal() as f32).collect();
    let g = (0..n * arch.image_len())
        .map(|_| rng.normal() as f32)
        .collect();
    (z, g)
}

/// Number of elements whose bits differ (0 asserted; a count, not the
/// vectors, on failure).
fn differing_bits(a: &[f32], b: &[f32]) -> usize {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .filter(|(x, y)| x.to_bits() != y.to_bits())
        .count()
}

/// Forward output and input VJP of every sample, decoded in batches of
/// `b` (the last one shorter) with `par`, plain or chunked.
fn decode_in_batches(
    vae: &Vae<f32>,
    z: &[f32],
    g: &[f32],
    b: usize,
    par: Par,
    chunk: Option<usize>,
) -> (Vec<f32>, Vec<f32>) {
    let arch = &vae.decoder.arch;
    let (il, l) = (arch.image_len(), arch.latent);
    let (mut out, mut gz) = (vec![0.0f32; g.len()], vec![0.0f32; z.len()]);
    let mut plain = DecoderWorkspace::new(par);
    let mut chunked = ChunkedDecoderWorkspace::new(par, chunk.unwrap_or(1)).unwrap();
    for (((zs, gs), os), gzs) in z
        .chunks(b * l)
        .zip(g.chunks(b * il))
        .zip(out.chunks_mut(b * il))
        .zip(gz.chunks_mut(b * l))
    {
        let n = zs.len() / l;
        if chunk.is_some() {
            vae.decoder
                .forward_chunked(zs, n, &mut chunked, os)
                .unwrap();
            vae.decoder
                .vjp_input_chunked(&mut chunked, gs, gzs)
                .unwrap();
        } else {
            vae.decoder.forward(zs, n, &mut plain, os).unwrap();
            vae.decoder.vjp_input(&mut plain, gs, gzs).unwrap();
        }
    }
    (out, gz)
}

/// The lockstep runner decodes a trial in batches whose size changes as
/// other trials end; a trial's numbers must not depend on that. So a
/// sample's output and VJP must be the same bits whatever the batch size
/// (1 included: a single column once took faer's matrix-vector path, and the
/// transposed convolution once switched algorithm by batch size), the thread
/// count and the chunking. Five widths, so that the last block's transposed
/// convolution sees 16-pixel rows (the by-phases path).
#[test]
fn batch_size_never_changes_a_samples_bits() {
    assert_batch_invariant(&Architecture::new(vec![4, 4, 8, 8, 16], 16, 8).unwrap());
}

/// The same at widths whose GEMMs are deeper than faer's depth block (512):
/// the first block's transposed-convolution VJP sums over 64 x 16 = 1024
/// products, in two depth blocks, and at batch 1 its 2x2 output goes
/// through the few-columns path of the GEMM wrapper.
#[test]
fn batch_size_never_changes_a_samples_bits_with_deep_products() {
    assert_batch_invariant(&Architecture::new(vec![8, 16, 32, 64, 128], 16, 8).unwrap());
}

/// At the paper's widths a batch-1 pass on two threads shares every
/// product with a helper thread (smaller decoders stay on one core); its
/// output and VJP must be the same bits as on one thread and as in a batch.
#[test]
fn paper_width_batch_one_on_two_threads_has_the_same_bits() {
    let arch = Architecture::paper();
    let vae = Vae::<f32>::random(&arch, &mut Rng::new(7)).unwrap();
    // the reference decodes all five together: the first block's products
    // then have 20 columns, past the few-column paths (at most 16) that
    // batches of one and two take
    let n = 5;
    let (z, g) = random_inputs(&arch, n, 13);
    let (o_ref, g_ref) = decode_in_batches(&vae, &z, &g, n, Par::Seq, None);
    for (b, par, chunk) in [
        (1, Par::Seq, None),
        (1, Par::rayon(2), None),
        // the agent's chunked workspaces (fused norms and 1x1 convs)
        (2, Par::rayon(2), Some(1)),
        (1, Par::Seq, Some(1)),
    ] {
        // twice: the second pass finds the helper thread running
        for pass in 0..2 {
            let (o, gz) = decode_in_batches(&vae, &z, &g, b, par, chunk);
            let what = format!("batch {b}, {par:?}, chunks {chunk:?}, pass {pass}");
            assert_eq!(differing_bits(&o, &o_ref), 0, "output bits differ, {what}");
            assert_eq!(differing_bits(&gz, &g_ref), 0, "VJP bits differ, {what}");
        }
    }
    // and a warm two-thread workspace allocates nothing per batch-1 pass
    let mut ws = DecoderWorkspace::new(Par::rayon(2));
    let (mut out, mut gz) = (vec![0.0f32; arch.image_len()], vec![0.0f32; arch.latent]);
    let (z1, g1) = (&z[..arch.latent], &g[..arch.image_len()]);
    vae.decoder.forward(z1, 1, &mut ws, &mut out).unwrap();
    vae.decoder.vjp_input(&mut ws, g1, &mut gz).unwrap();
    let before = allocs();
    for _ in 0..3 {
        vae.decoder.forward(z1, 1, &mut ws, &mut out).unwrap();
        vae.decoder.vjp_input(&mut ws, g1, &mut gz).unwrap();
    }
    assert_eq!(
        allocs() - before,
        0,
        "a warm batch-1 pass on two threads allocated"
    );
}

/// Workspaces that only serve input VJPs (the agent's) run each norm of
/// the upscaling blocks fused with the 1x1 convolutions it feeds, by pixel
/// blocks of whole samples (here three blocks per norm of the last block);
/// outputs and VJPs must be the bits of the unfused passes, on one and two
/// threads, and parameter gradients after such a forward are refused.
#[test]
fn input_vjp_only_workspaces_have_the_same_bits_and_refuse_param_grads() {
    let arch = Architecture::new(vec![4, 4, 8, 8, 16], 16, 8).unwrap();
    let vae = Vae::<f32>::random(&arch, &mut Rng::new(21)).unwrap();
    let n = 9;
    let (z, g) = random_inputs(&arch, n, 23);
    let (il, l) = (arch.image_len(), arch.latent);
    let run = |par: Par, vjp_only: bool| {
        let mut ws = DecoderWorkspace::new(par);
        ws.set_input_vjp_only(vjp_only);
        let (mut out, mut gz) = (vec![0.0f32; n * il], vec![0.0f32; n * l]);
        // twice: the second pass reuses the warm workspace
        for _ in 0..2 {
            vae.decoder.forward(&z, n, &mut ws, &mut out).unwrap();
            vae.decoder.vjp_input(&mut ws, &g, &mut gz).unwrap();
        }
        (out, gz, ws)
    };
    let (o_ref, g_ref, _) = run(Par::Seq, false);
    for par in [Par::Seq, Par::rayon(2)] {
        let (o, gz, mut ws) = run(par, true);
        assert_eq!(differing_bits(&o, &o_ref), 0, "output bits differ, {par:?}");
        assert_eq!(differing_bits(&gz, &g_ref), 0, "VJP bits differ, {par:?}");
        let mut grads = Vae::<f32>::zeros(&arch).unwrap();
        match vae.decoder.backward(&mut ws, &g, None, &mut grads.decoder) {
            Err(Error::Workspace(msg)) => assert!(msg.contains("input"), "{msg}"),
            other => panic!("parameter gradients after a VJP-only forward: {other:?}"),
        }
    }
}

fn assert_batch_invariant(arch: &Architecture) {
    let vae = Vae::<f32>::random(arch, &mut Rng::new(5)).unwrap();
    let n = 9;
    let (z, g) = random_inputs(arch, n, 11);
    let (o_ref, g_ref) = decode_in_batches(&vae, &z, &g, n, Par::Seq, None);
    let runs = [
        (1, Par::Seq, None),
        (2, Par::Seq, None),
        (4, Par::rayon(2), None),
        (1, Par::rayon(2), None),
        (n, Par::rayon(2), None),
        (n, Par::rayon(2), Some(2)),
        (n, Par::rayon(2), Some(4)),
        (n, Par::Seq, Some(3)),
        (5, Par::rayon(2), Some(32)),
        (1, Par::rayon(2), Some(1)),
    ];
    for (b, par, chunk) in runs {
        let (o, gz) = decode_in_batches(&vae, &z, &g, b, par, chunk);
        let what = format!("batches of {b}, {par:?}, chunks {chunk:?}");
        assert_eq!(differing_bits(&o, &o_ref), 0, "output bits differ, {what}");
        assert_eq!(differing_bits(&gz, &g_ref), 0, "VJP bits differ, {what}");
    }
}

#[test]
fn chunked_workspace_errors() {
    let (vae, arch) = setup();
    assert!(matches!(
        ChunkedDecoderWorkspace::<f32>::new(Par::Seq, 0),
        Err(Error::Config(_))
    ));
    let mut ws = ChunkedDecoderWorkspace::new(Par::rayon(2), 2).unwrap();
    let mut gz = vec![0.0f32; 3 * arch.latent];
    let g = vec![0.0f32; 3 * arch.image_len()];
    // VJP before any forward
    assert!(vae.decoder.vjp_input_chunked(&mut ws, &g, &mut gz).is_err());
    let z = vec![0.0f32; 3 * arch.latent];
    let mut out = vec![0.0f32; 3 * arch.image_len()];
    assert!(vae
        .decoder
        .forward_chunked(&z, 0, &mut ws, &mut out)
        .is_err());
    assert!(vae
        .decoder
        .forward_chunked(&z[1..], 3, &mut ws, &mut out)
        .is_err());
    assert!(vae
        .decoder
        .forward_chunked(&z, 3, &mut ws, &mut out[1..])
        .is_err());
    vae.decoder
        .forward_chunked(&z, 3, &mut ws, &mut out)
        .unwrap();
    assert_eq!(ws.batch(), 3);
    assert!(vae
        .decoder
        .vjp_input_chunked(&mut ws, &g[1..], &mut gz)
        .is_err());
    assert!(vae
        .decoder
        .vjp_input_chunked(&mut ws, &g, &mut gz[1..])
        .is_err());
    vae.decoder.vjp_input_chunked(&mut ws, &g, &mut gz).unwrap();
}

/// The layers keep a transposed copy of their weights for the products by
/// `W^T` and packed panels for the few-column products (made on first
/// use). Changing the weights through `tensors_mut` after a decoder has run
/// must drop those copies: the changed decoder must then give exactly what
/// a decoder built with the new weights gives, in every path that reads a
/// copy (the transposed convolutions' forward of the small blocks, the
/// input VJPs; one sample at a time, at widths whose first blocks take the
/// panels) and through a clone made while the copies existed.
#[test]
fn changed_weights_are_used_after_a_run() {
    for (widths, batch) in [(vec![4, 8, 16, 16], 3), (vec![8, 16, 32, 64, 128], 1)] {
        changed_weights_are_used(&Architecture::new(widths, 8, 4).unwrap(), batch);
    }
}

fn changed_weights_are_used(arch: &Architecture, batch: usize) {
    let mut used = Vae::<f32>::random(arch, &mut Rng::new(1)).unwrap();
    let target = Vae::<f32>::random(arch, &mut Rng::new(2)).unwrap();
    let n = 3;
    let (z, g) = random_inputs(arch, n, 4);
    let (o_before, g_before) = decode_in_batches(&used, &z, &g, batch, Par::Seq, None);
    let mut cloned = used.clone();
    let (o_want, g_want) = decode_in_batches(&target, &z, &g, batch, Par::Seq, None);
    assert!(differing_bits(&o_before, &o_want) > 0 && differing_bits(&g_before, &g_want) > 0);
    for vae in [&mut used, &mut cloned] {
        let new = target.decoder.tensors();
        for (t, src) in vae.decoder.tensors_mut().into_iter().zip(new) {
            assert_eq!(t.name, src.name);
            t.data.copy_from_slice(src.data);
        }
        let (o, gz) = decode_in_batches(vae, &z, &g, batch, Par::Seq, None);
        assert_eq!(
            differing_bits(&o, &o_want),
            0,
            "stale weights in the forward, batches of {batch}"
        );
        assert_eq!(
            differing_bits(&gz, &g_want),
            0,
            "stale weights in the VJP, batches of {batch}"
        );
    }
}
