//! The floating-point types the layers are generic over.
//!
//! The network runs in `f32`; `f64` exists so that finite-difference tests
//! of the analytic gradients are not drowned by rounding noise.

use faer::traits::RealField;

/// A real scalar the layers can compute in: `f32` (production) or `f64` (tests).
pub trait Scalar:
    RealField + Copy + Default + Send + Sync + std::fmt::Debug + std::ops::Neg<Output = Self> + 'static
{
    /// 0.
    const ZERO: Self;
    /// 1.
    const ONE: Self;
    /// Conversion from `f64` (rounding for `f32`).
    fn from_f64(x: f64) -> Self;
    /// Conversion from `f32` (exact).
    fn from_f32(x: f32) -> Self;
    /// Conversion to `f64` (exact).
    fn to_f64(self) -> f64;
    /// Conversion to `f32` (rounding for `f64`).
    fn to_f32(self) -> f32;
    /// Square root.
    fn sqrt_s(self) -> Self;
    /// Exponential.
    fn exp_s(self) -> Self;
    /// Larger of two values.
    fn max_s(self, other: Self) -> Self;
    /// Runs `f` on a thread-local scratch buffer of at least `len` values
    /// (grown on demand, kept for later calls: no allocation once warm).
    fn with_scratch<R>(len: usize, f: impl FnOnce(&mut [Self]) -> R) -> R;
    /// A second thread-local scratch, for the GEMM wrapper, which may run
    /// inside a loop that holds the first (the fused norm + 1x1 blocks).
    fn with_gemm_scratch<R>(len: usize, f: impl FnOnce(&mut [Self]) -> R) -> R;
    /// The slice as `f32`, when `Self` is `f32` (for the `f32`-only
    /// kernels of `direct`; `None` otherwise).
    fn as_f32(s: &[Self]) -> Option<&[f32]> {
        let _ = s;
        None
    }
    /// [`Scalar::as_f32`] for a mutable slice.
    fn as_f32_mut(s: &mut [Self]) -> Option<&mut [f32]> {
        let _ = s;
        None
    }
    /// [`Scalar::as_f32`] for a growable buffer.
    fn as_f32_vec(v: &mut Vec<Self>) -> Option<&mut Vec<f32>> {
        let _ = v;
        None
    }
}

macro_rules! impl_scalar {
    ($t:ty, $tls:ident, $gemm_tls:ident $(, $views:item)*) => {
        thread_local! {
            static $tls: std::cell::RefCell<Vec<$t>> = const { std::cell::RefCell::new(Vec::new()) };
            static $gemm_tls: std::cell::RefCell<Vec<$t>> = const { std::cell::RefCell::new(Vec::new()) };
        }
        impl Scalar for $t {
            const ZERO: Self = 0.0;
            const ONE: Self = 1.0;
            #[inline(always)]
            fn from_f64(x: f64) -> Self {
                x as $t
            }
            #[inline(always)]
            fn from_f32(x: f32) -> Self {
                x as $t
            }
            #[inline(always)]
            fn to_f64(self) -> f64 {
                self as f64
            }
            #[inline(always)]
            fn to_f32(self) -> f32 {
                self as f32
            }
            #[inline(always)]
            fn sqrt_s(self) -> Self {
                self.sqrt()
            }
            #[inline(always)]
            fn exp_s(self) -> Self {
                self.exp()
            }
            #[inline(always)]
            fn max_s(self, other: Self) -> Self {
                if self > other {
                    self
                } else {
                    other
                }
            }
            fn with_scratch<R>(len: usize, f: impl FnOnce(&mut [Self]) -> R) -> R {
                scratch_from(&$tls, len, f)
            }
            fn with_gemm_scratch<R>(len: usize, f: impl FnOnce(&mut [Self]) -> R) -> R {
                scratch_from(&$gemm_tls, len, f)
            }
            $($views)*
        }
    };
}

/// Runs `f` on at least `len` values of a thread-local buffer.
fn scratch_from<T: Copy + Default + 'static, R>(
    key: &'static std::thread::LocalKey<std::cell::RefCell<Vec<T>>>,
    len: usize,
    f: impl FnOnce(&mut [T]) -> R,
) -> R {
    key.with(|cell| match cell.try_borrow_mut() {
        Ok(mut v) => {
            if v.len() < len {
                v.resize(len, T::default());
            }
            f(&mut v[..len])
        }
        // re-entrant use (not expected): fall back to a fresh buffer
        Err(_) => f(&mut vec![T::default(); len]),
    })
}
impl_scalar!(
    f32,
    SCRATCH_F32,
    GEMM_SCRATCH_F32,
    #[inline(always)]
    fn as_f32(s: &[f32]) -> Option<&[f32]> {
        Some(s)
    },
    #[inline(always)]
    fn as_f32_mut(s: &mut [f32]) -> Option<&mut [f32]> {
        Some(s)
    },
    #[inline(always)]
    fn as_f32_vec(v: &mut Vec<f32>) -> Option<&mut Vec<f32>> {
        Some(v)
    }
);
impl_scalar!(f64, SCRATCH_F64, GEMM_SCRATCH_F64);
