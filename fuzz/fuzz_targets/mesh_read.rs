//! The mesh readers of `brickvol-iso` (PLY binary and ASCII, OBJ, VTK legacy POLYDATA, STL binary
//! and ASCII): the first byte picks the format, the rest is the file. Every read must end in a
//! mesh whose indices are in range, or in an error: never a panic, a hang or a huge allocation.
#![no_main]

use brickvol_iso::{MeshFormat, read_mesh};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&pick, file)) = data.split_first() else {
        return;
    };
    let format = MeshFormat::ALL[pick as usize % MeshFormat::ALL.len()];
    if let Ok(mesh) = read_mesh(&mut std::io::Cursor::new(file), format) {
        let n = mesh.positions.len();
        assert!(mesh.triangles.iter().flatten().all(|&i| (i as usize) < n));
        assert!(mesh.normals.is_empty() || mesh.normals.len() == n);
    }
});
