//! Raw precision fields: unfloored, possibly negative per-cell functions
//! that a [`FlooredSum`](crate::FlooredSum) adds up into a precision.

use crate::error::{PrecisionError, Result};
use crate::grid::PixelGrid;
use crate::locator::SalienceLocator;
use crate::rbf::LogRbf;
use aif_filtering::Convention;
use serde::{Deserialize, Serialize};

/// A smooth per-cell function of belief and sense, with vector-Jacobian
/// products. Everything is *added* into the output buffers.
pub trait PrecisionField: Send + Sync {
    /// Adds the field's value of every cell to `out` (`cells`).
    fn add_values(&self, mu: &[f64], sense: &[f64], out: &mut [f64]) -> Result<()>;
    /// Adds `sum_c weights[r * cells + c] d field_c / d mu` to row `r` of `out`
    /// (`rows * mu.len()`).
    fn add_vjp_belief(
        &self,
        mu: &[f64],
        sense: &[f64],
        weights: &[f64],
        rows: usize,
        out: &mut [f64],
    ) -> Result<()>;
    /// Adds `sum_c weights[c] d field_c / d s` to `out` (`sense.len()`).
    fn add_vjp_sense(
        &self,
        mu: &[f64],
        sense: &[f64],
        weights: &[f64],
        out: &mut [f64],
    ) -> Result<()>;
    /// True when the field reads the belief.
    fn depends_on_belief(&self) -> bool;
    /// True when the field reads the sense.
    fn depends_on_sense(&self) -> bool;
}

/// A constant value on every cell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UniformField(pub f64);

impl PrecisionField for UniformField {
    fn add_values(&self, _mu: &[f64], _sense: &[f64], out: &mut [f64]) -> Result<()> {
        out.iter_mut().for_each(|v| *v += self.0);
        Ok(())
    }
    fn add_vjp_belief(
        &self,
        _: &[f64],
        _: &[f64],
        _: &[f64],
        _: usize,
        _: &mut [f64],
    ) -> Result<()> {
        Ok(())
    }
    fn add_vjp_sense(&self, _: &[f64], _: &[f64], _: &[f64], _: &mut [f64]) -> Result<()> {
        Ok(())
    }
    fn depends_on_belief(&self) -> bool {
        false
    }
    fn depends_on_sense(&self) -> bool {
        false
    }
}

/// Which derivative of the foveal field with respect to its centre the
/// model follows (MODEL.md sections 4 and 6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum CentreDerivative {
    /// `d rho / d c = 2 A (x - c) / (b^2 (1 - d^2/b^2))`: exact. With it the
    /// error term pushes the focus away from large errors.
    Analytic,
    /// `-(1 / A^2)` times the analytic derivative (the reference code): the
    /// error term pulls the focus toward large errors, as the paper describes.
    Reference,
}

impl CentreDerivative {
    /// The rule of a convention.
    pub fn for_convention(convention: Convention) -> Self {
        match convention {
            Convention::Exact => Self::Analytic,
            Convention::Reference => Self::Reference,
        }
    }
    #[inline]
    fn factor(self, amplitude: f64) -> f64 {
        match self {
            Self::Analytic => 1.0,
            Self::Reference => -1.0 / (amplitude * amplitude),
        }
    }
}

/// Which belief entries hold the covert focus.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct FocusIndices {
    /// Amplitude `A`.
    pub amplitude: usize,
    /// Centre `u_f` (normalized, right).
    pub u: usize,
    /// Centre `v_f` (normalized, down).
    pub v: usize,
}

/// The foveal precision `rho(x; A, (u_f, v_f))` read from the focus belief.
#[derive(Debug, Clone)]
pub struct FovealField {
    grid: PixelGrid,
    rbf: LogRbf,
    focus: FocusIndices,
    centre_derivative: CentreDerivative,
}

impl FovealField {
    /// A foveal field on `grid` reading the focus at `focus`.
    pub fn new(
        grid: PixelGrid,
        rbf: LogRbf,
        focus: FocusIndices,
        centre_derivative: CentreDerivative,
    ) -> Self {
        Self {
            grid,
            rbf,
            focus,
            centre_derivative,
        }
    }

    /// The grid.
    pub fn grid(&self) -> &PixelGrid {
        &self.grid
    }

    fn read(&self, mu: &[f64]) -> Result<(f64, f64, f64)> {
        let max = self.focus.amplitude.max(self.focus.u).max(self.focus.v);
        if max >= mu.len() {
            return Err(PrecisionError::DimensionMismatch {
                what: "belief read by the foveal precision".into(),
                expected: max + 1,
                found: mu.len(),
            });
        }
        let (a, u, v) = (mu[self.focus.amplitude], mu[self.focus.u], mu[self.focus.v]);
        for (index, name, value) in [
            (self.focus.amplitude, "focus amplitude", a),
            (self.focus.u, "focus u", u),
            (self.focus.v, "focus v", v),
        ] {
            if !value.is_finite() {
                return Err(PrecisionError::InvalidBelief {
                    index,
                    name,
                    value,
                    reason: "must be finite",
                });
            }
        }
        if self.centre_derivative == CentreDerivative::Reference && a.abs() < 1e-6 {
            return Err(PrecisionError::InvalidBelief {
                index: self.focus.amplitude,
                name: "focus amplitude",
                value: a,
                reason: "the reference centre derivative divides by A^2; keep A away from 0",
            });
        }
        Ok((a, u, v))
    }
}

impl PrecisionField for FovealField {
    fn add_values(&self, mu: &[f64], _sense: &[f64], out: &mut [f64]) -> Result<()> {
        let (a, u, v) = self.read(mu)?;
        for (c, o) in out.iter_mut().enumerate() {
            let (x, y) = self.grid.coords(c);
            *o += self.rbf.value(a, x - u, y - v);
        }
        Ok(())
    }
    fn add_vjp_belief(
        &self,
        mu: &[f64],
        _sense: &[f64],
        weights: &[f64],
        rows: usize,
        out: &mut [f64],
    ) -> Result<()> {
        let (a, u, v) = self.read(mu)?;
        let (cells, dim) = (self.grid.cells(), mu.len());
        let k = self.centre_derivative.factor(a);
        for r in 0..rows {
            let w = &weights[r * cells..(r + 1) * cells];
            let (mut ga, mut gu, mut gv) = (0.0, 0.0, 0.0);
            for (c, wc) in w.iter().enumerate() {
                if *wc == 0.0 {
                    continue;
                }
                let (x, y) = self.grid.coords(c);
                let p = self.rbf.eval(a, x - u, y - v);
                ga += wc * p.d_amplitude;
                gu += wc * p.d_centre_u;
                gv += wc * p.d_centre_v;
            }
            out[r * dim + self.focus.amplitude] += ga;
            out[r * dim + self.focus.u] += k * gu;
            out[r * dim + self.focus.v] += k * gv;
        }
        Ok(())
    }
    fn add_vjp_sense(&self, _: &[f64], _: &[f64], _: &[f64], _: &mut [f64]) -> Result<()> {
        Ok(())
    }
    fn depends_on_belief(&self) -> bool {
        true
    }
    fn depends_on_sense(&self) -> bool {
        false
    }
}

/// The salience precision `rho(x; amplitude, r(s))` centred on the salient
/// feature found by a locator; absent (zero) when the locator finds nothing.
#[derive(Debug)]
pub struct SalienceField<L> {
    grid: PixelGrid,
    rbf: LogRbf,
    amplitude: f64,
    locator: L,
    /// Values for the last centre (a fixed centre, or a red centroid that
    /// moves only when the image changes, is evaluated once).
    cache: std::sync::Mutex<Option<([f64; 2], Vec<f64>)>>,
}

impl<L: Clone> Clone for SalienceField<L> {
    fn clone(&self) -> Self {
        Self {
            grid: self.grid.clone(),
            rbf: self.rbf,
            amplitude: self.amplitude,
            locator: self.locator.clone(),
            cache: std::sync::Mutex::new(None),
        }
    }
}

impl<L: SalienceLocator> SalienceField<L> {
    /// A salience field of the given amplitude (paper: 1).
    pub fn new(grid: PixelGrid, rbf: LogRbf, amplitude: f64, locator: L) -> Self {
        Self {
            grid,
            rbf,
            amplitude,
            locator,
            cache: std::sync::Mutex::new(None),
        }
    }

    /// The locator.
    pub fn locator(&self) -> &L {
        &self.locator
    }

    /// `sum_c weights[r * cells + c] d rho_c / d r` for each row, where `r` is
    /// the salience centre, with the given centre-derivative rule (the
    /// reference bottom-up action reads this "attention vector" of the
    /// salience centre). `None` when nothing salient is in the sense.
    pub fn centre_vjp(
        &self,
        sense: &[f64],
        weights: &[f64],
        rows: usize,
        rule: CentreDerivative,
    ) -> Option<Vec<[f64; 2]>> {
        let centre = self.locator.locate(sense)?;
        let cells = self.grid.cells();
        let k = rule.factor(self.amplitude);
        Some(
            (0..rows)
                .map(|r| {
                    let mut g = [0.0; 2];
                    for c in 0..cells {
                        let wc = weights[r * cells + c];
                        if wc == 0.0 {
                            continue;
                        }
                        let (x, y) = self.grid.coords(c);
                        let p = self.rbf.eval(self.amplitude, x - centre[0], y - centre[1]);
                        g[0] += wc * p.d_centre_u;
                        g[1] += wc * p.d_centre_v;
                    }
                    [k * g[0], k * g[1]]
                })
                .collect(),
        )
    }
}

impl<L: SalienceLocator> PrecisionField for SalienceField<L> {
    fn add_values(&self, _mu: &[f64], sense: &[f64], out: &mut [f64]) -> Result<()> {
        let Some(centre) = self.locator.locate(sense) else {
            return Ok(());
        };
        let mut cache = self.cache.lock().ok();
        if let Some(Some((c, values))) = cache.as_deref() {
            if *c == centre && values.len() == out.len() {
                out.iter_mut().zip(values).for_each(|(o, v)| *o += v);
                return Ok(());
            }
        }
        let values: Vec<f64> = (0..out.len())
            .map(|c| {
                let (x, y) = self.grid.coords(c);
                self.rbf.value(self.amplitude, x - centre[0], y - centre[1])
            })
            .collect();
        out.iter_mut().zip(&values).for_each(|(o, v)| *o += v);
        if let Some(slot) = cache.as_deref_mut() {
            *slot = Some((centre, values));
        }
        Ok(())
    }
    fn add_vjp_belief(
        &self,
        _: &[f64],
        _: &[f64],
        _: &[f64],
        _: usize,
        _: &mut [f64],
    ) -> Result<()> {
        Ok(())
    }
    fn add_vjp_sense(
        &self,
        _mu: &[f64],
        sense: &[f64],
        weights: &[f64],
        out: &mut [f64],
    ) -> Result<()> {
        if !self.locator.depends_on_sense() {
            return Ok(());
        }
        if let Some(g) = self.centre_vjp(sense, weights, 1, CentreDerivative::Analytic) {
            self.locator.locate_vjp(sense, g[0], out);
        }
        Ok(())
    }
    fn depends_on_belief(&self) -> bool {
        false
    }
    fn depends_on_sense(&self) -> bool {
        self.locator.depends_on_sense()
    }
}
