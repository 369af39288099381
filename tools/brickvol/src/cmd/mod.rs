//! One module per command. Each exposes `run`, called by [`run`] with its parsed arguments.

pub mod bench;
pub mod build;
pub mod contour;
pub mod demo;
pub mod extract;
pub mod generate;
pub mod histogram;
pub mod info;
pub mod iso;
pub mod render;
pub mod slice;
pub mod verify;
pub mod view;

use std::path::Path;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use brickvol_store::{Store, StoreOptions};

use crate::cli::Command;

pub fn run(command: Command) -> Result<ExitCode> {
    match command {
        Command::Demo { out, dims } => demo::run(&out, dims),
        Command::Gen(args) => generate::run(&args),
        Command::Build(args) => build::run(&args),
        Command::Info { store, json, brick } => info::run(&store, json, brick),
        Command::Verify {
            store,
            sample,
            json,
        } => verify::run(&store, sample, json),
        Command::Extract(args) => extract::run(&args),
        Command::Slice(args) => slice::run(&args),
        Command::Contour(args) => contour::run(&args),
        Command::Render(args) => render::run(&args),
        Command::Iso(args) => iso::run(&args),
        Command::Histogram(args) => histogram::run(&args),
        Command::View(args) => view::run(&args),
        Command::Bench { what } => bench::run(what),
    }
}

/// Opens a store for reading with a brick cache of `cache_bytes`.
pub fn open_store(path: &Path, cache_bytes: u64) -> Result<Store> {
    Store::open_with(path, &StoreOptions { cache_bytes })
        .with_context(|| format!("cannot open {}", path.display()))
}

/// Fails unless `level` exists in `store`.
pub fn check_level(store: &Store, path: &Path, level: usize) -> Result<()> {
    if level >= store.level_count() {
        bail!(
            "level {level} does not exist; {} has levels 0..={}",
            path.display(),
            store.level_count() - 1
        );
    }
    Ok(())
}

/// The image format named by `path`'s extension (`.png`), for `flag`.
pub fn image_format(path: &Path) -> Result<image::ImageFormat> {
    image::ImageFormat::from_path(path)
        .ok()
        .filter(|f| f.writing_enabled())
        .with_context(|| format!("{}: name the image .png", path.display()))
}
