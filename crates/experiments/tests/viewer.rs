//! The trial viewer and the experiment config: GIF frames, trajectories
//! that parse back, config round trip and config errors. Uses the analytic
//! stand-in decoder, so no trained weights are needed.

use aif_agent::{ActionMode, Agent, AgentConfig, CentroidEncoder, SoftSphereDecoder};
use aif_experiments::experiment::ExperimentConfig;
use aif_experiments::protocol::{posner_trials, reach_trials};
use aif_experiments::viewer::{
    parse_trajectory_csv, write_frames, write_gif, TrialTrace, FRAME_SIZE,
};
use aif_experiments::{run_trials, Condition, Phase, PositionRange, Task, Timeline, TrialSpec};

fn short_timeline() -> Timeline {
    Timeline {
        init_steps: 3,
        cue_steps: 5,
        max_target_steps: 12,
        ..Timeline::default()
    }
}

fn record(spec: TrialSpec, keep_images: bool) -> TrialTrace {
    let config = AgentConfig::default();
    let mut agent = Agent::new(
        config.clone(),
        Box::new(SoftSphereDecoder::new(0.2, 4.0)),
        Box::new(CentroidEncoder),
    )
    .unwrap();
    let mut trace = TrialTrace::new(spec.id, keep_images);
    run_trials(
        &mut agent,
        &[spec],
        &short_timeline(),
        config.action.noise_variance,
        &mut |_, _| {},
        Some(&mut trace),
    )
    .unwrap();
    trace
}

fn posner_spec(ctoa: usize) -> TrialSpec {
    let c: Condition = "exo-invalid".parse().unwrap();
    posner_trials(c, ctoa, 1, 3, &PositionRange::default(), 0)[0]
}

fn tmp(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("aif-viewer-test-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

#[test]
fn trajectory_has_one_row_per_step_and_parses_back() {
    let spec = posner_spec(4);
    let trace = record(spec, false);
    let onset = short_timeline().target_onset(&spec.task);
    assert!(trace.rows.len() > onset, "{} rows", trace.rows.len());
    for (i, r) in trace.rows.iter().enumerate() {
        assert_eq!(r.step, i);
        assert_eq!(r.belief.len(), 16);
        assert!(r.free_energy.is_some_and(f64::is_finite));
        assert!(r.visual_mse.is_finite());
    }
    let phases: Vec<Phase> = trace.rows.iter().map(|r| r.phase).collect();
    assert_eq!(phases[0], Phase::Init);
    assert_eq!(phases[3], Phase::Cue);
    assert_eq!(phases[8], Phase::Ctoa);
    assert_eq!(phases[onset], Phase::Target);
    // The exogenous cue is the sphere: red is sensed during the cue only.
    assert!(trace.rows[5].sensed_red.centre.is_some());
    assert!(trace.rows[9].sensed_red.centre.is_none());

    let csv = trace.to_csv();
    let back = parse_trajectory_csv(&csv).unwrap();
    assert_eq!(back.len(), trace.rows.len());
    for (a, b) in back.iter().zip(&trace.rows) {
        // Rust prints f64 with the shortest round-trip form: exact equality.
        assert_eq!(a, b);
    }
    let json_path = tmp("t.json");
    trace.write_trajectory(&json_path).unwrap();
    let json: Vec<aif_experiments::viewer::TrajectoryRow> =
        serde_json::from_str(&std::fs::read_to_string(&json_path).unwrap()).unwrap();
    assert_eq!(json.len(), trace.rows.len());
    // serde_json's default float parser may miss the last bit: compare to 1e-14.
    for (a, b) in json.iter().zip(&trace.rows) {
        assert_eq!((a.step, a.phase), (b.step, b.phase));
        for (x, y) in a
            .belief
            .iter()
            .chain(&a.velocity)
            .zip(b.belief.iter().chain(&b.velocity))
        {
            assert!((x - y).abs() <= 1e-14 * (1.0 + y.abs()), "{x} vs {y}");
        }
    }
}

#[test]
fn bad_trajectories_are_errors() {
    let trace = record(posner_spec(0), false);
    let csv = trace.to_csv();
    assert!(parse_trajectory_csv("").is_err());
    assert!(parse_trajectory_csv("step,phase\n1,init\n").is_err());
    let mut lines: Vec<String> = csv.lines().map(String::from).collect();
    lines[2] = lines[2]
        .replacen("cue", "lunch", 1)
        .replacen("init", "lunch", 1);
    assert!(parse_trajectory_csv(&lines.join("\n")).is_err());
    // A line that lost its last column, and a number that is not one.
    let lines: Vec<&str> = csv.lines().take(3).collect();
    let short = lines[2].rsplit_once(',').map(|(head, _)| head).unwrap();
    assert!(parse_trajectory_csv(&format!("{}\n{}\n{short}", lines[0], lines[1])).is_err());
    let garbled = lines[2].replacen(",0,", ",zero,", 1);
    assert_ne!(garbled, lines[2]);
    assert!(parse_trajectory_csv(&format!("{}\n{garbled}", lines[0])).is_err());
}

#[test]
fn gif_decodes_with_one_frame_per_stride() {
    let spec = reach_trials(ActionMode::BottomUp, 1, 2, &PositionRange::reach(), 0)[0];
    assert!(matches!(spec.task, Task::Reach { .. }));
    let trace = record(spec, true);
    let steps = trace.rows.len();
    for stride in [1usize, 4] {
        let path = tmp(&format!("trial-{stride}.gif"));
        let n = write_gif(&trace, "test", stride, 50, &path, &mut |_, _| {}).unwrap();
        assert_eq!(n, steps.div_ceil(stride));
        let mut options = gif::DecodeOptions::new();
        options.set_color_output(gif::ColorOutput::RGBA);
        let mut decoder = options
            .read_info(std::fs::File::open(&path).unwrap())
            .unwrap();
        assert_eq!(
            (decoder.width() as u32, decoder.height() as u32),
            FRAME_SIZE
        );
        let mut frames = 0;
        while let Some(frame) = decoder.read_next_frame().unwrap() {
            frames += 1;
            // Not a blank frame: the two panels are grey, the margin white.
            assert!(frame.buffer.chunks(4).any(|p| p[0] < 250));
        }
        assert_eq!(frames, n);
    }
    let dir = tmp("frames");
    let n = write_frames(&trace, "test", 5, &dir, &mut |_, _| {}).unwrap();
    let pngs = std::fs::read_dir(&dir)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .is_ok_and(|e| e.path().extension().is_some_and(|x| x == "png"))
        })
        .count();
    assert_eq!((n, pngs), (steps.div_ceil(5), steps.div_ceil(5)));
    // A trace without images cannot make frames.
    assert!(write_gif(
        &record(spec, false),
        "x",
        1,
        50,
        &tmp("no.gif"),
        &mut |_, _| {}
    )
    .is_err());
}

#[test]
fn config_round_trips_through_toml() {
    let mut c = ExperimentConfig {
        seed: 17,
        ctoas: vec![0, 100, 350],
        ..ExperimentConfig::default()
    };
    c.agent.dt = 0.3;
    c.agent.free_latent_limit = 0.3;
    c.timeline.cue_steps = 40;
    let text = toml::to_string_pretty(&c).unwrap();
    let back: ExperimentConfig = toml::from_str(&text).unwrap();
    assert_eq!(back, c);
    // The default round-trips too, and so does an infinite latent limit
    // (the reference's free latents; TOML writes it as `inf`).
    let d = ExperimentConfig::default();
    let back: ExperimentConfig = toml::from_str(&toml::to_string_pretty(&d).unwrap()).unwrap();
    assert_eq!(back, d);
    let mut free = ExperimentConfig::default();
    free.agent.free_latent_limit = f64::INFINITY;
    let back: ExperimentConfig = toml::from_str(&toml::to_string_pretty(&free).unwrap()).unwrap();
    assert_eq!(back, free);
    // A partial file takes the defaults for the rest.
    let partial: ExperimentConfig = toml::from_str("seed = 5\n[agent]\ndt = 0.2\n").unwrap();
    assert_eq!(partial.seed, 5);
    assert_eq!(partial.agent.dt, 0.2);
    assert_eq!(partial.trials_per_condition, d.trials_per_condition);
}

#[test]
fn config_errors_name_the_key() {
    let unknown = toml::from_str::<ExperimentConfig>("trials = 3\n").unwrap_err();
    assert!(unknown.to_string().contains("trials"), "{unknown}");
    let nested = toml::from_str::<ExperimentConfig>("[agent.visual]\nwidth = 3\n").unwrap_err();
    assert!(nested.to_string().contains("width"), "{nested}");
    let negative = toml::from_str::<ExperimentConfig>("reach_trials = -4\n").unwrap_err();
    assert!(negative.to_string().contains("reach_trials"), "{negative}");
    for (text, key) in [
        ("trials_per_condition = 0\n", "trials_per_condition"),
        ("ctoas = [0, 200]\n", "ctoas"),
        ("batch_size = 0\n", "batch_size"),
        ("[timeline]\nmax_target_steps = 0\n", "max_target_steps"),
        ("[agent]\ndt = -0.4\n", "dt"),
        ("[agent]\nfree_latent_limit = -1.0\n", "free_latent_limit"),
        ("[agent.action]\nlimit = 0.0\n", "action.limit"),
    ] {
        let c: ExperimentConfig = toml::from_str(text).unwrap();
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains(key), "{text}: {e}");
    }
}

#[test]
fn image_grid_writes_a_png_and_refuses_bad_images() {
    use aif_experiments::figures::write_image_grid;
    let grey = vec![0.8f32; 3 * 32 * 32];
    let mut red = grey.clone();
    red[..1024].iter_mut().for_each(|v| *v = 1.0);
    let path = tmp("grid.png");
    write_image_grid(
        "grid",
        &[&grey, &red, &grey],
        32,
        2,
        &["a".into(), "b".into()],
        &["x".into(), "y".into()],
        2,
        &path,
    )
    .unwrap();
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(&bytes[1..4], b"PNG");
    // Width and height from the IHDR chunk: 120 + 2 * (64 + 6) + 8 by 56 + 2 * 70 + 8.
    let be = |i: usize| u32::from_be_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]]);
    assert_eq!((be(16), be(20)), (268, 204));
    let short = vec![0.5f32; 10];
    assert!(write_image_grid("x", &[&short], 32, 1, &[], &[], 2, &tmp("bad.png")).is_err());
    assert!(write_image_grid("x", &[], 32, 1, &[], &[], 2, &tmp("bad.png")).is_err());
    assert!(write_image_grid("x", &[&grey], 32, 0, &[], &[], 2, &tmp("bad.png")).is_err());
}

#[test]
fn steps_at_the_clip_are_counted_against_the_belief_changes() {
    let spec = posner_spec(4);
    let mut trace = record(spec, false);
    let presence = aif_intentions::BeliefLayout::Z_PRESENCE;
    let target_steps = trace
        .rows
        .windows(2)
        .filter(|w| w[1].phase == Phase::Target)
        .count();
    assert!(target_steps > 0);
    // A limit of 0 counts every target step; an unreachable one none.
    assert_eq!(
        trace.steps_at_limit(Phase::Target, presence, 0.0),
        (target_steps, target_steps)
    );
    assert_eq!(
        trace.steps_at_limit(Phase::Target, presence, 1e9),
        (0, target_steps)
    );
    // Force known steps: one at the limit, one just below it, then none.
    let first = trace
        .rows
        .iter()
        .position(|r| r.phase == Phase::Target)
        .unwrap();
    trace.rows[first - 1].belief[presence] = 0.0;
    for (k, r) in trace.rows[first..].iter_mut().enumerate() {
        r.belief[presence] = if k == 0 { 0.1 } else { 0.1 - 0.0999 };
    }
    let (at, of) = trace.steps_at_limit(Phase::Target, presence, 0.1);
    assert_eq!((at, of), (1, target_steps));
    // Each phase counts its own steps only.
    let cue_steps = trace
        .rows
        .windows(2)
        .filter(|w| w[1].phase == Phase::Cue)
        .count();
    assert_eq!(cue_steps, short_timeline().cue_steps);
    assert_eq!(
        trace.steps_at_limit(Phase::Cue, presence, 0.0),
        (cue_steps, cue_steps)
    );
}
