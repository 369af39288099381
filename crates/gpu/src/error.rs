//! The crate's one error type: what failed, on which adapter, and what to do about it.

use brickvol_store::BrickKey;

/// What can go wrong setting up the device, sizing the pool or talking to the GPU.
///
/// A wgpu validation or out-of-memory error never panics: the device's uncaptured-error handler
/// and the error scopes of [`crate::Gpu::scoped`] turn it into [`GpuError::Validation`] or
/// [`GpuError::OutOfMemory`].
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    /// No adapter on the backends tried.
    #[error(
        "no GPU adapter found on the {backends} backend(s){env}: install Mesa's lavapipe \
         (`apt-get install mesa-vulkan-drivers`, or run scripts/gpu-setup.sh), or use the GL \
         backend (`WGPU_BACKEND=gl`: Mesa's llvmpipe through EGL, libEGL_mesa.so.0 from the \
         libegl-mesa0 package), or render on the CPU (drop --gpu)"
    )]
    NoAdapter {
        /// The backends searched, e.g. "vulkan, gl".
        backends: String,
        /// " (from WGPU_BACKEND=…)" when the environment chose them, else empty.
        env: String,
    },
    /// Adapters exist, but none matches the selector.
    #[error(
        "no GPU adapter matches --adapter '{wanted}'; the adapters here are: {available} \
         (name a part of one, case-insensitive, or a backend: 'vulkan', 'gl')"
    )]
    NoMatchingAdapter {
        /// The selector given.
        wanted: String,
        /// Every adapter found, one label each.
        available: String,
    },
    /// The adapter refused to open a device.
    #[error("adapter '{adapter}' could not open a device: {message}")]
    RequestDevice {
        /// The adapter's label.
        adapter: String,
        /// wgpu's reason.
        message: String,
    },
    /// A wgpu validation error: a bug in what this crate asked of the device (or a limit it did
    /// not check), reported instead of wgpu's default panic.
    #[error("GPU validation error during {what} on '{adapter}': {message}")]
    Validation {
        /// The operation, e.g. "creating the brick pool".
        what: String,
        /// The adapter's label.
        adapter: String,
        /// wgpu's description.
        message: String,
    },
    /// The device ran out of memory.
    #[error("GPU out of memory during {what} on '{adapter}': {message} (lower --gpu-budget)")]
    OutOfMemory {
        /// The operation.
        what: String,
        /// The adapter's label.
        adapter: String,
        /// wgpu's description.
        message: String,
    },
    /// An internal error of wgpu or the driver.
    #[error("GPU internal error during {what} on '{adapter}': {message}")]
    Internal {
        /// The operation.
        what: String,
        /// The adapter's label.
        adapter: String,
        /// wgpu's description.
        message: String,
    },
    /// The device was lost (driver reset, or destroyed).
    #[error("the GPU device of '{adapter}' was lost: {message}")]
    DeviceLost {
        /// The adapter's label.
        adapter: String,
        /// The driver's reason.
        message: String,
    },
    /// Waiting on the device failed or timed out.
    #[error("waiting for the GPU ('{adapter}') during {what} failed: {message}")]
    Poll {
        /// The operation.
        what: String,
        /// The adapter's label.
        adapter: String,
        /// wgpu's reason.
        message: String,
    },
    /// A buffer could not be mapped for reading back.
    #[error("reading back a GPU buffer during {what} failed: {message}")]
    Map {
        /// The operation.
        what: String,
        /// wgpu's reason.
        message: String,
    },
    /// The adapter lacks something the pool needs (a filterable format, a large enough 3D
    /// texture).
    #[error("adapter '{adapter}' cannot hold the brick pool: {message}")]
    Unsupported {
        /// The adapter's label.
        adapter: String,
        /// What is missing, and what to do.
        message: String,
    },
    /// The budget does not hold a single brick slot.
    #[error(
        "a GPU budget of {budget} bytes holds no brick slot: one slot of {edge}³ {format} texels \
         takes {slot_bytes} bytes (raise --gpu-budget to at least {min_mib} MiB)"
    )]
    BudgetTooSmall {
        /// The budget asked for.
        budget: u64,
        /// Slot edge in texels (`B + 2A`).
        edge: usize,
        /// The texel format.
        format: &'static str,
        /// Bytes of one slot.
        slot_bytes: u64,
        /// The smallest budget that holds one slot, in MiB (rounded up).
        min_mib: u64,
    },
    /// A size computation overflowed (absurd dims or budget).
    #[error("{what} overflows: {detail}")]
    Overflow {
        /// What was being sized.
        what: &'static str,
        /// The numbers involved.
        detail: String,
    },
    /// A brick does not fit the pool it is uploaded to (another store's brick).
    #[error(
        "{key} does not fit the brick pool: {detail} (a pool holds the bricks of the store it was \
         made for)"
    )]
    BrickMismatch {
        /// The brick.
        key: BrickKey,
        /// How it differs.
        detail: String,
    },
    /// A brick key outside the page table's layout.
    #[error("{key} is not a brick of this store's layout ({levels} levels)")]
    NoSuchBrick {
        /// The brick.
        key: BrickKey,
        /// Levels of the layout.
        levels: usize,
    },
    /// The frame's options are invalid, or the store could not deliver a brick: the CPU
    /// renderer's error, word for word.
    #[error(transparent)]
    Render(#[from] brickvol_frame::RenderError),
    /// A complete frame cannot finish: rays wait for bricks that cannot be made resident.
    #[error("the GPU frame cannot complete: {rays} rays wait for bricks; {detail}")]
    Stalled {
        /// Rays still waiting.
        rays: u32,
        /// Why, and what to do.
        detail: String,
    },
    /// A slot index outside the pool (or beyond what the page table can encode).
    #[error("slot {slot} is outside the brick pool ({slots} slots)")]
    NoSuchSlot {
        /// The slot.
        slot: u32,
        /// Slots of the pool (or the page table's limit).
        slots: u32,
    },
}

/// The crate's result type.
pub type Result<T, E = GpuError> = std::result::Result<T, E>;
