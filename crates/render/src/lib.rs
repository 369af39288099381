//! Rendering over the bricked store (DESIGN.md, `crates/render`). This first part holds what every
//! renderer of the project shares and decides with: transfer functions.
//!
//! | item | what it is for |
//! |---|---|
//! | [`TransferFunction`], [`ControlPoint`] | 1D piecewise-linear RGBA over data values: lookup, baked tables, presets, window/level, JSON |
//! | [`TransferFunction::max_opacity`], [`TransferFunction::lipschitz`] | empty-space skipping over a brick's `[min, max]`, and the opacity bound `L·e_b` of a brick's data error |
//! | [`correct_opacity`] | opacity correction for a ray step other than the reference step |
//! | [`TfError`] | what is wrong with a transfer function, where, and what to do |
#![warn(missing_docs)]

mod tf;

pub use tf::{ControlPoint, PRESETS, TfError, TransferFunction, correct_opacity};
