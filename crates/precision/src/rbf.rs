//! The log radial basis function of the paper's eq. (little_pi).

use serde::{Deserialize, Serialize};

/// `rho(x; A, c) = A (ln(max(1 - |x - c|^2 / b^2, floor)) + c0)`.
///
/// The paper's `b = 2.6`, `c0 = 1` make `rho` span about 0..1 over the image
/// for a centred focus; it is negative where `|x - c| > b sqrt(1 - e^-c0)`
/// (2.07) and the logarithm is undefined where `|x - c| >= b`, which a focus
/// near a corner reaches for the opposite corner (distance up to 2.83).
/// The log argument is therefore floored at [`LogRbf::log_floor`]
/// (default [`LOG_ARGUMENT_FLOOR`]); on the floor `rho = A (ln floor + c0)`
/// and its centre derivative is 0, so value and derivative stay finite.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LogRbf {
    /// Width `b` (paper: 2.6).
    pub width: f64,
    /// Offset `c0` (paper: 1).
    pub offset: f64,
    /// Floor of the log argument `1 - d^2 / b^2`.
    pub log_floor: f64,
}

/// Default floor of the log argument: `ln(0.01) + 1 = -3.6`, so a floored
/// `rho` is finite, and the centre derivative `2 A (x - c) / (b^2 arg)` is at
/// most about 100 A / b^2 there.
pub const LOG_ARGUMENT_FLOOR: f64 = 1e-2;

impl Default for LogRbf {
    fn default() -> Self {
        Self {
            width: 2.6,
            offset: 1.0,
            log_floor: LOG_ARGUMENT_FLOOR,
        }
    }
}

/// Value and derivatives of `rho` at one point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RbfPoint {
    /// `rho`.
    pub value: f64,
    /// `d rho / d A`.
    pub d_amplitude: f64,
    /// `d rho / d c_u` (analytic).
    pub d_centre_u: f64,
    /// `d rho / d c_v` (analytic).
    pub d_centre_v: f64,
}

impl LogRbf {
    /// `rho` and its analytic derivatives at offset `(x - c_u, y - c_v)`.
    #[inline]
    pub fn eval(&self, amplitude: f64, dx: f64, dy: f64) -> RbfPoint {
        let b2 = self.width * self.width;
        let arg = 1.0 - (dx * dx + dy * dy) / b2;
        if arg > self.log_floor {
            let d_amplitude = arg.ln() + self.offset;
            let k = 2.0 * amplitude / (b2 * arg);
            RbfPoint {
                value: amplitude * d_amplitude,
                d_amplitude,
                d_centre_u: k * dx,
                d_centre_v: k * dy,
            }
        } else {
            let d_amplitude = self.log_floor.ln() + self.offset;
            RbfPoint {
                value: amplitude * d_amplitude,
                d_amplitude,
                d_centre_u: 0.0,
                d_centre_v: 0.0,
            }
        }
    }

    /// Value only.
    #[inline]
    pub fn value(&self, amplitude: f64, dx: f64, dy: f64) -> f64 {
        let arg = 1.0 - (dx * dx + dy * dy) / (self.width * self.width);
        amplitude * (arg.max(self.log_floor).ln() + self.offset)
    }
}
