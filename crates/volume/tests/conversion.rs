//! Converting f64 (and text) input to the stored f32: finite values beyond f32's range become
//! ±Inf, and the reader's warning says how many, to which sign, and their range — not only
//! "precision lost".

use brickvol_volume::{OpenOptions, VolumeReader, open_memory, read_all};

/// A 2 × 2 × 2 NRRD of `ty` with `encoding` and these data bytes.
fn nrrd(ty: &str, encoding: &str, data: &[u8]) -> Box<dyn VolumeReader> {
    let mut bytes = format!(
        "NRRD0004\ntype: {ty}\ndimension: 3\nsizes: 2 2 2\nendian: little\nencoding: {encoding}\n\n"
    )
    .into_bytes();
    bytes.extend_from_slice(data);
    open_memory("v.nrrd".as_ref(), bytes, &OpenOptions::default()).unwrap()
}

fn read_f32(r: &mut dyn VolumeReader) -> Vec<f32> {
    bytemuck::cast_slice::<u8, f32>(&read_all(r).unwrap()).to_vec()
}

/// Three finite values beyond ±3.4e38 (two up, one down), one rounded (0.1), NaN and +Inf kept.
const VALUES: [f64; 8] = [1.0, 0.1, 1e39, -5e300, 2e39, 3.0, f64::NAN, f64::INFINITY];

fn check(values: &[f32], warnings: &[String], from: &str) {
    assert_eq!(values[0], 1.0);
    assert_eq!(values[1], 0.1f32);
    assert_eq!(
        &values[2..6],
        &[f32::INFINITY, f32::NEG_INFINITY, f32::INFINITY, 3.0]
    );
    assert!(values[6].is_nan() && values[7] == f32::INFINITY);
    assert_eq!(warnings.len(), 2, "{warnings:?}");
    let over = &warnings[0];
    for part in [
        "3 voxels beyond f32's range (±3.4028235e38) became ±Inf",
        &format!("converting {from} to f32"),
        "2 to +Inf, 1 to −Inf",
        "values from -5.0000e300 to 2.0000e39",
    ] {
        assert!(over.contains(part), "'{part}' in {over}");
    }
    assert!(
        warnings[1].contains("1 voxel values changed") && warnings[1].contains("precision lost"),
        "{}",
        warnings[1]
    );
}

#[test]
fn f64_beyond_f32_is_counted_as_overflow_with_its_range() {
    let data: Vec<u8> = VALUES.iter().flat_map(|v| v.to_le_bytes()).collect();
    let mut r = nrrd("double", "raw", &data);
    let v = read_f32(r.as_mut());
    check(&v, &r.warnings(), "f64");
}

#[test]
fn f64_text_beyond_f32_is_counted_as_overflow_with_its_range() {
    let text = "1 0.1 1e39 -5e300 2e39 3 nan inf\n";
    let mut r = nrrd("double", "ascii", text.as_bytes());
    let v = read_f32(r.as_mut());
    check(&v, &r.warnings(), "f64 text");
}

#[test]
fn f32_text_beyond_f32_says_it_became_inf() {
    // f32 digits round silently, but a value beyond the range is not an f32 at all.
    let mut r = nrrd("float", "ascii", b"1 2 3 4 5 6 0.1 -1e40\n");
    let v = read_f32(r.as_mut());
    assert_eq!(v[7], f32::NEG_INFINITY);
    let w = r.warnings();
    assert_eq!(w.len(), 1, "{w:?}");
    assert!(
        w[0].contains("1 voxel beyond f32's range")
            && w[0].contains("0 to +Inf, 1 to −Inf")
            && w[0].contains("the value -1.0000e40"),
        "{}",
        w[0]
    );
}

#[test]
fn values_within_f32_give_only_the_precision_warning() {
    let data: Vec<u8> = [0.1f64, 0.2, 0.5, f32::MAX as f64, -1e38, 0.0, 1.0, 2.0]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let mut r = nrrd("double", "raw", &data);
    let v = read_f32(r.as_mut());
    assert!(v.iter().all(|x| x.is_finite()));
    let w = r.warnings();
    assert_eq!(w.len(), 1, "{w:?}");
    assert!(
        w[0].contains("3 voxel values changed converting f64 to f32 (precision lost)"),
        "{}",
        w[0]
    );
}
