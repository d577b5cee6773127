//! `Vae::rescale_latent`: the rescaled decoder at `z` draws what the original
//! draws at `gain z + offset`, and the rescaled encoder's posterior is the
//! original's mapped back; `Vae::shift_encoder_mean` moves the encoder's
//! posterior mean and nothing else.
use aif_decoder::rng::Rng;
use aif_decoder::{Architecture, DecoderWorkspace, EncoderWorkspace, Par, Vae};
use proptest::prelude::*;

fn decode(vae: &Vae<f64>, z: &[f64], n: usize) -> Vec<f64> {
    let mut ws = DecoderWorkspace::new(Par::Seq);
    let mut out = vec![0.0; n * vae.arch.image_len()];
    vae.decoder.forward(z, n, &mut ws, &mut out).unwrap();
    out
}

fn encode(vae: &Vae<f64>, image: &[f64], n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut ws = EncoderWorkspace::new(Par::Seq);
    let l = vae.arch.latent;
    let (mut mu, mut ls) = (vec![0.0; n * l], vec![0.0; n * l]);
    vae.encoder
        .forward(image, n, &mut ws, &mut mu, &mut ls)
        .unwrap();
    (mu, ls)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]
    /// In f64 the two sides differ only by rounding: 1e-9 relative to the
    /// outputs' scale (about 1) is some 1e6 ulps of slack for the few
    /// hundred products of each output, and orders of magnitude below any
    /// real mismatch (a wrong gain or offset moves outputs by 1e-3 or more).
    #[test]
    fn rescaled_networks_equal_the_originals_on_the_mapped_latent(
        index in 0usize..4,
        gain in 0.2f64..4.0,
        offset in -2.0f64..2.0,
        seed in 0u64..1000,
    ) {
        let arch = Architecture::new(vec![4, 8], 8, 4).unwrap();
        let vae = Vae::<f32>::random(&arch, &mut Rng::new(seed)).unwrap().cast::<f64>().unwrap();
        let mut rescaled = vae.clone();
        rescaled.rescale_latent(index, gain, offset).unwrap();
        let mut rng = Rng::new(seed + 1);
        let n = 3;
        let z: Vec<f64> = (0..n * arch.latent).map(|_| rng.normal()).collect();
        let mut mapped = z.clone();
        for s in 0..n {
            mapped[s * arch.latent + index] = gain * z[s * arch.latent + index] + offset;
        }
        let a = decode(&rescaled, &z, n);
        let b = decode(&vae, &mapped, n);
        for (x, y) in a.iter().zip(&b) {
            prop_assert!((x - y).abs() <= 1e-9 * (1.0 + y.abs()), "{x} vs {y}");
        }
        let image: Vec<f64> = (0..n * arch.image_len()).map(|_| rng.uniform()).collect();
        let (mu0, ls0) = encode(&vae, &image, n);
        let (mu1, ls1) = encode(&rescaled, &image, n);
        for s in 0..n {
            for j in 0..arch.latent {
                let k = s * arch.latent + j;
                let (m, l) = if j == index {
                    ((mu0[k] - offset) / gain, ls0[k] - gain.ln())
                } else {
                    (mu0[k], ls0[k])
                };
                prop_assert!((mu1[k] - m).abs() <= 1e-9 * (1.0 + m.abs()), "mean {j}: {} vs {m}", mu1[k]);
                prop_assert!((ls1[k] - l).abs() <= 1e-9 * (1.0 + l.abs()), "log std {j}: {} vs {l}", ls1[k]);
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]
    /// The same rounding slack as above: the shift enters one bias add.
    #[test]
    fn a_shifted_encoder_mean_moves_the_mean_alone(
        shift in proptest::collection::vec(-0.5f64..0.5, 4),
        seed in 0u64..1000,
    ) {
        let arch = Architecture::new(vec![4, 8], 8, 4).unwrap();
        let vae = Vae::<f32>::random(&arch, &mut Rng::new(seed)).unwrap().cast::<f64>().unwrap();
        let mut shifted = vae.clone();
        shifted.shift_encoder_mean(&shift).unwrap();
        let mut rng = Rng::new(seed + 1);
        let n = 3;
        let image: Vec<f64> = (0..n * arch.image_len()).map(|_| rng.uniform()).collect();
        let (mu0, ls0) = encode(&vae, &image, n);
        let (mu1, ls1) = encode(&shifted, &image, n);
        for s in 0..n {
            for j in 0..arch.latent {
                let k = s * arch.latent + j;
                let m = mu0[k] + shift[j];
                prop_assert!((mu1[k] - m).abs() <= 1e-9 * (1.0 + m.abs()), "mean {j}: {} vs {m}", mu1[k]);
                prop_assert!((ls1[k] - ls0[k]).abs() <= 1e-12, "log std {j}: {} vs {}", ls1[k], ls0[k]);
            }
        }
        let z: Vec<f64> = (0..n * arch.latent).map(|_| rng.normal()).collect();
        prop_assert_eq!(decode(&shifted, &z, n), decode(&vae, &z, n));
    }
}

#[test]
fn bad_encoder_shifts_are_errors() {
    let arch = Architecture::new(vec![4, 8], 8, 4).unwrap();
    let mut vae = Vae::<f32>::random(&arch, &mut Rng::new(1)).unwrap();
    let before = vae.clone();
    for shift in [
        vec![0.0; 3],
        vec![0.0, 0.0, f64::NAN, 0.0],
        vec![0.0, f64::INFINITY, 0.0, 0.0],
    ] {
        let err = vae.shift_encoder_mean(&shift).unwrap_err();
        assert!(err.to_string().contains("encoder mean shift"), "{err}");
    }
    assert_eq!(vae, before, "a refused shift changes nothing");
}

#[test]
fn bad_rescalings_are_errors() {
    let arch = Architecture::new(vec![4, 8], 8, 4).unwrap();
    let mut vae = Vae::<f32>::random(&arch, &mut Rng::new(1)).unwrap();
    for (index, gain, offset) in [
        (4, 1.0, 0.0),
        (0, 0.0, 0.0),
        (0, -1.0, 0.0),
        (0, f64::NAN, 0.0),
        (0, 1.0, f64::INFINITY),
    ] {
        let err = vae.rescale_latent(index, gain, offset).unwrap_err();
        assert!(err.to_string().contains("latent"), "{err}");
    }
}
