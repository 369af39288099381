//! Every synthetic dataset (the hard cases among them: NaN/±Inf, u16 extremes, plateaus, 1×1×1,
//! 1-thick, odd dims) builds, verifies, and reads back bit for bit at level 0, with footprint min/max
//! that bound every level-0 voxel.

use brickvol_store::{BuildOptions, NoProgress, Store, build, verify};
use brickvol_volume::{Region, read_all};

/// Small dims for each dataset: its default when small, else a size that still spans several bricks.
fn small_dims(name: &str) -> [usize; 3] {
    let d = brickvol_synthetic::default_dims(name).unwrap();
    if d.iter().product::<usize>() <= 40 * 40 * 40 {
        d
    } else {
        [37, 29, 23]
    }
}

#[test]
fn every_dataset_builds_verifies_and_round_trips() {
    let mut built = 0;
    for &name in brickvol_synthetic::names() {
        for &scalar in brickvol_synthetic::scalar_types(name) {
            built += 1;
            let full = format!("{name}:{}", scalar.name());
            let dims = small_dims(name);
            let dir = tempfile::tempdir().unwrap();
            let out = dir.path().join("d.bvol");
            let mut reader = brickvol_synthetic::dataset(&full, Some(dims), 3).unwrap();
            let want = read_all(reader.as_mut()).unwrap();
            let mut reader = brickvol_synthetic::dataset(&full, Some(dims), 3).unwrap();
            build(
                reader.as_mut(),
                &out,
                &BuildOptions {
                    brick: 8,
                    ..Default::default()
                },
                &NoProgress,
            )
            .unwrap_or_else(|e| panic!("{full}: {e}"));
            let report = verify(&out, 1, &|_, _| {});
            assert!(report.ok(), "{full}: {:?}", report.problems);
            let store = Store::open(&out).unwrap();
            let mut got = vec![0u8; want.len()];
            store
                .read_region_into(0, Region::whole(dims), &mut got, true)
                .unwrap();
            assert!(got == want, "{full}: level 0 differs from the generator");
            // Every finite level-0 voxel lies within its level-0 brick's [min, max].
            let size = scalar.size();
            for z in 0..dims[2] {
                for y in 0..dims[1] {
                    for x in 0..dims[0] {
                        let i = ((z * dims[1] + y) * dims[0] + x) * size;
                        let v = brickvol_volume::with_scalar!(scalar, T => {
                            brickvol_volume::Scalar::to_f64(bytemuck::pod_read_unaligned::<T>(&want[i..i + size]))
                        });
                        if v.is_nan() {
                            continue;
                        }
                        let key = store.layout().brick_of(0, [x, y, z]).unwrap();
                        let rec = store.record(key).unwrap();
                        assert!(
                            rec.min as f64 <= v && v <= rec.max as f64,
                            "{full}: voxel ({x},{y},{z}) = {v} outside [{}, {}]",
                            rec.min,
                            rec.max
                        );
                    }
                }
            }
        }
    }
    assert!(built >= 25, "only {built} dataset/type pairs were built");
}
