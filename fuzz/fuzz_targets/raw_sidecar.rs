//! The JSON sidecar of a raw file, then the raw voxels it describes: the input is the sidecar's
//! text up to the first NUL byte, and the voxel bytes after it.
#![no_main]

use std::path::Path;

use brickvol_volume::{OpenOptions, RawLayout, open_memory};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let (slice_by_slice, _) = brickvol_fuzz::variant(data);
    let (json, voxels) = match data.iter().position(|&b| b == 0) {
        Some(i) => (&data[..i], &data[i + 1..]),
        None => (data, &[][..]),
    };
    let Ok(layout) = RawLayout::parse_sidecar(json, Path::new("fuzz.raw.json")) else {
        return;
    };
    let options = OpenOptions { raw: Some(layout) };
    let opened = open_memory(Path::new("fuzz.raw"), voxels, &options);
    brickvol_fuzz::exercise(opened, slice_by_slice);
});
