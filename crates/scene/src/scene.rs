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
    pub fn render(&self, orientation: Orientation, out: &mut [f32]) -> Result<()> {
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
        let f_sub = cam.focal_px() * ss as f64;
        let o = cam.position;
        // Objects in front of the camera at all, with their offsets.
        let visible: Vec<(&Sphere, [f64; 3], f64)> = self
            .objects
            .iter()
            .map(|s| {
                let d = [s.centre[0] - o[0], s.centre[1] - o[1], s.centre[2] - o[2]];
                let dist2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
                (s, d, dist2)
            })
            .collect();
        let mut hits: Vec<(f64, f64, [f32; 3])> = Vec::with_capacity(visible.len());
        let inv = 1.0 / (ss * ss) as f64;
        let rotation = orientation.rotation();
        for row in 0..h {
            for col in 0..w {
                let mut acc = [0.0f64; 3];
                for sy in 0..ss {
                    for sx in 0..ss {
                        let u = col as f64 + (sx as f64 + 0.5) / ss as f64;
                        let v = row as f64 + (sy as f64 + 0.5) / ss as f64;
                        let dir = cam.ray_rotated(u, v, &rotation);
                        hits.clear();
                        for (s, d, dist2) in &visible {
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
                let cell = row * w + col;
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
