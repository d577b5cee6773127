//! `cargo xtask bench decoder`: the decoder's speed against this machine's
//! GEMM throughput, measured in one run.

use crate::args::{help, Args, Spec};
use aif_decoder::bench::{run, BenchConfig};

const SPEC: Spec = &[
    ("arch", true, "paper (default) or quarter"),
    ("batch", true, "large batch size (default 256)"),
];

/// `cargo xtask bench decoder`.
pub fn bench(argv: &[String]) -> Result<(), String> {
    const SUMMARY: &str = "bench decoder: forward + input VJP at batch 1 and at a large batch, training images/s, faer f32 GEMM GFLOP/s and the ratios";
    if argv.iter().any(|a| a == "--help") || argv.is_empty() {
        print!("{}", help("bench decoder", SUMMARY, SPEC));
        return Ok(());
    }
    if argv[0] != "decoder" {
        return Err(format!(
            "unknown benchmark '{}' (expected: decoder)",
            argv[0]
        ));
    }
    let args = Args::parse(&argv[1..], SPEC)?;
    let config = BenchConfig {
        arch: crate::vae::architecture(args.get("arch").unwrap_or("paper"))?,
        batch: args.parse_or("batch", 256)?,
        ..BenchConfig::default()
    };
    let report = run(&config).map_err(|e| e.to_string())?;
    println!("{report}");
    Ok(())
}
