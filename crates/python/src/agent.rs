//! `Agent`: a lockstep batch of the paper's agents, stepped from Python.

use crate::arrays::{self, IMAGE_LEN, SIDE};
use crate::config::{config_arg, Config};
use crate::error::{guarded, Error, Result};
use crate::weights;
use aif_agent::{ActionMode, NeuralDecoder, NeuralEncoder, SenseFrame};
use aif_decoder::Par;
use aif_experiments::experiment::ExperimentConfig;
use aif_experiments::Task;
use aif_intentions::BeliefLayout as L;
use numpy::PyArrayDyn;
use pyo3::prelude::*;
use pyo3::types::PyString;
use std::path::PathBuf;
use std::sync::Mutex;

/// Most agents in one batch.
pub const MAX_BATCH: usize = 65_536;

/// What a batch of agents sensed: images, cue and camera senses, as given.
struct Senses {
    images: Vec<f32>,
    cue: Vec<f64>,
    camera: Vec<f64>,
}

impl Senses {
    /// One frame per agent, borrowing the buffers.
    fn frames(&self) -> Vec<SenseFrame<'_>> {
        self.images
            .chunks_exact(IMAGE_LEN)
            .enumerate()
            .map(|(b, image)| SenseFrame {
                image,
                camera_deg: [self.camera[2 * b], self.camera[2 * b + 1]],
                cue: [self.cue[3 * b], self.cue[3 * b + 1], self.cue[3 * b + 2]],
            })
            .collect()
    }
}

/// The agent and what the bindings keep beside it.
struct State {
    agent: aif_agent::Agent,
    /// Whether `init` has run.
    initialised: bool,
    /// Whether a step has run since `init`.
    stepped: bool,
    /// Why the agent can no longer be used (an internal error mid-call).
    broken: Option<String>,
    /// The senses of the last `init` or `step`.
    last: Option<Senses>,
    /// The prediction and precision of the last step, kept when
    /// `free_energy` re-evaluates the model (which overwrites them).
    kept_view: Option<(Vec<f64>, Vec<f64>)>,
}

/// A lockstep batch of ``batch`` independent agents of the paper (MODEL.md
/// sections 2-6), stepped together: one batched decoder call per step.
///
/// ``config`` is an ``aif_attention.Config`` (default: ``Config()``); the
/// agent takes its ``[agent]`` table with the belief bounds of the code
/// state of ``task`` (``"posner"`` or ``"reach"``), and builds its decoder
/// as the ``[decoder]`` table says. ``weights`` is a VAE weights file
/// (default: ``vae-paper.bin``, or ``vae-eighth.bin`` with ``fast=True``,
/// from ``$AIF_ATTENTION_WEIGHTS_DIR`` or the source tree the package was
/// built from; ``FileNotFoundError`` when there is none).
///
/// Images are float32 arrays of shape ``(batch, 3, 32, 32)`` (channel-first
/// RGB in [0, 1]), cue senses float64 ``(batch, 3)`` (``u_n, v_n,
/// strength``) and camera senses float64 ``(batch, 2)`` (pitch, yaw in
/// degrees). The GIL is released while the agent works.
#[pyclass(module = "aif_attention", name = "Agent")]
pub struct Agent {
    state: Mutex<State>,
    batch: usize,
    config: ExperimentConfig,
    task: &'static str,
    weights: PathBuf,
}

/// The task whose code state gives the agent its belief bounds.
pub fn task_arg(task: &str) -> Result<(&'static str, Task)> {
    match task {
        "posner" => Ok((
            "posner",
            Task::Posner {
                condition: aif_experiments::Condition::ALL[0],
                ctoa: aif_experiments::experiment::MAIN_CTOA,
                action: ActionMode::None,
            },
        )),
        "reach" => Ok((
            "reach",
            Task::Reach {
                mode: ActionMode::BottomUp,
            },
        )),
        other => Err(Error::Value(format!(
            "task must be 'posner' or 'reach', got '{other}'"
        ))),
    }
}

/// One action mode by name.
fn mode_name(s: &str, name: &str) -> Result<ActionMode> {
    s.parse::<ActionMode>().map_err(|_| {
        Error::Value(format!(
            "{name} must be 'none', 'bottom-up' or 'top-down', got '{s}'"
        ))
    })
}

/// `mode`: one name for every agent, or a list or tuple of `batch` names.
fn modes_arg(obj: &Bound<'_, PyAny>, batch: usize) -> Result<Vec<ActionMode>> {
    if let Ok(s) = obj.cast::<PyString>() {
        let s = s.to_cow().map_err(|e| Error::Value(format!("mode: {e}")))?;
        return Ok(vec![mode_name(&s, "mode")?; batch]);
    }
    if let Some(items) = arrays::sequence_items(obj, "mode")? {
        if items.len() != batch {
            return Err(Error::Value(format!(
                "mode must name one mode per agent: {batch}, got {}",
                items.len()
            )));
        }
        return items
            .iter()
            .enumerate()
            .map(|(b, item)| {
                let name = format!("mode[{b}]");
                let s: String = item
                    .extract()
                    .map_err(|_| Error::Type(format!("{name} must be a str")))?;
                mode_name(&s, &name)
            })
            .collect();
    }
    Err(Error::Type(format!(
        "mode must be a str or a list of str, got {}",
        obj.get_type()
            .name()
            .map_or_else(|_| "?".to_string(), |n| n.to_string())
    )))
}

impl Agent {
    /// The checked senses of one call.
    fn senses(
        &self,
        image: &Bound<'_, PyAny>,
        cue: &Bound<'_, PyAny>,
        camera: &Bound<'_, PyAny>,
    ) -> Result<Senses> {
        Ok(Senses {
            images: arrays::images(image, "image", self.batch)?,
            cue: arrays::rows(cue, "cue", self.batch, 3)?,
            camera: arrays::rows(camera, "camera", self.batch, 2)?,
        })
    }

    /// The state, refused once an internal error left it undefined.
    fn usable(&mut self) -> Result<&mut State> {
        let state = self.state.get_mut().unwrap_or_else(|e| e.into_inner());
        match &state.broken {
            Some(why) => Err(Error::Runtime(format!(
                "this Agent stopped at an internal error and cannot be used again (create a new one): {why}"
            ))),
            None => Ok(state),
        }
    }

    fn state(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// Runs `f` on the state with the GIL released; a panic marks the agent
/// unusable and is raised as `RuntimeError`.
fn detached<T: Send>(
    py: Python<'_>,
    state: &mut State,
    what: &str,
    f: impl FnOnce(&mut State) -> Result<T> + Send,
) -> Result<T> {
    let result = py.detach(|| guarded(what, || f(state)));
    if let Err(Error::Internal(m)) = &result {
        state.broken = Some(m.clone());
    }
    result
}

#[pymethods]
impl Agent {
    #[new]
    #[pyo3(signature = (config=None, *, weights=None, batch=None, task="posner", fast=false))]
    fn py_new(
        py: Python<'_>,
        config: Option<&Bound<'_, PyAny>>,
        weights: Option<PathBuf>,
        batch: Option<&Bound<'_, PyAny>>,
        task: &str,
        fast: bool,
    ) -> PyResult<Self> {
        let config = config_arg(config, "config")?;
        let batch = match batch {
            None => 1,
            Some(b) => arrays::count(b, "batch")?,
        };
        if !(1..=MAX_BATCH).contains(&batch) {
            return Err(
                Error::Value(format!("batch must lie in 1..={MAX_BATCH}, got {batch}")).into(),
            );
        }
        let (task_name, task) = task_arg(task)?;
        let path = weights::resolve(weights, fast)?;
        let agent_config = config.agent_for(&task);
        let decoder_config = config.decoder.clone();
        let agent = py.detach(|| {
            guarded("Agent()", || {
                let vae = weights::load(&path)?;
                let par = Par::rayon(rayon::current_num_threads());
                let decoder = decoder_config.build(NeuralDecoder::new(vae.decoder, par))?;
                Ok(aif_agent::Agent::new(
                    agent_config,
                    decoder,
                    Box::new(NeuralEncoder::new(vae.encoder, par)),
                )?)
            })
        })?;
        Ok(Self {
            state: Mutex::new(State {
                agent,
                initialised: false,
                stepped: false,
                broken: None,
                last: None,
                kept_view: None,
            }),
            batch,
            config,
            task: task_name,
            weights: path,
        })
    }

    /// Starts a trial for every agent: the beliefs become (cue sense, camera
    /// sense, the encoder's latent mean of the image, the initial focus),
    /// their velocities and the actions zero.
    fn init(
        &mut self,
        py: Python<'_>,
        image: &Bound<'_, PyAny>,
        cue: &Bound<'_, PyAny>,
        camera: &Bound<'_, PyAny>,
    ) -> PyResult<()> {
        let senses = self.senses(image, cue, camera)?;
        let state = self.usable()?;
        detached(py, state, "Agent.init", move |s| {
            s.agent.init(&senses.frames())?;
            s.initialised = true;
            s.stepped = false;
            s.kept_view = None;
            s.last = Some(senses);
            Ok(())
        })?;
        Ok(())
    }

    /// One inference step for every agent: the belief update, the action
    /// update of the agents whose mode is not ``"none"``, the Euler step.
    /// ``mode`` is ``"none"``, ``"bottom-up"`` or ``"top-down"`` for every
    /// agent, or a list of one per agent. Returns the actions (float64
    /// ``(batch, 2)``: pitch and yaw velocities, degrees per time unit) to
    /// apply to the worlds (zeros for mode ``"none"``).
    #[pyo3(signature = (image, cue, camera, mode=None))]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        image: &Bound<'py, PyAny>,
        cue: &Bound<'py, PyAny>,
        camera: &Bound<'py, PyAny>,
        mode: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let senses = self.senses(image, cue, camera)?;
        let modes = match mode {
            None => vec![ActionMode::None; self.batch],
            Some(m) if m.is_none() => vec![ActionMode::None; self.batch],
            Some(m) => modes_arg(m, self.batch)?,
        };
        let state = self.usable()?;
        if !state.initialised {
            return Err(
                Error::Runtime("Agent.step: call init(image, cue, camera) first".into()).into(),
            );
        }
        let actions = detached(py, state, "Agent.step", move |s| {
            let actions: Vec<f64> = s
                .agent
                .step(&senses.frames(), &modes)?
                .iter()
                .flatten()
                .copied()
                .collect();
            s.stepped = true;
            s.kept_view = None;
            s.last = Some(senses);
            Ok(actions)
        })?;
        Ok(arrays::new_array(py, actions, &[self.batch, 2])?)
    }

    /// The free energy of every agent (float64 ``(batch,)``) at its current
    /// beliefs, for the senses given, or (all three left out) for those of
    /// the last ``init`` or ``step``. It leaves the agent's state as it was.
    #[pyo3(signature = (image=None, cue=None, camera=None))]
    fn free_energy<'py>(
        &mut self,
        py: Python<'py>,
        image: Option<&Bound<'py, PyAny>>,
        cue: Option<&Bound<'py, PyAny>>,
        camera: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let given = match (image, cue, camera) {
            (None, None, None) => None,
            (Some(i), Some(c), Some(k)) => Some(self.senses(i, c, k)?),
            _ => {
                return Err(Error::Value(
                    "free_energy: give image, cue and camera together, or none of them (the senses of the last step)".into(),
                )
                .into())
            }
        };
        let batch = self.batch;
        let state = self.usable()?;
        if !state.initialised {
            return Err(Error::Runtime(
                "Agent.free_energy: call init(image, cue, camera) first".into(),
            )
            .into());
        }
        let f = detached(py, state, "Agent.free_energy", move |s| {
            // keep the view of the last step, which the evaluation overwrites
            if s.stepped && s.kept_view.is_none() {
                let mut prediction = Vec::with_capacity(batch * IMAGE_LEN);
                let mut precision = Vec::with_capacity(batch * SIDE * SIDE);
                for b in 0..batch {
                    prediction.extend_from_slice(s.agent.prediction(b).unwrap_or(&[]));
                    precision.extend_from_slice(s.agent.visual_precision(b).unwrap_or(&[]));
                }
                s.kept_view = Some((prediction, precision));
            }
            let senses = match &given {
                Some(g) => g,
                None => s
                    .last
                    .as_ref()
                    .ok_or_else(|| Error::Runtime("Agent.free_energy: no senses yet".into()))?,
            };
            Ok(s.agent.free_energy(&senses.frames())?)
        })?;
        Ok(arrays::new_array(py, f, &[batch])?)
    }

    /// The beliefs (float64 ``(batch, 2, 16)``: the 0-th and 1st orders of
    /// the 16 entries of MODEL.md section 2 per agent); ``None`` before
    /// ``init``.
    #[getter]
    fn beliefs<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyArrayDyn<f64>>>> {
        let state = self.state();
        if !state.initialised {
            return Ok(None);
        }
        let values = state.agent.beliefs().as_slice().to_vec();
        Ok(Some(arrays::new_array(
            py,
            values,
            &[self.batch, 2, L::DIM],
        )?))
    }

    /// The visual prediction ``g(mu)`` the last step used (float64
    /// ``(batch, 3, 32, 32)``); ``None`` before the first step.
    #[getter]
    fn prediction<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyArrayDyn<f64>>>> {
        let state = self.state();
        if !state.stepped {
            return Ok(None);
        }
        let values = match &state.kept_view {
            Some((p, _)) => p.clone(),
            None => (0..self.batch)
                .flat_map(|b| state.agent.prediction(b).unwrap_or(&[]).iter().copied())
                .collect(),
        };
        Ok(Some(arrays::new_array(
            py,
            values,
            &[self.batch, 3, SIDE, SIDE],
        )?))
    }

    /// The visual precision ``Pi_vis`` the last step used (float64
    /// ``(batch, 32, 32)``); ``None`` before the first step.
    #[getter]
    fn visual_precision<'py>(
        &self,
        py: Python<'py>,
    ) -> PyResult<Option<Bound<'py, PyArrayDyn<f64>>>> {
        let state = self.state();
        if !state.stepped {
            return Ok(None);
        }
        let values = match &state.kept_view {
            Some((_, p)) => p.clone(),
            None => (0..self.batch)
                .flat_map(|b| {
                    state
                        .agent
                        .visual_precision(b)
                        .unwrap_or(&[])
                        .iter()
                        .copied()
                })
                .collect(),
        };
        Ok(Some(arrays::new_array(
            py,
            values,
            &[self.batch, SIDE, SIDE],
        )?))
    }

    /// Whether each agent believes a target is present (its presence belief
    /// above the detection threshold): bool ``(batch,)``; ``None`` before
    /// ``init``.
    #[getter]
    fn detected<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyArrayDyn<bool>>>> {
        let state = self.state();
        if !state.initialised {
            return Ok(None);
        }
        let values = (0..self.batch).map(|b| state.agent.detected(b)).collect();
        Ok(Some(arrays::new_array(py, values, &[self.batch])?))
    }

    /// The current actions (float64 ``(batch, 2)``, pitch and yaw velocities
    /// in degrees per time unit); ``None`` before ``init``.
    #[getter]
    fn actions<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyArrayDyn<f64>>>> {
        let state = self.state();
        if !state.initialised {
            return Ok(None);
        }
        let values = state.agent.actions().iter().flatten().copied().collect();
        Ok(Some(arrays::new_array(py, values, &[self.batch, 2])?))
    }

    /// Number of agents.
    #[getter]
    fn batch(&self) -> usize {
        self.batch
    }

    /// The configuration the agent was built from (a copy).
    #[getter]
    fn config(&self) -> Config {
        Config {
            inner: self.config.clone(),
        }
    }

    /// The task whose code state gives the belief bounds.
    #[getter]
    fn task(&self) -> &'static str {
        self.task
    }

    /// The weights file.
    #[getter]
    fn weights(&self) -> String {
        self.weights.display().to_string()
    }

    fn __repr__(&self) -> String {
        format!(
            "Agent(batch={}, task='{}', weights='{}')",
            self.batch,
            self.task,
            self.weights.display()
        )
    }
}
