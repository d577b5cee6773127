//! `distill-decoder`: a smaller decoder taught to draw what the paper-width
//! decoder draws, over the latents the agent visits (`aif_decoder::distill`).

use crate::progress::{hms, Progress};
use aif_agent::{CalibrationSpec, LatentDecoder, NeuralDecoder, PresenceSplice, RestExcessDecoder};
use aif_decoder::distill::{DecoderTeacher, DistillConfig, DistillEval, Distiller, Teacher};
use aif_decoder::train::{TrainConfig, Trainer};
use aif_decoder::{Par, Vae};
use std::path::{Path, PathBuf};

/// Options of `cargo xtask distill-decoder`.
#[derive(Debug, clap::Args)]
pub struct DistillArgs {
    /// Weights whose decoder is copied
    #[arg(long, value_name = "FILE", default_value = "weights/vae-paper.bin")]
    pub teacher: String,
    /// Teach the calibration picture SIGMA:PGAIN:MID:GAIN:OFFSET[+...]@LOW:HIGH (analytic blobs below presence LOW spliced onto the --teacher decoder above HIGH; docs/training.md) instead of the --teacher decoder alone
    #[arg(long, value_name = "SPEC", value_parser = |s: &str| s.parse::<CalibrationSpec>())]
    pub calibration: Option<CalibrationSpec>,
    /// Weights the student starts from; its encoder is kept as it is
    #[arg(long, value_name = "FILE", default_value = "weights/vae-quarter.bin")]
    pub student: String,
    /// Optimiser steps of the schedule (the learning rate warms up, then falls linearly to 2% at this step)
    #[arg(long, value_name = "N", default_value_t = 3000, value_parser = crate::args::positive_u64())]
    pub steps: u64,
    /// Stop after this step and write the weights (default: --steps); --resume continues
    #[arg(long, value_name = "N", value_parser = crate::args::positive_u64())]
    pub stop_after: Option<u64>,
    /// Latent pairs per step
    #[arg(long, value_name = "N", default_value_t = 128, value_parser = crate::args::positive_usize())]
    pub batch: usize,
    /// Peak learning rate
    #[arg(long, value_name = "X", default_value_t = 5e-4, value_parser = crate::args::positive_f64)]
    pub lr: f64,
    /// Weight of the directional-derivative term (0: outputs only)
    #[arg(
        long,
        value_name = "X",
        default_value_t = 1.0,
        allow_negative_numbers = true
    )]
    pub derivative_weight: f64,
    /// Make the derivative term relative to the teacher's slope, with this floor on its mean squared slope per value (e.g. 1e-7; default: absolute)
    #[arg(long, value_name = "X", allow_negative_numbers = true)]
    pub relative_floor: Option<f64>,
    /// The presence latent's range in the latent box (default -3:2)
    #[arg(long, value_name = "LO:HI", allow_hyphen_values = true, value_parser = presence_range)]
    pub presence_range: Option<(f64, f64)>,
    /// Seed of the latent draws
    #[arg(long, value_name = "S", default_value_t = 0)]
    pub seed: u64,
    /// Weights file written
    #[arg(
        long,
        value_name = "FILE",
        default_value = "weights/vae-quarter-distilled.bin"
    )]
    pub out: PathBuf,
    /// Checkpoint file
    #[arg(
        long,
        value_name = "FILE",
        default_value = "target/distill/student.ckpt"
    )]
    pub checkpoint: PathBuf,
    /// Optimiser steps between checkpoints and evaluations
    #[arg(long, value_name = "N", default_value_t = 250, value_parser = crate::args::positive_u64())]
    pub checkpoint_every: u64,
    /// Directory for losses.csv and eval.json
    #[arg(
        long,
        value_name = "DIR",
        default_value = "docs/training/quarter-distilled"
    )]
    pub report: PathBuf,
    /// Continue from the checkpoint (same teacher and options)
    #[arg(long)]
    pub resume: bool,
}

/// `LO:HI`, two numbers.
fn presence_range(s: &str) -> Result<(f64, f64), String> {
    let bounds: Vec<f64> = s
        .split(':')
        .map(str::parse)
        .collect::<Result<_, _>>()
        .map_err(|e| format!("{e} (expected LO:HI)"))?;
    match bounds[..] {
        [lo, hi] => Ok((lo, hi)),
        _ => Err("expected LO:HI".into()),
    }
}

/// Points and seed of the fixed evaluation set (never drawn in training:
/// training draws come from the trainer's own RNG stream).
const EVAL_POINTS: usize = 256;
const EVAL_SEED: u64 = 0xD157_111E_0000_0001;

fn eval_line(e: &DistillEval) -> String {
    format!(
        "output rms {:.5} (max {:.3}); VJP relative error median {:.3}, p90 {:.3}; cosine median {:.4}",
        e.output_rms, e.output_max, e.vjp_rel_median, e.vjp_rel_p90, e.vjp_cos_median
    )
}

/// The calibration picture as a distillation teacher.
struct CalibrationTeacher {
    spec: CalibrationSpec,
    picture: PresenceSplice<RestExcessDecoder, NeuralDecoder>,
}

impl Teacher for CalibrationTeacher {
    fn latent(&self) -> usize {
        self.picture.latent_dim()
    }
    fn image_len(&self) -> usize {
        self.picture.image_len()
    }
    fn describe(&self) -> String {
        format!("the calibration picture {}", self.spec)
    }
    fn forward(&mut self, z: &[f32], n: usize, out: &mut [f32]) -> aif_decoder::Result<()> {
        self.picture
            .decode(z, n, out)
            .map_err(|e| aif_decoder::Error::Data(e.to_string()))
    }
    fn vjp_input(&mut self, upstream: &[f32], out: &mut [f32]) -> aif_decoder::Result<()> {
        self.picture
            .decode_vjp(upstream, out)
            .map_err(|e| aif_decoder::Error::Data(e.to_string()))
    }
}

/// `cargo xtask distill-decoder`; `given` is the options as typed,
/// recorded in the weights and the report.
pub fn distill(args: &DistillArgs, given: &[String]) -> Result<(), String> {
    let teacher_path = args.teacher.as_str();
    let student_path = args.student.as_str();
    let (steps, batch, lr, lambda, seed, every) = (
        args.steps,
        args.batch,
        args.lr,
        args.derivative_weight,
        args.seed,
        args.checkpoint_every,
    );
    let stop = args.stop_after.unwrap_or(steps);
    if stop > steps {
        return Err(format!("--stop-after {stop} lies beyond --steps {steps}"));
    }
    let (out, ckpt, report) = (&args.out, &args.checkpoint, &args.report);
    crate::args::file_paths(&[("--out", out), ("--checkpoint", ckpt)])?;
    for dir in [ckpt.parent(), out.parent(), Some(report.as_path())]
        .into_iter()
        .flatten()
    {
        std::fs::create_dir_all(dir)
            .map_err(|e| format!("could not create {}: {e}", dir.display()))?;
    }
    let calibration = args.calibration.clone();
    let (teacher, _) =
        Vae::<f32>::load(Path::new(teacher_path)).map_err(|e| format!("--teacher: {e}"))?;
    let (student, student_meta) =
        Vae::<f32>::load(Path::new(student_path)).map_err(|e| format!("--student: {e}"))?;
    let mut box_config = DistillConfig::agent_box(student.arch.latent);
    box_config.derivative_weight = lambda;
    if let Some((lo, hi)) = args.presence_range {
        if box_config.latent_low.len() < 3 {
            return Err("--presence-range needs a latent of at least 3".into());
        }
        box_config.latent_low[2] = lo;
        box_config.latent_high[2] = hi;
        box_config
            .validate(student.arch.latent)
            .map_err(|e| format!("--presence-range {lo}:{hi}: {e}"))?;
    }
    box_config.relative_floor = args.relative_floor;
    // recorded in every checkpoint, so that --resume can refuse other options
    let box_record = serde_json::to_string(&box_config).map_err(|e| e.to_string())?;
    let mut train = TrainConfig::reference(student.arch.latent);
    train.batch_size = batch;
    train.lr = lr;
    train.seed = seed;
    train.warmup_steps = (steps / 20).clamp(1, 200);
    train.lr_decay_end_step = steps;
    train.lr_final_factor = 0.02;
    train.grad_clip_norm = Some(100.0);
    let par = Par::rayon(rayon::current_num_threads());
    let command = format!("cargo xtask distill-decoder {}", given.join(" "));
    let mut meta = aif_decoder::weights::Metadata::new();
    meta.insert("command".into(), command.clone());
    meta.insert("recipe".into(), "distilled".into());
    meta.insert("teacher".into(), teacher_path.into());
    let calibration_record = calibration
        .as_ref()
        .map_or("none".into(), |c| c.to_string());
    meta.insert("calibration".into(), calibration_record.clone());
    meta.insert("distill_config".into(), box_record.clone());
    meta.insert("initialised_from".into(), student_path.into());
    if let Some(c) = student_meta.get("command") {
        meta.insert("initialised_from_command".into(), c.clone());
    }
    if let Some(a) = student_meta.get("arch") {
        meta.insert("arch".into(), a.clone());
    }
    let teacher: Box<dyn Teacher> = match &calibration {
        None => Box::new(DecoderTeacher::new(teacher.decoder, par)),
        Some(spec) => Box::new(CalibrationTeacher {
            spec: spec.clone(),
            picture: spec
                .splice(NeuralDecoder::new(teacher.decoder, par))
                .map_err(|e| format!("--calibration: {e}"))?,
        }),
    };
    let mut distiller = if args.resume {
        let (t, ckpt_meta) = Trainer::load_checkpoint(ckpt, par)
            .map_err(|e| format!("could not resume from {}: {e}", ckpt.display()))?;
        for (key, given) in [
            ("teacher", teacher_path),
            ("calibration", &calibration_record),
            ("distill_config", &box_record),
        ] {
            if let Some(was) = ckpt_meta.get(key).filter(|was| was.as_str() != given) {
                return Err(format!(
                    "checkpoint {} was made with {key} {was}, not {given}",
                    ckpt.display()
                ));
            }
        }
        if t.vae.arch != student.arch {
            return Err(format!(
                "checkpoint {} holds another architecture ({}) than --student ({})",
                ckpt.display(),
                t.vae.arch,
                student.arch
            ));
        }
        if t.config.lr_decay_end_step != steps {
            return Err(format!(
                "checkpoint {} belongs to a schedule of {} steps, not --steps {steps}",
                ckpt.display(),
                t.config.lr_decay_end_step
            ));
        }
        eprintln!("resuming at step {} of {steps}", t.state.step);
        Distiller::from_trainer(t, teacher, box_config)
    } else {
        Distiller::new(student, teacher, train, box_config, par)
    }
    .map_err(|e| e.to_string())?;
    let record = serde_json::json!({
        "command": command,
        "teacher": teacher_path,
        "calibration": calibration_record,
        "student": student_path,
        "steps": steps,
        "train_config": &distiller.trainer.config,
        "distill_config": &distiller.config,
    });
    std::fs::write(
        report.join("distill-config.json"),
        serde_json::to_string_pretty(&record).map_err(|e| e.to_string())?,
    )
    .map_err(|e| format!("could not write {}: {e}", report.display()))?;
    let before = distiller
        .evaluate(EVAL_POINTS, EVAL_SEED)
        .map_err(|e| e.to_string())?;
    eprintln!(
        "at step {}: {}",
        distiller.trainer.state.step,
        eval_line(&before)
    );
    let csv = report.join("losses.csv");
    let mut rows = read_rows(&csv, distiller.trainer.state.step);
    let mut progress = Progress::new("distill", stop, distiller.trainer.state.step);
    while distiller.trainer.state.step < stop {
        let step = distiller.trainer.state.step;
        let lr_now = distiller.trainer.config.lr_at(step);
        let l = distiller
            .step()
            .map_err(|e| format!("distillation step {step}: {e}"))?;
        rows.push(format!(
            "{step},{:.6e},{:.6e},{:.6e},{lr_now:.3e}",
            l.loss, l.output, l.derivative
        ));
        progress.update(
            distiller.trainer.state.step,
            &format!(
                "loss {:.4} (output {:.4} derivative {:.3})",
                l.loss, l.output, l.derivative
            ),
        );
        let done = distiller.trainer.state.step;
        if done % every == 0 || done == stop {
            distiller
                .trainer
                .save_checkpoint(ckpt, &meta)
                .map_err(|e| e.to_string())?;
            write_rows(&csv, &rows)?;
            let e = distiller
                .evaluate(EVAL_POINTS, EVAL_SEED)
                .map_err(|e| e.to_string())?;
            progress.println(&format!(
                "at step {done} ({}): {}",
                hms(progress.elapsed_s()),
                eval_line(&e)
            ));
        }
    }
    progress.finish(stop, "done");
    let after = distiller
        .evaluate(EVAL_POINTS, EVAL_SEED)
        .map_err(|e| e.to_string())?;
    let wmeta = distiller.trainer.metadata(&meta);
    distiller
        .trainer
        .vae
        .save(out, &wmeta)
        .map_err(|e| e.to_string())?;
    eprintln!("wrote {}", out.display());
    let text = serde_json::to_string_pretty(&serde_json::json!({
        "evaluation_points": EVAL_POINTS,
        "before": before,
        "after": after,
    }))
    .map_err(|e| e.to_string())?;
    std::fs::write(report.join("eval.json"), &text).map_err(|e| e.to_string())?;
    println!("{text}");
    Ok(())
}

const HEADER: &str = "step,loss,output,derivative,lr";

fn read_rows(path: &Path, before_step: u64) -> Vec<String> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return vec![];
    };
    text.lines()
        .skip(1)
        .filter(|l| {
            l.split(',')
                .next()
                .and_then(|s| s.parse::<u64>().ok())
                .is_some_and(|s| s < before_step)
        })
        .map(str::to_string)
        .collect()
}

fn write_rows(path: &Path, rows: &[String]) -> Result<(), String> {
    let mut s = String::with_capacity(rows.len() * 48 + HEADER.len() + 1);
    s.push_str(HEADER);
    s.push('\n');
    for r in rows {
        s.push_str(r);
        s.push('\n');
    }
    std::fs::write(path, s).map_err(|e| format!("could not write {}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use aif_decoder::rng::Rng;
    use aif_decoder::weights::Metadata;
    use aif_decoder::Architecture;

    /// `distill-decoder` on two small random VAEs in a scratch directory.
    fn run(dir: &Path, extra: &[&str]) -> Result<(), String> {
        let p = |name: &str| dir.join(name).display().to_string();
        let mut argv: Vec<String> = [
            "--teacher",
            &p("teacher.bin"),
            "--student",
            &p("student.bin"),
            "--steps",
            "4",
            "--batch",
            "4",
            "--checkpoint-every",
            "2",
            "--out",
            &p("out.bin"),
            "--checkpoint",
            &p("student.ckpt"),
            "--report",
            &p("report"),
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        // an option in `extra` replaces the default pair (options may not repeat)
        let mut i = 0;
        while i + 1 < argv.len() {
            if extra.contains(&argv[i].as_str()) {
                argv.drain(i..i + 2);
            } else {
                i += 2;
            }
        }
        argv.extend(extra.iter().map(|s| s.to_string()));
        let words: Vec<&str> = std::iter::once("distill-decoder")
            .chain(argv.iter().map(String::as_str))
            .collect();
        match crate::args::tests::parse(&words)? {
            crate::args::Task::DistillDecoder(args) => distill(&args, &argv),
            other => Err(format!("parsed as another task: {other:?}")),
        }
    }

    #[test]
    fn resume_continues_only_with_the_options_the_checkpoint_was_made_with() {
        let dir = std::env::temp_dir().join(format!("aif-distill-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for (name, widths, seed) in [
            ("teacher.bin", vec![4, 8, 8, 8, 8], 1),
            ("student.bin", vec![2, 4, 4, 4, 4], 2),
        ] {
            let arch = Architecture::new(widths, 8, 8).unwrap();
            let vae = Vae::<f32>::random(&arch, &mut Rng::new(seed)).unwrap();
            vae.save(&dir.join(name), &Metadata::new()).unwrap();
        }
        run(&dir, &["--stop-after", "2"]).unwrap();
        let other_floor = run(&dir, &["--resume", "--relative-floor", "1e-7"]);
        assert!(
            other_floor
                .as_ref()
                .is_err_and(|e| e.contains("distill_config")),
            "{other_floor:?}"
        );
        let other_schedule = run(&dir, &["--resume", "--steps", "6"]);
        assert!(
            other_schedule
                .as_ref()
                .is_err_and(|e| e.contains("schedule")),
            "{other_schedule:?}"
        );
        // another teacher (the calibration picture, whose 32 x 32 image these
        // small models may not draw) is refused either way
        let other_teacher = run(
            &dir,
            &["--resume", "--calibration", "0.2:4:0.5:0.1:-0.9@0.1:1"],
        );
        assert!(
            other_teacher
                .as_ref()
                .is_err_and(|e| e.contains("calibration")),
            "{other_teacher:?}"
        );
        for bad in [
            ["--calibration", "0.2:4:0.5:0.1@0.1:1"],
            ["--presence-range", "2:1"],
            ["--presence-range", "1"],
            ["--presence-range", "a:1"],
        ] {
            let r = run(&dir, &bad);
            assert!(
                r.as_ref().is_err_and(|e| e.contains(bad[0])),
                "{bad:?}: {r:?}"
            );
        }
        run(&dir, &["--resume"]).unwrap();
        let rows = std::fs::read_to_string(dir.join("report/losses.csv")).unwrap();
        assert_eq!(rows.lines().count(), 1 + 4, "header and steps 0-3:\n{rows}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
