//! Labelled training images for the VAE, streamed from a seeded generator.
//!
//! Labels (MODEL.md section 7): `y = (u_n, v_n, presence, 0, 0, 0, 0, 0)`,
//! with `(u_n, v_n)` the normalized projection of the sphere's centre and
//! presence +1 when that centre projects within `[-2, 34]` px; an image with
//! no sphere is labelled `(0, 0, -1, 0, ...)`. The distribution is documented
//! in `docs/training-data.md`.

use crate::camera::Orientation;
use crate::error::{Result, SceneError};
use crate::scene::{Scene, Sphere, ABSENT_POSITION};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Length of a label vector (the latent size of the paper's VAE).
pub const LABEL_LEN: usize = 8;

/// The sampling distribution of the training images.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SamplingConfig {
    /// Fraction of images with no sphere.
    pub absent_fraction: f64,
    /// Range of the projected centre in pixels, both axes (`[-2, 34]`: the
    /// presence window, so partly visible spheres are included).
    pub centre_range_px: [f64; 2],
    /// Range of the sphere's distance from the camera (the Posner and reach
    /// targets lie at 4.0 .. 5.83).
    pub distance_range: [f64; 2],
    /// Fraction of images taken from a turned camera (the reach task).
    pub turned_fraction: f64,
    /// Largest |pitch| and |yaw| of a turned camera, degrees.
    pub max_turn_deg: f64,
    /// Fraction of present spheres drawn faint: blended over the background
    /// with opacity `alpha ~ U(0, 1)` and labelled presence
    /// `faint_floor + (1 - faint_floor) alpha`, so the decoder learns a
    /// sphere that strengthens as `z2` rises (what the agent's detection
    /// needs, MODEL.md section 7).
    pub faint_fraction: f64,
    /// Presence label of the faintest sphere (default -0.6, the recipe of
    /// the shipped paper-width model): the label runs from the floor
    /// (nothing drawn) to 1 (opaque) with the opacity, which leaves a gap
    /// `[-1, floor]` between the absent label and the faintest sphere. A
    /// floor of -1 makes the sphere appear as soon as `z2` leaves -1; with
    /// it the agent's detection is much faster than the paper's (the
    /// presence update runs at the clip; docs/training.md).
    pub faint_floor: f64,
    /// Blur of the faintest sphere, px: a faint sphere of opacity `alpha`
    /// is blurred with a Gaussian of standard deviation
    /// `faint_blur_px (1 - alpha)` (mass preserved), so a weak presence
    /// belief predicts a faint, diffuse blob whose gradient reaches targets
    /// some pixels away, and sharpens into the sphere as `z2` rises.
    /// Default 0 (off): with a floor of -1 and a blur of 4 px the quarter
    /// model's empty-background error doubled (docs/training-data.md).
    pub faint_blur_px: f64,
    /// Label absent images with a random position over the presence window
    /// (instead of (0, 0)): nothing in the image tells the position, so the
    /// decoder learns to draw the empty background at every position.
    pub random_absent_position: bool,
    /// Upper end of the presence label of absent images: absent images are
    /// labelled `U(-1, absent_presence_max)` (default -1: exactly -1, and
    /// no draw is made, so the data of earlier recipes are unchanged). A
    /// range teaches the decoder to draw the empty scene, whatever the
    /// position, over the whole range of low presence.
    pub absent_presence_max: f64,
}

impl Default for SamplingConfig {
    fn default() -> Self {
        Self {
            absent_fraction: 0.2,
            centre_range_px: [-2.0, 34.0],
            distance_range: [3.8, 6.0],
            turned_fraction: 0.5,
            max_turn_deg: 30.0,
            faint_fraction: 0.2,
            faint_floor: -0.6,
            faint_blur_px: 0.0,
            random_absent_position: true,
            absent_presence_max: -1.0,
        }
    }
}

impl SamplingConfig {
    /// Renders of the scene as a camera sees it: the default distribution
    /// without faint spheres (every present sphere opaque, labels +1 / -1).
    /// Evaluation uses it: faint spheres are a training device, not scenes.
    pub fn scene_renders() -> Self {
        Self {
            faint_fraction: 0.0,
            ..Self::default()
        }
    }

    /// Checks the ranges.
    pub fn validate(&self) -> Result<()> {
        let bad = |name: &str, reason: String| {
            Err(SceneError::InvalidParameter {
                name: name.into(),
                reason,
            })
        };
        for (name, f) in [
            ("absent_fraction", self.absent_fraction),
            ("turned_fraction", self.turned_fraction),
        ] {
            if !(0.0..=1.0).contains(&f) {
                return bad(name, format!("must be in [0, 1], got {f}"));
            }
        }
        let [lo, hi] = self.centre_range_px;
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            return bad("centre_range_px", format!("{lo} .. {hi}"));
        }
        let [lo, hi] = self.distance_range;
        if !(lo.is_finite() && hi.is_finite() && 1.0 < lo && lo < hi) {
            return bad(
                "distance_range",
                format!("{lo} .. {hi} (need 1 < lo < hi: outside the sphere)"),
            );
        }
        if !(self.faint_floor.is_finite() && (-1.0..1.0).contains(&self.faint_floor)) {
            return bad(
                "faint_floor",
                format!("{} (need -1 <= floor < 1)", self.faint_floor),
            );
        }
        if !(self.faint_blur_px.is_finite() && (0.0..=16.0).contains(&self.faint_blur_px)) {
            return bad(
                "faint_blur_px",
                format!("{} (need 0 ..= 16)", self.faint_blur_px),
            );
        }
        if !(self.absent_presence_max.is_finite()
            && (-1.0..1.0).contains(&self.absent_presence_max))
        {
            return bad(
                "absent_presence_max",
                format!("{} (need -1 <= max < 1)", self.absent_presence_max),
            );
        }
        if !(self.max_turn_deg.is_finite() && (0.0..=80.0).contains(&self.max_turn_deg)) {
            return bad(
                "max_turn_deg",
                format!("{} (need 0 ..= 80)", self.max_turn_deg),
            );
        }
        Ok(())
    }
}

/// One labelled sample's geometry (what was drawn).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleInfo {
    /// Camera orientation.
    pub orientation: Orientation,
    /// Sphere centre (the absent position when no sphere).
    pub centre: [f64; 3],
    /// The label.
    pub label: [f32; LABEL_LEN],
    /// Opacity the sphere is drawn with (1: solid; 0 when absent).
    pub opacity: f64,
}

/// Separable Gaussian blur (standard deviation `sigma` px, kernel radius
/// `ceil(3 sigma)`, zero outside the image) of one `w x h` plane, in place.
/// Applied to the sphere's excess over the background, so the blur keeps
/// the red mass that stays in view.
pub fn blur_plane(plane: &mut [f32], w: usize, h: usize, sigma: f64) {
    if sigma < 0.25 || plane.len() != w * h {
        return;
    }
    let r = (3.0 * sigma).ceil() as isize;
    let kernel: Vec<f32> = (-r..=r)
        .map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp())
        .map(|v| v as f32)
        .collect();
    let total: f32 = kernel.iter().sum();
    let kernel: Vec<f32> = kernel.iter().map(|k| k / total).collect();
    let mut tmp = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut acc = 0.0;
            for (j, kv) in kernel.iter().enumerate() {
                let xs = x as isize + j as isize - r;
                if (0..w as isize).contains(&xs) {
                    acc += kv * plane[y * w + xs as usize];
                }
            }
            tmp[y * w + x] = acc;
        }
    }
    for y in 0..h {
        for x in 0..w {
            let mut acc = 0.0;
            for (j, kv) in kernel.iter().enumerate() {
                let ys = y as isize + j as isize - r;
                if (0..h as isize).contains(&ys) {
                    acc += kv * tmp[ys as usize * w + x];
                }
            }
            plane[y * w + x] = acc;
        }
    }
}

/// Streams labelled renders of the paper's scene from a seeded generator:
/// the same seed gives the same images in the same order.
#[derive(Debug, Clone)]
pub struct TrainingSampler {
    scene: Scene,
    config: SamplingConfig,
    rng: ChaCha8Rng,
}

impl TrainingSampler {
    /// A sampler over the paper's scene.
    pub fn new(config: SamplingConfig, seed: u64) -> Result<Self> {
        config.validate()?;
        Ok(Self {
            scene: Scene::paper(),
            config,
            rng: ChaCha8Rng::seed_from_u64(seed),
        })
    }

    /// The scene (camera) the sampler renders.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// Draws the geometry of the next sample without rendering it.
    pub fn next_info(&mut self) -> SampleInfo {
        let c = self.config;
        let cam = self.scene.camera;
        let turn = if self.rng.random::<f64>() < c.turned_fraction {
            let m = c.max_turn_deg;
            Orientation {
                pitch_deg: self.rng.random_range(-m..=m),
                yaw_deg: self.rng.random_range(-m..=m),
            }
        } else {
            Orientation::default()
        };
        let absent = self.rng.random::<f64>() < c.absent_fraction;
        let [lo, hi] = c.centre_range_px;
        let (pu, pv) = (self.rng.random_range(lo..hi), self.rng.random_range(lo..hi));
        let [u_n, v_n] = cam.to_normalized(pu, pv);
        let mut label = [0.0; LABEL_LEN];
        if absent {
            label[2] = if c.absent_presence_max > -1.0 {
                self.rng.random_range(-1.0..=c.absent_presence_max) as f32
            } else {
                -1.0
            };
            if c.random_absent_position {
                label[0] = u_n as f32;
                label[1] = v_n as f32;
            }
            return SampleInfo {
                orientation: turn,
                centre: ABSENT_POSITION,
                label,
                opacity: 0.0,
            };
        }
        let opacity = if self.rng.random::<f64>() < c.faint_fraction {
            self.rng.random::<f64>()
        } else {
            1.0
        };
        let [dlo, dhi] = c.distance_range;
        let d = self.rng.random_range(dlo..dhi);
        let ray = cam.ray(pu, pv, turn);
        let p = cam.position;
        let centre = [p[0] + d * ray[0], p[1] + d * ray[1], p[2] + d * ray[2]];
        label[0] = u_n as f32;
        label[1] = v_n as f32;
        label[2] = (c.faint_floor + (1.0 - c.faint_floor) * opacity) as f32;
        SampleInfo {
            orientation: turn,
            centre,
            label,
            opacity,
        }
    }

    /// Renders the next sample into `image` (`3 x 32 x 32`) and returns its
    /// geometry and label.
    pub fn next_into(&mut self, image: &mut [f32]) -> Result<SampleInfo> {
        let info = self.next_info();
        self.scene.objects[0] = Sphere::red(info.centre);
        self.scene.render(info.orientation, image)?;
        if info.opacity < 1.0 {
            // The background is uniform: blending the render over it is exact.
            let sigma = self.config.faint_blur_px * (1.0 - info.opacity);
            let (w, h) = (self.scene.camera.width, self.scene.camera.height);
            let n = image.len() / 3;
            for (k, plane) in image.chunks_exact_mut(n).enumerate() {
                let bg = self.scene.background[k];
                for v in plane.iter_mut() {
                    *v = info.opacity as f32 * (*v - bg);
                }
                blur_plane(plane, w, h, sigma);
                for v in plane.iter_mut() {
                    *v += bg;
                }
            }
        }
        Ok(info)
    }

    /// Renders `n` samples: images (`n x 3072`) and labels (`n x 8`).
    pub fn batch(&mut self, n: usize, images: &mut Vec<f32>, labels: &mut Vec<f32>) -> Result<()> {
        let len = self.scene.image_len();
        images.clear();
        images.resize(n * len, 0.0);
        labels.clear();
        for k in 0..n {
            let info = self.next_into(&mut images[k * len..(k + 1) * len])?;
            labels.extend_from_slice(&info.label);
        }
        Ok(())
    }
}
