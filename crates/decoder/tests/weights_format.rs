//! Weights file round trips and fuzz-style robustness: truncations, byte
//! flips, wrong architectures and hand-made hostile headers must all give
//! errors, never panics.

use aif_decoder::rng::Rng;
use aif_decoder::weights::{encode_container, fnv1a64, Metadata, HEADER_LEN, KIND_WEIGHTS, MAGIC};
use aif_decoder::{Architecture, Error, Vae};

fn small() -> (Vae<f32>, Vec<u8>, Metadata) {
    let arch = Architecture::new(vec![4, 8, 8], 6, 3).unwrap();
    let vae = Vae::<f32>::random(&arch, &mut Rng::new(7)).unwrap();
    let mut meta = Metadata::new();
    meta.insert("seed".into(), "7".into());
    meta.insert("command".into(), "cargo xtask train-vae --tiny".into());
    let bytes = vae.to_weights_bytes(&meta).unwrap();
    (vae, bytes, meta)
}

#[test]
fn round_trip() {
    let (vae, bytes, meta) = small();
    let (back, meta2) = Vae::from_weights_bytes(&bytes).unwrap();
    assert_eq!(back, vae);
    assert_eq!(meta2, meta);
    let (back, _) = Vae::from_weights_bytes_expecting(&bytes, &vae.arch).unwrap();
    assert_eq!(back, vae);
    // and through a file
    let dir = std::env::temp_dir().join(format!("aif-decoder-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("w.bin");
    vae.save(&path, &meta).unwrap();
    assert_eq!(Vae::load(&path).unwrap().0, vae);
    std::fs::remove_dir_all(&dir).ok();
    assert!(matches!(
        Vae::load(&dir.join("missing.bin")),
        Err(Error::Io { .. })
    ));
}

#[test]
fn other_architecture_is_an_error() {
    let (_, bytes, _) = small();
    let r = Vae::from_weights_bytes_expecting(&bytes, &Architecture::paper());
    assert!(
        matches!(r, Err(Error::ArchitectureMismatch { .. })),
        "{r:?}"
    );
}

#[test]
fn truncations_are_errors() {
    let (_, bytes, _) = small();
    let mut rng = Rng::new(1);
    let mut lens: Vec<usize> = (0..HEADER_LEN + 8).collect();
    lens.extend((0..300).map(|_| rng.below(bytes.len())));
    for len in lens {
        assert!(
            Vae::from_weights_bytes(&bytes[..len]).is_err(),
            "truncated to {len} bytes accepted"
        );
    }
    let mut longer = bytes.clone();
    longer.push(0);
    assert!(Vae::from_weights_bytes(&longer).is_err());
}

#[test]
fn byte_flips_are_errors() {
    let (_, bytes, _) = small();
    let mut rng = Rng::new(2);
    for i in 0..600 {
        let mut b = bytes.clone();
        let flips = 1 + (i % 3);
        for _ in 0..flips {
            let pos = if i % 5 == 0 {
                rng.below(HEADER_LEN)
            } else {
                rng.below(b.len())
            };
            b[pos] ^= 1 + rng.below(255) as u8;
        }
        if b == bytes {
            continue;
        }
        assert!(Vae::from_weights_bytes(&b).is_err(), "flip {i} accepted");
    }
}

#[test]
fn hostile_headers_and_payloads_are_errors() {
    let (_, bytes, _) = small();
    // absurd payload length
    let mut b = bytes.clone();
    b[16..24].copy_from_slice(&u64::MAX.to_le_bytes());
    assert!(matches!(Vae::from_weights_bytes(&b), Err(Error::Format(_))));
    // other version / kind / magic
    let mut b = bytes.clone();
    b[8] = 99;
    assert!(matches!(
        Vae::from_weights_bytes(&b),
        Err(Error::Version { .. })
    ));
    let mut b = bytes.clone();
    b[12] = 2;
    assert!(Vae::from_weights_bytes(&b).is_err());
    assert!(Vae::from_weights_bytes(b"").is_err());
    // random payloads with a *valid* checksum must still be rejected cleanly
    let mut rng = Rng::new(3);
    for _ in 0..300 {
        let n = rng.below(200);
        let body: Vec<u8> = (0..n).map(|_| rng.next_u64() as u8).collect();
        let mut f = MAGIC.to_vec();
        f.extend_from_slice(&1u32.to_le_bytes());
        f.extend_from_slice(&KIND_WEIGHTS.to_le_bytes());
        f.extend_from_slice(&(n as u64).to_le_bytes());
        f.extend_from_slice(&fnv1a64(&body).to_le_bytes());
        f.extend_from_slice(&body);
        assert!(Vae::from_weights_bytes(&f).is_err());
    }
    // a correctly encoded payload whose vector length claims far more data
    // than present: bincode encodes lengths as varints; a huge claimed tensor
    // must fail without allocating it.
    #[derive(serde::Serialize)]
    struct Fake {
        architecture: Architecture,
        metadata: Metadata,
        tensors: Vec<(String, Vec<u64>, u64)>,
    }
    let fake = Fake {
        architecture: Architecture::new(vec![4, 8], 2, 1).unwrap(),
        metadata: Metadata::new(),
        tensors: vec![("x".into(), vec![4], u64::MAX / 8)],
    };
    let f = encode_container(KIND_WEIGHTS, &fake).unwrap();
    assert!(Vae::from_weights_bytes(&f).is_err());
    // absurd architecture in an otherwise valid file
    #[derive(serde::Serialize)]
    struct Payload {
        architecture: Architecture,
        metadata: Metadata,
        tensors: Vec<u8>,
    }
    let arch = Architecture {
        widths: vec![1 << 40, 3],
        hidden: 1,
        latent: 1,
        image_channels: 3,
    };
    let f = encode_container(
        KIND_WEIGHTS,
        &Payload {
            architecture: arch,
            metadata: Metadata::new(),
            tensors: vec![],
        },
    )
    .unwrap();
    assert!(matches!(Vae::from_weights_bytes(&f), Err(Error::Config(_))));
}
