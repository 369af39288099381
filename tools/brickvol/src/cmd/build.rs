//! `brickvol build`: stream a volume once into a store.

use std::path::Path;
use std::process::ExitCode;

use anyhow::{Context, Result, anyhow, bail};
use brickvol_store::{BuildOptions, BuildSummary, StoreError, build};
use brickvol_volume::{Endian, OpenOptions, RawLayout, SourceType, VolumeReader};

use crate::cli::BuildArgs;
use crate::outln;
use crate::progress;

pub fn run(args: &BuildArgs) -> Result<ExitCode> {
    let mut reader = open_input(args)?;
    let opts = build_options(args)?;
    let report = build_store(reader.as_mut(), &args.output, &opts, args.json)?;
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&report)?);
    }
    Ok(ExitCode::SUCCESS)
}

/// Opens the input of `build`: synthetic:NAME, a raw file with --dims/--type, or any format.
pub fn open_input(args: &BuildArgs) -> Result<Box<dyn VolumeReader>> {
    if let Some(name) = args.input.strip_prefix("synthetic:") {
        return Ok(brickvol_synthetic::dataset(name, args.dims, args.seed)?);
    }
    let path = Path::new(&args.input);
    let raw = match (args.dims, &args.scalar) {
        (Some(dims), Some(t)) => {
            let mut layout = RawLayout::new(dims, SourceType::parse(t)?);
            layout.endian = Endian::parse(&args.endian)?;
            layout.offset = args.offset;
            if let Some(s) = args.spacing {
                layout.spacing = s;
            }
            Some(layout)
        }
        (None, None) => None,
        _ => bail!("a raw input needs both --dims X,Y,Z and --type u8|u16|i16|f32"),
    };
    brickvol_volume::open(path, &OpenOptions { raw })
        .with_context(|| format!("cannot read {}", path.display()))
}

/// The library's options from the flags (whose defaults are [`BuildOptions::default`]'s).
pub fn build_options(args: &BuildArgs) -> Result<BuildOptions> {
    Ok(BuildOptions {
        brick: args.brick,
        apron: args.apron,
        max_levels: args.levels,
        memory: args
            .memory
            .checked_mul(1 << 20)
            .context("--memory is too large")?,
        threads: args.threads,
        filter: args.filter.into(),
        shuffle: !args.no_shuffle,
        overwrite: args.force,
        spill: args.spill.into(),
        orientation: args.orientation,
    })
}

/// Peak resident memory of this process so far (VmHWM), bytes.
pub fn peak_rss() -> Option<u64> {
    proc_status("VmHWM:")
}

/// A memory line of `/proc/self/status` (`VmHWM:`, `RssAnon:`, `RssFile:`), bytes.
pub fn proc_status(key: &str) -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with(key))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// What `build --json` prints: the library's summary, throughput and the process's peak RSS.
#[derive(serde::Serialize)]
pub struct BuildReport {
    #[serde(flatten)]
    pub summary: BuildSummary,
    pub mb_per_s: f64,
    pub peak_rss_bytes: Option<u64>,
}

/// Builds `output` from `reader` with a progress bar; prints the summary unless `json`.
pub fn build_store(
    reader: &mut dyn VolumeReader,
    output: &Path,
    opts: &BuildOptions,
    json: bool,
) -> Result<BuildReport> {
    let info = reader.info().clone();
    // Announced when the build starts, so a rejected option or output path is the only message.
    let banner = (!json).then(|| {
        format!(
            "building {} ({} {}×{}×{} {}, spacing {:?}) → {}",
            info.path.display(),
            info.format,
            info.grid.dims[0],
            info.grid.dims[1],
            info.grid.dims[2],
            info.scalar,
            info.grid.spacing,
            output.display()
        )
    });
    let bar = progress::BuildBar::new(json, banner);
    let summary = build(reader, output, opts, &bar).map_err(|e| in_flags(e, output))?;
    bar.finish();
    let report = BuildReport {
        mb_per_s: summary.mb_per_s(),
        peak_rss_bytes: peak_rss(),
        summary,
    };
    if !json {
        print_summary(&report);
    }
    Ok(report)
}

/// A build error in the CLI's words: an option becomes its flag (`brick edge 48: ...` becomes
/// `--brick 48: ...`), an existing output says how to replace it, anything else names the store
/// being built.
fn in_flags(e: StoreError, output: &Path) -> anyhow::Error {
    match e {
        StoreError::InvalidOption {
            option,
            value,
            reason,
            ..
        } => {
            let flag = match option {
                "brick" => "--brick",
                "apron" => "--apron",
                "max_levels" => "--levels",
                "threads" => "--threads",
                "memory" => "--memory",
                other => other,
            };
            anyhow!("{flag} {value}: {reason}")
        }
        StoreError::OutputExists { path } => anyhow!(
            "{} already exists; remove it or pass --force to replace it",
            path.display()
        ),
        // Names the output already; "building X: X: ..." would say it twice.
        e @ StoreError::BadOutput { .. } => e.into(),
        e => anyhow::Error::new(e).context(format!("building {}", output.display())),
    }
}

fn print_summary(r: &BuildReport) {
    let s = &r.summary;
    for w in &s.warnings {
        eprintln!("warning: {w}");
    }
    outln!(
        "built {} in {:.2} s: {:.0} MB/s of input, {:.1} MB → {:.1} MB (level-0 ratio {:.2}), peak RSS {}",
        s.path.display(),
        s.seconds,
        r.mb_per_s,
        s.input_bytes as f64 / 1e6,
        s.store_bytes as f64 / 1e6,
        s.level0_ratio,
        r.peak_rss_bytes
            .map_or("?".into(), |b| format!("{} MiB", b >> 20)),
    );
    outln!("level  dims               bricks   uniform   payload MB   error bound   encode s");
    for l in &s.levels {
        outln!(
            "{:>5}  {:>5}×{:>5}×{:>5}  {:>7}  {:>8}  {:>11.2}  {:>12.4}  {:>9.3}",
            l.level,
            l.dims[0],
            l.dims[1],
            l.dims[2],
            l.bricks,
            l.uniform_bricks,
            l.payload_bytes as f64 / 1e6,
            l.error_max,
            l.encode_seconds
        );
    }
}
