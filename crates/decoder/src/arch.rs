//! The architecture description shared by the networks and the weights file.

use crate::{Error, Result};
use serde::{Deserialize, Serialize};

/// Channel widths and sizes of the VAE. The default is the paper's network.
///
/// `widths = [w0, w1, ..., wB]` gives `B` residual blocks: the encoder goes
/// `3 -> w0` (3x3 conv) and then `w0 -> w1 -> ... -> wB` with downscaling
/// blocks; the decoder mirrors it from a `wB x 2 x 2` tensor up to `w0` and
/// a 3x3 conv to `image_channels`. The image side is therefore `2 * 2^B`
/// (32 for the paper's five widths).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Architecture {
    /// Channel widths, shallow to deep (paper: 32, 64, 128, 256, 512).
    pub widths: Vec<usize>,
    /// Width of the fully connected hidden layer (paper: 64).
    pub hidden: usize,
    /// Latent dimension (paper: 8).
    pub latent: usize,
    /// Image channels (3, RGB).
    pub image_channels: usize,
}

impl Default for Architecture {
    fn default() -> Self {
        Self::paper()
    }
}

impl std::fmt::Display for Architecture {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "widths {:?}, hidden {}, latent {}, {} image channels ({}x{})",
            self.widths,
            self.hidden,
            self.latent,
            self.image_channels,
            self.image_size(),
            self.image_size()
        )
    }
}

impl Architecture {
    /// The paper's network (appendix; MODEL.md section 7).
    pub fn paper() -> Self {
        Architecture {
            widths: vec![32, 64, 128, 256, 512],
            hidden: 64,
            latent: 8,
            image_channels: 3,
        }
    }

    /// A custom architecture, validated.
    pub fn new(widths: Vec<usize>, hidden: usize, latent: usize) -> Result<Self> {
        let a = Architecture {
            widths,
            hidden,
            latent,
            image_channels: 3,
        };
        a.validate()?;
        Ok(a)
    }

    /// Checks that the sizes are usable (and not absurd).
    pub fn validate(&self) -> Result<()> {
        if self.widths.len() < 2 || self.widths.len() > 8 {
            return Err(Error::Config(format!(
                "need 2..=8 widths (1..=7 residual blocks), got {}",
                self.widths.len()
            )));
        }
        let bad = |v: usize| v == 0 || v > 1 << 14;
        if self.widths.iter().any(|&w| bad(w) || w < 2)
            || bad(self.hidden)
            || bad(self.latent)
            || bad(self.image_channels)
        {
            return Err(Error::Config(format!("unusable sizes: {self}")));
        }
        Ok(())
    }

    /// Number of residual blocks per network.
    pub fn blocks(&self) -> usize {
        self.widths.len() - 1
    }

    /// Image side in pixels (`2 * 2^blocks`).
    pub fn image_size(&self) -> usize {
        2usize << self.widths.len().saturating_sub(1).min(20)
    }

    /// Values per image (`channels * side^2`).
    pub fn image_len(&self) -> usize {
        self.image_channels * self.image_size() * self.image_size()
    }

    /// Deepest width.
    pub fn deepest(&self) -> usize {
        *self.widths.last().unwrap_or(&1)
    }

    /// Multiply-accumulates of one decoder forward pass on one sample.
    pub fn decoder_macs(&self) -> u64 {
        let mut macs = (self.latent * self.hidden + self.hidden * self.deepest() * 4) as u64;
        let mut side = 2u64;
        for i in (0..self.blocks()).rev() {
            let (cin, cout) = (self.widths[i + 1] as u64, self.widths[i] as u64);
            let mid = (cin / 2).max(1);
            let (p, p2) = (side * side, 4 * side * side);
            macs += cin * mid * p + mid * mid * 16 * p + mid * cout * p2 + cin * cout * p;
            side *= 2;
        }
        macs += (self.widths[0] * self.image_channels * 9) as u64 * side * side;
        macs
    }
}
