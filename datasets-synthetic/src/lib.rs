//! Deterministic, streaming synthetic volumes for brickvol's tests and benchmarks.
//!
//! Every dataset is a [`VolumeReader`] (format `"synthetic"`, path `synthetic:NAME`) that computes
//! the slices asked for on the fly, in any order, in parallel over rows: a Visible-Human-sized
//! phantom never sits in memory. Random values are pure functions of `(seed, x, y, z)`
//! ([`noise`]), so a voxel does not depend on slab size, thread count or read order.
//!
//! ```
//! use brickvol_synthetic::dataset;
//! use brickvol_volume::read_all;
//! let mut r = dataset("sphere", Some([16, 16, 16]), 0).unwrap();
//! assert_eq!(r.info().grid.dims, [16, 16, 16]);
//! let voxels = read_all(r.as_mut()).unwrap();
//! assert_eq!(voxels.len(), 16 * 16 * 16 * 4);
//! ```
//!
//! See `README.md` for what each dataset contains and tests.

pub mod analytic;
pub mod field;
pub mod hard;
pub mod noise;
pub mod phantom;

use std::path::Path;
use std::sync::OnceLock;

use brickvol_volume::{
    Grid, Orientation, Result, ScalarType, VolumeError, VolumeReader, create_writer_oriented,
    with_scalar,
};

pub use analytic::{Implicit, Sphere, Torus, gaussian_pair, marschner_lobb, sphere_product};
pub use field::{AxisMap, Field, Synthetic};
pub use hard::{
    Blob, CONSTANT_VALUE, Checkerboard, Constant, ISO_PLATEAU_ISOVALUE, IndexFn, Ramp, RampField,
    SPARSE_FRACTION, Sparse,
};
pub use phantom::{CT_FOV_MM, CtPhantom, NOISE_SIGMA_HU, VH_FOV_MM};

/// How to build a dataset beyond its name.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DatasetOptions {
    /// Overrides the default dims (validated: no zero axis, voxel count and slice size must fit).
    pub dims: Option<[usize; 3]>,
    /// Seed of every random value (noise, blob placement).
    pub seed: u64,
    /// The stored type, for datasets that offer a choice (see [`scalar_types`]).
    pub scalar: Option<ScalarType>,
}

struct Request<'a> {
    name: &'a str,
    dims: [usize; 3],
    seed: u64,
    scalar: ScalarType,
}

type Build = fn(&Request) -> Result<Box<dyn VolumeReader>>;

struct Entry {
    name: &'static str,
    about: &'static str,
    dims: [usize; 3],
    /// Allowed stored types; the first is the default.
    types: &'static [ScalarType],
    build: Build,
}

use ScalarType::{F32, I16, U8, U16};
const ALL: &[ScalarType] = &[U16, U8, I16, F32];

fn boxed<F: Field + 'static>(req: &Request, grid: Grid, field: F) -> Result<Box<dyn VolumeReader>> {
    Ok(Box::new(Synthetic::new(req.name, grid, field)?))
}

fn implicit_on(
    req: &Request,
    lo: f64,
    hi: f64,
    g: fn([f64; 3]) -> f64,
) -> Result<Box<dyn VolumeReader>> {
    let (grid, f) = Implicit::on_domain(req.dims, lo, hi, g);
    boxed(req, grid, f)
}

fn index_fn<T: brickvol_volume::Scalar, G>(
    req: &Request,
    salt: u64,
    g: G,
) -> Result<Box<dyn VolumeReader>>
where
    G: Fn(usize, usize, usize, &noise::RowNoise) -> f64 + Send + Sync + 'static,
{
    boxed(
        req,
        Grid::new(req.dims),
        IndexFn::<T, G>::new(req.seed, salt, g),
    )
}

fn ramp(req: &Request, r: Ramp) -> Result<Box<dyn VolumeReader>> {
    with_scalar!(req.scalar, T => boxed(req, Grid::new(req.dims), RampField::<T>::new(r)))
}

/// The CT phantom over a field of view: +x to the patient's left, +y posterior, +z from the head
/// down (slice 0 above the head, as the Visible Human is numbered), so LPI.
fn phantom(req: &Request, fov_mm: [f64; 3]) -> Result<Box<dyn VolumeReader>> {
    let ph = CtPhantom::new(req.dims, fov_mm, req.seed);
    let lpi = Orientation::parse("LPI").expect("a valid code");
    Ok(Box::new(
        Synthetic::new(req.name, ph.grid(), ph)?.with_orientation(lpi),
    ))
}

fn sdf_sphere(req: &Request) -> Result<Box<dyn VolumeReader>> {
    let s = Sphere::for_dims(req.dims);
    let (grid, f) = Implicit::in_voxels(req.dims, move |p| s.sdf(p));
    boxed(req, grid, f)
}

static TABLE: &[Entry] = &[
    Entry {
        name: "ct-phantom",
        about: "CT-like whole-body phantom in HU (i16): air, fat, soft tissue, lungs, organs with contrast, \
                spine, ribs, pelvis, legs, table; Gaussian-like noise sigma 20 HU everywhere; 0.7x0.7x1.0 mm",
        dims: [512, 512, 1871],
        types: &[I16],
        build: |r| phantom(r, CT_FOV_MM),
    },
    Entry {
        name: "ct-phantom-vh",
        about: "the CT phantom at the Visible Human cryosection grid, 2048x1216x1871 at 0.33x0.33x1.0 mm (9.3 GB)",
        dims: [2048, 1216, 1871],
        types: &[I16],
        build: |r| phantom(r, VH_FOV_MM),
    },
    Entry {
        name: "marschner-lobb",
        about: "Marschner-Lobb test signal (f_M = 6, alpha = 0.25) on [-1,1]^3, values in [0,1], iso 0.5",
        dims: [64, 64, 64],
        types: &[F32],
        build: |r| implicit_on(r, -1.0, 1.0, marschner_lobb),
    },
    Entry {
        name: "sphere",
        about: "signed distance to a centred sphere in voxel units (negative inside), radius 0.35*(min dim - 1)",
        dims: [64, 64, 64],
        types: &[F32],
        build: sdf_sphere,
    },
    Entry {
        name: "torus",
        about: "signed distance to a torus about z in voxel units (negative inside), R = 0.3*m, r = 0.12*m",
        dims: [64, 64, 64],
        types: &[F32],
        build: |r| {
            let t = Torus::for_dims(r.dims);
            let (grid, f) = Implicit::in_voxels(r.dims, move |p| t.sdf(p));
            boxed(r, grid, f)
        },
    },
    Entry {
        name: "two-spheres-sum",
        about: "sum of two Gaussian blobs on [-1,1]^3 (metaballs): one component at iso 0.5, two at iso 0.9",
        dims: [64, 64, 64],
        types: &[F32],
        build: |r| implicit_on(r, -1.0, 1.0, gaussian_pair::value),
    },
    Entry {
        name: "two-spheres-product",
        about: "product of the signed distances to two overlapping spheres on [-1,1]^3: iso 0 is both spheres, \
                crossing in a circle of zero gradient",
        dims: [64, 64, 64],
        types: &[F32],
        build: |r| implicit_on(r, -1.0, 1.0, sphere_product::value),
    },
    Entry {
        name: "gyroid",
        about: "Schoen's gyroid sin x cos y + sin y cos z + sin z cos x on [0,4pi]^3, iso 0 (periodic, open)",
        dims: [64, 64, 64],
        types: &[F32],
        build: |r| implicit_on(r, 0.0, 4.0 * std::f64::consts::PI, analytic::gyroid),
    },
    Entry {
        name: "tanglecube",
        about: "tangle cube x^4-5x^2+y^4-5y^2+z^4-5z^2+11.8 on [-3,3]^3, iso 0 (genus 5)",
        dims: [64, 64, 64],
        types: &[F32],
        build: |r| implicit_on(r, -3.0, 3.0, analytic::tanglecube),
    },
    Entry {
        name: "heart",
        about: "Taubin's heart surface on [-1.5,1.5]^3, iso 0, two singular points",
        dims: [64, 64, 64],
        types: &[F32],
        build: |r| implicit_on(r, -1.5, 1.5, analytic::heart),
    },
    Entry {
        name: "sparse",
        about: "zero everywhere but six noisy spheres filling ~3% of the volume (empty-space skipping); u8 or u16",
        dims: [256, 256, 256],
        types: &[U8, U16],
        build: |r| with_scalar!(r.scalar, T => boxed(r, Grid::new(r.dims), Sparse::<T>::new(r.dims, r.seed))),
    },
    Entry {
        name: "constant",
        about: "the value 100 everywhere (uniform bricks, zero gradient, empty histogram range); any type",
        dims: [64, 64, 64],
        types: ALL,
        build: |r| {
            with_scalar!(r.scalar, T => boxed(
                r,
                Grid::new(r.dims),
                Constant(<T as brickvol_volume::Scalar>::from_f64(CONSTANT_VALUE)),
            ))
        },
    },
    Entry {
        name: "checkerboard",
        about: "u8 0/255 alternating per voxel: maximal gradients, worst case for compression and LOD error",
        dims: [64, 64, 64],
        types: &[U8],
        build: |r| boxed(r, Grid::new(r.dims), Checkerboard { block: 1 }),
    },
    Entry {
        name: "checkerboard-blocks",
        about: "u8 0/255 alternating in 5x5x5 blocks (not aligned with any power-of-two brick)",
        dims: [64, 64, 64],
        types: &[U8],
        build: |r| boxed(r, Grid::new(r.dims), Checkerboard { block: 5 }),
    },
    Entry {
        name: "iso-plateau",
        about: "f32 terraces 150/100/50 with an exact-100 shell (the isovalue) and a plane of voxels exactly at 100",
        dims: [64, 64, 64],
        types: &[F32],
        build: |r| index_fn::<f32, _>(r, 0, hard::iso_plateau(r.dims)),
    },
    Entry {
        name: "nan-inf",
        about: "f32 sphere distance with an all-NaN octant box and scattered NaN, +Inf, -Inf voxels",
        dims: [128, 128, 128],
        types: &[F32],
        build: |r| index_fn::<f32, _>(r, 0x4a4e, hard::nan_inf(r.dims)),
    },
    Entry {
        name: "u16-extremes",
        about: "u16 bands along y: 0, a 0..65535 ramp in x, a 0/65535 checkerboard, 65535",
        dims: [64, 64, 64],
        types: &[U16],
        build: |r| index_fn::<u16, _>(r, 0, hard::u16_extremes(r.dims)),
    },
    Entry {
        name: "hounsfield",
        about: "i16 ramp -1024..3071 inside the scan circle, -32768 padding outside, 32767 metal voxels",
        dims: [128, 128, 64],
        types: &[I16],
        build: |r| index_fn::<i16, _>(r, 0x4855, hard::hounsfield(r.dims)),
    },
    Entry {
        name: "ramp",
        about: "x + 2y + 3z in voxel indices: exact for trilinear interpolation and gradients; any type \
                (integers saturate)",
        dims: [64, 64, 64],
        types: &[F32, U8, U16, I16],
        build: |r| ramp(r, Ramp::DEFAULT),
    },
    Entry {
        name: "tiny",
        about: "a single voxel (value 42; with a dims override 42 + x + 2y + 3z); any type",
        dims: [1, 1, 1],
        types: &[F32, U8, U16, I16],
        build: |r| ramp(r, Ramp::TINY),
    },
    Entry {
        name: "thin",
        about: "one voxel thick: the sphere distance on 64x64x1 (a circle in the slice); override dims to thin \
                another axis",
        dims: [64, 64, 1],
        types: &[F32],
        build: sdf_sphere,
    },
    Entry {
        name: "odd-dims",
        about: "67x33x129 (no power-of-two factor): f32 linear voxel index, unique per voxel, exact below 2^24",
        dims: [67, 33, 129],
        types: &[F32],
        build: |r| ramp(r, Ramp::index(r.dims)),
    },
];

fn entry(name: &str) -> Option<&'static Entry> {
    TABLE.iter().find(|e| e.name == name)
}

/// The names of every dataset, in a stable order.
pub fn names() -> &'static [&'static str] {
    static NAMES: OnceLock<Vec<&'static str>> = OnceLock::new();
    NAMES.get_or_init(|| TABLE.iter().map(|e| e.name).collect())
}

/// One line about a dataset; empty for an unknown name.
pub fn describe(name: &str) -> &'static str {
    entry(base_name(name)).map_or("", |e| e.about)
}

/// The default dims of a dataset.
pub fn default_dims(name: &str) -> Option<[usize; 3]> {
    entry(base_name(name)).map(|e| e.dims)
}

/// The stored types a dataset can be generated in; the first is its default. Empty if unknown.
pub fn scalar_types(name: &str) -> &'static [ScalarType] {
    entry(base_name(name)).map_or(&[], |e| e.types)
}

fn base_name(name: &str) -> &str {
    name.split_once(':').map_or(name, |(b, _)| b)
}

fn unknown(name: &str) -> VolumeError {
    VolumeError::Invalid(format!(
        "unknown synthetic dataset '{name}'; valid names: {}",
        names().join(", ")
    ))
}

/// Builds a dataset by name. `name` may carry a stored type, `NAME:TYPE` (e.g. `ramp:u8`,
/// `constant:f32`) for datasets that offer one. `dims` overrides the default size.
pub fn dataset(name: &str, dims: Option<[usize; 3]>, seed: u64) -> Result<Box<dyn VolumeReader>> {
    let (base, scalar) = match name.split_once(':') {
        Some((b, t)) => (b, Some(ScalarType::parse(t)?)),
        None => (name, None),
    };
    entry(base).ok_or_else(|| unknown(name))?;
    dataset_with(base, &DatasetOptions { dims, seed, scalar })
}

/// Builds a dataset by its plain name with explicit options.
pub fn dataset_with(name: &str, options: &DatasetOptions) -> Result<Box<dyn VolumeReader>> {
    let e = entry(name).ok_or_else(|| unknown(name))?;
    let scalar = match options.scalar {
        None => e.types[0],
        Some(t) if e.types.contains(&t) => t,
        Some(t) => {
            return Err(VolumeError::Invalid(format!(
                "synthetic dataset '{name}' is not available as {t}; it offers {}",
                e.types
                    .iter()
                    .map(|t| t.name())
                    .collect::<Vec<_>>()
                    .join(", ")
            )));
        }
    };
    let dims = options.dims.unwrap_or(e.dims);
    let full = if scalar == e.types[0] {
        name.to_string()
    } else {
        format!("{name}:{scalar}")
    };
    let ctx = format!("synthetic:{full}");
    Grid::new(dims).validate(&ctx)?;
    if dims[0]
        .checked_mul(dims[1])
        .and_then(|v| v.checked_mul(scalar.size()))
        .is_none()
    {
        return Err(VolumeError::Size {
            context: ctx,
            message: format!("a {}x{} slice does not fit in memory", dims[0], dims[1]),
        });
    }
    (e.build)(&Request {
        name: &full,
        dims,
        seed: options.seed,
        scalar,
    })
}

/// Most bytes one slab buffer of [`write_dataset`] may take, whatever the machine.
pub const MAX_SLAB_BYTES: u64 = 4 << 30;

/// Bytes one slab buffer of [`write_dataset`] may take on this machine: a quarter of the memory
/// available now (Linux `MemAvailable`), so the two buffers in flight and the writer's copy of a
/// slice stay within it, and at most [`MAX_SLAB_BYTES`] (also where the available memory
/// cannot be read), at least 1 MiB.
pub fn slab_budget() -> u64 {
    let available = std::fs::read_to_string("/proc/meminfo").ok().and_then(|m| {
        m.lines()
            .find_map(|l| l.strip_prefix("MemAvailable:"))
            .and_then(|v| v.trim().strip_suffix("kB"))
            .and_then(|kb| kb.trim().parse::<u64>().ok())
            .map(|kb| kb.saturating_mul(1024))
    });
    available
        .map_or(MAX_SLAB_BYTES, |a| (a / 4).min(MAX_SLAB_BYTES))
        .max(1 << 20)
}

/// Slices per slab: `wanted` (at least 1), cut so a slab of `slice_bytes`-byte slices stays
/// within `budget`; `None` when not even one slice fits.
fn slab_slices_for(wanted: usize, slice_bytes: u64, budget: u64) -> Option<usize> {
    if slice_bytes > budget {
        return None;
    }
    let fit = usize::try_from(budget / slice_bytes.max(1)).unwrap_or(usize::MAX);
    Some(wanted.max(1).min(fit))
}

fn gib(bytes: u64) -> String {
    let g = bytes as f64 / (1u64 << 30) as f64;
    if g >= 1000.0 {
        format!("{:.1} TiB", g / 1024.0)
    } else if g >= 0.1 {
        format!("{g:.1} GiB")
    } else {
        format!("{:.1} MiB", bytes as f64 / (1u64 << 20) as f64)
    }
}

/// Writes any volume to `path` (format by extension, see [`create_writer`]) slab by slab:
/// `slab_slices` slices are generated (or read) while the previous slab is being written.
/// `progress(done_slices, total_slices)` is called after every slab.
///
/// Two slabs are in memory at a time, so a slab is cut to fit [`slab_budget`]; dims whose single
/// slice does not fit are refused before the output file is created or anything is allocated
/// (a volume of any depth streams, but one slice must fit in memory).
pub fn write_dataset(
    reader: &mut dyn VolumeReader,
    path: &Path,
    slab_slices: usize,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<()> {
    let info = reader.info().clone();
    let [nx, ny, total] = info.grid.dims;
    let size = info.scalar.size() as u64;
    let budget = slab_budget();
    let slice_bytes = (nx as u64)
        .checked_mul(ny as u64)
        .and_then(|v| v.checked_mul(size));
    let slab = slice_bytes.and_then(|sb| slab_slices_for(slab_slices.min(total), sb, budget));
    let Some(slab) = slab else {
        // The largest square slice that fits, as a suggestion.
        let side = ((budget / size) as f64).sqrt() as u64;
        return Err(VolumeError::Size {
            context: path.display().to_string(),
            message: format!(
                "one {nx}x{ny} slice of {} takes {}, but writing keeps two slabs of whole slices in \
                 memory and may use {} per slab here (a quarter of the available memory, at most \
                 {}); choose smaller x and y dims (e.g. {side}x{side}; the z size is free, slices \
                 stream)",
                info.scalar,
                slice_bytes.map_or("more than 2^64 bytes".into(), gib),
                gib(budget),
                gib(MAX_SLAB_BYTES)
            ),
        });
    };
    // The slab fits the budget, so these sizes fit in usize.
    let slice_bytes = info.slice_bytes();
    let mut writer = create_writer_oriented(path, info.grid, info.scalar, info.orientation)?;
    std::thread::scope(|s| -> Result<()> {
        let (full_tx, full_rx) = std::sync::mpsc::sync_channel::<Result<(usize, Vec<u8>)>>(1);
        let (empty_tx, empty_rx) = std::sync::mpsc::channel::<Vec<u8>>();
        s.spawn(move || {
            let mut z = 0;
            while z < total {
                let n = slab.min(total - z);
                let mut buf = empty_rx.try_recv().unwrap_or_default();
                let bytes = n * slice_bytes;
                // Within the budget, but the machine may still refuse: an error, not an abort.
                let r = buf
                    .try_reserve_exact(bytes.saturating_sub(buf.len()))
                    .map_err(|e| VolumeError::Size {
                        context: info.path.display().to_string(),
                        message: format!(
                            "cannot allocate a slab of {n} slices ({}): {e}; free memory or \
                             choose smaller x and y dims",
                            gib(bytes as u64)
                        ),
                    })
                    .and_then(|()| {
                        buf.resize(bytes, 0);
                        reader.read_slices(z, &mut buf)
                    })
                    .map(|()| (n, buf));
                let failed = r.is_err();
                if full_tx.send(r).is_err() || failed {
                    return;
                }
                z += n;
            }
        });
        let mut done = 0;
        while done < total {
            let (n, buf) = full_rx
                .recv()
                .map_err(|_| VolumeError::Invalid("volume generator stopped early".into()))??;
            writer.write_slices(&buf)?;
            let _ = empty_tx.send(buf);
            done += n;
            progress(done, total);
        }
        Ok(())
    })?;
    writer.finish()
}

#[cfg(test)]
mod tests {
    use super::*;
    use brickvol_volume::read_all;

    fn values<T: bytemuck::Pod>(r: &mut dyn VolumeReader) -> Vec<T> {
        bytemuck::pod_collect_to_vec(&read_all(r).unwrap())
    }

    fn get<T: bytemuck::Pod>(name: &str, dims: [usize; 3], seed: u64) -> Vec<T> {
        values(dataset(name, Some(dims), seed).unwrap().as_mut())
    }

    /// Small dims for every dataset, keeping their character.
    fn small(name: &str) -> [usize; 3] {
        match name {
            "ct-phantom" => [48, 48, 175],
            "ct-phantom-vh" => [64, 38, 117],
            "thin" => [24, 20, 1],
            "tiny" => [1, 1, 1],
            "odd-dims" => [13, 7, 9],
            "hounsfield" => [20, 16, 5],
            _ => [12, 10, 9],
        }
    }

    #[test]
    fn registry_is_consistent() {
        assert!(names().len() >= 20);
        for &n in names() {
            assert!(!describe(n).is_empty(), "{n}");
            assert!(!scalar_types(n).is_empty(), "{n}");
            let d = default_dims(n).unwrap();
            // Building at the default size is cheap: nothing is generated until read.
            let r = dataset(n, None, 0).unwrap();
            assert_eq!(r.info().grid.dims, d, "{n}");
            assert_eq!(r.info().format, "synthetic");
            assert_eq!(r.info().path, Path::new(&format!("synthetic:{n}")));
            assert_eq!(r.info().scalar, scalar_types(n)[0]);
        }
        assert_eq!(describe("no-such"), "");
        assert_eq!(default_dims("tiny"), Some([1, 1, 1]));
        assert_eq!(default_dims("thin"), Some([64, 64, 1]));
        assert_eq!(default_dims("odd-dims"), Some([67, 33, 129]));
        assert_eq!(default_dims("ct-phantom"), Some([512, 512, 1871]));
    }

    #[test]
    fn unknown_names_and_bad_options_are_clear_errors() {
        let msg = dataset("spehre", None, 0).err().unwrap().to_string();
        assert!(
            msg.contains("spehre") && msg.contains("ct-phantom") && msg.contains("odd-dims"),
            "{msg}"
        );
        assert!(dataset("sphere", Some([0, 4, 4]), 0).is_err());
        assert!(dataset("ramp", Some([1 << 30, 1 << 30, 1 << 30]), 0).is_err());
        assert!(dataset("odd-dims", Some([usize::MAX / 2, 4, 1]), 0).is_err());
        let msg = dataset("sphere:u8", None, 0).err().unwrap().to_string();
        assert!(msg.contains("f32"), "{msg}");
        assert!(dataset("ramp:f64", None, 0).is_err());
        let opts = DatasetOptions {
            dims: Some([4, 4, 4]),
            seed: 0,
            scalar: Some(ScalarType::U8),
        };
        assert!(dataset_with("checkerboard", &opts).is_ok());
        assert!(dataset_with("marschner-lobb", &opts).is_err());
        assert!(dataset_with("ramp:u8", &opts).is_err());
    }

    #[test]
    fn every_dataset_is_the_same_whatever_the_read_pattern() {
        for &n in names() {
            let dims = small(n);
            let mut r = dataset(n, Some(dims), 11).unwrap();
            let whole = read_all(r.as_mut()).unwrap();
            let sb = r.info().slice_bytes();
            // Slice by slice, back to front, through a fresh reader.
            let mut r2 = dataset(n, Some(dims), 11).unwrap();
            let mut back = vec![0u8; whole.len()];
            for z in (0..dims[2]).rev() {
                r2.read_slices(z, &mut back[z * sb..(z + 1) * sb]).unwrap();
            }
            assert!(whole == back, "{n}: slice-by-slice differs");
            // Slabs of 4 at an odd byte offset (misaligned destination).
            let mut slabs = vec![0u8; whole.len() + 1];
            let mut z = 0;
            while z < dims[2] {
                let k = 4.min(dims[2] - z);
                r2.read_slices(z, &mut slabs[1 + z * sb..1 + (z + k) * sb])
                    .unwrap();
                z += k;
            }
            assert!(whole[..] == slabs[1..], "{n}: slabs differ");
            // One thread gives the same as many.
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(1)
                .build()
                .unwrap();
            let single = pool.install(|| read_all(r2.as_mut()).unwrap());
            assert!(whole == single, "{n}: thread count matters");
        }
    }

    #[test]
    fn every_dataset_survives_degenerate_dims() {
        for &n in names() {
            for dims in [[1, 1, 1], [2, 1, 3], [1, 5, 1], [3, 3, 2]] {
                let mut r = dataset(n, Some(dims), 0).unwrap();
                let bytes = read_all(r.as_mut()).unwrap();
                assert_eq!(
                    bytes.len(),
                    dims.iter().product::<usize>() * r.info().scalar.size()
                );
            }
        }
    }

    #[test]
    fn seeds_change_noise_only() {
        let a: Vec<i16> = get("ct-phantom", [32, 32, 40], 1);
        let b: Vec<i16> = get("ct-phantom", [32, 32, 40], 2);
        assert_ne!(a, b);
        let max_diff = a
            .iter()
            .zip(&b)
            .map(|(x, y)| (*x as i32 - *y as i32).abs())
            .max()
            .unwrap();
        assert!(max_diff <= 140, "{max_diff}");
        let s1: Vec<f32> = get("sphere", [8, 8, 8], 1);
        let s2: Vec<f32> = get("sphere", [8, 8, 8], 2);
        assert_eq!(s1, s2);
    }

    #[test]
    fn ct_phantom_has_realistic_hounsfield_units_and_noise() {
        let dims = [64, 64, 234];
        let r = dataset("ct-phantom", Some(dims), 5).unwrap();
        let g = r.info().grid;
        // Same field of view as the default grid, coarser spacing.
        assert!((g.spacing[0] * 64.0 - 358.4).abs() < 1e-9);
        assert!((g.spacing[2] * 234.0 - 1871.0).abs() < 1e-9);
        let v: Vec<i16> = get("ct-phantom", dims, 5);
        let (lo, hi) = (*v.iter().min().unwrap(), *v.iter().max().unwrap());
        assert!(lo >= -1000 - 70 && hi <= 1200 + 70, "{lo}..{hi}");
        let count = |a: i16, b: i16| {
            v.iter().filter(|&&x| x >= a && x <= b).count() as f64 / v.len() as f64
        };
        assert!(count(-1100, -930) > 0.3, "air");
        assert!(count(-900, -800) > 0.005, "lung");
        assert!(count(-160, -40) > 0.01, "fat");
        assert!(count(0, 90) > 0.05, "soft tissue");
        assert!(count(700, 1300) > 0.001, "bone");
        // Slice 0 is air above the head (the table starts at row 53): mean -1000, sd 20.
        let s0 = &v[..64 * 48];
        let n = s0.len() as f64;
        let mean = s0.iter().map(|&x| x as f64).sum::<f64>() / n;
        let sd = (s0.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / n).sqrt();
        assert!((mean + 1000.0).abs() < 1.5, "{mean}");
        assert!((sd - NOISE_SIGMA_HU).abs() < 1.5, "{sd}");
    }

    #[test]
    fn ct_phantom_default_grids() {
        let r = dataset("ct-phantom", None, 0).unwrap();
        let s = r.info().grid.spacing;
        assert!(
            (s[0] - 0.7).abs() < 1e-12 && (s[1] - 0.7).abs() < 1e-12 && (s[2] - 1.0).abs() < 1e-12
        );
        let r = dataset("ct-phantom-vh", None, 0).unwrap();
        let g = r.info().grid;
        assert_eq!(g.dims, [2048, 1216, 1871]);
        assert!((g.spacing[0] - 0.33).abs() < 1e-12 && (g.spacing[1] - 0.33).abs() < 1e-12);
        // Any slice of the huge one can be read on its own.
        let mut r = dataset("ct-phantom-vh", Some([256, 152, 1871]), 0).unwrap();
        let mut s = vec![0u8; r.info().slice_bytes()];
        r.read_slices(1000, &mut s).unwrap();
        let v: Vec<i16> = bytemuck::pod_collect_to_vec(&s);
        assert!(v.iter().any(|&x| x > -500), "legs in slice 1000");
    }

    #[test]
    fn sdf_zero_crossings_are_where_the_analytic_surface_is() {
        let dims = [33, 33, 33];
        let v: Vec<f32> = get("sphere", dims, 0);
        let s = Sphere::for_dims(dims);
        assert_eq!(s.centre, [16.0; 3]);
        let at = |x: usize, y: usize, z: usize| v[x + 33 * (y + 33 * z)];
        assert!((at(16, 16, 16) + s.radius as f32).abs() < 1e-5);
        // Along the row through the centre the distance is linear: the crossing interpolates exactly.
        let (a, b) = (at(27, 16, 16), at(28, 16, 16));
        assert!(a < 0.0 && b > 0.0);
        let cross = 27.0 + a as f64 / (a - b) as f64;
        assert!((cross - (16.0 + s.radius)).abs() < 1e-5, "{cross}");
        assert!((s.area() - 4.0 * std::f64::consts::PI * 11.2 * 11.2).abs() < 1e-9);

        let t = Torus::for_dims(dims);
        let v: Vec<f32> = get("torus", dims, 0);
        let row = &v[33 * (16 + 33 * 16)..][..33];
        for target in [
            t.centre[0] + t.major - t.minor,
            t.centre[0] + t.major + t.minor,
        ] {
            let i = target.floor() as usize;
            let (a, b) = (row[i] as f64, row[i + 1] as f64);
            assert!(a.signum() != b.signum(), "{target}: {a} {b}");
            let cross = i as f64 + a / (a - b);
            assert!((cross - target).abs() < 1e-5, "{cross} vs {target}");
        }
    }

    #[test]
    fn marschner_lobb_matches_the_formula_on_the_grid() {
        let dims = [41, 41, 41];
        let r = dataset("marschner-lobb", Some(dims), 0).unwrap();
        let g = r.info().grid;
        assert_eq!(g.origin, [-1.0; 3]);
        assert!((g.spacing[0] - 0.05).abs() < 1e-15);
        let v: Vec<f32> = get("marschner-lobb", dims, 0);
        let at = |x: usize, y: usize, z: usize| v[x + 41 * (y + 41 * z)];
        assert!((at(20, 20, 20) - 0.6).abs() < 1e-6);
        assert!((at(20, 20, 40) - 0.2).abs() < 1e-6);
        assert!((at(40, 20, 0) - 1.0).abs() < 1e-6);
        for (x, y, z) in [(3, 7, 11), (40, 0, 17), (25, 33, 2)] {
            let p = g.world([x as f64, y as f64, z as f64]);
            assert!((at(x, y, z) as f64 - marschner_lobb(p)).abs() < 1e-6);
        }
        assert!(v.iter().all(|&x| (0.0..=1.0).contains(&x)));
    }

    #[test]
    fn implicit_shapes_have_surfaces() {
        for n in [
            "two-spheres-sum",
            "two-spheres-product",
            "gyroid",
            "tanglecube",
            "heart",
        ] {
            let v: Vec<f32> = get(n, [24, 24, 24], 0);
            let iso = if n == "two-spheres-sum" { 0.5 } else { 0.0 };
            assert!(
                v.iter().any(|&x| x < iso) && v.iter().any(|&x| x > iso),
                "{n}"
            );
            assert!(v.iter().all(|x| x.is_finite()), "{n}");
        }
    }

    #[test]
    fn hard_cases_have_what_they_claim() {
        for t in ["u8", "u16", "i16", "f32"] {
            let mut r = dataset(&format!("constant:{t}"), Some([5, 4, 3]), 0).unwrap();
            let bytes = read_all(r.as_mut()).unwrap();
            let first = &bytes[..r.info().scalar.size()];
            assert!(bytes.chunks(first.len()).all(|c| c == first), "{t}");
        }
        let c: Vec<u16> = get("constant", [5, 4, 3], 0);
        assert!(c.iter().all(|&v| v == 100));

        let cb: Vec<u8> = get("checkerboard", [4, 3, 2], 0);
        assert_eq!(&cb[..8], &[0, 255, 0, 255, 255, 0, 255, 0]);
        assert_eq!(cb[12], 255);

        let ip: Vec<f32> = get("iso-plateau", [40, 40, 40], 0);
        let exact = ip.iter().filter(|&&v| v == ISO_PLATEAU_ISOVALUE).count();
        assert!(exact > ip.len() / 20, "{exact}");
        assert!(ip.iter().filter(|&&v| v == 150.0).count() > 100);
        assert!(ip.iter().filter(|&&v| v == 50.0).count() > 1000);
        // The slab's plane y = ny/2 sits exactly on the isovalue.
        assert_eq!(ip[2 + 40 * (20 + 40 * 7)], 100.0);

        let ni: Vec<f32> = get("nan-inf", [32, 32, 32], 0);
        let nan = ni.iter().filter(|v| v.is_nan()).count();
        assert!(nan > 16 * 16 * 16, "{nan}");
        assert!(ni[0].is_nan());
        assert!(ni.contains(&f32::INFINITY) && ni.contains(&f32::NEG_INFINITY));
        assert!(ni.iter().filter(|v| v.is_finite()).count() > ni.len() / 2);
        assert!(ni.iter().any(|&v| v.is_finite() && v < 0.0));

        let ux: Vec<u16> = get("u16-extremes", [16, 16, 4], 0);
        assert!(ux.contains(&0) && ux.contains(&65535));
        assert!(ux.iter().filter(|&&v| v != 0 && v != 65535).count() >= 14 * 4 * 4);

        let hu: Vec<i16> = get("hounsfield", [20, 16, 5], 0);
        for v in [-32768, 32767, -1024, 3071] {
            assert!(hu.contains(&v), "{v}");
        }
        assert!(
            hu.iter()
                .all(|&v| v == -32768 || v == 32767 || (-1024..=3071).contains(&v))
        );

        let tiny: Vec<f32> = get("tiny", [1, 1, 1], 0);
        assert_eq!(tiny, [42.0]);
        let t2: Vec<u8> = get("tiny:u8", [2, 2, 1], 0);
        assert_eq!(t2, [42, 43, 44, 45]);

        let mut thin = dataset("thin", None, 0).unwrap();
        assert_eq!(thin.info().grid.dims, [64, 64, 1]);
        let tv: Vec<f32> = values(thin.as_mut());
        assert!(tv.iter().any(|&v| v < 0.0) && tv.iter().any(|&v| v > 0.0));
        let mut thin_x = dataset("thin", Some([1, 64, 64]), 0).unwrap();
        let tx: Vec<f32> = values(thin_x.as_mut());
        assert!(tx.iter().any(|&v| v < 0.0));

        let odd: Vec<f32> = get("odd-dims", [67, 33, 129], 0);
        assert!(odd.iter().enumerate().all(|(i, &v)| v == i as f32));

        let ramp: Vec<f32> = get("ramp", [5, 6, 7], 0);
        assert_eq!(ramp[4 + 5 * (5 + 6 * 6)], 4.0 + 10.0 + 18.0);
        let r16: Vec<i16> = get("ramp:i16", [5, 6, 7], 0);
        assert_eq!(r16[4 + 5 * (5 + 6 * 6)], 32);
    }

    #[test]
    fn sparse_is_mostly_empty() {
        for t in ["sparse", "sparse:u16"] {
            let mut r = dataset(t, Some([96, 96, 96]), 4).unwrap();
            let bytes = read_all(r.as_mut()).unwrap();
            let (nz, total) = match r.info().scalar {
                ScalarType::U8 => (bytes.iter().filter(|&&b| b != 0).count(), bytes.len()),
                _ => {
                    let v: Vec<u16> = bytemuck::pod_collect_to_vec(&bytes);
                    (v.iter().filter(|&&b| b != 0).count(), v.len())
                }
            };
            let frac = nz as f64 / total as f64;
            assert!((0.02..=0.05).contains(&frac), "{t}: {frac}");
        }
    }

    /// Huge dims are a clear error before anything is allocated or created: a dataset of any
    /// size is only a description, but writing one holds two slabs of whole slices in memory.
    #[test]
    fn write_dataset_refuses_slices_that_cannot_fit_in_memory() {
        let dir = tempfile::tempdir().unwrap();
        for dims in [
            [1_000_000, 1_000_000, 1],
            [100_000, 100_000, 100_000],
            [4_000_000_000, 1_000_000_000, 1],
        ] {
            // Describing the dataset costs nothing...
            let mut r = dataset("ct-phantom", Some(dims), 0).unwrap();
            let path = dir.path().join("x.raw");
            // ...writing it is refused, saying what and how much, and leaving no file.
            let msg = write_dataset(r.as_mut(), &path, 16, &mut |_, _| {})
                .unwrap_err()
                .to_string();
            let want = [
                format!("{}x{}", dims[0], dims[1]),
                "i16".into(),
                "memory".into(),
            ];
            for w in &want {
                assert!(msg.contains(w.as_str()), "{dims:?}: {msg:?} lacks {w:?}");
            }
            assert!(msg.contains("smaller x and y"), "{msg}");
            assert!(!path.exists() && !dir.path().join("x.raw.json").exists());
        }
        // A slab is cut to what fits the budget.
        let budget = slab_budget();
        assert!((1 << 20..=MAX_SLAB_BYTES).contains(&budget), "{budget}");
        assert_eq!(slab_slices_for(16, budget + 1, budget), None);
        assert_eq!(slab_slices_for(16, budget, budget), Some(1));
        assert_eq!(slab_slices_for(16, budget / 2, budget), Some(2));
        assert_eq!(slab_slices_for(16, 1024, budget), Some(16));
        assert_eq!(slab_slices_for(0, 1024, budget), Some(1));
    }

    #[test]
    fn write_dataset_round_trips_through_a_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ph.raw");
        let mut r = dataset("ct-phantom", Some([16, 12, 23]), 9).unwrap();
        let mut calls = Vec::new();
        write_dataset(r.as_mut(), &path, 5, &mut |d, t| calls.push((d, t))).unwrap();
        assert_eq!(calls, [(5, 23), (10, 23), (15, 23), (20, 23), (23, 23)]);
        let mut back = brickvol_volume::open(&path, &Default::default()).unwrap();
        assert_eq!(back.info().grid.dims, [16, 12, 23]);
        assert_eq!(back.info().scalar, ScalarType::I16);
        let expect = read_all(r.as_mut()).unwrap();
        assert!(read_all(back.as_mut()).unwrap() == expect);
        assert!(
            write_dataset(r.as_mut(), &dir.path().join("x.unknown"), 4, &mut |_, _| {}).is_err()
        );
    }
}
