//! Posner and reach trials with the analytic stand-in decoder (no trained
//! weights): `cargo run --release -p aif-experiments --example standin_posner -- [trials] [ctoa] [convention]`.

use aif_agent::{ActionMode, Agent, AgentConfig, CentroidEncoder, SoftSphereDecoder};
use aif_experiments::protocol::{posner_trials, reach_trials};
use aif_experiments::*;

fn main() -> std::result::Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let n: usize = args.first().map_or(Ok(20), |s| s.parse())?;
    let ctoa: usize = args.get(1).map_or(Ok(100), |s| s.parse())?;
    let mut config = AgentConfig::default();
    if let Some(c) = args.get(2) {
        config.convention = c.parse()?;
    }
    let range = PositionRange::default();
    let timeline = Timeline::default();
    let mut specs = Vec::new();
    for c in Condition::ALL {
        specs.extend(posner_trials(c, ctoa, n, 0, &range, specs.len()));
    }
    for mode in [ActionMode::BottomUp, ActionMode::TopDown] {
        specs.extend(reach_trials(mode, n, 0, &range, specs.len()));
    }
    let mut agent = Agent::new(
        config.clone(),
        Box::new(SoftSphereDecoder::new(
            std::env::var("SIGMA").map_or(0.2, |s| s.parse().unwrap_or(0.2)),
            std::env::var("GAIN").map_or(4.0, |s| s.parse().unwrap_or(4.0)),
        )),
        Box::new(CentroidEncoder),
    )?;
    let t0 = std::time::Instant::now();
    let outcomes = run_trials(
        &mut agent,
        &specs,
        &timeline,
        config.action.noise_variance,
        &mut |_, _| {},
        None,
    )?;
    println!(
        "{} trials in {:.1} s",
        outcomes.len(),
        t0.elapsed().as_secs_f64()
    );
    for c in Condition::ALL {
        let rts: Vec<f64> = outcomes
            .iter()
            .filter(|o| matches!(o.spec.task, Task::Posner { condition, .. } if condition == c))
            .filter_map(|o| o.reaction_time.map(|r| r as f64))
            .collect();
        let total = outcomes
            .iter()
            .filter(|o| matches!(o.spec.task, Task::Posner { condition, .. } if condition == c))
            .count();
        println!(
            "{:>13}: mean RT {:7.2} over {} detected, misses {}",
            c.name(),
            rts.iter().sum::<f64>() / rts.len().max(1) as f64,
            rts.len(),
            total - rts.len()
        );
    }
    for mode in [ActionMode::BottomUp, ActionMode::TopDown] {
        let ts: Vec<f64> = outcomes
            .iter()
            .filter(|o| matches!(o.spec.task, Task::Reach { mode: m } if m == mode))
            .filter_map(|o| o.reach_time.map(|r| r as f64))
            .collect();
        println!(
            "reach {mode:?}: mean {:7.2} over {} reached of {n}",
            ts.iter().sum::<f64>() / ts.len().max(1) as f64,
            ts.len()
        );
    }
    Ok(())
}
