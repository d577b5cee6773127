//! The fully connected layer.

use super::{accumulate_bias_grad, add_bias, WeightCopies};
use crate::error::check_len;
use crate::gemm::{gemm, Op};
use crate::{Result, Scalar};
use faer::Par;

/// Fully connected layer `y = W x + b`, `W: [out, in]` (PyTorch layout).
/// Batched input is `[in][N]` (feature-major), output `[out][N]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Linear<T> {
    /// Input features.
    pub n_in: usize,
    /// Output features.
    pub n_out: usize,
    /// `[out][in]` row-major (see [`Linear::weight`]).
    weight: Vec<T>,
    /// `[out]`.
    pub bias: Vec<T>,
    copies: WeightCopies<T>,
}

impl<T: Scalar> Linear<T> {
    /// A zero-initialised layer.
    pub fn new(n_in: usize, n_out: usize) -> Self {
        Linear {
            n_in,
            n_out,
            weight: vec![T::ZERO; n_in * n_out],
            bias: vec![T::ZERO; n_out],
            copies: WeightCopies::default(),
        }
    }

    /// `y[out][N] = W x[in][N] + b`.
    pub fn forward(&self, x: &[T], n: usize, y: &mut [T], par: Par) -> Result<()> {
        check_len("linear input", self.n_in * n, x.len())?;
        check_len("linear output", self.n_out * n, y.len())?;
        gemm(
            y,
            n,
            self.n_out,
            n,
            self.n_in,
            self.copies.lhs(&self.weight, self.n_in),
            Op::n(x, n),
            false,
            par,
        );
        add_bias(y, &self.bias, n);
        Ok(())
    }

    /// `dx = W^T dy`.
    pub fn backward_input(&self, dy: &[T], n: usize, dx: &mut [T], par: Par) -> Result<()> {
        check_len("linear output grad", self.n_out * n, dy.len())?;
        check_len("linear input grad", self.n_in * n, dx.len())?;
        gemm(
            dx,
            n,
            self.n_in,
            n,
            self.n_out,
            self.copies.lhs_t(&self.weight, self.n_in, n),
            Op::n(dy, n),
            false,
            par,
        );
        Ok(())
    }

    /// `grad.weight += dy x^T`, `grad.bias += sum_n dy`.
    pub fn backward_params(
        &self,
        x: &[T],
        dy: &[T],
        n: usize,
        grad: &mut Linear<T>,
        par: Par,
    ) -> Result<()> {
        check_len("linear input", self.n_in * n, x.len())?;
        check_len("linear output grad", self.n_out * n, dy.len())?;
        check_len("linear weight grad", self.weight.len(), grad.weight.len())?;
        check_len("linear bias grad", self.bias.len(), grad.bias.len())?;
        gemm(
            grad.weight_mut(),
            self.n_in,
            self.n_out,
            self.n_in,
            n,
            Op::n(dy, n),
            Op::t(x, n),
            true,
            par,
        );
        accumulate_bias_grad(&mut grad.bias, dy, n, par);
        Ok(())
    }
}

weight_accessors!(Linear, "[out][in]");
