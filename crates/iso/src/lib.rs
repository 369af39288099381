//! Isosurfaces and isolines over the bricked store.
//!
//! [`squares`]: marching squares on a 2D grid ([`isolines`] → [`Polyline`]s), the asymptotic
//! decider at saddles ([`saddle_value`]).
#![warn(missing_docs)]

pub mod cell;
pub mod distance;
pub mod extract;
pub mod mesh;
pub mod squares;
mod surface;
pub mod write;

pub use cell::Method;
pub use distance::{Hausdorff, MeshDistance, hausdorff};
pub use extract::CellCounts;
pub use mesh::{Mesh, Topology};
pub use squares::{IsolineError, Polyline, isolines, saddle_value};
pub use surface::{
    IsoError, IsoOptions, IsoPhases, IsoStats, active_bricks, isosurface, isosurface_grid,
};
pub use write::{MeshFormat, MeshIoError, read_mesh, write_mesh};
