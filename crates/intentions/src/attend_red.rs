//! The paper's one intention: attend the red target (MODEL.md section 5,
//! reference convention; the paper gives no formulas).

use crate::error::{IntentionError, Result};
use crate::intention::{Intention, IntentionDynamics};
use crate::layout::{BeliefLayout as L, BeliefView};
use serde::{Deserialize, Serialize};

/// Pinhole geometry needed to turn an image point into a camera turn.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PinholeAngles {
    /// Image width in pixels (32).
    pub width_px: f64,
    /// Image height in pixels (32).
    pub height_px: f64,
    /// Horizontal field of view in radians (1.3962634).
    pub hfov_rad: f64,
}

impl Default for PinholeAngles {
    fn default() -> Self {
        Self {
            width_px: 32.0,
            height_px: 32.0,
            hfov_rad: 1.396_263_4,
        }
    }
}

impl PinholeAngles {
    /// Focal length in pixels: `width / (2 tan(hfov / 2))` (19.07 for the paper).
    pub fn focal_px(&self) -> f64 {
        self.width_px / (2.0 * (self.hfov_rad / 2.0).tan())
    }

    /// The `(pitch, yaw)` offset in degrees that would centre the image point
    /// at normalized `(u_n, v_n)` (MODEL.md section 1):
    /// pixel `p = (n + 1) * size / 2`, `yaw = deg(atan2(-(u - cx), f))`,
    /// `pitch = deg(atan2(v - cy, f))`.
    pub fn offset_deg(&self, u_n: f64, v_n: f64) -> [f64; 2] {
        let f = self.focal_px();
        let (cx, cy) = (self.width_px / 2.0, self.height_px / 2.0);
        let u = (u_n + 1.0) * cx;
        let v = (v_n + 1.0) * cy;
        [
            (v - cy).atan2(f).to_degrees(),
            (-(u - cx)).atan2(f).to_degrees(),
        ]
    }
}

/// Constants of the "attend the red target" intention.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AttendRedConfig {
    /// Cue strength above which the focus target is the cued position (0.1).
    pub cue_strength_threshold: f64,
    /// Weight of the cue strength in the amplitude target (0.1).
    pub amplitude_cue_gain: f64,
    /// Weight of the current amplitude in the amplitude target (0.05).
    pub amplitude_decay: f64,
    /// Whether the camera's target turns toward the believed sphere only
    /// while the presence belief `z2` is above 0 (true, the reference's
    /// `get_prop_intentions`: "if object visible in image"); false turns
    /// toward it at any presence.
    pub camera_waits_for_presence: bool,
    /// Camera geometry.
    pub camera: PinholeAngles,
}

impl Default for AttendRedConfig {
    fn default() -> Self {
        Self {
            cue_strength_threshold: 0.1,
            amplitude_cue_gain: 0.1,
            amplitude_decay: 0.05,
            camera_waits_for_presence: true,
            camera: PinholeAngles::default(),
        }
    }
}

impl AttendRedConfig {
    /// What the camera's target does, in words, for reports.
    pub fn describe_camera(&self) -> &'static str {
        if self.camera_waits_for_presence {
            "the camera's intention turns it toward the believed sphere only while the presence belief z2 is above 0"
        } else {
            "the camera's intention turns it toward the believed sphere at any presence"
        }
    }
}

/// `h(mu)` of the attend-the-red-target intention:
/// * cue: `h = mu` (no intention error);
/// * camera: `h = mu_camera + offset_deg(z0, z1)`, the turn that centres the
///   believed sphere, while the presence `z2 > 0` (with
///   `camera_waits_for_presence`; else `h = mu_camera`);
/// * latent: with `(w_old, w_cue) = softmax(mu_strength, z2)`,
///   `h(z0, z1) = w_old (z0, z1) + w_cue (mu_u, mu_v)`, `h = z` for `z2..z7`
///   (the reference's weighting: the cue pulls harder when presence is high);
/// * focus: `h(u_f, v_f) = (mu_u, mu_v)` while `mu_strength > threshold`, else
///   the current centre; `h(A) = 0.1 mu_strength - 0.05 A`.
#[derive(Debug, Clone)]
pub struct AttendRedTarget {
    config: AttendRedConfig,
}

impl AttendRedTarget {
    /// The intention with the given constants.
    pub fn new(config: AttendRedConfig) -> Self {
        Self { config }
    }
}

impl Intention for AttendRedTarget {
    fn name(&self) -> &str {
        "attend red target"
    }

    fn target(&self, mu: &[f64], out: &mut [f64]) {
        let view = BeliefView(mu);
        out.copy_from_slice(mu);
        let [zu, zv] = view.target_position();
        let strength = view.cue_strength();
        let presence = view.presence();
        if presence > 0.0 || !self.config.camera_waits_for_presence {
            let [pitch, yaw] = self.config.camera.offset_deg(zu, zv);
            out[L::PITCH_DEG] += pitch;
            out[L::YAW_DEG] += yaw;
        }
        // softmax(strength, presence), computed stably.
        let m = strength.max(presence);
        let (eo, ec) = ((strength - m).exp(), (presence - m).exp());
        let (w_old, w_cue) = (eo / (eo + ec), ec / (eo + ec));
        let [cu, cv] = view.cue_position();
        out[L::Z_U] = w_old * zu + w_cue * cu;
        out[L::Z_V] = w_old * zv + w_cue * cv;
        if strength > self.config.cue_strength_threshold {
            out[L::FOCUS_U] = cu;
            out[L::FOCUS_V] = cv;
        }
        out[L::FOCUS_AMPLITUDE] = self.config.amplitude_cue_gain * strength
            - self.config.amplitude_decay * view.focus_amplitude();
    }
}

/// Constants of the model's intention dynamics (MODEL.md sections 4-5).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IntentionConfig {
    /// Gain `k` of `f = k (h - mu)` (0.06).
    pub gain: f64,
    /// Active-intention precision on the cue, camera and focus entries (1).
    pub active_precision: f64,
    /// Active-intention precision on the 8 latent entries (0.1).
    pub active_latent_precision: f64,
    /// Precision of inactive intentions (1e-10).
    pub inactive_precision: f64,
    /// The attend-red-target intention.
    pub attend_red: AttendRedConfig,
}

impl Default for IntentionConfig {
    fn default() -> Self {
        Self {
            gain: 0.06,
            active_precision: 1.0,
            active_latent_precision: 0.1,
            inactive_precision: 1e-10,
            attend_red: AttendRedConfig::default(),
        }
    }
}

impl IntentionConfig {
    /// The paper's dynamics: one active "attend the red target" intention
    /// over the 16-entry layout.
    pub fn build(&self) -> Result<IntentionDynamics> {
        for (name, v) in [
            (
                "cue_strength_threshold",
                self.attend_red.cue_strength_threshold,
            ),
            ("amplitude_cue_gain", self.attend_red.amplitude_cue_gain),
            ("amplitude_decay", self.attend_red.amplitude_decay),
        ] {
            if !v.is_finite() {
                return Err(IntentionError::InvalidParameter {
                    name: name.into(),
                    reason: format!("must be finite, got {v}"),
                });
            }
        }
        let cam = self.attend_red.camera;
        for (name, v) in [
            ("width_px", cam.width_px),
            ("height_px", cam.height_px),
            ("hfov_rad", cam.hfov_rad),
        ] {
            if !(v.is_finite() && v > 0.0) || (name == "hfov_rad" && v >= std::f64::consts::PI) {
                return Err(IntentionError::InvalidParameter {
                    name: name.into(),
                    reason: format!("out of range: {v}"),
                });
            }
        }
        let mut gamma = vec![self.active_precision; L::DIM];
        gamma[L::LATENT]
            .iter_mut()
            .for_each(|g| *g = self.active_latent_precision);
        Ok(
            IntentionDynamics::new(L::DIM, self.gain, gamma, self.inactive_precision)?
                .with(Box::new(AttendRedTarget::new(self.attend_red))),
        )
    }
}
