//! Training: determinism for a seed, exact checkpoint/resume, loss decrease.

use aif_decoder::rng::Rng;
use aif_decoder::train::{InMemoryData, TrainConfig, Trainer};
use aif_decoder::weights::Metadata;
use aif_decoder::{Architecture, Par};

/// Images of a bright disk on grey at the labelled (x, y) in [-1, 1].
fn data(n: usize, arch: &Architecture, seed: u64) -> InMemoryData {
    let s = arch.image_size();
    let mut rng = Rng::new(seed);
    let (mut images, mut labels) = (vec![], vec![]);
    for _ in 0..n {
        let (x, y) = (rng.uniform_range(-0.8, 0.8), rng.uniform_range(-0.8, 0.8));
        let (cx, cy) = ((x + 1.0) / 2.0 * s as f64, (y + 1.0) / 2.0 * s as f64);
        for c in 0..3 {
            for r in 0..s {
                for col in 0..s {
                    let d2 = (col as f64 + 0.5 - cx).powi(2) + (r as f64 + 0.5 - cy).powi(2);
                    let on = d2 <= (s as f64 / 6.0).powi(2);
                    images.push(if on { [1.0, 0.0, 0.0][c] } else { 0.8 });
                }
            }
        }
        labels.push(x as f32);
        labels.push(y as f32);
        labels.extend(std::iter::repeat_n(0.0f32, arch.latent - 2));
    }
    InMemoryData {
        images,
        labels,
        image_len: arch.image_len(),
        latent: arch.latent,
    }
}

fn config(arch: &Architecture) -> TrainConfig {
    let mut c = TrainConfig::recommended(arch.latent);
    c.batch_size = 16;
    c.warmup_steps = 5;
    c.blur_sigma_px = 2.0;
    c.blur_anneal_steps = 6;
    c.kl_warmup_steps = 4;
    c.grad_clip_norm = Some(50.0);
    c.seed = 11;
    c
}

fn arch() -> Architecture {
    Architecture::new(vec![4, 8, 8], 8, 3).unwrap()
}

#[test]
fn deterministic_and_resumable() {
    let a = arch();
    let mut d = data(40, &a, 5);
    let mut t1 = Trainer::new(&a, config(&a), Par::Seq).unwrap();
    let s1 = t1.train(&mut d, 3).unwrap();
    let mut t2 = Trainer::new(&a, config(&a), Par::Seq).unwrap();
    let s2 = t2.train(&mut d, 3).unwrap();
    assert_eq!(s1, s2);
    assert_eq!(t1.vae, t2.vae);

    // 1 epoch, checkpoint, restore, 2 more epochs == 3 epochs straight
    let mut t3 = Trainer::new(&a, config(&a), Par::Seq).unwrap();
    let first = t3.train(&mut d, 1).unwrap();
    let ck = t3.checkpoint_bytes(&Metadata::new()).unwrap();
    drop(t3);
    let (mut t4, meta) = Trainer::from_checkpoint_bytes(&ck, Par::Seq).unwrap();
    assert_eq!(meta.get("seed").map(String::as_str), Some("11"));
    assert_eq!(meta.get("images_seen").map(String::as_str), Some("40"));
    let rest = t4.train(&mut d, 2).unwrap();
    assert_eq!(first[0], s1[0]);
    assert_eq!(rest, s1[1..].to_vec());
    assert_eq!(t4.vae, t1.vae);
    assert_eq!(t4.adam_m, t1.adam_m);
    assert_eq!(t4.state, t1.state);

    // a damaged checkpoint is an error
    assert!(Trainer::from_checkpoint_bytes(&ck[..ck.len() - 3], Par::Seq).is_err());
    let mut bad = ck.clone();
    let k = bad.len() / 2;
    bad[k] ^= 0x40;
    assert!(Trainer::from_checkpoint_bytes(&bad, Par::Seq).is_err());
    // ... and from a file, the error names the file
    let path = std::env::temp_dir().join(format!("aif-damaged-{}.ckpt", std::process::id()));
    std::fs::write(&path, &bad).unwrap();
    let e = match Trainer::load_checkpoint(&path, Par::Seq) {
        Ok(_) => panic!("a damaged checkpoint loaded"),
        Err(e) => e.to_string(),
    };
    let _ = std::fs::remove_file(&path);
    assert!(e.contains(&path.display().to_string()), "{e}");
}

#[test]
fn loss_decreases() {
    let a = arch();
    let mut d = data(64, &a, 6);
    let mut c = config(&a);
    c.lr = 3e-3;
    let mut t = Trainer::new(&a, c, Par::Seq).unwrap();
    let stats = t.train(&mut d, 12).unwrap();
    let (first, last) = (stats[0].mean.loss, stats[stats.len() - 1].mean.loss);
    println!(
        "loss per epoch: {:?}",
        stats.iter().map(|s| s.mean.loss).collect::<Vec<_>>()
    );
    assert!(last < 0.7 * first, "loss {first} -> {last}");
}

#[test]
fn bad_batches_are_errors() {
    let a = arch();
    let mut t = Trainer::new(&a, config(&a), Par::Seq).unwrap();
    assert!(t.step(&[0.0; 10], &[0.0; 3]).is_err());
    let mut c = config(&a);
    c.prior_std = vec![1.0; 2];
    assert!(Trainer::new(&a, c, Par::Seq).is_err());
}

#[test]
fn a_frozen_decoder_stays_bit_identical_while_the_encoder_learns() {
    let a = arch();
    let mut d = data(40, &a, 6);
    let mut base = Trainer::new(&a, config(&a), Par::Seq).unwrap();
    base.train(&mut d, 1).unwrap();
    let mut c = config(&a);
    c.freeze_decoder = true;
    let mut tuned = Trainer::from_vae(base.vae.clone(), c, Par::Seq).unwrap();
    tuned.train(&mut d, 2).unwrap();
    assert_eq!(
        tuned.vae.decoder, base.vae.decoder,
        "the frozen decoder moved"
    );
    assert_ne!(
        tuned.vae.encoder, base.vae.encoder,
        "the encoder did not learn"
    );
    // No Adam moments either: the decoder took no step at all.
    assert!(tuned
        .adam_m
        .decoder
        .tensors()
        .iter()
        .all(|t| t.data.iter().all(|&v| v == 0.0)));
}

#[test]
fn the_learning_rate_warms_up_then_decays_linearly_to_its_final_factor() {
    let mut c = TrainConfig::reference(3);
    c.lr = 1e-3;
    c.warmup_steps = 10;
    c.warmup_start_factor = 0.1;
    c.lr_decay_end_step = 110;
    c.lr_final_factor = 0.01;
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-15;
    assert!(close(c.lr_at(0), 1e-4));
    assert!(close(c.lr_at(10), 1e-3));
    assert!(close(c.lr_at(60), 1e-3 * (1.0 + (0.01 - 1.0) * 0.5)));
    assert!(close(c.lr_at(110), 1e-5));
    assert!(close(c.lr_at(10_000), 1e-5));
    // Without a decay end beyond the warm-up the rate stays constant.
    c.lr_decay_end_step = 0;
    assert!(close(c.lr_at(500), 1e-3));
    c.lr_final_factor = 1.5;
    assert!(c.validate(&arch_for_latent(3)).is_err());
}

fn arch_for_latent(latent: usize) -> Architecture {
    Architecture::new(vec![4, 8, 8], 8, latent).unwrap()
}
