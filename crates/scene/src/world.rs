//! The agent's senses and the `World` it acts on.

use crate::camera::{Camera, Orientation};
use crate::error::{finite, Result, SceneError};
use crate::scene::{Scene, ABSENT_POSITION};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

/// The symbolic (interoceptive) cue sense: the normalized image position of
/// the cued place and the cue strength (1 while an endogenous cue is on,
/// all zeros otherwise).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Cue {
    /// Normalized `u` of the cued position.
    pub u_n: f64,
    /// Normalized `v` of the cued position.
    pub v_n: f64,
    /// Strength (1: on, 0: off).
    pub strength: f64,
}

impl Cue {
    /// No cue: `(0, 0, 0)`.
    pub fn off() -> Self {
        Self::default()
    }
    /// An endogenous cue at normalized `(u_n, v_n)`.
    pub fn at(u_n: f64, v_n: f64) -> Self {
        Self {
            u_n,
            v_n,
            strength: 1.0,
        }
    }
    /// The 3-element sense `(u_n, v_n, strength)`.
    pub fn to_array(&self) -> [f64; 3] {
        [self.u_n, self.v_n, self.strength]
    }
}

/// What the agent senses at one step.
#[derive(Debug, Clone, Copy)]
pub struct Senses<'a> {
    /// The camera image, channel-first RGB `3 x 32 x 32`.
    pub image: &'a [f32],
    /// Proprioception: the camera orientation in degrees.
    pub camera: Orientation,
    /// The cue sense.
    pub cue: Cue,
}

/// Something the agent senses and acts on: the simulated scene, or a
/// recorded or live camera in its place.
pub trait World {
    /// Current senses (rendered on demand).
    fn sense(&mut self) -> Result<Senses<'_>>;
    /// Applies a camera velocity `a` (degrees per time unit) for `dt`:
    /// `orientation += dt (a + noise)`.
    fn act(&mut self, camera_velocity_deg: [f64; 2], dt: f64) -> Result<()>;
}

/// A [`World`] an experiment runner can stage trials in: place and park
/// objects, set the cue, step time ([`refresh`](Self::refresh)) and read the
/// senses of the step ([`senses`](Self::senses)); plus the camera access a
/// timing decorator ([`RosTimedWorld`](crate::RosTimedWorld)) drives an
/// inner world through.
///
/// One agent step is: stage the scene (object positions, cue), `refresh()`,
/// read `senses()`, let the agent step, `act(...)`. For [`SimulatedWorld`]
/// `refresh` only renders what changed; for a timed world it is also where
/// one agent step of time passes.
pub trait StagedWorld: World {
    /// The scene's camera (intrinsics and position; its orientation is
    /// [`orientation`](Self::orientation)).
    fn camera(&self) -> Camera;
    /// Moves object `index` to `centre` (world coordinates).
    fn set_object_position(&mut self, index: usize, centre: [f64; 3]) -> Result<()>;
    /// Parks object `index` behind the camera (absent).
    fn park(&mut self, index: usize) -> Result<()> {
        self.set_object_position(index, ABSENT_POSITION)
    }
    /// Sets the cue sense.
    fn set_cue(&mut self, cue: Cue) -> Result<()>;
    /// Ends the staging of one agent step: renders what changed (and, in a
    /// timed world, advances its clock by one agent step).
    fn refresh(&mut self) -> Result<()>;
    /// The senses as of the last [`refresh`](Self::refresh); `None` when
    /// there are none to give (nothing rendered yet, or, for
    /// [`SimulatedWorld`], the scene changed since the last refresh).
    fn senses(&self) -> Option<Senses<'_>>;
    /// Where the camera points now (a timed world's sensed orientation lags
    /// it).
    fn orientation(&self) -> Orientation;
    /// Puts the camera at `orientation` at once (no controller).
    fn set_orientation(&mut self, orientation: Orientation) -> Result<()>;
    /// Draws one action-noise sample per axis (degrees per time unit) from
    /// the world's seeded generator: the draws [`World::act`] adds to the
    /// velocity, in the same order (`[0, 0]` without noise, drawing
    /// nothing).
    fn draw_action_noise(&mut self) -> [f64; 2];
}

/// Checks an action and its time step: both finite, `dt >= 0`.
pub(crate) fn check_action(a: [f64; 2], dt: f64) -> Result<()> {
    finite("camera velocity", &a)?;
    if !(dt.is_finite() && dt >= 0.0) {
        return Err(SceneError::InvalidParameter {
            name: "dt".into(),
            reason: format!("must be finite and >= 0, got {dt}"),
        });
    }
    Ok(())
}

/// Variance of the reference's action noise per component (MODEL.md section 6).
pub const ACTION_NOISE_VARIANCE: f64 = 5e-5;

/// The simulated scene as a [`World`], with a seeded action-noise generator
/// and a render cache (an image is rendered only after something changed).
#[derive(Debug, Clone)]
pub struct SimulatedWorld {
    scene: Scene,
    orientation: Orientation,
    cue: Cue,
    noise: Option<Normal<f64>>,
    rng: ChaCha8Rng,
    image: Vec<f32>,
    dirty: bool,
}

impl SimulatedWorld {
    /// A world over `scene`, camera at zero orientation, no cue; action noise
    /// of the given variance (0: none) drawn from a generator seeded by `seed`.
    pub fn new(scene: Scene, noise_variance: f64, seed: u64) -> Result<Self> {
        scene.validate()?;
        if !(noise_variance.is_finite() && noise_variance >= 0.0) {
            return Err(SceneError::InvalidParameter {
                name: "noise_variance".into(),
                reason: format!("must be finite and >= 0, got {noise_variance}"),
            });
        }
        let noise = if noise_variance > 0.0 {
            Some(Normal::new(0.0, noise_variance.sqrt()).map_err(|e| {
                SceneError::InvalidParameter {
                    name: "noise_variance".into(),
                    reason: e.to_string(),
                }
            })?)
        } else {
            None
        };
        let len = scene.image_len();
        Ok(Self {
            scene,
            orientation: Orientation::default(),
            cue: Cue::off(),
            noise,
            rng: ChaCha8Rng::seed_from_u64(seed),
            image: vec![0.0; len],
            dirty: true,
        })
    }

    /// The scene.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }
    /// The camera orientation.
    pub fn orientation(&self) -> Orientation {
        self.orientation
    }
    /// Sets the camera orientation.
    pub fn set_orientation(&mut self, orientation: Orientation) -> Result<()> {
        finite(
            "camera orientation",
            &[orientation.pitch_deg, orientation.yaw_deg],
        )?;
        self.orientation = orientation;
        self.dirty = true;
        Ok(())
    }
    /// Moves object `index`.
    pub fn set_object_position(&mut self, index: usize, centre: [f64; 3]) -> Result<()> {
        self.scene.set_position(index, centre)?;
        self.dirty = true;
        Ok(())
    }
    /// Parks object `index` behind the camera (absent).
    pub fn park(&mut self, index: usize) -> Result<()> {
        self.set_object_position(index, ABSENT_POSITION)
    }
    /// Sets the cue sense.
    pub fn set_cue(&mut self, cue: Cue) -> Result<()> {
        finite("cue", &cue.to_array())?;
        self.cue = cue;
        Ok(())
    }
    /// Draws one action-noise sample per axis from the world's generator
    /// (pitch first), as [`World::act`] does; `[0, 0]` without noise, and
    /// then the generator is not touched.
    pub fn draw_action_noise(&mut self) -> [f64; 2] {
        match &self.noise {
            Some(n) => [n.sample(&mut self.rng), n.sample(&mut self.rng)],
            None => [0.0, 0.0],
        }
    }
}

impl SimulatedWorld {
    /// Renders the image if something changed since the last render.
    pub fn refresh(&mut self) -> Result<()> {
        if self.dirty {
            self.scene.render(self.orientation, &mut self.image)?;
            self.dirty = false;
        }
        Ok(())
    }

    /// The senses as of the last [`refresh`](Self::refresh) (or
    /// [`World::sense`]); `None` when the scene changed since, so a stale
    /// image is never returned.
    pub fn senses(&self) -> Option<Senses<'_>> {
        (!self.dirty).then_some(Senses {
            image: &self.image,
            camera: self.orientation,
            cue: self.cue,
        })
    }
}

impl World for SimulatedWorld {
    fn sense(&mut self) -> Result<Senses<'_>> {
        self.refresh()?;
        Ok(Senses {
            image: &self.image,
            camera: self.orientation,
            cue: self.cue,
        })
    }

    fn act(&mut self, a: [f64; 2], dt: f64) -> Result<()> {
        check_action(a, dt)?;
        let [n0, n1] = self.draw_action_noise();
        self.orientation.pitch_deg += dt * (a[0] + n0);
        self.orientation.yaw_deg += dt * (a[1] + n1);
        self.dirty = true;
        Ok(())
    }
}

/// The inherent methods of the same names, with their behaviour.
impl StagedWorld for SimulatedWorld {
    fn camera(&self) -> Camera {
        self.scene.camera
    }
    fn set_object_position(&mut self, index: usize, centre: [f64; 3]) -> Result<()> {
        SimulatedWorld::set_object_position(self, index, centre)
    }
    fn park(&mut self, index: usize) -> Result<()> {
        SimulatedWorld::park(self, index)
    }
    fn set_cue(&mut self, cue: Cue) -> Result<()> {
        SimulatedWorld::set_cue(self, cue)
    }
    fn refresh(&mut self) -> Result<()> {
        SimulatedWorld::refresh(self)
    }
    fn senses(&self) -> Option<Senses<'_>> {
        SimulatedWorld::senses(self)
    }
    fn orientation(&self) -> Orientation {
        SimulatedWorld::orientation(self)
    }
    fn set_orientation(&mut self, orientation: Orientation) -> Result<()> {
        SimulatedWorld::set_orientation(self, orientation)
    }
    fn draw_action_noise(&mut self) -> [f64; 2] {
        SimulatedWorld::draw_action_noise(self)
    }
}
