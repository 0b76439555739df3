//! The control-point part of the storage contract (`ControlPointStore`), instantiated by
//! `contract!` for every backend with the rest.

use alfe::domain::control_points::{ControlPoint, ImageId};
use alfe::domain::geolocation::Geodetic;
use alfe::domain::{Instant, Pair};
use alfe::storage::prelude::*;
use alfe::storage::{Batch, DailyControlPoints, StoreError};

use super::utc;

fn point(image: &str, t: &str, sample: f64, pair: Pair) -> ControlPoint {
    ControlPoint::new(
        ImageId::try_from(image.to_owned()).unwrap(),
        pair,
        utc(t),
        sample,
        Geodetic {
            lat_deg: 39.5 + sample * 1e-4,
            lon_deg: 116.25,
            height_m: 42.0,
        },
        7.5,
    )
    .unwrap()
}

fn day(pair: Pair, day: &str, points: u64, images: u64) -> DailyControlPoints {
    DailyControlPoints {
        day: utc(&format!("{day}T00:00:00Z")),
        pair,
        points,
        images,
    }
}

/// Points across two days, three images and two pairs, sent out of order.
fn two_days() -> Vec<ControlPoint> {
    vec![
        point("img-b", "2022-01-04T01:00:00Z", 10.0, Pair::Ss12),
        point("img-a", "2022-01-03T12:00:00Z", 1500.25, Pair::Ss23),
        point("img-a", "2022-01-03T12:00:00Z", 20.5, Pair::Ss23),
        point("img-c", "2022-01-03T12:00:00Z", 5.0, Pair::Ss23),
        point("img-a", "2022-01-03T12:00:01Z", 30.0, Pair::Ss23),
        point("img-b", "2022-01-03T23:59:59.999999999Z", 40.0, Pair::Ss12),
        point("img-b", "2022-01-04T00:00:00Z", 50.0, Pair::Ss12),
    ]
}

pub(super) async fn check_control_points_round_trip(store: &dyn Store) {
    let points = two_days();
    let outcome = store
        .ingest_control_point_batch(Batch::new("gcp-1", &points))
        .await
        .unwrap();
    assert_eq!(
        (outcome.accepted, outcome.duplicates, outcome.replayed),
        (7, 0, false)
    );

    // Everything, by (t, image_id, sample), exactly as sent.
    let all = store
        .control_points(utc("2022-01-01T00:00:00Z"), utc("2022-01-10T00:00:00Z"))
        .await
        .unwrap();
    let mut expected = points.clone();
    expected.sort_by(|a, b| {
        (a.t, &a.image_id)
            .cmp(&(b.t, &b.image_id))
            .then(a.sample.total_cmp(&b.sample))
    });
    assert_eq!(all, expected);
    let keys: Vec<(&str, f64)> = all
        .iter()
        .map(|p| (p.image_id.as_str(), p.sample))
        .collect();
    assert_eq!(
        keys,
        [
            ("img-a", 20.5),
            ("img-a", 1500.25),
            ("img-c", 5.0),
            ("img-a", 30.0),
            ("img-b", 40.0),
            ("img-b", 50.0),
            ("img-b", 10.0),
        ]
    );
    assert_eq!(all[1].sigma_m, 7.5);
    assert_eq!(all[1].ground.lat_deg, 39.5 + 1500.25 * 1e-4);

    // [start, end): a point at `start` is in, one at `end` is out.
    let window = store
        .control_points(utc("2022-01-03T12:00:00Z"), utc("2022-01-04T00:00:00Z"))
        .await
        .unwrap();
    let samples: Vec<f64> = window.iter().map(|p| p.sample).collect();
    assert_eq!(samples, [20.5, 1500.25, 5.0, 30.0, 40.0]);
    let empty = store
        .control_points(utc("2022-01-03T12:00:01Z"), utc("2022-01-03T12:00:01Z"))
        .await
        .unwrap();
    assert!(empty.is_empty());

    // Per UTC day and pair: points and distinct images.
    let summary = store
        .control_point_summary(utc("2022-01-01T00:00:00Z"), utc("2022-01-10T00:00:00Z"))
        .await
        .unwrap();
    assert_eq!(
        summary,
        [
            day(Pair::Ss12, "2022-01-03", 1, 1),
            day(Pair::Ss23, "2022-01-03", 4, 2),
            day(Pair::Ss12, "2022-01-04", 2, 1),
        ]
    );
    // The same bounds as the window read.
    let summary = store
        .control_point_summary(utc("2022-01-03T12:00:01Z"), utc("2022-01-04T00:00:00Z"))
        .await
        .unwrap();
    assert_eq!(
        summary,
        [
            day(Pair::Ss12, "2022-01-03", 1, 1),
            day(Pair::Ss23, "2022-01-03", 1, 1),
        ]
    );
}

pub(super) async fn check_control_point_replay_and_conflict(store: &dyn Store) {
    let points = two_days();
    store
        .ingest_control_point_batch(Batch::new("gcp-r", &points))
        .await
        .unwrap();
    let replay = store
        .ingest_control_point_batch(Batch::new("gcp-r", &points))
        .await
        .unwrap();
    assert_eq!(
        (replay.accepted, replay.duplicates, replay.replayed),
        (0, 0, true)
    );

    // Other content under the same id (other points, reordered, one number changed): a
    // conflict naming the id, and nothing of it stored.
    let other = vec![point("img-z", "2022-02-01T00:00:00Z", 1.0, Pair::Ss13)];
    let mut reordered = points.clone();
    reordered.swap(0, 1);
    let mut changed = points.clone();
    changed[3].sigma_m = 8.0;
    for refused in [&other, &reordered, &changed] {
        let error = store
            .ingest_control_point_batch(Batch::new("gcp-r", refused))
            .await;
        assert!(
            matches!(&error, Err(StoreError::BatchConflict(id)) if id == "gcp-r"),
            "{error:?}"
        );
    }
    let stored = store
        .control_points(utc("2022-01-01T00:00:00Z"), utc("2022-03-01T00:00:00Z"))
        .await
        .unwrap();
    assert_eq!(stored.len(), 7);
    assert!(stored.iter().all(|p| p.image_id.as_str() != "img-z"));
    assert!(stored.iter().all(|p| p.sigma_m == 7.5));

    // Control-point batch ids are their own namespace: a telemetry batch may share one.
    let star = vec![alfe::domain::StarSample {
        sensor: alfe::domain::Sensor::Ss1,
        t: utc("2022-01-03T00:00:00Z"),
        q_j2000_from_sensor: nalgebra::UnitQuaternion::identity(),
        valid: true,
    }];
    let shared = store
        .ingest_star_batch(Batch::new("gcp-r", &star))
        .await
        .unwrap();
    assert_eq!((shared.accepted, shared.replayed), (1, false));
}

pub(super) async fn check_control_point_duplicates(store: &dyn Store) {
    let first = vec![
        point("img-a", "2022-01-03T12:00:00Z", 100.0, Pair::Ss23),
        point("img-a", "2022-01-03T12:00:00Z", 101.0, Pair::Ss23),
    ];
    store
        .ingest_control_point_batch(Batch::new("d-1", &first))
        .await
        .unwrap();
    // A stored key (image_id, t, sample) with the same values is a duplicate; the same
    // key repeated in a batch counts once stored, once duplicate; the same t and sample in
    // another image, or another sample, are new points.
    let mut repeat = point("img-b", "2022-01-03T12:00:00Z", 100.0, Pair::Ss23);
    repeat.sigma_m = 3.0;
    let second = vec![
        first[0].clone(),
        repeat.clone(),
        repeat,
        point("img-a", "2022-01-03T12:00:00Z", 100.5, Pair::Ss23),
        point("img-a", "2022-01-03T12:00:00Z", -0.0, Pair::Ss23),
        point("img-a", "2022-01-03T12:00:00Z", 0.0, Pair::Ss23),
    ];
    let outcome = store
        .ingest_control_point_batch(Batch::new("d-2", &second))
        .await
        .unwrap();
    assert_eq!(
        (outcome.accepted, outcome.duplicates, outcome.replayed),
        (3, 3, false)
    );
    let stored = store
        .control_points(utc("2022-01-03T00:00:00Z"), utc("2022-01-04T00:00:00Z"))
        .await
        .unwrap();
    let keys: Vec<(&str, f64, Pair, f64)> = stored
        .iter()
        .map(|p| (p.image_id.as_str(), p.sample, p.pair, p.sigma_m))
        .collect();
    assert_eq!(
        keys,
        [
            ("img-a", 0.0, Pair::Ss23, 7.5),
            ("img-a", 100.0, Pair::Ss23, 7.5),
            ("img-a", 100.5, Pair::Ss23, 7.5),
            ("img-a", 101.0, Pair::Ss23, 7.5),
            ("img-b", 100.0, Pair::Ss23, 3.0),
        ]
    );
    let summary = store
        .control_point_summary(
            Instant::from_tai_nanos(i64::MIN),
            Instant::from_tai_nanos(i64::MAX),
        )
        .await
        .unwrap();
    assert_eq!(summary, [day(Pair::Ss23, "2022-01-03", 5, 2)]);
}

pub(super) async fn check_control_point_conflicts(store: &dyn Store) {
    let first = two_days();
    store
        .ingest_control_point_batch(Batch::new("x-1", &first))
        .await
        .unwrap();
    // The same key with another position, pair or σ (stored, or earlier in the batch) is a
    // conflict: nothing of the batch is stored, and its id is free for the corrected batch.
    let mut moved = first[1].clone();
    moved.ground.lon_deg += 1e-12;
    let mut other_pair = first[3].clone();
    other_pair.pair = Pair::Ss13;
    let new = point("img-d", "2022-01-03T12:00:00Z", 1.0, Pair::Ss12);
    let mut new_again = new.clone();
    new_again.sigma_m = 2.0;
    let second = vec![new.clone(), moved, first[2].clone(), other_pair, new_again];
    let error = store
        .ingest_control_point_batch(Batch::new("x-2", &second))
        .await;
    let found: Vec<_> = match error {
        Err(StoreError::SampleConflict(found)) => found
            .into_iter()
            .map(|c| (c.index, c.field, c.earlier))
            .collect(),
        other => panic!("expected a sample conflict, got {other:?}"),
    };
    assert_eq!(
        found,
        [
            (1, "lon_deg", None),
            (3, "pair", None),
            (4, "sigma_m", Some(0))
        ]
    );
    let window = (utc("2022-01-01T00:00:00Z"), utc("2022-01-06T00:00:00Z"));
    assert_eq!(
        store
            .control_points(window.0, window.1)
            .await
            .unwrap()
            .len(),
        first.len()
    );
    let outcome = store
        .ingest_control_point_batch(Batch::new("x-2", &[new, first[2].clone()]))
        .await
        .unwrap();
    assert_eq!(
        (outcome.accepted, outcome.duplicates, outcome.replayed),
        (1, 1, false)
    );
}
