//! A frame's classification tables, as plain data for every backend: the 1D transfer function
//! per ray stride, the 2D function's baked tables, the pre-integrated tables, and the gradient
//! below which a sample has no normal. The CPU ray caster reads them in place; the GPU renderer
//! uploads the same numbers ([`Classifier::table`], [`Classifier2D::table`],
//! [`PreIntegrated`]), so both classify a sample alike.

use brickvol_store::Store;

use crate::classify::{Classifier, Classifier2D, domain};
use crate::{FramePlan, Mode, PreIntegrated, RenderOptions, TransferFunction};

/// Entries per axis of a pre-integrated table.
pub const PREINT_ENTRIES: usize = 128;

/// The classification tables of one frame.
pub struct FrameTables {
    /// `strides[j]`: the 1D classification for a ray step of `2^j` lattice steps (a brick `j`
    /// levels above the frame's finest takes every `2^j`-th lattice sample); `strides[0]` is the
    /// frame's own step.
    pub strides: Vec<Classifier>,
    /// The 2D transfer function's tables, for DVR with one (after [`FrameTables::prepare`]).
    pub table2d: Option<Classifier2D>,
    /// Pre-integrated tables per stride in use (`preint[j]` for `2^j` lattice steps), for DVR
    /// with `preintegrated` and a 1D function (after [`FrameTables::prepare`]).
    pub preint: Option<Vec<Option<PreIntegrated>>>,
    /// The gradient magnitude (data units per world unit) below which a sample has no normal:
    /// a millionth of the transfer function's domain (the store's value range for a one-value
    /// function) per world unit of the finest voxel; not the data's range, which one outlier can
    /// make as wide as f32's.
    pub min_gradient: f32,
}

impl FrameTables {
    /// The 1D tables of a frame of `opts` under `tf` over `store` (every stride: they are what
    /// the cut's empty-space skipping asks before any brick is chosen).
    pub fn new(store: &Store, tf: &TransferFunction, opts: &RenderOptions) -> FrameTables {
        let levels = store.layout().level_count();
        let range = store.manifest().value_range;
        let voxel = finest_voxel(store);
        let [a, b] = domain(tf).map(f64::from);
        let width = if a < b {
            b - a
        } else {
            range.map_or(0.0, |[lo, hi]| hi - lo)
        };
        FrameTables {
            strides: (0..levels)
                .map(|j| Classifier::new(tf, opts.step * (1u64 << j) as f32))
                .collect(),
            table2d: None,
            preint: None,
            min_gradient: ((width * 1e-6) as f32 / voxel).min(f32::MAX),
        }
    }

    /// The frame's own classification (its step).
    pub fn classify(&self) -> &Classifier {
        &self.strides[0]
    }

    /// Bakes the 2D and pre-integrated tables for the strides `plan`'s drawn bricks use (call
    /// after [`FramePlan::resolve`]).
    pub fn prepare(
        &mut self,
        store: &Store,
        plan: &FramePlan,
        tf: &TransferFunction,
        opts: &RenderOptions,
    ) {
        let levels = self.strides.len();
        let range = store.manifest().value_range;
        let used = strides_used(plan, levels);
        self.preint =
            (opts.preintegrated && opts.mode == Mode::Dvr && opts.tf2d.is_none()).then(|| {
                let r = preint_range(tf, range);
                used.iter()
                    .enumerate()
                    .map(|(j, &u)| {
                        (u && r[0] < r[1])
                            .then(|| {
                                PreIntegrated::new(
                                    tf,
                                    r,
                                    PREINT_ENTRIES,
                                    opts.step * (1u64 << j) as f32,
                                )
                                .ok()
                            })
                            .flatten()
                    })
                    .collect()
            });
        self.table2d = opts
            .tf2d
            .as_ref()
            .filter(|_| opts.mode == Mode::Dvr)
            .map(|t| Classifier2D::new(t, range, store.layout().grid().spacing, opts.step, &used));
    }
}

/// The finest voxel spacing of `store` (world units): the unit of the ray step.
pub fn finest_voxel(store: &Store) -> f32 {
    store
        .layout()
        .grid()
        .spacing
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min) as f32
}

/// The values a pre-integrated table spans: the store's finite range, but no further than eight
/// widths of the transfer function's domain beyond it on either side (one outlier of 1e30 would
/// otherwise put every ordinary value into the table's first cell). A segment end beyond that is
/// clamped to it, which changes only segments that cross more than eight domain widths.
fn preint_range(tf: &TransferFunction, range: Option<[f64; 2]>) -> [f32; 2] {
    let [a, b] = domain(tf).map(f64::from);
    let w = (b - a).max(a.abs().max(b.abs()) * 1e-3).max(1e-3);
    let (wlo, whi) = (a - 8.0 * w, b + 8.0 * w);
    let (lo, hi) = match range {
        Some([lo, hi]) if lo.max(wlo) < hi.min(whi) => (lo.max(wlo), hi.min(whi)),
        _ => (wlo, whi),
    };
    let f = |v: f64| v.clamp(f64::from(f32::MIN), f64::from(f32::MAX)) as f32;
    [f(lo), f(hi)]
}

/// Which strides (`2^j` lattice steps) a frame's drawn bricks use: the finest always.
fn strides_used(plan: &FramePlan, levels: usize) -> Vec<bool> {
    let mut used = vec![false; levels];
    used[0] = true;
    for n in &plan.nodes {
        if let Some(l) = n.draw_level() {
            used[l.saturating_sub(plan.min_level).min(levels - 1)] = true;
        }
    }
    used
}
