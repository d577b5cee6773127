//! `SimulatedWorld`: the scene of the experiments, staged step by step from
//! Python, so that a Python loop can run a trial by hand.

use crate::agent::task_arg;
use crate::arrays::{self, SIDE};
use crate::config::config_arg;
use crate::error::{guarded, Error, Result};
use aif_experiments::code_state::CameraActuation;
use aif_experiments::protocol::normalized_position;
use aif_scene::{Cue, Orientation, RosTimedWorld, Scene, StagedWorld};
use numpy::PyArrayDyn;
use pyo3::prelude::*;
use pyo3::types::PyTuple;
use std::sync::Mutex;

/// A seed: an integer in `0..2^64` (the `seed` column of `run_trials`).
pub fn seed_arg(obj: &Bound<'_, PyAny>, name: &str) -> Result<u64> {
    let i = arrays::integer_wide(obj, name)?;
    u64::try_from(i).map_err(|_| Error::Value(format!("{name} must lie in 0..2**64, got {i}")))
}

/// The experiments' scene (a red sphere of radius 0.5 on grey, the camera
/// at the origin looking along +x) with the camera model of the code state
/// of ``task`` in ``config``: the reference's ROS timing (a rate-limited
/// camera controller, senses that refresh every second step) or the ideal
/// camera. The action noise is drawn from a generator seeded by ``seed``
/// (a trial's ``seed`` in ``run_trials``' output), with the variance of
/// ``config["agent.action.noise_variance"]``.
///
/// One agent step is: stage the scene (``place_sphere``, ``park_sphere``,
/// ``show_cue``, ``hide_cue``), ``render()`` (which is where a step of time
/// passes), step the agent on what it returns, ``apply`` the action.
#[pyclass(module = "aif_attention", name = "SimulatedWorld")]
pub struct SimulatedWorld {
    world: Mutex<Box<dyn StagedWorld + Send>>,
    dt: f64,
    camera_model: &'static str,
    steps: u64,
}

impl SimulatedWorld {
    fn world(&mut self) -> &mut Box<dyn StagedWorld + Send> {
        self.world.get_mut().unwrap_or_else(|e| e.into_inner())
    }
}

#[pymethods]
impl SimulatedWorld {
    #[new]
    #[pyo3(signature = (config=None, *, seed=None, task="posner"))]
    fn py_new(
        config: Option<&Bound<'_, PyAny>>,
        seed: Option<&Bound<'_, PyAny>>,
        task: &str,
    ) -> PyResult<Self> {
        let config = config_arg(config, "config")?;
        let seed = match seed {
            None => 0,
            Some(s) => seed_arg(s, "seed")?,
        };
        let (_, task) = task_arg(task)?;
        let state = config.code_state(&task).effective(config.agent.convention);
        let noise = config.agent.action.noise_variance;
        let inner =
            aif_scene::SimulatedWorld::new(Scene::paper(), noise, seed).map_err(Error::from)?;
        let (world, camera_model): (Box<dyn StagedWorld + Send>, _) = match state.camera {
            CameraActuation::Ideal => (Box::new(inner), "ideal"),
            CameraActuation::Ros => (
                Box::new(RosTimedWorld::new(inner, state.ros_timing).map_err(Error::from)?),
                "ros",
            ),
        };
        Ok(Self {
            world: Mutex::new(world),
            dt: config.agent.dt,
            camera_model,
            steps: 0,
        })
    }

    /// Ends the staging of one agent step (a ROS-timed camera moves and
    /// latches its senses here) and returns the senses as a batch of one
    /// agent, ready for ``Agent.init`` and ``Agent.step``: the image
    /// (float32 ``(1, 3, 32, 32)``), the cue sense (float64 ``(1, 3)``) and
    /// the camera sense (float64 ``(1, 2)``, pitch and yaw in degrees).
    /// ``numpy.concatenate`` stacks several worlds into a batch.
    fn render<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let world = self.world();
        let (image, cue, camera) = guarded("SimulatedWorld.render", || {
            world.refresh()?;
            let s = world
                .senses()
                .ok_or_else(|| Error::Runtime("the world gave no senses after a refresh".into()))?;
            Ok((
                s.image.to_vec(),
                s.cue.to_array().to_vec(),
                vec![s.camera.pitch_deg, s.camera.yaw_deg],
            ))
        })?;
        self.steps += 1;
        let image = arrays::new_array(py, image, &[1, 3, SIDE, SIDE])?;
        let cue = arrays::new_array(py, cue, &[1, 3])?;
        let camera = arrays::new_array(py, camera, &[1, 2])?;
        PyTuple::new(py, [image.into_any(), cue.into_any(), camera.into_any()])
    }

    /// Applies a camera velocity (pitch, yaw in degrees per time unit: a
    /// row of ``Agent.step``'s result, shape ``(2,)`` or ``(1, 2)``) for one
    /// step of ``config["agent.dt"]``, with the action noise.
    fn apply(&mut self, action: &Bound<'_, PyAny>) -> PyResult<()> {
        let a = arrays::vector::<2>(action, "action")?;
        let dt = self.dt;
        let world = self.world();
        guarded("SimulatedWorld.apply", || Ok(world.act(a, dt)?))?;
        Ok(())
    }

    /// Puts the sphere at ``position`` (world coordinates x, y, z: x ahead,
    /// y left, z up; the camera is at (0, 0, 1)).
    fn place_sphere(&mut self, position: &Bound<'_, PyAny>) -> PyResult<()> {
        let p = arrays::vector::<3>(position, "position")?;
        let world = self.world();
        guarded("SimulatedWorld.place_sphere", || {
            Ok(world.set_object_position(0, p)?)
        })?;
        Ok(())
    }

    /// Parks the sphere behind the camera (absent).
    fn park_sphere(&mut self) -> PyResult<()> {
        let world = self.world();
        guarded("SimulatedWorld.park_sphere", || Ok(world.park(0)?))?;
        Ok(())
    }

    /// Shows the endogenous cue pointing at world ``position`` (as the
    /// Posner task's endogenous trials give it: the position's normalized
    /// image coordinates seen from the zero orientation, strength 1).
    fn show_cue(&mut self, position: &Bound<'_, PyAny>) -> PyResult<()> {
        let p = arrays::vector::<3>(position, "position")?;
        let world = self.world();
        let [u, v] = normalized_position(&world.camera(), p).ok_or_else(|| {
            Error::Value(format!(
                "position {p:?} is behind the camera: no cue can point at it"
            ))
        })?;
        guarded("SimulatedWorld.show_cue", || {
            Ok(world.set_cue(Cue::at(u, v))?)
        })?;
        Ok(())
    }

    /// Sets the cue sense to ``(u_n, v_n, strength)`` directly.
    fn set_cue(&mut self, sense: &Bound<'_, PyAny>) -> PyResult<()> {
        let [u_n, v_n, strength] = arrays::vector::<3>(sense, "sense")?;
        let world = self.world();
        guarded("SimulatedWorld.set_cue", || {
            Ok(world.set_cue(Cue { u_n, v_n, strength })?)
        })?;
        Ok(())
    }

    /// Removes the cue (the cue sense becomes zero).
    fn hide_cue(&mut self) -> PyResult<()> {
        let world = self.world();
        guarded("SimulatedWorld.hide_cue", || Ok(world.set_cue(Cue::off())?))?;
        Ok(())
    }

    /// Where the camera points now (float64 ``(2,)``: pitch, yaw in
    /// degrees); a ROS-timed camera's sense lags it.
    #[getter]
    fn orientation<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let o = self.world().orientation();
        Ok(arrays::new_array(py, vec![o.pitch_deg, o.yaw_deg], &[2])?)
    }

    /// Puts the camera at ``orientation`` (pitch, yaw in degrees) at once.
    fn set_orientation(&mut self, orientation: &Bound<'_, PyAny>) -> PyResult<()> {
        let [pitch_deg, yaw_deg] = arrays::vector::<2>(orientation, "orientation")?;
        let world = self.world();
        guarded("SimulatedWorld.set_orientation", || {
            Ok(world.set_orientation(Orientation { pitch_deg, yaw_deg })?)
        })?;
        Ok(())
    }

    /// The camera model: ``"ros"`` or ``"ideal"``.
    #[getter]
    fn camera_model(&self) -> &'static str {
        self.camera_model
    }

    /// The Euler step the actions are applied for.
    #[getter]
    fn dt(&self) -> f64 {
        self.dt
    }

    /// Steps rendered so far.
    #[getter]
    fn steps(&self) -> u64 {
        self.steps
    }

    fn __repr__(&self) -> String {
        format!(
            "SimulatedWorld(camera_model='{}', steps={})",
            self.camera_model, self.steps
        )
    }
}
