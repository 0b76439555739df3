//! The version choice every compensating route takes (CONTRACT "Reproducible answers"):
//! `model_version` and/or `absolute_version`, or `as_of`, in the body or the query.

use super::{ApiError, ApiResult};
use crate::catalog::{Selection, SelectionError};
use crate::domain::Instant;
use crate::storage::{AbsoluteId, ModelId};

/// The three optional fields as they arrive.
#[derive(Debug, Clone, Copy, Default)]
pub struct Pin<'a> {
    pub model_version: Option<&'a str>,
    pub absolute_version: Option<&'a str>,
    pub as_of: Option<&'a str>,
}

impl Pin<'_> {
    /// The selection they ask for. A string that is no id names no version: 404, as for
    /// an id not stored (that one is found missing when the catalog is asked).
    pub fn selection(self) -> ApiResult<Selection> {
        let pinned = self.model_version.is_some() || self.absolute_version.is_some();
        match (pinned, self.as_of) {
            (true, Some(_)) => Err(ApiError::unprocessable(
                "invalid_selection",
                "send model_version / absolute_version, or as_of, not both",
            )),
            (false, Some(as_of)) => as_of.parse::<Instant>().map(Selection::AsOf).map_err(|e| {
                ApiError::unprocessable("invalid_selection", format!("as_of: {e}")).with_details([
                    serde_json::json!({
                        "field": "as_of",
                        "reason": e.to_string(),
                    }),
                ])
            }),
            (false, None) => Ok(Selection::Active),
            (true, None) => Ok(Selection::Pinned {
                model: self
                    .model_version
                    .map(|id| {
                        id.parse::<ModelId>()
                            .map_err(|_| unknown("model_version", id))
                    })
                    .transpose()?,
                absolute: self
                    .absolute_version
                    .map(|id| {
                        id.parse::<AbsoluteId>()
                            .map_err(|_| unknown("absolute_version", id))
                    })
                    .transpose()?,
            }),
        }
    }
}

fn unknown(field: &str, id: &str) -> ApiError {
    ApiError::not_found(format!("{field} {id:?} does not exist"))
        .with_details([serde_json::json!({"field": field, "id": id, "reason": "no such version"})])
}

impl From<SelectionError> for ApiError {
    fn from(e: SelectionError) -> Self {
        match e {
            SelectionError::UnknownModel(id) => unknown("model_version", &id.to_string()),
            SelectionError::UnknownAbsolute(id) => unknown("absolute_version", &id.to_string()),
        }
    }
}
