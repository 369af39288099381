//! `verify`: checks every checksum, every index bound and the min/max of bricks against their
//! payloads, naming each bad brick (the store's validator, like NanoVDB's GridValidator).

use std::path::Path;

use brickvol_volume::{Scalar, with_scalar};
use rayon::prelude::*;

use crate::format::{DATA_FILE, hex64};
use crate::layout::BrickKey;
use crate::store::Store;

/// One problem found by [`verify`].
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Problem {
    /// The brick's level, for a problem of one brick.
    pub level: Option<u32>,
    /// The brick's coordinates, for a problem of one brick.
    pub brick: Option<[u32; 3]>,
    /// What is wrong.
    pub message: String,
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match (self.level, self.brick) {
            (Some(l), Some(b)) => write!(
                f,
                "level {l} brick ({},{},{}): {}",
                b[0], b[1], b[2], self.message
            ),
            _ => f.write_str(&self.message),
        }
    }
}

/// What [`verify`] checked and found.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct VerifyReport {
    /// Bricks in the index.
    pub bricks: u64,
    /// Payloads whose checksum and decoding were checked.
    pub payloads_checked: u64,
    /// Bricks whose min/max were checked against their payload.
    pub minmax_checked: u64,
    /// Everything found wrong.
    pub problems: Vec<Problem>,
}

impl VerifyReport {
    /// No problem found.
    pub fn ok(&self) -> bool {
        self.problems.is_empty()
    }
}

/// Verifies a store. Open-time validation (manifest checksum, index checksum and bounds) failing is
/// reported as a single problem. `minmax_every`: check the min/max of every n-th brick (1 = all).
pub fn verify(
    path: &Path,
    minmax_every: usize,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> VerifyReport {
    let mut report = VerifyReport::default();
    let store = match Store::open(path) {
        Ok(s) => s,
        Err(e) => {
            report.problems.push(Problem {
                level: None,
                brick: None,
                message: e.to_string(),
            });
            return report;
        }
    };
    let records = store.records();
    report.bricks = records.len() as u64;
    let every = minmax_every.max(1);
    let done = std::sync::atomic::AtomicU64::new(0);
    let total = records.len() as u64;
    let results: Vec<(bool, bool, Option<Problem>)> = records
        .par_iter()
        .enumerate()
        .map(|(i, rec)| {
            let key = BrickKey::new(rec.level, rec.coord);
            let problem = |message: String| {
                Some(Problem {
                    level: Some(rec.level),
                    brick: Some(rec.coord),
                    message,
                })
            };
            let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            if n.is_multiple_of(256) || n == total {
                progress(n, total);
            }
            let brick = match store.decode(key) {
                Ok(b) => b,
                Err(e) => return (!rec.is_uniform(), false, problem(e.to_string())),
            };
            if i % every != 0 || rec.flags & crate::format::flags::ALL_NAN != 0 {
                return (!rec.is_uniform(), false, None);
            }
            let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
            with_scalar!(store.scalar(), T => {
                let view = brick.view::<T>().expect("the store's type");
                match view.voxels() {
                    None => {
                        let v = view.uniform_value().expect("uniform").to_f64();
                        lo = v;
                        hi = v;
                    }
                    Some(voxels) => {
                        for &v in voxels {
                            if !v.is_nan() {
                                lo = lo.min(v.to_f64());
                                hi = hi.max(v.to_f64());
                            }
                        }
                    }
                }
            });
            let (rmin, rmax) = (rec.min as f64, rec.max as f64);
            // Level 0: the payload is the footprint, so min/max match exactly. Coarser: every
            // payload value is a mean (or max) of footprint values, so it lies within them.
            let bad = if rec.level == 0 {
                lo != rmin || hi != rmax
            } else {
                lo < rmin || hi > rmax
            };
            if bad && lo <= hi {
                return (
                    !rec.is_uniform(),
                    true,
                    problem(format!(
                        "payload values span [{lo}, {hi}] but the index records [{rmin}, {rmax}]"
                    )),
                );
            }
            (!rec.is_uniform(), true, None)
        })
        .collect();
    for (payload, minmax, p) in results {
        report.payloads_checked += payload as u64;
        report.minmax_checked += minmax as u64;
        if let Some(p) = p {
            report.problems.push(p);
        }
    }
    // The whole data file against the manifest (catches damage between payloads too).
    let data_path = path.join(DATA_FILE);
    match std::fs::File::open(&data_path) {
        Ok(mut f) => {
            let mut h = xxhash_rust::xxh3::Xxh3::new();
            let mut buf = vec![0u8; 4 << 20];
            loop {
                match std::io::Read::read(&mut f, &mut buf) {
                    Ok(0) => break,
                    Ok(n) => h.update(&buf[..n]),
                    Err(e) => {
                        report.problems.push(Problem {
                            level: None,
                            brick: None,
                            message: format!("{}: {e}", data_path.display()),
                        });
                        break;
                    }
                }
            }
            if hex64(h.digest()) != store.manifest().data.xxh3 {
                report.problems.push(Problem {
                    level: None,
                    brick: None,
                    message: format!("{DATA_FILE} fails its whole-file checksum"),
                });
            }
        }
        Err(e) => report.problems.push(Problem {
            level: None,
            brick: None,
            message: format!("{}: {e}", data_path.display()),
        }),
    }
    report
}
