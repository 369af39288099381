//! NIfTI-1: `.nii` (mapped) and gzip (`.nii.gz` by name, or gzip bytes under `.nii`), either
//! byte order, scaling, extensions.
#![no_main]

use std::path::Path;

use brickvol_volume::{OpenOptions, open_memory};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let (slice_by_slice, gz_name) = brickvol_fuzz::variant(data);
    let name = if gz_name { "fuzz.nii.gz" } else { "fuzz.nii" };
    let opened = open_memory(Path::new(name), data, &OpenOptions::default());
    brickvol_fuzz::exercise(opened, slice_by_slice);
});
