//! Decoder throughput: `cargo run --release -p aif-decoder --example bench_decoder`.
fn main() {
    match aif_decoder::bench::run(&aif_decoder::bench::BenchConfig::default()) {
        Ok(report) => println!("{report}"),
        Err(e) => {
            eprintln!("benchmark failed: {e}");
            std::process::exit(1);
        }
    }
}
