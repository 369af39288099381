//! Isosurfaces and isolines over the bricked store.
#![warn(missing_docs)]

pub mod mesh;
pub mod write;

pub use mesh::{Mesh, Topology};
pub use write::{MeshFormat, MeshIoError, read_mesh, write_mesh};
