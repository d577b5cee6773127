//! How the agent's decoder is built from a trained network: the network
//! alone, or with the calibration picture of `docs/training.md` below the
//! detection threshold (`aif_agent::CalibrationSpec`).

use crate::error::{ExperimentError, Result};
use aif_agent::{CalibrationSpec, LatentDecoder};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// The `[decoder]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DecoderConfig {
    /// Below presence `LOW` the agent's visual prediction is the analytic
    /// picture of `SIGMA:PGAIN:MID:GAIN:OFFSET[+...]@LOW:HIGH`, above `HIGH`
    /// the network's, blended in between (default
    /// [`CalibrationSpec::FITTED`], fitted to the reference's detection
    /// profile); `"none"`: the network alone.
    #[serde(serialize_with = "write_spec", deserialize_with = "read_spec")]
    pub calibration: Option<CalibrationSpec>,
}

impl Default for DecoderConfig {
    fn default() -> Self {
        Self {
            calibration: Some(CalibrationSpec::fitted()),
        }
    }
}

fn write_spec<S: Serializer>(
    spec: &Option<CalibrationSpec>,
    s: S,
) -> std::result::Result<S::Ok, S::Error> {
    match spec {
        Some(spec) => s.collect_str(spec),
        None => s.serialize_str("none"),
    }
}

fn read_spec<'de, D: Deserializer<'de>>(
    d: D,
) -> std::result::Result<Option<CalibrationSpec>, D::Error> {
    let text = String::deserialize(d)?;
    match text.trim() {
        "none" => Ok(None),
        t => t.parse().map(Some).map_err(serde::de::Error::custom),
    }
}

impl DecoderConfig {
    /// The network alone.
    pub fn network_only() -> Self {
        Self { calibration: None }
    }

    /// The agent's decoder over the trained `network` (e.g. an
    /// `aif_agent::NeuralDecoder`).
    pub fn build<D: LatentDecoder + 'static>(&self, network: D) -> Result<Box<dyn LatentDecoder>> {
        Ok(match &self.calibration {
            None => Box::new(network),
            Some(spec) => Box::new(spec.splice(network).map_err(|e| ExperimentError::Invalid {
                key: "decoder.calibration".into(),
                reason: e.to_string(),
            })?),
        })
    }

    /// One line for the report.
    pub fn describe(&self) -> String {
        match &self.calibration {
            None => "the trained network alone".into(),
            Some(spec) => format!(
                "the trained network above presence {}, the calibration picture `{spec}` below {} (docs/training.md)",
                spec.splice_high, spec.splice_low
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_reads_a_spec_or_none_and_refuses_bad_ones() {
        #[derive(Deserialize, Serialize)]
        struct T {
            decoder: DecoderConfig,
        }
        let t: T = toml::from_str("[decoder]\ncalibration = \"none\"").unwrap();
        assert_eq!(t.decoder, DecoderConfig::network_only());
        let t: T = toml::from_str("[decoder]\ncalibration = \"0.3:4:0.5:0.1:-0.9@0.1:1\"").unwrap();
        let spec = t.decoder.calibration.clone().unwrap();
        assert_eq!(spec.blobs[0].sigma, 0.3);
        let back: T = toml::from_str(&toml::to_string(&t).unwrap()).unwrap();
        assert_eq!(back.decoder, t.decoder);
        let empty: T = toml::from_str("[decoder]").unwrap();
        assert_eq!(empty.decoder, DecoderConfig::default());
        for bad in ["0.3:4:0.5:0.1@0.1:1", "0.3:4:0.5:0.1:-0.9@1:0.1", "yes"] {
            let r = toml::from_str::<T>(&format!("[decoder]\ncalibration = \"{bad}\""));
            assert!(r.is_err(), "{bad}");
        }
        assert!(toml::from_str::<T>("[decoder]\nother = 1").is_err());
    }

    #[test]
    fn the_default_splices_the_fitted_picture_onto_the_network() {
        let d = DecoderConfig::default();
        assert_eq!(d.calibration, Some(CalibrationSpec::fitted()));
        assert!(d.describe().contains(CalibrationSpec::FITTED));
        assert!(DecoderConfig::network_only().describe().contains("alone"));
    }

    #[test]
    fn build_splices_only_when_asked() {
        use aif_agent::SoftSphereDecoder;
        // below the splice the default draws at rest the background tinted
        // uniformly by the drag's colour, whose mean over the colours is the
        // background's; the network alone draws its own picture
        let z = [0.3f32, 0.1, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let mut out = vec![0.0f32; 3072];
        let mut d = DecoderConfig::default()
            .build(SoftSphereDecoder::new(0.2, 1.0))
            .unwrap();
        d.decode(&z, 1, &mut out).unwrap();
        for channel in out.chunks_exact(1024) {
            assert!(channel.iter().all(|&v| v == channel[0]));
        }
        let colour_mean = (out[0] + out[1024] + out[2048]) / 3.0;
        assert!((colour_mean - 0.8).abs() < 1e-6, "{colour_mean}");
        assert!(out[1024] > 0.8, "the tint is drawn at rest");
        let mut d = DecoderConfig::network_only()
            .build(SoftSphereDecoder::new(0.2, 1.0))
            .unwrap();
        d.decode(&z, 1, &mut out).unwrap();
        assert!(out.iter().any(|&v| v != 0.8));
    }
}
