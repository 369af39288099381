//! Isosurfaces and isolines over the bricked store.
#![warn(missing_docs)]

pub mod cell;
pub mod extract;
pub mod mesh;
mod surface;
pub mod write;

pub use cell::Method;
pub use extract::CellCounts;
pub use mesh::{Mesh, Topology};
pub use surface::{
    IsoError, IsoOptions, IsoPhases, IsoStats, active_bricks, isosurface, isosurface_grid,
};
pub use write::{MeshFormat, MeshIoError, read_mesh, write_mesh};
