//! Brick rows out: gather each payload (apron clamped at the border) on the building thread, then
//! find its range and uniformity, count its histogram and encode it in tasks that run on the
//! worker threads while the build goes on. Results come back in any order and are handed to the
//! writer in the order their bricks were gathered (the order of `data.bin`), so the store's bytes
//! do not depend on scheduling. The bricks between gathering and the writer are bounded
//! ([`in_flight_bricks`]), and the building thread runs pending tasks itself while it waits.

use std::collections::BTreeMap;
use std::sync::Arc;

use super::*;

/// What every encode task reads.
pub(super) struct Shared {
    pub(super) layout: Layout,
    pub(super) hists: LocalHists,
    pub(super) shuffle: bool,
    /// Encoded payload buffers the writer handed back, for reuse.
    pub(super) pool: crossbeam_channel::Receiver<Vec<u8>>,
}

/// A finished encode task: the records and payloads of its bricks, in order.
struct Done {
    seq: u64,
    level: u32,
    bricks: usize,
    out: Result<Vec<(BrickRecord, Payload)>>,
    /// The gather buffers, for reuse.
    gather: Vec<Vec<u64>>,
    seconds: f64,
}

/// Per-level totals of the bricks handed to the writer.
#[derive(Clone, Copy, Default)]
struct Tally {
    uniform: u64,
    payload_bytes: u64,
    error_max: f64,
    unbounded: u64,
    seconds: f64,
}

/// The build's encoder: hands gathered bricks to tasks and their results, in gathering order, to
/// the writer.
pub(super) struct Encoder {
    /// Taken back at the end (see [`Ctx::finish_encoding`]).
    shared: Option<Arc<Shared>>,
    done_tx: crossbeam_channel::Sender<Done>,
    done_rx: crossbeam_channel::Receiver<Done>,
    next_seq: u64,
    next_out: u64,
    pending: BTreeMap<u64, Done>,
    /// Bricks gathered and not yet handed to the writer, and their bound.
    in_flight: usize,
    limit: usize,
    /// Bricks gathered at once and bricks per task.
    chunk: usize,
    per_task: usize,
    /// One thread: tasks run where they are submitted.
    inline: bool,
    free: Vec<Vec<u64>>,
    /// The task being filled: keys, accumulators and gathered payloads of its bricks.
    open: (Vec<BrickKey>, Vec<Option<Acc>>, Vec<Vec<u64>>),
    tally: Vec<Tally>,
}

impl Encoder {
    /// An encoder that keeps at most `in_flight` bricks between gathering and the writer (see
    /// [`memory_plan`]).
    pub(super) fn new(
        shared: Shared,
        levels: usize,
        threads: usize,
        payload_bytes: usize,
        in_flight: usize,
    ) -> Self {
        let (done_tx, done_rx) = crossbeam_channel::unbounded();
        let (chunk, per_task) = task_sizes(threads, payload_bytes);
        // A small budget gathers and encodes fewer bricks at a time.
        let limit = in_flight.max(1);
        let chunk = chunk.min(limit);
        let per_task = per_task.min(chunk);
        Encoder {
            shared: Some(Arc::new(shared)),
            done_tx,
            done_rx,
            next_seq: 0,
            next_out: 0,
            pending: BTreeMap::new(),
            in_flight: 0,
            limit,
            chunk,
            per_task,
            inline: threads <= 1,
            free: Vec::new(),
            open: Default::default(),
            tally: vec![Tally::default(); levels],
        }
    }

    /// Adds gathered bricks (`bufs` holds their payloads, one each) to the task being filled;
    /// a full task starts encoding. Small bricks of consecutive rows (a thin volume has one per
    /// row) share a task.
    fn add<T: Scalar>(
        &mut self,
        keys: &[BrickKey],
        accs: impl Iterator<Item = Option<Acc>>,
        bufs: Vec<Vec<u64>>,
    ) {
        self.in_flight += keys.len();
        for ((&key, acc), buf) in keys.iter().zip(accs).zip(bufs) {
            self.open.0.push(key);
            self.open.1.push(acc);
            self.open.2.push(buf);
            if self.open.0.len() >= self.per_task {
                self.flush::<T>();
            }
        }
    }

    /// Starts encoding the task being filled, if it holds any brick; says whether it did.
    fn flush<T: Scalar>(&mut self) -> bool {
        if self.open.0.is_empty() {
            return false;
        }
        let (keys, accs, bufs) = std::mem::take(&mut self.open);
        let done = Done {
            seq: self.next_seq,
            level: keys[0].level,
            bricks: keys.len(),
            out: Ok(Vec::new()),
            gather: bufs,
            seconds: 0.0,
        };
        self.next_seq += 1;
        let shared = self.shared.as_ref().expect("encoder open during the build");
        if self.inline {
            let d = run_task::<T>(shared, done, &keys, &accs);
            self.pending.insert(d.seq, d);
            return true;
        }
        let shared = Arc::clone(shared);
        let tx = self.done_tx.clone();
        rayon::spawn_fifo(move || {
            let d = run_task::<T>(&shared, done, &keys, &accs);
            // Drop the shared state before reporting, so that once every task has reported
            // the encoder holds the only reference.
            drop(shared);
            let _ = tx.send(d);
        });
        true
    }

    /// Gather buffers for `n` bricks.
    fn buffers(&mut self, n: usize) -> Vec<Vec<u64>> {
        let keep = self.free.len().saturating_sub(n);
        let mut bufs = self.free.split_off(keep);
        bufs.resize_with(n, Vec::new);
        bufs
    }
}

/// Encodes the gathered bricks of one task; panics become errors.
fn run_task<T: Scalar>(
    shared: &Shared,
    mut d: Done,
    keys: &[BrickKey],
    accs: &[Option<Acc>],
) -> Done {
    let t = Instant::now();
    let work = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| -> Result<_> {
        let lay = &shared.layout;
        let mut out = Vec::with_capacity(keys.len());
        for ((&key, &acc), buf) in keys.iter().zip(accs).zip(&d.gather) {
            let (mut rec, payload, hist) = encode_payload::<T>(buf, key, acc, shared);
            rec.level = key.level;
            if let Some(h) = hist {
                let dense = lay.level(0).and_then(|s| s.dense_index(rec.coord));
                shared.hists.put(dense.expect("level-0 brick"), &h)?;
            }
            out.push((rec, payload));
        }
        Ok(out)
    }));
    d.out = work.unwrap_or_else(|_| {
        Err(StoreError::Invalid(
            "an encode task panicked; this is a bug".into(),
        ))
    });
    d.seconds = t.elapsed().as_secs_f64();
    d
}

/// Bricks gathered at once (a chunk, whose payloads the gather reads in source order) and bricks
/// per encode task (about 256 KiB of payload, so small bricks do not pay a task each).
pub(super) fn task_sizes(threads: usize, payload_bytes: usize) -> (usize, usize) {
    let per_task = ((256 << 10) / payload_bytes.max(1)).clamp(1, 256);
    let chunk = (CHUNK_BRICKS * threads.max(1)).div_ceil(per_task) * per_task;
    (chunk, per_task)
}

/// The most bricks between gathering and the writer: two chunks (one being encoded while the
/// next is gathered) and one task more per thread (results waiting for an earlier one).
pub(super) fn in_flight_bricks(threads: usize, payload_bytes: usize) -> usize {
    let (chunk, per_task) = task_sizes(threads, payload_bytes);
    2 * chunk + threads.max(1) * per_task
}

impl Ctx<'_> {
    /// Hands finished tasks, in gathering order, to the writer until at most `until` bricks are
    /// in flight; while waiting, runs pending tasks on this thread.
    fn drain<T: Scalar>(&mut self, until: usize) -> Result<()> {
        loop {
            while let Ok(d) = self.enc.done_rx.try_recv() {
                self.enc.pending.insert(d.seq, d);
            }
            while let Some(d) = self.enc.pending.remove(&self.enc.next_out) {
                self.enc.next_out += 1;
                self.enc.in_flight -= d.bricks;
                self.enc.free.extend(d.gather);
                self.enc.tally[d.level as usize].seconds += d.seconds;
                for (mut rec, payload) in d.out? {
                    if rec.length > 0 {
                        rec.offset = self.data_offset;
                        self.data_offset += payload.bytes().len() as u64;
                        let tx = self.tx.as_ref().expect("writer open during build");
                        if tx.send(payload).is_err() {
                            // The writer stopped on an I/O error; the join reports it.
                            return Err(StoreError::Invalid("data writer stopped".into()));
                        }
                    }
                    self.enc.tally[rec.level as usize].add(&rec);
                    self.records.push(rec);
                }
            }
            if self.enc.in_flight <= until {
                return Ok(());
            }
            // Waiting for room: the bricks of the task being filled must be on their way (run
            // inline, they are done already: look again before blocking).
            if self.enc.flush::<T>() {
                continue;
            }
            match rayon::yield_now() {
                Some(rayon::Yield::Executed) => {}
                // Every task is running elsewhere: wait for one.
                _ => {
                    let d = self
                        .enc
                        .done_rx
                        .recv()
                        .map_err(|_| StoreError::Invalid("encode tasks stopped".into()))?;
                    self.enc.pending.insert(d.seq, d);
                }
            }
        }
    }

    /// Waits for every brick to reach the writer, then returns the level-0 histograms to
    /// `self.hists` and adds the per-level totals to the summaries.
    pub(super) fn finish_encoding<T: Scalar>(&mut self, levels: &mut [Level<T>]) -> Result<()> {
        self.drain::<T>(0)?;
        debug_assert!(self.enc.pending.is_empty());
        for (lv, t) in levels.iter_mut().zip(&self.enc.tally) {
            let s = &mut lv.summary;
            s.uniform_bricks += t.uniform;
            s.payload_bytes += t.payload_bytes;
            s.error_max = s.error_max.max(t.error_max);
            s.unbounded_bricks += t.unbounded;
            s.encode_seconds += t.seconds;
        }
        // Every task has reported, and dropped its reference before reporting.
        let shared = self.enc.shared.take().expect("encoding finishes once");
        let shared = Arc::try_unwrap(shared).map_err(|_| {
            StoreError::Invalid("an encode task is still running; this is a bug".into())
        })?;
        self.hists = Some(shared.hists);
        Ok(())
    }
}

impl Tally {
    fn add(&mut self, rec: &BrickRecord) {
        if rec.is_uniform() {
            self.uniform += 1;
        }
        self.payload_bytes += rec.length as u64;
        if rec.error_max.is_finite() {
            self.error_max = self.error_max.max(rec.error_max as f64);
        } else if rec.error_max.is_infinite() {
            self.unbounded += 1;
        }
    }
}

/// Gathers brick row `lv.next_row` and hands its bricks to the encoder.
pub(super) fn emit_row<T: Scalar>(lv: &mut Level<T>, ctx: &mut Ctx) -> Result<()> {
    let t0 = Instant::now();
    let r = lv.next_row;
    let [nbx, nby, _] = lv.bricks;
    let accs: Option<Vec<Acc>> = if lv.l > 0 {
        let pos = lv.acc.iter().position(|(row, _)| *row == r);
        Some(
            pos.map(|p| lv.acc.remove(p).unwrap().1)
                .unwrap_or_else(|| vec![Acc::default(); nbx * nby]),
        )
    } else {
        None
    };
    let level = lv.l;
    let [dx, _, _] = lv.dims;
    // A spilled level reads each strip of one brick row in y back from its scratch file, then
    // gathers it; an in-memory level reads its ring directly, the whole row as one strip.
    let row_key = |by: usize| BrickKey::new(lv.l, [0, by as u32, r as u32]);
    let (z0, z1) = {
        let p = ctx.layout.payload(row_key(0));
        (p.lo[2], p.hi[2])
    };
    let mut words = lv
        .spill
        .as_mut()
        .map(|sp| std::mem::take(&mut sp.strip))
        .unwrap_or_default();
    let strips: Vec<(usize, usize)> = if lv.spill.is_some() {
        (0..nby).map(|by| (by, by + 1)).collect()
    } else {
        vec![(0, nby)]
    };
    let (chunk, limit) = (ctx.enc.chunk, ctx.enc.limit);
    for (by0, by1) in strips {
        let (y0, y1) = (
            ctx.layout.payload(row_key(by0)).lo[1],
            ctx.layout.payload(row_key(by1 - 1)).hi[1],
        );
        let row_len = dx;
        let strip_len = if lv.spill.is_some() {
            (z1 - z0) * (y1 - y0) * dx
        } else {
            0
        };
        words.resize((strip_len * std::mem::size_of::<T>()).div_ceil(8), 0);
        let strip: &mut [T] = &mut bytemuck::cast_slice_mut::<u64, T>(&mut words)[..strip_len];
        if let Some(sp) = &lv.spill {
            let per_z = (y1 - y0) * dx;
            for z in z0..z1 {
                let dst: &mut [u8] =
                    bytemuck::cast_slice_mut(&mut strip[(z - z0) * per_z..(z - z0 + 1) * per_z]);
                sp.read(z, y0 * dx * std::mem::size_of::<T>(), dst)?;
            }
        }
        let strip_ref: &[T] = strip;
        let ring = &lv.ring;
        let ring_z0 = lv.ring_z0;
        let spilled = lv.spill.is_some();
        let rows = move |z: usize, y: usize| -> &[T] {
            if spilled {
                let o = ((z - z0) * (y1 - y0) + (y - y0)) * row_len;
                &strip_ref[o..o + row_len]
            } else {
                &ring[z - ring_z0][y * row_len..(y + 1) * row_len]
            }
        };
        let (first, last) = (by0 * nbx, by1 * nbx);
        let mut start = first;
        while start < last {
            let end = (start + chunk).min(last);
            // Room for this chunk first: earlier bricks go to the writer as they finish.
            ctx.drain::<T>(limit.saturating_sub(end - start))?;
            let keys: Vec<BrickKey> = (start..end)
                .map(|bi| BrickKey::new(level, [(bi % nbx) as u32, (bi / nbx) as u32, r as u32]))
                .collect();
            let mut bufs = ctx.enc.buffers(keys.len());
            gather_payloads(&ctx.layout, &rows, &keys, &mut bufs);
            let task_accs = (start..end).map(|bi| accs.as_ref().map(|a| a[bi]));
            ctx.enc.add::<T>(&keys, task_accs, bufs);
            start = end;
        }
    }
    if let Some(sp) = lv.spill.as_mut() {
        sp.strip = words;
    }
    // Hand over what is done; keep going while the rest encodes.
    ctx.drain::<T>(usize::MAX)?;
    let gathered = t0.elapsed().as_secs_f64();
    ctx.enc.tally[level as usize].seconds += gathered;
    ctx.phases.encode += gathered;
    Ok(())
}

/// A warning when most of every level-0 payload is clamped copies of the border: an axis of the
/// volume shorter than the payload edge `B + 2A` (payloads are cubes). Says what it costs and
/// which brick edge would fit.
pub(super) fn clamped_payload_warning(layout: &Layout) -> Option<String> {
    let pe = layout.payload_edge();
    let dims = layout.grid().dims;
    // The most distinct voxels a payload can hold: min(d, B + 2A) along each axis.
    let distinct: f64 = dims.iter().map(|&d| d.min(pe) as f64 / pe as f64).product();
    if distinct >= 0.5 {
        return None;
    }
    let shape = layout.level(0)?;
    let payload_voxels = shape.brick_count() as f64 * layout.payload_voxels() as f64;
    let voxels: f64 = dims.iter().map(|&d| d as f64).product();
    let thin = dims.iter().copied().min().unwrap_or(1);
    let suggest = thin.next_power_of_two().clamp(4, layout.brick());
    let advice = if suggest < layout.brick() {
        // The payload voxels at level 0 with the smaller brick edge (and the apron it allows).
        let pe2 = payload_edge(suggest, layout.apron().min(suggest / 2)) as f64;
        let bricks: f64 = dims.iter().map(|&d| d.div_ceil(suggest) as f64).product();
        format!(
            "; a brick edge of {suggest} would store about {:.0}× fewer",
            payload_voxels / (bricks * pe2 * pe2 * pe2)
        )
    } else {
        String::new()
    };
    let kept = 100.0 * distinct;
    Some(format!(
        "the volume is {}×{}×{} voxels but payloads are {pe}³ (brick edge {} plus an apron of \
         {} on each side): at most {kept:.prec$}% of a level-0 payload is distinct voxels, the \
         rest clamped copies of the border, so level 0 stores {:.0}× as many voxels as the \
         volume has, and the build gathers, compresses and writes them all{advice}",
        dims[0],
        dims[1],
        dims[2],
        layout.brick(),
        layout.apron(),
        payload_voxels / voxels,
        prec = if kept < 1.0 { 2 } else { 0 },
    ))
}

/// Rounds a non-negative f64 bound up to the next f32 (a bound must never shrink in conversion).
pub(super) fn f32_up(v: f64) -> f32 {
    let f = v as f32;
    if (f as f64) < v {
        f32::from_bits(f.to_bits() + 1)
    } else {
        f
    }
}

thread_local! {
    // The shuffle buffer of each worker.
    static SCRATCH: std::cell::RefCell<Vec<u8>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Gathers the payloads of the bricks at `coords` (apron clamped at the border) into `bufs`, one
/// buffer per brick. Each task takes one payload z-plane of every brick and, row by row, copies the
/// segments of all bricks that share a source row one after the other: the source is read in
/// order, which the hardware prefetches, instead of in short rows brick by brick.
pub(super) fn gather_payloads<'r, T: Scalar>(
    layout: &Layout,
    rows: &(dyn Fn(usize, usize) -> &'r [T] + Sync + 'r),
    keys: &[BrickKey],
    bufs: &mut Vec<Vec<u64>>,
) {
    let pe = layout.payload_edge();
    let Some(&first) = keys.first() else {
        return;
    };
    let [dx, dy, dz] = layout
        .level(first.level as usize)
        .expect("level exists")
        .dims;
    let coords: Vec<[i64; 3]> = keys.iter().map(|&k| layout.payload_origin(k)).collect();
    let words = (pe * pe * pe * std::mem::size_of::<T>()).div_ceil(8);
    if bufs.len() < coords.len() {
        bufs.resize_with(coords.len(), Vec::new);
    }
    // Plane k of brick b at k·n + b: one allocation per call, not one per plane.
    let n = coords.len();
    let mut planes: Vec<Option<&mut [T]>> = (0..pe * n).map(|_| None).collect();
    for (b, buf) in bufs.iter_mut().take(n).enumerate() {
        buf.resize(words, 0);
        let payload: &mut [T] = &mut bytemuck::cast_slice_mut::<u64, T>(buf)[..pe * pe * pe];
        for (k, plane) in payload.chunks_mut(pe * pe).enumerate() {
            planes[k * n + b] = Some(plane);
        }
    }
    let clamp = |v: i64, d: usize| v.clamp(0, d as i64 - 1) as usize;
    // Rows and planes clamped onto the same source row or slice as the previous one (the apron
    // at the border; every row of a thin volume) are copies of it, made after the first one by
    // doubling memcpys instead of row by row. The bricks of one call share their z-range.
    let oz = coords[0][2];
    let same_z = |k: usize| k > 0 && clamp(oz + k as i64, dz) == clamp(oz + k as i64 - 1, dz);
    planes.par_chunks_mut(n).enumerate().for_each(|(k, ps)| {
        if same_z(k) {
            return;
        }

        let z = clamp(oz + k as i64, dz);
        for j in 0..pe {
            for (plane, o) in ps.iter_mut().zip(&coords) {
                let plane = plane.as_deref_mut().expect("every plane is set");
                debug_assert_eq!(o[2], oz);
                let y = clamp(o[1] + j as i64, dy);
                if j > 0 && y == clamp(o[1] + j as i64 - 1, dy) {
                    continue;
                }
                let row = rows(z, y);
                let dst = &mut plane[j * pe..(j + 1) * pe];
                // Voxels before x = 0 and from x = dx on repeat the edge; the rest is one copy.
                let ox = o[0];
                let left = ((-ox).max(0) as usize).min(pe);
                let x0 = ox.max(0) as usize;
                let mid = dx.saturating_sub(x0).min(pe - left);
                dst[..left].fill(row[0]);
                dst[left..left + mid].copy_from_slice(&row[x0..x0 + mid]);
                dst[left + mid..].fill(row[dx - 1]);
            }
        }
        for (plane, o) in ps.iter_mut().zip(&coords) {
            let plane = plane.as_deref_mut().expect("every plane is set");
            let same_y =
                |j: usize| j > 0 && clamp(o[1] + j as i64, dy) == clamp(o[1] + j as i64 - 1, dy);
            replicate_runs(plane, pe, pe, same_y);
        }
    });
    for buf in bufs.iter_mut().take(coords.len()) {
        let payload: &mut [T] = &mut bytemuck::cast_slice_mut::<u64, T>(buf)[..pe * pe * pe];
        replicate_runs(payload, pe * pe, pe, same_z);
    }
}

/// Fills every item `i` of `v` (items of `len` elements, `count` of them) for which `same(i)`
/// with a copy of item `i − 1`, each run from its first item by doubling copies.
fn replicate_runs<T: Copy>(v: &mut [T], len: usize, count: usize, same: impl Fn(usize) -> bool) {
    let mut i = 1;
    while i < count {
        if !same(i) {
            i += 1;
            continue;
        }
        let start = i - 1;
        let mut end = i + 1;
        while end < count && same(end) {
            end += 1;
        }
        // Items start..i are done; double them until end.
        while i < end {
            let n = (i - start).min(end - i);
            v.copy_within(start * len..(start + n) * len, i * len);
            i += n;
        }
    }
}

/// Range, flags, error statistics and the encoded payload of one gathered brick (`pe`³ voxels).
pub(super) fn encode_payload<T: Scalar>(
    words: &[u64],
    key: BrickKey,
    acc: Option<Acc>,
    shared: &Shared,
) -> (BrickRecord, Payload, Option<LocalHist>) {
    let lay = &shared.layout;
    let (pe, shuffle, pool) = (lay.payload_edge(), shared.shuffle, &shared.pool);
    // Level 0 counts the histogram of the core (payload-local box).
    let core = (key.level == 0).then(|| {
        let p = BrickPlace::new(lay, key).expect("brick of the layout");
        (p.core_lo, p.core_hi)
    });
    let distinct = distinct_box(lay, key);
    SCRATCH.with(|s| {
        let shuf = &mut *s.borrow_mut();
        let size = std::mem::size_of::<T>();
        let raw: &[u8] = &bytemuck::cast_slice::<u64, u8>(words)[..pe * pe * pe * size];
        let payload: &[T] = bytemuck::cast_slice(raw);
        let mut rec = BrickRecord::empty(key.level, key.coord);
        // One typed pass over the payload's distinct voxels (the rest are clamped copies of
        // them): its range (NaN skipped) and whether it holds NaN.
        let (prange, pnan) = box_range(payload, pe, distinct);
        // Level 0: the core's fine histogram (see `hist`); coarse levels sum them at the end.
        let hist = core.map(|c| {
            let n: usize = (0..3).map(|a| c.1[a] - c.0[a]).product();
            match prange {
                Some((a, b)) if a == b && !pnan => LocalHist::uniform(a.to_f64(), n as u32),
                _ => LocalHist::count(payload, pe, c, prange),
            }
        });
        // Footprint statistics: the payload itself at level 0, the accumulators above.
        let (lo, hi, nan, err, rms) = match acc {
            None => match prange {
                Some((a, b)) => (a.to_f64(), b.to_f64(), pnan, 0.0, 0.0),
                None => (f64::INFINITY, f64::NEG_INFINITY, true, 0.0, 0.0),
            },
            Some(a) => {
                let inf = a.min.is_infinite() || a.max.is_infinite();
                let rms = if a.count > 0.0 {
                    (a.sq / a.count).sqrt()
                } else {
                    0.0
                };
                (
                    a.min,
                    a.max,
                    pnan || a.nan || a.min > a.max,
                    if inf { f64::INFINITY } else { a.err },
                    rms,
                )
            }
        };
        // An all-NaN footprint has the empty range (+inf, −inf), which is no infinite voxel.
        let inf = lo <= hi && (lo.is_infinite() || hi.is_infinite());
        if lo > hi {
            rec.flags |= flags::ALL_NAN;
            rec.min = f32::NAN;
            rec.max = f32::NAN;
            rec.error_max = f32::NAN;
        } else {
            rec.min = lo as f32;
            rec.max = hi as f32;
            rec.error_max = f32_up(err);
        }
        rec.error_rms = rms as f32;
        if nan {
            rec.flags |= flags::HAS_NAN;
        }
        if inf {
            rec.flags |= flags::HAS_INF;
        }
        let bytes: &[u8] = raw;
        // Uniform means equal bits everywhere (so -0.0 next to +0.0, or NaNs of different payloads,
        // are kept as data). Only a payload whose range is one value can be uniform.
        let maybe_uniform = match prange {
            Some((a, b)) => a == b,
            None => true,
        };
        let first = &bytes[..size];
        // Integers whose range is one value are one bit pattern; f32 words are compared as such.
        let uniform = maybe_uniform
            && (T::TYPE != ScalarType::F32 || {
                let w: &[u32] = bytemuck::cast_slice(payload);
                w.iter().all(|&x| x == w[0])
            });
        if uniform {
            rec.flags |= flags::UNIFORM;
            // f32 voxels keep their exact bits (a round trip through f64 would quiet a signalling
            // NaN); integer values are exact in f32.
            rec.uniform_value = if size == 4 {
                f32::from_ne_bytes(first.try_into().expect("4 bytes"))
            } else {
                payload[0].to_f64() as f32
            };
            return (rec, Payload::default(), hist);
        }
        // Encode straight into a buffer the writer handed back: no copy of the payload.
        let mut buf = pool.try_recv().unwrap_or_default();
        let (len, lz4) = encode_into(bytes, size, shuffle, shuf, &mut buf);
        if shuffle && size > 1 {
            rec.flags |= flags::SHUFFLED;
        }
        if !lz4 {
            rec.flags |= flags::STORED;
        }
        let payload = Payload { buf, len };
        rec.length = len as u32;
        rec.checksum = xxhash_rust::xxh3::xxh3_64(payload.bytes());
        (rec, payload, hist)
    })
}

/// An encoded payload: the first `len` bytes of a reused buffer, which keeps its full length
/// between uses so that encoding never zero-fills it again.
#[derive(Default)]
pub(super) struct Payload {
    buf: Vec<u8>,
    len: usize,
}

impl Payload {
    pub(super) fn bytes(&self) -> &[u8] {
        &self.buf[..self.len]
    }

    /// The buffer, for reuse.
    pub(super) fn into_buffer(self) -> Vec<u8> {
        self.buf
    }
}

/// [`codec::encode`] into a reused buffer that keeps its length: the same bytes (byte-shuffled
/// if asked, LZ4, stored when LZ4 does not make it smaller) without zero-filling the output on
/// every call, as growing a `Vec`'s length does. Returns the length and whether it is LZ4.
fn encode_into(
    raw: &[u8],
    size: usize,
    shuffle: bool,
    scratch: &mut Vec<u8>,
    out: &mut Vec<u8>,
) -> (usize, bool) {
    let max = lz4_flex::block::get_maximum_output_size(raw.len());
    let input: &[u8] = if shuffle && size > 1 {
        if scratch.len() < raw.len() {
            scratch.resize(raw.len(), 0);
        }
        shuffle_bytes(raw, size, &mut scratch[..raw.len()]);
        &scratch[..raw.len()]
    } else {
        raw
    };
    if out.len() < max {
        out.resize(max, 0);
    }
    let n = lz4_flex::block::compress_into(input, &mut out[..max])
        .expect("output sized by get_maximum_output_size");
    if n < input.len() {
        (n, true)
    } else {
        out[..input.len()].copy_from_slice(input);
        (input.len(), false)
    }
}

/// [`codec::shuffle`], 16 two-byte elements at a time in SSE2 where it can.
fn shuffle_bytes(src: &[u8], size: usize, dst: &mut [u8]) {
    #[cfg(target_arch = "x86_64")]
    if size == 2 {
        return sse2::shuffle2(src, dst);
    }
    codec::shuffle(src, size, dst)
}

/// The byte shuffle of two-byte elements in SSE2 (part of x86_64): the low bytes of 16 elements
/// with one `packuswb`, the high bytes with another.
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod sse2 {
    use std::arch::x86_64::*;

    pub(super) fn shuffle2(src: &[u8], dst: &mut [u8]) {
        let n = src.len() / 2;
        let (lo, hi) = dst[..2 * n].split_at_mut(n);
        let blocks = n / 16;
        // The bounds of every access below.
        assert!(src.len() >= 32 * blocks && lo.len() >= 16 * blocks && hi.len() >= 16 * blocks);
        // SAFETY: block b reads src[32b..32b + 32] and writes lo[16b..16b + 16] and
        // hi[16b..16b + 16], in bounds by the assert; all loads and stores are unaligned. SSE2 is
        // part of x86_64.
        unsafe {
            let mask = _mm_set1_epi16(0xff);
            for b in 0..blocks {
                let p = src.as_ptr().add(32 * b).cast::<__m128i>();
                let (v0, v1) = (_mm_loadu_si128(p), _mm_loadu_si128(p.add(1)));
                let l = _mm_packus_epi16(_mm_and_si128(v0, mask), _mm_and_si128(v1, mask));
                let h = _mm_packus_epi16(_mm_srli_epi16::<8>(v0), _mm_srli_epi16::<8>(v1));
                _mm_storeu_si128(lo.as_mut_ptr().add(16 * b).cast(), l);
                _mm_storeu_si128(hi.as_mut_ptr().add(16 * b).cast(), h);
            }
        }
        for i in 16 * blocks..n {
            lo[i] = src[2 * i];
            hi[i] = src[2 * i + 1];
        }
    }

    /// Min and max of a non-empty slice of i16 (or, `unsigned`, u16) bits, 16 at a time with
    /// `pminsw`/`pmaxsw` (u16 biased by −2^15 through the signed lanes).
    pub(super) fn range16(v: &[u16], unsigned: bool) -> (u16, u16) {
        let bias = if unsigned { 0x8000u16 } else { 0 };
        let key = |x: u16| (x ^ bias) as i16;
        let (mut lo, mut hi) = (key(v[0]), key(v[0]));
        let blocks = v.len() / 16;
        // SAFETY: block b reads v[16b..16b + 16], in bounds as 16·blocks ≤ v.len(); unaligned
        // loads and plain stores to local arrays. SSE2 is part of x86_64.
        unsafe {
            let b = _mm_set1_epi16(bias as i16);
            let (mut l, mut h) = (_mm_set1_epi16(lo), _mm_set1_epi16(lo));
            for i in 0..blocks {
                let p = v.as_ptr().add(16 * i).cast::<__m128i>();
                let (x, y) = (
                    _mm_xor_si128(_mm_loadu_si128(p), b),
                    _mm_xor_si128(_mm_loadu_si128(p.add(1)), b),
                );
                l = _mm_min_epi16(l, _mm_min_epi16(x, y));
                h = _mm_max_epi16(h, _mm_max_epi16(x, y));
            }
            let (mut ls, mut hs) = ([0i16; 8], [0i16; 8]);
            _mm_storeu_si128(ls.as_mut_ptr().cast(), l);
            _mm_storeu_si128(hs.as_mut_ptr().cast(), h);
            lo = ls.into_iter().fold(lo, i16::min);
            hi = hs.into_iter().fold(hi, i16::max);
        }
        for &x in &v[16 * blocks..] {
            lo = lo.min(key(x));
            hi = hi.max(key(x));
        }
        ((lo as u16) ^ bias, (hi as u16) ^ bias)
    }
}

/// The payload box (payload-local `[lo, hi)`) outside which every voxel is a clamped copy of one
/// inside: the part of the payload within the level.
pub(super) fn distinct_box(layout: &Layout, key: BrickKey) -> ([usize; 3], [usize; 3]) {
    let pe = layout.payload_edge() as i64;
    let o = layout.payload_origin(key);
    let d = layout.level(key.level as usize).expect("level exists").dims;
    let lo = std::array::from_fn(|a| (-o[a]).clamp(0, pe - 1) as usize);
    let hi = std::array::from_fn(|a| (d[a] as i64 - o[a]).clamp(lo[a] as i64 + 1, pe) as usize);
    (lo, hi)
}

/// [`typed_range`] of the voxels of a box of a payload of edge `pe`, in as few contiguous runs
/// as the box allows.
fn box_range<T: Scalar>(
    v: &[T],
    pe: usize,
    (lo, hi): ([usize; 3], [usize; 3]),
) -> (Option<(T, T)>, bool) {
    let mut acc: (Option<(T, T)>, bool) = (None, false);
    let mut add = |run: &[T]| {
        let (r, nan) = typed_range(run);
        acc.1 |= nan;
        acc.0 = match (acc.0, r) {
            (Some((a, b)), Some((c, d))) => {
                Some((if c < a { c } else { a }, if d > b { d } else { b }))
            }
            (x, None) => x,
            (None, y) => y,
        };
    };
    let full = |a: usize| lo[a] == 0 && hi[a] == pe;
    if full(0) && full(1) {
        add(&v[lo[2] * pe * pe..hi[2] * pe * pe]);
    } else if full(0) {
        for k in lo[2]..hi[2] {
            add(&v[(k * pe + lo[1]) * pe..(k * pe + hi[1]) * pe]);
        }
    } else {
        for k in lo[2]..hi[2] {
            for j in lo[1]..hi[1] {
                let row = (k * pe + j) * pe;
                add(&v[row + lo[0]..row + hi[0]]);
            }
        }
    }
    acc
}

/// Min and max of the non-NaN values (`None` when all are NaN) and whether any is NaN.
pub(super) fn typed_range<T: Scalar>(v: &[T]) -> (Option<(T, T)>, bool) {
    // Integers: plain min/max, which the compiler vectorizes.
    fn ints<I: Ord + Copy + bytemuck::Pod, T: Scalar>(v: &[T]) -> (Option<(T, T)>, bool) {
        let w: &[I] = bytemuck::cast_slice(v);
        let back = |x: I| bytemuck::cast_slice::<I, T>(std::slice::from_ref(&x))[0];
        let Some(&first) = w.first() else {
            return (None, false);
        };
        let (lo, hi) = w
            .iter()
            .fold((first, first), |(lo, hi), &x| (lo.min(x), hi.max(x)));
        (Some((back(lo), back(hi))), false)
    }
    // 16-bit voxels (most of the payloads) in SSE2 lanes.
    #[cfg(target_arch = "x86_64")]
    if matches!(T::TYPE, ScalarType::U16 | ScalarType::I16) && !v.is_empty() {
        let bits: &[u16] = bytemuck::cast_slice(v);
        let (lo, hi) = sse2::range16(bits, T::TYPE == ScalarType::U16);
        let back = |x: u16| bytemuck::cast::<u16, T>(x);
        return (Some((back(lo), back(hi))), false);
    }
    match T::TYPE {
        ScalarType::U8 => return ints::<u8, T>(v),
        ScalarType::U16 => return ints::<u16, T>(v),
        ScalarType::I16 => return ints::<i16, T>(v),
        ScalarType::F32 => {}
    }
    let nan = T::TYPE == ScalarType::F32 && v.iter().any(|x| x.is_nan());
    let mut it = v.iter().copied().filter(|x| !x.is_nan());
    let Some(first) = it.next() else {
        return (None, nan);
    };
    let (lo, hi) = it.fold((first, first), |(lo, hi), x| {
        (if x < lo { x } else { lo }, if x > hi { x } else { hi })
    });
    (Some((lo, hi)), nan)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bytes(n: usize, seed: u64, spread: u64) -> Vec<u8> {
        let mut x = seed | 1;
        (0..n)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                (x % spread) as u8
            })
            .collect()
    }

    #[test]
    fn encode_into_writes_what_codec_encode_writes() {
        // Compressible, incompressible (stored) and tiny inputs, shuffled or not, into buffers
        // reused from longer and shorter payloads.
        let mut out = Vec::new();
        let (mut s1, mut s2) = (Vec::new(), Vec::new());
        for (n, spread) in [
            (0, 1),
            (2, 256),
            (34, 3),
            (4096, 256),
            (70000, 4),
            (70000, 256),
            (10, 256),
        ] {
            for size in [1, 2, 4] {
                let raw = bytes(n - n % size, n as u64 + size as u64, spread);
                for shuffle in [false, true] {
                    let mut want = Vec::new();
                    let lz4 = codec::encode(&raw, size, shuffle, &mut s1, &mut want);
                    let (len, got_lz4) = encode_into(&raw, size, shuffle, &mut s2, &mut out);
                    assert_eq!(
                        (&out[..len], got_lz4),
                        (&want[..], lz4),
                        "{n} {size} {shuffle}"
                    );
                }
            }
        }
    }

    #[test]
    fn simd_shuffle_and_range_equal_the_plain_ones() {
        for n in [0usize, 1, 2, 15, 16, 17, 31, 32, 33, 100, 1000] {
            let raw = bytes(2 * n, n as u64, 256);
            let (mut a, mut b) = (vec![0u8; 2 * n], vec![0u8; 2 * n]);
            codec::shuffle(&raw, 2, &mut a);
            shuffle_bytes(&raw, 2, &mut b);
            assert_eq!(a, b, "{n}");
            if n == 0 {
                continue;
            }
            let i: &[i16] = bytemuck::cast_slice(&raw);
            let u: &[u16] = bytemuck::cast_slice(&raw);
            let want_i = (*i.iter().min().unwrap(), *i.iter().max().unwrap());
            let want_u = (*u.iter().min().unwrap(), *u.iter().max().unwrap());
            assert_eq!(typed_range(i), (Some(want_i), false), "{n}");
            assert_eq!(typed_range(u), (Some(want_u), false), "{n}");
        }
        // The extremes of both types.
        let e: Vec<i16> = vec![0, i16::MIN, i16::MAX, -1, 1];
        assert_eq!(typed_range(&e).0, Some((i16::MIN, i16::MAX)));
        let e: Vec<u16> = vec![7; 40]
            .into_iter()
            .chain([0, u16::MAX, 32768, 32767])
            .collect();
        assert_eq!(typed_range(&e).0, Some((0, u16::MAX)));
    }
}
