//! The paper's visual precision, assembled for a convention.

use crate::error::Result;
use crate::fields::{CentreDerivative, FocusIndices, FovealField, SalienceField};
use crate::grid::PixelGrid;
use crate::locator::{FixedCentre, RedRegionCentroid, SalienceLocator, REDNESS_THRESHOLD};
use crate::rbf::LogRbf;
use crate::sum::{FlooredSum, PRECISION_FLOOR};
use aif_filtering::Convention;
use serde::{Deserialize, Serialize};

/// Constants of the visual precision (MODEL.md section 4).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VisualPrecisionConfig {
    /// `pi_vis` (reference: 2; the sum is scaled by `pi_vis / 2`).
    pub pi_vis: f64,
    /// RBF width `b` (paper: 2.6).
    pub rbf_width: f64,
    /// RBF offset `c0` (paper: 1).
    pub rbf_offset: f64,
    /// Floor of the RBF's log argument.
    pub log_floor: f64,
    /// Floor of the precision.
    pub precision_floor: f64,
    /// Amplitude of the salience term (paper: 1).
    pub salience_amplitude: f64,
    /// Redness threshold of the red detector.
    pub redness_threshold: f64,
}

impl Default for VisualPrecisionConfig {
    fn default() -> Self {
        let rbf = LogRbf::default();
        Self {
            pi_vis: 2.0,
            rbf_width: rbf.width,
            rbf_offset: rbf.offset,
            log_floor: rbf.log_floor,
            precision_floor: PRECISION_FLOOR,
            salience_amplitude: 1.0,
            redness_threshold: REDNESS_THRESHOLD,
        }
    }
}

impl VisualPrecisionConfig {
    /// The RBF shape.
    pub fn rbf(&self) -> LogRbf {
        LogRbf {
            width: self.rbf_width,
            offset: self.rbf_offset,
            log_floor: self.log_floor,
        }
    }

    /// `Pi_vis = (pi_vis / 2) [rho(x; A, (u_f, v_f)) + rho(x; 1, r(s))]`, floored.
    ///
    /// * `Exact`: analytic centre derivative; the salience term is centred on
    ///   the red centroid `r(s)` and absent when the image has no red.
    /// * `Reference`: the `-(1/A^2)` centre derivative; the salience term is
    ///   always present and centred on the image centre.
    pub fn build(
        &self,
        convention: Convention,
        grid: PixelGrid,
        focus: FocusIndices,
    ) -> Result<FlooredSum> {
        self.validate()?;
        let rbf = self.rbf();
        let cells = grid.cells();
        let foveal = FovealField::new(
            grid.clone(),
            rbf,
            focus,
            CentreDerivative::for_convention(convention),
        );
        let sum =
            FlooredSum::new(cells, self.pi_vis / 2.0, self.precision_floor)?.with(Box::new(foveal));
        Ok(match convention {
            Convention::Exact => sum.with(Box::new(SalienceField::new(
                grid.clone(),
                rbf,
                self.salience_amplitude,
                RedRegionCentroid::new(grid, self.redness_threshold),
            ))),
            Convention::Reference => sum.with(Box::new(SalienceField::new(
                grid,
                rbf,
                self.salience_amplitude,
                FixedCentre([0.0, 0.0]),
            ))),
        })
    }

    /// The salience field of a convention alone (the bottom-up action reads
    /// its centre derivative): centred on `r(s)` (`Exact`) or on the image
    /// centre (`Reference`).
    pub fn salience(
        &self,
        convention: Convention,
        grid: PixelGrid,
    ) -> Result<SalienceField<Box<dyn SalienceLocator>>> {
        self.validate()?;
        let locator: Box<dyn SalienceLocator> = match convention {
            Convention::Exact => {
                Box::new(RedRegionCentroid::new(grid.clone(), self.redness_threshold))
            }
            Convention::Reference => Box::new(FixedCentre([0.0, 0.0])),
        };
        Ok(SalienceField::new(
            grid,
            self.rbf(),
            self.salience_amplitude,
            locator,
        ))
    }

    /// Checks every constant's domain, naming the offending one.
    pub fn validate(&self) -> Result<()> {
        let positive = [
            ("pi_vis", self.pi_vis),
            ("rbf_width", self.rbf_width),
            ("log_floor", self.log_floor),
            ("precision_floor", self.precision_floor),
            ("salience_amplitude", self.salience_amplitude),
            ("redness_threshold", self.redness_threshold),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(crate::PrecisionError::InvalidParameter {
                    name: name.into(),
                    reason: format!("must be finite and > 0, got {v}"),
                });
            }
        }
        if self.log_floor >= 1.0 {
            return Err(crate::PrecisionError::InvalidParameter {
                name: "log_floor".into(),
                reason: format!("must be < 1, got {}", self.log_floor),
            });
        }
        if !self.rbf_offset.is_finite() {
            return Err(crate::PrecisionError::InvalidParameter {
                name: "rbf_offset".into(),
                reason: format!("must be finite, got {}", self.rbf_offset),
            });
        }
        Ok(())
    }
}
