//! Rendering over the bricked store (DESIGN.md, `crates/render`). This first part holds what every
//! renderer of the project shares: transfer functions, cameras and rays, compositing on a global
//! sample lattice.
//!
//! | item | what it is for |
//! |---|---|
//! | [`TransferFunction`], [`ControlPoint`] | 1D piecewise-linear RGBA over data values: lookup, baked tables, presets, window/level, JSON |
//! | [`TransferFunction::max_opacity`], [`TransferFunction::lipschitz`] | empty-space skipping over a brick's `[min, max]`, and the opacity bound `L·e_b` of a brick's data error |
//! | [`correct_opacity`] | opacity correction for a ray step other than the reference step |
//! | [`TfError`] | what is wrong with a transfer function, where, and what to do |
//! | [`lattice_range`], [`composite`], [`Accumulator`] | front-to-back emission–absorption on one global lattice per ray, with early ray termination bounded by ε |
//! | [`render`], [`RenderOptions`], [`Mode`], [`Shading`], [`Image`], [`FrameStats`], [`RenderError`] | the DVR ray caster over one store level, with brick-level empty-space skipping that changes no pixel (`ess: false` samples everything: the reference) |
//! | [`Camera`], [`Projection`], [`Ray`], [`Aabb`], [`CameraError`], [`MAX_PIXELS`] | perspective and orthographic cameras in world units (look-at, orbit around a volume's box), pixel rays, projection, ray–box clipping |
#![warn(missing_docs)]

mod camera;
mod composite;
mod isoline;
mod raycast;
mod slice;
mod tf;

pub use camera::{Aabb, Camera, CameraError, MAX_PIXELS, Projection, Ray};
pub use composite::{Accumulator, composite, lattice_range};
pub use isoline::{IsolineError, Polyline, isolines, saddle_value};
pub use raycast::{FrameStats, Image, Mode, RenderError, RenderOptions, Shading, render};
pub use slice::{
    BACKGROUND, Basis, Colormap, Plane, Slice, SliceError, SliceFrame, SliceOptions, Window,
    draw_polyline, slice,
};
pub use tf::{ControlPoint, PRESETS, TfError, TransferFunction, correct_opacity};
