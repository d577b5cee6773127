//! The paper's precision figure: the visual precision for a focus at
//! (-0.25, 0) and the focus update caused by a prediction error at (-0.75, 0).

use crate::error::{ExperimentError, Result};
use aif_agent::AgentConfig;
use aif_filtering::{
    Beliefs, ChannelTerm, ComponentResult, GenerativeModel, Precision, SensoryChannel,
};
use aif_intentions::BeliefLayout as L;
use aif_precision::{FocusIndices, PixelGrid};

/// A channel predicting the empty grey scene (the figure's prediction).
struct GreyScene;
impl SensoryChannel for GreyScene {
    fn belief_dim(&self) -> usize {
        L::DIM
    }
    fn cells(&self) -> usize {
        1024
    }
    fn replicas(&self) -> usize {
        3
    }
    fn predict(&mut self, _: &[f64], batch: usize, out: &mut [f64]) -> ComponentResult {
        out[..batch * 3072].iter_mut().for_each(|v| *v = 0.8);
        Ok(())
    }
    fn vjp(&mut self, _: &[f64], _: &[f64], _: usize, out: &mut [f64]) -> ComponentResult {
        out.iter_mut().for_each(|v| *v = 0.0);
        Ok(())
    }
}

/// The figure's numbers.
pub struct PrecisionFigure {
    /// Precision per pixel (row-major 32 x 32).
    pub precision: Vec<f64>,
    /// Update of `u_f` caused by the error (the belief update with the error
    /// minus the one without).
    pub mu_dot_u: f64,
    /// The whole update of `u_f` with the error present.
    pub mu_dot_u_total: f64,
    /// Focus centre.
    pub focus: (f64, f64),
    /// Error centre.
    pub error: (f64, f64),
}

/// Computes the figure for `config` (its convention and visual constants).
pub fn precision_figure(config: &AgentConfig) -> Result<PrecisionFigure> {
    let grid = PixelGrid::paper();
    let (focus, error) = ((-0.25, 0.0), (-0.75, 0.0));
    let mut sense = vec![0.8; 3072];
    for c in 0..1024 {
        let (x, y) = grid.coords(c);
        let blob =
            (-((x - error.0).powi(2) + (y - error.1).powi(2)) / (2.0 * 0.1f64.powi(2))).exp();
        for plane in 0..3 {
            sense[plane * 1024 + c] -= 0.5 * blob;
        }
    }
    let indices = FocusIndices {
        amplitude: L::FOCUS_AMPLITUDE,
        u: L::FOCUS_U,
        v: L::FOCUS_V,
    };
    let precision = config
        .visual
        .build(config.convention, grid, indices)
        .map_err(|e| ExperimentError::Invalid {
            key: "visual".into(),
            reason: e.to_string(),
        })?;
    let mut mu = vec![0.0; L::DIM];
    mu[L::FOCUS_AMPLITUDE] = 1.0;
    mu[L::FOCUS_U] = focus.0;
    mu[L::FOCUS_V] = focus.1;
    let mut map = vec![0.0; 1024];
    precision
        .precision(&mu, &sense, &mut map)
        .map_err(|e| ExperimentError::Invalid {
            key: "precision".into(),
            reason: e.to_string(),
        })?;
    let mut model = GenerativeModel::new(2, L::DIM).map_err(aif_agent::AgentError::from)?;
    model
        .add_channel(ChannelTerm {
            name: "vision".into(),
            channel: Box::new(GreyScene),
            precision: Box::new(precision),
            weight: 1.0,
        })
        .map_err(aif_agent::AgentError::from)?;
    let beliefs = Beliefs::single(&[&mu, &[0.0; L::DIM]]).map_err(aif_agent::AgentError::from)?;
    let rules = L::update_rules(config.convention, config.dt);
    let mut with = beliefs.clone();
    model
        .belief_update(&beliefs, &[&sense], &rules, &mut with)
        .map_err(aif_agent::AgentError::from)?;
    let mut without = beliefs.clone();
    model
        .belief_update(&beliefs, &[&vec![0.8; 3072]], &rules, &mut without)
        .map_err(aif_agent::AgentError::from)?;
    let mu_dot_u_total = with.order(0, 0)[L::FOCUS_U];
    let mu_dot_u = mu_dot_u_total - without.order(0, 0)[L::FOCUS_U];
    Ok(PrecisionFigure {
        precision: map,
        mu_dot_u,
        mu_dot_u_total,
        focus,
        error,
    })
}
