//! Where the VAE weights come from, and loading them.

use crate::error::{Error, Result};
use aif_decoder::Vae;
use std::path::{Path, PathBuf};

/// The environment variable naming a directory that holds the shipped
/// weight files (`vae-paper.bin`, `vae-eighth.bin`).
pub const WEIGHTS_DIR_VAR: &str = "AIF_ATTENTION_WEIGHTS_DIR";

/// The `weights/` directory of the source tree this extension was built
/// from (it holds the shipped networks while that checkout exists).
fn source_tree_weights() -> PathBuf {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("..")
        .join("weights");
    std::fs::canonicalize(&dir).unwrap_or(dir)
}

/// The shipped file name: `vae-eighth.bin` in fast mode, else
/// `vae-paper.bin`.
fn file_name(fast: bool) -> &'static str {
    if fast {
        "vae-eighth.bin"
    } else {
        "vae-paper.bin"
    }
}

/// The weights file to use: `explicit` when given (it must exist);
/// otherwise the shipped file of the mode in `$AIF_ATTENTION_WEIGHTS_DIR`,
/// then in the `weights/` directory of the source tree the package was
/// built from. The defaults never depend on the working directory.
pub fn resolve(explicit: Option<PathBuf>, fast: bool) -> Result<PathBuf> {
    if let Some(p) = explicit {
        if p.is_file() {
            return Ok(p);
        }
        return Err(Error::NotFound(format!(
            "weights: no file {}{}",
            p.display(),
            if p.exists() {
                " (it is not a file)"
            } else {
                ""
            }
        )));
    }
    let name = file_name(fast);
    let mut tried = Vec::new();
    if let Some(dir) = std::env::var_os(WEIGHTS_DIR_VAR) {
        let p = PathBuf::from(dir).join(name);
        if p.is_file() {
            return Ok(p);
        }
        tried.push(format!("{} (${WEIGHTS_DIR_VAR})", p.display()));
    }
    let p = source_tree_weights().join(name);
    if p.is_file() {
        return Ok(p);
    }
    tried.push(format!(
        "{} (the source tree it was built from)",
        p.display()
    ));
    Err(Error::NotFound(format!(
        "no VAE weights: pass weights=PATH, or set {WEIGHTS_DIR_VAR} to a directory holding {name}; looked for {}",
        tried.join(" and ")
    )))
}

/// Loads a VAE the agent can use (latent 8, 3 x 32 x 32 images).
pub fn load(path: &Path) -> Result<Vae<f32>> {
    let (vae, _) = Vae::load(path).map_err(|e| {
        Error::Value(format!(
            "weights: could not load {} as VAE weights: {e}",
            path.display()
        ))
    })?;
    if vae.arch.latent != 8 || vae.arch.image_len() != crate::arrays::IMAGE_LEN {
        return Err(Error::Value(format!(
            "weights: {} holds another architecture ({}); the agent needs latent 8 and 3 x 32 x 32 images",
            path.display(),
            vae.arch
        )));
    }
    Ok(vae)
}
