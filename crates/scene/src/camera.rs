//! The pinhole camera, its orientation and the projections (MODEL.md section 1).

use crate::error::{finite, Result, SceneError};
use serde::{Deserialize, Serialize};

/// Camera orientation in degrees: positive yaw turns left (toward +y),
/// positive pitch looks down. Yaw is applied about the world z axis, then
/// pitch about the camera's left axis.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Orientation {
    /// Pitch in degrees (positive looks down).
    pub pitch_deg: f64,
    /// Yaw in degrees (positive turns left).
    pub yaw_deg: f64,
}

impl Orientation {
    /// An orientation; errors on non-finite angles.
    pub fn new(pitch_deg: f64, yaw_deg: f64) -> Result<Self> {
        finite("camera orientation", &[pitch_deg, yaw_deg])?;
        Ok(Self { pitch_deg, yaw_deg })
    }

    /// Camera-to-world rotation `Rz(yaw) Ry(pitch)` (rows).
    pub fn rotation(&self) -> [[f64; 3]; 3] {
        let (sy, cy) = self.yaw_deg.to_radians().sin_cos();
        let (sp, cp) = self.pitch_deg.to_radians().sin_cos();
        // Rz(yaw) * Ry(pitch), Ry(p) maps forward (1,0,0) to (cos p, 0, -sin p).
        [
            [cy * cp, -sy, cy * sp],
            [sy * cp, cy, sy * sp],
            [-sp, 0.0, cp],
        ]
    }
}

/// A pixel position (continuous: pixel `i` covers `[i, i + 1)`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PixelPoint {
    /// Column coordinate, growing to the right.
    pub u: f64,
    /// Row coordinate, growing downward.
    pub v: f64,
    /// Distance along the optical axis (> 0: in front of the camera).
    pub depth: f64,
}

/// Pinhole camera: `width x height` pixels, horizontal field of view, square
/// pixels, principal point at the image centre, fixed position.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Camera {
    /// Image width in pixels (32).
    pub width: usize,
    /// Image height in pixels (32).
    pub height: usize,
    /// Horizontal field of view in radians (1.3962634 = 80 deg).
    pub hfov_rad: f64,
    /// Position in the world (0, 0, 1).
    pub position: [f64; 3],
}

impl Default for Camera {
    fn default() -> Self {
        Self {
            width: 32,
            height: 32,
            hfov_rad: 1.396_263_4,
            position: [0.0, 0.0, 1.0],
        }
    }
}

impl Camera {
    /// Checks the parameters.
    pub fn validate(&self) -> Result<()> {
        finite("camera position", &self.position)?;
        if self.width < 2 || self.height < 2 || self.width > 4096 || self.height > 4096 {
            return Err(SceneError::InvalidParameter {
                name: "image size".into(),
                reason: format!("{} x {} (need 2..=4096 per side)", self.width, self.height),
            });
        }
        if !(self.hfov_rad.is_finite()
            && self.hfov_rad > 0.0
            && self.hfov_rad < std::f64::consts::PI)
        {
            return Err(SceneError::InvalidParameter {
                name: "hfov_rad".into(),
                reason: format!("{} (need 0 < hfov < pi)", self.hfov_rad),
            });
        }
        Ok(())
    }

    /// Focal length in pixels, `width / (2 tan(hfov / 2))` (19.07).
    pub fn focal_px(&self) -> f64 {
        self.width as f64 / (2.0 * (self.hfov_rad / 2.0).tan())
    }

    /// Principal point `(cx, cy)` in pixels (16, 16).
    pub fn principal_point(&self) -> (f64, f64) {
        (self.width as f64 / 2.0, self.height as f64 / 2.0)
    }

    /// Projects a world point: `u = cx + f (-y_c) / x_c`, `v = cy + f (-z_c) / x_c`
    /// in camera coordinates (x forward, y left, z up). `None` when the point
    /// is not in front of the camera.
    pub fn project(&self, point: [f64; 3], orientation: Orientation) -> Result<Option<PixelPoint>> {
        finite("projected point", &point)?;
        let c = self.to_camera(point, orientation);
        if c[0] <= 1e-9 {
            return Ok(None);
        }
        let f = self.focal_px();
        let (cx, cy) = self.principal_point();
        Ok(Some(PixelPoint {
            u: cx + f * (-c[1]) / c[0],
            v: cy + f * (-c[2]) / c[0],
            depth: c[0],
        }))
    }

    /// World point in camera coordinates (x forward, y left, z up).
    pub fn to_camera(&self, point: [f64; 3], orientation: Orientation) -> [f64; 3] {
        let r = orientation.rotation();
        let d = [
            point[0] - self.position[0],
            point[1] - self.position[1],
            point[2] - self.position[2],
        ];
        // R^T d
        [
            r[0][0] * d[0] + r[1][0] * d[1] + r[2][0] * d[2],
            r[0][1] * d[0] + r[1][1] * d[1] + r[2][1] * d[2],
            r[0][2] * d[0] + r[1][2] * d[1] + r[2][2] * d[2],
        ]
    }

    /// Unit world direction of the ray through pixel point `(u, v)`.
    pub fn ray(&self, u: f64, v: f64, orientation: Orientation) -> [f64; 3] {
        self.ray_rotated(u, v, &orientation.rotation())
    }

    /// [`ray`](Self::ray) with the rotation already computed.
    pub fn ray_rotated(&self, u: f64, v: f64, r: &[[f64; 3]; 3]) -> [f64; 3] {
        self.ray_rotated_with_focal(u, v, r, self.focal_px())
    }

    /// [`ray_rotated`](Self::ray_rotated) with the focal length
    /// ([`focal_px`](Self::focal_px)) already computed: the renderer's
    /// per-ray call, without a tangent per ray.
    pub(crate) fn ray_rotated_with_focal(
        &self,
        u: f64,
        v: f64,
        r: &[[f64; 3]; 3],
        focal_px: f64,
    ) -> [f64; 3] {
        let (cx, cy) = self.principal_point();
        let dc = [focal_px, -(u - cx), -(v - cy)];
        let n = (dc[0] * dc[0] + dc[1] * dc[1] + dc[2] * dc[2]).sqrt();
        let mut d = [0.0; 3];
        for (i, di) in d.iter_mut().enumerate() {
            *di = (r[i][0] * dc[0] + r[i][1] * dc[1] + r[i][2] * dc[2]) / n;
        }
        d
    }

    /// Pixel coordinate -> normalized (`n = 2 u / width - 1`, likewise `v`).
    pub fn to_normalized(&self, u: f64, v: f64) -> [f64; 2] {
        [
            2.0 * u / self.width as f64 - 1.0,
            2.0 * v / self.height as f64 - 1.0,
        ]
    }

    /// Normalized -> pixel coordinate (`u = (n + 1) width / 2`).
    pub fn to_pixel(&self, u_n: f64, v_n: f64) -> [f64; 2] {
        [
            (u_n + 1.0) * self.width as f64 / 2.0,
            (v_n + 1.0) * self.height as f64 / 2.0,
        ]
    }

    /// The `(pitch, yaw)` offset in degrees that would centre pixel point
    /// `(u, v)`: `yaw = deg(atan2(-(u - cx), f))`, `pitch = deg(atan2(v - cy, f))`.
    /// Applying the two independently leaves up to about 1 px off-centre.
    pub fn pixel_offset_deg(&self, u: f64, v: f64) -> Orientation {
        let f = self.focal_px();
        let (cx, cy) = self.principal_point();
        Orientation {
            pitch_deg: (v - cy).atan2(f).to_degrees(),
            yaw_deg: (-(u - cx)).atan2(f).to_degrees(),
        }
    }

    /// The orientation that centres pixel point `(u, v)` of the view from
    /// `orientation` exactly (the pan-tilt gimbal: yaw about world z, then
    /// pitch), unlike [`pixel_offset_deg`](Self::pixel_offset_deg), whose
    /// independent offsets leave a residual of up to ~2 px at the image edge.
    pub fn turn_to_centre(&self, u: f64, v: f64, orientation: Orientation) -> Orientation {
        let d = self.ray(u, v, orientation);
        Orientation {
            pitch_deg: (-d[2]).atan2(d[0].hypot(d[1])).to_degrees(),
            yaw_deg: d[1].atan2(d[0]).to_degrees(),
        }
    }
}
