//! The log radial basis function of the paper's eq. (little_pi).

use serde::{Deserialize, Serialize};

/// Natural logarithm of a positive, normal `x` (the RBF's log argument lies
/// in `(log_floor, 1]`): fdlibm's `e_log.c` algorithm (`x = 2^k m`,
/// `m` in `[sqrt(2)/2, sqrt(2))`, `ln(m) = f - f^2/2 + s (f^2/2 + R(s^2))`),
/// error below 1 ulp, without branches so that loops over cells vectorize
/// (and no libm call: the same bits on every platform and thread).
/// Zero, negative, subnormal and non-finite `x` give meaningless values.
#[inline(always)]
#[allow(clippy::excessive_precision)] // fdlibm's constants, as published
pub fn ln(x: f64) -> f64 {
    const LG1: f64 = 6.666666666666735130e-01;
    const LG2: f64 = 3.999999999940941908e-01;
    const LG3: f64 = 2.857142874366239149e-01;
    const LG4: f64 = 2.222219843214978396e-01;
    const LG5: f64 = 1.818357216161805012e-01;
    const LG6: f64 = 1.531383769920937332e-01;
    const LG7: f64 = 1.479819860511658591e-01;
    const LN2_HI: f64 = 6.93147180369123816490e-01;
    const LN2_LO: f64 = 1.90821492927058770002e-10;
    let bits = x.to_bits();
    let hx = (bits >> 32) & 0x000f_ffff;
    // 0x100000 when the mantissa is above sqrt(2): then halve it, k + 1.
    let i = (hx + 0x95f64) & 0x10_0000;
    let m = f64::from_bits((bits & 0x000f_ffff_ffff_ffff) | ((0x3ff0_0000 ^ i) << 32));
    let kb = ((bits >> 52) & 0x7ff) + (i >> 20); // biased exponent
                                                 // Exact int -> float without a 64-bit conversion instruction.
    let dk = f64::from_bits(0x4330_0000_0000_0000 | kb) - (4_503_599_627_370_496.0 + 1023.0);
    let f = m - 1.0;
    let s = f / (2.0 + f);
    let z = s * s;
    let w = z * z;
    let t1 = w * (LG2 + w * (LG4 + w * LG6));
    let t2 = z * (LG1 + w * (LG3 + w * (LG5 + w * LG7)));
    let r = t2 + t1;
    let hfsq = 0.5 * f * f;
    dk * LN2_HI - ((hfsq - (s * (hfsq + r) + dk * LN2_LO)) - f)
}

/// `rho(x; A, c) = A (ln(max(1 - |x - c|^2 / b^2, floor)) + c0)`.
///
/// The paper's `b = 2.6`, `c0 = 1` make `rho` span about 0..1 over the image
/// for a centred focus; it is negative where `|x - c| > b sqrt(1 - e^-c0)`
/// (2.07) and the logarithm is undefined where `|x - c| >= b`, which a focus
/// near a corner reaches for the opposite corner (distance up to 2.83).
/// The logarithm is [`ln`] (fdlibm's algorithm, < 1 ulp).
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
            let d_amplitude = ln(arg) + self.offset;
            let k = 2.0 * amplitude / (b2 * arg);
            RbfPoint {
                value: amplitude * d_amplitude,
                d_amplitude,
                d_centre_u: k * dx,
                d_centre_v: k * dy,
            }
        } else {
            let d_amplitude = ln(self.log_floor) + self.offset;
            RbfPoint {
                value: amplitude * d_amplitude,
                d_amplitude,
                d_centre_u: 0.0,
                d_centre_v: 0.0,
            }
        }
    }

    /// `(d rho / d c_u, d rho / d c_v)` alone (no logarithm): exactly the
    /// centre derivatives of [`eval`](Self::eval).
    #[inline]
    pub fn centre_grad(&self, amplitude: f64, dx: f64, dy: f64) -> (f64, f64) {
        let b2 = self.width * self.width;
        let arg = 1.0 - (dx * dx + dy * dy) / b2;
        if arg > self.log_floor {
            let k = 2.0 * amplitude / (b2 * arg);
            (k * dx, k * dy)
        } else {
            (0.0, 0.0)
        }
    }

    /// Value only.
    #[inline]
    pub fn value(&self, amplitude: f64, dx: f64, dy: f64) -> f64 {
        let arg = 1.0 - (dx * dx + dy * dy) / (self.width * self.width);
        amplitude * (ln(arg.max(self.log_floor)) + self.offset)
    }
}
