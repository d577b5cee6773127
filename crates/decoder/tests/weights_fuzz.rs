//! Structured fuzzing of the weights loader. A small valid file is parsed
//! into its fields (header, varint lengths and sizes, text, tensor values),
//! each case mutates some of them and recomputes the header length and the
//! checksum so that the mutation reaches the payload parser. Every case must
//! give `Ok` with finite tensors or an `Err` with a plain, non-empty message,
//! without any single allocation above `ALLOC_LIMIT` during the load.
//!
//! A counting global allocator records the largest allocation made on the
//! loading thread while a load runs.

use aif_decoder::rng::Rng;
use aif_decoder::weights::{
    encode_container, fnv1a64, Metadata, TensorRecord, WeightsPayload, HEADER_LEN, KIND_CHECKPOINT,
    KIND_WEIGHTS, MAX_PARAMS, MAX_WIDTH,
};
use aif_decoder::{Architecture, Error, Vae};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::{Path, PathBuf};

/// Largest single allocation a load may make.
const ALLOC_LIMIT: usize = 64 << 20;
/// Number of fuzz cases.
const CASES: usize = 40_000;
/// Seed of all randomness in this file.
const SEED: u64 = 0x5eed_f00d;

struct Counting;

thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

fn note(size: usize) {
    let _ = ARMED.try_with(|armed| {
        if armed.get() {
            let _ = LARGEST.try_with(|l| l.set(l.get().max(size)));
        }
    });
}

// SAFETY: every method forwards its arguments unchanged to `System`; `note`
// only touches const-initialised thread-local `Cell`s (via `try_with`) and
// never allocates.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        // SAFETY: the caller upholds `alloc`'s contract for `layout`,
        // which we pass to `System` unchanged.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        // SAFETY: the caller upholds `alloc_zeroed`'s contract for
        // `layout`, which we pass to `System` unchanged.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` was allocated by `System` (every allocation is
        // forwarded there) with this same `layout`.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size);
        // SAFETY: `ptr` was allocated by `System` with `layout` (all
        // allocations are forwarded there); the caller guarantees `new_size`.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Runs `f` and returns its result with the largest allocation it made on
/// this thread.
fn largest_allocation<R>(f: impl FnOnce() -> R) -> (R, usize) {
    LARGEST.with(|l| l.set(0));
    ARMED.with(|a| a.set(true));
    let r = f();
    ARMED.with(|a| a.set(false));
    (r, LARGEST.with(|l| l.get()))
}

// ------------------------------------------------------------ the format

fn read_varint(b: &[u8], at: usize) -> (u64, usize) {
    let le = |n: usize| {
        let mut v = 0u64;
        for (i, &byte) in b[at + 1..at + 1 + n].iter().enumerate() {
            v |= (byte as u64) << (8 * i);
        }
        v
    };
    match b[at] {
        t @ 0..=250 => (t as u64, 1),
        251 => (le(2), 3),
        252 => (le(4), 5),
        253 => (le(8), 9),
        t => panic!("unexpected varint tag {t} in the base file"),
    }
}

fn varint(v: u64) -> Vec<u8> {
    if v < 251 {
        vec![v as u8]
    } else if v <= u16::MAX as u64 {
        let mut o = vec![251];
        o.extend_from_slice(&(v as u16).to_le_bytes());
        o
    } else if v <= u32::MAX as u64 {
        let mut o = vec![252];
        o.extend_from_slice(&(v as u32).to_le_bytes());
        o
    } else {
        let mut o = vec![253];
        o.extend_from_slice(&v.to_le_bytes());
        o
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Role {
    WidthsLen,
    Width,
    Hidden,
    Latent,
    ImageChannels,
    MetaLen,
    StrLen,
    TensorsLen,
    ShapeLen,
    Dim,
    DataLen,
}

/// Byte ranges (within the payload) of the fields of a weights payload.
struct Fields {
    varints: Vec<(Role, usize, usize)>,
    texts: Vec<(usize, usize)>,
    /// Start of every f32 value, with its tensor's name.
    floats: Vec<(usize, String)>,
    arch_end: usize,
}

fn layout(p: &[u8]) -> Fields {
    let mut l = Fields {
        varints: vec![],
        texts: vec![],
        floats: vec![],
        arch_end: 0,
    };
    let mut at = 0;
    let var = |l: &mut Fields, at: &mut usize, role: Role| {
        let (v, n) = read_varint(p, *at);
        l.varints.push((role, *at, *at + n));
        *at += n;
        v as usize
    };
    let text = |l: &mut Fields, at: &mut usize, n: usize| {
        l.texts.push((*at, *at + n));
        let s = String::from_utf8(p[*at..*at + n].to_vec()).unwrap();
        *at += n;
        s
    };
    let widths = var(&mut l, &mut at, Role::WidthsLen);
    for _ in 0..widths {
        var(&mut l, &mut at, Role::Width);
    }
    var(&mut l, &mut at, Role::Hidden);
    var(&mut l, &mut at, Role::Latent);
    var(&mut l, &mut at, Role::ImageChannels);
    l.arch_end = at;
    let entries = var(&mut l, &mut at, Role::MetaLen);
    for _ in 0..2 * entries {
        let n = var(&mut l, &mut at, Role::StrLen);
        text(&mut l, &mut at, n);
    }
    let tensors = var(&mut l, &mut at, Role::TensorsLen);
    for _ in 0..tensors {
        let n = var(&mut l, &mut at, Role::StrLen);
        let name = text(&mut l, &mut at, n);
        let dims = var(&mut l, &mut at, Role::ShapeLen);
        for _ in 0..dims {
            var(&mut l, &mut at, Role::Dim);
        }
        let values = var(&mut l, &mut at, Role::DataLen);
        for _ in 0..values {
            l.floats.push((at, name.clone()));
            at += 4;
        }
    }
    assert_eq!(at, p.len(), "layout walk must cover the payload");
    l
}

/// Header plus payload, with the header's length and checksum recomputed.
fn seal(header: &[u8], payload: &[u8]) -> Vec<u8> {
    let mut f = header[..HEADER_LEN].to_vec();
    f[16..24].copy_from_slice(&(payload.len() as u64).to_le_bytes());
    f[24..32].copy_from_slice(&fnv1a64(payload).to_le_bytes());
    f.extend_from_slice(payload);
    f
}

fn small_arch() -> Architecture {
    Architecture::new(vec![4, 8, 8], 8, 8).unwrap()
}

fn base() -> (Vae<f32>, Vec<u8>) {
    let vae = Vae::<f32>::random(&small_arch(), &mut Rng::new(SEED)).unwrap();
    let mut meta = Metadata::new();
    meta.insert("seed".into(), SEED.to_string());
    meta.insert("command".into(), "weights_fuzz".into());
    let bytes = vae.to_weights_bytes(&meta).unwrap();
    (vae, bytes)
}

/// A value for a varint field: boundaries, neighbours and huge counts.
fn hostile_value(rng: &mut Rng, orig: u64) -> u64 {
    match rng.below(12) {
        0 => 0,
        1 => 1,
        2 => orig.wrapping_add(1),
        3 => orig.wrapping_sub(1),
        4 => orig.wrapping_mul(2),
        5 => 1u64 << rng.below(64),
        6 => 1_000_000_000_000,
        7 => u64::MAX,
        8 => u32::MAX as u64,
        9 => (MAX_WIDTH + 1) as u64,
        10 => 16384,
        _ => rng.next_u64() >> rng.below(64),
    }
}

/// Encodings a varint decoder must refuse or read carefully.
fn odd_varint(rng: &mut Rng, v: u64) -> Vec<u8> {
    match rng.below(4) {
        // 8-byte form of a small value
        0 => {
            let mut o = vec![253];
            o.extend_from_slice(&v.to_le_bytes());
            o
        }
        // u128 tag (out of range for a length)
        1 => {
            let mut o = vec![254];
            o.extend_from_slice(&(v as u128 | 1 << 100).to_le_bytes());
            o
        }
        // reserved tag
        2 => vec![255],
        // tag without its bytes
        _ => vec![251 + rng.below(3) as u8],
    }
}

fn random_arch_bytes(rng: &mut Rng) -> Vec<u8> {
    let pick = |rng: &mut Rng| -> u64 {
        let v = [
            0,
            1,
            2,
            3,
            4,
            8,
            512,
            MAX_WIDTH as u64,
            MAX_WIDTH as u64 + 1,
            16384,
            16385,
            1 << 40,
            u64::MAX,
        ];
        v[rng.below(v.len())]
    };
    let n = if rng.below(4) == 0 {
        rng.below(12)
    } else {
        2 + rng.below(7)
    };
    let mut o = varint(n as u64);
    for _ in 0..n {
        o.extend(varint(pick(rng)));
    }
    for _ in 0..3 {
        o.extend(varint(if rng.below(2) == 0 { pick(rng) } else { 3 }));
    }
    o
}

struct Case {
    bytes: Vec<u8>,
    /// Tensors whose values were made non-finite (the load must fail).
    poisoned: Vec<String>,
    what: &'static str,
}

/// More damage that needs no layout: flips, cuts, insertions, and a
/// resealed header.
fn damage_more(rng: &mut Rng, bytes: &[u8]) -> Vec<u8> {
    let mut p = bytes[HEADER_LEN..].to_vec();
    for _ in 0..1 + rng.below(3) {
        match rng.below(3) {
            0 if !p.is_empty() => {
                let at = rng.below(p.len());
                p[at] ^= 1 + rng.below(255) as u8;
            }
            1 if !p.is_empty() => {
                let s = rng.below(p.len());
                let e = (s + 1 + rng.below(16)).min(p.len());
                p.drain(s..e);
            }
            _ => {
                let at = rng.below(p.len() + 1);
                let n = 1 + rng.below(16);
                let ins: Vec<u8> = (0..n).map(|_| rng.next_u64() as u8).collect();
                p.splice(at..at, ins);
            }
        }
    }
    seal(bytes, &p)
}

fn mutate(rng: &mut Rng, bytes: &[u8], l: &Fields) -> Case {
    let header = &bytes[..HEADER_LEN];
    let payload = &bytes[HEADER_LEN..];
    let mut p = payload.to_vec();
    let mut poisoned = vec![];
    let what;
    match rng.below(11) {
        0 => {
            // one header field, payload untouched (the checksum covers only
            // the payload, so it stays valid unless it is the field)
            let mut f = bytes.to_vec();
            let (at, n) = [(0, 8), (8, 4), (12, 4), (16, 8), (24, 8)][rng.below(5)];
            let v = hostile_value(rng, 0);
            let b = v.to_le_bytes();
            f[at..at + n].copy_from_slice(&b[..n]);
            if rng.below(3) == 0 {
                f[at + rng.below(n)] ^= 1 << rng.below(8);
            }
            return Case {
                bytes: f,
                poisoned,
                what: "header field",
            };
        }
        1 | 2 => {
            // one varint field (a length, count or size)
            let (_, s, e) = l.varints[rng.below(l.varints.len())];
            let (orig, _) = read_varint(&p, s);
            let new = if rng.below(8) == 0 {
                odd_varint(rng, orig)
            } else {
                varint(hostile_value(rng, orig))
            };
            p.splice(s..e, new);
            what = "varint field";
        }
        3 => {
            // tensor values: NaN, infinities, extreme finite values
            let mut written = vec![];
            for _ in 0..1 + rng.below(3) {
                let k = rng.below(l.floats.len());
                let v = [
                    f32::NAN,
                    -f32::NAN,
                    f32::INFINITY,
                    f32::NEG_INFINITY,
                    f32::MAX,
                    f32::MIN_POSITIVE / 2.0,
                    -0.0,
                ][rng.below(7)];
                let at = l.floats[k].0;
                p[at..at + 4].copy_from_slice(&v.to_le_bytes());
                written.push(k);
            }
            // a NaN with other payload bits
            if rng.below(4) == 0 {
                let k = rng.below(l.floats.len());
                let bits = 0x7f80_0000 | (1 + rng.below(0x7f_ffff) as u32);
                let at = l.floats[k].0;
                p[at..at + 4].copy_from_slice(&bits.to_le_bytes());
                written.push(k);
            }
            // a later write may have replaced an earlier non-finite one
            for k in written {
                let (at, name) = &l.floats[k];
                let mut b = [0u8; 4];
                b.copy_from_slice(&p[*at..*at + 4]);
                if !f32::from_le_bytes(b).is_finite() {
                    poisoned.push(name.clone());
                }
            }
            what = "tensor values";
        }
        4 => {
            // truncation, the header's length following it
            p.truncate(rng.below(p.len()));
            what = "truncation";
        }
        5 => {
            // extension by random bytes or a copy of a piece of the payload
            if rng.below(2) == 0 {
                for _ in 0..1 + rng.below(64) {
                    p.push(rng.next_u64() as u8);
                }
            } else {
                let s = rng.below(p.len());
                let e = (s + 1 + rng.below(256)).min(p.len());
                let piece = p[s..e].to_vec();
                let at = rng.below(p.len() + 1);
                p.splice(at..at, piece);
            }
            what = "extension";
        }
        6 => {
            // byte flips anywhere in the payload
            for _ in 0..1 + rng.below(4) {
                let at = rng.below(p.len());
                p[at] ^= 1 + rng.below(255) as u8;
            }
            what = "byte flips";
        }
        7 => {
            // deletion of a run of bytes
            let s = rng.below(p.len());
            let e = (s + 1 + rng.below(64)).min(p.len());
            p.drain(s..e);
            what = "deletion";
        }
        8 => {
            // a hostile architecture in front of the original rest
            p.splice(0..l.arch_end, random_arch_bytes(rng));
            what = "architecture";
        }
        9 => {
            // text: invalid UTF-8, or other valid characters
            let (s, e) = l.texts[rng.below(l.texts.len())];
            if e > s {
                let at = s + rng.below(e - s);
                p[at] = if rng.below(2) == 0 {
                    0xff
                } else {
                    b'a' + rng.below(26) as u8
                };
            }
            what = "text";
        }
        _ => {
            // random payload of plausible length
            let n = rng.below(2 * p.len());
            p = (0..n).map(|_| rng.next_u64() as u8).collect();
            what = "random payload";
        }
    }
    let mut f = seal(header, &p);
    // Now and then, leave the header's length stale (truncated or
    // trailing-bytes file) while keeping the checksum of what is present.
    if what != "tensor values" && rng.below(10) == 0 {
        f[16..24].copy_from_slice(&(payload.len() as u64).to_le_bytes());
    }
    Case {
        bytes: f,
        poisoned,
        what,
    }
}

/// Internals that must never reach a message.
const INTERNALS: [&str; 6] = [
    "Utf8Error",
    "valid_up_to",
    "UnexpectedEnd",
    "LimitExceeded",
    "DecodeError",
    "additional:",
];

fn assert_plain(msg: &str, context: &str) {
    assert!(!msg.trim().is_empty(), "{context}: empty error message");
    assert!(msg.len() < 1000, "{context}: {} byte message", msg.len());
    for bad in INTERNALS {
        assert!(
            !msg.contains(bad),
            "{context}: message shows `{bad}`: {msg}"
        );
    }
}

fn assert_finite(vae: &Vae<f32>, context: &str) {
    for t in vae.tensors() {
        assert!(
            t.data.iter().all(|v| v.is_finite()),
            "{context}: non-finite tensor `{}` accepted",
            t.name
        );
    }
}

/// The error of a load that must fail (without printing a whole network if
/// it did not).
fn refused<T>(r: Result<T, Error>, context: &str) -> Error {
    match r {
        Ok(_) => panic!("{context}: accepted"),
        Err(e) => e,
    }
}

fn temp_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "aif-decoder-weights-fuzz-{tag}-{}",
        std::process::id()
    ));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

// ------------------------------------------------------------- the tests

#[test]
fn structured_fuzz_of_the_weights_loader() {
    let start = std::time::Instant::now();
    let (_, bytes) = base();
    let l = layout(&bytes[HEADER_LEN..]);
    let arch = small_arch();
    let dir = temp_dir("cases");
    let file = dir.join("case.bin");
    let mut rng = Rng::new(SEED);
    let (mut accepted, mut refused, mut via_file) = (0usize, 0usize, 0usize);
    let mut largest = 0usize;
    for i in 0..CASES {
        let mut case = mutate(&mut rng, &bytes, &l);
        if rng.below(5) == 0 {
            // the damage may hide or shift poisoned values
            case.bytes = damage_more(&mut rng, &case.bytes);
            case.poisoned.clear();
        }
        let context = format!("case {i} ({})", case.what);
        let expecting = rng.below(3) == 0;
        let (r, big) = largest_allocation(|| {
            if expecting {
                Vae::from_weights_bytes_expecting(&case.bytes, &arch)
            } else {
                Vae::from_weights_bytes(&case.bytes)
            }
        });
        largest = largest.max(big);
        assert!(
            big <= ALLOC_LIMIT,
            "{context}: an allocation of {big} bytes during the load"
        );
        match &r {
            Ok((vae, _)) => {
                accepted += 1;
                assert_finite(vae, &context);
                assert!(case.poisoned.is_empty(), "{context}: NaN/inf accepted");
            }
            Err(e) => {
                refused += 1;
                assert_plain(&e.to_string(), &context);
                if let Some(name) = case.poisoned.first() {
                    // only values changed, so the structure is intact and
                    // the error must be about a non-finite value
                    assert!(matches!(e, Error::NonFinite { .. }), "{context}: {e}");
                    let msg = e.to_string();
                    assert!(
                        case.poisoned.iter().any(|n| msg.contains(n.as_str())),
                        "{context}: `{name}` not named in {msg}"
                    );
                }
            }
        }
        // A share of the cases also goes through a file: the outcome must
        // agree and errors must name the file.
        if i % 40 == 0 {
            via_file += 1;
            std::fs::write(&file, &case.bytes).unwrap();
            let (fr, big) = largest_allocation(|| {
                if expecting {
                    Vae::load_expecting(&file, &arch)
                } else {
                    Vae::load(&file)
                }
            });
            assert!(big <= ALLOC_LIMIT, "{context} via file: {big} bytes");
            assert_eq!(fr.is_ok(), r.is_ok(), "{context}: file and bytes differ");
            if let Err(e) = fr {
                let msg = e.to_string();
                assert_plain(&msg, &context);
                assert!(
                    msg.contains(&file.display().to_string()),
                    "{context}: file not named in {msg}"
                );
            }
        }
    }
    std::fs::remove_dir_all(&dir).ok();
    assert!(accepted + refused == CASES && refused > CASES / 2);
    eprintln!(
        "{CASES} cases ({accepted} accepted, {refused} refused, {via_file} also via a file), \
         largest allocation during a load {largest} bytes, {:.1} s",
        start.elapsed().as_secs_f64()
    );
}

#[test]
fn a_directory_is_refused_naming_it() {
    let dir = temp_dir("dir");
    let e = refused(Vae::load(&dir), "directory");
    let msg = e.to_string();
    assert!(matches!(e, Error::Io { .. }), "{msg}");
    assert!(msg.contains(&dir.display().to_string()), "{msg}");
    assert!(msg.contains("not a regular file (a directory)"), "{msg}");
    std::fs::remove_dir_all(&dir).ok();
}

#[cfg(unix)]
#[test]
fn devices_and_fifos_are_refused_naming_them() {
    let zero = Path::new("/dev/zero");
    if zero.exists() {
        let (r, big) = largest_allocation(|| Vae::load(zero));
        let msg = refused(r, "/dev/zero").to_string();
        assert!(msg.contains("/dev/zero"), "{msg}");
        assert!(msg.contains("character device"), "{msg}");
        assert!(big < 1 << 20, "{big} bytes allocated for /dev/zero");
    }
    // A FIFO without a writer would block a reader forever: it must be
    // refused before it is opened.
    let dir = temp_dir("fifo");
    let fifo = dir.join("weights.fifo");
    let made = std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    if made {
        let msg = refused(Vae::load(&fifo), "fifo").to_string();
        assert!(msg.contains(&fifo.display().to_string()), "{msg}");
        assert!(msg.contains("FIFO"), "{msg}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_nan_or_infinite_tensor_is_refused_naming_the_tensor_and_the_file() {
    let (vae, _) = base();
    let dir = temp_dir("nan");
    for (k, bad) in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY]
        .into_iter()
        .enumerate()
    {
        let mut v = vae.clone();
        let (name, at) = {
            let mut tensors = v.tensors_mut();
            // first, some middle and the last tensor, at its last value
            let which = [0, tensors.len() / 2, tensors.len() - 1][k];
            let t = &mut tensors[which];
            let at = t.data.len() - 1;
            t.data[at] = bad;
            (t.name.clone(), at)
        };
        let bytes = v.to_weights_bytes(&Metadata::new()).unwrap();
        let e = refused(Vae::from_weights_bytes(&bytes), "non-finite");
        match &e {
            Error::NonFinite { name: n, index, .. } => {
                assert_eq!((n.as_str(), *index), (name.as_str(), at))
            }
            e => panic!("expected a non-finite error, got {e}"),
        }
        let path = dir.join(format!("bad{k}.bin"));
        v.save(&path, &Metadata::new()).unwrap();
        let msg = refused(Vae::load(&path), "non-finite file").to_string();
        assert!(msg.contains(&name), "{msg}");
        assert!(msg.contains(&path.display().to_string()), "{msg}");
        assert!(msg.contains("non-finite"), "{msg}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// A well-formed payload of `arch` whose tensors (one record of `padding`
/// zeros) do not match it.
fn payload_declaring(arch: Architecture, padding: usize) -> Vec<u8> {
    let p = WeightsPayload {
        architecture: arch,
        metadata: Metadata::new(),
        tensors: vec![TensorRecord {
            name: "padding".into(),
            shape: vec![padding as u64],
            data: vec![0.0; padding],
        }],
    };
    encode_container(KIND_WEIGHTS, &p).unwrap()
}

#[test]
fn a_declared_huge_architecture_is_refused_without_a_large_allocation() {
    let arch = |widths: Vec<usize>, hidden: usize| Architecture {
        widths,
        hidden,
        latent: 8,
        image_channels: 3,
    };
    // ~248 KB with a valid checksum: widths [16384] x 8 used to make the
    // loader allocate gigabytes before it failed.
    let cases = [
        (arch(vec![16384; 8], 64), "width 16384".to_string()),
        // within every dimension's bound, but more parameters than allowed
        (
            arch(vec![4096; 8], 16384),
            format!("parameters, above the limit {MAX_PARAMS}"),
        ),
        // allowed, but far more tensor data than the file holds
        (arch(vec![512; 8], 64), "the payload holds only".to_string()),
    ];
    let dir = temp_dir("huge");
    for (k, (a, expect)) in cases.into_iter().enumerate() {
        let bytes = payload_declaring(a, 62_000);
        assert!(bytes.len() > 240_000 && bytes.len() < 260_000);
        let (r, big) = largest_allocation(|| Vae::from_weights_bytes(&bytes));
        let msg = refused(r, &expect).to_string();
        assert!(msg.contains(&expect), "{msg}");
        // the decoded file itself is never copied before the check
        assert!(big < 1 << 20, "{big} bytes allocated: {msg}");
        let path = dir.join(format!("huge{k}.bin"));
        std::fs::write(&path, &bytes).unwrap();
        let (r, big) = largest_allocation(|| Vae::load(&path));
        let msg = refused(r, &expect).to_string();
        assert!(msg.contains(&expect) && msg.contains("huge"), "{msg}");
        assert!(big < 2 * bytes.len(), "{big} bytes allocated: {msg}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn huge_length_fields_give_plain_messages() {
    let (_, bytes) = base();
    let l = layout(&bytes[HEADER_LEN..]);
    let roles = [
        Role::WidthsLen,
        Role::MetaLen,
        Role::StrLen,
        Role::TensorsLen,
        Role::ShapeLen,
        Role::DataLen,
    ];
    for role in roles {
        for &(r, s, e) in l.varints.iter().filter(|v| v.0 == role).take(3) {
            for huge in [1_000_000_000_000u64, 1 << 29, u64::MAX] {
                let mut p = bytes[HEADER_LEN..].to_vec();
                p.splice(s..e, varint(huge));
                let f = seal(&bytes, &p);
                let (res, big) = largest_allocation(|| Vae::from_weights_bytes(&f));
                let msg = refused(res, &format!("{r:?} = {huge}")).to_string();
                assert_plain(&msg, &format!("{r:?} = {huge}"));
                assert!(big <= 2 << 20, "{r:?} = {huge}: {big} bytes");
            }
        }
    }
    // invalid UTF-8 in a tensor name
    let mut p = bytes[HEADER_LEN..].to_vec();
    let (s, _) = *l.texts.last().unwrap();
    p[s] = 0xff;
    let msg = refused(Vae::from_weights_bytes(&seal(&bytes, &p)), "UTF-8").to_string();
    assert_plain(&msg, "invalid UTF-8");
    assert!(msg.contains("UTF-8"), "{msg}");
}

#[test]
fn damaged_files_are_errors_naming_the_file() {
    let (vae, bytes) = base();
    let dir = temp_dir("damaged");
    let mut rng = Rng::new(SEED ^ 1);
    let mut wrong_kind = bytes.clone();
    wrong_kind[12..16].copy_from_slice(&KIND_CHECKPOINT.to_le_bytes());
    let mut flipped = bytes.clone();
    flipped[HEADER_LEN + 40] ^= 0x10;
    let random: Vec<u8> = (0..4096).map(|_| rng.next_u64() as u8).collect();
    let mut longer = bytes.clone();
    longer.extend_from_slice(&[0; 7]);
    let files: Vec<(&str, Vec<u8>)> = vec![
        ("empty", vec![]),
        ("header-only", bytes[..HEADER_LEN].to_vec()),
        ("truncated", bytes[..bytes.len() / 2].to_vec()),
        ("longer", longer),
        ("flipped", flipped),
        ("random", random),
        ("wrong-kind", wrong_kind),
    ];
    for (name, content) in files {
        let path = dir.join(format!("{name}.bin"));
        std::fs::write(&path, &content).unwrap();
        let msg = refused(Vae::load(&path), name).to_string();
        assert!(msg.contains(&path.display().to_string()), "{name}: {msg}");
        assert_plain(&msg, name);
        let msg = refused(Vae::load_expecting(&path, &vae.arch), name).to_string();
        assert!(msg.contains(&path.display().to_string()), "{name}: {msg}");
    }
    let missing = dir.join("missing.bin");
    let e = refused(Vae::load(&missing), "missing");
    assert!(matches!(e, Error::Io { .. }), "{e}");
    assert!(e.to_string().contains(&missing.display().to_string()));
    // another architecture than required, through a file
    let path = dir.join("good.bin");
    vae.save(&path, &Metadata::new()).unwrap();
    assert_eq!(Vae::load(&path).unwrap().0, vae);
    let e = refused(Vae::load_expecting(&path, &Architecture::paper()), "paper");
    let msg = e.to_string();
    assert!(
        msg.contains("architecture mismatch") && msg.contains("good.bin"),
        "{msg}"
    );
    std::fs::remove_dir_all(&dir).ok();
}
