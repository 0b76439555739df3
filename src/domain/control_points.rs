//! Ground control points (CONTRACT "Ground control points and the absolute correction"):
//! a pixel of an image taken in some attitude mode and the ground position it should have,
//! as image production lines find them by matching against reference imagery.

use super::geolocation::Geodetic;
use super::{Error, Instant, Pair};

/// The ground accuracy a point carries when its sender gives none, metres (CONTRACT).
pub const DEFAULT_SIGMA_M: f64 = 10.0;
/// Longest image id, in bytes.
pub const MAX_IMAGE_ID_BYTES: usize = 200;
/// Heights a control point may have: from the Dead Sea's shore well below the ellipsoid to
/// far above any summit (the geoid departs from WGS84 by ±110 m).
pub const HEIGHT_RANGE_M: std::ops::RangeInclusive<f64> = -1_000.0..=9_000.0;

/// The image a control point belongs to: non-empty printable text the production line
/// chose. Points of one image share the reference imagery's own offset, so the fit groups
/// them by it.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct ImageId(String);

impl ImageId {
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl TryFrom<String> for ImageId {
    type Error = Error;

    fn try_from(id: String) -> Result<Self, Error> {
        if id.is_empty() || id.len() > MAX_IMAGE_ID_BYTES {
            return Err(Error::InvalidParameter(format!(
                "image_id must be 1 to {MAX_IMAGE_ID_BYTES} bytes"
            )));
        }
        // NUL cannot be stored in PostgreSQL text; other controls only hide mistakes.
        if id.chars().any(char::is_control) {
            return Err(Error::InvalidParameter(
                "image_id must not contain control characters".into(),
            ));
        }
        Ok(Self(id))
    }
}

/// One validated control point.
#[derive(Debug, Clone, PartialEq)]
pub struct ControlPoint {
    pub image_id: ImageId,
    /// The attitude mode the image was taken in.
    pub pair: Pair,
    /// Line time of the pixel.
    pub t: Instant,
    /// Detector sample (fractional: matches are sub-pixel).
    pub sample: f64,
    /// Where the pixel should be, from the reference imagery.
    pub ground: Geodetic,
    /// Ground accuracy of the match, metres (> 0).
    pub sigma_m: f64,
}

impl ControlPoint {
    /// Checks every number; `sample` is not checked against the detector's width here
    /// (the camera is the service's configuration, not the point's).
    pub fn new(
        image_id: ImageId,
        pair: Pair,
        t: Instant,
        sample: f64,
        ground: Geodetic,
        sigma_m: f64,
    ) -> Result<Self, Error> {
        if let Some((_, error)) = Self::invalid_numbers(sample, &ground, sigma_m)
            .into_iter()
            .next()
        {
            return Err(error);
        }
        Ok(Self {
            image_id,
            pair,
            t,
            sample,
            ground,
            sigma_m,
        })
    }

    /// Every number [`ControlPoint::new`] would refuse, with its field's name, in the
    /// order `sample`, `lat_deg`, `lon_deg`, `height_m`, `sigma_m` (so that a batch's
    /// refusal can name each bad field, not only the first).
    pub fn invalid_numbers(
        sample: f64,
        ground: &Geodetic,
        sigma_m: f64,
    ) -> Vec<(&'static str, Error)> {
        let within = |value: f64, field: &'static str, range: std::ops::RangeInclusive<f64>| {
            if !value.is_finite() {
                Err(Error::NonFinite(field))
            } else if !range.contains(&value) {
                Err(Error::OutOfRange(format!(
                    "{field} {value} is outside [{}, {}]",
                    range.start(),
                    range.end()
                )))
            } else {
                Ok(())
            }
        };
        let sigma = if !sigma_m.is_finite() {
            Err(Error::NonFinite("sigma_m"))
        } else if sigma_m <= 0.0 {
            Err(Error::OutOfRange(format!("sigma_m {sigma_m} must be > 0")))
        } else {
            Ok(())
        };
        [
            ("sample", within(sample, "sample", f64::MIN..=f64::MAX)),
            ("lat_deg", within(ground.lat_deg, "lat_deg", -90.0..=90.0)),
            ("lon_deg", within(ground.lon_deg, "lon_deg", -180.0..=360.0)),
            (
                "height_m",
                within(ground.height_m, "height_m", HEIGHT_RANGE_M),
            ),
            ("sigma_m", sigma),
        ]
        .into_iter()
        .filter_map(|(field, checked)| checked.err().map(|e| (field, e)))
        .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(lat_deg: f64, sigma_m: f64) -> Result<ControlPoint, Error> {
        ControlPoint::new(
            ImageId::try_from("img-1".to_string())?,
            Pair::Ss23,
            "2022-01-03T04:05:06Z".parse().unwrap(),
            1500.25,
            Geodetic {
                lat_deg,
                lon_deg: 116.0,
                height_m: 50.0,
            },
            sigma_m,
        )
    }

    #[test]
    fn a_sound_point_is_kept_as_given() {
        let p = point(40.0, 5.0).unwrap();
        assert_eq!(p.image_id.as_str(), "img-1");
        assert_eq!(
            (p.sample, p.sigma_m, p.ground.lat_deg),
            (1500.25, 5.0, 40.0)
        );
    }

    #[test]
    fn out_of_range_and_non_finite_numbers_are_refused() {
        assert!(matches!(point(90.5, 5.0), Err(Error::OutOfRange(_))));
        assert!(matches!(point(40.0, 0.0), Err(Error::OutOfRange(_))));
        assert!(matches!(point(40.0, -1.0), Err(Error::OutOfRange(_))));
        assert!(matches!(
            point(f64::NAN, 5.0),
            Err(Error::NonFinite("lat_deg"))
        ));
        assert!(matches!(
            point(40.0, f64::INFINITY),
            Err(Error::NonFinite("sigma_m"))
        ));
    }

    #[test]
    fn image_ids_are_printable_and_bounded() {
        assert!(ImageId::try_from(String::new()).is_err());
        assert!(ImageId::try_from("a\u{0}b".to_string()).is_err());
        assert!(ImageId::try_from("x".repeat(MAX_IMAGE_ID_BYTES + 1)).is_err());
        assert!(ImageId::try_from("GF5B_AHSI_20220103_0412".to_string()).is_ok());
    }

    #[test]
    fn every_bad_number_is_named() {
        let ground = Geodetic {
            lat_deg: 91.0,
            lon_deg: f64::NAN,
            height_m: 50.0,
        };
        let fields: Vec<&str> = ControlPoint::invalid_numbers(1.0, &ground, 0.0)
            .into_iter()
            .map(|(field, _)| field)
            .collect();
        assert_eq!(fields, ["lat_deg", "lon_deg", "sigma_m"]);
        let ok = Geodetic {
            lat_deg: -90.0,
            lon_deg: 360.0,
            height_m: -1_000.0,
        };
        assert!(ControlPoint::invalid_numbers(0.0, &ok, 1e-3).is_empty());
    }
}
