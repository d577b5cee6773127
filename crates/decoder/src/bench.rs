//! Throughput measurement of the paper-size decoder (wired to
//! `cargo xtask bench decoder`; also `cargo run --release -p aif-decoder
//! --example bench_decoder`).
//!
//! Measures, per sample: decoder forward and input-VJP time at batch 1 (the
//! median of calls timed one by one, each a forward then its VJP, as the
//! agent steps; their mean beside it) and at a large batch (256), the
//! achieved GFLOP/s (the decoder forward costs
//! [`Architecture::decoder_macs`] = 26.18 M multiply-accumulates per sample
//! and the VJP the same again; 1 MAC = 2 FLOP), training images/s at the
//! large batch, and faer's f32 GEMM GFLOP/s on 2048 x 2048 in the same run.
//! Beside the two-core figures the targets use, rounds of faer's one-thread
//! GEMM and the chunked large batch on one thread give one core against one
//! core (a diagnostic: how much the second core adds to each).
//!
//! # Performance notes (decoder issue 3)
//!
//! The decoder's time at batch 256 was mostly data movement around the
//! GEMMs, not the GEMMs. What changed, in order, with what it bought
//! (measured on the 2-core project machine while it was shared with other
//! builds, so as ratios between binaries run back to back):
//!
//! * stride-2 im2col/col2im copy full rows from zero-padded even/odd
//!   half-rows: no short (`w - 1` element) `memmove` calls; the transposed
//!   conv VJP became 2.4x (16x16 input) to 7x (8x8) faster;
//! * convolutions run their chunks of samples on separate cores, each chunk
//!   a one-thread GEMM plus its im2col/col2im in that core's cache
//!   (`par::for_sample_chunks`), instead of every small GEMM split over both
//!   threads with barriers; pointwise convolutions are chunked the same way
//!   (~1.3x on the convolutions at two threads, median of A/B runs);
//! * the two input norms of a residual block (main and skip branch) share
//!   one statistics pass and one fused backward; the norm backward stages
//!   `xhat` instead of re-reading strided rows (the rows of a CNHW buffer
//!   are a power-of-two stride apart and alias in the caches: 3x on the
//!   norm backward at batch 256) and recomputes the ReLU mask from `xhat`
//!   (~15% on the norm backward);
//! * the 4x4 stride-2 transposed conv forward runs by output phases (four
//!   GEMMs of depth `4 cin` into phase planes, interleaved with the bias)
//!   on 16-pixel-wide inputs (~1.3x there, from batch 2 up; at batch 1 too
//!   since the choice may not depend on the batch size, see below); on
//!   narrower rows the 16-tap GEMM plus gather stays faster, with
//!   fixed-width row kernels for the gather (1.3-1.7x) and for the stride-2
//!   im2col (1.2-1.3x at output widths up to 8);
//! * training: the transposed conv's input and weight gradients share one
//!   im2col; the norm parameter gradients are summed in vectorised runs;
//! * the norms stage blocks of `65536 / c` pixels (at most 4096; was
//!   `16384 / c`, at most 1024): the row segments they read and write are
//!   then 8 KiB long instead of 2 KiB, which the prefetchers follow (the
//!   norms ran at about 9 GB/s against the machine's ~24 GB/s per core;
//!   25-30% off the norm kernels at batch 256);
//! * the workspace builds with `-C target-cpu=native` (`.cargo/config.toml`):
//!   our own loops get AVX-512 instead of SSE2 (bit-identical results; 2-10%
//!   on the decoder, ~25% on a whole probe reproduction with the agent's
//!   per-pixel terms);
//! * whole-network chunks ([`crate::chunked`]): the agent's batch is cut
//!   into chunks of 32 samples, each run through the entire decoder on one
//!   core with its own workspace (no synchronisation between layers, a
//!   chunk's activations stay in that core's cache). Whole-process A/B at
//!   batch 512 (`examples/profile_decoder`, 5 pairs, wall median): quarter
//!   width 0.83 of the one-pass time; paper width 1.32 against 1.51 ms per
//!   sample, one run of each back to back (0.87);
//! * batch 1: every GEMM with at most 16 columns (2x2 and 4x4 images) is
//!   computed into a column-major scratch, so that faer's 96 x 4 micro-
//!   kernel runs along the channels instead of along the 4-16 pixels (was
//!   done for the `gemm` calls only, not for the im2col products of the
//!   transposed-conv VJP), and a batch-1 pass stays on one core (products
//!   under 2^23 MACs, element-wise passes under 2^17 values). Whole-process
//!   A/B (`examples/profile_decoder 1 300 T 1 0`, 8 pairs, wall median),
//!   both changes against the previous commit: 0.94 on one thread, 0.78
//!   with two; the thresholds alone, two threads: 0.80.
//!
//! * batch 1 on two threads: each workspace owns a helper thread (started
//!   by its first batch-1 pass, parked after 200 us idle) that takes half of
//!   every product of at least 2^15 MACs (split along the destination's
//!   longer side) and of every element-wise loop of at least 2^11 values,
//!   the norms cut into two pixel blocks; a half the helper has not picked
//!   up by the time the caller is done runs on the caller. Rayon could not
//!   do this: its idle workers sleep within microseconds, and the ~80 wake-
//!   ups per pass cost more than they gained (the "rows cut between the two
//!   cores" below). Only decoders of at least 2^23 forward MACs per sample
//!   use it (the quarter-width one got slower: 0.58 against 0.48 ms).
//!   Whole-process A/B (`examples/profile_decoder 1 300 2 1 0`, 8 pairs,
//!   wall median) against the previous commit: 0.70 (0.68-0.75); in-process
//!   2.55 against 3.65 ms for forward + VJP on a quiet machine.
//!
//! * the norms keep their input and per-pixel `mean`, `rstd` instead of
//!   writing the normalised input `xhat` (a store of every activation the
//!   forward made and the backward read): the backward recomputes `xhat`
//!   with the forward's own expression, so every bit is unchanged (a probe
//!   reproduction's trials.csv is identical). Whole-process A/B at batch 256
//!   in chunks of 32 (`examples/profile_decoder 256 4 2 1 32`, 8 pairs, wall
//!   median): 0.93 and 0.89 in two runs; batch 1: 1.01 (no change).
//!
//! * the last block's transposed conv (4x4 / stride 2 on 16x16 inputs,
//!   32 channels) by direct AVX-512 kernels (`direct`): each image row is
//!   one vector, so the columns of the im2col matrix are shifted loads from
//!   a zero-padded input copy instead of a buffer sixteen times the input,
//!   whose building took 43% of the layer (perf, one thread, batch 32). The
//!   layer alone (one thread, batch 32): forward 7.05 -> 3.32 ms, VJP
//!   7.23 -> 3.73 ms. Every output is summed in faer's order (one fused
//!   multiply-add per depth index from zero, checked for depths up to 512),
//!   so the bits are those of the GEMM path (unit test; the probe
//!   reproduction's trials.csv is identical). `cargo xtask bench decoder`:
//!   batch 256 in chunks 51% -> 55% of GEMM (rounds 55/55/55), batch 1 2.29
//!   ms. Whole-process A/B (`examples/profile_decoder 256 4 2 1 32`, 8
//!   pairs, wall median, ~1 s of setup included): 0.94 (0.90-0.99).
//!
//! * workspaces that serve only the input VJP (the chunked ones, the
//!   agent's) run each norm of an upscaling block fused with the 1x1
//!   convolutions it feeds, by pixel blocks of whole samples: the forward
//!   hands each block's ReLU outputs to the GEMMs from cache (never written
//!   out; the norm forward was bound by those stores), adds the bias and the
//!   side path's upsampled sum per block, and the VJP computes the 1x1
//!   convolutions' VJPs per block inside the norms' backward (the norms'
//!   upstream never goes to memory). Same sums in the same order (the GEMM
//!   sums do not depend on the number of columns), so the same bits (tests
//!   in `tests/api.rs`; probe trials.csv identical). Parameter gradients
//!   after such a forward are an error. `cargo xtask bench decoder`: batch
//!   256 in chunks 55% -> 62% of GEMM (rounds 59/62/62), 1.244 -> 1.067
//!   ms/sample; batch 1 on two threads keeps the unfused, halved schedule
//!   (2.32 ms). Whole-process A/B as above: 0.97 (0.94-0.99). The same for
//!   the head (its norm with the output-side 3x3 conv, by whole samples):
//!   A/B 0.97 (0.96-1.07). On a machine whose memory is shared, the ratio
//!   to GEMM moves with the neighbours: 62% and 58% in two runs of the
//!   first, 58% (rounds 58/58/57, GEMM 150 GFLOP/s) after the second.
//!   With no code change, on a later machine of the same kind (GEMM
//!   179-230 GFLOP/s): 55%, 51%, 46% in three runs while it was busy,
//!   then 61%, 63%, 60%, 59%, 57%, 60%, 56% on an idle one (0.77-0.96
//!   ms/sample); the agent's batch 512 in `cargo xtask bench`: 64-69%.
//!
//! Tried and dropped: the direct VJP kernel generalised to 4- and 8-pixel
//! rows (blocks 1-2; phase planes of the gradient, masked vector loads,
//! faer's depth blocks of 512 summed in order, which it reproduces bit for
//! bit): no faster than im2col + GEMM there (one thread, batch 32: 4.73
//! against 4.42 ms at 8 wide, 4.30 against 4.15 at 4), and its 16-wide form
//! was 15% slower than the kernel kept.
//!
//! A sample's bits never depend on its batch: no layer chooses its
//! algorithm by batch size, and a one-column GEMM (batch 1 in the linear
//! layers) is computed as two equal columns, since faer's matrix-vector
//! path sums in another order. So the lockstep runner, whose batch shrinks
//! as trials end, gives a trial the same numbers whatever runs beside it.
//!
//! Tried and dropped: `#[target_feature]` on the norm loops alone (no
//! measurable gain); 512-bit vectors for our own loops (LLVM keeps them
//! at 256 bits on this CPU; `-C target-feature=-prefer-256-bit`, an
//! unstable flag): whole-process A/B at batch 256 in chunks of 32, 8 pairs,
//! wall median 1.04 (0.88-1.13), no gain, the norms being bound by memory,
//! not by vector width; the norm backward's first pass (normalise, mask
//! and combine the upstreams, per-pixel sums) as one loop per channel row
//! instead of three: A/B as above, 10 pairs, 1.00 (0.86-1.16); a
//! hand-written few-column GEMM for batch 1 (slower than faer), the phase
//! forward below 16-pixel rows (slower: per-row overheads); larger im2col
//! chunks (2^20 values instead of 2^18: A/B wall 1.05 at batch 256); rows
//! of a batch-1 GEMM cut between the two cores (slower than one core);
//! sub-chunks of 4 or 8 samples for the late blocks inside a whole-network
//! chunk of 32, to keep their 4 MiB activations in L2 (A/B wall 0.98 and
//! 1.03: no gain); for batch 1 on two threads: column-major copies of the
//! weights for the few-columns products, to spare faer's packing (A/B wall
//! 0.94 on one thread, 1.00 on two: faer packs inside its micro-kernel
//! anyway once a product has more than 4 columns), four or eight pieces per
//! product or loop taken dynamically by the two threads instead of two
//! fixed halves (slower: 3.2-3.3 against 3.0-3.1 ms), and a helper that
//! spins without yielding (no change).
//!
//! On a CPU without AVX-512 (AMD EPYC, Zen 3, session 14; faer's 256-bit
//! micro-kernel, 24 rows by 4 columns): the few-column products of batch 1
//! take faer's own orientation unless their `lhs` is transposed and they
//! have at most 8 columns (`gemm::few_columns_through_scratch`), which
//! spares faer's per-call packing of row-major weights: whole-process A/B
//! of `examples/profile_decoder 1 300 2 1 0`, 8 pairs, wall 0.865
//! (0.82-0.93); `cargo xtask bench decoder` there, batch 1 on two threads:
//! 2.58 ms before (quiet machine), 1.79, 2.23 and 2.37 ms after, 2.91 in a
//! noisy spell (GEMM 128-175 GFLOP/s in those runs). Tried and dropped there: AVX2 forms of the direct kernels
//! (half a row per vector, 12 accumulators; bit-identical): `profile_layers
//! 32 1`, block 3, three alternated pairs, VJP 6.95-7.44 against 4.89-5.02
//! ms by im2col, forward 5.04-5.68 against 5.60-5.75 ms, nothing
//! measurable in the whole decoder.
//!
//! Session 15, same machine. `perf record` of the chunked batch-256
//! decoder on one thread had faer's micro-kernels at 64% of the time and a
//! per-product log had the GEMMs at 74 GFLOP/s on average against 80-83
//! for one thread's 2048^3; the slowest large products were those by a
//! weight read transposed (`Op::t`): the small blocks' transposed-conv
//! forward (`4096 x 64 x 256`, `2048 x 128 x 128`, `1024 x 256 x 64`,
//! 26% of the GEMM time, 66-69 GFLOP/s there) and the 1x1 VJPs. With a
//! row-major copy of those weights ([`crate::layers`]' `WeightCopies`,
//! for products of more than 16 columns, so batch 1 keeps its footprint)
//! the forward went from 0.92-0.93 to 0.86-0.87 ms per sample
//! (`examples/profile_decoder 256 8 1 1 32`, alternated); building the
//! last block's phase planes by one contiguous copy each (`shifted_plane`)
//! took it to 0.82-0.85, and staging each channel of the norm backward in
//! one pass took the VJP from 0.96-0.99 to 0.93-0.97, and reading the
//! transposed-conv VJP's im2col rows of widths 2-8 straight from the source
//! rows (no staged halves, whose scalar stores the copies waited for) took
//! that kernel from 4.3 to 3.2% of the samples. Batch 1 on two
//! threads: whole-process A/B against the session-14 build, 16 pairs,
//! wall 1.005 (0.89-1.08). Final binary, on a machine that was noisy by
//! then (faer's 2048^3 GEMM 110-174 GFLOP/s between runs): `cargo xtask
//! bench`, 10 runs, the paper decoder at batch 512 at 75-110 GFLOP/s,
//! against a GEMM run just before each step 62, 65, 70, 70, 71, 65, 63,
//! 60, 62, 61%, then in a noisier spell (decoder 76-94 GFLOP/s, GEMM
//! 114-169) 59.5, 58.9, 58.0 and 57.8% (session 14: 58-68, three runs below
//! 60): the decoder, with far more memory traffic per FLOP than the GEMM,
//! loses more to the other tenants' load; `cargo xtask bench
//! decoder`, 7 runs, chunked batch 256 at 60 (59.6), 63, 66, 60, 68, 65 and
//! 70% of GEMM, batch 1 at 1.73-2.72 ms (3.43 in a noisy spell), training
//! 243-292 images/s. Tried and dropped: chunk sizes rounded so that
//! the pixel count fills the 24-row micro-kernel tiles (A/B 1.001), norm
//! blocks of 4096-32768 values instead of 65536 (none faster), the
//! stride-2 im2col of the 16-pixel rows through phase planes (no faster),
//! and running the forward and VJP of a chunk back to back (no faster at
//! 16-32 samples: the norms are bound by the caches, not by DRAM).
//!
//! Session 16, same machine kind, no decoder change, a noisier day (one
//! thread's chunked batch 256 ran 1.26 ms forward against 0.82-0.85 the
//! session before): `cargo xtask bench` against a GEMM run just before each
//! step 55, 60, 60%; `cargo xtask bench decoder` chunked batch 256 at 61,
//! 58, 66% of GEMM and batch 1 at 3.13, 3.03, 2.29 ms (three runs back to
//! back). Looked at and left: in `profile_layers 32 1` the transposed
//! convolutions' VJPs of blocks 1-2 take 1.4-1.6x their forwards (perf:
//! 80% faer's kernels at `128 x 2048` by 128 columns, 17% the im2col), and
//! the last block's (16x16 inputs, 32 channels) runs at 31-44 GFLOP/s,
//! 30% of it the stride-2 im2col; phase planes of four samples instead of
//! one in its forward: no faster (alternated, 7.34-8.15 against 7.55-8.00
//! ms per 32 samples); whole-network chunks of 16 against 32: whole-process
//! A/B wall 1.047 (0.90-1.13), no gain.
//!
//! Session 17, same machine kind, training. `perf record` of
//! `examples/profile_training 128 8 1` (one thread) had two reductions
//! that LLVM left scalar: the norms' parameter-gradient partials (5.9% of
//! the step: its 16 lanes, indexed `i % 16`, went one at a time through
//! the stack; a rewrite over fixed-size runs paired `(sg[l], sb[l])` into
//! two-element vectors and turned the ReLU mask into per-lane conditional
//! loads, so the runs are now AVX intrinsics) and the bias gradients (3.5%:
//! one `f64` chain per channel, bound by the add latency; now eight
//! channels' chains advance together and the channel groups are shared
//! between the threads). Both keep every bit (unit tests against the plain
//! definitions). Whole-process A/B of `examples/profile_training 256 4 2`,
//! 8 pairs: wall 0.893 (0.77-1.03); `cargo xtask bench decoder` training
//! at batch 256: 314.5 images/s (203.6 with the former build that morning,
//! a noisier spell). The same day's inference figures, no inference
//! change: `cargo xtask bench decoder` chunked batch 256 at 66% and 61% of
//! GEMM (rounds 68/66/64 and 51/61/71), batch 1 on two threads 3.08 and
//! 2.69 ms; `cargo xtask bench` the paper decoder at batch 512 at 58% of
//! the paired GEMM (57-59, GEMM 146 GFLOP/s), 60% (55-63) in a later run.
//! Batch 1 is now timed call by call (forward then VJP, as the agent
//! steps, instead of a second of forwards and then a second of VJPs) and
//! reported as the median with the mean beside it: the two agree within
//! 2% (4.308 against 4.311, 2.523 against 2.507 ms), so the swings of the
//! batch-1 figure (2.41-4.31 ms within twenty minutes, no code change)
//! are the host's load over whole seconds, not a few preempted calls.
//!
//! Session 18, same machine kind, batch 1. Why batch 1 swings with the
//! host: its products in blocks 0-1 stream 7.2 MiB of weights per
//! direction for 4 or 16 columns, and whether those stay in the shared L3
//! depends on the neighbours (a plain read of an 8 MiB buffer ran at 49
//! GB/s, of 16 MiB at 23, of 64 MiB at 12-13 GB/s on one core: a throwaway
//! microbenchmark outside the repository, as are the panel kernel's own
//! figures below). faer read
//! them in place as pieces of 24 floats 1-16 KiB apart (10-26 GFLOP/s on
//! `4096 x 4 x 256`, hot). They now go through the `panels` module: each
//! weight packed once into panels of 24 rows whose `k x 24` blocks are
//! contiguous, streamed with prefetching by a kernel that sums in faer's
//! order (bit-identical; 59-77 GFLOP/s on that shape hot in two runs,
//! 12.0-12.3 GB/s cold, from 48 MiB of copies read in turn).
//! `profile_layers 1 1`, block 0: transposed conv forward 0.48 -> 0.28 ms,
//! VJP 0.91 -> 0.23 ms (different minutes of a noisy day). Whole-process
//! A/B (`examples/profile_decoder 1 300 T 1 0`, 8 pairs, wall median): one
//! thread 0.80 (0.65-0.99), two threads 0.83 (0.76-0.96); the prefetch
//! alone 0.93 (0.88, 0.93, 0.97 in three alternated pairs of a throwaway
//! example timing 100 batch-1 passes on one thread). The copies add 14 MiB
//! of panels to a process that runs batch 1 (the VJP's panels are those of
//! `W^T`). One layout read both ways would halve that; whether it would
//! buy speed is unclear: with the same throwaway example, the forward and
//! the VJP each run alone (only its own panels in the caches) summed to
//! 8% more to 16% less than passes of both, in four runs. Left for later.
//! `cargo xtask bench decoder`, eight runs of the final code that day
//! (GEMM 104-180 GFLOP/s): batch 1 on two threads 2.43, 2.10, 3.82, 2.04,
//! 2.35, 2.47, 2.39, 1.44 ms (4.50 ms with the former build that morning);
//! chunked batch 256 at 53, 62, 59, 69, 63, 56, 61, 64% of GEMM; training
//! 224-342 images/s. Also measured and left: panels up to 64 columns (batch
//! 1's 8x8 block too): whole-process A/B 1.00 on one thread and on two;
//! whole-network chunks of 24 or 16 samples instead of 32 at batch 256:
//! 0.98 (0.87-1.02) and 0.97 (0.60-1.09), noise.
//!
//! Session 19, same machine kind, no inference change. Inside the chunked
//! pass (`perf`, one thread, batch 256) faer's micro-kernels take 59% of
//! the time and run at about faer's one-thread 2048^3 rate (the pass at
//! 37 GFLOP/s, 59% of it at about 63), so the products are not the gap;
//! the rest is the norms (13%), the im2col and element-wise loops (~10%)
//! and smaller glue, already fused where a pass could be saved. One core
//! against one core (the one-thread rounds above) the chunked decoder ran
//! at 66-72% of faer's one-thread GEMM in each of seven runs (rounds
//! 60-77%), while the two-core ratio the target uses ran 51-70% in the
//! same runs: the decoder's second core added 1.5-2.0x (two one-thread
//! processes side by side each ran about 10% slower than one alone, and
//! together as fast as one two-thread process: contention for the shared
//! L3 and memory, not the program's parallelism), faer's second thread
//! 1.7-2.3x.
//! Measured and left (throwaway examples): im2col chunks of 2^16, 2^17 and
//! 2^19 values instead of 2^18 (blocks 0-2 transposed conv forward and VJP
//! alone, one thread, batch 32: within noise); whole-network chunks of 8,
//! 16, 24 and 64 samples (8 slower, the others noise); transparent huge
//! pages for every large allocation (`GLIBC_TUNABLES=glibc.malloc.hugetlb=1`,
//! 110 MB of huge pages in use: no change); no row-major `W^T` copies
//! (about 8 MB less to keep in the shared L3, by parameter count: not
//! faster at chunks of 16 or 32). The decoder's batch-1 figure is the same with random and trained
//! weights and with the agent's latents and upstream as with random ones.
//! Not tried, the one lever left that removes work rather than moving
//! data: the transposed convolutions multiply padding zeros. A `s x s`
//! input uses `1 - 1/(2s)` of the kernel taps per axis (the border pixels
//! see three of four), so block 0 (`s = 2`) wastes 7/16 of its
//! transposed-conv MACs, block 1 23%, block 2 12%, block 3 6%: 3.56 M of
//! the 26.18 M nominal MACs per direction and sample (13.6%), two thirds
//! of it in blocks 0-1, whose products are the weight-bound ones. Skipping
//! them means products per input-pixel position (their columns one sample
//! apart) by row ranges of a tap-major copy of `W^T` in the forward
//! (every sum is one chain over `cin <= 512`, so no bit changes), and in
//! the VJP (depth `16 cout` = 4096 and 2048, summed by faer in blocks of
//! 512) either packed weights per position and depth block, to keep the
//! bits, or new bits and a re-run of the committed results. A throwaway
//! example timed the forward's products so split (faer, one thread, hot):
//! block 0 (`4096 x 256` by 16-32 samples) 0.61-0.65 of the dense product,
//! block 1 0.92-0.94 (its 44 small products per chunk eat most of the 23%),
//! so an estimated 2% of the decoder's time from the forward (from those
//! ratios and the layers' shares in `profile_layers 32 1`), as much again
//! at best from the VJP: not enough to take the two-core ratio clear of the
//! host's swings, and left.
//!
//! Session 20, same machine kind, no inference change. At batch 1 (one
//! thread, `perf`) the panel products take 43-45% of the pass and faer's
//! kernels about 25%. Within one hour the one-thread batch-1 pass took
//! 2.4-5.0 ms, and the one-thread chunked batch 256 took 2.0-3.1
//! ms/sample. The half-width decoder, whose weights and panels are a
//! quarter of the size, slowed at batch 1 by the same factor as the paper
//! width (0.65 -> 1.0 ms against 2.4 -> 3.7 ms, run alternately). So the
//! slow phases are not the paper model's weights falling out of a shared
//! L3. A loop copying 64 MB (12.1 GB/s when run alone) on the other core
//! added 4-16% to the one-thread pass (three alternated rounds). The
//! process had 0.02 s of system time and nine involuntary context switches
//! in 3.7 s. In those phases two threads
//! gave batch 1 little or nothing (2.5-3.2 ms against 2.6-4.3 on one).
//! Measured and left:
//! * One chunk of 32 or 64 samples on both threads (faer's parallel
//!   products inside the chunk) instead of a chunk per core: 1.43-1.74
//!   ms/sample against 1.32-1.46, three alternated rounds. The chunks per
//!   core stay.
//! * Norm blocks of `16384 / c` pixels instead of `65536 / c` (a staged
//!   block of 128 KB instead of 512 KB): 2.50-2.99 against 2.57-3.11
//!   ms/sample on one thread, four alternated rounds, which is noise.
//!
//! Session 21, same machine kind (AMD EPYC, AVX2 only, a slow day: faer's
//! 2048^3 GEMM at 49-64 GFLOP/s on two threads). The head's 3x3 conv
//! (narrowing to 3 channels on 32-pixel rows) now runs by the direct
//! AVX2/FMA kernels of `narrow_conv`. At the eighth width (4 -> 3
//! channels) its output-side product had depth 4 and wrote 27 rows per
//! pixel that the shifted adds read back, and its VJP built an im2col of
//! 27 rows: perf (one thread, batch 512 in chunks of 32, call graphs) had
//! the two at about 29% of the decoder's samples. The kernels sum each output in
//! registers from a zero-padded copy of one sample, in faer's order, so
//! the bits are unchanged (unit test; the fast reproduction's files are
//! byte-identical). A first form that kept its register block in
//! run-time-sized arrays took 18% of that profile; with const-size blocks
//! (three output channels by 16 pixels forward, four input channels by 16
//! pixels in the VJP, each loaded vector used for all of them) 7.7%.
//! `examples/profile_step weights/vae-eighth.bin 512 reference 60 2`,
//! three alternated pairs: agent step 71.4-74.5 against 79.0-81.3 ms
//! (0.91); whole process (`... 40 2`, 8 pairs, wall median) 0.94
//! (0.90-0.98). The paper width does not change (its head has depth 32,
//! where faer's product was efficient): whole-process A/B at batch 256 in
//! chunks of 32, 8 pairs, 1.00 (0.91-1.10); at batch 1 on two threads 1.02
//! (0.91-1.12), noise.
//!
//! The same day, the 4x4 stride-2 transposed conv by direct AVX2/FMA
//! kernels (`direct_avx2`) where the CPU has no AVX-512 (which runs
//! `direct`): the forward by phases on 16-pixel rows (two vectors per
//! row, both column phases of two output channels per register tile),
//! the VJP from even/odd de-interleaved upstream rows on 8- and 16-pixel
//! rows (four or eight input channels per tile), every sum in faer's
//! order (unit test; a paper-width probe reproduction's `trials.csv` and
//! the fast reproduction's files identical). Session 14's AVX2 form had
//! been slower than im2col at the paper's 32 channels; these, in
//! `profile_layers 32 1 D` (alternated runs against the build before,
//! two at the eighth width, three at the others; a noisy host), took the
//! last block's forward / VJP from 0.018-0.021 / 0.018-0.022 to
//! 0.006-0.010 / 0.005-0.008 ms per sample at the eighth width (D = 8),
//! 0.16-0.22 / 0.18-0.22 to 0.13-0.16 / 0.14-0.16 at half width, 0.61-0.66
//! / 0.80-1.05 to 0.49-0.66 / 0.47-0.56 at the paper's; so
//! they take up to 32 channels (the VJP's depth limit is 512 = 16 x 32).
//! Whole-process A/B (8-10 pairs, wall median): eighth-width agent step
//! at batch 512 (`profile_step`) 0.91 (0.86-1.05); quarter 0.98
//! (0.92-1.06, measured with an 8-channel limit, before its block 2 VJP
//! joined); paper decoder at batch 256 in chunks of 32 (`profile_decoder
//! 256 4 2 1 32`) 0.94 (0.91-1.08); batch 1 on two threads 1.00
//! (0.75-1.13), noise.
//!
//! Where the quarter-width decoder (fast mode) spends its time (perf, batch
//! 512 in chunks of 32, two threads): the norms' backward 20% and forward
//! 13%, faer's micro-kernels 29%, the im2col/col2im and element-wise loops
//! (`par::for_each`) about 16%, upsampling 4%. With 8-32 channels a pixel's
//! norm touches a few values spread over as many rows, so the decoder is
//! bound by memory traffic (24-27% of GEMM in `cargo xtask bench`); a
//! five-minute fast mode at the paper's trial counts (about 11,700 agent
//! steps/s against the 5,700-6,200 measured) needs it about three times
//! faster, which these layers' layout does not offer.
//!
//! Sessions 22-23, same machine kind. Every layer norm now runs by
//! 16-pixel strips over rows staged into a buffer padded to an odd number
//! of strips (so a strip's rows do not alias in the caches): forward, the
//! mean, variance and `1/std` of 16 pixels stay in registers over the
//! channels (one pass per channel for each, instead of per-pixel arrays in
//! memory); backward, the sums of `g` and `g xhat` likewise, all 16 lanes
//! of a strip computed with fixed trip counts (a first form that looped
//! to the strip's real width was scalarised by the compiler and took the
//! norm backward from 13.5% to 19.4% of an eighth-width agent step; with
//! fixed trip counts 12.6%), while the input gradient is written row by
//! row (written by strips, its stores, 16 floats a power-of-two row
//! stride apart, conflicted in the caches: about a third of that loop at
//! the paper width, whose share of a paper-width agent step at batch 512
//! went from 9.6 and 8.4% to 8.3 and 7.2% in two alternated perf runs
//! when the rows came back). The backward's ReLU mask became a select of
//! products formed unconditionally (it was a masked load, about a quarter
//! of that loop's samples on this AMD host). Same bits: unit tests against
//! the per-pixel definitions through every entry point. Whole-process A/B
//! against the build before (8-10 pairs, wall median): eighth-width agent
//! step at batch 512, 0.96 (the mask), 0.95 (forward strips), 1.01
//! (backward strips, noise); paper decoder at batch 256 in chunks of 32
//! 0.95 and 1.01, at batch 1 0.90 and 0.93; the rows written back
//! against the strips, 0.97 at batch 256. The fast reproduction took
//! 4.6 min on a slow day (faer GEMM 53-61 GFLOP/s) and 2.8 min on a fast
//! one (GEMM 124-164 GFLOP/s), the files byte-identical. On the fast day
//! the paper decoder at batch 512 (the binary before the rows came back)
//! reached 81-91 GFLOP/s, 55-72% of the GEMM run just before each step
//! (54-73% of the run's own GEMM figure); on the slow day 48 GFLOP/s, 78%:
//! the decoder does not speed up with the host as much as the GEMM does,
//! its norms, im2col copies and element-wise passes being bound by memory.
//! Left for later: the norm forward still writes its outputs by strips,
//! and in a paper-width perf profile those strided stores are its hottest
//! instructions (the forward is about 5% of the agent step), so writing
//! them row by row, as the backward does, may pay there too.
//! `cargo xtask bench decoder` that fast day: chunked batch 256 at 67.6%
//! of GEMM (rounds 67/64/71, GEMM 131.8 GFLOP/s), batch 1 2.917 ms,
//! training 232.1 images/s; with the rows written back, four runs: chunked
//! 62.8, 62.2, 68.7, 60.3% of GEMM (GEMM 169.6, 180.0, 146.1, 142.9),
//! batch 1 1.985, 1.155, 2.595, 1.778 ms, training 328.6, 329.0, 252.5,
//! 249.8 images/s; `cargo xtask bench`, paper decoder at batch 512
//! against the GEMM run before each step, five runs: 67.3, 62.9, 59.8,
//! 62.6, 61.4% (740-871 agent steps/s). Tried and left: im2col products of at least
//! 128 columns (block 0's transposed-conv VJP in one chunk of 32 samples
//! instead of two of 16): whole-process A/B 0.93 on the paper decoder at
//! batch 256 in chunks (8 pairs, 0.75-1.07) but 1.04 (0.94-1.19) on the
//! paper-width agent step at batch 512 and no change in `profile_layers
//! 32 1 1`: noise.

use crate::chunked::{ChunkedDecoderWorkspace, DEFAULT_CHUNK};
use crate::nets::{DecoderWorkspace, Vae};
use crate::rng::Rng;
use crate::train::{TrainConfig, Trainer};
use crate::{Architecture, Result};
use faer::{Mat, Par};
use std::fmt;
use std::time::Instant;

/// What to measure.
#[derive(Clone, Debug)]
pub struct BenchConfig {
    /// Network (default: the paper's).
    pub arch: Architecture,
    /// Large batch size (default 256).
    pub batch: usize,
    /// Parallelism of the large-batch runs and of the GEMM reference.
    pub par_large: Par,
    /// Parallelism of the batch-1 run (two threads, as PyTorch's figure;
    /// a second batch-1 run on one thread is always reported beside it).
    pub par_small: Par,
    /// Minimum seconds spent per batch-1 measurement.
    pub min_seconds: f64,
    /// Repetitions of the large-batch forward/VJP and of the GEMM.
    pub reps: usize,
    /// Training steps timed (after one warm-up step).
    pub train_steps: usize,
    /// Samples per chunk of the chunked large-batch run
    /// ([`crate::chunked`], the path the agent uses).
    pub chunk: usize,
    /// GEMM size for the reference figure.
    pub gemm_n: usize,
    /// Rounds of (GEMM reference, chunked large batch) measured in turn;
    /// the report gives the round with the median ratio (the machines are
    /// noisy: a ratio from one round compares figures taken seconds apart).
    pub rounds: usize,
}

impl Default for BenchConfig {
    fn default() -> Self {
        BenchConfig {
            arch: Architecture::paper(),
            batch: 256,
            par_large: Par::rayon(2),
            par_small: Par::rayon(2),
            min_seconds: 1.0,
            reps: 3,
            train_steps: 3,
            chunk: DEFAULT_CHUNK,
            gemm_n: 2048,
            rounds: 3,
        }
    }
}

/// Measured figures (times are per sample).
#[derive(Clone, Debug)]
pub struct BenchReport {
    /// Network measured.
    pub arch: Architecture,
    /// Large batch size.
    pub batch: usize,
    /// Forward MACs per sample.
    pub macs_per_sample: u64,
    /// Batch 1: forward, ms (median over the timed calls).
    pub b1_forward_ms: f64,
    /// Batch 1: input VJP, ms (median over the timed calls).
    pub b1_vjp_ms: f64,
    /// Batch 1: forward + VJP, ms, median over the timed calls (each call
    /// a forward then its VJP, as the agent steps).
    pub b1_median_total_ms: f64,
    /// Batch 1: forward + VJP, ms, mean over the same calls.
    pub b1_mean_total_ms: f64,
    /// Number of timed batch-1 calls.
    pub b1_calls: usize,
    /// Threads of the batch-1 run.
    pub b1_threads: usize,
    /// Batch 1 on one thread (`Par::Seq`): forward + VJP, ms (median over
    /// calls timed as for [`BenchReport::b1_median_total_ms`]).
    pub b1_seq_total_ms: f64,
    /// Large batch: forward, ms per sample.
    pub bn_forward_ms: f64,
    /// Large batch: input VJP, ms per sample.
    pub bn_vjp_ms: f64,
    /// Samples per chunk of the chunked run.
    pub chunk: usize,
    /// Large batch in whole-network chunks (one chunk per core, as the
    /// agent runs it): forward, ms per sample.
    pub bn_chunked_forward_ms: f64,
    /// The same: input VJP, ms per sample.
    pub bn_chunked_vjp_ms: f64,
    /// Every one-thread round's (GEMM GFLOP/s on one thread, chunked
    /// forward + VJP ms per sample on one thread): one core against one
    /// core, beside the two-core [`BenchReport::rounds`] the target uses.
    pub seq_rounds: Vec<(f64, f64)>,
    /// Training images per second at the large batch.
    pub train_images_per_s: f64,
    /// faer f32 GEMM GFLOP/s (n x n x n), of the median round.
    pub gemm_gflops: f64,
    /// Every round's (GEMM GFLOP/s, chunked forward + VJP ms per sample).
    pub rounds: Vec<(f64, f64)>,
}

impl BenchReport {
    /// Batch-1 forward + VJP, ms: the median over the timed calls (the
    /// figure the target uses; unlike a mean, it does not move with a few
    /// calls that other tenants of the machine preempt).
    pub fn b1_total_ms(&self) -> f64 {
        self.b1_median_total_ms
    }
    /// Large-batch forward + VJP, ms per sample.
    pub fn bn_total_ms(&self) -> f64 {
        self.bn_forward_ms + self.bn_vjp_ms
    }
    fn gflops(&self, ms: f64) -> f64 {
        2.0 * 2.0 * self.macs_per_sample as f64 / (ms * 1e-3) / 1e9
    }
    /// Chunked large-batch forward + VJP, ms per sample.
    pub fn bn_chunked_total_ms(&self) -> f64 {
        self.bn_chunked_forward_ms + self.bn_chunked_vjp_ms
    }
    /// Chunked large-batch forward + VJP GFLOP/s (the figure the targets use).
    pub fn bn_chunked_gflops(&self) -> f64 {
        self.gflops(self.bn_chunked_total_ms())
    }
    /// Every round's chunked large-batch GFLOP/s over that round's GEMM
    /// GFLOP/s (the reported figures are the median round's).
    pub fn round_ratios(&self) -> Vec<f64> {
        self.ratios(&self.rounds)
    }
    /// The same for the one-thread rounds ([`BenchReport::seq_rounds`]).
    pub fn seq_round_ratios(&self) -> Vec<f64> {
        self.ratios(&self.seq_rounds)
    }
    fn ratios(&self, rounds: &[(f64, f64)]) -> Vec<f64> {
        rounds.iter().map(|&(g, ms)| self.gflops(ms) / g).collect()
    }
    /// The one-thread round with the median ratio (NaN figures if there
    /// are no rounds; [`run`] always measures at least one).
    fn seq_median(&self) -> (f64, f64) {
        let costs: Vec<f64> = self.seq_rounds.iter().map(|&(g, ms)| g * ms).collect();
        median_index(&costs).map_or((f64::NAN, f64::NAN), |i| self.seq_rounds[i])
    }
    /// GEMM GFLOP/s on one thread, of the one-thread round with the median
    /// ratio.
    pub fn seq_gemm_gflops(&self) -> f64 {
        self.seq_median().0
    }
    /// Large batch in chunks on one thread (`Par::Seq`): forward + VJP, ms
    /// per sample, of the same round (shows how much the second core adds,
    /// and is robust to a busy machine).
    pub fn bn_seq_total_ms(&self) -> f64 {
        self.seq_median().1
    }
    /// Batch-1 forward + VJP GFLOP/s.
    pub fn b1_gflops(&self) -> f64 {
        self.gflops(self.b1_total_ms())
    }
    /// Large-batch forward + VJP GFLOP/s.
    pub fn bn_gflops(&self) -> f64 {
        self.gflops(self.bn_total_ms())
    }
}

/// PyTorch 2 (2 threads) on the project machine, paper-size decoder:
/// forward-plus-VJP ms per sample at batch 256 and at batch 1, and training
/// images/s at batch 256 (figures from the decoder issue).
pub const PYTORCH_REFERENCE: (f64, f64, f64) = (4.09, 14.6, 119.0);

/// Targets of the decoder issue: batch-256 forward + VJP at >= 60% of the
/// GEMM figure, batch-1 forward + VJP <= 2.5 ms, training >= 200 images/s.
pub const TARGETS: (f64, f64, f64) = (0.60, 2.5, 200.0);

impl fmt::Display for BenchReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let g = self.gemm_gflops;
        writeln!(f, "decoder benchmark: {}", self.arch)?;
        writeln!(
            f,
            "  forward MACs per sample        {:.2} M (VJP the same again)",
            self.macs_per_sample as f64 / 1e6
        )?;
        writeln!(
            f,
            "  batch 1 ({} thread{}): forward {:.3} ms + VJP {:.3} ms; together {:.3} ms/sample  ({:.1} GFLOP/s, {:.0}% of GEMM)",
            self.b1_threads,
            if self.b1_threads == 1 { "" } else { "s" },
            self.b1_forward_ms,
            self.b1_vjp_ms,
            self.b1_total_ms(),
            self.b1_gflops(),
            100.0 * self.b1_gflops() / g
        )?;
        writeln!(
            f,
            "    (medians of {} calls, each a forward then its VJP; their mean {:.3} ms)",
            self.b1_calls, self.b1_mean_total_ms
        )?;
        writeln!(
            f,
            "  batch {}: forward {:.3} ms + VJP {:.3} ms = {:.3} ms/sample  ({:.1} GFLOP/s, {:.0}% of GEMM)",
            self.batch,
            self.bn_forward_ms,
            self.bn_vjp_ms,
            self.bn_total_ms(),
            self.bn_gflops(),
            100.0 * self.bn_gflops() / g
        )?;
        writeln!(
            f,
            "  batch {} in chunks of {} (one per core): forward {:.3} ms + VJP {:.3} ms = {:.3} ms/sample  ({:.1} GFLOP/s, {} of GEMM)",
            self.batch,
            self.chunk,
            self.bn_chunked_forward_ms,
            self.bn_chunked_vjp_ms,
            self.bn_chunked_total_ms(),
            self.bn_chunked_gflops(),
            percent_toward_zero(self.bn_chunked_gflops() / g)
        )?;
        if self.rounds.len() > 1 {
            writeln!(
                f,
                "    (median of {} rounds, each against its own GEMM figure: {})",
                self.rounds.len(),
                percents(&self.round_ratios())
            )?;
        }
        writeln!(
            f,
            "  batch 1 on one thread: {:.3} ms/sample  ({:.1} GFLOP/s)",
            self.b1_seq_total_ms,
            self.gflops(self.b1_seq_total_ms)
        )?;
        let (seq_gemm, seq_ms) = self.seq_median();
        let seq_gflops = self.gflops(seq_ms);
        writeln!(
            f,
            "  batch {} in chunks of {} on one thread: {:.3} ms/sample  ({:.1} GFLOP/s, {:.0}% of faer's one-thread GEMM, {:.1} GFLOP/s)",
            self.batch,
            self.chunk,
            seq_ms,
            seq_gflops,
            100.0 * seq_gflops / seq_gemm,
            seq_gemm
        )?;
        writeln!(
            f,
            "    (one core against one core, not the target; median of {} rounds: {})",
            self.seq_rounds.len(),
            percents(&self.seq_round_ratios())
        )?;
        writeln!(
            f,
            "  training at batch {}: {:.1} images/s",
            self.batch, self.train_images_per_s
        )?;
        writeln!(f, "  faer f32 GEMM reference:       {:.1} GFLOP/s", g)?;
        let (pt_bn, pt_b1, pt_train) = PYTORCH_REFERENCE;
        writeln!(
            f,
            "  vs PyTorch (2 threads): batch {} (chunked) x{:.2}, batch 1 x{:.2}, training x{:.2} (higher = faster)",
            self.batch,
            pt_bn / self.bn_chunked_total_ms(),
            pt_b1 / self.b1_total_ms(),
            self.train_images_per_s / pt_train
        )?;
        let (t_frac, t_b1, t_train) = TARGETS;
        let mark = |ok: bool| if ok { "met" } else { "not met" };
        let ratio = self.bn_chunked_gflops() / g;
        write!(
            f,
            "  targets: batch {} (chunked) >= {:.0}% of GEMM ({}: {}), batch 1 <= {} ms ({:.3} ms: {}), training >= {} img/s ({:.1}: {})",
            self.batch,
            100.0 * t_frac,
            percent_toward_zero(ratio),
            mark(ratio >= t_frac),
            t_b1,
            self.b1_total_ms(),
            mark(self.b1_total_ms() <= t_b1),
            t_train,
            self.train_images_per_s,
            mark(self.train_images_per_s >= t_train)
        )
    }
}

/// A ratio as a percentage with one decimal, rounded toward zero, so that
/// a figure just below a target (59.96% against 60%) never prints as the
/// target itself: what is printed is met exactly when the figure is
/// (for targets that are whole tenths of a percent).
pub fn percent_toward_zero(ratio: f64) -> String {
    format!("{:.1}%", (1000.0 * ratio).trunc() / 10.0)
}

/// Ratios as whole percentages, rounded toward zero as
/// [`percent_toward_zero`] (so a round listed beside a median never reads
/// higher than it), comma-separated.
pub fn percents(ratios: &[f64]) -> String {
    let each: Vec<String> = ratios
        .iter()
        .map(|r| format!("{:.0}%", (100.0 * r).trunc()))
        .collect();
    each.join(", ")
}

/// Seconds per call of `f` over `reps` calls after one warm-up call.
fn time<F: FnMut() -> Result<()>>(reps: usize, mut f: F) -> Result<f64> {
    f()?; // warm-up (sizes the workspaces)
    let reps = reps.max(1);
    let start = Instant::now();
    for _ in 0..reps {
        f()?;
    }
    Ok(start.elapsed().as_secs_f64() / reps as f64)
}

/// Seeded latents and upstream gradients of `batch` samples, and the
/// buffers for the decoder's outputs.
struct DecoderInputs {
    z: Vec<f32>,
    g: Vec<f32>,
    out: Vec<f32>,
    gz: Vec<f32>,
}

impl DecoderInputs {
    fn new(a: &Architecture, batch: usize) -> Self {
        let mut rng = Rng::new(1);
        DecoderInputs {
            z: (0..batch * a.latent).map(|_| rng.normal() as f32).collect(),
            g: (0..batch * a.image_len())
                .map(|_| rng.normal() as f32)
                .collect(),
            out: vec![0.0f32; batch * a.image_len()],
            gz: vec![0.0f32; batch * a.latent],
        }
    }
}

/// Batch-1 calls timed one by one, each a forward then its VJP.
struct CallTimes {
    forward_median_s: f64,
    vjp_median_s: f64,
    total_median_s: f64,
    total_mean_s: f64,
    calls: usize,
}

/// Times batch-1 calls (a forward, then its input VJP, as the agent steps)
/// one by one, for at least `min_seconds` and `min_calls` calls after one
/// warm-up call.
fn time_batch1_calls(
    vae: &Vae<f32>,
    par: Par,
    min_seconds: f64,
    min_calls: usize,
) -> Result<CallTimes> {
    let DecoderInputs {
        z,
        g,
        mut out,
        mut gz,
    } = DecoderInputs::new(&vae.arch, 1);
    let d = &vae.decoder;
    let mut ws = DecoderWorkspace::new(par);
    // (forward + input VJP only, as the agent runs it)
    ws.set_input_vjp_only(true);
    d.forward(&z, 1, &mut ws, &mut out)?;
    d.vjp_input(&mut ws, &g, &mut gz)?;
    let (mut fwd, mut vjp) = (Vec::new(), Vec::new());
    let start = Instant::now();
    while fwd.len() < min_calls.max(1) || start.elapsed().as_secs_f64() < min_seconds {
        let t0 = Instant::now();
        d.forward(&z, 1, &mut ws, &mut out)?;
        let t1 = Instant::now();
        d.vjp_input(&mut ws, &g, &mut gz)?;
        let t2 = Instant::now();
        fwd.push((t1 - t0).as_secs_f64());
        vjp.push((t2 - t1).as_secs_f64());
    }
    let mut total: Vec<f64> = fwd.iter().zip(&vjp).map(|(f, v)| f + v).collect();
    let total_mean_s = total.iter().sum::<f64>() / total.len() as f64;
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    Ok(CallTimes {
        forward_median_s: median(&mut fwd),
        vjp_median_s: median(&mut vjp),
        total_median_s: median(&mut total),
        total_mean_s,
        calls: total.len(),
    })
}

/// Times `batch`-sample forward and VJP, in one pass or (with `chunk`) in
/// whole-network chunks; returns (forward s, VJP s) per call.
fn time_decoder(
    vae: &Vae<f32>,
    batch: usize,
    par: Par,
    chunk: Option<usize>,
    reps: usize,
) -> Result<(f64, f64)> {
    let DecoderInputs {
        z,
        g,
        mut out,
        mut gz,
    } = DecoderInputs::new(&vae.arch, batch);
    let d = &vae.decoder;
    if let Some(c) = chunk {
        let mut ws = ChunkedDecoderWorkspace::new(par, c)?;
        let tf = time(reps, || d.forward_chunked(&z, batch, &mut ws, &mut out))?;
        let tv = time(reps, || d.vjp_input_chunked(&mut ws, &g, &mut gz))?;
        return Ok((tf, tv));
    }
    let mut ws = DecoderWorkspace::new(par);
    // (forward + input VJP only, as the agent runs it)
    ws.set_input_vjp_only(true);
    let tf = time(reps, || d.forward(&z, batch, &mut ws, &mut out))?;
    let tv = time(reps, || d.vjp_input(&mut ws, &g, &mut gz))?;
    Ok((tf, tv))
}

/// faer f32 GEMM GFLOP/s on `n x n x n`.
pub fn gemm_gflops(n: usize, par: Par, reps: usize) -> f64 {
    let a = Mat::<f32>::from_fn(n, n, |i, j| ((i * 7 + j * 3) % 11) as f32 * 0.1);
    let b = Mat::<f32>::from_fn(n, n, |i, j| ((i * 5 + j) % 13) as f32 * 0.1);
    let mut c = Mat::<f32>::zeros(n, n);
    faer::linalg::matmul::matmul(
        c.as_mut(),
        faer::Accum::Replace,
        a.as_ref(),
        b.as_ref(),
        1.0,
        par,
    );
    let start = Instant::now();
    for _ in 0..reps.max(1) {
        faer::linalg::matmul::matmul(
            c.as_mut(),
            faer::Accum::Replace,
            a.as_ref(),
            b.as_ref(),
            1.0,
            par,
        );
    }
    let t = start.elapsed().as_secs_f64() / reps.max(1) as f64;
    2.0 * (n as f64).powi(3) / t / 1e9
}

/// Index of the round whose decoder-to-GEMM ratio is the median, given
/// each round's `decoder seconds x GEMM GFLOP/s` (the ratio is
/// proportional to its inverse); `None` if there are no rounds.
fn median_index(costs: &[f64]) -> Option<usize> {
    let mut order: Vec<usize> = (0..costs.len()).collect();
    order.sort_by(|&i, &j| costs[j].total_cmp(&costs[i]));
    order.get(order.len() / 2).copied()
}

/// Runs the benchmark.
pub fn run(cfg: &BenchConfig) -> Result<BenchReport> {
    let a = &cfg.arch;
    let vae = Vae::<f32>::random(a, &mut Rng::new(0))?;
    let b1 = time_batch1_calls(&vae, cfg.par_small, cfg.min_seconds, 5)?;
    let b1_seq = time_batch1_calls(&vae, Par::Seq, cfg.min_seconds, 5)?;
    let (fnn, vn) = time_decoder(&vae, cfg.batch, cfg.par_large, None, cfg.reps)?;
    let bn = cfg.batch as f64;
    // (GEMM GFLOP/s, chunked forward s, chunked VJP s) per round
    let mut rounds = Vec::with_capacity(cfg.rounds.max(1));
    for _ in 0..cfg.rounds.max(1) {
        let g = gemm_gflops(cfg.gemm_n, cfg.par_large, cfg.reps);
        let (fc, vc) = time_decoder(&vae, cfg.batch, cfg.par_large, Some(cfg.chunk), cfg.reps)?;
        rounds.push((g, fc, vc));
    }
    let costs: Vec<f64> = rounds.iter().map(|&(g, f, v)| g * (f + v)).collect();
    // at least one round (rounds.max(1) above)
    let (gemm, fc, vc) = rounds[median_index(&costs).unwrap_or(0)];
    // the same rounds with one thread for both: (GEMM GFLOP/s, ms per sample)
    let mut seq_rounds = Vec::with_capacity(cfg.rounds.max(1));
    for _ in 0..cfg.rounds.max(1) {
        let g = gemm_gflops(cfg.gemm_n, Par::Seq, cfg.reps);
        let (f, v) = time_decoder(&vae, cfg.batch, Par::Seq, Some(cfg.chunk), cfg.reps.min(2))?;
        seq_rounds.push((g, (f + v) * 1e3 / cfg.batch as f64));
    }
    // training
    let mut tc = TrainConfig::reference(a.latent);
    tc.batch_size = cfg.batch;
    let mut trainer = Trainer::from_vae(vae, tc, cfg.par_large)?;
    let mut rng = Rng::new(2);
    let images: Vec<f32> = (0..cfg.batch * a.image_len())
        .map(|_| rng.uniform() as f32)
        .collect();
    let labels: Vec<f32> = (0..cfg.batch * a.latent)
        .map(|_| rng.normal() as f32)
        .collect();
    let tt = time(cfg.train_steps, || {
        trainer.step(&images, &labels).map(|_| ())
    })?;
    Ok(BenchReport {
        arch: a.clone(),
        batch: cfg.batch,
        macs_per_sample: a.decoder_macs(),
        b1_forward_ms: b1.forward_median_s * 1e3,
        b1_vjp_ms: b1.vjp_median_s * 1e3,
        b1_median_total_ms: b1.total_median_s * 1e3,
        b1_mean_total_ms: b1.total_mean_s * 1e3,
        b1_calls: b1.calls,
        b1_threads: crate::par::threads(cfg.par_small),
        b1_seq_total_ms: b1_seq.total_median_s * 1e3,
        bn_forward_ms: fnn * 1e3 / bn,
        bn_vjp_ms: vn * 1e3 / bn,
        chunk: cfg.chunk,
        bn_chunked_forward_ms: fc * 1e3 / bn,
        bn_chunked_vjp_ms: vc * 1e3 / bn,
        seq_rounds,
        train_images_per_s: bn / tt,
        gemm_gflops: gemm,
        rounds: rounds
            .iter()
            .map(|&(g, f, v)| (g, (f + v) * 1e3 / bn))
            .collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A bench of a tiny decoder with `rounds` rounds (seconds to run).
    fn tiny_bench(rounds: usize) -> BenchConfig {
        BenchConfig {
            arch: Architecture::new(vec![4, 4, 8], 8, 8).unwrap(),
            batch: 4,
            min_seconds: 0.0,
            reps: 1,
            train_steps: 1,
            chunk: 2,
            gemm_n: 64,
            rounds,
            ..BenchConfig::default()
        }
    }

    #[test]
    fn percentages_just_below_a_target_do_not_print_as_the_target() {
        assert_eq!(percent_toward_zero(0.59996), "59.9%");
        assert_eq!(percent_toward_zero(0.6), "60.0%");
        assert_eq!(percent_toward_zero(0.60049), "60.0%");
        assert_eq!(percent_toward_zero(0.123456), "12.3%");
        assert_eq!(percent_toward_zero(1.0), "100.0%");
        assert_eq!(percents(&[0.59996, 0.6, 0.705]), "59%, 60%, 70%");
    }

    /// The targets line prints each figure beside its verdict, and a
    /// chunked ratio of 59.96% reads as below 60%, not as "60% (not met)".
    #[test]
    fn targets_line_shows_the_figure_it_judges() {
        let mut r = run(&tiny_bench(1)).unwrap();
        let targets = |r: &BenchReport| {
            r.to_string()
                .lines()
                .find(|l| l.contains("targets:"))
                .map(str::to_owned)
                .unwrap()
        };
        r.gemm_gflops = r.bn_chunked_gflops() / 0.59996;
        let below = targets(&r);
        assert!(below.contains("of GEMM (59.9%: not met)"), "{below}");
        r.gemm_gflops = r.bn_chunked_gflops() / 0.6125;
        let above = targets(&r);
        assert!(above.contains("of GEMM (61.2%: met)"), "{above}");
        let b1 = format!("({:.3} ms: ", r.b1_total_ms());
        assert!(above.contains(&b1), "{above}");
    }

    /// A tiny bench run: every figure positive and finite, the reported
    /// GEMM figure one of the rounds', and the rounds listed.
    #[test]
    fn bench_report_of_a_small_decoder() {
        let r = run(&tiny_bench(3)).unwrap();
        for v in [
            r.b1_total_ms(),
            r.b1_seq_total_ms,
            r.bn_total_ms(),
            r.bn_chunked_total_ms(),
            r.bn_seq_total_ms(),
            r.train_images_per_s,
            r.gemm_gflops,
        ] {
            assert!(v.is_finite() && v > 0.0, "figure {v}");
        }
        assert_eq!(r.rounds.len(), 3);
        // one core against one core: three rounds, the reported figure the
        // median round's, its GEMM one of the rounds'
        assert_eq!(r.seq_rounds.len(), 3);
        let mut seq = r.seq_round_ratios();
        seq.sort_by(f64::total_cmp);
        let seq_reported = r.gflops(r.bn_seq_total_ms()) / r.seq_gemm_gflops();
        assert!(
            (seq_reported - seq[1]).abs() <= 1e-12 * seq[1],
            "reported {seq_reported}, rounds {seq:?}"
        );
        assert!(r.seq_rounds.iter().any(|&(g, _)| g == r.seq_gemm_gflops()));
        assert!(r.rounds.iter().any(|&(g, _)| g == r.gemm_gflops));
        // the reported ratio is the median of the rounds' ratios
        let mut ratios = r.round_ratios();
        ratios.sort_by(f64::total_cmp);
        let reported = r.bn_chunked_gflops() / r.gemm_gflops;
        assert!(
            (reported - ratios[1]).abs() <= 1e-12 * ratios[1],
            "reported {reported}, rounds {ratios:?}"
        );
        let text = r.to_string();
        assert!(text.contains("median of 3 rounds"), "{text}");
        assert!(text.contains("batch 1 (2 threads)"), "{text}");
        assert!(text.contains("of faer's one-thread GEMM"), "{text}");
        // batch 1: medians of at least 5 timed calls, and their mean
        assert!(r.b1_calls >= 5, "{} calls", r.b1_calls);
        assert!(r.b1_mean_total_ms.is_finite() && r.b1_mean_total_ms > 0.0);
        assert!(
            text.contains(&format!("medians of {} calls", r.b1_calls)),
            "{text}"
        );
    }
}
