//! The satellite's star sensors and the attitude modes built from pairs of them.

use std::fmt;
use std::str::FromStr;

use super::Error;

/// One of the three star sensors.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum Sensor {
    Ss1,
    Ss2,
    Ss3,
}

impl Sensor {
    pub const ALL: [Sensor; 3] = [Sensor::Ss1, Sensor::Ss2, Sensor::Ss3];

    /// 0, 1, 2 for ss1, ss2, ss3: the index into [`PerSensor`].
    pub const fn index(self) -> usize {
        self as usize
    }

    pub const fn as_str(self) -> &'static str {
        match self {
            Sensor::Ss1 => "ss1",
            Sensor::Ss2 => "ss2",
            Sensor::Ss3 => "ss3",
        }
    }
}

/// An attitude mode: two sensors whose boresights fix the body attitude.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum Pair {
    Ss12,
    Ss13,
    /// The reference mode: ss2 + ss3 define the body frame.
    Ss23,
}

impl Pair {
    pub const ALL: [Pair; 3] = [Pair::Ss12, Pair::Ss13, Pair::Ss23];
    /// The modes that need an LFE model, in the order of [`PerModelPair`].
    pub const NON_REFERENCE: [Pair; 2] = [Pair::Ss12, Pair::Ss13];

    /// The two sensors, the first being the TRIAD anchor of eq (2).
    pub const fn sensors(self) -> (Sensor, Sensor) {
        match self {
            Pair::Ss12 => (Sensor::Ss1, Sensor::Ss2),
            Pair::Ss13 => (Sensor::Ss1, Sensor::Ss3),
            Pair::Ss23 => (Sensor::Ss2, Sensor::Ss3),
        }
    }

    pub const fn is_reference(self) -> bool {
        matches!(self, Pair::Ss23)
    }

    pub const fn as_str(self) -> &'static str {
        match self {
            Pair::Ss12 => "ss12",
            Pair::Ss13 => "ss13",
            Pair::Ss23 => "ss23",
        }
    }
}

macro_rules! text_enum {
    ($ty:ty, $what:literal) => {
        impl fmt::Display for $ty {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(self.as_str())
            }
        }

        impl FromStr for $ty {
            type Err = Error;
            fn from_str(s: &str) -> Result<Self, Error> {
                Self::ALL
                    .into_iter()
                    .find(|v| v.as_str() == s)
                    .ok_or_else(|| Error::UnknownName {
                        what: $what,
                        name: s.to_owned(),
                    })
            }
        }
    };
}
text_enum!(Sensor, "sensor");
text_enum!(Pair, "pair");

/// One value per sensor, indexed by [`Sensor`].
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct PerSensor<T> {
    pub ss1: T,
    pub ss2: T,
    pub ss3: T,
}

impl<T> PerSensor<T> {
    pub fn from_fn(mut f: impl FnMut(Sensor) -> T) -> Self {
        Self {
            ss1: f(Sensor::Ss1),
            ss2: f(Sensor::Ss2),
            ss3: f(Sensor::Ss3),
        }
    }

    pub fn get(&self, s: Sensor) -> &T {
        match s {
            Sensor::Ss1 => &self.ss1,
            Sensor::Ss2 => &self.ss2,
            Sensor::Ss3 => &self.ss3,
        }
    }

    pub fn get_mut(&mut self, s: Sensor) -> &mut T {
        match s {
            Sensor::Ss1 => &mut self.ss1,
            Sensor::Ss2 => &mut self.ss2,
            Sensor::Ss3 => &mut self.ss3,
        }
    }

    pub fn map<U>(&self, mut f: impl FnMut(Sensor, &T) -> U) -> PerSensor<U> {
        PerSensor::from_fn(|s| f(s, self.get(s)))
    }
}

/// One value per non-reference pair (ss12, ss13).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct PerModelPair<T> {
    pub ss12: T,
    pub ss13: T,
}

impl<T> PerModelPair<T> {
    pub fn from_fn(mut f: impl FnMut(Pair) -> T) -> Self {
        Self {
            ss12: f(Pair::Ss12),
            ss13: f(Pair::Ss13),
        }
    }

    /// The value for a non-reference pair; `None` for ss23.
    pub fn get(&self, p: Pair) -> Option<&T> {
        match p {
            Pair::Ss12 => Some(&self.ss12),
            Pair::Ss13 => Some(&self.ss13),
            Pair::Ss23 => None,
        }
    }

    pub fn get_mut(&mut self, p: Pair) -> Option<&mut T> {
        match p {
            Pair::Ss12 => Some(&mut self.ss12),
            Pair::Ss13 => Some(&mut self.ss13),
            Pair::Ss23 => None,
        }
    }
}

/// One value per pair, the reference pair included.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct PerPair<T> {
    pub ss12: T,
    pub ss13: T,
    pub ss23: T,
}

impl<T> PerPair<T> {
    pub fn from_fn(mut f: impl FnMut(Pair) -> T) -> Self {
        Self {
            ss12: f(Pair::Ss12),
            ss13: f(Pair::Ss13),
            ss23: f(Pair::Ss23),
        }
    }

    pub fn get(&self, p: Pair) -> &T {
        match p {
            Pair::Ss12 => &self.ss12,
            Pair::Ss13 => &self.ss13,
            Pair::Ss23 => &self.ss23,
        }
    }

    pub fn get_mut(&mut self, p: Pair) -> &mut T {
        match p {
            Pair::Ss12 => &mut self.ss12,
            Pair::Ss13 => &mut self.ss13,
            Pair::Ss23 => &mut self.ss23,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for p in Pair::ALL {
            assert_eq!(p.as_str().parse::<Pair>().unwrap(), p);
            assert_eq!(serde_json::to_string(&p).unwrap(), format!("\"{p}\""));
        }
        for s in Sensor::ALL {
            assert_eq!(s.to_string().parse::<Sensor>().unwrap(), s);
        }
        assert!("ss21".parse::<Pair>().is_err());
        assert!("SS1".parse::<Sensor>().is_err());
    }
}
