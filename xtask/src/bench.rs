//! `cargo xtask bench [--json]`: agent steps per second (batch 1 and 512)
//! with the decoder's GFLOP/s inside those steps, against this machine's
//! GEMM throughput measured in the same run, and the scene renderer's time
//! per image against its every-ray reference; `cargo xtask bench decoder`:
//! the decoder crate's own bench report; `cargo xtask bench pair`: batch-1
//! passes with the decoder's spinning helper thread against scoped threads.

use aif_agent::{
    ActionMode, Agent, AgentConfig, NeuralDecoder, NeuralEncoder, Par, SenseFrame, TimedDecoder,
};
use aif_decoder::bench::{gemm_gflops, percent_toward_zero, percents, run, BenchConfig};
use aif_decoder::{rng::Rng, Architecture, Vae};
use aif_experiments::protocol::posner_trials;
use aif_experiments::{Condition, PositionRange};
use aif_scene::{Scene, SimulatedWorld, World};
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Instant;

/// Options of `cargo xtask bench`: a benchmark, or the agent benchmark's
/// options.
#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct BenchArgs {
    /// The benchmark (default: agent)
    #[command(subcommand)]
    pub which: Option<Benchmark>,
    #[command(flatten)]
    pub agent: AgentBenchArgs,
}

/// The benchmarks.
#[derive(Debug, clap::Subcommand)]
pub enum Benchmark {
    /// Agent steps/s at batch 1 and at a large batch, against GEMM (the default)
    Agent(AgentBenchArgs),
    /// Forward + input VJP at batch 1 and at a large batch, training images/s, faer f32 GEMM GFLOP/s and the ratios
    Decoder(DecoderBenchArgs),
    /// Batch-1 decoder passes on two threads with the spinning PairHelper against rayon's and std's scoped threads
    Pair(PairBenchArgs),
}

/// Options of `bench pair`.
#[derive(Debug, clap::Args)]
pub struct PairBenchArgs {
    /// Alternated rounds (each times every way for at least a second)
    #[arg(long, value_name = "N", default_value_t = 5, value_parser = crate::args::positive_usize())]
    pub rounds: usize,
}

/// Options of `bench decoder`.
#[derive(Debug, clap::Args)]
pub struct DecoderBenchArgs {
    /// The decoder's width
    #[arg(long, value_name = "NAME", default_value = "paper", value_parser = clap::builder::PossibleValuesParser::new(crate::vae::SHIPPED))]
    pub arch: String,
    /// Large batch size
    #[arg(long, value_name = "N", default_value_t = 256, value_parser = crate::args::positive_usize())]
    pub batch: usize,
}

/// Options of `bench` (`bench agent`).
#[derive(Debug, clap::Args)]
pub struct AgentBenchArgs {
    /// Print one JSON object (paper-size decoder figures)
    #[arg(long)]
    pub json: bool,
    /// Large batch size
    #[arg(long, value_name = "N", default_value_t = 512, value_parser = crate::args::positive_usize())]
    pub batch: usize,
    /// Threads of the large batch
    #[arg(long, value_name = "N", default_value_t = 2, value_parser = crate::args::positive_usize())]
    pub threads: usize,
}

/// `cargo xtask bench ...`.
pub fn bench(args: &BenchArgs) -> Result<(), String> {
    match &args.which {
        Some(Benchmark::Decoder(d)) => bench_decoder(d),
        Some(Benchmark::Pair(p)) => bench_pair(p),
        Some(Benchmark::Agent(a)) => bench_agent(a),
        None => bench_agent(&args.agent),
    }
}

/// The performance target (`docs/performance.md`): the paper decoder's work
/// at the large batch at this fraction of a GEMM run just before each step
/// (the median of the steps).
const PAIRED_TARGET: f64 = 0.6;

/// `cargo xtask bench decoder`.
fn bench_decoder(args: &DecoderBenchArgs) -> Result<(), String> {
    let config = BenchConfig {
        arch: crate::vae::architecture(&args.arch)?,
        batch: args.batch,
        ..BenchConfig::default()
    };
    let report = run(&config).map_err(|e| e.to_string())?;
    println!("{report}");
    Ok(())
}

/// `cargo xtask bench pair`: the paper decoder (the only shipped width that
/// splits its batch-1 passes between two cores).
fn bench_pair(args: &PairBenchArgs) -> Result<(), String> {
    let report = aif_decoder::bench::pair_join_report(&Architecture::paper(), 1.0, args.rounds)
        .map_err(|e| e.to_string())?;
    print!("{report}");
    Ok(())
}

/// Median step figures at one batch size.
#[derive(Debug, Clone)]
struct StepFigures {
    batch: usize,
    /// Seconds per step.
    step_s: f64,
    /// Seconds per step inside the decoder (forward + VJP).
    decoder_s: f64,
    /// Seconds per step outside it.
    rest_s: f64,
    /// Per timed step, the decoder's GFLOP/s over faer's GEMM GFLOP/s
    /// measured just before that step (empty unless asked for).
    paired_ratios: Vec<f64>,
}

impl StepFigures {
    fn steps_per_s(&self) -> f64 {
        self.batch as f64 / self.step_s
    }
    fn decoder_gflops(&self, macs: u64) -> f64 {
        gflops(macs, self.batch, self.decoder_s)
    }
    fn rest_us_per_agent(&self) -> f64 {
        self.rest_s * 1e6 / self.batch as f64
    }
    /// Median of [`Self::paired_ratios`].
    fn paired_ratio(&self) -> Option<f64> {
        median(&self.paired_ratios)
    }
}

/// The median (upper of the two middle values), `None` for no values.
fn median(values: &[f64]) -> Option<f64> {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied()
}

/// The line of the large batch's ratios against a GEMM run just before each
/// step (`None` without such runs): their median, rounded toward zero so a
/// figure just below the target never prints as the target, the ratios, and
/// for the paper decoder the performance target and whether it is met.
fn paired_line(decoder: &str, ratios: &[f64]) -> Option<String> {
    let median = median(ratios)?;
    let target = if decoder == "paper" {
        let verdict = if median >= PAIRED_TARGET {
            "met"
        } else {
            "not met"
        };
        format!("; target >= {:.0}%: {verdict}", 100.0 * PAIRED_TARGET)
    } else {
        String::new()
    };
    Some(format!(
        "      against a GEMM run just before each step: {} of GEMM (median of {}: {}{target})",
        percent_toward_zero(median),
        ratios.len(),
        percents(ratios)
    ))
}

/// Decoder GFLOP/s of one step (forward + VJP, two flops per MAC).
fn gflops(macs: u64, batch: usize, decoder_s: f64) -> f64 {
    2.0 * 2.0 * macs as f64 * batch as f64 / decoder_s / 1e9
}

/// The weights at `path`, or random weights of `arch` when the file is missing.
fn weights(path: &str, arch: &Architecture) -> Result<(Vae<f32>, String), String> {
    if Path::new(path).exists() {
        let (vae, _) = Vae::load_expecting(Path::new(path), arch).map_err(|e| e.to_string())?;
        Ok((vae, path.to_string()))
    } else {
        let vae = Vae::random(arch, &mut Rng::new(0)).map_err(|e| e.to_string())?;
        Ok((vae, format!("random weights ({path} not found)")))
    }
}

/// Steps agents seeing rendered scenes (the sphere at Posner target
/// positions) and returns median figures over at least `min_steps` timed
/// steps (and at least `min_seconds`). With `paired_gemm`, faer's GEMM
/// (2048^3, one repetition, on the step's threads) runs before every timed
/// step and each step's decoder GFLOP/s is divided by it: a ratio of two
/// figures measured within a second of each other, which a machine whose
/// speed drifts over the run (shared cores) shifts far less than a ratio
/// against one GEMM figure taken minutes apart.
fn time_steps(
    vae: &Vae<f32>,
    batch: usize,
    threads: usize,
    (min_steps, min_seconds): (usize, f64),
    paired_gemm: bool,
) -> Result<StepFigures, String> {
    let err = |e: &dyn std::fmt::Display| e.to_string();
    if min_steps == 0 {
        return Err("time_steps needs at least one timed step".into());
    }
    let dec_par = if threads > 1 {
        aif_decoder::Par::rayon(threads)
    } else {
        aif_decoder::Par::Seq
    };
    let spent = Arc::new(AtomicU64::new(0));
    let mut agent = Agent::new(
        AgentConfig::default(),
        Box::new(TimedDecoder {
            inner: NeuralDecoder::new(vae.decoder.clone(), dec_par),
            spent: spent.clone(),
        }),
        Box::new(NeuralEncoder::new(vae.encoder.clone(), dec_par)),
    )
    .map_err(|e| err(&e))?
    .with_par(if threads > 1 {
        Par::rayon(threads)
    } else {
        Par::Seq
    });
    let specs = posner_trials(Condition::ALL[2], 0, batch, 0, &PositionRange::default(), 0);
    let mut worlds = Vec::with_capacity(batch);
    for s in &specs {
        let mut w = SimulatedWorld::new(Scene::paper(), 0.0, s.seed).map_err(|e| err(&e))?;
        w.set_object_position(0, s.target_position)
            .map_err(|e| err(&e))?;
        w.sense().map_err(|e| err(&e))?;
        worlds.push(w);
    }
    let frames: Vec<SenseFrame<'_>> = worlds
        .iter()
        .filter_map(|w| w.senses())
        .map(|s| SenseFrame {
            image: s.image,
            camera_deg: [s.camera.pitch_deg, s.camera.yaw_deg],
            cue: [0.0; 3],
        })
        .collect();
    let modes = vec![ActionMode::None; frames.len()];
    agent.init(&frames).map_err(|e| err(&e))?;
    agent.step(&frames, &modes).map_err(|e| err(&e))?; // warm-up
    let (mut steps, mut decs, mut rests) = (Vec::new(), Vec::new(), Vec::new());
    let mut paired_ratios = Vec::new();
    let macs = vae.decoder.arch.decoder_macs();
    let start = Instant::now();
    while steps.len() < min_steps || start.elapsed().as_secs_f64() < min_seconds {
        let gemm = paired_gemm.then(|| gemm_gflops(2048, dec_par, 1));
        spent.store(0, Ordering::Relaxed);
        let t = Instant::now();
        agent.step(&frames, &modes).map_err(|e| err(&e))?;
        let s = t.elapsed().as_secs_f64();
        let d = spent.load(Ordering::Relaxed) as f64 * 1e-9;
        steps.push(s);
        decs.push(d);
        rests.push(s - d);
        if let Some(g) = gemm {
            paired_ratios.push(gflops(macs, frames.len(), d) / g);
        }
    }
    // at least one step was timed (min_steps >= 1, checked above)
    let med = |v: &[f64]| median(v).unwrap_or(f64::NAN);
    Ok(StepFigures {
        batch: frames.len(),
        step_s: med(&steps),
        decoder_s: med(&decs),
        rest_s: med(&rests),
        paired_ratios,
    })
}

/// Median microseconds per render of the paper scene.
struct RenderFigures {
    culled_us: f64,
    every_ray_us: f64,
}

/// Renders of the paper scene with the sphere at 64 Posner target
/// positions, alternating the renderer and its every-ray reference in
/// rounds (medians of 5 rounds; one thread).
fn time_renders() -> Result<RenderFigures, String> {
    let err = |e: &dyn std::fmt::Display| e.to_string();
    let specs = posner_trials(Condition::ALL[2], 0, 64, 0, &PositionRange::default(), 0);
    let mut scene = Scene::paper();
    let mut out = vec![0.0f32; scene.image_len()];
    let o = aif_scene::Orientation::default();
    let (mut culled, mut every) = (Vec::new(), Vec::new());
    for _ in 0..5 {
        for (times, every_ray) in [(&mut culled, false), (&mut every, true)] {
            let t = Instant::now();
            for s in &specs {
                scene
                    .set_position(0, s.target_position)
                    .map_err(|e| err(&e))?;
                if every_ray {
                    scene.render_every_ray(o, &mut out).map_err(|e| err(&e))?;
                } else {
                    scene.render(o, &mut out).map_err(|e| err(&e))?;
                }
            }
            times.push(t.elapsed().as_secs_f64() * 1e6 / specs.len() as f64);
        }
    }
    // five rounds of each
    let med = |v: &[f64]| median(v).unwrap_or(f64::NAN);
    Ok(RenderFigures {
        culled_us: med(&culled),
        every_ray_us: med(&every),
    })
}

/// Figures of one decoder width.
struct WidthReport {
    name: &'static str,
    source: String,
    macs: u64,
    b1: StepFigures,
    bn: StepFigures,
}

fn measure(
    name: &'static str,
    path: &str,
    arch: &Architecture,
    batch: usize,
    threads: usize,
) -> Result<WidthReport, String> {
    let (vae, source) = weights(path, arch)?;
    Ok(WidthReport {
        name,
        source,
        macs: arch.decoder_macs(),
        b1: time_steps(&vae, 1, threads, (3, 1.0), false)?,
        bn: time_steps(&vae, batch, threads, (5, 0.0), true)?,
    })
}

/// `cargo xtask bench [--json]`.
fn bench_agent(args: &AgentBenchArgs) -> Result<(), String> {
    let (batch, threads) = (args.batch, args.threads);
    let mut widths = Vec::new();
    for name in crate::vae::SHIPPED {
        let arch = crate::vae::architecture(name)?;
        let path = crate::vae::shipped_weights(name);
        widths.push(measure(name, &path, &arch, batch, threads)?);
    }
    let gemm = gemm_gflops(2048, aif_decoder::Par::rayon(threads), 3);
    let render = time_renders()?;
    if args.json {
        let w = |r: &WidthReport, prefix: &str| {
            vec![
                (format!("{prefix}steps_per_s_batch1"), r.b1.steps_per_s()),
                (
                    format!("{prefix}steps_per_s_batch{}", batch),
                    r.bn.steps_per_s(),
                ),
                (
                    format!("{prefix}decoder_gflops"),
                    r.bn.decoder_gflops(r.macs),
                ),
                (
                    format!("{prefix}decoder_gflops_batch1"),
                    r.b1.decoder_gflops(r.macs),
                ),
                (
                    format!("{prefix}decoder_to_gemm"),
                    r.bn.decoder_gflops(r.macs) / gemm,
                ),
                (
                    format!("{prefix}decoder_to_paired_gemm"),
                    r.bn.paired_ratio().unwrap_or(f64::NAN),
                ),
                (
                    format!("{prefix}decoder_share_batch{}", batch),
                    r.bn.decoder_s / r.bn.step_s,
                ),
                (
                    format!("{prefix}non_decoder_us_per_agent_batch{}", batch),
                    r.bn.rest_us_per_agent(),
                ),
                (
                    format!("{prefix}non_decoder_us_per_agent_batch1"),
                    r.b1.rest_us_per_agent(),
                ),
            ]
        };
        let mut map = serde_json::Map::new();
        let prefixed = widths.iter().flat_map(|r| match r.name {
            "paper" => w(r, ""),
            name => w(r, &format!("{name}_")),
        });
        for (k, v) in prefixed.chain([("gemm_gflops".to_string(), gemm)]) {
            map.insert(k, serde_json::json!(v));
        }
        map.insert("batch".into(), serde_json::json!(batch));
        map.insert("threads".into(), serde_json::json!(threads));
        map.insert("render_us".into(), serde_json::json!(render.culled_us));
        map.insert(
            "render_every_ray_us".into(),
            serde_json::json!(render.every_ray_us),
        );
        println!("{}", serde_json::Value::Object(map));
        return Ok(());
    }
    println!("agent benchmark ({threads} threads at batch 1 and at batch {batch})");
    for r in &widths {
        println!(
            "  {} decoder ({}; {:.2} M MACs forward per sample, the VJP the same again)",
            r.name,
            r.source,
            r.macs as f64 / 1e6
        );
        for f in [&r.b1, &r.bn] {
            let g = f.decoder_gflops(r.macs);
            println!(
                "    batch {:>4}: {:>8.1} agent steps/s  ({:.3} ms/step; decoder {:.1}% at {:.1} GFLOP/s = {:.0}% of GEMM; rest {:.1} us/agent)",
                f.batch,
                f.steps_per_s(),
                f.step_s * 1e3,
                100.0 * f.decoder_s / f.step_s,
                g,
                100.0 * g / gemm,
                f.rest_us_per_agent()
            );
            if let Some(line) = paired_line(r.name, &f.paired_ratios) {
                println!("{line}");
            }
        }
    }
    println!("  faer f32 GEMM 2048^3 ({threads} threads): {gemm:.1} GFLOP/s");
    println!(
        "  scene render (one thread, the sphere at Posner targets): {:.1} us/image; every ray traced: {:.1} us/image ({:.1}x)",
        render.culled_us,
        render.every_ray_us,
        render.every_ray_us / render.culled_us
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paired_line_judges_the_median_against_the_target() {
        // median 0.59996: just below 60%, printed as 59.9%, not met
        let below = paired_line("paper", &[0.7, 0.59996, 0.5]).unwrap();
        assert!(below.contains("59.9% of GEMM"), "{below}");
        // the ratio listed as 59%, not 60%, beside its median
        assert!(below.contains("median of 3: 70%, 59%, 50%"), "{below}");
        assert!(below.ends_with("; target >= 60%: not met)"), "{below}");
        let met = paired_line("paper", &[0.61, 0.65, 0.58]).unwrap();
        assert!(met.contains("61.0% of GEMM"), "{met}");
        assert!(met.ends_with("; target >= 60%: met)"), "{met}");
        // the target is the paper decoder's only
        let quarter = paired_line("quarter", &[0.3]).unwrap();
        assert!(!quarter.contains("target"), "{quarter}");
        assert!(paired_line("paper", &[]).is_none());
    }
}
