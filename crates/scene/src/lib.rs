//! The simulated scene of the attention experiments.
//!
//! This crate owns the world the agent looks at (MODEL.md section 1): the
//! pinhole [`Camera`] (32 x 32, 80 deg field of view, at (0, 0, 1)) with its
//! pitch/yaw [`Orientation`] in degrees, coloured [`Sphere`]s on a uniform
//! grey background, anti-aliased rendering to channel-first f32 images,
//! projections (world -> pixel, pixel <-> normalized, pixel -> camera turn),
//! the cue sense ([`Cue`]), and
//! the [`World`] trait with the simulated scene as its first implementation
//! ([`SimulatedWorld`]), so that a recorded or live camera could take its
//! place; [`StagedWorld`], what an experiment runner stages trials through;
//! [`RosTimedWorld`], the reference's ROS camera timing (a rate-limited
//! controller, lagged alternating senses; [`RosTiming`]) over any staged
//! world; and the labelled training images of the VAE ([`TrainingSampler`]).
//!
//! It must not know about: beliefs, free energy, networks, experiments, or
//! how an agent reads the image (the red centroid `r(s)` belongs to the
//! precision layer).
//!
//! # Example: render a sphere and find its pixel
//!
//! ```
//! use aif_scene::{Orientation, Scene, Sphere};
//!
//! let mut scene = Scene::paper();
//! scene.objects[0] = Sphere::red([4.0, 1.0, 1.5]); // ahead, left, up
//! let image = scene.render_image(Orientation::default()).unwrap();
//! let p = scene.camera.project([4.0, 1.0, 1.5], Orientation::default()).unwrap().unwrap();
//! // the red channel exceeds the green one at the projected centre
//! let (w, row, col) = (scene.camera.width, p.v as usize, p.u as usize);
//! let (red, green) = (image[row * w + col], image[w * w + row * w + col]);
//! assert!(red > 0.9 && green < 0.2, "{red} {green}");
//! ```

mod camera;
mod dataset;
mod error;
mod ros_timing;
mod scene;
mod world;

pub use camera::{Camera, Orientation, PixelPoint};
pub use dataset::{SampleInfo, SamplingConfig, TrainingSampler, LABEL_LEN};
pub use error::{Result, SceneError};
pub use ros_timing::{ControllerPath, OrientationMessage, RosTimedWorld, RosTiming};
pub use scene::{Scene, Sphere, ABSENT_POSITION, GREY, RED};
pub use world::{Cue, Senses, SimulatedWorld, StagedWorld, World, ACTION_NOISE_VARIANCE};
