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
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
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
pub fn decode_container<P: DeserializeOwned>(bytes: &[u8], kind: u32) -> Result<P> {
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
    let (p, used): (P, usize) = bincode::serde::decode_from_slice(body, bincode_config())
        .map_err(|e| Error::Format(format!("payload: {e}")))?;
    if used != body.len() {
        return Err(Error::Format(format!(
            "payload has {} unused trailing bytes",
            body.len() - used
        )));
    }
    Ok(p)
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
/// shapes and lengths.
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
        let shape: Vec<usize> = r
            .shape
            .iter()
            .map(|&s| usize::try_from(s).unwrap_or(usize::MAX))
            .collect();
        if shape != t.shape || r.data.len() != t.data.len() {
            return Err(Error::TensorShape {
                name: t.name.clone(),
                expected: t.shape.clone(),
                found: shape,
            });
        }
        t.data.copy_from_slice(&r.data);
    }
    Ok(())
}

fn vae_from_payload(p: &WeightsPayload) -> Result<Vae<f32>> {
    p.architecture.validate()?;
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

fn read_file(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })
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

    /// Parses a weights file image (any architecture).
    pub fn from_weights_bytes(bytes: &[u8]) -> Result<(Self, Metadata)> {
        let p: WeightsPayload = decode_container(bytes, KIND_WEIGHTS)?;
        let vae = vae_from_payload(&p)?;
        Ok((vae, p.metadata))
    }

    /// Parses a weights file image, requiring architecture `arch`.
    pub fn from_weights_bytes_expecting(
        bytes: &[u8],
        arch: &Architecture,
    ) -> Result<(Self, Metadata)> {
        let p: WeightsPayload = decode_container(bytes, KIND_WEIGHTS)?;
        if &p.architecture != arch {
            return Err(Error::ArchitectureMismatch {
                expected: arch.to_string(),
                found: p.architecture.to_string(),
            });
        }
        let vae = vae_from_payload(&p)?;
        Ok((vae, p.metadata))
    }

    /// Writes a weights file.
    pub fn save(&self, path: &Path, metadata: &Metadata) -> Result<()> {
        write_file(path, &self.to_weights_bytes(metadata)?)
    }

    /// Reads a weights file (any architecture).
    pub fn load(path: &Path) -> Result<(Self, Metadata)> {
        Self::from_weights_bytes(&read_file(path)?)
    }

    /// Reads a weights file, requiring architecture `arch`.
    pub fn load_expecting(path: &Path, arch: &Architecture) -> Result<(Self, Metadata)> {
        Self::from_weights_bytes_expecting(&read_file(path)?, arch)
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
    let p: CheckpointPayload = decode_container(bytes, KIND_CHECKPOINT)?;
    let vae = vae_from_payload(&p.weights)?;
    let mut m = Vae::<f32>::zeros(&vae.arch)?;
    fill_from_records(&mut m, &p.adam_m, "checkpoint Adam first moments")?;
    let mut v = Vae::<f32>::zeros(&vae.arch)?;
    fill_from_records(&mut v, &p.adam_v, "checkpoint Adam second moments")?;
    p.config.validate(&vae.arch)?;
    Ok((vae, m, v, p.state, p.config, p.weights.metadata))
}

pub(crate) fn read_path(path: &Path) -> Result<Vec<u8>> {
    read_file(path)
}
