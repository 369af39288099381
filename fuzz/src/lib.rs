//! What every fuzz target does with a reader that opened: read all of it, with bounded work.
//!
//! The targets (`fuzz_targets/`) hand libFuzzer's bytes to `brickvol_volume::open_memory` (the
//! real header parsers and data paths, without a file per input) under a name that picks the
//! format. Whatever opens is read to the end, so gzip, text and raw data paths are fuzzed as
//! well as the headers; the only outcome that matters is the absence of panics, aborts, hangs and
//! unbounded allocation (every error is fine).

use brickvol_volume::{Result, VolumeReader};

/// Volumes that decode to more than this many bytes are not read: opening them is fuzzed, but
/// reading would spend the fuzzer's time on data, not on parsing.
pub const MAX_VOLUME_BYTES: u64 = 16 << 20;

/// Reads every slice of `opened` (one call per slice when `slice_by_slice`, else one call for
/// the whole volume), then its warnings. Returns early on any error.
pub fn exercise(opened: Result<Box<dyn VolumeReader>>, slice_by_slice: bool) {
    let Ok(mut r) = opened else { return };
    let info = r.info().clone();
    let Ok(total) = info
        .grid
        .checked_bytes(info.scalar, &info.path.display().to_string())
    else {
        return;
    };
    if total > MAX_VOLUME_BYTES {
        return;
    }
    let sb = info.slice_bytes();
    let nz = info.grid.dims[2];
    assert_eq!(
        sb as u64 * nz as u64,
        total,
        "slice size times slices is the volume size"
    );
    if slice_by_slice {
        let mut slice = vec![0u8; sb];
        for z in 0..nz {
            if r.read_slices(z, &mut slice).is_err() {
                break;
            }
        }
    } else {
        let mut all = vec![0u8; total as usize];
        let _ = r.read_slices(0, &mut all);
    }
    let _ = r.warnings();
}

/// Two bits of the input's length, so the same bytes are also tried with the other read pattern
/// (and, for NIfTI, the other name) without spending input bytes on it.
pub fn variant(data: &[u8]) -> (bool, bool) {
    (data.len() % 2 == 1, (data.len() / 2) % 2 == 1)
}
