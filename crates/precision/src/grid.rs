//! Normalized image coordinates of the precision cells.

use crate::error::{PrecisionError, Result};
use serde::{Deserialize, Serialize};

/// Where the cells of a `width` x `height` image sit in normalized
/// coordinates (`[-1, 1]`, centre 0, `u` to the right, `v` down).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum GridConvention {
    /// Pixel `i` covers `[i, i + 1)` and sits at its centre:
    /// `n = 2 (i + 0.5) / width - 1` (consistent with `n = 2 u / width - 1`
    /// for a continuous pixel coordinate `u`). The project's convention.
    #[default]
    PixelCentres,
    /// `width` points from -1 to 1 inclusive (the reference code's `linspace`).
    Linspace,
}

/// The normalized coordinates of every cell, row-major (`cell = row * width + col`),
/// matching channel-first image planes.
#[derive(Debug, Clone, PartialEq)]
pub struct PixelGrid {
    width: usize,
    height: usize,
    convention: GridConvention,
    xs: Vec<f64>,
    ys: Vec<f64>,
}

impl PixelGrid {
    /// A grid of `width` x `height` cells (each at least 2).
    pub fn new(width: usize, height: usize, convention: GridConvention) -> Result<Self> {
        if width < 2 || height < 2 {
            return Err(PrecisionError::InvalidParameter {
                name: "grid size".into(),
                reason: format!("need at least 2 x 2 cells, got {width} x {height}"),
            });
        }
        let axis = |n: usize| -> Vec<f64> {
            (0..n)
                .map(|i| match convention {
                    GridConvention::PixelCentres => 2.0 * (i as f64 + 0.5) / n as f64 - 1.0,
                    GridConvention::Linspace => -1.0 + 2.0 * i as f64 / (n - 1) as f64,
                })
                .collect()
        };
        Ok(Self {
            width,
            height,
            convention,
            xs: axis(width),
            ys: axis(height),
        })
    }

    /// The paper's 32 x 32 image with pixel-centre coordinates.
    pub fn paper() -> Self {
        Self {
            width: 32,
            height: 32,
            convention: GridConvention::PixelCentres,
            xs: (0..32)
                .map(|i| 2.0 * (i as f64 + 0.5) / 32.0 - 1.0)
                .collect(),
            ys: (0..32)
                .map(|i| 2.0 * (i as f64 + 0.5) / 32.0 - 1.0)
                .collect(),
        }
    }

    /// Columns.
    pub fn width(&self) -> usize {
        self.width
    }
    /// Rows.
    pub fn height(&self) -> usize {
        self.height
    }
    /// Number of cells.
    pub fn cells(&self) -> usize {
        self.width * self.height
    }
    /// The convention.
    pub fn convention(&self) -> GridConvention {
        self.convention
    }
    /// Normalized `(u, v)` of a cell.
    #[inline]
    pub fn coords(&self, cell: usize) -> (f64, f64) {
        (self.xs[cell % self.width], self.ys[cell / self.width])
    }
    /// Normalized coordinates of the columns.
    pub fn xs(&self) -> &[f64] {
        &self.xs
    }
    /// Normalized coordinates of the rows.
    pub fn ys(&self) -> &[f64] {
        &self.ys
    }
}
