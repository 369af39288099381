//! `brickvol`: build, inspect, verify, extract and benchmark bricked multiresolution volume stores.

mod bench;
mod progress;

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use brickvol_store::{BuildOptions, Filter, Store, StoreOptions, build, verify};
use brickvol_volume::{
    Endian, OpenOptions, RawLayout, Region, SourceType, VolumeReader, create_writer,
};
use clap::{Args, Parser, Subcommand, ValueEnum};

#[derive(Parser)]
#[command(
    name = "brickvol",
    version,
    about = "Bricked multiresolution volumes far larger than memory"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the whole pipeline on a built-in synthetic CT phantom: generate, build, info, slice PNG.
    Demo {
        /// Output folder.
        #[arg(long, default_value = "out/demo")]
        out: PathBuf,
        /// Phantom size X,Y,Z.
        #[arg(long, default_value = "256,256,400", value_parser = parse_dims)]
        dims: [usize; 3],
    },
    /// Write a synthetic dataset to a file (.raw with JSON sidecar, .nrrd or .vtk).
    Gen {
        /// Dataset name (see --list); NAME:TYPE picks a stored type where offered.
        name: Option<String>,
        #[arg(short, long)]
        output: Option<PathBuf>,
        #[arg(long, value_parser = parse_dims)]
        dims: Option<[usize; 3]>,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// List the datasets.
        #[arg(long)]
        list: bool,
    },
    /// Stream a volume once into a bricked LOD store NAME.bvol.
    Build(BuildArgs),
    /// Print a store's manifest, level table and histogram.
    Info {
        store: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Check every checksum, index bound and brick min/max; exit 1 if anything is wrong.
    Verify {
        store: PathBuf,
        /// Check min/max of every N-th brick (1 = all).
        #[arg(long, default_value_t = 1)]
        sample: usize,
        #[arg(long)]
        json: bool,
    },
    /// Read a level (or a region of it) back into a volume file (.raw, .nrrd or .vtk).
    Extract {
        store: PathBuf,
        #[arg(long, default_value_t = 0)]
        level: usize,
        /// x0,y0,z0:x1,y1,z1 (half-open voxel indices of that level).
        #[arg(long)]
        region: Option<String>,
        #[arg(short, long)]
        output: PathBuf,
    },
    /// Write an axis-aligned slice of a level as an 8-bit PNG with window/level.
    Slice {
        store: PathBuf,
        #[arg(long, value_enum, default_value_t = Axis::Z)]
        axis: Axis,
        /// Slice index (default: the middle).
        #[arg(long)]
        index: Option<usize>,
        #[arg(long, default_value_t = 0)]
        level: usize,
        /// Window centre,width in data units (default: the value range).
        #[arg(long, value_parser = parse_window)]
        window: Option<(f64, f64)>,
        #[arg(short, long)]
        output: PathBuf,
    },
    /// Benchmarks with tables and plots in an output folder.
    Bench {
        #[command(subcommand)]
        what: bench::BenchCommand,
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum Axis {
    X,
    Y,
    Z,
}

#[derive(Args, Clone)]
pub struct BuildArgs {
    /// Input: a volume file, a slice directory, or synthetic:NAME.
    pub input: String,
    #[arg(short, long)]
    pub output: PathBuf,
    /// Raw input: dims X,Y,Z.
    #[arg(long, value_parser = parse_dims)]
    pub dims: Option<[usize; 3]>,
    /// Raw input: voxel type (u8, i8, u16, i16, u32, i32, f32, f64).
    #[arg(long = "type")]
    pub scalar: Option<String>,
    /// Raw input: byte order.
    #[arg(long, default_value = "little")]
    pub endian: String,
    /// Raw input: spacing X,Y,Z.
    #[arg(long, value_parser = parse_f3)]
    pub spacing: Option<[f64; 3]>,
    /// Raw input: bytes to skip before the first voxel.
    #[arg(long, default_value_t = 0)]
    pub offset: u64,
    /// Brick edge (power of two).
    #[arg(long, default_value_t = 64)]
    pub brick: usize,
    /// Apron voxels on every side.
    #[arg(long, default_value_t = 1)]
    pub apron: usize,
    /// Number of levels (default: down to one brick).
    #[arg(long)]
    pub levels: Option<usize>,
    /// Memory budget for build buffers, MiB.
    #[arg(long, default_value_t = 512)]
    pub memory: u64,
    #[arg(long)]
    pub threads: Option<usize>,
    #[arg(long, value_enum, default_value_t = FilterArg::Mean)]
    pub filter: FilterArg,
    /// Do not byte-shuffle payloads before LZ4.
    #[arg(long)]
    pub no_shuffle: bool,
    /// Keep slab rings of levels with large slices in scratch files (auto: a ring over an eighth of --memory).
    #[arg(long, value_enum, default_value_t = SpillArg::Auto)]
    pub spill: SpillArg,
    /// Replace an existing store.
    #[arg(long)]
    pub force: bool,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
    /// Seed for synthetic:NAME inputs.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum SpillArg {
    Auto,
    On,
    Off,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum FilterArg {
    Mean,
    Max,
}

fn parse_dims(s: &str) -> Result<[usize; 3], String> {
    let v: Vec<usize> = s
        .split([',', 'x'])
        .map(|t| {
            t.trim()
                .parse::<usize>()
                .map_err(|_| format!("'{s}' is not X,Y,Z (three positive integers)"))
        })
        .collect::<Result<_, _>>()?;
    let d: [usize; 3] = v
        .try_into()
        .map_err(|_| format!("'{s}' is not X,Y,Z (three positive integers)"))?;
    if d.contains(&0) {
        return Err(format!("'{s}': every dimension must be at least 1"));
    }
    Ok(d)
}

fn parse_f3(s: &str) -> Result<[f64; 3], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|t| {
            t.trim()
                .parse::<f64>()
                .map_err(|_| format!("'{s}' is not three numbers X,Y,Z"))
        })
        .collect::<Result<_, _>>()?;
    v.try_into()
        .map_err(|_| format!("'{s}' is not three numbers X,Y,Z"))
}

fn parse_window(s: &str) -> Result<(f64, f64), String> {
    let (c, w) = s
        .split_once(',')
        .ok_or_else(|| format!("'{s}' is not CENTRE,WIDTH"))?;
    let c: f64 = c
        .trim()
        .parse()
        .map_err(|_| format!("'{s}' is not CENTRE,WIDTH"))?;
    let w: f64 = w
        .trim()
        .parse()
        .map_err(|_| format!("'{s}' is not CENTRE,WIDTH"))?;
    if !(w > 0.0 && w.is_finite() && c.is_finite()) {
        return Err(format!("'{s}': the width must be positive"));
    }
    Ok((c, w))
}

/// `println!` that ends the process quietly when stdout is closed (`brickvol info | head`) instead
/// of panicking on the broken pipe.
#[macro_export]
macro_rules! outln {
    ($($t:tt)*) => {
        $crate::out_line(&format!($($t)*))
    };
}

pub fn out_line(line: &str) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    if let Err(e) = writeln!(out, "{line}")
        && e.kind() == std::io::ErrorKind::BrokenPipe
    {
        std::process::exit(0);
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::Demo { out, dims } => demo(&out, dims),
        Command::Gen {
            name,
            output,
            dims,
            seed,
            list,
        } => {
            if list || name.is_none() {
                for n in brickvol_synthetic::names() {
                    let d = brickvol_synthetic::default_dims(n).unwrap_or([0; 3]);
                    outln!(
                        "{n:<22} {:>5}×{}×{}  {}",
                        d[0],
                        d[1],
                        d[2],
                        brickvol_synthetic::describe(n)
                    );
                }
                return Ok(ExitCode::SUCCESS);
            }
            let output = output.context("gen needs -o FILE (.raw, .nrrd or .vtk)")?;
            gen_file(name.as_deref().unwrap(), dims, seed, &output)?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Build(args) => {
            let summary = run_build(&args)?;
            if args.json {
                outln!("{}", serde_json::to_string_pretty(&summary)?);
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Info { store, json } => {
            info(&store, json)?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Verify {
            store,
            sample,
            json,
        } => {
            let bar = progress::Bar::count("verifying bricks");
            let report = verify(&store, sample, &|done, total| bar.set(done, total));
            bar.finish();
            if json {
                outln!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                for p in &report.problems {
                    outln!("BAD  {p}");
                }
                outln!(
                    "{}: {} bricks, {} payloads checked, {} min/max checked, {} problem(s)",
                    store.display(),
                    report.bricks,
                    report.payloads_checked,
                    report.minmax_checked,
                    report.problems.len()
                );
            }
            Ok(if report.ok() {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(1)
            })
        }
        Command::Extract {
            store,
            level,
            region,
            output,
        } => {
            if let Err(e) = extract(&store, level, region.as_deref(), &output) {
                // Never leave a partial output (or its sidecar) that looks like a result.
                let _ = std::fs::remove_file(&output);
                let mut side = output.clone().into_os_string();
                side.push(".json");
                let _ = std::fs::remove_file(side);
                return Err(e);
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Slice {
            store,
            axis,
            index,
            level,
            window,
            output,
        } => {
            slice_png(&store, axis, index, level, window, &output)?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench { what } => bench::run(what),
    }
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
        filter: match args.filter {
            FilterArg::Mean => Filter::Mean,
            FilterArg::Max => Filter::Max,
        },
        shuffle: !args.no_shuffle,
        overwrite: args.force,
        spill: match args.spill {
            SpillArg::Auto => None,
            SpillArg::On => Some(true),
            SpillArg::Off => Some(false),
        },
    })
}

/// Peak resident memory of this process so far (VmHWM), bytes.
pub fn peak_rss() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

#[derive(serde::Serialize)]
struct BuildReport {
    #[serde(flatten)]
    summary: brickvol_store::BuildSummary,
    mb_per_s: f64,
    peak_rss_bytes: Option<u64>,
}

fn run_build(args: &BuildArgs) -> Result<BuildReport> {
    let mut reader = open_input(args)?;
    let opts = build_options(args)?;
    let info = reader.info().clone();
    // Announced when the build starts, so a rejected option or output path is the only message.
    let banner = (!args.json).then(|| {
        format!(
            "building {} ({} {}×{}×{} {}, spacing {:?}) → {}",
            info.path.display(),
            info.format,
            info.grid.dims[0],
            info.grid.dims[1],
            info.grid.dims[2],
            info.scalar,
            info.grid.spacing,
            args.output.display()
        )
    });
    let bar = progress::BuildBar::new(args.json, banner);
    let summary = build(reader.as_mut(), &args.output, &opts, &bar)
        .with_context(|| format!("building {}", args.output.display()))?;
    bar.finish();
    let report = BuildReport {
        mb_per_s: summary.mb_per_s(),
        peak_rss_bytes: peak_rss(),
        summary,
    };
    if !args.json {
        print_build_summary(&report);
    }
    Ok(report)
}

fn print_build_summary(r: &BuildReport) {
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

fn gen_file(name: &str, dims: Option<[usize; 3]>, seed: u64, output: &Path) -> Result<()> {
    let mut reader = brickvol_synthetic::dataset(name, dims, seed)?;
    let info = reader.info().clone();
    if let Some(parent) = output.parent() {
        std::fs::create_dir_all(parent).ok();
    }
    let bar = progress::Bar::bytes("generating", info.grid.checked_bytes(info.scalar, name)?);
    let sb = info.slice_bytes() as u64;
    brickvol_synthetic::write_dataset(reader.as_mut(), output, 16, &mut |done, _| {
        bar.set(done as u64 * sb, 0)
    })
    .with_context(|| format!("writing {}", output.display()))?;
    bar.finish();
    eprintln!(
        "wrote {} ({}×{}×{} {}, {:.1} MB)",
        output.display(),
        info.grid.dims[0],
        info.grid.dims[1],
        info.grid.dims[2],
        info.scalar,
        info.grid.checked_bytes(info.scalar, name)? as f64 / 1e6
    );
    Ok(())
}

fn info(path: &Path, json: bool) -> Result<()> {
    let store = Store::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let m = store.manifest();
    if json {
        let v = serde_json::json!({
            "path": path,
            "dims": m.dims,
            "spacing": m.spacing,
            "origin": m.origin,
            "type": m.scalar,
            "source_type": m.source_type,
            "levels": m.levels.len(),
            "level_table": m.levels,
            "value_range": m.value_range,
            "nan_voxels": m.nan_voxels,
            "inf_voxels": m.inf_voxels,
            "brick": m.brick,
            "apron": m.apron,
            "filter": m.filter,
            "codec": m.codec,
            "shuffle": m.shuffle,
            "histogram": m.histogram,
            "index_bytes": m.index.bytes,
            "data_bytes": m.data.bytes,
            "format_version": format!("{}.{}", m.format_major, m.format_minor),
            "tool_version": m.tool_version,
            "source": m.source,
        });
        outln!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    outln!("store      {}", path.display());
    outln!("source     {} ({})", m.source, m.source_type);
    outln!(
        "dims       {} × {} × {} {}",
        m.dims[0],
        m.dims[1],
        m.dims[2],
        m.scalar
    );
    outln!("spacing    {:?}   origin {:?}", m.spacing, m.origin);
    match m.value_range {
        Some([a, b]) => outln!(
            "range      [{a}, {b}]   NaN voxels {}   Inf voxels {}",
            m.nan_voxels,
            m.inf_voxels
        ),
        None => outln!("range      none (every voxel is NaN)"),
    }
    outln!(
        "bricks     {}³ + apron {} ({}³ payloads, {:.1}% overhead), {} {}, filter {:?}",
        m.brick,
        m.apron,
        m.payload_edge(),
        ((m.payload_edge() as f64 / m.brick as f64).powi(3) - 1.0) * 100.0,
        m.codec,
        if m.shuffle { "+ byte shuffle" } else { "" },
        m.filter
    );
    outln!(
        "files      index {:.2} MB, data {:.2} MB, format {}.{}",
        m.index.bytes as f64 / 1e6,
        m.data.bytes as f64 / 1e6,
        m.format_major,
        m.format_minor
    );
    outln!("\nlevel  dims                 bricks          uniform   payload MB  error bound");
    for l in &m.levels {
        outln!(
            "{:>5}  {:>5}×{:>5}×{:>5}  {:>4}×{:>3}×{:>3}={:<6} {:>7}  {:>10.2}  {:>11.4}{}",
            l.level,
            l.dims[0],
            l.dims[1],
            l.dims[2],
            l.bricks[0],
            l.bricks[1],
            l.bricks[2],
            l.records,
            l.uniform_bricks,
            l.payload_bytes as f64 / 1e6,
            l.error_max,
            if l.unbounded_bricks > 0 {
                format!(" ({} unbounded: ±Inf)", l.unbounded_bricks)
            } else {
                String::new()
            }
        );
    }
    let h = &m.histogram;
    let peak = h.counts.iter().copied().max().unwrap_or(0).max(1);
    outln!(
        "\nhistogram of level 0 (32 of 256 bins merged per row, log scale){}",
        if h.exact { "" } else { ", approximate (f32)" }
    );
    let width = (h.max - h.min) / 32.0;
    for row in 0..32 {
        let c: u64 = h.counts[row * 8..row * 8 + 8].iter().sum();
        let bar = if c == 0 {
            0
        } else {
            (((c as f64).ln() + 1.0) / ((peak as f64 * 8.0).ln() + 1.0) * 50.0).round() as usize
        };
        outln!(
            "{:>12.1}  {:<50} {}",
            h.min + row as f64 * width,
            "#".repeat(bar),
            c
        );
    }
    Ok(())
}

fn extract(path: &Path, level: usize, region: Option<&str>, output: &Path) -> Result<()> {
    let store = Store::open_with(
        path,
        &StoreOptions {
            cache_bytes: 64 << 20,
        },
    )
    .with_context(|| format!("cannot open {}", path.display()))?;
    if level >= store.level_count() {
        bail!(
            "level {level} does not exist; {} has levels 0..={}",
            path.display(),
            store.level_count() - 1
        );
    }
    let dims = store.level(level)?.dims;
    let region = match region {
        Some(r) => {
            let r = Region::parse(r)?;
            r.validate_within(dims)
                .with_context(|| format!("level {level} is {dims:?}"))?;
            r
        }
        None => Region::whole(dims),
    };
    let m = store.manifest();
    let f = (1usize << level) as f64;
    let grid = brickvol_volume::Grid {
        dims: region.dims(),
        spacing: m.spacing.map(|s| s * f),
        // Level-l voxel i sits at level-0 coordinate 2^l·i + (2^l − 1)/2.
        origin: std::array::from_fn(|a| {
            m.origin[a] + ((region.lo[a] as f64) * f + (f - 1.0) / 2.0) * m.spacing[a]
        }),
    };
    let mut writer = create_writer(output, grid, store.scalar())?;
    let bar = progress::Bar::bytes("extracting", grid.checked_bytes(store.scalar(), "extract")?);
    let mut done = 0u64;
    store.for_each_slab(level, region, |_, bytes| {
        writer.write_slices(bytes)?;
        done += bytes.len() as u64;
        bar.set(done, 0);
        Ok(())
    })?;
    writer.finish()?;
    bar.finish();
    eprintln!(
        "wrote {} ({:?} {} of level {level})",
        output.display(),
        region.dims(),
        store.scalar()
    );
    Ok(())
}

fn slice_png(
    path: &Path,
    axis: Axis,
    index: Option<usize>,
    level: usize,
    window: Option<(f64, f64)>,
    output: &Path,
) -> Result<()> {
    let store = Store::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    if level >= store.level_count() {
        bail!(
            "level {level} does not exist; {} has levels 0..={}",
            path.display(),
            store.level_count() - 1
        );
    }
    let d = store.level(level)?.dims;
    let a = match axis {
        Axis::X => 0,
        Axis::Y => 1,
        Axis::Z => 2,
    };
    let i = index.unwrap_or(d[a] / 2);
    if i >= d[a] {
        bail!(
            "--index {i} is outside 0..{} along {}",
            d[a],
            brickvol_volume::AXES[a]
        );
    }
    let mut lo = [0; 3];
    let mut hi = d;
    lo[a] = i;
    hi[a] = i + 1;
    let region = Region::new(lo, hi);
    let mut bytes = vec![0u8; region.dims().iter().product::<usize>() * store.scalar().size()];
    store.read_region_into(level, region, &mut bytes, false)?;
    let values: Vec<f64> = brickvol_volume::with_scalar!(store.scalar(), T => {
        bytemuck_cast::<T>(&bytes).iter().map(|v| brickvol_volume::Scalar::to_f64(*v)).collect()
    });
    let (w, h) = match a {
        0 => (d[1], d[2]),
        1 => (d[0], d[2]),
        _ => (d[0], d[1]),
    };
    let (c, width) = window.unwrap_or_else(|| {
        let [lo, hi] = store.manifest().value_range.unwrap_or([0.0, 1.0]);
        ((lo + hi) / 2.0, (hi - lo).max(1e-12))
    });
    let mut img = image::GrayImage::new(w as u32, h as u32);
    for (n, v) in values.iter().enumerate() {
        let (x, y) = (n % w, n / w);
        let g = if v.is_nan() {
            0.0
        } else {
            ((v - (c - width / 2.0)) / width).clamp(0.0, 1.0) * 255.0
        };
        // Row r of the image is index r of the slice's second axis (y for z-slices, z otherwise),
        // the index-space convention of DICOM viewers.
        img.put_pixel(x as u32, y as u32, image::Luma([g.round() as u8]));
    }
    if let Some(parent) = output.parent() {
        std::fs::create_dir_all(parent).ok();
    }
    img.save(output)
        .with_context(|| format!("writing {}", output.display()))?;
    eprintln!(
        "wrote {} ({}×{} slice {} = {i} of level {level}, window {c},{width})",
        output.display(),
        w,
        h,
        brickvol_volume::AXES[a]
    );
    Ok(())
}

fn bytemuck_cast<T: brickvol_volume::Scalar>(bytes: &[u8]) -> Vec<T> {
    bytes
        .chunks_exact(std::mem::size_of::<T>())
        .map(bytemuck::pod_read_unaligned)
        .collect()
}

fn demo(out: &Path, dims: [usize; 3]) -> Result<ExitCode> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let input = out.join("ct-phantom.nrrd");
    eprintln!(
        "1/4 generating a CT phantom {}×{}×{} i16 → {}",
        dims[0],
        dims[1],
        dims[2],
        input.display()
    );
    gen_file("ct-phantom", Some(dims), 0, &input)?;
    let store = out.join("ct-phantom.bvol");
    eprintln!("2/4 building {}", store.display());
    let args = BuildArgs {
        input: input.display().to_string(),
        output: store.clone(),
        dims: None,
        scalar: None,
        endian: "little".into(),
        spacing: None,
        offset: 0,
        brick: 64,
        apron: 1,
        levels: None,
        memory: 512,
        threads: None,
        filter: FilterArg::Mean,
        no_shuffle: false,
        spill: SpillArg::Auto,
        force: true,
        json: false,
        seed: 0,
    };
    run_build(&args)?;
    eprintln!("3/4 info");
    info(&store, false)?;
    eprintln!("4/4 slices");
    for (axis, name) in [(Axis::Z, "slice-z.png"), (Axis::Y, "slice-y.png")] {
        slice_png(&store, axis, None, 0, Some((40.0, 400.0)), &out.join(name))?;
    }
    // Level 2, or the coarsest level when a small phantom has fewer.
    let coarse = Store::open(&store)?.level_count().min(3) - 1;
    slice_png(
        &store,
        Axis::Y,
        None,
        coarse,
        Some((40.0, 400.0)),
        &out.join(format!("slice-y-level{coarse}.png")),
    )?;
    let report = verify(&store, 1, &|_, _| {});
    outln!(
        "verify: {} bricks, {} problem(s)",
        report.bricks,
        report.problems.len()
    );
    outln!("demo done: see {}", out.display());
    Ok(if report.ok() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
