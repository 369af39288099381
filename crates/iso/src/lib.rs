//! Isosurfaces and isolines over the bricked store.
#![warn(missing_docs)]

pub mod mesh;

pub use mesh::{Mesh, Topology};
