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
    /// Values per cell the field keeps between
    /// [`add_values_kept`](Self::add_values_kept) and
    /// [`add_vjp_belief_kept`](Self::add_vjp_belief_kept) (default 0).
    fn kept_per_cell(&self) -> usize {
        0
    }
    /// [`add_values`](Self::add_values), also writing into `kept`
    /// (`kept_per_cell * cells`) what the belief VJP at the same point needs;
    /// `indices` is reusable working memory (the calling task's).
    fn add_values_kept(
        &self,
        mu: &[f64],
        sense: &[f64],
        out: &mut [f64],
        kept: &mut [f64],
        indices: &mut Vec<usize>,
    ) -> Result<()> {
        let _ = (kept, indices);
        self.add_values(mu, sense, out)
    }
    /// [`add_vjp_belief`](Self::add_vjp_belief) at the point of the last
    /// [`add_values_kept`](Self::add_values_kept) that filled `kept` (same
    /// values exactly).
    fn add_vjp_belief_kept(
        &self,
        mu: &[f64],
        sense: &[f64],
        weights: &[f64],
        rows: usize,
        out: &mut [f64],
        kept: &[f64],
    ) -> Result<()> {
        let _ = kept;
        self.add_vjp_belief(mu, sense, weights, rows, out)
    }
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
    /// `d rho / d A` and `2 A / (b^2 arg)` (0 on the log floor) per cell.
    fn kept_per_cell(&self) -> usize {
        2
    }
    fn add_values_kept(
        &self,
        mu: &[f64],
        _sense: &[f64],
        out: &mut [f64],
        kept: &mut [f64],
        _indices: &mut Vec<usize>,
    ) -> Result<()> {
        let (a, u, v) = self.read(mu)?;
        let cells = self.grid.cells();
        if out.len() != cells || kept.len() != 2 * cells {
            return Err(PrecisionError::DimensionMismatch {
                what: "foveal field output / kept values".into(),
                expected: cells,
                found: out.len().min(kept.len() / 2),
            });
        }
        let rbf = &self.rbf;
        let b2 = rbf.width * rbf.width;
        let floored = crate::rbf::ln(rbf.log_floor) + rbf.offset;
        let (d_amp, k) = kept.split_at_mut(cells);
        let w = self.grid.width();
        for (row, &y) in self.grid.ys().iter().enumerate() {
            let dy = y - v;
            let range = row * w..(row + 1) * w;
            let (o, da, kk) = (
                &mut out[range.clone()],
                &mut d_amp[range.clone()],
                &mut k[range],
            );
            for (((o, da), kk), &x) in o.iter_mut().zip(da).zip(kk).zip(self.grid.xs()) {
                let dx = x - u;
                // As LogRbf::eval / LogRbf::value, one logarithm per cell
                // (branch-free: on the floor ln(max(arg, floor)) is ln(floor)).
                let arg = 1.0 - (dx * dx + dy * dy) / b2;
                let live = arg > rbf.log_floor;
                let d = crate::rbf::ln(arg.max(rbf.log_floor)) + rbf.offset;
                let d = if live { d } else { floored };
                let kc = if live { 2.0 * a / (b2 * arg) } else { 0.0 };
                *o += a * d;
                *da = d;
                *kk = kc;
            }
        }
        Ok(())
    }
    fn add_vjp_belief_kept(
        &self,
        mu: &[f64],
        _sense: &[f64],
        weights: &[f64],
        rows: usize,
        out: &mut [f64],
        kept: &[f64],
    ) -> Result<()> {
        let (a, u, v) = self.read(mu)?;
        let (cells, dim) = (self.grid.cells(), mu.len());
        let (d_amp, k) = kept.split_at(cells);
        let kf = self.centre_derivative.factor(a);
        let w = self.grid.width();
        let (xs, ys) = (self.grid.xs(), self.grid.ys());
        // Each row's sums run over the cells in order (as the plain path);
        // zero weights add exact zeros, so no test is needed.
        let mut r = 0;
        while r < rows {
            let pair = r + 1 < rows;
            let w0 = &weights[r * cells..(r + 1) * cells];
            let w1 = if pair {
                &weights[(r + 1) * cells..(r + 2) * cells]
            } else {
                w0
            };
            let mut g = [0.0f64; 6];
            for (row, &y) in ys.iter().enumerate() {
                let dy = y - v;
                let at = row * w..(row + 1) * w;
                let (da, kk) = (&d_amp[at.clone()], &k[at.clone()]);
                let (a0, a1) = (&w0[at.clone()], &w1[at]);
                for col in 0..w {
                    let dx = xs[col] - u;
                    let (gu, gv) = (kk[col] * dx, kk[col] * dy);
                    g[0] += a0[col] * da[col];
                    g[1] += a0[col] * gu;
                    g[2] += a0[col] * gv;
                    g[3] += a1[col] * da[col];
                    g[4] += a1[col] * gu;
                    g[5] += a1[col] * gv;
                }
            }
            for (q, gq) in [&g[..3], &g[3..]]
                .into_iter()
                .enumerate()
                .take(1 + pair as usize)
            {
                let o = &mut out[(r + q) * dim..(r + q + 1) * dim];
                o[self.focus.amplitude] += gq[0];
                o[self.focus.u] += kf * gq[1];
                o[self.focus.v] += kf * gq[2];
            }
            r += 2;
        }
        Ok(())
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
    /// Values at the centre of a locator that does not read the sense (a
    /// fixed centre is evaluated once).
    fixed: std::sync::OnceLock<Option<([f64; 2], Vec<f64>)>>,
}

impl<L: Clone> Clone for SalienceField<L> {
    fn clone(&self) -> Self {
        Self {
            grid: self.grid.clone(),
            rbf: self.rbf,
            amplitude: self.amplitude,
            locator: self.locator.clone(),
            fixed: std::sync::OnceLock::new(),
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
            fixed: std::sync::OnceLock::new(),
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
        let mut out = vec![[0.0; 2]; rows];
        self.centre_vjp_at(centre, weights, rule, &mut out);
        Some(out)
    }

    /// [`centre_vjp`](Self::centre_vjp) at a known centre, for
    /// `out.len()` rows, without allocating.
    pub fn centre_vjp_at(
        &self,
        centre: [f64; 2],
        weights: &[f64],
        rule: CentreDerivative,
        out: &mut [[f64; 2]],
    ) {
        let cells = self.grid.cells();
        let k = rule.factor(self.amplitude);
        out.iter_mut().for_each(|g| *g = [0.0; 2]);
        for c in 0..cells {
            if out
                .iter()
                .enumerate()
                .all(|(r, _)| weights[r * cells + c] == 0.0)
            {
                continue;
            }
            let (x, y) = self.grid.coords(c);
            let (du, dv) = self
                .rbf
                .centre_grad(self.amplitude, x - centre[0], y - centre[1]);
            for (r, g) in out.iter_mut().enumerate() {
                let wc = weights[r * cells + c];
                if wc == 0.0 {
                    continue;
                }
                g[0] += wc * du;
                g[1] += wc * dv;
            }
        }
        out.iter_mut().for_each(|g| *g = [k * g[0], k * g[1]]);
    }

    /// Adds the field's values for a located centre (nothing without one).
    fn add_values_at(&self, centre: Option<[f64; 2]>, out: &mut [f64]) {
        let Some(centre) = centre else {
            return;
        };
        if !self.locator.depends_on_sense() {
            let fixed = self.fixed.get_or_init(|| {
                let cells = self.grid.cells();
                Some((centre, self.values_at(centre, cells).collect()))
            });
            if let Some((c, values)) = fixed {
                if *c == centre && values.len() == out.len() {
                    out.iter_mut().zip(values).for_each(|(o, v)| *o += v);
                    return;
                }
            }
        }
        if out.len() != self.grid.cells() {
            let n = out.len();
            out.iter_mut()
                .zip(self.values_at(centre, n))
                .for_each(|(o, v)| *o += v);
            return;
        }
        // Row by row, as LogRbf::value (the same bits), so that it vectorizes.
        let rbf = &self.rbf;
        let b2 = rbf.width * rbf.width;
        let w = self.grid.width();
        for (o, &y) in out.chunks_exact_mut(w).zip(self.grid.ys()) {
            let dy = y - centre[1];
            for (o, &x) in o.iter_mut().zip(self.grid.xs()) {
                let dx = x - centre[0];
                let arg = 1.0 - (dx * dx + dy * dy) / b2;
                *o += self.amplitude * (crate::rbf::ln(arg.max(rbf.log_floor)) + rbf.offset);
            }
        }
    }

    fn values_at(&self, centre: [f64; 2], cells: usize) -> impl Iterator<Item = f64> + '_ {
        (0..cells).map(move |c| {
            let (x, y) = self.grid.coords(c);
            self.rbf.value(self.amplitude, x - centre[0], y - centre[1])
        })
    }
}

impl<L: SalienceLocator> PrecisionField for SalienceField<L> {
    fn add_values(&self, _mu: &[f64], sense: &[f64], out: &mut [f64]) -> Result<()> {
        self.add_values_at(self.locator.locate(sense), out);
        Ok(())
    }
    fn add_values_kept(
        &self,
        _mu: &[f64],
        sense: &[f64],
        out: &mut [f64],
        _kept: &mut [f64],
        indices: &mut Vec<usize>,
    ) -> Result<()> {
        self.add_values_at(self.locator.locate_with(sense, indices), out);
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
