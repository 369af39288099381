//! Isosurfaces and isolines over the bricked store: active-cell culling out of core, one
//! watertight mesh across bricks, the topology of the trilinear interpolant.
//!
//! - [`isosurface`] extracts level `L` of a [`brickvol_store::Store`] at an isovalue (inside is
//!   `value ≥ iso`): the bricks whose footprint range can cross it come from the index alone
//!   ([`active_bricks`]; the rest are never read), each is decoded through the store's bounded
//!   cache and polygonised on rayon's threads with caller-reused buffers, skipping 8³ macro-cells
//!   that cannot cross, and the bricks' border vertices are shared by global lattice-edge keys,
//!   so the [`Mesh`] has no duplicate vertex and no crack. [`isosurface_grid`] does the same on
//!   an unbricked volume (the reference the store is tested against).
//! - [`lod`] joins mixed levels into one surface without cracks: [`lod_cut`] picks each brick's
//!   level (by error tolerance, by distance from a focus point) and balances the cut, and
//!   [`isosurface_lod_into`] polygonises it with transition cells where levels meet.
//! - [`cell`] holds the polygonisation ([`Method`]): marching cubes with the asymptotic decider
//!   on faces and MC33's interior test (tunnels through body saddles, found in closed form), the
//!   1987 table for comparison, and marching tetrahedra.
//! - [`mesh`] measures meshes (area, enclosed volume, [`Topology`]: Euler characteristic,
//!   boundary and non-manifold edges, orientation); [`distance`] the sampled [`hausdorff`]
//!   distance between two; [`write`] writes and reads PLY, OBJ, VTK legacy and STL.
//! - [`squares`]: marching squares on a 2D grid ([`isolines`] → [`Polyline`]s), the asymptotic
//!   decider at saddles ([`saddle_value`]).
//!
//! ```
//! use brickvol_iso::{IsoOptions, isosurface};
//! use brickvol_store::{BuildOptions, NoProgress, Store, build};
//! use brickvol_volume::{Grid, MemoryReader};
//! # let dir = tempfile::tempdir().unwrap();
//! // A ball of radius 9 voxels, positive inside, in a 32³ volume of bricks of 8.
//! let n = 32;
//! let v: Vec<f32> = (0..n * n * n)
//!     .map(|i| {
//!         let p = [i % n, i / n % n, i / (n * n)].map(|c| c as f32 - 15.5);
//!         9.0 - (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt()
//!     })
//!     .collect();
//! let out = dir.path().join("ball.bvol");
//! let options = BuildOptions { brick: 8, ..Default::default() };
//! build(&mut MemoryReader::new(Grid::new([n, n, n]), &v), &out, &options, &NoProgress).unwrap();
//! let store = Store::open(&out).unwrap();
//!
//! let (mesh, stats) = isosurface(&store, &IsoOptions { iso: 0.0, ..Default::default() }).unwrap();
//! let topo = mesh.topology();
//! assert!(topo.is_closed_manifold() && topo.euler == 2); // one closed sphere
//! let area = 4.0 * std::f64::consts::PI * 81.0;
//! assert!((mesh.area() - area).abs() < 0.02 * area);
//! assert!(stats.bricks_skipped > 0); // the corners' bricks cannot cross: never read
//! ```
#![warn(missing_docs)]

pub mod cell;
pub mod distance;
pub mod extract;
pub mod lod;
pub mod mesh;
pub mod squares;
mod surface;
pub mod write;
mod zeroed;

pub use cell::Method;
pub use distance::{Hausdorff, MeshDistance, hausdorff};
pub use extract::{CellCounts, MeshSink};
pub use lod::{LodCut, LodSelect, isosurface_lod_into, lod_cut};
pub use mesh::{Mesh, Topology};
pub use squares::{IsolineError, Polyline, isolines, saddle_value};
pub use surface::{
    Extractor, IsoError, IsoOptions, IsoPhases, IsoStats, active_bricks, isosurface,
    isosurface_grid, isosurface_into,
};
pub use write::{
    MeshFormat, MeshIoError, MeshSource, Spool, SpooledMesh, read_mesh, write_mesh, write_source,
};
