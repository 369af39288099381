//! The frame layer (DESIGN.md, "frame layer"): what every renderer of the project shares, so the
//! CPU ray caster (`brickvol-render`), the wgpu renderer (`brickvol-gpu`) and the viewer draw a
//! scene the same way. Nothing here knows a backend: a frame is resolved from a [`Scene`], its
//! cut and load order are found from the store's index ([`FramePlan`]), a backend says which
//! bricks it holds ([`Residency`]), and the transfer function is classified into plain tables
//! ([`FrameTables`]) that a CPU reads in place and a GPU uploads.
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
//! | [`Scene`], [`SceneCamera`], [`Resolved`], [`SceneError`] | a frame's settings as a JSON scene file, and their one resolution against a store into camera, transfer function and options, every number checked with its source named |
//! | [`Mode`], [`Shading`], [`RenderOptions`], [`Wait`], [`Image`], [`FrameStats`], [`RenderError`], [`Cancel`] | what a frame is asked to be and what it reports, for every renderer |
//! | [`PlannedFrame`] | a frame's cut, tables and load order as a renderer keeps them while camera, transfer function and options stay |
//! | [`FramePlan`], [`PlanOptions`], [`Node`], [`Band`], [`LoadOrder`], [`load_priority`], [`Relevance`], [`Residency`] | the frame's cut (bricks, levels, the seam level field), what each brick needs, the exact load order, and where a backend holds bricks |
//! | [`FrameTables`], [`Classifier`], [`Classifier2D`], [`Columns2D`], [`TABLE`] | the classification tables of a frame: 1D per ray stride, 2D, pre-integrated, as plain data |
//! | [`TransferFunction`], [`ControlPoint`], [`PRESETS`], [`TfError`], [`correct_opacity`] | 1D piecewise-linear RGBA over data values: lookup, baked tables, presets, window/level, JSON |
//! | [`TransferFunction2D`], [`Widget`], [`BoxWidget`], [`TriangleWidget`], [`Table2D`], [`PRESETS_2D`], [`gradient_bound`] | 2D transfer functions over value × gradient magnitude (Kindlmann & Durkin; Kniss et al.'s widgets) |
//! | [`PreIntegrated`], [`MAX_PREINT_ENTRIES`] | pre-integrated tables of a 1D transfer function (Engel, Kraus & Ertl 2001) |
//! | [`lattice_range`], [`composite`], [`Accumulator`] | front-to-back emission–absorption on one global lattice per ray, with early ray termination bounded by ε |
//! | [`Camera`], [`Projection`], [`Ray`], [`Aabb`], [`CameraError`], [`MAX_PIXELS`] | perspective and orthographic cameras in world units (look-at, orbit around a volume's box), pixel rays, projection, ray–box clipping |
#![warn(missing_docs)]

mod camera;
mod classify;
mod composite;
pub mod limits;
mod options;
mod plan;
mod planned;
mod preint;
mod scene;
mod tables;
mod tf;
mod tf2d;

pub use camera::{Aabb, Camera, CameraError, MAX_PIXELS, PatientAxes, Projection, Ray};
pub use classify::{Classifier, Classifier2D, Columns2D, TABLE, domain, domain_2d};
pub use composite::{Accumulator, composite, lattice_range};
pub use options::{Cancel, FrameStats, Image, Mode, RenderError, RenderOptions, Shading, Wait};
pub use plan::{
    Band, FramePlan, LoadOrder, Node, PlanOptions, Relevance, Residency, bin_slopes, load_priority,
};
pub use planned::PlannedFrame;
pub use preint::{MAX_PREINT_ENTRIES, PreIntegrated};
pub use scene::{DEFAULT_SIZE, Resolved, Scene, SceneCamera, SceneError};
pub use tables::{FrameTables, PREINT_ENTRIES, finest_voxel};
pub use tf::{ControlPoint, PRESETS, TfError, TransferFunction, correct_opacity};
pub use tf2d::{
    BoxWidget, PRESETS_2D, Table2D, TransferFunction2D, TriangleWidget, Widget, gradient_bound,
};
