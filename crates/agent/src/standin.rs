//! Analytic stand-ins for the VAE: a differentiable "soft sphere" decoder and
//! a centroid encoder. They let the agent and the experiments run and be
//! tested without trained weights, and they show what the trained decoder
//! should approximate.

use crate::networks::{LatentDecoder, LatentEncoder};
use aif_filtering::ComponentError;

/// `g(z)`: the grey background with a red Gaussian blob at normalized
/// `(z0, z1)`, mixed in with weight `p = sigmoid(gain z2)`:
/// `pixel = (1 - p m) grey + p m red`, `m = exp(-|x - (z0, z1)|^2 / (2 sigma^2))`.
/// Latents `z3..z7` are ignored.
#[derive(Debug, Clone)]
pub struct SoftSphereDecoder {
    /// Blob width in normalized units (0.2 = 3.2 px).
    pub sigma: f64,
    /// Presence gain of the sigmoid.
    pub presence_gain: f64,
    /// Background grey.
    pub grey: f64,
    size: usize,
    last_z: Vec<f32>,
}

impl SoftSphereDecoder {
    /// A 32 x 32 stand-in.
    pub fn new(sigma: f64, presence_gain: f64) -> Self {
        Self {
            sigma,
            presence_gain,
            grey: 0.8,
            size: 32,
            last_z: Vec::new(),
        }
    }

    fn coord(&self, i: usize) -> f64 {
        2.0 * (i as f64 + 0.5) / self.size as f64 - 1.0
    }
}

impl LatentDecoder for SoftSphereDecoder {
    fn latent_dim(&self) -> usize {
        8
    }
    fn image_len(&self) -> usize {
        3 * self.size * self.size
    }
    fn decode(&mut self, z: &[f32], batch: usize, out: &mut [f32]) -> Result<(), ComponentError> {
        let (s, n) = (self.size, self.size * self.size);
        self.last_z.clear();
        self.last_z.extend_from_slice(z);
        for b in 0..batch {
            let zb = &z[b * 8..(b + 1) * 8];
            let p = 1.0 / (1.0 + (-(self.presence_gain * zb[2] as f64)).exp());
            let o = &mut out[b * 3 * n..(b + 1) * 3 * n];
            for row in 0..s {
                for col in 0..s {
                    let (dx, dy) = (
                        self.coord(col) - zb[0] as f64,
                        self.coord(row) - zb[1] as f64,
                    );
                    let m = (-(dx * dx + dy * dy) / (2.0 * self.sigma * self.sigma)).exp();
                    let k = p * m;
                    let c = row * s + col;
                    o[c] = ((1.0 - k) * self.grey + k) as f32;
                    o[n + c] = ((1.0 - k) * self.grey) as f32;
                    o[2 * n + c] = ((1.0 - k) * self.grey) as f32;
                }
            }
        }
        Ok(())
    }
    fn decode_vjp(&mut self, upstream: &[f32], out_z: &mut [f32]) -> Result<(), ComponentError> {
        let (s, n) = (self.size, self.size * self.size);
        let batch = self.last_z.len() / 8;
        if upstream.len() != batch * 3 * n || out_z.len() != batch * 8 {
            return Err("soft-sphere VJP: buffer sizes do not match the last decode".into());
        }
        for b in 0..batch {
            let zb = &self.last_z[b * 8..(b + 1) * 8];
            let p = 1.0 / (1.0 + (-(self.presence_gain * zb[2] as f64)).exp());
            let dp = self.presence_gain * p * (1.0 - p);
            let up = &upstream[b * 3 * n..(b + 1) * 3 * n];
            let mut g = [0.0f64; 3];
            for row in 0..s {
                for col in 0..s {
                    let (dx, dy) = (
                        self.coord(col) - zb[0] as f64,
                        self.coord(row) - zb[1] as f64,
                    );
                    let m = (-(dx * dx + dy * dy) / (2.0 * self.sigma * self.sigma)).exp();
                    let c = row * s + col;
                    // d pixel / d k: red (1 - grey), green/blue (-grey).
                    let dk = up[c] as f64 * (1.0 - self.grey)
                        - (up[n + c] as f64 + up[2 * n + c] as f64) * self.grey;
                    let s2 = self.sigma * self.sigma;
                    g[0] += dk * p * m * dx / s2;
                    g[1] += dk * p * m * dy / s2;
                    g[2] += dk * dp * m;
                }
            }
            let o = &mut out_z[b * 8..(b + 1) * 8];
            o.iter_mut().for_each(|v| *v = 0.0);
            for k in 0..3 {
                o[k] = g[k] as f32;
            }
        }
        Ok(())
    }
}

/// Encoder stand-in: `z = (r(s), +1, 0, ...)` with `r(s)` the red centroid,
/// or `(0, 0, -1, 0, ...)` when the image has no red.
#[derive(Debug, Clone, Default)]
pub struct CentroidEncoder;

impl LatentEncoder for CentroidEncoder {
    fn latent_dim(&self) -> usize {
        8
    }
    fn image_len(&self) -> usize {
        3 * 32 * 32
    }
    fn encode_mean(
        &mut self,
        images: &[f32],
        batch: usize,
        out: &mut [f32],
    ) -> Result<(), ComponentError> {
        use aif_precision::{PixelGrid, RedRegionCentroid, SalienceLocator, REDNESS_THRESHOLD};
        let locator = RedRegionCentroid::new(PixelGrid::paper(), REDNESS_THRESHOLD);
        for b in 0..batch {
            let img: Vec<f64> = images[b * 3072..(b + 1) * 3072]
                .iter()
                .map(|&v| v as f64)
                .collect();
            let o = &mut out[b * 8..(b + 1) * 8];
            o.iter_mut().for_each(|v| *v = 0.0);
            match locator.locate(&img) {
                Some([u, v]) => {
                    o[0] = u as f32;
                    o[1] = v as f32;
                    o[2] = 1.0;
                }
                None => o[2] = -1.0,
            }
        }
        Ok(())
    }
}
