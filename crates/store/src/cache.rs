//! `BrickCache`: decoded bricks under a strict byte budget, CLOCK eviction, sharded locks, one
//! decode per brick at a time, counters.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};

use crate::brick::Brick;
use crate::error::Result;
use crate::layout::BrickKey;

const MAX_SHARDS: usize = 16;

struct Slot {
    key: BrickKey,
    brick: Arc<Brick>,
    referenced: bool,
}

/// A decode in progress: threads that want the same brick wait for its result instead of decoding
/// it again.
#[derive(Default)]
struct Flight {
    result: Mutex<Option<Result<Arc<Brick>>>>,
    done: Condvar,
}

#[derive(Default)]
struct Shard {
    slots: Vec<Option<Slot>>,
    map: HashMap<BrickKey, usize>,
    free: Vec<usize>,
    hand: usize,
    bytes: u64,
    loading: HashMap<BrickKey, Arc<Flight>>,
}

/// Counters of a [`BrickCache`] (monotonic except `resident_bytes` and `resident_bricks`).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct CacheStats {
    /// Lookups that found the brick resident.
    pub hits: u64,
    /// Lookups that did not.
    pub misses: u64,
    /// Misses that waited for another thread's decode of the same brick instead of decoding it.
    pub shared_decodes: u64,
    /// Bricks dropped to make room.
    pub evictions: u64,
    /// Bytes of all bricks ever inserted.
    pub inserted_bytes: u64,
    /// Bytes of the bricks resident now (never above `budget_bytes`).
    pub resident_bytes: u64,
    /// Bricks resident now.
    pub resident_bricks: u64,
    /// The byte budget.
    pub budget_bytes: u64,
}

impl CacheStats {
    /// Hits over lookups (0 before the first lookup).
    pub fn hit_rate(&self) -> f64 {
        let total = self.hits + self.misses;
        if total == 0 {
            0.0
        } else {
            self.hits as f64 / total as f64
        }
    }
}

/// A concurrent cache of decoded bricks keyed by [`BrickKey`], filled through
/// [`crate::Store::brick`] and the [`crate::Prefetcher`].
///
/// The budget is strict: the budget is split evenly over up to 16 shards (a power of two; fewer
/// when it holds only a few bricks, so each shard holds at least four), each guarded by its own mutex and evicting by
/// CLOCK (second chance) until its share fits, and a brick larger than a share is handed out
/// without being kept. A miss decodes outside the lock; a second thread asking for the same brick
/// meanwhile waits for that decode. Bricks are handed out as `Arc`, so an evicted brick stays valid
/// for whoever still holds it (that memory is the holder's, outside the budget).
pub struct BrickCache {
    shards: Vec<Mutex<Shard>>,
    shard_budget: u64,
    budget: u64,
    hits: AtomicU64,
    misses: AtomicU64,
    shared: AtomicU64,
    evictions: AtomicU64,
    inserted: AtomicU64,
    resident: AtomicU64,
    count: AtomicU64,
}

impl BrickCache {
    /// A cache of `budget_bytes` for bricks of about `brick_bytes` each.
    pub(crate) fn new(budget_bytes: u64, brick_bytes: u64) -> Self {
        // A power of two, so picking a shard is a mask (a division would cost more than the
        // lookup it serves).
        let fit = (budget_bytes / (4 * brick_bytes.max(1))).clamp(1, MAX_SHARDS as u64);
        let shards = 1u64 << fit.ilog2();
        BrickCache {
            shards: (0..shards).map(|_| Mutex::new(Shard::default())).collect(),
            shard_budget: budget_bytes / shards,
            budget: budget_bytes,
            hits: AtomicU64::new(0),
            misses: AtomicU64::new(0),
            shared: AtomicU64::new(0),
            evictions: AtomicU64::new(0),
            inserted: AtomicU64::new(0),
            resident: AtomicU64::new(0),
            count: AtomicU64::new(0),
        }
    }

    fn shard(&self, key: &BrickKey) -> MutexGuard<'_, Shard> {
        let h = (key.coord[0] as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15)
            ^ (key.coord[1] as u64).wrapping_mul(0xc2b2_ae3d_27d4_eb4f)
            ^ (key.coord[2] as u64).wrapping_mul(0x1656_67b1_9e37_79f9)
            ^ (key.level as u64).wrapping_mul(0x27d4_eb2f_1656_67c5);
        let s = &self.shards[(h >> 32) as usize & (self.shards.len() - 1)];
        // A panic while a shard was held leaves consistent state (every update is a few
        // assignments), so a poisoned lock is taken over rather than spreading the panic.
        s.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The brick if resident (counts a hit or a miss and marks it recently used); never decodes.
    pub fn get(&self, key: &BrickKey) -> Option<Arc<Brick>> {
        let found = Self::touch(&mut self.shard(key), key);
        let counter = if found.is_some() {
            &self.hits
        } else {
            &self.misses
        };
        counter.fetch_add(1, Ordering::Relaxed);
        found
    }

    /// The brick if resident, marked recently used, without touching the counters.
    pub fn peek(&self, key: &BrickKey) -> Option<Arc<Brick>> {
        Self::touch(&mut self.shard(key), key)
    }

    fn touch(shard: &mut Shard, key: &BrickKey) -> Option<Arc<Brick>> {
        let &i = shard.map.get(key)?;
        let slot = shard.slots[i].as_mut().expect("mapped slot is occupied");
        slot.referenced = true;
        Some(slot.brick.clone())
    }

    /// Whether the brick is resident, without touching counters or its reference bit.
    pub fn contains(&self, key: &BrickKey) -> bool {
        self.shard(key).map.contains_key(key)
    }

    /// The resident brick, or the result of `load` (run by exactly one of the threads that ask for
    /// the same missing brick at once; the others wait for it), inserted.
    pub(crate) fn get_or_load(
        &self,
        key: BrickKey,
        load: impl FnOnce() -> Result<Brick>,
    ) -> Result<Arc<Brick>> {
        let flight = {
            let mut shard = self.shard(&key);
            if let Some(b) = Self::touch(&mut shard, &key) {
                self.hits.fetch_add(1, Ordering::Relaxed);
                return Ok(b);
            }
            self.misses.fetch_add(1, Ordering::Relaxed);
            match shard.loading.get(&key) {
                Some(f) => Err(f.clone()),
                None => {
                    let f = Arc::new(Flight::default());
                    shard.loading.insert(key, f.clone());
                    Ok(f)
                }
            }
        };
        match flight {
            // Another thread decodes this brick: wait for its result.
            Err(f) => {
                self.shared.fetch_add(1, Ordering::Relaxed);
                let mut r = f.result.lock().unwrap_or_else(|p| p.into_inner());
                while r.is_none() {
                    r = f.done.wait(r).unwrap_or_else(|p| p.into_inner());
                }
                r.clone().expect("set before notify")
            }
            Ok(f) => {
                // Publishes an error if `load` panics, so no waiter hangs.
                struct Guard<'c> {
                    cache: &'c BrickCache,
                    key: BrickKey,
                    flight: Arc<Flight>,
                    armed: bool,
                }
                impl Drop for Guard<'_> {
                    fn drop(&mut self) {
                        if self.armed {
                            let e = crate::StoreError::Invalid(format!(
                                "decoding {} panicked",
                                self.key
                            ));
                            let _ = self.cache.publish(self.key, &self.flight, Err(e));
                        }
                    }
                }
                let mut guard = Guard {
                    cache: self,
                    key,
                    flight: f,
                    armed: true,
                };
                let loaded = load().map(Arc::new);
                guard.armed = false;
                self.publish(key, &guard.flight, loaded)
            }
        }
    }

    /// Ends a decode: inserts its brick, wakes the threads that wait for it.
    fn publish(
        &self,
        key: BrickKey,
        flight: &Flight,
        loaded: Result<Arc<Brick>>,
    ) -> Result<Arc<Brick>> {
        let r = {
            let mut shard = self.shard(&key);
            shard.loading.remove(&key);
            loaded.map(|b| self.insert_locked(&mut shard, key, b))
        };
        *flight.result.lock().unwrap_or_else(|p| p.into_inner()) = Some(r.clone());
        flight.done.notify_all();
        r
    }

    /// Inserts a decoded brick into its shard (locked), evicting by CLOCK until the shard's share
    /// of the budget holds it. A brick larger than the share is returned without being kept; an
    /// earlier insert of the same key wins.
    fn insert_locked(&self, shard: &mut Shard, key: BrickKey, brick: Arc<Brick>) -> Arc<Brick> {
        if let Some(&i) = shard.map.get(&key) {
            return shard.slots[i].as_ref().expect("occupied").brick.clone();
        }
        let size = brick.resident_bytes() as u64;
        if size > self.shard_budget {
            return brick;
        }
        // CLOCK: sweep, clearing reference bits, until the shard has room. Two full turns clear
        // every bit, so the loop ends.
        while shard.bytes + size > self.shard_budget {
            let n = shard.slots.len();
            let h = shard.hand % n;
            shard.hand = (h + 1) % n;
            let evict = match &mut shard.slots[h] {
                Some(slot) if slot.referenced => {
                    slot.referenced = false;
                    false
                }
                Some(_) => true,
                None => false,
            };
            if evict {
                let slot = shard.slots[h].take().expect("occupied");
                shard.map.remove(&slot.key);
                shard.free.push(h);
                let b = slot.brick.resident_bytes() as u64;
                shard.bytes -= b;
                self.resident.fetch_sub(b, Ordering::Relaxed);
                self.count.fetch_sub(1, Ordering::Relaxed);
                self.evictions.fetch_add(1, Ordering::Relaxed);
            }
        }
        // A new brick starts referenced: one that was prefetched survives a turn of the hand
        // before its first use.
        let slot = Slot {
            key,
            brick: brick.clone(),
            referenced: true,
        };
        let i = match shard.free.pop() {
            Some(i) => {
                shard.slots[i] = Some(slot);
                i
            }
            None => {
                shard.slots.push(Some(slot));
                shard.slots.len() - 1
            }
        };
        shard.map.insert(key, i);
        shard.bytes += size;
        self.resident.fetch_add(size, Ordering::Relaxed);
        self.count.fetch_add(1, Ordering::Relaxed);
        self.inserted.fetch_add(size, Ordering::Relaxed);
        brick
    }

    /// Drops every resident brick (counters other than residency are kept).
    pub fn clear(&self) {
        for s in &self.shards {
            let mut shard = s.lock().unwrap_or_else(|p| p.into_inner());
            self.resident.fetch_sub(shard.bytes, Ordering::Relaxed);
            self.count
                .fetch_sub(shard.map.len() as u64, Ordering::Relaxed);
            let loading = std::mem::take(&mut shard.loading);
            *shard = Shard {
                loading,
                ..Shard::default()
            };
        }
    }

    /// The counters now.
    pub fn stats(&self) -> CacheStats {
        CacheStats {
            hits: self.hits.load(Ordering::Relaxed),
            misses: self.misses.load(Ordering::Relaxed),
            shared_decodes: self.shared.load(Ordering::Relaxed),
            evictions: self.evictions.load(Ordering::Relaxed),
            inserted_bytes: self.inserted.load(Ordering::Relaxed),
            resident_bytes: self.resident.load(Ordering::Relaxed),
            resident_bricks: self.count.load(Ordering::Relaxed),
            budget_bytes: self.budget,
        }
    }

    /// The byte budget.
    pub fn budget(&self) -> u64 {
        self.budget
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::brick::{BrickData, BrickPlace};
    use crate::layout::Layout;

    fn brick(layout: &Layout, key: BrickKey, v: f32) -> Brick {
        let place = BrickPlace::new(layout, key).unwrap();
        Brick::new(
            place,
            brickvol_volume::ScalarType::U16,
            BrickData::Uniform(v),
        )
    }

    /// A second insert of a resident key keeps the first brick and counts its bytes once (the
    /// guard behind single-flight decoding).
    #[test]
    fn a_duplicate_insert_keeps_the_first() {
        let layout = Layout::new(brickvol_volume::Grid::new([16, 16, 16]), 8, 1, None);
        let cache = BrickCache::new(1 << 20, 64);
        let key = BrickKey::new(0, [1, 0, 0]);
        let a = cache
            .get_or_load(key, || Ok(brick(&layout, key, 1.0)))
            .unwrap();
        let b = {
            let mut shard = cache.shard(&key);
            cache.insert_locked(&mut shard, key, Arc::new(brick(&layout, key, 2.0)))
        };
        assert!(Arc::ptr_eq(&a, &b));
        let s = cache.stats();
        assert_eq!(
            (s.resident_bricks, s.resident_bytes, s.inserted_bytes),
            (1, 64, 64)
        );
        // A failed load is handed to the caller and leaves nothing behind.
        let other = BrickKey::new(0, [0, 1, 0]);
        let e = cache.get_or_load(other, || Err(crate::StoreError::NoSuchBrick(other)));
        assert!(matches!(e, Err(crate::StoreError::NoSuchBrick(_))));
        assert!(!cache.contains(&other));
        assert!(cache.shard(&other).loading.is_empty());
    }
}
