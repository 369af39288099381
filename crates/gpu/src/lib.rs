//! The groundwork of brickvol's wgpu renderer, starting with a headless device.
//!
//! - [`Gpu`] ([`device`]): a device on a chosen adapter (`WGPU_BACKEND`, `--adapter NAME`;
//!   [`list_adapters`] for `--adapter list`), what the adapter offers ([`AdapterSummary`]), and
//!   every wgpu error as a [`GpuError`], never a panic.
#![warn(missing_docs)]

pub mod device;
mod error;

pub use device::{AdapterSummary, Gpu, GpuOptions, list_adapters};
pub use error::{GpuError, Result};
