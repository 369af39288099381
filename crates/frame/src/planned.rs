//! A frame's cut, classification tables and load order together, as both renderers keep them
//! between frames: made once for a camera, transfer function and options, re-used while those
//! stay (only what is drawn is resolved again as bricks arrive).

use std::time::Instant;

use brickvol_store::Store;

use crate::{
    Camera, FramePlan, FrameTables, LoadOrder, PlanOptions, Relevance, RenderOptions,
    TransferFunction, bin_slopes,
};

/// The cut, tables and load order of frames of one camera, transfer function and options.
pub struct PlannedFrame {
    /// The camera it was made for.
    pub cam: Camera,
    /// The transfer function it was made for.
    pub tf: TransferFunction,
    /// The options it was made for.
    pub opts: RenderOptions,
    /// The cut.
    pub plan: FramePlan,
    /// The classification tables (1D per stride; [`FrameTables::prepare`] per frame).
    pub tables: FrameTables,
    /// What a complete frame loads, in order.
    pub load: LoadOrder,
    /// Seconds it took to make.
    pub seconds_plan: f64,
}

impl PlannedFrame {
    /// The frame's cut within 3/4 of the store's cache budget (so what is drawn stays resident
    /// beside the other users of the cache), its tables and its load order.
    pub fn new(
        store: &Store,
        cam: &Camera,
        tf: &TransferFunction,
        opts: &RenderOptions,
    ) -> PlannedFrame {
        let started = Instant::now();
        let tables = FrameTables::new(store, tf, opts);
        let relevance =
            Relevance::of_frame(opts, tf, tables.classify(), store.manifest().value_range);
        let slopes = bin_slopes(store, tf);
        let plan = FramePlan::new(
            store,
            cam,
            &relevance,
            slopes.as_deref(),
            tf,
            &PlanOptions {
                min_level: opts.level,
                tolerance: opts.tolerance,
                ess: opts.ess,
                budget: store.cache().budget() / 4 * 3,
            },
        );
        drop(relevance);
        let load = plan.load_order(store.layout());
        PlannedFrame {
            cam: *cam,
            tf: tf.clone(),
            opts: opts.clone(),
            plan,
            tables,
            load,
            seconds_plan: started.elapsed().as_secs_f64(),
        }
    }

    /// Whether it was made for this camera, transfer function and options.
    pub fn is_for(&self, cam: &Camera, tf: &TransferFunction, opts: &RenderOptions) -> bool {
        self.cam == *cam && self.tf == *tf && self.opts == *opts
    }

    /// `kept` made for these (a new one unless the kept one is for them); returns whether the
    /// kept one was re-used.
    pub fn keep(
        kept: &mut Option<PlannedFrame>,
        store: &Store,
        cam: &Camera,
        tf: &TransferFunction,
        opts: &RenderOptions,
    ) -> bool {
        if kept.as_ref().is_some_and(|k| k.is_for(cam, tf, opts)) {
            return true;
        }
        *kept = Some(PlannedFrame::new(store, cam, tf, opts));
        false
    }
}
