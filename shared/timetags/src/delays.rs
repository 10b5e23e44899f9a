//! The channel-delay calibration file (docs/model.md section 8): the fixed latency (cable,
//! electronics) of each detector channel of each link, in TOML.
//!
//! ```toml
//! # skyclock channel delays, ps: what each channel adds to every tag it makes.
//! [links.ny-0-3]
//! a_local_ps = 120.0    # A's detector of its own photons
//! a_remote_ps = 80.0    # A's detector of B's photons
//! b_local_ps = 35.0
//! b_remote_ps = 410.0
//! ```
//!
//! A channel left out has 0 ps. The emulator (`skyclock-source --delays`) adds these delays to
//! its tags, as real detectors do; the correlator (`skyclock-correlator --delays`) subtracts
//! the ones it knows. An uncalibrated delay biases delta by half the difference it makes
//! between the two directions: `((b_remote - a_local) - (a_remote - b_local)) / 2`.
//!
//! ```
//! let text = "[links.ny-0-3]\na_local_ps = 120.0\nb_remote_ps = 410.0\n";
//! let file = skyclock_timetags::delays::DelaysFile::parse(text).unwrap();
//! let d = file.link("ny-0-3").unwrap();
//! assert_eq!((d.a_local_ps, d.a_remote_ps, d.b_remote_ps), (120.0, 0.0, 410.0));
//! ```

use std::collections::BTreeMap;

/// The largest delay magnitude accepted, ps (1 ms): beyond it a value is a unit mistake.
pub const MAX_DELAY_PS: f64 = 1e9;

/// The delays of one link's four channels, ps.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinkDelays {
    /// Party A's local channel (its own photons), ps.
    pub a_local_ps: f64,
    /// Party A's remote channel (B's photons), ps.
    pub a_remote_ps: f64,
    /// Party B's local channel, ps.
    pub b_local_ps: f64,
    /// Party B's remote channel (A's photons), ps.
    pub b_remote_ps: f64,
}

impl LinkDelays {
    /// The bias of an uncorrected delta, ps: `((b_remote - a_local) - (a_remote - b_local)) / 2`.
    pub fn delta_bias_ps(&self) -> f64 {
        ((self.b_remote_ps - self.a_local_ps) - (self.a_remote_ps - self.b_local_ps)) / 2.0
    }
}

/// A calibration file: the delays of each link, by link id.
#[derive(Debug, Clone, Default, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DelaysFile {
    /// The links' delays, by link id.
    #[serde(default)]
    pub links: BTreeMap<String, LinkDelays>,
}

/// What is wrong with a calibration file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum DelaysError {
    /// Not TOML, or a field that is unknown or of the wrong type (the message names it).
    #[error("{0}")]
    Syntax(String),
    /// A delay that is not finite or beyond [`MAX_DELAY_PS`].
    #[error("links.{link}.{field} = {value}: a delay must be finite and within +-{max} ps", max = MAX_DELAY_PS)]
    OutOfRange {
        /// The link id.
        link: String,
        /// The field.
        field: &'static str,
        /// The value, ps.
        value: f64,
    },
    /// The file has no table for a link that needs one.
    #[error("no [links.{0}] table: give the link's four delays (0 for any that is not known)")]
    MissingLink(String),
}

impl DelaysFile {
    /// Parses and checks a calibration file's text.
    pub fn parse(text: &str) -> Result<DelaysFile, DelaysError> {
        let file: DelaysFile =
            toml::from_str(text).map_err(|e| DelaysError::Syntax(e.to_string()))?;
        for (link, d) in &file.links {
            for (field, value) in [
                ("a_local_ps", d.a_local_ps),
                ("a_remote_ps", d.a_remote_ps),
                ("b_local_ps", d.b_local_ps),
                ("b_remote_ps", d.b_remote_ps),
            ] {
                if !(value.is_finite() && value.abs() <= MAX_DELAY_PS) {
                    return Err(DelaysError::OutOfRange {
                        link: link.clone(),
                        field,
                        value,
                    });
                }
            }
        }
        Ok(file)
    }

    /// The delays of `link`; an error if the file has none for it.
    pub fn link(&self, link: &str) -> Result<LinkDelays, DelaysError> {
        self.links
            .get(link)
            .copied()
            .ok_or_else(|| DelaysError::MissingLink(link.to_owned()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bias_is_half_the_difference_between_the_directions() {
        let d = LinkDelays {
            a_local_ps: 100.0,
            a_remote_ps: 300.0,
            b_local_ps: 50.0,
            b_remote_ps: 700.0,
        };
        // T_AB gains 700 - 100 = 600, T_BA gains 300 - 50 = 250: delta gains 175.
        assert_eq!(d.delta_bias_ps(), 175.0);
    }

    #[test]
    fn errors_name_the_field() {
        let e = DelaysFile::parse("[links.x]\na_locall_ps = 1.0\n").unwrap_err();
        assert!(e.to_string().contains("a_locall_ps"), "{e}");
        let e = DelaysFile::parse("[links.x]\nb_remote_ps = 2e9\n").unwrap_err();
        assert_eq!(
            e,
            DelaysError::OutOfRange {
                link: "x".into(),
                field: "b_remote_ps",
                value: 2e9
            }
        );
        let e = DelaysFile::parse("[links.x]\nb_remote_ps = \"1\"\n").unwrap_err();
        assert!(e.to_string().contains("b_remote_ps"), "{e}");
        let f = DelaysFile::parse("").unwrap();
        assert_eq!(f.link("y"), Err(DelaysError::MissingLink("y".into())));
    }
}
