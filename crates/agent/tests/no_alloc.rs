//! The per-step path allocates nothing after warm-up (stand-in decoder and
//! a small neural decoder run in whole-network chunks; sequential and
//! parallel), counted by a global allocator on the threads
//! that step the agent (the rayon pool's workers). Allocations elsewhere
//! (the test harness's own threads: seen, 2-6 in a window, when the machine
//! was loaded) are not the agent's and are not counted.
//!
//! The parallel case steps from inside the rayon pool: called from outside,
//! rayon's job injector allocates a queue block about every 60 parallel
//! regions (rayon internals, independent of the batch size).

use aif_agent::{
    ActionMode, Agent, AgentConfig, CentroidEncoder, LatentDecoder, NeuralDecoder, Par, SenseFrame,
    SoftSphereDecoder,
};
use aif_decoder::rng::Rng;
use aif_decoder::{Architecture, Vae};
use aif_filtering::Convention;
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

struct Counting;
static COUNT: AtomicUsize = AtomicUsize::new(0);
static ON: AtomicBool = AtomicBool::new(false);

thread_local! {
    /// Set on the threads whose allocations count (the pool's workers).
    static COUNTED: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

fn counted_here() -> bool {
    ON.load(Ordering::Relaxed) && COUNTED.with(|c| c.get())
}

// SAFETY: every method forwards its arguments unchanged to `System`, which
// upholds the `GlobalAlloc` contract; the counting touches only an atomic and
// a const-initialised thread-local, and never allocates.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if counted_here() {
            COUNT.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: our caller upholds `alloc`'s contract (non-zero-size
        // `layout`), and we pass `layout` to `System` unchanged.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from this allocator, i.e. from `System` (every
        // allocation is forwarded there), with this same `layout`.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if counted_here() {
            COUNT.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: `ptr` was allocated by `System` (all allocations are
        // forwarded there) with `layout`; the caller's `new_size` is valid.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

/// Grey image with a red disk at pixel (cx, cy).
fn image(cx: f64, cy: f64) -> Vec<f32> {
    let mut img = vec![0.5f32; 3072];
    for row in 0..32 {
        for col in 0..32 {
            let d = ((col as f64 + 0.5 - cx).powi(2) + (row as f64 + 0.5 - cy).powi(2)).sqrt();
            if d < 3.0 {
                let c = row * 32 + col;
                img[c] = 1.0;
                img[1024 + c] = 0.1;
                img[2048 + c] = 0.1;
            }
        }
    }
    img
}

#[test]
fn steps_allocate_nothing_after_warm_up() {
    let images: Vec<Vec<f32>> = (0..8).map(|k| image(6.0 + 3.0 * k as f64, 12.0)).collect();
    let frames: Vec<SenseFrame<'_>> = images
        .iter()
        .map(|img| SenseFrame {
            image: img,
            camera_deg: [0.0; 2],
            cue: [0.0; 3],
        })
        .collect();
    let modes: Vec<ActionMode> = (0..8)
        .map(|k| [ActionMode::None, ActionMode::BottomUp, ActionMode::TopDown][k % 3])
        .collect();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    // Every worker counts (the agent's parallel work runs there, and the
    // sequential steps run inside `install`, on a worker too).
    pool.broadcast(|_| COUNTED.with(|c| c.set(true)));
    let arch = Architecture::new(vec![4, 4, 8, 8, 16], 16, 8).unwrap();
    let vae = Vae::<f32>::random(&arch, &mut Rng::new(4)).unwrap();
    for (convention, neural) in [
        (Convention::Reference, false),
        (Convention::Exact, false),
        (Convention::Reference, true),
    ] {
        for par in [
            Par::Seq,
            Par::Rayon(std::num::NonZeroUsize::new(2).unwrap()),
        ] {
            let config = AgentConfig {
                convention,
                ..AgentConfig::default()
            };
            let decoder: Box<dyn LatentDecoder> = if neural {
                // chunks of 3: 8 agents make several chunks, shared out
                // between the pool's threads in the parallel case
                let dec_par = match par {
                    Par::Seq => aif_decoder::Par::Seq,
                    Par::Rayon(n) => aif_decoder::Par::Rayon(n),
                };
                Box::new(NeuralDecoder::with_chunk(vae.decoder.clone(), dec_par, 3).unwrap())
            } else {
                Box::new(SoftSphereDecoder::new(0.2, 4.0))
            };
            let mut agent = Agent::new(config, decoder, Box::new(CentroidEncoder))
                .unwrap()
                .with_par(par);
            let n = pool.install(|| {
                agent.init(&frames).unwrap();
                // Warm-up: until a few steps run without allocating, at most
                // 10 rounds. The scratch buffers are per thread, and which
                // thread takes which chunk depends on the machine's load, so
                // a thread may meet a chunk's size for the first time after
                // any fixed number of steps. A per-step allocation would
                // never reach a quiet round, so the check below still fails.
                for _ in 0..10 {
                    COUNT.store(0, Ordering::Relaxed);
                    ON.store(true, Ordering::Relaxed);
                    for _ in 0..3 {
                        agent.step(&frames, &modes).unwrap();
                    }
                    ON.store(false, Ordering::Relaxed);
                    if COUNT.load(Ordering::Relaxed) == 0 {
                        break;
                    }
                }
                COUNT.store(0, Ordering::Relaxed);
                ON.store(true, Ordering::Relaxed);
                for _ in 0..20 {
                    agent.step(&frames, &modes).unwrap();
                }
                ON.store(false, Ordering::Relaxed);
                COUNT.load(Ordering::Relaxed)
            });
            assert_eq!(
                n, 0,
                "{convention}, {par:?}, neural decoder {neural}: {n} allocations in 20 steps"
            );
        }
    }
}
