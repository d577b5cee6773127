//! The agent's configuration: every constant of MODEL.md sections 4-6.

use crate::error::{AgentError, Result};
use aif_filtering::{BoundOrders, Convention};
use aif_intentions::IntentionConfig;
use aif_precision::VisualPrecisionConfig;
use serde::{Deserialize, Serialize};

/// Overt-attention constants (MODEL.md section 6).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActionConfig {
    /// The action `a` (deg per time unit) is clamped to `[-limit, limit]` (2).
    pub limit: f64,
    /// Variance of the Gaussian noise added to `a` when the world applies it (5e-5).
    pub noise_variance: f64,
}

impl Default for ActionConfig {
    fn default() -> Self {
        Self {
            limit: 2.0,
            noise_variance: 5e-5,
        }
    }
}

/// How the beliefs are bounded after every Euler step: the part of the
/// reference implementation's code state that differed between its
/// experiments (MODEL.md section 10).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BeliefBounds {
    /// Clip every entry of both orders to `[-whole_belief_bound,
    /// whole_belief_bound]` after every step (the reference's Posner code
    /// state; it holds the presence belief `z2` at -1 while nothing is seen).
    pub whole_belief_clip: bool,
    /// Bound of the whole-belief clip (1).
    pub whole_belief_bound: f64,
    /// Orders in which the amplitude `A` is clipped to `[0.1, 1]`: `all`
    /// (the reference: `mu'[A] >= 0.1` too, which holds `A` at 1) or
    /// `position`.
    pub amplitude_clip: BoundOrders,
}

impl Default for BeliefBounds {
    /// The reference's reach-task code state: no whole-belief clip, the
    /// amplitude clipped in both orders.
    fn default() -> Self {
        Self {
            whole_belief_clip: false,
            whole_belief_bound: 1.0,
            amplitude_clip: BoundOrders::All,
        }
    }
}

/// Everything that defines the agent. Defaults are the paper's values
/// (reference convention where the paper is silent); each field's doc gives
/// its source.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AgentConfig {
    /// Which gradients the agent follows (MODEL.md section 9).
    pub convention: Convention,
    /// Euler step `dt` (reference: 0.4).
    pub dt: f64,
    /// Precision of the cue channel, `Pi_cue = 0.5 I`.
    pub cue_precision: f64,
    /// Precision of the proprioceptive channel, `Pi_prop = 0.5 I`.
    pub proprioceptive_precision: f64,
    /// Channel weights `alpha` (cue, proprioception, vision): (1, 1, 1).
    pub channel_weights: [f64; 3],
    /// Focus amplitude at initialisation (`pi_vis = 2`; clipped to 1 after the first step).
    pub initial_amplitude: f64,
    /// A target is detected when the presence belief `z2` exceeds this (0.1).
    pub detection_threshold: f64,
    /// The visual precision (MODEL.md section 4).
    pub visual: VisualPrecisionConfig,
    /// The intention dynamics (MODEL.md section 5).
    pub intentions: IntentionConfig,
    /// Overt attention (MODEL.md section 6).
    pub action: ActionConfig,
    /// Bound on the free latents `z3..z7`: after every step (and at
    /// initialisation) they are clipped to `[-limit, limit]`; `inf` leaves
    /// them free (the reference implementation). Default 0: they stay at
    /// their prior mean. Our VAE trains them under a prior of standard
    /// deviation 0.1, so beyond about 0.3 the decoder extrapolates; left
    /// free, the agent explains a vanished exogenous cue by pushing them
    /// there (z3 to about 1.3) instead of lowering the presence belief `z2`,
    /// and the endogenous validity effect is lost
    /// (docs/findings-not-held.md). MODEL.md gives `z3..z7` no role in the
    /// task (the intention's targets for them are `h = z`).
    pub free_latent_limit: f64,
    /// Bounds after every step. Part of an experiment's code state: the
    /// experiment configuration sets it per task (its `[posner]` and
    /// `[reach]` tables), so it is not read from or written to the agent's
    /// TOML table.
    #[serde(skip)]
    pub bounds: BeliefBounds,
}

impl Default for AgentConfig {
    fn default() -> Self {
        Self {
            convention: Convention::Reference,
            dt: 0.4,
            cue_precision: 0.5,
            proprioceptive_precision: 0.5,
            channel_weights: [1.0, 1.0, 1.0],
            initial_amplitude: 2.0,
            detection_threshold: 0.1,
            visual: VisualPrecisionConfig::default(),
            intentions: IntentionConfig::default(),
            action: ActionConfig::default(),
            free_latent_limit: 0.0,
            bounds: BeliefBounds::default(),
        }
    }
}

fn positive(key: &str, v: f64) -> Result<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(AgentError::Config {
            key: key.into(),
            reason: format!("must be finite and > 0, got {v}"),
        })
    }
}

/// The Euler step's bounds: below [`MIN_DT`] a trial of 1000 steps does
/// not move the belief by a representable amount; above [`MAX_DT`] one
/// clipped update (0.25 per unit of time) crosses the whole [-1, 1] range of
/// the belief several times over.
pub const MIN_DT: f64 = 1e-6;
/// See [`MIN_DT`].
pub const MAX_DT: f64 = 10.0;

impl AgentConfig {
    /// Parses a TOML document (unknown keys are errors).
    pub fn from_toml(text: &str) -> Result<Self> {
        let config: Self = toml::from_str(text).map_err(|e| AgentError::Parse(e.to_string()))?;
        config.validate()?;
        Ok(config)
    }

    /// The configuration as TOML.
    pub fn to_toml(&self) -> Result<String> {
        toml::to_string_pretty(self).map_err(|e| AgentError::Parse(e.to_string()))
    }

    /// Checks every value's range, naming the key of the first bad one
    /// (keys are relative to the agent table, e.g. `visual.rbf_width`).
    pub fn validate(&self) -> Result<()> {
        if !(MIN_DT..=MAX_DT).contains(&self.dt) {
            return Err(AgentError::Config {
                key: "dt".into(),
                reason: format!("must lie in [{MIN_DT:?}, {MAX_DT:?}], got {:?}", self.dt),
            });
        }
        positive("cue_precision", self.cue_precision)?;
        positive("proprioceptive_precision", self.proprioceptive_precision)?;
        for (i, w) in self.channel_weights.iter().enumerate() {
            if !(w.is_finite() && *w >= 0.0) {
                return Err(AgentError::Config {
                    key: format!("channel_weights[{i}]"),
                    reason: format!("must be finite and >= 0, got {w}"),
                });
            }
        }
        if self.channel_weights.iter().all(|&w| w == 0.0) {
            return Err(AgentError::Config {
                key: "channel_weights".into(),
                reason:
                    "at least one channel needs a positive weight (all 0: the agent sees nothing)"
                        .into(),
            });
        }
        positive("initial_amplitude", self.initial_amplitude)?;
        // the presence belief rests at -1 (the whole-belief clip's bound): a
        // threshold at or below it is crossed before any target appears
        let t = self.detection_threshold;
        if !(t.is_finite() && t > -1.0 && t <= 1.0) {
            return Err(AgentError::Config {
                key: "detection_threshold".into(),
                reason: format!("must lie in (-1, 1] (the presence rests at -1), got {t:?}"),
            });
        }
        positive("action.limit", self.action.limit)?;
        positive("whole_belief_bound", self.bounds.whole_belief_bound)?;
        let l = self.free_latent_limit;
        if l.is_nan() || l < 0.0 {
            return Err(AgentError::Config {
                key: "free_latent_limit".into(),
                reason: format!("must be >= 0 (inf: unbounded), got {l}"),
            });
        }
        if !(self.action.noise_variance.is_finite() && self.action.noise_variance >= 0.0) {
            return Err(AgentError::Config {
                key: "action.noise_variance".into(),
                reason: format!(
                    "must be finite and >= 0, got {}",
                    self.action.noise_variance
                ),
            });
        }
        self.visual.validate().map_err(|e| AgentError::Config {
            key: "visual".into(),
            reason: e.to_string(),
        })?;
        self.intentions.build().map_err(|e| AgentError::Config {
            key: "intentions".into(),
            reason: e.to_string(),
        })?;
        Ok(())
    }
}
