//! VTK legacy `STRUCTURED_POINTS`: BINARY (mapped, big-endian) and ASCII (text), SCALARS and
//! COLOR_SCALARS.
#![no_main]

use std::path::Path;

use brickvol_volume::{OpenOptions, open_memory};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let (slice_by_slice, _) = brickvol_fuzz::variant(data);
    let opened = open_memory(Path::new("fuzz.vtk"), data, &OpenOptions::default());
    brickvol_fuzz::exercise(opened, slice_by_slice);
});
