//! [`CachedStore`]: any [`Store`] with recent telemetry kept in memory.
//!
//! Compensating from `pair` + `t` alone needs the star-sensor samples that bracket `t` and
//! the orbit around it. Reading those few rows from the database costs far more than the
//! compensation itself (~0.8 ms an item on SQLite against ~1 µs of arithmetic), and an
//! image production line asks about the same hours again and again. So short reads are
//! served from blocks of [`BLOCK_S`] seconds, each read from the database once.
//!
//! Freshness. Telemetry may still arrive for a block already read (a late batch, a gap
//! filled). A batch stored through this process drops the blocks it touches as soon as it
//! commits. A batch stored by another replica is noticed through the store's telemetry
//! stamp, checked at most every `stamp_period` on a read, which drops every block: a
//! replica sees another's telemetry within that period, as it sees its model versions.
//! Long reads (beyond a quarter of the capacity: a calibration's day) bypass the cache, so
//! they never evict what the compensation traffic uses.
//!
//! Misses. A narrow read (one compensation's few seconds of star samples and two minutes of
//! orbit) that finds its block not in memory reads just its own rows. The second such miss
//! on a block starts reading the whole block in the background. So a production line that
//! works through an image soon reads from memory, while a client asking about random times
//! over a month pays a narrow read each time, not a 10-minute block's (~10 ms on PostgreSQL)
//! and evicts nothing. Wider reads wait for their blocks, which they mostly use.

use std::collections::{HashMap, HashSet};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant as WallInstant};

use async_trait::async_trait;
use tokio::sync::OnceCell;

use super::Retention;
use super::{
    AbsoluteDetail, AbsoluteId, AbsoluteVersion, Batch, ControlPointStore, DailyControlPoints,
    DailyCoverage, EopStore, IngestOutcome, InstallationId, InstallationVersion, Job, JobId,
    JobRequest, JobStore, ModelId, ModelVersion, NewCalibration, Ping, SavedCalibration,
    StatusChange, StatusTransition, Store, StoreError, TelemetryStore, VersionStore,
};
use crate::domain::control_points::ControlPoint;
use crate::domain::eop::EopSample;
use crate::domain::lifecycle::StatusEvent;
use crate::domain::{Instant, OrbitSample, Pair, StarSample};

/// Seconds of telemetry per block: ~7 200 star-sensor and 600 orbit samples at 4 Hz / 1 Hz.
pub const BLOCK_S: i64 = 600;
const BLOCK_NS: i64 = BLOCK_S * 1_000_000_000;

/// Reads spanning more than this fraction of the capacity go straight to the database.
const MAX_CACHED_READ_FRACTION: usize = 4;

/// Reads up to this long do not wait for a missing block (see the module's "Misses").
const NARROW_READ_S: f64 = 180.0;

/// Touched-once blocks remembered, per block of capacity, before the memory is cleared.
const TOUCHES_KEPT: usize = 4;

/// One block's stored samples, as the inner store returned them.
#[derive(Debug, Default)]
struct Block {
    /// Ordered by `(t, sensor)`.
    star: Vec<StarSample>,
    /// Ordered by `t`.
    orbit: Vec<OrbitSample>,
}

type Cell = Arc<OnceCell<Arc<Block>>>;

/// Which rows a read wants. One compensation reads both kinds from the same block, so
/// touches are counted per kind: its star read and its orbit read are one touch each.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
enum Rows {
    Star,
    Orbit,
}

#[derive(Debug)]
struct Slot {
    block: Cell,
    last_used: u64,
    /// The background read of this block, if one was started.
    fill: Option<tokio::task::JoinHandle<()>>,
}

#[derive(Debug, Default)]
struct Blocks {
    slots: HashMap<i64, Slot>,
    /// Blocks a narrow read of star or orbit rows met once while they were not cached.
    touched: HashSet<(i64, Rows)>,
    clock: u64,
    stamp: Option<String>,
    stamp_checked: Option<WallInstant>,
}

/// A [`Store`] whose short star-sensor and orbit reads are served from memory.
#[derive(Debug)]
pub struct CachedStore {
    inner: Arc<dyn Store>,
    blocks: Mutex<Blocks>,
    capacity_blocks: usize,
    stamp_period: Duration,
}

fn block_of(t: Instant) -> i64 {
    t.tai_nanos().div_euclid(BLOCK_NS)
}

async fn load_block(inner: &dyn Store, block: i64) -> Result<Arc<Block>, StoreError> {
    let start = block * BLOCK_NS;
    let (from, to) = (
        Instant::from_tai_nanos(start),
        Instant::from_tai_nanos(start + BLOCK_NS - 1),
    );
    Ok(Arc::new(Block {
        star: inner.star_samples(from, to).await?,
        orbit: inner.orbit_samples(from, to).await?,
    }))
}

impl CachedStore {
    /// Keep up to `capacity_hours` of telemetry; another replica's batches are noticed
    /// within `stamp_period`.
    pub fn new(inner: Arc<dyn Store>, capacity_hours: f64, stamp_period: Duration) -> Self {
        let capacity_blocks = (capacity_hours * 3600.0 / BLOCK_S as f64).ceil().max(1.0) as usize;
        Self {
            inner,
            blocks: Mutex::new(Blocks::default()),
            capacity_blocks,
            stamp_period,
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Blocks> {
        self.blocks.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Drop every block if the store's telemetry stamp moved since the last check.
    async fn check_stamp(&self) -> Result<(), StoreError> {
        let due = self
            .lock()
            .stamp_checked
            .is_none_or(|at| at.elapsed() >= self.stamp_period);
        if !due {
            return Ok(());
        }
        let stamp = self.inner.telemetry_stamp().await?;
        let mut blocks = self.lock();
        if blocks.stamp.as_ref() != Some(&stamp) {
            blocks.slots.clear();
            blocks.stamp = Some(stamp);
        }
        blocks.stamp_checked = Some(WallInstant::now());
        Ok(())
    }

    /// Blocks in memory now (for tests and operators).
    pub fn cached_blocks(&self) -> usize {
        let blocks = self.lock();
        blocks
            .slots
            .values()
            .filter(|s| s.block.initialized())
            .count()
    }

    /// The slot of `block`, created empty when missing; evicts the least recently used
    /// block beyond the capacity.
    fn slot(&self, block: i64) -> Cell {
        insert_slot(&mut self.lock(), block, self.capacity_blocks)
    }

    /// The slot of `block` for a narrow read: as [`CachedStore::slot`], except that a block
    /// not in the cache gets a slot only on its second touch. One-off reads at random times
    /// then evict nothing and start no block reads.
    fn admitted_slot(&self, block: i64, rows: Rows) -> Option<Cell> {
        let mut blocks = self.lock();
        if !blocks.slots.contains_key(&block) && !blocks.touched.remove(&(block, rows)) {
            if blocks.touched.len() >= TOUCHES_KEPT * self.capacity_blocks {
                blocks.touched.clear();
            }
            blocks.touched.insert((block, rows));
            return None;
        }
        Some(insert_slot(&mut blocks, block, self.capacity_blocks))
    }

    /// The blocks covering `start..=end`, read from the inner store where missing; requests
    /// for a block being read wait for that one read. `None` for a narrow read that met a
    /// block not in memory (which may now be on its way, read in the background).
    async fn blocks(
        &self,
        start: Instant,
        end: Instant,
        rows: Rows,
    ) -> Result<Option<Vec<Arc<Block>>>, StoreError> {
        self.check_stamp().await?;
        let mut out = Vec::new();
        if end.seconds_since(start) > NARROW_READ_S {
            for block in block_of(start)..=block_of(end) {
                let cell = self.slot(block);
                let loaded = cell
                    .get_or_try_init(|| load_block(&*self.inner, block))
                    .await?;
                out.push(Arc::clone(loaded));
            }
            return Ok(Some(out));
        }
        let mut missing = false;
        for block in block_of(start)..=block_of(end) {
            match self.admitted_slot(block, rows) {
                Some(cell) => match cell.get() {
                    Some(loaded) => out.push(Arc::clone(loaded)),
                    None => {
                        missing = true;
                        self.fill_in_background(block, cell);
                    }
                },
                None => missing = true,
            }
        }
        Ok((!missing).then_some(out))
    }

    /// Read `block` into `cell` on a task of its own, unless such a read is under way.
    fn fill_in_background(&self, block: i64, cell: Cell) {
        let mut blocks = self.lock();
        let Some(slot) = blocks.slots.get_mut(&block) else {
            return;
        };
        if slot.fill.as_ref().is_some_and(|fill| !fill.is_finished()) {
            return;
        }
        let inner = Arc::clone(&self.inner);
        slot.fill = Some(tokio::spawn(async move {
            // A failed read leaves the cell empty: the next narrow read starts another.
            let _ = cell.get_or_try_init(|| load_block(&*inner, block)).await;
        }));
    }

    /// Drop the blocks `samples` fall in (called after a batch commits).
    fn invalidate(&self, mut times: impl Iterator<Item = Instant>) {
        let Some(first) = times.next() else { return };
        let (lo, hi) = times.fold((first, first), |(lo, hi), t| (lo.min(t), hi.max(t)));
        let touched = block_of(lo)..=block_of(hi);
        self.lock().slots.retain(|b, _| !touched.contains(b));
    }

    /// Whether a read is served from blocks: compensation's few minutes or hours, not a
    /// calibration's day.
    fn is_short(&self, start: Instant, end: Instant) -> bool {
        let blocks = block_of(end) - block_of(start) + 1;
        end >= start && blocks <= (self.capacity_blocks / MAX_CACHED_READ_FRACTION).max(1) as i64
    }
}

/// The slot of `block` in `blocks`, created empty when missing; evicts the least recently
/// used block beyond `capacity`.
fn insert_slot(blocks: &mut Blocks, block: i64, capacity: usize) -> Cell {
    blocks.clock += 1;
    let clock = blocks.clock;
    if let Some(slot) = blocks.slots.get_mut(&block) {
        slot.last_used = clock;
        return Arc::clone(&slot.block);
    }
    if blocks.slots.len() >= capacity
        && let Some(oldest) = blocks
            .slots
            .iter()
            .min_by_key(|(_, s)| s.last_used)
            .map(|(k, _)| *k)
    {
        blocks.slots.remove(&oldest);
    }
    let cell = Arc::new(OnceCell::new());
    blocks.slots.insert(
        block,
        Slot {
            block: Arc::clone(&cell),
            last_used: clock,
            fill: None,
        },
    );
    cell
}

/// The items of consecutive sorted blocks with `start <= t <= end`.
fn gather<T: Clone>(
    blocks: &[Arc<Block>],
    items: impl Fn(&Block) -> &[T],
    t_of: impl Fn(&T) -> Instant,
    start: Instant,
    end: Instant,
) -> Vec<T> {
    let mut out = Vec::new();
    for block in blocks {
        let all = items(block);
        let from = all.partition_point(|x| t_of(x) < start);
        let to = all.partition_point(|x| t_of(x) <= end);
        out.extend_from_slice(&all[from..to.max(from)]);
    }
    out
}

#[async_trait]
impl Ping for CachedStore {
    async fn ping(&self) -> Result<(), StoreError> {
        self.inner.ping().await
    }
}

#[async_trait]
impl TelemetryStore for CachedStore {
    async fn ingest_star_batch(
        &self,
        batch: Batch<'_, StarSample>,
    ) -> Result<IngestOutcome, StoreError> {
        let outcome = self.inner.ingest_star_batch(batch).await?;
        if outcome.accepted > 0 {
            self.invalidate(batch.samples.iter().map(|s| s.t));
        }
        Ok(outcome)
    }

    async fn ingest_orbit_batch(
        &self,
        batch: Batch<'_, OrbitSample>,
    ) -> Result<IngestOutcome, StoreError> {
        let outcome = self.inner.ingest_orbit_batch(batch).await?;
        if outcome.accepted > 0 {
            self.invalidate(batch.samples.iter().map(|s| s.t));
        }
        Ok(outcome)
    }

    async fn star_samples(
        &self,
        start: Instant,
        end: Instant,
    ) -> Result<Vec<StarSample>, StoreError> {
        if !self.is_short(start, end) {
            return self.inner.star_samples(start, end).await;
        }
        match self.blocks(start, end, Rows::Star).await? {
            Some(blocks) => Ok(gather(&blocks, |b| &b.star, |s| s.t, start, end)),
            None => self.inner.star_samples(start, end).await,
        }
    }

    async fn orbit_samples(
        &self,
        start: Instant,
        end: Instant,
    ) -> Result<Vec<OrbitSample>, StoreError> {
        if !self.is_short(start, end) {
            return self.inner.orbit_samples(start, end).await;
        }
        match self.blocks(start, end, Rows::Orbit).await? {
            Some(blocks) => Ok(gather(&blocks, |b| &b.orbit, |s| s.t, start, end)),
            None => self.inner.orbit_samples(start, end).await,
        }
    }

    async fn coverage(
        &self,
        start: Instant,
        end: Instant,
    ) -> Result<Vec<DailyCoverage>, StoreError> {
        self.inner.coverage(start, end).await
    }

    async fn telemetry_stamp(&self) -> Result<String, StoreError> {
        self.inner.telemetry_stamp().await
    }

    async fn drop_telemetry_before(&self, cutoff: Instant) -> Result<Retention, StoreError> {
        let retention = self.inner.drop_telemetry_before(cutoff).await;
        // Whatever was dropped must not be served from memory: start again from the store.
        let mut blocks = self.lock();
        blocks.slots.clear();
        blocks.stamp = None;
        drop(blocks);
        retention
    }
}

// Everything but telemetry passes straight through.

#[async_trait]
impl ControlPointStore for CachedStore {
    async fn ingest_control_point_batch(
        &self,
        batch: Batch<'_, ControlPoint>,
    ) -> Result<IngestOutcome, StoreError> {
        self.inner.ingest_control_point_batch(batch).await
    }

    async fn control_points(
        &self,
        start: Instant,
        end: Instant,
    ) -> Result<Vec<ControlPoint>, StoreError> {
        self.inner.control_points(start, end).await
    }

    async fn control_point_summary(
        &self,
        start: Instant,
        end: Instant,
    ) -> Result<Vec<DailyControlPoints>, StoreError> {
        self.inner.control_point_summary(start, end).await
    }
}

#[async_trait]
impl VersionStore for CachedStore {
    async fn versions_stamp(&self) -> Result<String, StoreError> {
        self.inner.versions_stamp().await
    }

    async fn models(&self, pair: Option<Pair>) -> Result<Vec<ModelVersion>, StoreError> {
        self.inner.models(pair).await
    }

    async fn model(&self, id: ModelId) -> Result<Option<ModelVersion>, StoreError> {
        self.inner.model(id).await
    }

    async fn installations(&self) -> Result<Vec<InstallationVersion>, StoreError> {
        self.inner.installations().await
    }

    async fn installation(
        &self,
        id: InstallationId,
    ) -> Result<Option<InstallationVersion>, StoreError> {
        self.inner.installation(id).await
    }

    async fn absolute_versions(&self) -> Result<Vec<AbsoluteVersion>, StoreError> {
        self.inner.absolute_versions().await
    }

    async fn absolute_version(
        &self,
        id: AbsoluteId,
    ) -> Result<Option<(AbsoluteVersion, AbsoluteDetail)>, StoreError> {
        self.inner.absolute_version(id).await
    }

    async fn change_statuses(
        &self,
        changes: &[StatusChange],
    ) -> Result<Vec<StatusTransition>, StoreError> {
        self.inner.change_statuses(changes).await
    }

    async fn version_events(&self) -> Result<Vec<StatusEvent>, StoreError> {
        self.inner.version_events().await
    }
}

#[async_trait]
impl JobStore for CachedStore {
    async fn enqueue_job(&self, request: &JobRequest) -> Result<(Job, bool), StoreError> {
        self.inner.enqueue_job(request).await
    }

    async fn listen_for_jobs(&self, on_job: &(dyn Fn() + Send + Sync)) -> Result<(), StoreError> {
        self.inner.listen_for_jobs(on_job).await
    }

    async fn claim_job(
        &self,
        worker: &str,
        lease_s: f64,
        max_attempts: u32,
    ) -> Result<Option<Job>, StoreError> {
        self.inner.claim_job(worker, lease_s, max_attempts).await
    }

    async fn renew_lease(
        &self,
        job: JobId,
        worker: &str,
        lease_s: f64,
    ) -> Result<bool, StoreError> {
        self.inner.renew_lease(job, worker, lease_s).await
    }

    async fn complete_job(
        &self,
        job: JobId,
        worker: &str,
        calibration: &NewCalibration,
    ) -> Result<Option<SavedCalibration>, StoreError> {
        self.inner.complete_job(job, worker, calibration).await
    }

    async fn fail_job(&self, job: JobId, worker: &str, error: &str) -> Result<bool, StoreError> {
        self.inner.fail_job(job, worker, error).await
    }

    async fn job(&self, id: JobId) -> Result<Option<Job>, StoreError> {
        self.inner.job(id).await
    }

    async fn jobs(&self, limit: u32) -> Result<Vec<Job>, StoreError> {
        self.inner.jobs(limit).await
    }
}

#[async_trait]
impl EopStore for CachedStore {
    async fn store_eop(&self, samples: &[EopSample]) -> Result<u64, StoreError> {
        self.inner.store_eop(samples).await
    }

    async fn eop(&self) -> Result<Vec<EopSample>, StoreError> {
        self.inner.eop().await
    }
}
