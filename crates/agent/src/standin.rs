//! Analytic stand-ins for the VAE: a differentiable "soft sphere" decoder and
//! a centroid encoder. They let the agent and the experiments run and be
//! tested without trained weights, and they show what the trained decoder
//! should approximate.

use crate::networks::{LatentDecoder, LatentEncoder};
use aif_filtering::ComponentError;

/// `g(z)`: the grey background with a red Gaussian blob at normalized
/// `(z0, z1)`, mixed in with weight
/// `p = floor + (1 - floor) sigmoid(gain (z2 - mid))` (floor and mid 0 unless
/// set with [`SoftSphereDecoder::with_presence`]):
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
    /// Presence at which the sigmoid is half way (0).
    pub presence_mid: f64,
    /// Blob strength that no presence removes (0): a faint sphere drawn at
    /// `(z0, z1)` even in an empty scene.
    pub presence_floor: f64,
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
            presence_mid: 0.0,
            presence_floor: 0.0,
            size: 32,
            last_z: Vec::new(),
        }
    }

    /// The same stand-in with the sigmoid centred on `mid` and a blob
    /// strength of at least `floor` (in `[0, 1)`) at every presence.
    pub fn with_presence(mut self, mid: f64, floor: f64) -> Self {
        self.presence_mid = mid;
        self.presence_floor = floor;
        self
    }

    /// Blob strength `p(z2)` and its derivative.
    fn presence(&self, z2: f32) -> (f64, f64) {
        let s = 1.0 / (1.0 + (-(self.presence_gain * (z2 as f64 - self.presence_mid))).exp());
        let scale = 1.0 - self.presence_floor;
        (
            self.presence_floor + scale * s,
            scale * self.presence_gain * s * (1.0 - s),
        )
    }
}

/// Calls `each(pixel, m, dx, dy)` for every pixel of a `size x size` grid
/// spanning `[-1, 1]^2` (row-major): `(dx, dy)` is the pixel's centre minus
/// `(z0, z1)` and `m = exp(-(dx^2 + dy^2) / (2 sigma^2))` the blob's
/// profile there. The one blob of both stand-ins, forward and VJP.
fn for_each_blob_pixel(
    size: usize,
    z0: f32,
    z1: f32,
    sigma: f64,
    mut each: impl FnMut(usize, f64, f64, f64),
) {
    let coord = |i: usize| 2.0 * (i as f64 + 0.5) / size as f64 - 1.0;
    for row in 0..size {
        for col in 0..size {
            let (dx, dy) = (coord(col) - z0 as f64, coord(row) - z1 as f64);
            let m = (-(dx * dx + dy * dy) / (2.0 * sigma * sigma)).exp();
            each(row * size + col, m, dx, dy);
        }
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
            let (p, _) = self.presence(zb[2]);
            let o = &mut out[b * 3 * n..(b + 1) * 3 * n];
            let grey = self.grey;
            for_each_blob_pixel(s, zb[0], zb[1], self.sigma, |c, m, _, _| {
                let k = p * m;
                o[c] = ((1.0 - k) * grey + k) as f32;
                o[n + c] = ((1.0 - k) * grey) as f32;
                o[2 * n + c] = ((1.0 - k) * grey) as f32;
            });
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
            let (p, dp) = self.presence(zb[2]);
            let up = &upstream[b * 3 * n..(b + 1) * 3 * n];
            let mut g = [0.0f64; 3];
            let (grey, s2) = (self.grey, self.sigma * self.sigma);
            for_each_blob_pixel(s, zb[0], zb[1], self.sigma, |c, m, dx, dy| {
                // d pixel / d k: red (1 - grey), green/blue (-grey).
                let dk =
                    up[c] as f64 * (1.0 - grey) - (up[n + c] as f64 + up[2 * n + c] as f64) * grey;
                g[0] += dk * p * m * dx / s2;
                g[1] += dk * p * m * dy / s2;
                g[2] += dk * dp * m;
            });
            let o = &mut out_z[b * 8..(b + 1) * 8];
            o.iter_mut().for_each(|v| *v = 0.0);
            for k in 0..3 {
                o[k] = g[k] as f32;
            }
        }
        Ok(())
    }
}

/// Any decoder's picture with a faint red sphere of fixed strength blended
/// over it at `(z0, z1)`, whatever the presence:
/// `pixel = (1 - k) inner + k red`, `k = strength exp(-|x - (z0, z1)|^2 / (2 sigma^2))`
/// on the 32 x 32 grid. A probe of how a decoder that never quite empties
/// the scene moves the beliefs (`docs/findings-not-held.md`); with
/// strength 0 it gives the inner decoder's values unchanged.
pub struct FaintSphereOverlay<D> {
    inner: D,
    sigma: f64,
    strength: f64,
    last_z: Vec<f32>,
    last_inner: Vec<f32>,
    /// Reused buffers of the VJP: the upstream scaled by `1 - k` for the
    /// inner decoder, and the blob's own `(z0, z1)` gradient per latent.
    upstream: Vec<f32>,
    blob_grads: Vec<[f64; 2]>,
}

impl<D: LatentDecoder> FaintSphereOverlay<D> {
    /// Overlays a blob of width `sigma` (normalized units, positive) and
    /// strength `strength` (in `[0, 1)`) on `inner`'s 3 x 32 x 32 pictures.
    pub fn new(inner: D, sigma: f64, strength: f64) -> Result<Self, ComponentError> {
        if !(sigma > 0.0 && sigma.is_finite()) {
            return Err(format!("faint sphere: the width must be positive, not {sigma}").into());
        }
        if !(0.0..1.0).contains(&strength) {
            return Err(
                format!("faint sphere: the strength must be in [0, 1), not {strength}").into(),
            );
        }
        if inner.image_len() != 3 * 32 * 32 || inner.latent_dim() < 2 {
            return Err("faint sphere: the inner decoder must draw 3 x 32 x 32 images from at least 2 latents".into());
        }
        Ok(Self {
            inner,
            sigma,
            strength,
            last_z: Vec::new(),
            last_inner: Vec::new(),
            upstream: Vec::new(),
            blob_grads: Vec::new(),
        })
    }
}

impl<D: LatentDecoder> LatentDecoder for FaintSphereOverlay<D> {
    fn latent_dim(&self) -> usize {
        self.inner.latent_dim()
    }
    fn image_len(&self) -> usize {
        self.inner.image_len()
    }
    fn decode(&mut self, z: &[f32], batch: usize, out: &mut [f32]) -> Result<(), ComponentError> {
        let (dim, len, n) = (self.latent_dim(), self.image_len(), 32 * 32);
        if z.len() != batch * dim || out.len() != batch * len {
            return Err("faint sphere: buffer sizes do not match the batch".into());
        }
        self.inner.decode(z, batch, out)?;
        self.last_z.clear();
        self.last_z.extend_from_slice(z);
        self.last_inner.clear();
        self.last_inner.extend_from_slice(out);
        for (zb, o) in z.chunks_exact(dim).zip(out.chunks_exact_mut(len)) {
            for_each_blob_pixel(32, zb[0], zb[1], self.sigma, |c, m, _, _| {
                let k = self.strength * m;
                o[c] = ((1.0 - k) * o[c] as f64 + k) as f32;
                o[n + c] = ((1.0 - k) * o[n + c] as f64) as f32;
                o[2 * n + c] = ((1.0 - k) * o[2 * n + c] as f64) as f32;
            });
        }
        Ok(())
    }
    fn decode_vjp(&mut self, upstream: &[f32], out_z: &mut [f32]) -> Result<(), ComponentError> {
        let (dim, len, n) = (self.latent_dim(), self.image_len(), 32 * 32);
        let batch = self.last_z.len() / dim;
        if upstream.len() != batch * len || out_z.len() != batch * dim {
            return Err("faint sphere: VJP buffer sizes do not match the last decode".into());
        }
        // pixel = (1 - k) x + k r: d pixel / dx = 1 - k, d pixel / dk = r - x.
        let mut through = std::mem::take(&mut self.upstream);
        through.clear();
        through.extend_from_slice(upstream);
        let mut blob_grads = std::mem::take(&mut self.blob_grads);
        blob_grads.clear();
        let (strength, s2) = (self.strength, self.sigma * self.sigma);
        for b in 0..batch {
            let x = &self.last_inner[b * len..(b + 1) * len];
            let u = &mut through[b * len..(b + 1) * len];
            let mut g = [0.0f64; 2];
            for_each_blob_pixel(
                32,
                self.last_z[b * dim],
                self.last_z[b * dim + 1],
                self.sigma,
                |c, m, dx, dy| {
                    let k = strength * m;
                    let dk = u[c] as f64 * (1.0 - x[c] as f64)
                        - u[n + c] as f64 * x[n + c] as f64
                        - u[2 * n + c] as f64 * x[2 * n + c] as f64;
                    g[0] += dk * k * dx / s2;
                    g[1] += dk * k * dy / s2;
                    for ch in [c, n + c, 2 * n + c] {
                        u[ch] = ((1.0 - k) * u[ch] as f64) as f32;
                    }
                },
            );
            blob_grads.push(g);
        }
        let result = self.inner.decode_vjp(&through, out_z);
        self.upstream = through;
        if result.is_ok() {
            for (o, g) in out_z.chunks_exact_mut(dim).zip(&blob_grads) {
                o[0] += g[0] as f32;
                o[1] += g[1] as f32;
            }
        }
        self.blob_grads = blob_grads;
        result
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

/// A probe of the detection-profile calibration (docs/training.md): the
/// inner decoder read at presence `gain z2 + offset`, minus its own picture
/// at the resting presence `rest = offset - gain` (the belief's clip at
/// `z2 = -1`) plus the background:
/// `g(z) = D(z0, z1, gain z2 + offset, ...) - D(z0, z1, rest, ...) + grey`.
/// At rest it draws exactly the background whatever the believed position
/// (no empty-scene attractor, no pull), and its presence derivative there is
/// `gain` times the inner decoder's at `rest`. Two inner decoders (one per
/// reading) keep their own state for the VJP.
pub struct RestRecentredDecoder<D> {
    at_belief: D,
    at_rest: D,
    gain: f32,
    offset: f32,
    grey: f32,
    z: Vec<f32>,
    z_rest: Vec<f32>,
    rest_image: Vec<f32>,
    grad: Vec<f32>,
}

impl<D: LatentDecoder> RestRecentredDecoder<D> {
    /// Wraps two copies of one decoder (`at_belief`, `at_rest`); `gain`
    /// finite and positive, `offset` finite, the latent at least 3 long.
    pub fn new(at_belief: D, at_rest: D, gain: f64, offset: f64) -> Result<Self, ComponentError> {
        if !(gain.is_finite() && gain > 0.0 && offset.is_finite()) {
            return Err(format!(
                "recentred decoder: gain {gain} and offset {offset} must be finite, gain > 0"
            )
            .into());
        }
        if at_belief.latent_dim() < 3
            || at_belief.latent_dim() != at_rest.latent_dim()
            || at_belief.image_len() != at_rest.image_len()
        {
            return Err("recentred decoder: the two decoders must share a latent of at least 3 and an image size".into());
        }
        Ok(Self {
            at_belief,
            at_rest,
            gain: gain as f32,
            offset: offset as f32,
            grey: 0.8,
            z: Vec::new(),
            z_rest: Vec::new(),
            rest_image: Vec::new(),
            grad: Vec::new(),
        })
    }
}

impl<D: LatentDecoder> LatentDecoder for RestRecentredDecoder<D> {
    fn latent_dim(&self) -> usize {
        self.at_belief.latent_dim()
    }
    fn image_len(&self) -> usize {
        self.at_belief.image_len()
    }
    fn decode(&mut self, z: &[f32], batch: usize, out: &mut [f32]) -> Result<(), ComponentError> {
        let dim = self.latent_dim();
        if z.len() != batch * dim || out.len() != batch * self.image_len() {
            return Err("recentred decoder: buffer sizes do not match the batch".into());
        }
        self.z.clear();
        self.z.extend_from_slice(z);
        self.z_rest.clear();
        self.z_rest.extend_from_slice(z);
        for (zb, rb) in self
            .z
            .chunks_exact_mut(dim)
            .zip(self.z_rest.chunks_exact_mut(dim))
        {
            zb[2] = self.gain * zb[2] + self.offset;
            rb[2] = self.offset - self.gain;
        }
        self.at_belief.decode(&self.z, batch, out)?;
        self.rest_image.resize(out.len(), 0.0);
        self.at_rest
            .decode(&self.z_rest, batch, &mut self.rest_image)?;
        for (o, r) in out.iter_mut().zip(&self.rest_image) {
            *o = *o - *r + self.grey;
        }
        Ok(())
    }
    fn decode_vjp(&mut self, upstream: &[f32], out_z: &mut [f32]) -> Result<(), ComponentError> {
        let dim = self.latent_dim();
        self.at_belief.decode_vjp(upstream, out_z)?;
        self.grad.resize(out_z.len(), 0.0);
        self.at_rest.decode_vjp(upstream, &mut self.grad)?;
        for (o, g) in out_z.chunks_exact_mut(dim).zip(self.grad.chunks_exact(dim)) {
            for (j, (oj, gj)) in o.iter_mut().zip(g).enumerate() {
                // The rest reading's presence is a constant.
                if j == 2 {
                    *oj *= self.gain;
                } else {
                    *oj -= gj;
                }
            }
        }
        Ok(())
    }
}
