//! Names of the supported environments, as Gymnasium spells them ("Hopper-v5"), so that
//! experiment configs and command lines use the ids every paper and dataset uses.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::error::EnvError;

/// The robot, independent of the Gymnasium version; D4RL normalisation depends only on this.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum EnvFamily {
    /// Planar cheetah, 6 actuators, never terminates.
    HalfCheetah,
    /// Planar one-legged hopper, 3 actuators, terminates when it falls.
    Hopper,
    /// Planar biped, 6 actuators, terminates when it falls.
    Walker2d,
}

impl EnvFamily {
    /// Every family, in a fixed order (for listings and sweeps).
    pub const ALL: [EnvFamily; 3] = [
        EnvFamily::HalfCheetah,
        EnvFamily::Hopper,
        EnvFamily::Walker2d,
    ];

    /// Gymnasium's spelling ("HalfCheetah").
    pub fn name(self) -> &'static str {
        match self {
            EnvFamily::HalfCheetah => "HalfCheetah",
            EnvFamily::Hopper => "Hopper",
            EnvFamily::Walker2d => "Walker2d",
        }
    }
}

impl fmt::Display for EnvFamily {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for EnvFamily {
    type Err = EnvError;

    /// Accepts Gymnasium's spelling and D4RL's lower-case one ("halfcheetah"), in any case.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        EnvFamily::ALL
            .into_iter()
            .find(|f| f.name().eq_ignore_ascii_case(s))
            .ok_or_else(|| EnvError::UnknownEnvFamily {
                given: s.to_string(),
                allowed: EnvFamily::ALL.map(EnvFamily::name).join(", "),
            })
    }
}

impl TryFrom<String> for EnvFamily {
    type Error = EnvError;
    fn try_from(s: String) -> Result<Self, Self::Error> {
        s.parse()
    }
}

impl From<EnvFamily> for String {
    fn from(f: EnvFamily) -> String {
        f.name().to_string()
    }
}

/// Gymnasium's environment revision. v5 is the default of the project; v4 is kept because
/// older datasets and results were produced with it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum EnvVersion {
    /// Gymnasium `-v4`: healthy reward also paid on the terminating step; Walker2d uses
    /// `walker2d.xml`.
    V4,
    /// Gymnasium `-v5`.
    V5,
}

impl EnvVersion {
    /// The suffix number ("v5" -> 5).
    pub fn number(self) -> u32 {
        match self {
            EnvVersion::V4 => 4,
            EnvVersion::V5 => 5,
        }
    }
}

/// One environment: a family at a version, written "Family-vN".
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct EnvId {
    /// The robot.
    pub family: EnvFamily,
    /// The Gymnasium revision.
    pub version: EnvVersion,
}

impl EnvId {
    /// Every supported id, v5 first.
    pub const ALL: [EnvId; 6] = [
        EnvId::new(EnvFamily::HalfCheetah, EnvVersion::V5),
        EnvId::new(EnvFamily::Hopper, EnvVersion::V5),
        EnvId::new(EnvFamily::Walker2d, EnvVersion::V5),
        EnvId::new(EnvFamily::HalfCheetah, EnvVersion::V4),
        EnvId::new(EnvFamily::Hopper, EnvVersion::V4),
        EnvId::new(EnvFamily::Walker2d, EnvVersion::V4),
    ];

    /// Pairs a family with a version.
    pub const fn new(family: EnvFamily, version: EnvVersion) -> Self {
        EnvId { family, version }
    }

    /// Observation length, known without loading the model (for sizing models and datasets).
    pub fn observation_dim(self) -> usize {
        let t = crate::spec::task_spec(self);
        t.nq - 1 + t.nv
    }

    /// Action length, known without loading the model.
    pub fn action_dim(self) -> usize {
        crate::spec::task_spec(self).action_dim
    }

    fn allowed() -> String {
        EnvId::ALL.map(|id| id.to_string()).join(", ")
    }
}

impl fmt::Display for EnvId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}-v{}", self.family, self.version.number())
    }
}

impl FromStr for EnvId {
    type Err = EnvError;

    /// Parses Gymnasium's exact spelling ("Walker2d-v5"); anything else is refused with the list
    /// of allowed ids, so a typo in a config fails at load time, not mid-sweep.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        EnvId::ALL
            .into_iter()
            .find(|id| id.to_string() == s)
            .ok_or_else(|| EnvError::UnknownEnvId {
                given: s.to_string(),
                allowed: EnvId::allowed(),
            })
    }
}

impl TryFrom<String> for EnvId {
    type Error = EnvError;
    fn try_from(s: String) -> Result<Self, Self::Error> {
        s.parse()
    }
}

impl From<EnvId> for String {
    fn from(id: EnvId) -> String {
        id.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_round_trip_through_their_names() {
        for id in EnvId::ALL {
            assert_eq!(id.to_string().parse::<EnvId>().unwrap(), id);
        }
        assert_eq!(
            "HalfCheetah-v4".parse::<EnvId>().unwrap(),
            EnvId::new(EnvFamily::HalfCheetah, EnvVersion::V4)
        );
    }

    #[test]
    fn unknown_id_lists_the_allowed_ones() {
        let err = "Hopper-v3".parse::<EnvId>().unwrap_err().to_string();
        assert!(err.contains("Hopper-v3"), "{err}");
        assert!(
            err.contains("Walker2d-v5") && err.contains("HalfCheetah-v4"),
            "{err}"
        );
    }

    #[test]
    fn ids_deserialize_from_config_strings() {
        let id: EnvId = serde_json::from_str("\"Walker2d-v4\"").unwrap();
        assert_eq!(id, EnvId::new(EnvFamily::Walker2d, EnvVersion::V4));
        assert_eq!(serde_json::to_string(&id).unwrap(), "\"Walker2d-v4\"");
        let err = serde_json::from_str::<EnvId>("\"walker-v5\"").unwrap_err();
        assert!(err.to_string().contains("allowed values"), "{err}");
        let fam: EnvFamily = serde_json::from_str("\"hopper\"").unwrap();
        assert_eq!(fam, EnvFamily::Hopper);
    }

    #[test]
    fn family_accepts_d4rl_spelling() {
        assert_eq!(
            "halfcheetah".parse::<EnvFamily>().unwrap(),
            EnvFamily::HalfCheetah
        );
        assert_eq!(
            "WALKER2D".parse::<EnvFamily>().unwrap(),
            EnvFamily::Walker2d
        );
        assert!("ant".parse::<EnvFamily>().is_err());
    }
}
