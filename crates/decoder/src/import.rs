//! Importer for weights exported from PyTorch in the "reference VAE" layout:
//! a folder with `weights.f32` (raw little-endian float32 tensors,
//! concatenated) and `manifest.json` (state-dict names, shapes, offsets).

use crate::nets::Vae;
use crate::{Architecture, Error, Result};
use serde::Deserialize;
use std::collections::HashMap;
use std::path::Path;

#[derive(Deserialize)]
struct ManifestTensor {
    name: String,
    shape: Vec<usize>,
    offset: u64,
    nbytes: u64,
}

#[derive(Deserialize)]
struct ManifestLayer {
    op: String,
    #[serde(default)]
    cout: Option<usize>,
    #[serde(default)]
    out: Option<usize>,
}

#[derive(Deserialize)]
struct Manifest {
    tensors: Vec<ManifestTensor>,
    #[serde(default)]
    total_bytes: Option<u64>,
    #[serde(default)]
    encoder_layers: Vec<ManifestLayer>,
}

fn read(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })
}

fn parse_manifest(path: &Path) -> Result<Manifest> {
    let bytes = read(path)?;
    serde_json::from_slice(&bytes).map_err(|e| Error::Manifest {
        path: path.to_path_buf(),
        msg: e.to_string(),
    })
}

/// Reads the architecture described by a reference manifest's
/// `encoder_layers` (conv and down-block output widths, linear sizes).
pub fn reference_architecture(dir: &Path) -> Result<Architecture> {
    let path = dir.join("manifest.json");
    let m = parse_manifest(&path)?;
    let bad = |msg: &str| Error::Manifest {
        path: path.clone(),
        msg: msg.to_string(),
    };
    let mut widths = vec![];
    let mut linears = vec![];
    for l in &m.encoder_layers {
        match l.op.as_str() {
            "conv2d" | "resblock_down" => {
                widths.push(l.cout.ok_or_else(|| bad("layer without cout"))?)
            }
            "linear" => linears.push(l.out.ok_or_else(|| bad("linear without out"))?),
            _ => {}
        }
    }
    if linears.len() != 2 || linears[1] % 2 != 0 {
        return Err(bad(
            "expected two encoder linear layers, the last of even width",
        ));
    }
    Architecture::new(widths, linears[0], linears[1] / 2)
}

/// Imports a PyTorch-exported VAE from `dir` (`manifest.json` +
/// `weights.f32`) into a network of architecture `arch`. Every tensor the
/// network needs must be present with the same name and shape; extra
/// tensors (e.g. the unused `mu_prior`/`std_prior` buffers) are ignored.
pub fn import_reference(dir: &Path, arch: &Architecture) -> Result<Vae<f32>> {
    let mpath = dir.join("manifest.json");
    let wpath = dir.join("weights.f32");
    let m = parse_manifest(&mpath)?;
    let bytes = read(&wpath)?;
    if let Some(total) = m.total_bytes {
        if total != bytes.len() as u64 {
            return Err(Error::Format(format!(
                "{}: {} bytes, manifest says {total}",
                wpath.display(),
                bytes.len()
            )));
        }
    }
    let by_name: HashMap<&str, &ManifestTensor> =
        m.tensors.iter().map(|t| (t.name.as_str(), t)).collect();
    let mut vae = Vae::<f32>::zeros(arch)?;
    for t in vae.tensors_mut() {
        let mt = by_name
            .get(t.name.as_str())
            .ok_or_else(|| Error::MissingTensor {
                name: t.name.clone(),
                source_desc: mpath.display().to_string(),
            })?;
        if mt.shape != t.shape {
            return Err(Error::TensorShape {
                name: t.name.clone(),
                expected: t.shape.clone(),
                found: mt.shape.clone(),
            });
        }
        let need = 4 * t.data.len() as u64;
        let end = mt.offset.checked_add(mt.nbytes);
        if mt.nbytes != need || end.is_none_or(|e| e > bytes.len() as u64) {
            return Err(Error::Format(format!(
                "tensor `{}`: bytes [{}, +{}) do not fit {} ({} bytes) or do not hold {} floats",
                t.name,
                mt.offset,
                mt.nbytes,
                wpath.display(),
                bytes.len(),
                t.data.len()
            )));
        }
        let off = mt.offset as usize;
        for (d, c) in t
            .data
            .iter_mut()
            .zip(bytes[off..off + need as usize].chunks_exact(4))
        {
            *d = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
        }
    }
    Ok(vae)
}
