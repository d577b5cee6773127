//! Spheres on a uniform background, rendered anti-aliased.

use crate::camera::{Camera, Orientation};
use crate::error::{finite, Result, SceneError};
use serde::{Deserialize, Serialize};

/// Where an absent object is parked: behind the camera (MODEL.md section 1).
pub const ABSENT_POSITION: [f64; 3] = [-1.0, 0.0, 1.0];

/// Pure red.
pub const RED: [f32; 3] = [1.0, 0.0, 0.0];

/// The background grey.
pub const GREY: [f32; 3] = [0.8, 0.8, 0.8];

/// A flat-shaded (ambient-only) sphere.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sphere {
    /// Centre in world coordinates.
    pub centre: [f64; 3],
    /// Radius (the experiments use 0.5).
    pub radius: f64,
    /// RGB colour in [0, 1].
    pub colour: [f32; 3],
}

impl Sphere {
    /// The experiments' red sphere of radius 0.5 at `centre`.
    pub fn red(centre: [f64; 3]) -> Self {
        Self {
            centre,
            radius: 0.5,
            colour: RED,
        }
    }

    /// Checks the sphere.
    pub fn validate(&self) -> Result<()> {
        finite("sphere centre", &self.centre)?;
        if !(self.radius.is_finite() && self.radius > 0.0) {
            return Err(SceneError::InvalidParameter {
                name: "sphere radius".into(),
                reason: format!("must be finite and > 0, got {}", self.radius),
            });
        }
        if self
            .colour
            .iter()
            .any(|c| !(c.is_finite() && (0.0..=1.0).contains(c)))
        {
            return Err(SceneError::InvalidParameter {
                name: "sphere colour".into(),
                reason: format!("components must be in [0, 1], got {:?}", self.colour),
            });
        }
        Ok(())
    }
}

/// The scene: camera, background and objects.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    /// The camera.
    pub camera: Camera,
    /// Background colour.
    pub background: [f32; 3],
    /// Objects.
    pub objects: Vec<Sphere>,
    /// Supersampling factor per axis (each pixel averages `n x n` rays).
    pub supersample: usize,
}

impl Default for Scene {
    fn default() -> Self {
        Self {
            camera: Camera::default(),
            background: GREY,
            objects: Vec::new(),
            supersample: 4,
        }
    }
}

impl Scene {
    /// The experiments' scene: default camera, grey background, one red
    /// sphere parked at the absent position.
    pub fn paper() -> Self {
        Self {
            objects: vec![Sphere::red(ABSENT_POSITION)],
            ..Self::default()
        }
    }

    /// Values per image (`3 * width * height`).
    pub fn image_len(&self) -> usize {
        3 * self.camera.width * self.camera.height
    }

    /// Checks the scene.
    pub fn validate(&self) -> Result<()> {
        self.camera.validate()?;
        if !(1..=16).contains(&self.supersample) {
            return Err(SceneError::InvalidParameter {
                name: "supersample".into(),
                reason: format!("{} (need 1..=16)", self.supersample),
            });
        }
        for o in &self.objects {
            o.validate()?;
        }
        Ok(())
    }

    /// Moves object `index`.
    pub fn set_position(&mut self, index: usize, centre: [f64; 3]) -> Result<()> {
        finite("object position", &centre)?;
        let count = self.objects.len();
        let o = self
            .objects
            .get_mut(index)
            .ok_or(SceneError::NoSuchObject { index, count })?;
        o.centre = centre;
        Ok(())
    }

    /// Renders the view from `orientation` into `out` (channel-first RGB,
    /// `3 x height x width`, f32 in [0, 1]).
    ///
    /// Anti-aliasing: each pixel averages `supersample^2` rays, and each ray's
    /// coverage of a sphere ramps linearly over one sub-pixel across the
    /// silhouette, `clamp(1/2 + (r - p) / w, 0, 1)` with `p` the ray's
    /// distance from the centre and `w` the sub-pixel's footprint at that
    /// depth. The image is therefore a continuous function of the objects'
    /// positions and of the orientation. Overlaps composite far to near.
    ///
    /// Pixels whose centre ray proves that none of their rays touches an
    /// object are filled with the background directly (the same bits as
    /// tracing their rays; `tests/scene.rs` checks it against
    /// [`render_every_ray`](Self::render_every_ray)): about 12x faster for the experiments' one sphere
    /// (`cargo xtask bench` prints both figures).
    pub fn render(&self, orientation: Orientation, out: &mut [f32]) -> Result<()> {
        self.render_with(orientation, out, true)
    }

    /// [`render`](Self::render) with every ray of every pixel traced (no
    /// pixel is filled with the background unseen): the same bits, slower.
    /// The reference the culling is tested against (`tests/scene.rs`) and
    /// the baseline of `cargo xtask bench`'s render figure.
    pub fn render_every_ray(&self, orientation: Orientation, out: &mut [f32]) -> Result<()> {
        self.render_with(orientation, out, false)
    }

    fn render_with(&self, orientation: Orientation, out: &mut [f32], cull: bool) -> Result<()> {
        self.validate()?;
        finite(
            "camera orientation",
            &[orientation.pitch_deg, orientation.yaw_deg],
        )?;
        if out.len() != self.image_len() {
            return Err(SceneError::DimensionMismatch {
                what: "image buffer".into(),
                expected: self.image_len(),
                found: out.len(),
            });
        }
        let cam = &self.camera;
        let (w, h) = (cam.width, cam.height);
        let n = w * h;
        let ss = self.supersample;
        let f_px = cam.focal_px();
        let f_sub = f_px * ss as f64;
        let o = cam.position;
        let rotation = orientation.rotation();
        // Objects with their offsets from the camera and, when culling and
        // where one exists, the value of `d . centre ray` (`dist cos`) at or
        // below which a pixel's centre ray proves that none of the pixel's
        // rays touches the object (see `miss_cosine`).
        let objects: Vec<(&Sphere, [f64; 3], f64, Option<f64>)> = self
            .objects
            .iter()
            .map(|s| {
                let d = [s.centre[0] - o[0], s.centre[1] - o[1], s.centre[2] - o[2]];
                let dist2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
                let miss = cull
                    .then(|| miss_cosine(s.radius, dist2, f_px, f_sub, ss))
                    .flatten()
                    .map(|cos_miss| cos_miss * dist2.sqrt());
                (s, d, dist2, miss)
            })
            .collect();
        // A pixel that no ray of which touches an object is the background,
        // summed and scaled exactly as the ray loop below would (same bits).
        let inv = 1.0 / (ss * ss) as f64;
        let background = {
            let c = self.background.map(f64::from);
            let mut acc = [0.0f64; 3];
            for _ in 0..ss * ss {
                for k in 0..3 {
                    acc[k] += c[k];
                }
            }
            acc.map(|a| (a * inv) as f32)
        };
        let mut near: Vec<(&Sphere, [f64; 3], f64)> = Vec::with_capacity(objects.len());
        let mut hits: Vec<(f64, f64, [f32; 3])> = Vec::with_capacity(objects.len());
        for row in 0..h {
            for col in 0..w {
                let cell = row * w + col;
                let centre_ray =
                    cam.ray_rotated_with_focal(col as f64 + 0.5, row as f64 + 0.5, &rotation, f_px);
                near.clear();
                for &(s, d, dist2, miss_dot) in &objects {
                    let touches = miss_dot.is_none_or(|miss_dot| {
                        d[0] * centre_ray[0] + d[1] * centre_ray[1] + d[2] * centre_ray[2]
                            > miss_dot
                    });
                    if touches {
                        near.push((s, d, dist2));
                    }
                }
                if cull && near.is_empty() {
                    for k in 0..3 {
                        out[k * n + cell] = background[k];
                    }
                    continue;
                }
                let mut acc = [0.0f64; 3];
                for sy in 0..ss {
                    for sx in 0..ss {
                        let u = col as f64 + (sx as f64 + 0.5) / ss as f64;
                        let v = row as f64 + (sy as f64 + 0.5) / ss as f64;
                        let dir = cam.ray_rotated_with_focal(u, v, &rotation, f_px);
                        hits.clear();
                        for (s, d, dist2) in &near {
                            let t = d[0] * dir[0] + d[1] * dir[1] + d[2] * dir[2];
                            if t <= 0.0 {
                                continue;
                            }
                            let p = (dist2 - t * t).max(0.0).sqrt();
                            let footprint = t / f_sub;
                            let cov = (0.5 + (s.radius - p) / footprint).clamp(0.0, 1.0);
                            if cov > 0.0 {
                                hits.push((t, cov, s.colour));
                            }
                        }
                        let mut c = [
                            self.background[0] as f64,
                            self.background[1] as f64,
                            self.background[2] as f64,
                        ];
                        if !hits.is_empty() {
                            hits.sort_by(|a, b| b.0.total_cmp(&a.0));
                            for &(_, cov, col) in &hits {
                                for k in 0..3 {
                                    c[k] = cov * col[k] as f64 + (1.0 - cov) * c[k];
                                }
                            }
                        }
                        for k in 0..3 {
                            acc[k] += c[k];
                        }
                    }
                }
                for k in 0..3 {
                    out[k * n + cell] = (acc[k] * inv) as f32;
                }
            }
        }
        Ok(())
    }

    /// Renders into a new buffer.
    pub fn render_image(&self, orientation: Orientation) -> Result<Vec<f32>> {
        let mut out = vec![0.0; self.image_len()];
        self.render(orientation, &mut out)?;
        Ok(out)
    }
}

/// The cosine of the angle between a pixel's centre ray and the direction
/// to a sphere's centre at or below which no ray of the pixel touches the
/// sphere; `None` where no such angle exists (the camera inside or next to
/// the sphere). A ray at angle `theta` from the centre direction (at distance
/// `dist`) has coverage `> 0` only where `dist sin(theta) < r + t / (2 f_sub)`
/// with `t = dist cos(theta) <= dist` (see [`Scene::render`]), so every ray with
/// `sin(theta) >= s0 = (r + dist / (2 f_sub)) / dist` misses, and so does
/// every ray with `cos(theta) <= 0` (behind: `t <= 0`). A pixel's rays lie
/// within `alpha` of its centre ray: their image-plane offsets are at most
/// `sqrt(2) (1/2 - 1/(2 ss))` px, at least `f_px` from the pinhole, which
/// subtends at most that length over `f_px` (radial projection onto the
/// sphere of radius `f_px` does not lengthen chords; the arc exceeds its
/// chord by under 0.01% at this size, covered by the factor 1.01). So a centre
/// ray at `theta_c >= asin(s0) + alpha` (plus a margin of 1e-6 rad, far
/// above rounding) proves a miss for the whole pixel.
fn miss_cosine(radius: f64, dist2: f64, f_px: f64, f_sub: f64, ss: usize) -> Option<f64> {
    let dist = dist2.sqrt();
    let s0 = (radius + dist / (2.0 * f_sub)) / dist;
    // >= 1 (infinite at dist 0; NaN refused too): no angle proves a miss.
    if s0.is_nan() || s0 >= 1.0 {
        return None;
    }
    let offset_px = std::f64::consts::SQRT_2 * (0.5 - 0.5 / ss as f64);
    let alpha = 1.01 * offset_px / f_px;
    let theta = s0.asin() + alpha + 1e-6;
    (theta < std::f64::consts::PI).then(|| theta.cos())
}
