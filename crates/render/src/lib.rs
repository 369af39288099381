//! Rendering over the bricked store (DESIGN.md, `crates/render`). This first part holds what every
//! renderer of the project shares: transfer functions, cameras and rays, compositing on a global
//! sample lattice.
//!
//! **Hard numbers.** Transfer functions are tabulated over their own domain (first to last
//! control point; values beyond clamp to the ends), never over the data's range, so an outlier
//! (one voxel of 1e30) changes nothing elsewhere. A sample whose trilinear value is not finite
//! takes its nearest voxel's value (the store kernel's rule: ±Inf voxels render as cubes of ±Inf,
//! in the transfer function's end colours, in every mode; NaN stays "no data": transparent in DVR,
//! left out of projections, no crossing for isosurfaces); a gradient that is not finite leaves a
//! sample unshaded. Every mode reports a finite error estimate (see [`FrameStats`]).
//!
//! | item | what it is for |
//! |---|---|
//! | [`TransferFunction`], [`ControlPoint`] | 1D piecewise-linear RGBA over data values: lookup, baked tables, presets, window/level, JSON |
//! | [`TransferFunction::max_opacity`], [`TransferFunction::lipschitz`] | empty-space skipping over a brick's `[min, max]`, and the opacity bound `L·e_b` of a brick's data error |
//! | [`correct_opacity`] | opacity correction for a ray step other than the reference step |
//! | [`TransferFunction2D`], [`Widget`], [`BoxWidget`], [`TriangleWidget`], [`Table2D`], [`PRESETS_2D`], [`gradient_bound`] | 2D transfer functions over value × gradient magnitude (Kindlmann & Durkin; Kniss et al.'s box and triangle widgets): eval, a conservative opacity bound over a box for empty-space skipping, baked 2D tables, presets, JSON |
//! | [`PreIntegrated`] | pre-integrated tables of a 1D transfer function (Engel, Kraus & Ertl 2001): the premultiplied RGBA of a ray segment from its front and back values |
//! | [`histogram_2d`], [`histogram_2d_with`], [`Histogram2D`], [`Histogram2DOptions`], [`coarse_level`], [`max_gradient`], [`HistogramError`] | value × gradient-magnitude histograms of one level, read brick by brick, for designing 2D transfer functions |
//! | [`TfError`] | what is wrong with a transfer function, where, and what to do |
//! | [`lattice_range`], [`composite`], [`Accumulator`] | front-to-back emission–absorption on one global lattice per ray, with early ray termination bounded by ε |
//! | [`render`], [`Renderer`], [`Wait`], [`RenderOptions`], [`Mode`], [`Shading`], [`Image`], [`FrameStats`], [`RenderError`] | the ray caster (DVR, MIP, MinIP, average, isosurface) over the frame's cut: level of detail by a pixel tolerance, seam-free mixed levels, empty-space skipping by bricks and macro-cells that changes no pixel, early ray termination, streaming through the prefetcher with progressive frames |
//! | [`Scene`], [`SceneCamera`], [`SceneError`] | a frame's settings as a JSON scene file |
//! | [`slice()`], [`Plane`], [`Basis`], [`SliceOptions`], [`SliceFrame`], [`Slice`], [`SliceError`], [`Window`], [`Colormap`], [`BACKGROUND`], [`draw_polyline`] | MPR: axis and oblique planes through any level in world units, window/level, colormaps, isolines drawn over |
//! | [`isolines`], [`Polyline`], [`saddle_value`], [`IsolineError`] | marching squares with the asymptotic decider at saddles: re-exported from [`brickvol_iso::squares`], where they live (the slice's isolines and the isosurface work share one implementation) |
//! | [`Camera`], [`Projection`], [`Ray`], [`Aabb`], [`CameraError`], [`MAX_PIXELS`] | perspective and orthographic cameras in world units (look-at, orbit around a volume's box), pixel rays, projection, ray–box clipping |
#![warn(missing_docs)]

mod camera;
mod classify;
mod composite;
mod histogram;
mod plan;
mod preint;
mod raycast;
mod scene;
mod slice;
mod tf;
mod tf2d;

pub use brickvol_iso::squares::{IsolineError, Polyline, isolines, saddle_value};
pub use camera::{Aabb, Camera, CameraError, MAX_PIXELS, Projection, Ray};
pub use composite::{Accumulator, composite, lattice_range};
pub use histogram::{
    Histogram2D, Histogram2DOptions, HistogramError, coarse_level, histogram_2d, histogram_2d_with,
    max_gradient,
};
pub use preint::{MAX_PREINT_ENTRIES, PreIntegrated};
pub use raycast::{
    FrameStats, Image, Mode, RenderError, RenderOptions, Renderer, Shading, Wait, render,
};
pub use scene::{Scene, SceneCamera, SceneError};
pub use slice::{
    BACKGROUND, Basis, Colormap, Plane, Slice, SliceError, SliceFrame, SliceOptions, Window,
    draw_polyline, slice,
};
pub use tf::{ControlPoint, PRESETS, TfError, TransferFunction, correct_opacity};
pub use tf2d::{
    BoxWidget, PRESETS_2D, Table2D, TransferFunction2D, TriangleWidget, Widget, gradient_bound,
};
