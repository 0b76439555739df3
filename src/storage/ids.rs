//! Typed ids of stored rows.
//!
//! Clients see ids as opaque decimal strings (CONTRACT); the database keys rows by a
//! positive 64-bit integer. An id is parsed once, where a string enters the service, and
//! travels as a `Copy` value from there: a string that is no id names no row, so the
//! boundary answers "not found" without asking the database.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// A string that is not the decimal id of any row.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0:?} is not an id: ids are decimal numbers")]
pub struct InvalidId(String);

/// The id rule: ASCII digits only, at most 19 of them, fitting an `i64` (no sign, no
/// spaces, nothing SQL could read otherwise).
fn parse_decimal(text: &str) -> Result<i64, InvalidId> {
    if text.is_empty() || text.len() > 19 || !text.bytes().all(|b| b.is_ascii_digit()) {
        return Err(InvalidId(text.to_owned()));
    }
    text.parse().map_err(|_| InvalidId(text.to_owned()))
}

macro_rules! id_type {
    ($(#[$doc:meta])* $name:ident) => {
        $(#[$doc])*
        ///
        /// Written as its decimal string, in JSON too (byte-identical to the string ids the
        /// API has always answered), and stored as the row's `bigint` key.
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, sqlx::Type)]
        #[sqlx(transparent)]
        pub struct $name(i64);

        impl $name {
            /// The id of a version not stored yet (a job's own, while it runs): stored
            /// rows are keyed from 1, so it names none of them.
            pub const PROVISIONAL: Self = Self(0);

            /// The row's key, as the action log records it.
            pub fn get(self) -> i64 {
                self.0
            }
        }

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                self.0.fmt(f)
            }
        }

        impl FromStr for $name {
            type Err = InvalidId;

            fn from_str(text: &str) -> Result<Self, InvalidId> {
                parse_decimal(text).map(Self)
            }
        }

        impl Serialize for $name {
            fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
                // Through a stack buffer, not `collect_str`'s formatter: a 100 000-item
                // compensation answer writes 200 000 ids.
                serializer.serialize_str(itoa::Buffer::new().format(self.0))
            }
        }

        impl<'de> Deserialize<'de> for $name {
            fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
                let text = String::deserialize(deserializer)?;
                text.parse().map_err(serde::de::Error::custom)
            }
        }
    };
}

id_type!(
    /// The id of a stored model version.
    ModelId
);
id_type!(
    /// The id of a stored installation version.
    InstallationId
);
id_type!(
    /// The id of a recalibration job.
    JobId
);
id_type!(
    /// The id of a stored absolute-correction version.
    AbsoluteId
);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_are_decimal_or_nothing() {
        assert_eq!("42".parse::<ModelId>().map(|id| id.0), Ok(42));
        for text in ["-1", "4x", "", " 1", "1 OR 1=1", "99999999999999999999"] {
            assert!(text.parse::<JobId>().is_err(), "{text:?}");
        }
    }

    #[test]
    fn ids_are_json_strings() {
        let id: InstallationId = "7".parse().unwrap();
        assert_eq!(serde_json::to_string(&id).unwrap(), "\"7\"");
        let ids: Vec<ModelId> = serde_json::from_str(r#"["1","23"]"#).unwrap();
        assert_eq!(serde_json::to_string(&ids).unwrap(), r#"["1","23"]"#);
        assert!(serde_json::from_str::<ModelId>("1").is_err());
    }
}
