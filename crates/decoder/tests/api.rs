//! API behaviour: errors instead of panics, workspace reuse, agreement of
//! sequential and parallel runs, and no heap allocation per call once a
//! workspace is warm (checked with a counting global allocator).

use aif_decoder::rng::Rng;
use aif_decoder::{Architecture, DecoderWorkspace, EncoderWorkspace, Error, Par, Vae};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;
thread_local! {
    static ALLOCS: Cell<usize> = const { Cell::new(0) };
}
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCS.with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        ALLOCS.with(|c| c.set(c.get() + 1));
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
        let mut ws = DecoderWorkspace::new(Par::Seq);
        vae.decoder.forward(&z, batch, &mut ws, &mut out).unwrap();
        vae.decoder.vjp_input(&mut ws, &g, &mut gz).unwrap();
        let before = allocs();
        for _ in 0..3 {
            vae.decoder.forward(&z, batch, &mut ws, &mut out).unwrap();
            vae.decoder.vjp_input(&mut ws, &g, &mut gz).unwrap();
        }
        assert_eq!(
            allocs() - before,
            0,
            "decoder allocated after warm-up (batch {batch})"
        );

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
    let mut rng = Rng::new(9);
    let n = 6;
    let z: Vec<f32> = (0..n * arch.latent).map(|_| rng.normal() as f32).collect();
    let g: Vec<f32> = (0..n * arch.image_len())
        .map(|_| rng.normal() as f32)
        .collect();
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
