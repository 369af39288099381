//! Rendering over the bricked store (DESIGN.md, `crates/render`): the CPU ray caster, slicing
//! (MPR) and isolines, and the histograms that design transfer functions. What every renderer
//! shares (scenes, cameras, transfer functions and their tables, the frame's cut and load order)
//! is the frame layer, `brickvol-frame`, re-exported here so that a user of one crate has
//! everything a CPU frame needs.
//!
//! | item | what it is for |
//! |---|---|
//! | [`render`], [`Renderer`] | the CPU ray caster (DVR, MIP, MinIP, average, isosurface) over the frame's cut: level of detail by a pixel tolerance, seam-free mixed levels, empty-space skipping by bricks and macro-cells that changes no pixel, early ray termination, streaming through the prefetcher with progressive, cancellable frames on its own thread pool |
//! | [`histogram_2d`], [`histogram_2d_with`], [`Histogram2D`], [`Histogram2DOptions`], [`coarse_level`], [`max_gradient`], [`HistogramError`] | value × gradient-magnitude histograms of one level, read brick by brick, for designing 2D transfer functions |
//! | [`slice()`], [`Plane`], [`Basis`], [`SliceOptions`], [`SliceFrame`], [`Slice`], [`SliceError`], [`Window`], [`Colormap`], [`BACKGROUND`], [`draw_polyline`] | MPR: axis and oblique planes through any level in world units, window/level, colormaps, isolines drawn over |
//! | [`isolines`], [`Polyline`], [`saddle_value`], [`IsolineError`] | marching squares with the asymptotic decider at saddles: re-exported from [`brickvol_iso::squares`], where they live |
//! | the frame layer's items | [`Scene`], [`Camera`], [`TransferFunction`], [`TransferFunction2D`], [`RenderOptions`], [`Mode`], [`FrameStats`], … (see `brickvol_frame`) |
#![warn(missing_docs)]

mod histogram;
mod raycast;
mod slice;

pub use brickvol_frame::*;
pub use brickvol_iso::squares::{IsolineError, Polyline, isolines, saddle_value};
pub use histogram::{
    Histogram2D, Histogram2DOptions, HistogramError, coarse_level, histogram_2d, histogram_2d_with,
    max_gradient,
};
pub use raycast::{Renderer, render};
pub use slice::{
    BACKGROUND, Basis, Colormap, Plane, Slice, SliceError, SliceFrame, SliceOptions, Window,
    draw_polyline, slice,
};
