//! Isosurfaces and isolines over the bricked store.
//!
//! [`squares`]: marching squares on a 2D grid ([`isolines`] → [`Polyline`]s), the asymptotic
//! decider at saddles ([`saddle_value`]).
#![warn(missing_docs)]

pub mod mesh;
pub mod squares;

pub use mesh::{Mesh, Topology};
pub use squares::{IsolineError, Polyline, isolines, saddle_value};
