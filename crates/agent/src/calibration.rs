//! The calibration teacher of `docs/training.md`: an analytic picture at low
//! presence, whose presence derivative at the belief's rest sets the
//! detection-by-eccentricity profile, spliced onto a trained decoder's
//! picture at high presence, where the agent tracks a visible sphere.
//!
//! [`RestExcessDecoder`] draws the background plus a sum of faint
//! Gaussian blobs at the believed position, each blending toward its own
//! colour (the sphere's red, or one a red target does not explain) by a
//! strength that grows from 0 at the resting presence `z2 = -1`
//! ([`PresenceLaw`]); so at rest the picture is exactly the background
//! whatever the believed position, unless a blob has a strength at rest (a
//! fixed one, [`PresenceLaw::Constant`], or a sinking tint's,
//! [`PresenceLaw::Power`]); a blob may also draw below rest only
//! ([`PresenceLaw::BelowRest`], [`PresenceLaw::Sunk`]). [`PresenceSplice`]
//! blends two decoders along `z2`.
//! [`CalibrationSpec`] names a teacher in one string (the `--teacher`
//! option of `distill-decoder` and the calibration examples).

use crate::networks::LatentDecoder;
use aif_filtering::ComponentError;
use std::fmt;
use std::str::FromStr;

/// Latents the calibration pictures read (`z0, z1` position, `z2` presence).
const LATENT: usize = 8;
/// Side of the square image.
const SIZE: usize = 32;
/// The belief's resting presence (the whole-belief clip's lower bound).
pub const REST_PRESENCE: f64 = -1.0;
/// The scene's background grey, the same in the three channels.
const GREY: f64 = 0.8;

/// Normalized coordinate of pixel `i`'s centre along either axis, in `[-1, 1]`.
fn coord(i: usize) -> f64 {
    2.0 * (i as f64 + 0.5) / SIZE as f64 - 1.0
}

/// How a blob's strength grows with the belief's presence `z2` above the
/// rest `z2 = -1`; zero at rest but for [`PresenceLaw::Constant`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PresenceLaw {
    /// `p(z2) - p(REST_PRESENCE)`, `p(z2) = sigmoid(presence_gain (gain z2 + offset - presence_mid))`:
    /// a slope at rest, so the blob answers a target at once.
    Sigmoid {
        /// Slope of the presence sigmoid.
        presence_gain: f64,
        /// Where the sigmoid is half way, in its own presence units.
        presence_mid: f64,
        /// Gain of the belief's presence onto the sigmoid's axis.
        gain: f64,
        /// Offset of the belief's presence onto the sigmoid's axis.
        offset: f64,
    },
    /// `coefficient d^exponent / (1 + (d / half)^exponent)` at `d = z2 -
    /// REST_PRESENCE` above rest, 0 below (a Hill curve that saturates at
    /// `coefficient half^exponent`; a pure power law for an infinite
    /// `half`): with an exponent above 1 no slope at rest, so the blob leaves
    /// the response to a target at rest alone and pulls a presence above
    /// rest back down in an empty scene.
    Power {
        /// Strength one presence unit above rest (before saturation).
        coefficient: f64,
        /// Exponent (at least 1).
        exponent: f64,
        /// Distance above rest where the curve is half way to saturation
        /// (positive; infinite: no saturation).
        half: f64,
        /// Strength at rest `c` (0: none). With `c > 0` the strength is
        /// `sqrt(h^2 + c^2)` above rest, `h` the Hill curve, and
        /// `c exp((z2 - REST) / sink_scale)` below it: the empty scene's
        /// pull on the presence above rest (`s ds/dz2`) is the Hill curve's
        /// alone, and below rest it pushes the presence down, fading as it
        /// sinks (a presence that sinks without the whole-belief clip).
        rest_tint: f64,
        /// Presence scale of the fade below rest (positive).
        sink_scale: f64,
    },
    /// A fixed strength whatever the presence: no presence derivative, so
    /// the blob leaves detection alone, but a faint, wide one gives the
    /// position belief a weak pull toward a target far from it even at
    /// rest, where every presence-dependent blob is blank.
    Constant {
        /// The strength (in (0, 1]).
        strength: f64,
    },
    /// `slope (z2 - REST_PRESENCE)` below rest, 0 at rest and above: the
    /// picture's presence axis continued below the range the whole-belief
    /// clip allows, with a fixed slope. Its strength there is negative (the
    /// blob draws less of its colour than the background), so the empty
    /// scene pushes the presence back up toward rest, and a target of its
    /// colour does too, whatever the target's distance when the blob is a
    /// uniform tint. Where the clip holds the presence at rest it draws
    /// nothing and has no slope.
    BelowRest {
        /// Strength per presence unit below rest (positive).
        slope: f64,
    },
    /// A fixed strength below rest, none at rest and above: like
    /// [`PresenceLaw::Constant`] a pull on the position belief toward a
    /// target of its colour without a presence derivative, but only while
    /// the presence has sunk below the range the whole-belief clip allows.
    /// The picture steps where the presence crosses rest.
    Sunk {
        /// The strength below rest (in (0, 1]).
        strength: f64,
    },
}

impl PresenceLaw {
    /// Strength and its derivative in `z2`.
    pub fn strength(&self, z2: f64) -> (f64, f64) {
        match *self {
            PresenceLaw::Sigmoid {
                presence_gain,
                presence_mid,
                gain,
                offset,
            } => {
                let sigmoid = |z: f64| {
                    1.0 / (1.0 + (-(presence_gain * (gain * z + offset - presence_mid))).exp())
                };
                let p = sigmoid(z2);
                (
                    p - sigmoid(REST_PRESENCE),
                    gain * presence_gain * p * (1.0 - p),
                )
            }
            PresenceLaw::Power {
                coefficient,
                exponent,
                half,
                rest_tint,
                sink_scale,
            } => {
                let d = z2 - REST_PRESENCE;
                let (h, dh) = if d <= 0.0 {
                    (0.0, 0.0)
                } else {
                    let u = 1.0 + (d / half).powf(exponent);
                    (
                        coefficient * d.powf(exponent) / u,
                        coefficient * exponent * d.powf(exponent - 1.0) / (u * u),
                    )
                };
                if rest_tint == 0.0 {
                    (h, dh)
                } else if d < 0.0 {
                    // at rest itself the upper branch: no pull where the
                    // whole-belief clip holds the presence
                    let t = rest_tint * (d / sink_scale).exp();
                    (t, t / sink_scale)
                } else {
                    let t = h.hypot(rest_tint);
                    (t, h * dh / t)
                }
            }
            PresenceLaw::Constant { strength } => (strength, 0.0),
            PresenceLaw::BelowRest { slope } => {
                let d = z2 - REST_PRESENCE;
                // at rest itself the upper branch, as for the sinking tint
                if d < 0.0 {
                    (slope * d, slope)
                } else {
                    (0.0, 0.0)
                }
            }
            PresenceLaw::Sunk { strength } => {
                if z2 < REST_PRESENCE {
                    (strength, 0.0)
                } else {
                    (0.0, 0.0)
                }
            }
        }
    }
}

/// The sphere's colour, toward which a blob blends by default.
const RED: [f64; 3] = [1.0, 0.0, 0.0];

/// One blob of a [`RestExcessDecoder`]: width `sigma` (normalized image
/// units, 0.2 = 3.2 px; infinite: a uniform tint), a strength that follows
/// `law`, and the colour the background blends toward under it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExcessBlob {
    /// Blob width in normalized units.
    pub sigma: f64,
    /// Strength against presence.
    pub law: PresenceLaw,
    /// RGB in [0, 1]: red (1, 0, 0), the sphere's, for a blob a target matches;
    /// another colour for one that a red target does not explain.
    pub colour: [f64; 3],
}

impl ExcessBlob {
    /// A blob with a sigmoid strength ([`PresenceLaw::Sigmoid`]).
    pub fn sigmoid(
        sigma: f64,
        presence_gain: f64,
        presence_mid: f64,
        gain: f64,
        offset: f64,
    ) -> Self {
        Self {
            sigma,
            law: PresenceLaw::Sigmoid {
                presence_gain,
                presence_mid,
                gain,
                offset,
            },
            colour: RED,
        }
    }

    /// A blob with a fixed strength ([`PresenceLaw::Constant`]).
    pub fn constant(sigma: f64, strength: f64) -> Self {
        Self {
            sigma,
            law: PresenceLaw::Constant { strength },
            colour: RED,
        }
    }

    /// A blob with a power-law strength ([`PresenceLaw::Power`]).
    pub fn power(sigma: f64, coefficient: f64, exponent: f64, half: f64) -> Self {
        Self::sinking_power(sigma, coefficient, exponent, half, 0.0, 1.0)
    }

    /// A blob that draws only below rest ([`PresenceLaw::BelowRest`]).
    pub fn below_rest(sigma: f64, slope: f64) -> Self {
        Self {
            sigma,
            law: PresenceLaw::BelowRest { slope },
            colour: RED,
        }
    }

    /// A blob of fixed strength below rest only ([`PresenceLaw::Sunk`]).
    pub fn sunk(sigma: f64, strength: f64) -> Self {
        Self {
            sigma,
            law: PresenceLaw::Sunk { strength },
            colour: RED,
        }
    }

    /// A power-law blob with a strength `rest_tint` at rest that fades
    /// below it over `sink_scale` ([`PresenceLaw::Power`]).
    pub fn sinking_power(
        sigma: f64,
        coefficient: f64,
        exponent: f64,
        half: f64,
        rest_tint: f64,
        sink_scale: f64,
    ) -> Self {
        Self {
            sigma,
            law: PresenceLaw::Power {
                coefficient,
                exponent,
                half,
                rest_tint,
                sink_scale,
            },
            colour: RED,
        }
    }

    /// The same blob blending toward `colour`.
    pub fn with_colour(self, colour: [f64; 3]) -> Self {
        Self { colour, ..self }
    }

    /// Checks every number; `Err` names what is wrong.
    fn validate(&self) -> Result<(), String> {
        // an infinite width is a uniform tint
        if self.sigma.is_nan() || self.sigma <= 0.0 {
            return Err(format!(
                "sigma {} must be positive (inf: a uniform tint)",
                self.sigma
            ));
        }
        if self.colour.iter().any(|c| !(0.0..=1.0).contains(c)) {
            return Err(format!(
                "colour {:?} must have its three channels in [0, 1]",
                self.colour
            ));
        }
        match self.law {
            PresenceLaw::Sigmoid {
                presence_gain,
                presence_mid,
                gain,
                offset,
            } => {
                let all = [presence_gain, presence_mid, gain, offset];
                if all.iter().any(|v| !v.is_finite()) || presence_gain <= 0.0 || gain <= 0.0 {
                    return Err(format!(
                        "presence gain {presence_gain} and gain {gain} must be finite and positive, mid {presence_mid} and offset {offset} finite"
                    ));
                }
            }
            PresenceLaw::Power {
                coefficient,
                exponent,
                half,
                rest_tint,
                sink_scale,
            } => {
                let finite = coefficient.is_finite() && exponent.is_finite();
                if !(finite && coefficient > 0.0 && exponent >= 1.0 && half > 0.0) {
                    return Err(format!(
                        "power law: coefficient {coefficient} must be finite and positive, exponent {exponent} finite and at least 1, half {half} positive (inf: no saturation)"
                    ));
                }
                if !((0.0..=1.0).contains(&rest_tint) && sink_scale.is_finite() && sink_scale > 0.0)
                {
                    return Err(format!(
                        "power law: the strength at rest {rest_tint} must be in [0, 1] and the sink scale {sink_scale} finite and positive"
                    ));
                }
            }
            PresenceLaw::Constant { strength } | PresenceLaw::Sunk { strength } => {
                if !(strength > 0.0 && strength <= 1.0) {
                    let which = match self.law {
                        PresenceLaw::Sunk { .. } => "strength below rest",
                        _ => "constant strength",
                    };
                    return Err(format!("{which} {strength} must be in (0, 1]"));
                }
            }
            PresenceLaw::BelowRest { slope } => {
                if !(slope.is_finite() && slope > 0.0) {
                    return Err(format!(
                        "below-rest slope {slope} must be finite and positive"
                    ));
                }
            }
        }
        Ok(())
    }
}

impl fmt::Display for ExcessBlob {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.law {
            PresenceLaw::Sigmoid {
                presence_gain,
                presence_mid,
                gain,
                offset,
            } => write!(
                f,
                "{}:{presence_gain}:{presence_mid}:{gain}:{offset}",
                self.sigma
            ),
            PresenceLaw::Power {
                coefficient,
                exponent,
                half,
                rest_tint,
                sink_scale,
            } => {
                write!(f, "{}:{coefficient}:{exponent}", self.sigma)?;
                if rest_tint > 0.0 {
                    write!(f, ":{half}:{rest_tint}:{sink_scale}")?;
                } else if half.is_finite() {
                    // an infinite half (no saturation) is the 3-number form
                    write!(f, ":{half}")?;
                }
                Ok(())
            }
            PresenceLaw::Constant { strength } => write!(f, "{}:{strength}", self.sigma),
            PresenceLaw::BelowRest { slope } => write!(f, "{}:{slope}:below", self.sigma),
            PresenceLaw::Sunk { strength } => write!(f, "{}:{strength}:sunk", self.sigma),
        }?;
        if self.colour != RED {
            let [r, g, b] = self.colour;
            write!(f, "~{r},{g},{b}")?;
        }
        Ok(())
    }
}

/// A teacher: blobs below the splice, a trained decoder above it.
#[derive(Clone, Debug, PartialEq)]
pub struct CalibrationSpec {
    /// The low-presence blobs (at least one).
    pub blobs: Vec<ExcessBlob>,
    /// `z2` where the trained decoder starts to blend in.
    pub splice_low: f64,
    /// `z2` from which the picture is the trained decoder's alone.
    pub splice_high: f64,
}

impl CalibrationSpec {
    /// The teacher fitted to the reference's detection profile
    /// (`docs/training.md`): below presence 0.1 a faint blob of 3.1 px and
    /// one of 0.8 px that set the detection profile; a steep one of 2.4 px
    /// (the sphere's size) that the empty scene contradicts above presence
    /// -0.5, so that the presence a visible cue raised falls back below the
    /// threshold; and a uniform green-magenta tint, growing with the cube of
    /// the presence above rest, that a red target does not explain, so that
    /// the empty scene draws the presence back toward rest through the CTOA
    /// (a presence drag). Below rest, where only the reach task's code state
    /// (no whole-belief clip) lets the presence go, the drag's tint keeps a
    /// strength of 0.06 at rest that fades over 3 presence units, so the
    /// empty scene sinks the presence, and a red tint of slope 0.005 lets
    /// any red target bring it back; the trained decoder from presence 1.
    pub const FITTED: &'static str =
        "0.195:4:0.5:0.16:-0.84+0.05:4:0.5:0.05:-0.95+0.15:8:0.5:1:0+inf:0.5:3:0.3:0.06:3~0.8,1,0.6+inf:0.005:below@0.1:1";

    /// [`CalibrationSpec::FITTED`], parsed.
    pub fn fitted() -> Self {
        // A constant known to parse (unit-tested), so no error can reach a user.
        Self::FITTED.parse().unwrap_or_else(|_| Self {
            blobs: Vec::new(),
            splice_low: 0.0,
            splice_high: 1.0,
        })
    }

    /// Checks every number (finite; widths, gains and the splice's order positive).
    pub fn validate(&self) -> Result<(), String> {
        if self.blobs.is_empty() {
            return Err("a calibration teacher needs at least one blob".into());
        }
        for (i, b) in self.blobs.iter().enumerate() {
            b.validate().map_err(|e| format!("blob {i}: {e}"))?;
        }
        if !(self.splice_low.is_finite() && self.splice_high.is_finite())
            || self.splice_high <= self.splice_low
        {
            return Err(format!(
                "splice [{}, {}]: must be finite with low < high",
                self.splice_low, self.splice_high
            ));
        }
        Ok(())
    }

    /// The low-presence picture alone.
    pub fn low_decoder(&self) -> RestExcessDecoder {
        RestExcessDecoder::new(self.blobs.clone())
    }

    /// The teacher: the blobs spliced onto `high`.
    pub fn splice<H: LatentDecoder>(
        &self,
        high: H,
    ) -> Result<PresenceSplice<RestExcessDecoder, H>, ComponentError> {
        self.validate()?;
        PresenceSplice::new(self.low_decoder(), high, self.splice_low, self.splice_high)
    }
}

impl FromStr for CalibrationSpec {
    type Err = String;
    /// `SIGMA:PGAIN:MID:GAIN:OFFSET[+SIGMA:...]@LOW:HIGH`, e.g.
    /// `0.23:4:0.5:0.11:-0.89@0.1:1`.
    fn from_str(s: &str) -> Result<Self, String> {
        let usage = "BLOB[+BLOB...]@LOW:HIGH, each BLOB SIGMA:PGAIN:MID:GAIN:OFFSET (sigmoid) or SIGMA:COEFFICIENT:EXPONENT[:HALF[:REST_TINT:SINK_SCALE]] (power law, saturating at HALF; with a strength REST_TINT at rest that fades below rest over SINK_SCALE) or SIGMA:STRENGTH (a fixed strength) or SIGMA:SLOPE:below (drawn only below rest, SLOPE per presence unit) or SIGMA:STRENGTH:sunk (a fixed strength below rest only), optionally followed by ~R,G,B (its colour; red when left out)";
        let (blobs, splice) = s
            .split_once('@')
            .ok_or_else(|| format!("calibration teacher {s:?}: expected {usage}"))?;
        let numbers = |t: &str| -> Result<Vec<f64>, String> {
            t.split(':')
                .map(|x| x.trim().parse::<f64>())
                .collect::<Result<_, _>>()
                .map_err(|e| format!("calibration teacher {s:?}: {t:?}: {e} (expected {usage})"))
        };
        let count = |t: &str, v: &[f64]| {
            format!(
                "calibration teacher {s:?}: {t:?} has {} numbers (expected {usage})",
                v.len()
            )
        };
        let blobs = blobs
            .split('+')
            .map(|b| {
                let (b, colour) = match b.split_once('~') {
                    None => (b, RED),
                    Some((b, c)) => {
                        let v: Vec<f64> = c
                            .split(',')
                            .map(|x| x.trim().parse::<f64>())
                            .collect::<Result<_, _>>()
                            .map_err(|e| format!("calibration teacher {s:?}: colour {c:?}: {e} (expected {usage})"))?;
                        match v[..] {
                            [r, g, b2] => (b, [r, g, b2]),
                            _ => return Err(format!("calibration teacher {s:?}: colour {c:?} needs three channels (expected {usage})")),
                        }
                    }
                };
                // the two-number laws drawn below rest only, named by a suffix
                let make_sunk: fn(f64, f64) -> ExcessBlob = ExcessBlob::sunk;
                for (suffix, make) in [(":sunk", make_sunk), (":below", ExcessBlob::below_rest)] {
                    if let Some(numbers_part) = b.strip_suffix(suffix) {
                        let v = numbers(numbers_part)?;
                        return match v[..] {
                            [sigma, number] => Ok(make(sigma, number).with_colour(colour)),
                            _ => Err(count(b, &v)),
                        };
                    }
                }
                let v = numbers(b)?;
                let blob = match v[..] {
                    [sigma, pgain, mid, gain, offset] => {
                        Ok(ExcessBlob::sigmoid(sigma, pgain, mid, gain, offset))
                    }
                    [sigma, strength] => Ok(ExcessBlob::constant(sigma, strength)),
                    [sigma, coefficient, exponent] => Ok(ExcessBlob::power(
                        sigma,
                        coefficient,
                        exponent,
                        f64::INFINITY,
                    )),
                    [sigma, coefficient, exponent, half] => {
                        Ok(ExcessBlob::power(sigma, coefficient, exponent, half))
                    }
                    [sigma, coefficient, exponent, half, rest_tint, sink_scale] => {
                        Ok(ExcessBlob::sinking_power(
                            sigma, coefficient, exponent, half, rest_tint, sink_scale,
                        ))
                    }
                    _ => Err(count(b, &v)),
                }?;
                Ok(blob.with_colour(colour))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let sp = numbers(splice)?;
        if sp.len() != 2 {
            return Err(count(splice, &sp));
        }
        let spec = CalibrationSpec {
            blobs,
            splice_low: sp[0],
            splice_high: sp[1],
        };
        spec.validate()
            .map_err(|e| format!("calibration teacher {s:?}: {e}"))?;
        Ok(spec)
    }
}

impl serde::Serialize for CalibrationSpec {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> serde::Deserialize<'de> for CalibrationSpec {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let text = String::deserialize(d)?;
        text.parse().map_err(serde::de::Error::custom)
    }
}

impl fmt::Display for CalibrationSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, b) in self.blobs.iter().enumerate() {
            let sep = if i == 0 { "" } else { "+" };
            write!(f, "{sep}{b}")?;
        }
        write!(f, "@{}:{}", self.splice_low, self.splice_high)
    }
}

/// The background grey plus blobs at `(z0, z1)` of strengths
/// [`ExcessBlob`]: `pixel = grey + sum_j k_j (colour_j - grey)`,
/// `k_j = s_j(z2) m_j(x)`, `m_j = exp(-|x - (z0, z1)|^2 / (2 sigma_j^2))` on
/// the 32 x 32 grid over `[-1, 1]^2`. `k_j = 0` at `z2 = -1` but for a
/// fixed strength or a sinking tint's strength at rest. Latents
/// `z3..z7` are ignored.
#[derive(Clone, Debug)]
pub struct RestExcessDecoder {
    blobs: Vec<ExcessBlob>,
    grey: f64,
    /// Per blob: its colour's excess over the grey, and `1 / sigma^2` (0 for
    /// a uniform tint).
    toward: Vec<[f64; 3]>,
    inv_sigma2: Vec<f64>,
    last_z: Vec<f32>,
    /// The last decode's `(s, ds/dz2)` per image and blob (image-major),
    /// which its VJP reuses.
    strengths: Vec<(f64, f64)>,
    /// The last decode's Gaussians per image and blob, separable:
    /// `m(row, col) = along_cols[i SIZE + col] along_rows[i SIZE + row]`
    /// for entry `i` of `strengths`.
    along_cols: Vec<f64>,
    along_rows: Vec<f64>,
}

impl RestExcessDecoder {
    /// The picture of `blobs` over the scene's grey.
    pub fn new(blobs: Vec<ExcessBlob>) -> Self {
        let grey = GREY;
        Self {
            toward: blobs.iter().map(|b| b.colour.map(|c| c - grey)).collect(),
            inv_sigma2: blobs.iter().map(|b| 1.0 / (b.sigma * b.sigma)).collect(),
            blobs,
            grey,
            last_z: Vec::new(),
            strengths: Vec::new(),
            along_cols: Vec::new(),
            along_rows: Vec::new(),
        }
    }

    /// Appends one latent's strengths and separable Gaussians: the
    /// Gaussian is the product of one along the columns and one along the
    /// rows, so each image takes 64 exponentials per blob, not 1024.
    fn prepare(&mut self, z: &[f32]) {
        let (z0, z1, z2) = (z[0] as f64, z[1] as f64, z[2] as f64);
        for (b, &inv) in self.blobs.iter().zip(&self.inv_sigma2) {
            self.strengths.push(b.law.strength(z2));
            // an infinite width gives exp(0) = 1: a uniform tint
            let gauss = |d: f64| (-0.5 * d * d * inv).exp();
            self.along_cols
                .extend((0..SIZE).map(|i| gauss(coord(i) - z0)));
            self.along_rows
                .extend((0..SIZE).map(|i| gauss(coord(i) - z1)));
        }
    }
}

impl LatentDecoder for RestExcessDecoder {
    fn latent_dim(&self) -> usize {
        LATENT
    }
    fn image_len(&self) -> usize {
        3 * SIZE * SIZE
    }
    fn decode(&mut self, z: &[f32], batch: usize, out: &mut [f32]) -> Result<(), ComponentError> {
        let n = SIZE * SIZE;
        if z.len() != batch * LATENT || out.len() != batch * 3 * n {
            return Err("rest-excess decoder: buffer sizes do not match the batch".into());
        }
        self.last_z.clear();
        self.last_z.extend_from_slice(z);
        self.strengths.clear();
        self.along_cols.clear();
        self.along_rows.clear();
        let (grey, nb) = (self.grey, self.blobs.len());
        for (b, (zb, o)) in z
            .chunks_exact(LATENT)
            .zip(out.chunks_exact_mut(3 * n))
            .enumerate()
        {
            self.prepare(zb);
            let first = b * nb;
            for row in 0..SIZE {
                for col in 0..SIZE {
                    let mut delta = [0.0f64; 3];
                    for (j, toward) in self.toward.iter().enumerate() {
                        let i = first + j;
                        let k = self.strengths[i].0
                            * self.along_cols[i * SIZE + col]
                            * self.along_rows[i * SIZE + row];
                        for (dc, t) in delta.iter_mut().zip(toward) {
                            *dc += k * t;
                        }
                    }
                    let c = row * SIZE + col;
                    for (ch, dc) in delta.iter().enumerate() {
                        o[ch * n + c] = (grey + dc) as f32;
                    }
                }
            }
        }
        Ok(())
    }
    fn decode_vjp(&mut self, upstream: &[f32], out_z: &mut [f32]) -> Result<(), ComponentError> {
        let n = SIZE * SIZE;
        let batch = self.last_z.len() / LATENT;
        if upstream.len() != batch * 3 * n || out_z.len() != batch * LATENT {
            return Err("rest-excess VJP: buffer sizes do not match the last decode".into());
        }
        let nb = self.blobs.len();
        for (b, (up, o)) in upstream
            .chunks_exact(3 * n)
            .zip(out_z.chunks_exact_mut(LATENT))
            .enumerate()
        {
            let (z0, z1) = (
                self.last_z[b * LATENT] as f64,
                self.last_z[b * LATENT + 1] as f64,
            );
            // g = sum over pixels and blobs of (d k_j / d(z0, z1, z2)) u . (colour_j - grey),
            // with k_j = s_j m_j and dm_j/dz0 = m_j (x - z0) / sigma_j^2
            let mut g = [0.0f64; 3];
            for row in 0..SIZE {
                let dy = coord(row) - z1;
                for col in 0..SIZE {
                    let dx = coord(col) - z0;
                    let c = row * SIZE + col;
                    let u = [up[c] as f64, up[n + c] as f64, up[2 * n + c] as f64];
                    for (j, (toward, &inv_s2)) in
                        self.toward.iter().zip(&self.inv_sigma2).enumerate()
                    {
                        let i = b * nb + j;
                        let (s, ds) = self.strengths[i];
                        let m = self.along_cols[i * SIZE + col] * self.along_rows[i * SIZE + row];
                        let along_colour: f64 = (0..3).map(|ch| u[ch] * toward[ch]).sum();
                        let w = m * along_colour;
                        g[0] += s * w * dx * inv_s2;
                        g[1] += s * w * dy * inv_s2;
                        g[2] += ds * w;
                    }
                }
            }
            o.fill(0.0);
            for (oj, gj) in o.iter_mut().zip(g) {
                *oj = gj as f32;
            }
        }
        Ok(())
    }
}

/// `scaled[b] = factor(w_b) upstream[b]` for each image `b` of `rows` values.
fn scale_rows(
    scaled: &mut Vec<f32>,
    upstream: &[f32],
    rows: usize,
    weights: &[(f64, f64)],
    factor: impl Fn(f64) -> f64,
) {
    scaled.resize(upstream.len(), 0.0);
    for ((s, u), &(w, _)) in scaled
        .chunks_exact_mut(rows)
        .zip(upstream.chunks_exact(rows))
        .zip(weights)
    {
        let f = factor(w);
        for (s, &u) in s.iter_mut().zip(u) {
            *s = (f * u as f64) as f32;
        }
    }
}

/// Two decoders blended along the presence latent:
/// `g(z) = (1 - w) low(z) + w high(z)`, `w = smoothstep((z2 - a) / (b - a))`
/// (`w = 0` below `a`, 1 above `b`, continuously differentiable).
pub struct PresenceSplice<L, H> {
    low: L,
    high: H,
    a: f64,
    b: f64,
    low_image: Vec<f32>,
    high_image: Vec<f32>,
    weights: Vec<(f64, f64)>,
    high_used: bool,
    scaled: Vec<f32>,
    grad: Vec<f32>,
}

impl<L: LatentDecoder, H: LatentDecoder> PresenceSplice<L, H> {
    /// Splices `low` (below `a`) onto `high` (above `b`); both must share
    /// their latent (at least 3) and image sizes.
    pub fn new(low: L, high: H, a: f64, b: f64) -> Result<Self, ComponentError> {
        if !(a.is_finite() && b.is_finite() && a < b) {
            return Err(format!("presence splice [{a}, {b}]: must be finite with a < b").into());
        }
        if low.latent_dim() < 3
            || low.latent_dim() != high.latent_dim()
            || low.image_len() != high.image_len()
        {
            return Err(format!(
                "presence splice: the decoders differ (latents {} / {}, image {} / {}; need equal, latents at least 3)",
                low.latent_dim(),
                high.latent_dim(),
                low.image_len(),
                high.image_len()
            )
            .into());
        }
        Ok(Self {
            low,
            high,
            a,
            b,
            low_image: Vec::new(),
            high_image: Vec::new(),
            weights: Vec::new(),
            high_used: false,
            scaled: Vec::new(),
            grad: Vec::new(),
        })
    }

    /// `(w, dw/dz2)` at presence `z2`.
    pub fn weight(&self, z2: f64) -> (f64, f64) {
        let t = ((z2 - self.a) / (self.b - self.a)).clamp(0.0, 1.0);
        (
            t * t * (3.0 - 2.0 * t),
            6.0 * t * (1.0 - t) / (self.b - self.a),
        )
    }
}

impl<L: LatentDecoder, H: LatentDecoder> LatentDecoder for PresenceSplice<L, H> {
    fn latent_dim(&self) -> usize {
        self.low.latent_dim()
    }
    fn image_len(&self) -> usize {
        self.low.image_len()
    }
    fn decode(&mut self, z: &[f32], batch: usize, out: &mut [f32]) -> Result<(), ComponentError> {
        let (dim, il) = (self.latent_dim(), self.image_len());
        if z.len() != batch * dim || out.len() != batch * il {
            return Err("presence splice: buffer sizes do not match the batch".into());
        }
        self.weights.clear();
        for zb in z.chunks_exact(dim) {
            let w = self.weight(zb[2] as f64);
            self.weights.push(w);
        }
        self.low_image.resize(out.len(), 0.0);
        self.low.decode(z, batch, &mut self.low_image)?;
        // below the splice the picture is the low decoder's alone, VJP included
        self.high_used = self.weights.iter().any(|&(w, dw)| w > 0.0 || dw != 0.0);
        if !self.high_used {
            out.copy_from_slice(&self.low_image);
            return Ok(());
        }
        self.high_image.resize(out.len(), 0.0);
        self.high.decode(z, batch, &mut self.high_image)?;
        for (((o, l), h), &(w, _)) in out
            .chunks_exact_mut(il)
            .zip(self.low_image.chunks_exact(il))
            .zip(self.high_image.chunks_exact(il))
            .zip(&self.weights)
        {
            for ((o, &l), &h) in o.iter_mut().zip(l).zip(h) {
                *o = (l as f64 + w * (h as f64 - l as f64)) as f32;
            }
        }
        Ok(())
    }
    fn decode_vjp(&mut self, upstream: &[f32], out_z: &mut [f32]) -> Result<(), ComponentError> {
        let (dim, il) = (self.latent_dim(), self.image_len());
        let batch = self.weights.len();
        if upstream.len() != batch * il || out_z.len() != batch * dim {
            return Err("presence splice VJP: buffer sizes do not match the last decode".into());
        }
        if !self.high_used {
            return self.low.decode_vjp(upstream, out_z);
        }
        // (1 - w) J_low^T u + w J_high^T u + e_2 w' <u, high - low>
        scale_rows(&mut self.scaled, upstream, il, &self.weights, |w| 1.0 - w);
        self.low.decode_vjp(&self.scaled, out_z)?;
        scale_rows(&mut self.scaled, upstream, il, &self.weights, |w| w);
        self.grad.resize(out_z.len(), 0.0);
        self.high.decode_vjp(&self.scaled, &mut self.grad)?;
        for (b, (o, g)) in out_z
            .chunks_exact_mut(dim)
            .zip(self.grad.chunks_exact(dim))
            .enumerate()
        {
            o.iter_mut().zip(g).for_each(|(o, g)| *o += g);
            let dw = self.weights[b].1;
            if dw != 0.0 {
                let r = b * il..(b + 1) * il;
                let dot: f64 = upstream[r.clone()]
                    .iter()
                    .zip(&self.high_image[r.clone()])
                    .zip(&self.low_image[r])
                    .map(|((&u, &h), &l)| u as f64 * (h as f64 - l as f64))
                    .sum();
                o[2] += (dw * dot) as f32;
            }
        }
        Ok(())
    }
}
