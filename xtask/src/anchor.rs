//! `anchor-encoder`: a student's encoder made to read the empty scene as
//! its teacher's does.
//!
//! The agent reads its encoder once per trial, on the empty scene every
//! trial starts with (MODEL.md section 8), and that reading is its first
//! belief. A distilled student draws what its teacher draws, but its own
//! encoder may put that one image elsewhere, and a first presence on the
//! other side of rest changes the reach task (docs/training.md, "The
//! eighth-width model"). The anchor shifts the student's posterior mean by
//! the difference; nothing else in the network changes.

use aif_agent::{LatentEncoder, NeuralEncoder};
use aif_decoder::{Encoder, Par, Vae};
use aif_scene::{Orientation, Scene};
use std::path::{Path, PathBuf};

/// Options of `cargo xtask anchor-encoder`.
#[derive(Debug, clap::Args)]
pub struct AnchorArgs {
    /// Weights whose encoder's reading of the empty scene is the anchor
    #[arg(long, value_name = "FILE", default_value = "weights/vae-paper.bin")]
    pub teacher: PathBuf,
    /// Weights whose encoder is shifted (its decoder is kept as it is)
    #[arg(long, value_name = "FILE", default_value = "weights/vae-eighth.bin")]
    pub student: PathBuf,
    /// Weights file written (may be --student itself)
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
}

/// The posterior mean of `encoder` for one image, read as the agent reads
/// its first belief.
fn read(encoder: &Encoder<f32>, image: &[f32]) -> Result<Vec<f32>, String> {
    let mut reader = NeuralEncoder::new(encoder.clone(), Par::Seq);
    let mut mu = vec![0.0; reader.latent_dim()];
    reader
        .encode_mean(image, 1, &mut mu)
        .map_err(|e| e.to_string())?;
    Ok(mu)
}

fn load(path: &Path, role: &str) -> Result<(Vae<f32>, aif_decoder::weights::Metadata), String> {
    Vae::<f32>::load(path).map_err(|e| format!("{role} {}: {e}", path.display()))
}

fn show(v: impl IntoIterator<Item = f64>) -> String {
    let parts: Vec<String> = v.into_iter().map(|x| format!("{x:+.4}")).collect();
    format!("({})", parts.join(", "))
}

fn widen(v: &[f32]) -> impl Iterator<Item = f64> + '_ {
    v.iter().map(|&x| f64::from(x))
}

/// `cargo xtask anchor-encoder`; `given` is its options as typed, recorded
/// in the weights' metadata.
pub fn anchor(args: &AnchorArgs, given: &[String]) -> Result<(), String> {
    let (teacher, _) = load(&args.teacher, "teacher")?;
    let (mut student, student_meta) = load(&args.student, "student")?;
    let scene = Scene::paper();
    let image = scene
        .render_image(Orientation::default())
        .map_err(|e| e.to_string())?;
    for (role, vae) in [("teacher", &teacher), ("student", &student)] {
        if vae.arch.image_len() != image.len() {
            return Err(format!(
                "the {role}'s encoder reads {} values per image; the scene's images have {}",
                vae.arch.image_len(),
                image.len()
            ));
        }
    }
    if teacher.arch.latent != student.arch.latent {
        return Err(format!(
            "teacher and student latents differ ({} and {})",
            teacher.arch.latent, student.arch.latent
        ));
    }
    let target = read(&teacher.encoder, &image)?;
    let before = read(&student.encoder, &image)?;
    let shift: Vec<f64> = widen(&target)
        .zip(widen(&before))
        .map(|(t, b)| t - b)
        .collect();
    student
        .shift_encoder_mean(&shift)
        .map_err(|e| e.to_string())?;
    let after = read(&student.encoder, &image)?;
    println!("empty scene, posterior mean (z0 .. z{}):", target.len() - 1);
    println!("  teacher {}", show(widen(&target)));
    println!("  student {} before", show(widen(&before)));
    println!("  student {} after", show(widen(&after)));
    let worst = target
        .iter()
        .zip(&after)
        .map(|(t, a)| (t - a).abs())
        .fold(0.0f32, f32::max);
    println!("largest difference after: {worst:.2e}");
    let mut meta = student_meta.clone();
    meta.insert(
        "command".into(),
        format!("cargo xtask anchor-encoder {}", given.join(" ")),
    );
    meta.insert(
        "initialised_from".into(),
        args.student.display().to_string(),
    );
    if let Some(c) = student_meta.get("command") {
        meta.insert("initialised_from_command".into(), c.clone());
    }
    meta.insert(
        "encoder_anchor".into(),
        format!(
            "mean shifted by {} to read the empty scene as {} does",
            show(shift.iter().copied()),
            args.teacher.display()
        ),
    );
    student
        .save(&args.out, &meta)
        .map_err(|e| format!("{}: {e}", args.out.display()))?;
    eprintln!("wrote {}", args.out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use aif_decoder::rng::Rng;
    use aif_decoder::weights::Metadata;
    use aif_decoder::Architecture;

    fn save(dir: &Path, name: &str, widths: Vec<usize>, latent: usize, seed: u64) -> PathBuf {
        let arch = Architecture::new(widths, 8, latent).unwrap();
        let vae = Vae::<f32>::random(&arch, &mut Rng::new(seed)).unwrap();
        let path = dir.join(name);
        vae.save(&path, &Metadata::new()).unwrap();
        path
    }

    #[test]
    fn the_anchored_student_reads_the_empty_scene_as_the_teacher() {
        let dir = std::env::temp_dir().join(format!("aif-anchor-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let teacher = save(&dir, "teacher.bin", vec![4, 8, 8, 8, 8], 8, 1);
        let student = save(&dir, "student.bin", vec![2, 4, 4, 4, 4], 8, 2);
        let out = dir.join("anchored.bin");
        let args = AnchorArgs {
            teacher: teacher.clone(),
            student: student.clone(),
            out: out.clone(),
        };
        anchor(&args, &["--out".into(), "anchored.bin".into()]).unwrap();
        let image = Scene::paper().render_image(Orientation::default()).unwrap();
        let (t, _) = load(&teacher, "teacher").unwrap();
        let (s, _) = load(&student, "student").unwrap();
        let (a, meta) = load(&out, "anchored").unwrap();
        let (want, before, got) = (
            read(&t.encoder, &image).unwrap(),
            read(&s.encoder, &image).unwrap(),
            read(&a.encoder, &image).unwrap(),
        );
        // random networks read the image differently, so the anchor moves them
        assert!(want.iter().zip(&before).any(|(w, b)| (w - b).abs() > 1e-3));
        // f32 rounding of one bias add on outputs of order 1
        for (w, g) in want.iter().zip(&got) {
            assert!((w - g).abs() <= 1e-5, "{want:?} vs {got:?}");
        }
        assert_eq!(a.decoder, s.decoder, "the decoder is kept");
        assert!(meta
            .get("encoder_anchor")
            .is_some_and(|m| m.contains("teacher.bin")));
        // another latent size is refused, and nothing is written
        let other = save(&dir, "other.bin", vec![2, 4, 4, 4, 4], 6, 3);
        let refused = dir.join("refused.bin");
        let err = anchor(
            &AnchorArgs {
                teacher,
                student: other,
                out: refused.clone(),
            },
            &[],
        )
        .unwrap_err();
        assert!(err.contains("latents differ"), "{err}");
        assert!(!refused.exists());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
