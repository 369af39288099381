//! `Prefetcher`: prioritized brick requests served by decode threads that fill the store's cache.
//!
//! A renderer drives it frame by frame: [`Prefetcher::begin_frame`] drops the requests of the
//! previous frame that no thread has started, [`Prefetcher::request`] queues this frame's bricks
//! with a priority (smaller first: e.g. coarse levels, then distance from the eye, front to back),
//! and [`Prefetcher::completed`] reports the bricks that became resident since the last call, so
//! the next frame can refine. A brick is never decoded twice at once (the cache makes concurrent
//! misses of one brick wait for one decode); errors are collected as typed values.

use std::cmp::Ordering;
use std::collections::{BinaryHeap, HashMap};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;

use crate::error::StoreError;
use crate::layout::BrickKey;
use crate::store::Store;

/// One queued request; the heap pops the smallest priority, then the oldest.
struct Queued {
    priority: u64,
    seq: u64,
    key: BrickKey,
}

impl PartialEq for Queued {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == Ordering::Equal
    }
}
impl Eq for Queued {}
impl PartialOrd for Queued {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Queued {
    fn cmp(&self, other: &Self) -> Ordering {
        // Reversed: BinaryHeap is a max-heap.
        other
            .priority
            .cmp(&self.priority)
            .then(other.seq.cmp(&self.seq))
    }
}

#[derive(Default)]
struct State {
    heap: BinaryHeap<Queued>,
    /// The live entry (seq, priority) of every queued brick; heap entries with another seq are
    /// stale.
    queued: HashMap<BrickKey, (u64, u64)>,
    seq: u64,
    epoch: u64,
    in_flight: usize,
    completed: Vec<BrickKey>,
    errors: Vec<(BrickKey, StoreError)>,
    /// Requests served (resident or failed) since the start: what [`Prefetcher::wait_progress`]
    /// waits to change.
    served: u64,
    shutdown: bool,
}

/// Work a prefetcher does on each brick it makes resident, on its thread (e.g. a renderer's
/// macro-cell ranges).
pub type Prepare = Arc<dyn Fn(&crate::Brick) + Send + Sync>;

struct Shared {
    store: Arc<Store>,
    prepare: Option<Prepare>,
    state: Mutex<State>,
    work: Condvar,
    idle: Condvar,
    /// Notified when a request is served (or the queue runs dry).
    progress: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// Decode threads serving prioritized brick requests into a store's cache.
pub struct Prefetcher {
    shared: Arc<Shared>,
    threads: Vec<JoinHandle<()>>,
}

/// Packs a two-part priority into one exact key: `tier` first (smaller is served sooner), then
/// `distance` (a non-negative f32: its bits order as the number does; NaN and negative distances
/// are treated as infinitely far and as 0). Nothing is rounded, so at every tier the nearest brick
/// comes first (a float `tier·1e9 + distance` loses the distance below the first tier).
pub fn priority_key(tier: u32, distance: f32) -> u64 {
    // −0.0 (whose sign bit would sort it last) and negatives are 0; NaN is farthest.
    let d = if distance > 0.0 {
        distance
    } else if distance.is_nan() {
        f32::INFINITY
    } else {
        0.0
    };
    (u64::from(tier) << 32) | u64::from(d.to_bits())
}

impl Prefetcher {
    /// Starts `threads` decode threads (1 to [`crate::MAX_THREADS`]).
    pub fn new(store: Arc<Store>, threads: usize) -> Result<Self, StoreError> {
        Self::with_prepare(store, threads, None)
    }

    /// [`Prefetcher::new`] that also runs `prepare` on every brick it makes resident (or finds
    /// resident), on the decode thread, before reporting it completed. Fails if `threads` is 0 or
    /// above [`crate::MAX_THREADS`], or if the system refuses to start a thread (the threads
    /// already started are stopped).
    pub fn with_prepare(
        store: Arc<Store>,
        threads: usize,
        prepare: Option<Prepare>,
    ) -> Result<Self, StoreError> {
        crate::check_threads(threads, "decode threads")?;
        let shared = Arc::new(Shared {
            store,
            prepare,
            state: Mutex::new(State::default()),
            work: Condvar::new(),
            idle: Condvar::new(),
            progress: Condvar::new(),
        });
        // Built up in place, so that a failed spawn drops (stops and joins) those started.
        let mut p = Prefetcher {
            shared,
            threads: Vec::with_capacity(threads),
        };
        for i in 0..threads {
            let shared = p.shared.clone();
            let t = std::thread::Builder::new()
                .name(format!("brickvol-prefetch-{i}"))
                .spawn(move || serve(&shared))
                .map_err(|e| {
                    StoreError::Invalid(format!(
                        "cannot start decode thread {} of {threads}: {e}; ask for fewer threads",
                        i + 1
                    ))
                })?;
            p.threads.push(t);
        }
        Ok(p)
    }

    /// Starts a new frame: requests not yet started are dropped (decodes in progress finish).
    /// Returns the new frame's epoch.
    pub fn begin_frame(&self) -> u64 {
        let mut s = self.shared.lock();
        s.heap.clear();
        s.queued.clear();
        s.epoch += 1;
        if s.in_flight == 0 {
            self.shared.idle.notify_all();
            self.shared.progress.notify_all();
        }
        s.epoch
    }

    /// The current frame's epoch (0 before the first [`Prefetcher::begin_frame`]).
    pub fn epoch(&self) -> u64 {
        self.shared.lock().epoch
    }

    /// Queues a brick with `priority` (smaller is served sooner) unless it is resident; a brick
    /// already queued keeps the smaller of its priorities. Returns whether it is queued now. A
    /// brick the store does not have is reported through [`Prefetcher::take_errors`].
    pub fn request(&self, key: BrickKey, priority: u64) -> bool {
        self.request_batch([(key, priority)]) == 1
    }

    /// Queues a batch of `(brick, priority)` requests (see [`Prefetcher::request`]) under one lock.
    /// Returns how many are queued.
    pub fn request_batch(&self, batch: impl IntoIterator<Item = (BrickKey, u64)>) -> usize {
        let store = &self.shared.store;
        let mut s = self.shared.lock();
        let mut n = 0;
        for (key, priority) in batch {
            if !store.layout().contains(key) {
                s.errors.push((key, StoreError::NoSuchBrick(key)));
                continue;
            }
            if store.cache().contains(&key) {
                continue;
            }
            s.seq += 1;
            let seq = s.seq;
            // Keep an earlier entry unless this one is served sooner.
            if s.queued.get(&key).is_some_and(|&(_, p)| p <= priority) {
                n += 1;
                continue;
            }
            s.queued.insert(key, (seq, priority));
            s.heap.push(Queued { priority, seq, key });
            n += 1;
        }
        drop(s);
        self.shared.work.notify_all();
        n
    }

    /// Requests queued or being decoded.
    pub fn pending(&self) -> usize {
        let s = self.shared.lock();
        s.queued.len() + s.in_flight
    }

    /// Blocks until no request is queued or being decoded.
    pub fn wait_idle(&self) {
        let mut s = self.shared.lock();
        while !s.queued.is_empty() || s.in_flight > 0 {
            s = self.shared.idle.wait(s).unwrap_or_else(|p| p.into_inner());
        }
    }

    /// [`Prefetcher::wait_idle`] for at most `timeout`: whether it is idle.
    pub fn wait_idle_for(&self, timeout: std::time::Duration) -> bool {
        let deadline = std::time::Instant::now() + timeout;
        let mut s = self.shared.lock();
        while !s.queued.is_empty() || s.in_flight > 0 {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                return false;
            }
            s = self
                .shared
                .idle
                .wait_timeout(s, left)
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
        true
    }

    /// How many requests have been served (made resident or failed) so far: a count to give
    /// [`Prefetcher::wait_progress`].
    pub fn progress(&self) -> u64 {
        self.shared.lock().served
    }

    /// Blocks until a request is served after `progress()` returned `since`, nothing is pending,
    /// or `timeout` passes; returns whether one was served. What a frame waiting for a brick, or
    /// a viewer waiting to refine, sleeps on (no polling).
    pub fn wait_progress(&self, since: u64, timeout: std::time::Duration) -> bool {
        let deadline = std::time::Instant::now() + timeout;
        let mut s = self.shared.lock();
        loop {
            if s.served != since {
                return true;
            }
            if s.queued.is_empty() && s.in_flight == 0 {
                return false;
            }
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                return false;
            }
            s = self
                .shared
                .progress
                .wait_timeout(s, left)
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
    }

    /// The requested bricks that became (or were found) resident since the last call, in the order
    /// they completed. Drain it every frame.
    pub fn completed(&self) -> Vec<BrickKey> {
        std::mem::take(&mut self.shared.lock().completed)
    }

    /// Errors met while serving requests since the last call, with their bricks.
    pub fn take_errors(&self) -> Vec<(BrickKey, StoreError)> {
        std::mem::take(&mut self.shared.lock().errors)
    }
}

fn serve(shared: &Shared) {
    loop {
        let key = {
            let mut s = shared.lock();
            loop {
                if s.shutdown {
                    return;
                }
                match s.heap.pop() {
                    Some(q) if s.queued.get(&q.key).is_some_and(|e| e.0 == q.seq) => {
                        s.queued.remove(&q.key);
                        s.in_flight += 1;
                        break q.key;
                    }
                    Some(_) => continue, // superseded by a better entry
                    None => s = shared.work.wait(s).unwrap_or_else(|p| p.into_inner()),
                }
            }
        };
        let result = shared.store.brick(key).map(|b| {
            if let Some(f) = &shared.prepare {
                f(&b);
            }
        });
        let mut s = shared.lock();
        s.in_flight -= 1;
        s.served += 1;
        match result {
            Ok(()) => s.completed.push(key),
            Err(e) => s.errors.push((key, e)),
        }
        shared.progress.notify_all();
        if s.queued.is_empty() && s.in_flight == 0 {
            shared.idle.notify_all();
        }
    }
}

impl Drop for Prefetcher {
    fn drop(&mut self) {
        self.shared.lock().shutdown = true;
        self.shared.work.notify_all();
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}
