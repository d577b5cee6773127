//! A copy derived from a weight, made on first use: the layers' transposed
//! weights and the weights' panels ([`crate::kernels::panels`]) are kept in it.
//! It knows nothing of what the copy holds.

use std::sync::OnceLock;

/// A copy derived from a layer's weight, made on first use and dropped
/// (by [`LazyCopy::reset`]) whenever the weight may change. Equal to any
/// other: layers compare by their weights alone.
#[derive(Clone, Default)]
pub(crate) struct LazyCopy<T>(OnceLock<Vec<T>>);

impl<T> LazyCopy<T> {
    /// The copy, made by `make` on the first call.
    pub(crate) fn get_or_make(&self, make: impl FnOnce() -> Vec<T>) -> &[T] {
        self.0.get_or_init(make)
    }

    /// Forgets the copy.
    pub(crate) fn reset(&mut self) {
        self.0 = OnceLock::new();
    }
}

impl<T> PartialEq for LazyCopy<T> {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

impl<T> std::fmt::Debug for LazyCopy<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let state = if self.0.get().is_some() {
            "made"
        } else {
            "not made"
        };
        write!(f, "LazyCopy({state})")
    }
}
