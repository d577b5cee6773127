//! The reference's ROS timing of the camera (MODEL.md section 10) as a
//! decorator over any [`StagedWorld`]: a rate-limited camera controller and
//! lagged, alternating senses.

use crate::camera::{Camera, Orientation};
use crate::error::{finite, Result, SceneError};
use crate::world::{Cue, Senses, StagedWorld, World};
use serde::{Deserialize, Serialize};

/// How a controller tick moves the camera when it does not snap.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ControllerPath {
    /// Each axis moves by at most the step toward its desired angle, and
    /// snaps on its own when its error is within the snap distance.
    PerAxis,
    /// The reference's camera node: a tick moves the camera by exactly the
    /// step along the unit (pitch, yaw) direction toward the desired
    /// orientation, fixed when that desired orientation arrived, and snaps to
    /// it when the error's Euclidean norm is within the snap distance. The
    /// step is not cut at the target, so a desired orientation less than a
    /// step but more than the snap distance away is overshot.
    AlongDirection,
}

/// Which pose a tick's orientation message carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OrientationMessage {
    /// The pose the tick moved the camera to: the sense is as fresh as the
    /// last tick.
    AfterMove,
    /// The pose the camera had when the tick began, as the reference's
    /// camera node published it (it read its pose, moved, then published
    /// the pose it had read): the sense lags the camera by one tick, so a
    /// desired orientation built on it starts from where the camera was.
    BeforeMove,
}

/// The timing of the reference's ROS set-up, in agent steps.
///
/// The default is the reference's camera node (`camera_orientation/turn_cam.py`
/// of the reference's repository): it ticks every second agent step (the
/// agent handles one 20 Hz image or orientation callback per step, so it
/// runs at about 40 steps per second); a tick moves the camera 0.025 rad
/// (its speed of 0.5 rad/s over its 1/20 s period) along the direction
/// toward the desired orientation and snaps within 1 degree in norm; its
/// orientation message is the pose it read before moving; each sense
/// refreshes every second step, the image on even steps and the
/// orientation on odd ones.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RosTiming {
    /// Agent steps per camera-controller tick (>= 1): the controller moves
    /// the camera on steps `0, n, 2n, ...`.
    pub steps_per_tick: usize,
    /// The camera's step per tick, radians (finite, > 0): at most this far
    /// per axis ([`ControllerPath::PerAxis`]), or exactly this far along the
    /// direction ([`ControllerPath::AlongDirection`]).
    pub max_step_rad: f64,
    /// Within this error (degrees, finite, >= 0; per axis or in norm, as the
    /// controller measures it) a tick snaps the camera to the desired
    /// orientation. A snap is not rate limited: with `snap_deg` above the
    /// step (not the reference's case: 1 deg < 0.025 rad) a tick can move
    /// the camera up to `snap_deg`.
    pub snap_deg: f64,
    /// Each sense refreshes every this many agent steps (>= 1): the image
    /// on steps `k` with `k % sense_period == 0`, the orientation one step
    /// later (`k % sense_period == 1 % sense_period`), both on step 0.
    pub sense_period: usize,
    /// How a tick moves the camera.
    pub controller: ControllerPath,
    /// Which pose a tick's orientation message carries.
    pub orientation_message: OrientationMessage,
}

impl Default for RosTiming {
    fn default() -> Self {
        Self {
            steps_per_tick: 2,
            max_step_rad: 0.025,
            snap_deg: 1.0,
            sense_period: 2,
            controller: ControllerPath::AlongDirection,
            orientation_message: OrientationMessage::BeforeMove,
        }
    }
}

impl RosTiming {
    /// The reference's timing (the default).
    pub fn reference() -> Self {
        Self::default()
    }

    /// No lag and no rate limit: the controller ticks every step and snaps
    /// to any finite error (`snap_deg = f64::MAX`), both senses refresh
    /// every step. A [`RosTimedWorld`] with this timing gives the bits of
    /// its inner world (orientation and image, step by step; tested over
    /// random action sequences).
    pub fn ideal() -> Self {
        Self {
            steps_per_tick: 1,
            max_step_rad: 0.05,
            snap_deg: f64::MAX,
            sense_period: 1,
            controller: ControllerPath::PerAxis,
            orientation_message: OrientationMessage::AfterMove,
        }
    }

    /// [`max_step_rad`](Self::max_step_rad) in degrees.
    pub fn max_step_deg(&self) -> f64 {
        self.max_step_rad.to_degrees()
    }

    /// Checks every field; the error names the first field out of range.
    pub fn validate(&self) -> Result<()> {
        let invalid = |name: &str, reason: String| {
            Err(SceneError::InvalidParameter {
                name: name.into(),
                reason,
            })
        };
        if self.steps_per_tick < 1 {
            return invalid(
                "steps_per_tick",
                format!("must be >= 1, got {}", self.steps_per_tick),
            );
        }
        if !(self.max_step_rad.is_finite() && self.max_step_rad > 0.0) {
            return invalid(
                "max_step_rad",
                format!("must be finite and > 0, got {}", self.max_step_rad),
            );
        }
        if !(self.snap_deg.is_finite() && self.snap_deg >= 0.0) {
            return invalid(
                "snap_deg",
                format!("must be finite and >= 0, got {}", self.snap_deg),
            );
        }
        if self.sense_period < 1 {
            return invalid(
                "sense_period",
                format!("must be >= 1, got {}", self.sense_period),
            );
        }
        Ok(())
    }

    /// Whether the controller ticks on agent step `step` (counted from 0).
    /// (An invalid `steps_per_tick` of 0 counts as 1 here.)
    pub fn ticks_on(&self, step: u64) -> bool {
        step.is_multiple_of(self.steps_per_tick.max(1) as u64)
    }

    /// Whether the image refreshes on agent step `step`. (An invalid
    /// `sense_period` of 0 counts as 1 here.)
    pub fn image_on(&self, step: u64) -> bool {
        step.is_multiple_of(self.sense_period.max(1) as u64)
    }

    /// Whether the sensed orientation refreshes on agent step `step`. (An
    /// invalid `sense_period` of 0 counts as 1 here.)
    pub fn orientation_on(&self, step: u64) -> bool {
        let p = self.sense_period.max(1) as u64;
        step == 0 || step % p == 1 % p
    }
}

/// One controller tick on one axis: snap within `snap_deg`, else move at
/// most `max_step_deg` toward `desired` (reaching it exactly when it is
/// nearer than that).
fn approach(current: f64, desired: f64, max_step_deg: f64, snap_deg: f64) -> f64 {
    let error = desired - current;
    if error.abs() <= snap_deg || error.abs() <= max_step_deg {
        desired
    } else {
        current + max_step_deg.copysign(error)
    }
}

/// A [`StagedWorld`] under the reference's ROS timing (MODEL.md section 10).
///
/// In the reference's reach task the agent did not move the camera itself:
/// it published a desired orientation (its sensed orientation plus
/// `dt (a + noise)`), and a camera node running at 20 Hz moved the camera
/// toward it; each agent step handled one ROS callback, an image or an
/// orientation message, each published at 20 Hz. This decorator models, in
/// agent steps ([`RosTiming`]):
///
/// * **the controller's rate and step**: the camera of the inner world
///   moves only on controller ticks (every `steps_per_tick` steps), by
///   `max_step_rad` along the direction toward the desired orientation (the
///   reference's node; [`ControllerPath`]) or per axis by at most that;
/// * **snapping**: within `snap_deg` of the desired orientation (in norm,
///   or per axis) a tick puts the camera exactly there;
/// * **the orientation message**: each tick publishes an orientation, the
///   pose it read before moving (the reference's node) or the pose after
///   ([`OrientationMessage`]);
/// * **alternating, lagged callbacks**: the image and the orientation are
///   latched on their own steps (every `sense_period` steps, the image
///   first, the orientation one step later; the image from the inner world,
///   the orientation from the last tick's message), and
///   [`senses`](StagedWorld::senses) returns the latched values, so both lag
///   the camera and each other; the action is taken from the latched
///   orientation, as the reference's was. With the message from before the
///   move, a desired orientation built on the sensed one starts one tick
///   behind the camera, so a saturated command turns the camera at half its
///   rate (tested).
///
/// It does not model: message queues (a callback always sees the newest
/// message, never a backlog), timing jitter between the nodes (the
/// schedule is exact and fixed), dropped or duplicated messages, or the
/// cue topic: the cue sense is **not** lagged, [`senses`](StagedWorld::senses)
/// gives the cue set last (the timed experiment, the reach task, has no cue).
///
/// Order within one [`refresh`](StagedWorld::refresh) (one agent step `k`,
/// counted from 0): (1) if a tick is due on `k`, it publishes its
/// orientation message and the camera moves; (2) the
/// inner world refreshes (renders what changed); (3) the image and/or the
/// orientation due on `k` are latched from the inner world's senses.
///
/// The action noise is drawn from the inner world's generator
/// ([`StagedWorld::draw_action_noise`]), once per [`act`](World::act), as the
/// inner world would draw it; the decorator holds no generator of its own.
/// With [`RosTiming::ideal`] it reproduces the inner world bit for bit
/// (`SimulatedWorld` itself remains the ideal camera).
///
/// ```
/// use aif_scene::{RosTimedWorld, RosTiming, Scene, SimulatedWorld, StagedWorld, World};
///
/// let inner = SimulatedWorld::new(Scene::paper(), 0.0, 7).unwrap();
/// let mut world = RosTimedWorld::new(inner, RosTiming::default()).unwrap();
/// world.refresh().unwrap(); // step 0: both senses latched
/// world.act([0.0, 20.0], 1.0).unwrap(); // desired yaw: 20 degrees
/// world.refresh().unwrap(); // step 1: no tick
/// assert_eq!(world.orientation().yaw_deg, 0.0);
/// world.refresh().unwrap(); // step 2: a tick moves 0.025 rad
/// assert!((world.orientation().yaw_deg - 0.025f64.to_degrees()).abs() < 1e-12);
/// // The orientation sense is latched on odd steps: it still reads 0.
/// assert_eq!(world.senses().unwrap().camera.yaw_deg, 0.0);
/// ```
#[derive(Debug, Clone)]
pub struct RosTimedWorld<W> {
    inner: W,
    timing: RosTiming,
    /// Agent steps refreshed so far (the next refresh is step `steps`).
    steps: u64,
    /// The orientation the controller moves the camera toward.
    desired: Orientation,
    /// The latched orientation sense.
    sensed: Orientation,
    /// The pose the last tick read before moving (its orientation message
    /// under [`OrientationMessage::BeforeMove`]).
    published: Orientation,
    /// The unit (pitch, yaw) direction from the camera toward the desired
    /// orientation when it arrived ([`ControllerPath::AlongDirection`]).
    direction: [f64; 2],
    /// Whether the along-direction controller still moves toward the
    /// desired orientation (it stops when it snaps).
    moving: bool,
    /// The latched image.
    image: Vec<f32>,
    /// Whether anything was latched yet.
    started: bool,
    /// The cue sense (not lagged).
    cue: Cue,
}

impl<W: StagedWorld> RosTimedWorld<W> {
    /// `inner` under `timing` (validated). The desired and the sensed
    /// orientation start at the inner camera's orientation; no image is
    /// latched until the first [`refresh`](StagedWorld::refresh) (or
    /// [`sense`](World::sense)). The cue sense starts as the inner world's
    /// (off when it has no senses yet); set it through the decorator.
    pub fn new(inner: W, timing: RosTiming) -> Result<Self> {
        timing.validate()?;
        let orientation = inner.orientation();
        let cue = inner.senses().map(|s| s.cue).unwrap_or_default();
        Ok(Self {
            inner,
            timing,
            steps: 0,
            desired: orientation,
            sensed: orientation,
            published: orientation,
            direction: [0.0, 0.0],
            moving: false,
            image: Vec::new(),
            started: false,
            cue,
        })
    }

    /// The timing.
    pub fn timing(&self) -> &RosTiming {
        &self.timing
    }
    /// The inner world (its camera is the true camera).
    pub fn inner(&self) -> &W {
        &self.inner
    }
    /// The inner world, giving up the timing.
    pub fn into_inner(self) -> W {
        self.inner
    }
    /// The orientation the controller moves the camera toward.
    pub fn desired(&self) -> Orientation {
        self.desired
    }
    /// Agent steps refreshed so far (the next refresh is this step).
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// One controller tick: both axes toward the desired orientation. The
    /// inner camera is set only when it moves, so a still camera renders
    /// nothing again.
    fn tick(&mut self) -> Result<()> {
        let now = self.inner.orientation();
        self.published = now;
        let (step, snap) = (self.timing.max_step_deg(), self.timing.snap_deg);
        let next = match self.timing.controller {
            ControllerPath::PerAxis => Orientation {
                pitch_deg: approach(now.pitch_deg, self.desired.pitch_deg, step, snap),
                yaw_deg: approach(now.yaw_deg, self.desired.yaw_deg, step, snap),
            },
            ControllerPath::AlongDirection => {
                if !self.moving {
                    return Ok(());
                }
                let error = [
                    self.desired.pitch_deg - now.pitch_deg,
                    self.desired.yaw_deg - now.yaw_deg,
                ];
                if error[0].hypot(error[1]) <= snap {
                    self.moving = false;
                    self.desired
                } else {
                    Orientation {
                        pitch_deg: now.pitch_deg + step * self.direction[0],
                        yaw_deg: now.yaw_deg + step * self.direction[1],
                    }
                }
            }
        };
        let moved = next.pitch_deg.to_bits() != now.pitch_deg.to_bits()
            || next.yaw_deg.to_bits() != now.yaw_deg.to_bits();
        if moved {
            self.inner.set_orientation(next)?;
        }
        Ok(())
    }

    /// Latches the image and/or the orientation from the inner world's
    /// senses (refreshing it first).
    fn latch(&mut self, image: bool, orientation: bool) -> Result<()> {
        self.inner.refresh()?;
        let senses = self
            .inner
            .senses()
            .ok_or_else(|| SceneError::InvalidParameter {
                name: "inner world".into(),
                reason: "gave no senses after a refresh".into(),
            })?;
        if image {
            self.image.clear();
            self.image.extend_from_slice(senses.image);
        }
        if orientation {
            self.sensed = match self.timing.orientation_message {
                OrientationMessage::AfterMove => senses.camera,
                OrientationMessage::BeforeMove => self.published,
            };
        }
        self.started = true;
        Ok(())
    }
}

impl<W: StagedWorld> World for RosTimedWorld<W> {
    /// The latched senses, without advancing time; before the first
    /// [`refresh`](StagedWorld::refresh) both are latched from the inner
    /// world first.
    fn sense(&mut self) -> Result<Senses<'_>> {
        if !self.started {
            self.latch(true, true)?;
        }
        Ok(Senses {
            image: &self.image,
            camera: self.sensed,
            cue: self.cue,
        })
    }

    /// Sends the controller a desired orientation: the latched (sensed)
    /// orientation plus `dt (a + noise)`, the noise drawn from the inner
    /// world ([`StagedWorld::draw_action_noise`]). The camera moves at the
    /// next ticks.
    fn act(&mut self, a: [f64; 2], dt: f64) -> Result<()> {
        crate::world::check_action(a, dt)?;
        let [n0, n1] = self.inner.draw_action_noise();
        let desired = Orientation {
            pitch_deg: self.sensed.pitch_deg + dt * (a[0] + n0),
            yaw_deg: self.sensed.yaw_deg + dt * (a[1] + n1),
        };
        finite(
            "desired camera orientation",
            &[desired.pitch_deg, desired.yaw_deg],
        )?;
        let now = self.inner.orientation();
        let error = [
            desired.pitch_deg - now.pitch_deg,
            desired.yaw_deg - now.yaw_deg,
        ];
        let norm = error[0].hypot(error[1]);
        self.direction = if norm > 0.0 {
            [error[0] / norm, error[1] / norm]
        } else {
            [0.0, 0.0]
        };
        self.moving = true;
        self.desired = desired;
        Ok(())
    }
}

impl<W: StagedWorld> StagedWorld for RosTimedWorld<W> {
    fn camera(&self) -> Camera {
        self.inner.camera()
    }
    fn set_object_position(&mut self, index: usize, centre: [f64; 3]) -> Result<()> {
        self.inner.set_object_position(index, centre)
    }
    fn park(&mut self, index: usize) -> Result<()> {
        self.inner.park(index)
    }
    /// Sets the cue, which [`senses`](StagedWorld::senses) gives at once
    /// (the cue is not lagged).
    fn set_cue(&mut self, cue: Cue) -> Result<()> {
        self.inner.set_cue(cue)?;
        self.cue = cue;
        Ok(())
    }
    /// One agent step: a controller tick if one is due, then the senses due
    /// on this step are latched (type docs).
    fn refresh(&mut self) -> Result<()> {
        let k = self.steps;
        if self.timing.ticks_on(k) {
            self.tick()?;
        }
        let (image, orientation) = (self.timing.image_on(k), self.timing.orientation_on(k));
        if image || orientation {
            self.latch(image, orientation)?;
        } else {
            self.inner.refresh()?;
        }
        self.steps += 1;
        Ok(())
    }
    /// The latched image and orientation with the current cue; `None`
    /// before anything was latched.
    fn senses(&self) -> Option<Senses<'_>> {
        self.started.then_some(Senses {
            image: &self.image,
            camera: self.sensed,
            cue: self.cue,
        })
    }
    /// The true orientation of the camera (the inner world's).
    fn orientation(&self) -> Orientation {
        self.inner.orientation()
    }
    /// Puts the camera at `orientation` at once and makes it the desired
    /// orientation; the orientation sense sees it at its next refresh (or
    /// at once, before the first).
    fn set_orientation(&mut self, orientation: Orientation) -> Result<()> {
        self.inner.set_orientation(orientation)?;
        self.desired = orientation;
        self.published = orientation;
        self.moving = false;
        if !self.started {
            self.sensed = orientation;
        }
        Ok(())
    }
    fn draw_action_noise(&mut self) -> [f64; 2] {
        self.inner.draw_action_noise()
    }
}
