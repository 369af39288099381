//! NRRD: attached headers with raw, gzip and ASCII data (`.nrrd`); detached headers name other
//! files, which an in-memory input refuses, so their parsing is fuzzed up to that point.
#![no_main]

use std::path::Path;

use brickvol_volume::{OpenOptions, open_memory};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let (slice_by_slice, _) = brickvol_fuzz::variant(data);
    let opened = open_memory(Path::new("fuzz.nrrd"), data, &OpenOptions::default());
    brickvol_fuzz::exercise(opened, slice_by_slice);
});
