//! Brick rows out: gather each payload (apron clamped at the border), find its range and
//! uniformity, encode it and hand it to the writer.

use super::*;

/// Gathers, encodes and writes brick row `lv.next_row`.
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
    let shuffle = ctx.opts.shuffle;
    let level = lv.l;
    let mut summary = lv.summary.clone();
    let pool = &ctx.pool;
    let [dx, _, _] = lv.dims;
    let per_chunk = CHUNK_BRICKS * rayon::current_num_threads();
    // A spilled level reads each strip of one brick row in y back from its scratch file, then
    // encodes it; an in-memory level reads its ring directly and encodes the whole row as one
    // strip (fewer, larger parallel batches).
    let lay = &ctx.layout;
    let row_key = |by: usize| BrickKey::new(lv.l, [0, by as u32, r as u32]);
    let (z0, z1) = {
        let p = lay.payload(row_key(0));
        (p.lo[2], p.hi[2])
    };
    let mut bufs = std::mem::take(&mut ctx.gather);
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
    for (by0, by1) in strips {
        let (y0, y1) = (
            lay.payload(row_key(by0)).lo[1],
            lay.payload(row_key(by1 - 1)).hi[1],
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
            let end = (start + per_chunk).min(last);
            let keys: Vec<BrickKey> = (start..end)
                .map(|bi| BrickKey::new(level, [(bi % nbx) as u32, (bi / nbx) as u32, r as u32]))
                .collect();
            gather_payloads(lay, &rows, &keys, &mut bufs);
            let bufs = &bufs;
            let encoded: Vec<(BrickRecord, Vec<u8>, Option<LocalHist>)> = (start..end)
                .into_par_iter()
                .map(|bi| {
                    let i = bi - start;
                    let core = (level == 0).then(|| {
                        let p = BrickPlace::new(lay, keys[i]).expect("brick of the layout");
                        (p.core_lo, p.core_hi)
                    });
                    encode_payload::<T>(
                        &bufs[i],
                        keys[i],
                        accs.as_ref().map(|a| a[bi]),
                        core,
                        lay.payload_edge(),
                        shuffle,
                        pool,
                    )
                })
                .collect();
            for (mut rec, payload, hist) in encoded {
                rec.level = level;
                if let Some(h) = hist {
                    let dense = lay.level(0).and_then(|s| s.dense_index(rec.coord));
                    let hists = ctx.hists.as_ref().expect("open during the build");
                    hists.put(dense.expect("level-0 brick"), &h)?;
                }
                if rec.length > 0 {
                    rec.offset = ctx.data_offset;
                    ctx.data_offset += payload.len() as u64;
                    let tx = ctx.tx.as_ref().expect("writer open during build");
                    if tx.send(payload).is_err() {
                        // The writer stopped on an I/O error; the join reports it.
                        return Err(StoreError::Invalid("data writer stopped".into()));
                    }
                }
                lv_summary_add(&mut summary, &rec);
                ctx.records.push(rec);
            }
            start = end;
        }
    }
    if let Some(sp) = lv.spill.as_mut() {
        sp.strip = words;
    }
    ctx.gather = bufs;
    summary.encode_seconds += t0.elapsed().as_secs_f64();
    ctx.phases.encode += t0.elapsed().as_secs_f64();
    lv.summary = summary;
    Ok(())
}

pub(super) fn lv_summary_add(s: &mut LevelSummary, rec: &BrickRecord) {
    if rec.is_uniform() {
        s.uniform_bricks += 1;
    }
    s.payload_bytes += rec.length as u64;
    if rec.error_max.is_finite() {
        s.error_max = s.error_max.max(rec.error_max as f64);
    } else if rec.error_max.is_infinite() {
        s.unbounded_bricks += 1;
    }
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
    let mut planes: Vec<Vec<&mut [T]>> =
        (0..pe).map(|_| Vec::with_capacity(coords.len())).collect();
    for buf in bufs.iter_mut().take(coords.len()) {
        buf.resize(words, 0);
        let payload: &mut [T] = &mut bytemuck::cast_slice_mut::<u64, T>(buf)[..pe * pe * pe];
        for (k, plane) in payload.chunks_mut(pe * pe).enumerate() {
            planes[k].push(plane);
        }
    }
    let clamp = |v: i64, d: usize| v.clamp(0, d as i64 - 1) as usize;
    planes.into_par_iter().enumerate().for_each(|(k, mut ps)| {
        for j in 0..pe {
            for (plane, o) in ps.iter_mut().zip(&coords) {
                let z = clamp(o[2] + k as i64, dz);
                let y = clamp(o[1] + j as i64, dy);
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
    });
}

/// Range, flags, error statistics and the encoded payload of one gathered brick (`pe`³ voxels).
pub(super) fn encode_payload<T: Scalar>(
    words: &[u64],
    key: BrickKey,
    acc: Option<Acc>,
    core: Option<([usize; 3], [usize; 3])>,
    pe: usize,
    shuffle: bool,
    pool: &crossbeam_channel::Receiver<Vec<u8>>,
) -> (BrickRecord, Vec<u8>, Option<LocalHist>) {
    SCRATCH.with(|s| {
        let shuf = &mut *s.borrow_mut();
        let size = std::mem::size_of::<T>();
        let raw: &[u8] = &bytemuck::cast_slice::<u64, u8>(words)[..pe * pe * pe * size];
        let payload: &[T] = bytemuck::cast_slice(raw);
        let mut rec = BrickRecord::empty(key.level, key.coord);
        // One typed pass over the payload: its range (NaN skipped) and whether it holds NaN.
        let (prange, pnan) = typed_range(payload);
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
        if maybe_uniform && bytes.chunks_exact(size).all(|c| c == first) {
            rec.flags |= flags::UNIFORM;
            // f32 voxels keep their exact bits (a round trip through f64 would quiet a signalling
            // NaN); integer values are exact in f32.
            rec.uniform_value = if size == 4 {
                f32::from_ne_bytes(first.try_into().expect("4 bytes"))
            } else {
                payload[0].to_f64() as f32
            };
            return (rec, Vec::new(), hist);
        }
        // Encode straight into a buffer the writer handed back: no copy of the payload.
        let mut payload = pool.try_recv().unwrap_or_default();
        let lz4 = codec::encode(bytes, size, shuffle, shuf, &mut payload);
        if shuffle && size > 1 {
            rec.flags |= flags::SHUFFLED;
        }
        if !lz4 {
            rec.flags |= flags::STORED;
        }
        rec.length = payload.len() as u32;
        rec.checksum = xxhash_rust::xxh3::xxh3_64(&payload);
        (rec, payload, hist)
    })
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
