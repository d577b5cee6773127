//! The weights file format (see `docs/weights-format.md`).
//!
//! ```text
//! offset  size  field
//!      0     8  magic  b"AIFVAEW\0"
//!      8     4  format version, u32 little-endian (currently 1)
//!     12     4  kind, u32 LE: 1 = weights, 2 = training checkpoint
//!     16     8  payload length in bytes, u64 LE
//!     24     8  FNV-1a 64-bit hash of the payload, u64 LE
//!     32     n  payload: bincode 2 (`config::standard()`) of the serde types below
//! ```
//! faer matrices have no serde support, so tensors are stored as plain
//! `Vec<f32>` with their PyTorch names and shapes.

use crate::nets::Vae;
use crate::train::{TrainConfig, TrainState};
use crate::{Architecture, Error, Result};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::io::Read;
use std::path::Path;

/// File magic.
pub const MAGIC: [u8; 8] = *b"AIFVAEW\0";
/// Format version written (and the only one read).
pub const FORMAT_VERSION: u32 = 1;
/// Header length in bytes.
pub const HEADER_LEN: usize = 32;
/// Kind tag of a weights file.
pub const KIND_WEIGHTS: u32 = 1;
/// Kind tag of a training checkpoint.
pub const KIND_CHECKPOINT: u32 = 2;
/// Largest payload accepted (1 GiB), checked before anything is allocated.
pub const MAX_PAYLOAD: u64 = 1 << 30;

// Bounds on the architecture a file may declare, checked before the network
// is allocated. Each is far above the paper's network (widths up to 512,
// hidden 64, latent 8, 3 channels, 32x32 images, about 2.5 M parameters).

/// Largest channel width a file may declare.
pub const MAX_WIDTH: usize = 4096;
/// Largest fully connected hidden width a file may declare.
pub const MAX_HIDDEN: usize = 16384;
/// Largest latent dimension a file may declare.
pub const MAX_LATENT: usize = 4096;
/// Most image channels a file may declare.
pub const MAX_IMAGE_CHANNELS: usize = 16;
/// Largest image side a file may declare (7 residual blocks).
pub const MAX_IMAGE_SIZE: usize = 256;
/// Most parameters (per network copy) a file may declare: 2^25, 128 MiB of
/// `f32`. A weights load holds at most three such copies (file image,
/// decoded tensors, network), a checkpoint load three times as many.
pub const MAX_PARAMS: u64 = 1 << 25;

/// Free-form training metadata (seed, images seen, command line, ...).
pub type Metadata = BTreeMap<String, String>;

/// One named tensor.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TensorRecord {
    /// PyTorch state-dict name.
    pub name: String,
    /// Shape (row-major, last index fastest).
    pub shape: Vec<u64>,
    /// Values.
    pub data: Vec<f32>,
}

/// Payload of a weights file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WeightsPayload {
    /// Architecture of the network.
    pub architecture: Architecture,
    /// Training metadata.
    pub metadata: Metadata,
    /// Every parameter tensor, encoder first, in state-dict order.
    pub tensors: Vec<TensorRecord>,
}

/// Payload of a training checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CheckpointPayload {
    /// Network weights and metadata.
    pub weights: WeightsPayload,
    /// Adam first moments (same names and shapes as the weights).
    pub adam_m: Vec<TensorRecord>,
    /// Adam second moments.
    pub adam_v: Vec<TensorRecord>,
    /// Step counters and RNG state.
    pub state: TrainState,
    /// Hyper-parameters.
    pub config: TrainConfig,
}

/// FNV-1a, 64 bit. Any single changed byte changes the hash.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

fn bincode_config() -> impl bincode::config::Config {
    bincode::config::standard().with_limit::<{ MAX_PAYLOAD as usize }>()
}

/// Wraps a serialisable payload in the header.
pub fn encode_container<P: Serialize>(kind: u32, payload: &P) -> Result<Vec<u8>> {
    let body = bincode::serde::encode_to_vec(payload, bincode_config())
        .map_err(|e| Error::Encode(e.to_string()))?;
    let mut out = Vec::with_capacity(HEADER_LEN + body.len());
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    out.extend_from_slice(&kind.to_le_bytes());
    out.extend_from_slice(&(body.len() as u64).to_le_bytes());
    out.extend_from_slice(&fnv1a64(&body).to_le_bytes());
    out.extend_from_slice(&body);
    Ok(out)
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    let mut a = [0u8; 4];
    a.copy_from_slice(&b[at..at + 4]);
    u32::from_le_bytes(a)
}

fn u64_at(b: &[u8], at: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[at..at + 8]);
    u64::from_le_bytes(a)
}

/// Checks the header and checksum and decodes the payload.
///
/// Owned `String` fields in `P` are allocated at the length their prefix
/// declares (up to the 1 GiB decoder limit) before the data is read; the
/// crate's own loaders therefore decode `&str` fields borrowed from `bytes`.
pub fn decode_container<'a, P: Deserialize<'a>>(bytes: &'a [u8], kind: u32) -> Result<P> {
    let body = container_body(bytes, kind)?;
    decode_body(body)
}

/// Checks the header and checksum and returns the payload bytes.
fn container_body(bytes: &[u8], kind: u32) -> Result<&[u8]> {
    if bytes.len() < HEADER_LEN {
        return Err(Error::Format(format!(
            "{} bytes is shorter than the {HEADER_LEN}-byte header",
            bytes.len()
        )));
    }
    if bytes[..8] != MAGIC {
        return Err(Error::Format(
            "bad magic: not an aif-decoder weights file".into(),
        ));
    }
    let version = u32_at(bytes, 8);
    if version != FORMAT_VERSION {
        return Err(Error::Version {
            found: version,
            supported: FORMAT_VERSION,
        });
    }
    let found_kind = u32_at(bytes, 12);
    if found_kind != kind {
        let name = |k: u32| match k {
            KIND_WEIGHTS => "weights".to_string(),
            KIND_CHECKPOINT => "checkpoint".to_string(),
            k => format!("unknown kind {k}"),
        };
        return Err(Error::Format(format!(
            "file holds {}, expected {}",
            name(found_kind),
            name(kind)
        )));
    }
    let len = u64_at(bytes, 16);
    if len > MAX_PAYLOAD {
        return Err(Error::Format(format!(
            "payload length {len} exceeds the limit {MAX_PAYLOAD}"
        )));
    }
    let avail = (bytes.len() - HEADER_LEN) as u64;
    if len != avail {
        return Err(Error::Format(format!(
            "payload length {len} in the header, {avail} bytes present ({})",
            if avail < len {
                "truncated file"
            } else {
                "trailing bytes"
            }
        )));
    }
    let body = &bytes[HEADER_LEN..];
    let stored = u64_at(bytes, 24);
    let computed = fnv1a64(body);
    if stored != computed {
        return Err(Error::Checksum { stored, computed });
    }
    Ok(body)
}

/// Decodes a whole payload, refusing unused trailing bytes.
fn decode_body<'a, P: Deserialize<'a>>(body: &'a [u8]) -> Result<P> {
    let (p, used): (P, usize) = bincode::serde::borrow_decode_from_slice(body, bincode_config())
        .map_err(|e| Error::Format(format!("payload: {}", decode_error_message(&e))))?;
    if used != body.len() {
        return Err(Error::Format(format!(
            "payload has {} unused trailing bytes",
            body.len() - used
        )));
    }
    Ok(p)
}

/// A plain description of a bincode error: its `Display` is the `Debug`
/// form, which shows internals such as `Utf8Error { valid_up_to: .. }`.
fn decode_error_message(e: &bincode::error::DecodeError) -> String {
    use bincode::error::DecodeError as D;
    match e {
        D::UnexpectedEnd { additional } => format!(
            "it ends {additional} byte(s) early (a length or count field claims more data than follows)"
        ),
        D::LimitExceeded => {
            "a length field claims more bytes than the payload holds".to_string()
        }
        D::OutsideUsizeRange(v) => format!("a length or size field ({v}) is out of range"),
        D::Utf8 { .. } => "a tensor name or metadata entry is not valid UTF-8 text".to_string(),
        D::InvalidIntegerType { .. } => "an integer field has an invalid encoding".to_string(),
        D::InvalidBooleanValue(b) => format!("a yes/no field holds {b}, not 0 or 1"),
        D::UnexpectedVariant { type_name, found, .. } => {
            format!("a field of type {type_name} holds the unknown variant {found}")
        }
        D::OtherString(msg) => msg.clone(),
        D::Other(msg) => (*msg).to_string(),
        _ => "it is not a valid encoding of the expected fields".to_string(),
    }
}

/// Checks the architecture at the start of a payload against the loader's
/// bounds and the payload length, before anything sized by it is allocated.
/// `copies` is the number of parameter sets the payload must hold (1 for
/// weights, 3 for a checkpoint); `expected`, if given, is the architecture
/// the caller requires.
fn check_declared_architecture(
    body: &[u8],
    copies: u64,
    expected: Option<&Architecture>,
) -> Result<()> {
    // The architecture is the first field of both payload kinds, so it can be
    // decoded alone; bincode preallocates at most 1 MiB for its widths.
    let (arch, _): (Architecture, usize) =
        bincode::serde::borrow_decode_from_slice(body, bincode_config())
            .map_err(|e| Error::Format(format!("architecture: {}", decode_error_message(&e))))?;
    arch.validate()?;
    if let Some(expected) = expected {
        if &arch != expected {
            return Err(Error::ArchitectureMismatch {
                expected: expected.to_string(),
                found: arch.to_string(),
            });
        }
    }
    check_load_bounds(&arch)?;
    let params = param_count(&arch);
    if params > MAX_PARAMS {
        return Err(Error::Format(format!(
            "architecture ({arch}) has {params} parameters, above the limit {MAX_PARAMS}"
        )));
    }
    let need = params * 4 * copies;
    if need > body.len() as u64 {
        return Err(Error::Format(format!(
            "architecture ({arch}) needs {need} bytes of tensor data, the payload holds only {} bytes",
            body.len()
        )));
    }
    Ok(())
}

/// Checks every dimension of `arch` against the `MAX_*` bounds.
fn check_load_bounds(arch: &Architecture) -> Result<()> {
    let over = |what: &str, value: usize, limit: usize| {
        Error::Format(format!(
            "architecture declares {what} {value}, above the limit {limit}"
        ))
    };
    if let Some(&w) = arch.widths.iter().find(|&&w| w > MAX_WIDTH) {
        return Err(over("width", w, MAX_WIDTH));
    }
    if arch.hidden > MAX_HIDDEN {
        return Err(over("hidden width", arch.hidden, MAX_HIDDEN));
    }
    if arch.latent > MAX_LATENT {
        return Err(over("latent dimension", arch.latent, MAX_LATENT));
    }
    if arch.image_channels > MAX_IMAGE_CHANNELS {
        return Err(over(
            "image channels",
            arch.image_channels,
            MAX_IMAGE_CHANNELS,
        ));
    }
    if arch.image_size() > MAX_IMAGE_SIZE {
        return Err(over("image size", arch.image_size(), MAX_IMAGE_SIZE));
    }
    Ok(())
}

/// Number of parameters of one network of `arch` (encoder and decoder),
/// computed from the layer shapes without allocating them. Callers bound the
/// dimensions first (`check_load_bounds`), so the sum cannot overflow.
fn param_count(arch: &Architecture) -> u64 {
    let linear = |n_in: u64, n_out: u64| n_in * n_out + n_out;
    let conv = |cin: u64, cout: u64, k: u64| cout * cin * k * k + cout;
    let norm = |c: u64| 2 * c;
    // Bottleneck block; the middle conv is 3x3 going down, 4x4 transposed up.
    let block = |cin: u64, cout: u64, mid_k: u64| {
        let mid = (cin / 2).max(1);
        2 * norm(cin)
            + conv(cin, mid, 1)
            + 2 * norm(mid)
            + conv(mid, mid, mid_k)
            + conv(mid, cout, 1)
            + conv(cin, cout, 1)
    };
    let w: Vec<u64> = arch.widths.iter().map(|&v| v as u64).collect();
    let (hidden, latent, ic) = (
        arch.hidden as u64,
        arch.latent as u64,
        arch.image_channels as u64,
    );
    let (w0, deep) = (w[0], w[w.len() - 1]);
    let blocks_down: u64 = w.windows(2).map(|p| block(p[0], p[1], 3)).sum();
    let blocks_up: u64 = w.windows(2).map(|p| block(p[1], p[0], 4)).sum();
    let encoder = conv(ic, w0, 3)
        + blocks_down
        + norm(deep)
        + linear(deep, hidden)
        + linear(hidden, 2 * latent);
    let decoder =
        linear(latent, hidden) + linear(hidden, 4 * deep) + blocks_up + norm(w0) + conv(w0, ic, 3);
    encoder + decoder
}

/// [`TensorRecord`] with its name borrowed from the file image, so that a
/// lying length prefix cannot make the decoder allocate.
#[derive(Deserialize)]
struct RawTensor<'a> {
    name: &'a str,
    shape: Vec<u64>,
    data: Vec<f32>,
}

/// [`WeightsPayload`] with borrowed text (same encoding).
#[derive(Deserialize)]
struct RawWeights<'a> {
    architecture: Architecture,
    #[serde(borrow)]
    metadata: BTreeMap<&'a str, &'a str>,
    #[serde(borrow)]
    tensors: Vec<RawTensor<'a>>,
}

/// [`CheckpointPayload`] with borrowed text (same encoding).
#[derive(Deserialize)]
struct RawCheckpoint<'a> {
    #[serde(borrow)]
    weights: RawWeights<'a>,
    #[serde(borrow)]
    adam_m: Vec<RawTensor<'a>>,
    #[serde(borrow)]
    adam_v: Vec<RawTensor<'a>>,
    state: TrainState,
    config: TrainConfig,
}

fn owned_records(raw: Vec<RawTensor<'_>>) -> Vec<TensorRecord> {
    raw.into_iter()
        .map(|r| TensorRecord {
            name: r.name.to_string(),
            shape: r.shape,
            data: r.data,
        })
        .collect()
}

impl RawWeights<'_> {
    fn into_owned(self) -> WeightsPayload {
        WeightsPayload {
            architecture: self.architecture,
            metadata: self
                .metadata
                .into_iter()
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect(),
            tensors: owned_records(self.tensors),
        }
    }
}

/// Decodes a weights file image after checking its header and declared
/// architecture (against `expected` if given).
fn decode_weights(bytes: &[u8], expected: Option<&Architecture>) -> Result<WeightsPayload> {
    let body = container_body(bytes, KIND_WEIGHTS)?;
    check_declared_architecture(body, 1, expected)?;
    let raw: RawWeights<'_> = decode_body(body)?;
    Ok(raw.into_owned())
}

fn records_of(vae: &Vae<f32>) -> Vec<TensorRecord> {
    vae.tensors()
        .into_iter()
        .map(|t| TensorRecord {
            name: t.name,
            shape: t.shape.iter().map(|&s| s as u64).collect(),
            data: t.data.to_vec(),
        })
        .collect()
}

/// Copies records into a network of the same architecture, checking names,
/// shapes, lengths and that every value is finite.
fn fill_from_records(vae: &mut Vae<f32>, records: &[TensorRecord], what: &str) -> Result<()> {
    let by_name: HashMap<&str, &TensorRecord> =
        records.iter().map(|r| (r.name.as_str(), r)).collect();
    let tensors = vae.tensors_mut();
    if records.len() != tensors.len() || by_name.len() != records.len() {
        return Err(Error::Format(format!(
            "{what}: {} tensors (unique names: {}), the architecture has {}",
            records.len(),
            by_name.len(),
            tensors.len()
        )));
    }
    for t in tensors {
        let r = by_name
            .get(t.name.as_str())
            .ok_or_else(|| Error::MissingTensor {
                name: t.name.clone(),
                source_desc: what.to_string(),
            })?;
        // A shape with more dimensions than any layer has is reported by its
        // first few, so that the message stays short.
        let shape: Vec<usize> = r
            .shape
            .iter()
            .take(t.shape.len() + 1)
            .map(|&s| usize::try_from(s).unwrap_or(usize::MAX))
            .collect();
        if shape != t.shape || r.data.len() != t.data.len() {
            return Err(Error::TensorShape {
                name: t.name.clone(),
                expected: t.shape.clone(),
                found: shape,
            });
        }
        if let Some((index, &value)) = r.data.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(Error::NonFinite {
                name: t.name.clone(),
                source_desc: what.to_string(),
                index,
                value,
            });
        }
        t.data.copy_from_slice(&r.data);
    }
    Ok(())
}

/// Builds the network of a decoded payload. The architecture must have
/// passed `check_declared_architecture`, which bounds the allocation.
fn vae_from_payload(p: &WeightsPayload) -> Result<Vae<f32>> {
    p.architecture.validate()?;
    check_load_bounds(&p.architecture)?;
    let mut vae = Vae::<f32>::zeros(&p.architecture)?;
    fill_from_records(&mut vae, &p.tensors, "weights file")?;
    Ok(vae)
}

pub(crate) fn weights_payload(vae: &Vae<f32>, metadata: &Metadata) -> WeightsPayload {
    WeightsPayload {
        architecture: vae.arch.clone(),
        metadata: metadata.clone(),
        tensors: records_of(vae),
    }
}

/// Refuses anything but a regular file (directories, devices such as
/// `/dev/zero`, FIFOs, sockets) before it is opened or read.
fn check_regular_file(path: &Path, meta: &std::fs::Metadata) -> Result<()> {
    let ft = meta.file_type();
    if ft.is_file() {
        return Ok(());
    }
    let what = if ft.is_dir() {
        "a directory"
    } else {
        special_file_kind(&ft)
    };
    Err(Error::Io {
        path: path.to_path_buf(),
        source: std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("not a regular file ({what})"),
        ),
    })
}

#[cfg(unix)]
fn special_file_kind(ft: &std::fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    if ft.is_char_device() {
        "a character device"
    } else if ft.is_block_device() {
        "a block device"
    } else if ft.is_fifo() {
        "a FIFO"
    } else if ft.is_socket() {
        "a socket"
    } else {
        "a special file"
    }
}

#[cfg(not(unix))]
fn special_file_kind(_: &std::fs::FileType) -> &'static str {
    "a special file"
}

/// Reads a weights or checkpoint file: the header, then at most the payload
/// length it declares plus one byte (so that trailing data is still seen).
/// The buffer is sized by the file's actual length, never by the header
/// alone. Short, oversized or foreign headers are returned as read, for the
/// decoder to report.
fn read_file(path: &Path) -> Result<Vec<u8>> {
    let io = |source| Error::Io {
        path: path.to_path_buf(),
        source,
    };
    // Checked before opening, since opening a FIFO blocks until a writer
    // appears, and again on the open handle in case the path changed.
    check_regular_file(path, &std::fs::metadata(path).map_err(io)?)?;
    let mut file = std::fs::File::open(path).map_err(io)?;
    let meta = file.metadata().map_err(io)?;
    check_regular_file(path, &meta)?;
    let mut bytes = Vec::with_capacity(HEADER_LEN);
    (&mut file)
        .take(HEADER_LEN as u64)
        .read_to_end(&mut bytes)
        .map_err(io)?;
    if bytes.len() < HEADER_LEN || bytes[..8] != MAGIC {
        return Ok(bytes);
    }
    let declared = u64_at(&bytes, 16);
    if declared > MAX_PAYLOAD {
        return Ok(bytes);
    }
    let on_disk = meta.len().saturating_sub(HEADER_LEN as u64);
    // Both are at most MAX_PAYLOAD + 1 here, which fits in usize.
    let expect = declared.min(on_disk).saturating_add(1);
    bytes.reserve(usize::try_from(expect).unwrap_or(0));
    file.take(declared + 1)
        .read_to_end(&mut bytes)
        .map_err(io)?;
    Ok(bytes)
}

/// Names `path` in an error about its contents (i/o errors already do).
pub(crate) fn in_file(path: &Path, e: Error) -> Error {
    match e {
        Error::Io { .. } | Error::File { .. } => e,
        e => Error::File {
            path: path.to_path_buf(),
            source: Box::new(e),
        },
    }
}

pub(crate) fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    std::fs::write(path, bytes).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })
}

impl Vae<f32> {
    /// Serialises the network with `metadata` into a weights file image.
    pub fn to_weights_bytes(&self, metadata: &Metadata) -> Result<Vec<u8>> {
        encode_container(KIND_WEIGHTS, &weights_payload(self, metadata))
    }

    /// Parses a weights file image (any architecture within the `MAX_*`
    /// bounds). Non-finite tensor values are refused.
    pub fn from_weights_bytes(bytes: &[u8]) -> Result<(Self, Metadata)> {
        let p = decode_weights(bytes, None)?;
        let vae = vae_from_payload(&p)?;
        Ok((vae, p.metadata))
    }

    /// Parses a weights file image, requiring architecture `arch`.
    pub fn from_weights_bytes_expecting(
        bytes: &[u8],
        arch: &Architecture,
    ) -> Result<(Self, Metadata)> {
        let p = decode_weights(bytes, Some(arch))?;
        let vae = vae_from_payload(&p)?;
        Ok((vae, p.metadata))
    }

    /// Reads and decodes a file, dropping the file image before the network
    /// is allocated; errors about the contents name the file.
    fn load_impl(path: &Path, expected: Option<&Architecture>) -> Result<(Self, Metadata)> {
        let bytes = read_file(path)?;
        let p = decode_weights(&bytes, expected).map_err(|e| in_file(path, e))?;
        drop(bytes);
        let vae = vae_from_payload(&p).map_err(|e| in_file(path, e))?;
        Ok((vae, p.metadata))
    }

    /// Writes a weights file.
    pub fn save(&self, path: &Path, metadata: &Metadata) -> Result<()> {
        write_file(path, &self.to_weights_bytes(metadata)?)
    }

    /// Reads a weights file (any architecture within the `MAX_*` bounds).
    /// Only regular files are read, and at most the length their header
    /// declares; errors name the file.
    pub fn load(path: &Path) -> Result<(Self, Metadata)> {
        Self::load_impl(path, None)
    }

    /// Reads a weights file, requiring architecture `arch`.
    pub fn load_expecting(path: &Path, arch: &Architecture) -> Result<(Self, Metadata)> {
        Self::load_impl(path, Some(arch))
    }
}

pub(crate) fn checkpoint_payload(
    vae: &Vae<f32>,
    m: &Vae<f32>,
    v: &Vae<f32>,
    state: &TrainState,
    config: &TrainConfig,
    metadata: &Metadata,
) -> CheckpointPayload {
    CheckpointPayload {
        weights: weights_payload(vae, metadata),
        adam_m: records_of(m),
        adam_v: records_of(v),
        state: state.clone(),
        config: config.clone(),
    }
}

/// Decodes a checkpoint into (network, Adam m, Adam v, state, config, metadata).
pub(crate) type CheckpointParts = (
    Vae<f32>,
    Vae<f32>,
    Vae<f32>,
    TrainState,
    TrainConfig,
    Metadata,
);

pub(crate) fn checkpoint_from_bytes(bytes: &[u8]) -> Result<CheckpointParts> {
    let body = container_body(bytes, KIND_CHECKPOINT)?;
    check_declared_architecture(body, 3, None)?;
    let p: RawCheckpoint<'_> = decode_body(body)?;
    let weights = p.weights.into_owned();
    let vae = vae_from_payload(&weights)?;
    let mut m = Vae::<f32>::zeros(&vae.arch)?;
    fill_from_records(
        &mut m,
        &owned_records(p.adam_m),
        "checkpoint Adam first moments",
    )?;
    let mut v = Vae::<f32>::zeros(&vae.arch)?;
    fill_from_records(
        &mut v,
        &owned_records(p.adam_v),
        "checkpoint Adam second moments",
    )?;
    p.config.validate(&vae.arch)?;
    Ok((vae, m, v, p.state, p.config, weights.metadata))
}

pub(crate) fn read_path(path: &Path) -> Result<Vec<u8>> {
    read_file(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn param_count_matches_the_allocated_networks() {
        let archs = [
            Architecture::paper(),
            Architecture::new(vec![4, 8, 8], 8, 8).unwrap(),
            Architecture::new(vec![2, 3], 1, 1).unwrap(),
            Architecture::new(vec![5, 7, 9, 2], 13, 3).unwrap(),
            Architecture {
                widths: vec![6, 4, 3, 8, 2, 16, 2, 4],
                hidden: 5,
                latent: 2,
                image_channels: 1,
            },
        ];
        for arch in archs {
            let vae = Vae::<f32>::zeros(&arch).unwrap();
            let real: usize = vae.tensors().iter().map(|t| t.data.len()).sum();
            assert_eq!(param_count(&arch), real as u64, "{arch}");
        }
    }

    #[test]
    fn the_paper_network_is_well_inside_the_bounds() {
        let arch = Architecture::paper();
        check_load_bounds(&arch).unwrap();
        assert!(param_count(&arch) * 8 < MAX_PARAMS);
    }
}
