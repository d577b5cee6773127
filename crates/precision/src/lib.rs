//! Sensory precisions for active-inference vision.
//!
//! This crate owns the state- and sense-dependent precisions of the paper
//! (MODEL.md section 4): the log radial basis function [`LogRbf`], the
//! foveal field on the covert-focus belief ([`FovealField`]), the salience
//! field centred on a sense-dependent locator such as the red centroid
//! ([`SalienceField`], [`RedRegionCentroid`]), uniform fields, and the
//! floored, scaled sums of fields ([`FlooredSum`]) that implement
//! [`aif_filtering::Precision`]. Every derivative is analytic and tested
//! against finite differences.
//!
//! It must not know about: neural networks, the scene, how beliefs are
//! updated, which intentions exist. Its only view of the belief is a set of
//! indices ([`FocusIndices`]); its only view of the sense is a channel-first
//! image buffer.
//!
//! Floors ([`LOG_ARGUMENT_FLOOR`], [`PRECISION_FLOOR`]) keep every precision
//! finite and positive for any focus in `[-1, 1]^2` and any amplitude.
//!
//! # Example: the precision map of a focus and its gradient
//!
//! ```
//! use aif_filtering::{Convention, Precision};
//! use aif_precision::{FocusIndices, PixelGrid, VisualPrecisionConfig};
//!
//! let focus = FocusIndices { amplitude: 0, u: 1, v: 2 };
//! let precision = VisualPrecisionConfig::default()
//!     .build(Convention::Exact, PixelGrid::paper(), focus)
//!     .unwrap();
//! let mu = [1.0, -0.25, 0.0]; // A, u_f, v_f
//! let image = vec![0.8; 3 * 1024]; // grey, no red: no salience term
//! let mut pi = vec![0.0; 1024];
//! precision.precision(&mu, &image, &mut pi).unwrap();
//! let peak = pi.iter().cloned().fold(f64::MIN, f64::max);
//! assert!(peak > 0.99 && pi.iter().all(|p| *p > 0.0));
//! // d(sum of precisions)/d(mu): moving the focus right gains precision.
//! let mut grad = vec![0.0; 3];
//! precision.precision_vjp_belief(&mu, &image, &vec![1.0; 1024], 1, &mut grad).unwrap();
//! assert!(grad[1] > 0.0);
//! ```
//!
//! See `examples/precision_map.rs` for the precision map and the error and
//! trace terms of the focus update, drawn as a PNG heat map
//! (`cargo run --release -p aif-precision --example precision_map`).

mod error;
mod fields;
mod grid;
mod locator;
mod rbf;
mod sum;
mod visual;

pub use error::{PrecisionError, Result};
pub use fields::{
    CentreDerivative, FocusIndices, FovealField, PrecisionField, SalienceField, UniformField,
};
pub use grid::{GridConvention, PixelGrid};
pub use locator::{FixedCentre, RedRegion, RedRegionCentroid, SalienceLocator, REDNESS_THRESHOLD};
pub use rbf::{ln, LogRbf, RbfPoint, LOG_ARGUMENT_FLOOR};
pub use sum::{FlooredSum, PRECISION_FLOOR};
pub use visual::VisualPrecisionConfig;
