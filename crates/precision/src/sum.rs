//! Floored, scaled sums of precision fields: the [`Precision`] the
//! filtering layer sees.

use crate::error::{check_len, PrecisionError, Result};
use crate::fields::PrecisionField;
use aif_filtering::{ComponentResult, Precision, Scratch};

/// Default floor of a precision: 1% of the foveal precision at the focus
/// centre for `A = 1`. Cells whose summed field is below it get exactly this
/// value and zero derivative, so no focus position or amplitude gives a
/// non-positive precision or a NaN.
pub const PRECISION_FLOOR: f64 = 1e-2;

/// `pi_c = max(scale * sum_k field_k(c), floor)`.
///
/// With a foveal field and a salience field and `scale = pi_vis / 2 = 1`
/// this is the paper's visual precision (MODEL.md section 4).
pub struct FlooredSum {
    cells: usize,
    scale: f64,
    floor: f64,
    fields: Vec<Box<dyn PrecisionField>>,
}

impl std::fmt::Debug for FlooredSum {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FlooredSum")
            .field("cells", &self.cells)
            .field("scale", &self.scale)
            .field("floor", &self.floor)
            .field("fields", &self.fields.len())
            .finish()
    }
}

impl FlooredSum {
    /// An empty sum over `cells` cells.
    pub fn new(cells: usize, scale: f64, floor: f64) -> Result<Self> {
        if !(scale.is_finite() && scale > 0.0) {
            return Err(PrecisionError::InvalidParameter {
                name: "scale".into(),
                reason: format!("must be finite and > 0, got {scale}"),
            });
        }
        if !(floor.is_finite() && floor > 0.0) {
            return Err(PrecisionError::InvalidParameter {
                name: "floor".into(),
                reason: format!("must be finite and > 0, got {floor}"),
            });
        }
        Ok(Self {
            cells,
            scale,
            floor,
            fields: Vec::new(),
        })
    }

    /// A uniform precision `value` on `cells` cells (the cue and
    /// proprioceptive channels: 0.5).
    pub fn uniform(cells: usize, value: f64) -> Result<Self> {
        if !(value.is_finite() && value > 0.0) {
            return Err(PrecisionError::InvalidParameter {
                name: "uniform precision".into(),
                reason: format!("must be finite and > 0, got {value}"),
            });
        }
        let mut sum = Self::new(cells, 1.0, value.min(PRECISION_FLOOR))?;
        sum.push(Box::new(crate::fields::UniformField(value)));
        Ok(sum)
    }

    /// Adds a field.
    pub fn with(mut self, field: Box<dyn PrecisionField>) -> Self {
        self.push(field);
        self
    }

    /// Adds a field.
    pub fn push(&mut self, field: Box<dyn PrecisionField>) {
        self.fields.push(field);
    }

    /// The floor.
    pub fn floor(&self) -> f64 {
        self.floor
    }

    /// The scale.
    pub fn scale(&self) -> f64 {
        self.scale
    }

    /// The fields.
    pub fn fields(&self) -> &[Box<dyn PrecisionField>] {
        &self.fields
    }

    /// Unfloored `scale * sum` into `out`.
    fn raw(&self, mu: &[f64], sense: &[f64], out: &mut [f64]) -> Result<()> {
        check_len("precision output", self.cells, out.len())?;
        out.iter_mut().for_each(|v| *v = 0.0);
        for f in &self.fields {
            f.add_values(mu, sense, out)?;
        }
        out.iter_mut().for_each(|v| *v *= self.scale);
        Ok(())
    }

    /// Length of the fields' kept values.
    fn kept_len(&self) -> usize {
        self.fields.iter().map(|f| f.kept_per_cell()).sum::<usize>() * self.cells
    }

    /// Grows the scratch to hold the raw sum, the kept values and `rows`
    /// gated weight rows (never shrinks it: no allocation after warm-up).
    fn size_scratch(&self, scratch: &mut Scratch, rows: usize) {
        let need = self.cells * (1 + rows) + self.kept_len();
        if scratch.values.len() < need {
            scratch.values.resize(need, 0.0);
        }
    }

    /// `w d pi / d raw-sum` for a cell whose scaled raw sum (or precision:
    /// `pi = max(raw, floor)` is above the floor exactly where `raw` is) is
    /// `level`: the scale off the floor, 0 on it.
    #[inline]
    fn gated(&self, level: f64, w: f64) -> f64 {
        if level > self.floor {
            self.scale * w
        } else {
            0.0
        }
    }

    /// `weights` times `d pi / d raw-sum` into `gated`, from the raw sum.
    fn gate_into(&self, raw: &[f64], weights: &[f64], gated: &mut [f64]) {
        for (g, w) in gated
            .chunks_exact_mut(self.cells)
            .zip(weights.chunks_exact(self.cells))
        {
            for ((g, w), r) in g.iter_mut().zip(w).zip(raw) {
                *g = self.gated(*r, *w);
            }
        }
    }

    /// [`gate`](Self::gate) in place and without recomputing the sum, from
    /// the precision `pi` (`cells`) this sum gave: every row of `weights`
    /// (`rows * cells`) is multiplied by `d pi / d raw-sum`. No allocation.
    pub fn gate_by_precision(&self, pi: &[f64], weights: &mut [f64]) -> Result<()> {
        check_len("precision", self.cells, pi.len())?;
        if !weights.len().is_multiple_of(self.cells.max(1)) {
            return Err(PrecisionError::DimensionMismatch {
                what: "precision weights (rows x cells)".into(),
                expected: self.cells,
                found: weights.len(),
            });
        }
        for row in weights.chunks_exact_mut(self.cells) {
            for (w, p) in row.iter_mut().zip(pi) {
                *w = self.gated(*p, *w);
            }
        }
        Ok(())
    }

    /// The weights (`rows * cells`) multiplied by `d pi / d raw-sum` (the
    /// scale off the floor, 0 on it), ready for a field's own VJPs.
    pub fn gate(
        &self,
        mu: &[f64],
        sense: &[f64],
        weights: &[f64],
        rows: usize,
    ) -> Result<Vec<f64>> {
        check_len("precision weights", rows * self.cells, weights.len())?;
        let mut raw = vec![0.0; self.cells];
        self.raw(mu, sense, &mut raw)?;
        let mut gated = vec![0.0; rows * self.cells];
        self.gate_into(&raw, weights, &mut gated);
        Ok(gated)
    }

    /// Evaluates the precision (same as the trait method, with this crate's error).
    pub fn evaluate(&self, mu: &[f64], sense: &[f64], out: &mut [f64]) -> Result<()> {
        self.raw(mu, sense, out)?;
        out.iter_mut().for_each(|v| {
            // NaN never reaches here (fields are finite for finite beliefs),
            // but `max` would also map it to the floor.
            *v = v.max(self.floor);
        });
        Ok(())
    }
}

impl Precision for FlooredSum {
    fn cells(&self) -> usize {
        self.cells
    }
    fn precision(&self, mu: &[f64], sense: &[f64], out: &mut [f64]) -> ComponentResult {
        Ok(self.evaluate(mu, sense, out)?)
    }
    fn precision_keep(
        &self,
        mu: &[f64],
        sense: &[f64],
        out: &mut [f64],
        scratch: &mut Scratch,
    ) -> ComponentResult {
        check_len("precision output", self.cells, out.len())?;
        self.size_scratch(scratch, 0);
        let (raw, rest) = scratch.values.split_at_mut(self.cells);
        raw.iter_mut().for_each(|v| *v = 0.0);
        let mut kept = &mut rest[..self.kept_len()];
        for f in &self.fields {
            let (mine, others) = kept.split_at_mut(f.kept_per_cell() * self.cells);
            f.add_values_kept(mu, sense, raw, mine, &mut scratch.indices)?;
            kept = others;
        }
        for (o, r) in out.iter_mut().zip(raw.iter_mut()) {
            *r *= self.scale;
            *o = r.max(self.floor);
        }
        Ok(())
    }
    fn precision_vjp_belief_kept(
        &self,
        mu: &[f64],
        sense: &[f64],
        weights: &[f64],
        rows: usize,
        out: &mut [f64],
        scratch: &mut Scratch,
    ) -> ComponentResult {
        check_len("belief VJP output", rows * mu.len(), out.len())?;
        check_len("precision weights", rows * self.cells, weights.len())?;
        out.iter_mut().for_each(|v| *v = 0.0);
        if !self.depends_on_belief() {
            return Ok(());
        }
        self.size_scratch(scratch, rows);
        let kept_len = self.kept_len();
        let (raw, rest) = scratch.values.split_at_mut(self.cells);
        let (mut kept, gated) = rest.split_at_mut(kept_len);
        let gated = &mut gated[..rows * self.cells];
        self.gate_into(raw, weights, gated);
        for f in &self.fields {
            let (mine, others) = kept.split_at_mut(f.kept_per_cell() * self.cells);
            if f.depends_on_belief() {
                f.add_vjp_belief_kept(mu, sense, gated, rows, out, mine)?;
            }
            kept = others;
        }
        Ok(())
    }
    fn precision_vjp_belief(
        &self,
        mu: &[f64],
        sense: &[f64],
        weights: &[f64],
        rows: usize,
        out: &mut [f64],
    ) -> ComponentResult {
        check_len("belief VJP output", rows * mu.len(), out.len())?;
        out.iter_mut().for_each(|v| *v = 0.0);
        if !self.depends_on_belief() {
            return Ok(());
        }
        let gated = self.gate(mu, sense, weights, rows)?;
        for f in &self.fields {
            if f.depends_on_belief() {
                f.add_vjp_belief(mu, sense, &gated, rows, out)?;
            }
        }
        Ok(())
    }
    fn precision_vjp_sense(
        &self,
        mu: &[f64],
        sense: &[f64],
        weights: &[f64],
        out: &mut [f64],
    ) -> ComponentResult {
        check_len("sense VJP output", sense.len(), out.len())?;
        out.iter_mut().for_each(|v| *v = 0.0);
        if !self.depends_on_sense() {
            return Ok(());
        }
        let gated = self.gate(mu, sense, weights, 1)?;
        for f in &self.fields {
            if f.depends_on_sense() {
                f.add_vjp_sense(mu, sense, &gated, out)?;
            }
        }
        Ok(())
    }
    fn depends_on_belief(&self) -> bool {
        self.fields.iter().any(|f| f.depends_on_belief())
    }
    fn depends_on_sense(&self) -> bool {
        self.fields.iter().any(|f| f.depends_on_sense())
    }
}
