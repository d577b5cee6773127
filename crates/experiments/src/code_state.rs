//! The code state of each experiment (MODEL.md section 10): the reference
//! implementation's Posner data and reach data were made by two states of
//! its code, which differ in where targets are drawn, in how the belief is
//! clipped and in how the camera moved. Each experiment runs in its own.

use crate::error::{ExperimentError, Result};
use crate::protocol::PositionRange;
use aif_agent::{AgentConfig, BeliefBounds, BoundOrders};
use aif_filtering::Convention;
use aif_scene::RosTiming;
use serde::{Deserialize, Serialize};

/// How the camera follows the action.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CameraActuation {
    /// `orientation += dt (a + noise)` at every agent step, senses fresh at
    /// every step.
    Ideal,
    /// The reference's ROS timing: a rate-limited camera controller and
    /// senses that refresh every second agent step (`ros_timing`).
    Ros,
}

/// One experiment's code state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CodeState {
    /// Where cues and targets are drawn.
    pub positions: PositionRange,
    /// Clip every belief entry of both orders to `[-whole_belief_bound,
    /// whole_belief_bound]` after every step.
    pub whole_belief_clip: bool,
    /// Bound of the whole-belief clip.
    pub whole_belief_bound: f64,
    /// Orders in which the amplitude is clipped to `[0.1, 1]` (`all` or
    /// `position`).
    pub amplitude_clip: BoundOrders,
    /// How the camera follows the action.
    pub camera: CameraActuation,
    /// The ROS timing of the `ros` camera.
    #[serde(default)]
    pub ros_timing: RosTiming,
}

/// A code-state table as written in a config file: every key optional, the
/// missing ones taken from the task's default state.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct CodeStatePatch {
    positions: Option<PositionRange>,
    whole_belief_clip: Option<bool>,
    whole_belief_bound: Option<f64>,
    amplitude_clip: Option<BoundOrders>,
    camera: Option<CameraActuation>,
    ros_timing: Option<RosTiming>,
}

impl CodeStatePatch {
    fn over(self, base: CodeState) -> CodeState {
        CodeState {
            positions: self.positions.unwrap_or(base.positions),
            whole_belief_clip: self.whole_belief_clip.unwrap_or(base.whole_belief_clip),
            whole_belief_bound: self.whole_belief_bound.unwrap_or(base.whole_belief_bound),
            amplitude_clip: self.amplitude_clip.unwrap_or(base.amplitude_clip),
            camera: self.camera.unwrap_or(base.camera),
            ros_timing: self.ros_timing.unwrap_or(base.ros_timing),
        }
    }
}

/// Reads a `[posner]` table: the keys it gives over
/// [`CodeState::posner_reference`].
pub fn posner_table<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> std::result::Result<CodeState, D::Error> {
    Ok(CodeStatePatch::deserialize(d)?.over(CodeState::posner_reference()))
}

/// Reads a `[reach]` table: the keys it gives over
/// [`CodeState::reach_reference`].
pub fn reach_table<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> std::result::Result<CodeState, D::Error> {
    Ok(CodeStatePatch::deserialize(d)?.over(CodeState::reach_reference()))
}

impl CodeState {
    /// The state that made the reference's Posner data: targets in
    /// `(4, U(-2, 2), U(-1, 3))`, the whole belief clipped to `[-1, 1]`,
    /// the amplitude clipped in both orders, ROS camera timing.
    pub fn posner_reference() -> Self {
        Self {
            positions: PositionRange::posner(),
            whole_belief_clip: true,
            whole_belief_bound: 1.0,
            amplitude_clip: BoundOrders::All,
            camera: CameraActuation::Ros,
            ros_timing: RosTiming::reference(),
        }
    }

    /// The state that made the reference's reach data: targets in
    /// `(4, U(-3, 3), U(-2, 4))`, no whole-belief clip, the amplitude
    /// clipped in both orders, ROS camera timing.
    pub fn reach_reference() -> Self {
        Self {
            positions: PositionRange::reach(),
            whole_belief_clip: false,
            ..Self::posner_reference()
        }
    }

    /// The state an experiment runs in under `convention`. The reference
    /// convention takes the configured state as it is. The exact convention
    /// keeps its own choices where the state is a departure from exact
    /// gradients: no whole-belief clip (a clip is no gradient), the
    /// amplitude bounded as a state only (its velocity is free), and the
    /// ideal camera (its `-dF/da` assumes `camera += dt a`). The positions
    /// are a protocol fact and are kept in both.
    pub fn effective(&self, convention: Convention) -> Self {
        match convention {
            Convention::Reference => self.clone(),
            Convention::Exact => Self {
                whole_belief_clip: false,
                amplitude_clip: BoundOrders::Position,
                camera: CameraActuation::Ideal,
                ..self.clone()
            },
        }
    }

    /// The agent of `base` in this state (under `base`'s convention).
    pub fn agent_config(&self, base: &AgentConfig) -> AgentConfig {
        let state = self.effective(base.convention);
        AgentConfig {
            bounds: BeliefBounds {
                whole_belief_clip: state.whole_belief_clip,
                whole_belief_bound: state.whole_belief_bound,
                amplitude_clip: state.amplitude_clip,
            },
            ..base.clone()
        }
    }

    /// One line naming the state, for reports.
    pub fn describe(&self) -> String {
        let p = &self.positions;
        format!(
            "targets at ({}, U({}, {}), U({}, {})); whole-belief clip {}; amplitude clipped in {}; {} camera",
            p.x,
            p.y[0],
            p.y[1],
            p.z[0],
            p.z[1],
            if self.whole_belief_clip {
                format!("to [-{0}, {0}]", self.whole_belief_bound)
            } else {
                "off".into()
            },
            match self.amplitude_clip {
                BoundOrders::All => "both orders",
                BoundOrders::Position => "the 0-th order only",
            },
            match self.camera {
                CameraActuation::Ideal => "ideal".to_string(),
                CameraActuation::Ros => {
                    let t = &self.ros_timing;
                    let (path, snap) = match t.controller {
                        aif_scene::ControllerPath::AlongDirection => {
                            (format!("{} rad along the direction", t.max_step_rad), "in norm")
                        }
                        aif_scene::ControllerPath::PerAxis => {
                            (format!("at most {} rad per axis", t.max_step_rad), "per axis")
                        }
                    };
                    let message = match t.orientation_message {
                        aif_scene::OrientationMessage::BeforeMove => "the pose before the move",
                        aif_scene::OrientationMessage::AfterMove => "the pose after the move",
                    };
                    format!(
                        "ROS-timed ({} agent steps per controller tick, {path} per tick, snap within {} deg {snap}, orientation message: {message}, senses every {} steps)",
                        t.steps_per_tick, t.snap_deg, t.sense_period
                    )
                }
            }
        )
    }

    /// Checks the values, naming the key under `table` (`posner`, `reach`).
    pub fn validate(&self, table: &str) -> Result<()> {
        let p = &self.positions;
        if !(p.x.is_finite() && p.x > 0.5)
            || p.y[0] > p.y[1]
            || p.z[0] > p.z[1]
            || !p.y.iter().chain(&p.z).all(|v| v.is_finite())
        {
            return Err(ExperimentError::Invalid {
                key: format!("{table}.positions"),
                reason: format!("{p:?} (need x > 0.5 and ordered finite ranges)"),
            });
        }
        self.ros_timing
            .validate()
            .map_err(|e| ExperimentError::Invalid {
                key: format!("{table}.ros_timing"),
                reason: e.to_string(),
            })?;
        let b = self.whole_belief_bound;
        if !(b.is_finite() && b > 0.0) {
            return Err(ExperimentError::Invalid {
                key: format!("{table}.whole_belief_bound"),
                reason: format!("must be finite and > 0, got {b}"),
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_task_has_the_reference_state_and_exact_keeps_its_own() {
        let posner = CodeState::posner_reference();
        let reach = CodeState::reach_reference();
        assert_eq!(posner.positions, PositionRange::posner());
        assert_eq!(reach.positions, PositionRange::reach());
        assert!(posner.whole_belief_clip && !reach.whole_belief_clip);
        for s in [&posner, &reach] {
            assert_eq!(s.amplitude_clip, BoundOrders::All);
            assert_eq!(s.camera, CameraActuation::Ros);
            assert_eq!(s.effective(Convention::Reference), *s);
            let exact = s.effective(Convention::Exact);
            assert!(!exact.whole_belief_clip);
            assert_eq!(exact.amplitude_clip, BoundOrders::Position);
            assert_eq!(exact.camera, CameraActuation::Ideal);
            assert_eq!(exact.positions, s.positions);
        }
        let agent = posner.agent_config(&AgentConfig::default());
        assert!(agent.bounds.whole_belief_clip);
        assert_eq!(agent.bounds.amplitude_clip, BoundOrders::All);
        let exact = posner.agent_config(&AgentConfig {
            convention: Convention::Exact,
            ..AgentConfig::default()
        });
        assert!(!exact.bounds.whole_belief_clip);
        assert!(posner.describe().contains("U(-2, 2)"));
        assert!(reach.describe().contains("whole-belief clip off"));
    }

    #[test]
    fn a_partial_table_keeps_the_tasks_defaults() {
        let config: crate::experiment::ExperimentConfig =
            toml::from_str("[posner]\ncamera = \"ideal\"\n[reach]\nwhole_belief_clip = true\n")
                .unwrap();
        let posner = CodeState {
            camera: CameraActuation::Ideal,
            ..CodeState::posner_reference()
        };
        assert_eq!(config.posner, posner);
        let reach = CodeState {
            whole_belief_clip: true,
            ..CodeState::reach_reference()
        };
        assert_eq!(config.reach, reach);
        let err = toml::from_str::<crate::experiment::ExperimentConfig>("[posner]\nclip = 1\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("clip"), "{err}");
        let config = crate::experiment::ExperimentConfig::default();
        let back: crate::experiment::ExperimentConfig =
            toml::from_str(&toml::to_string(&config).unwrap()).unwrap();
        assert_eq!(back, config, "the printed default reads back");
    }

    #[test]
    fn bad_states_name_their_key() {
        let mut s = CodeState::posner_reference();
        s.whole_belief_bound = f64::NAN;
        let err = s.validate("posner").unwrap_err().to_string();
        assert!(err.contains("posner.whole_belief_bound"), "{err}");
        let mut s = CodeState::reach_reference();
        s.positions.y = [1.0, -1.0];
        let err = s.validate("reach").unwrap_err().to_string();
        assert!(err.contains("reach.positions"), "{err}");
        let mut s = CodeState::reach_reference();
        s.ros_timing.steps_per_tick = 0;
        let err = s.validate("reach").unwrap_err().to_string();
        assert!(err.contains("reach.ros_timing"), "{err}");
    }
}
