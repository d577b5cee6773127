//! The simulated scene of the attention experiments.
//!
//! This crate owns the world the agent looks at (MODEL.md section 1): the
//! pinhole [`Camera`] (32 x 32, 80 deg field of view, at (0, 0, 1)) with its
//! pitch/yaw [`Orientation`] in degrees, coloured [`Sphere`]s on a uniform
//! grey background, anti-aliased rendering to channel-first f32 images,
//! projections (world -> pixel, pixel <-> normalized, pixel -> camera turn),
//! the red centroid `r(s)` ([`red_centroid`]), the cue sense ([`Cue`]), and
//! the [`World`] trait with the simulated scene as its first implementation
//! ([`SimulatedWorld`]), so that a recorded or live camera could take its
//! place; [`StagedWorld`], what an experiment runner stages trials through;
//! [`RosTimedWorld`], the reference's ROS camera timing (a rate-limited
//! controller, lagged alternating senses; [`RosTiming`]) over any staged
//! world; and the labelled training images of the VAE ([`TrainingSampler`]).
//!
//! It must not know about: beliefs, free energy, networks, experiments. (The
//! red centroid is the precision layer's salience detector, re-exported here
//! so both sides measure `r(s)` the same way.)
//!
//! # Example: render a sphere and find it
//!
//! ```
//! use aif_scene::{red_centroid, Orientation, Scene, Sphere};
//!
//! let mut scene = Scene::paper();
//! scene.objects[0] = Sphere::red([4.0, 1.0, 1.5]); // ahead, left, up
//! let image = scene.render_image(Orientation::default()).unwrap();
//! let p = scene.camera.project([4.0, 1.0, 1.5], Orientation::default()).unwrap().unwrap();
//! let [u_n, v_n] = red_centroid(&image, &scene.camera).unwrap();
//! let [u, v] = scene.camera.to_pixel(u_n, v_n);
//! assert!((u - p.u).abs() < 0.3 && (v - p.v).abs() < 0.3);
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
pub use ros_timing::{RosTimedWorld, RosTiming};
pub use scene::{Scene, Sphere, ABSENT_POSITION, GREY, RED};
pub use world::{Cue, Senses, SimulatedWorld, StagedWorld, World, ACTION_NOISE_VARIANCE};

/// `r(s)`: the redness-weighted centroid of the largest connected red region
/// of a channel-first RGB image, in normalized coordinates; `None` without
/// red (see [`aif_precision::RedRegionCentroid`]).
pub fn red_centroid(image: &[f32], camera: &Camera) -> Option<[f64; 2]> {
    use aif_precision::{
        GridConvention, PixelGrid, RedRegionCentroid, SalienceLocator, REDNESS_THRESHOLD,
    };
    let grid = PixelGrid::new(camera.width, camera.height, GridConvention::PixelCentres).ok()?;
    let image: Vec<f64> = image.iter().map(|&v| v as f64).collect();
    RedRegionCentroid::new(grid, REDNESS_THRESHOLD).locate(&image)
}
