//! The agent: the paper's generative model composed from the layers, stepped
//! for a lockstep batch of independent agents (one agent is a batch of 1).

use crate::config::AgentConfig;
use crate::error::{AgentError, Result};
use crate::networks::{DecoderChannel, LatentDecoder, LatentEncoder};
use aif_filtering::{
    integrate, Beliefs, ChannelTerm, Convention, DynamicsTerm, GenerativeModel, IdentityChannel,
    Par, UpdateRules,
};
use aif_intentions::{BeliefLayout as L, BeliefView, PinholeAngles};
use aif_precision::{
    CentreDerivative, FlooredSum, FocusIndices, PixelGrid, SalienceField, SalienceLocator,
    VisualPrecisionConfig,
};
use serde::{Deserialize, Serialize};

/// Which part of the action update drives the camera (MODEL.md section 6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ActionMode {
    /// No overt attention (the Posner task): the camera stays still.
    #[default]
    None,
    /// Bottom-up: the salience precision's gradient with respect to the
    /// sensed red position.
    BottomUp,
    /// Top-down: the proprioceptive prediction error.
    TopDown,
}

impl std::str::FromStr for ActionMode {
    type Err = AgentError;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "none" => Ok(Self::None),
            "bottom-up" => Ok(Self::BottomUp),
            "top-down" => Ok(Self::TopDown),
            other => Err(AgentError::Config {
                key: "action".into(),
                reason: format!(
                    "unknown action mode '{other}' (expected none, bottom-up or top-down)"
                ),
            }),
        }
    }
}

/// What one agent senses at one step.
#[derive(Debug, Clone, Copy)]
pub struct SenseFrame<'a> {
    /// Channel-first RGB image (`3 x 32 x 32`).
    pub image: &'a [f32],
    /// Camera `(pitch, yaw)` in degrees.
    pub camera_deg: [f64; 2],
    /// Cue sense `(u_n, v_n, strength)`.
    pub cue: [f64; 3],
}

const PROPRIOCEPTION: usize = 1;
const VISION: usize = 2;

/// The focus entries of the layout, as the precision layer reads them.
const FOCUS: FocusIndices = FocusIndices {
    amplitude: L::FOCUS_AMPLITUDE,
    u: L::FOCUS_U,
    v: L::FOCUS_V,
};

/// The paper's generative model (MODEL.md sections 2-5) for `config`: cue
/// and proprioceptive identity channels with uniform precisions, the visual
/// channel through `decoder` with the convention's visual precision, and the
/// intention dynamics. [`Agent`] steps it; tests differentiate it.
pub fn generative_model(
    config: &AgentConfig,
    decoder: Box<dyn LatentDecoder>,
) -> Result<GenerativeModel> {
    config.validate()?;
    let visual = &config.visual;
    let mut model = GenerativeModel::new(2, L::DIM)?;
    let [w_cue, w_prop, w_vis] = config.channel_weights;
    model.add_channel(ChannelTerm {
        name: "cue".into(),
        channel: Box::new(IdentityChannel::new(L::DIM, L::CUE.collect())?),
        precision: Box::new(FlooredSum::uniform(3, config.cue_precision)?),
        weight: w_cue,
    })?;
    model.add_channel(ChannelTerm {
        name: "proprioception".into(),
        channel: Box::new(IdentityChannel::new(L::DIM, L::CAMERA.collect())?),
        precision: Box::new(FlooredSum::uniform(2, config.proprioceptive_precision)?),
        weight: w_prop,
    })?;
    model.add_channel(ChannelTerm {
        name: "vision".into(),
        channel: Box::new(
            DecoderChannel::new(decoder, L::DIM, L::LATENT).map_err(AgentError::Network)?,
        ),
        precision: Box::new(visual.build(config.convention, PixelGrid::paper(), FOCUS)?),
        weight: w_vis,
    })?;
    model.add_dynamics(DynamicsTerm {
        name: "intentions".into(),
        order: 0,
        dynamics: Box::new(config.intentions.build()?),
    })?;
    Ok(model)
}

/// A batch of independent agents stepped together: one batched decoder call
/// per step for all of them.
pub struct Agent {
    config: AgentConfig,
    model: GenerativeModel,
    rules: UpdateRules,
    beliefs: Beliefs,
    update: Beliefs,
    actions: Vec<[f64; 2]>,
    encoder: Box<dyn LatentEncoder>,
    gate: FlooredSum,
    salience: SalienceField<Box<dyn SalienceLocator>>,
    pinhole: PinholeAngles,
    image_len: usize,
    cue: Vec<f64>,
    proprioception: Vec<f64>,
    image: Vec<f64>,
    image_ok: Vec<bool>,
    images_f32: Vec<f32>,
    latent: Vec<f32>,
    weights: Vec<f64>,
    locate_scratch: Vec<usize>,
    par: Par,
}

impl Agent {
    /// Builds the agent of `config` around a decoder (the visual generative
    /// model) and an encoder (for the initial latent belief).
    pub fn new(
        config: AgentConfig,
        decoder: Box<dyn LatentDecoder>,
        encoder: Box<dyn LatentEncoder>,
    ) -> Result<Self> {
        config.validate()?;
        if decoder.latent_dim() != L::LATENT_DIM || encoder.latent_dim() != L::LATENT_DIM {
            return Err(AgentError::Network(format!(
                "latent sizes {} (decoder) / {} (encoder), the belief layout needs {}",
                decoder.latent_dim(),
                encoder.latent_dim(),
                L::LATENT_DIM
            )));
        }
        if decoder.image_len() != encoder.image_len() || decoder.image_len() != 3 * 32 * 32 {
            return Err(AgentError::Network(format!(
                "image sizes {} (decoder) / {} (encoder), the camera gives {}",
                decoder.image_len(),
                encoder.image_len(),
                3 * 32 * 32
            )));
        }
        let image_len = decoder.image_len();
        let convention = config.convention;
        let grid = PixelGrid::paper();
        let visual: &VisualPrecisionConfig = &config.visual;
        let model = generative_model(&config, decoder)?;
        let bounds = config.bounds;
        let mut rules = L::update_rules_with(convention, config.dt, bounds.amplitude_clip)
            .with_state_clip(
                bounds
                    .whole_belief_clip
                    .then_some(bounds.whole_belief_bound),
            );
        let limit = config.free_latent_limit;
        if limit.is_finite() {
            for j in L::LATENT.start + 3..L::LATENT.end {
                rules = rules.with_bound(j, -limit, limit);
            }
        }
        Ok(Self {
            gate: visual.build(convention, grid.clone(), FOCUS)?,
            salience: visual.salience(convention, grid)?,
            pinhole: config.intentions.attend_red.camera,
            rules,
            model,
            beliefs: Beliefs::zeros(0, 2, L::DIM)?,
            update: Beliefs::zeros(0, 2, L::DIM)?,
            actions: Vec::new(),
            encoder,
            image_len,
            cue: Vec::new(),
            proprioception: Vec::new(),
            image: Vec::new(),
            image_ok: Vec::new(),
            images_f32: Vec::new(),
            latent: Vec::new(),
            weights: Vec::new(),
            locate_scratch: Vec::new(),
            par: Par::Seq,
            config,
        }
        .with_par(Par::rayon(0)))
    }

    /// The same agent with the given parallelism of its per-sample work
    /// (sense conversion, errors, precisions and their derivatives; the
    /// decoder's own GEMM parallelism is set on the decoder). Default:
    /// `Par::rayon(0)`, one task per thread of the rayon pool current when
    /// the agent was built. Results do not depend on it.
    pub fn with_par(mut self, par: Par) -> Self {
        self.set_par(par);
        self
    }

    /// Sets the parallelism of the per-sample work (see [`with_par`](Self::with_par)).
    pub fn set_par(&mut self, par: Par) {
        self.par = par;
        self.model.set_par(par);
    }

    /// The parallelism of the per-sample work.
    pub fn par(&self) -> Par {
        self.par
    }

    /// The configuration.
    pub fn config(&self) -> &AgentConfig {
        &self.config
    }
    /// The update rules (convention, `dt`, clip, bounds, gains).
    pub fn update_rules(&self) -> &UpdateRules {
        &self.rules
    }

    /// Number of agents in the batch.
    pub fn batch(&self) -> usize {
        self.beliefs.batch()
    }
    /// The beliefs (`batch x 2 x 16`).
    pub fn beliefs(&self) -> &Beliefs {
        &self.beliefs
    }
    /// The 0-th order belief of agent `b`, as a typed view.
    pub fn view(&self, b: usize) -> BeliefView<'_> {
        BeliefView(self.beliefs.order(b, 0))
    }
    /// Whether agent `b` believes a target is present (`z2 > threshold`).
    pub fn detected(&self, b: usize) -> bool {
        self.view(b).presence() > self.config.detection_threshold
    }
    /// The current actions `a` (pitch, yaw velocities in degrees).
    pub fn actions(&self) -> &[[f64; 2]] {
        &self.actions
    }
    /// The model (channels, dynamics, last evaluation).
    pub fn model(&self) -> &GenerativeModel {
        &self.model
    }
    /// The visual prediction `g(mu)` of agent `b` (3 x 32 x 32, channel-first)
    /// used by the last step; `None` before the first step or for `b` out of range.
    pub fn prediction(&self, b: usize) -> Option<&[f64]> {
        let state = self.model.channel_state(VISION)?;
        state
            .prediction
            .get(b * self.image_len..(b + 1) * self.image_len)
    }
    /// The visual precision `Pi_vis` of agent `b` (32 x 32, row-major) used by
    /// the last step; `None` before the first step or for `b` out of range.
    pub fn visual_precision(&self, b: usize) -> Option<&[f64]> {
        let state = self.model.channel_state(VISION)?;
        let cells = self.image_len / 3;
        state.precision.get(b * cells..(b + 1) * cells)
    }

    fn load_senses(&mut self, frames: &[SenseFrame<'_>]) -> Result<()> {
        let n = frames.len();
        let len = self.image_len;
        self.cue.clear();
        self.proprioception.clear();
        // The first agent with a bad sense, as a sequential check would find it.
        let mut first_bad: Option<(usize, AgentError)> = None;
        for (b, f) in frames.iter().enumerate() {
            if f.image.len() != len {
                first_bad = Some((
                    b,
                    AgentError::DimensionMismatch {
                        what: format!("image of agent {b}"),
                        expected: len,
                        found: f.image.len(),
                    },
                ));
                break;
            }
            if first_bad.is_none() && f.cue.iter().chain(&f.camera_deg).any(|v| !v.is_finite()) {
                first_bad = Some((
                    b,
                    AgentError::NonFinite {
                        what: format!("senses of agent {b}"),
                    },
                ));
            }
            self.cue.extend_from_slice(&f.cue);
            self.proprioception.extend_from_slice(&f.camera_deg);
        }
        if let Some((b, e @ AgentError::DimensionMismatch { .. })) = first_bad {
            // Earlier agents may still have non-finite images.
            let bad_image = frames[..b]
                .iter()
                .position(|f| f.image.iter().any(|v| !v.is_finite()));
            return Err(match bad_image {
                Some(i) => AgentError::NonFinite {
                    what: format!("senses of agent {i}"),
                },
                None => e,
            });
        }
        debug_assert_eq!(self.cue.len(), 3 * n);
        // The images, to f64, split over the tasks (a finiteness flag per agent).
        self.image.resize(n * len, 0.0);
        self.image_ok.clear();
        self.image_ok.resize(n, true);
        let convert = |f: &SenseFrame<'_>, out: &mut [f64], ok: &mut bool| {
            // 0 * v is NaN exactly for non-finite v: 8 independent lanes.
            let mut acc = [0.0f32; 8];
            for (o, v) in out.chunks_exact_mut(8).zip(f.image.chunks_exact(8)) {
                for ((o, &v), a) in o.iter_mut().zip(v).zip(acc.iter_mut()) {
                    *o = v as f64;
                    *a += v * 0.0;
                }
            }
            let tail = f.image.len() / 8 * 8;
            for (o, &v) in out[tail..].iter_mut().zip(&f.image[tail..]) {
                *o = v as f64;
                acc[0] += v * 0.0;
            }
            *ok = acc.iter().sum::<f32>() == 0.0;
        };
        if self.par.degree() == 1 || n < 2 {
            for ((f, out), ok) in frames
                .iter()
                .zip(self.image.chunks_exact_mut(len))
                .zip(self.image_ok.iter_mut())
            {
                convert(f, out, ok);
            }
        } else {
            use rayon::prelude::*;
            let chunk = self.par.chunk(n);
            frames
                .par_chunks(chunk)
                .zip(self.image.par_chunks_mut(chunk * len))
                .zip(self.image_ok.par_chunks_mut(chunk))
                .for_each(|((fs, out), ok)| {
                    for ((f, out), ok) in fs.iter().zip(out.chunks_exact_mut(len)).zip(ok) {
                        convert(f, out, ok);
                    }
                });
        }
        let bad_image = self.image_ok.iter().position(|ok| !ok);
        match (first_bad, bad_image) {
            (Some((b, e)), i) if i.is_none_or(|i| b < i) => Err(e),
            (_, Some(i)) => Err(AgentError::NonFinite {
                what: format!("senses of agent {i}"),
            }),
            _ => Ok(()),
        }
    }

    /// Starts a trial for every agent of a new batch of `frames.len()`:
    /// `mu = (cue sense, camera sense, encoder mean of the image,
    /// (A = initial_amplitude, 0, 0))`, `mu' = 0`, `a = 0` (MODEL.md section 2).
    pub fn init(&mut self, frames: &[SenseFrame<'_>]) -> Result<()> {
        let n = frames.len();
        if n == 0 {
            return Err(AgentError::DimensionMismatch {
                what: "agents to initialise".into(),
                expected: 1,
                found: 0,
            });
        }
        self.load_senses(frames)?;
        self.images_f32.clear();
        for f in frames {
            self.images_f32.extend_from_slice(f.image);
        }
        self.latent.resize(n * L::LATENT_DIM, 0.0);
        self.encoder
            .encode_mean(&self.images_f32, n, &mut self.latent)
            .map_err(|e| AgentError::Network(e.to_string()))?;
        let mut beliefs = Beliefs::zeros(n, 2, L::DIM)?;
        for b in 0..n {
            let mu = beliefs.order_mut(b, 0);
            mu[L::CUE].copy_from_slice(&self.cue[3 * b..3 * b + 3]);
            mu[L::CAMERA].copy_from_slice(&self.proprioception[2 * b..2 * b + 2]);
            for (k, j) in L::LATENT.enumerate() {
                mu[j] = self.latent[b * L::LATENT_DIM + k] as f64;
                if k >= 3 {
                    let limit = self.config.free_latent_limit;
                    mu[j] = mu[j].clamp(-limit, limit);
                }
            }
            mu[L::FOCUS_AMPLITUDE] = self.config.initial_amplitude;
        }
        if beliefs.as_slice().iter().any(|v| !v.is_finite()) {
            return Err(AgentError::NonFinite {
                what: "encoder output".into(),
            });
        }
        self.update = beliefs.clone();
        self.beliefs = beliefs;
        self.actions = vec![[0.0; 2]; n];
        Ok(())
    }

    /// One inference step for every agent: belief update, action update for
    /// the agents whose mode is not `None`, Euler integration. Returns the
    /// actions `a` to apply to the worlds (zeros for mode `None`).
    pub fn step(&mut self, frames: &[SenseFrame<'_>], modes: &[ActionMode]) -> Result<&[[f64; 2]]> {
        let n = self.batch();
        for (what, len) in [
            ("sense frames", frames.len()),
            ("action modes", modes.len()),
        ] {
            if len != n {
                return Err(AgentError::DimensionMismatch {
                    what: what.into(),
                    expected: n,
                    found: len,
                });
            }
        }
        self.load_senses(frames)?;
        let senses: [&[f64]; 3] = [&self.cue, &self.proprioception, &self.image];
        self.model.begin_step(&self.beliefs)?;
        self.model
            .belief_update(&self.beliefs, &senses, &self.rules, &mut self.update)?;
        // Actions from this step's errors (before the beliefs move).
        let dt = self.config.dt;
        let limit = self.config.action.limit;
        for b in 0..n {
            let a_dot = match modes[b] {
                ActionMode::None => [0.0, 0.0],
                ActionMode::TopDown => self.top_down(b),
                ActionMode::BottomUp => self.bottom_up(b)?,
            };
            if modes[b] != ActionMode::None {
                for k in 0..2 {
                    self.actions[b][k] = (self.actions[b][k] + dt * a_dot[k]).clamp(-limit, limit);
                }
            }
        }
        integrate(
            self.beliefs.as_mut_slice(),
            self.update.as_slice(),
            L::DIM,
            2,
            &self.rules,
        )?;
        Ok(&self.actions)
    }

    /// `-dF/da` of the proprioceptive term, with `camera += dt a`:
    /// `a_dot = -dt alpha pi_prop (s_prop - mu_prop)`.
    fn top_down(&self, b: usize) -> [f64; 2] {
        let state = self.model.channel_state(PROPRIOCEPTION);
        let e = state.map_or([0.0; 2], |s| [s.error[2 * b], s.error[2 * b + 1]]);
        let k =
            -self.config.dt * self.config.channel_weights[1] * self.config.proprioceptive_precision;
        [k * e[0], k * e[1]]
    }

    /// The bottom-up action: the attention vector of the salience centre.
    fn bottom_up(&mut self, b: usize) -> Result<[f64; 2]> {
        let Some(state) = self.model.channel_state(VISION) else {
            return Ok([0.0; 2]);
        };
        let (len, cells) = (self.image_len, self.image_len / 3);
        let e = &state.error[b * len..(b + 1) * len];
        let pi = &state.precision[b * cells..(b + 1) * cells];
        let s = &self.image[b * len..(b + 1) * len];
        self.weights.resize(2 * cells, 0.0);
        self.rules.attention_weights(e, pi, 3, &mut self.weights);
        self.gate.gate_by_precision(pi, &mut self.weights)?;
        let convention = self.config.convention;
        let Some(centre) = self
            .salience
            .locator()
            .locate_with(s, &mut self.locate_scratch)
        else {
            return Ok([0.0; 2]); // nothing salient in view
        };
        let mut g = [[0.0; 2]; 2];
        self.salience.centre_vjp_at(
            centre,
            &self.weights,
            CentreDerivative::for_convention(convention),
            &mut g,
        );
        let (tg, eg) = (&self.rules.trace_gain, &self.rules.error_gain);
        let w = self.config.channel_weights[2];
        let attention = [
            w * (tg[L::FOCUS_U] * g[0][0] + eg[L::FOCUS_U] * g[1][0]),
            w * (tg[L::FOCUS_V] * g[0][1] + eg[L::FOCUS_V] * g[1][1]),
        ];
        Ok(match convention {
            // Reference: the vector read as a normalized image point, turned
            // into the camera offset that would centre that point.
            Convention::Reference => self.pinhole.offset_deg(attention[0], attention[1]),
            // Exact: a_dot = -dF/da = (-dF/dr) . dr/da, with r moving in the
            // image as the camera turns (camera += dt a), per axis.
            Convention::Exact => {
                let f = self.pinhole.focal_px();
                let (w_px, h_px) = (self.pinhole.width_px, self.pinhole.height_px);
                let du = centre[0] * w_px / 2.0;
                let dv = centre[1] * h_px / 2.0;
                let deg = std::f64::consts::PI / 180.0;
                let dru_dyaw = (2.0 / w_px) * (f + du * du / f) * deg;
                let drv_dpitch = -(2.0 / h_px) * (f + dv * dv / f) * deg;
                let dt = self.config.dt;
                [dt * attention[1] * drv_dpitch, dt * attention[0] * dru_dyaw]
            }
        })
    }

    /// Appends a copy of each agent in `sources` (indices before the call),
    /// in that order: agent `batch + k` continues from exactly the state of
    /// agent `sources[k]` (beliefs and action). The agent keeps no other
    /// per-agent state between steps, so a fork steps as its source would
    /// have: trials whose senses were equal up to a step can share their
    /// history up to it and be forked there.
    pub fn fork(&mut self, sources: &[usize]) -> Result<()> {
        self.beliefs.append_copies(sources)?;
        self.update.append_copies(sources)?;
        for &s in sources {
            self.actions.push(self.actions[s]);
        }
        Ok(())
    }

    /// Drops the agents whose `keep` flag is false (finished trials).
    pub fn retain(&mut self, keep: &[bool]) -> Result<()> {
        self.beliefs.retain(keep)?;
        self.update.retain(keep)?;
        let mut k = keep.iter();
        self.actions.retain(|_| *k.next().unwrap_or(&false));
        Ok(())
    }

    /// Free energy of every agent at the current beliefs for `frames`
    /// (with the intention targets frozen at the current beliefs).
    pub fn free_energy(&mut self, frames: &[SenseFrame<'_>]) -> Result<Vec<f64>> {
        self.load_senses(frames)?;
        let senses: [&[f64]; 3] = [&self.cue, &self.proprioception, &self.image];
        self.model.begin_step(&self.beliefs)?;
        Ok(self.model.free_energy(&self.beliefs, &senses)?)
    }
}
