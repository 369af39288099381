//! The command line: clap types and value parsers only. Each command's work is in `cmd::NAME`.
//!
//! Build defaults are not repeated here: every default of a build flag is read from
//! [`BuildOptions::default`], the one place the library documents them.

use std::path::PathBuf;

use brickvol_store::{BuildOptions, Filter};
use clap::{ArgGroup, Args, Parser, Subcommand, ValueEnum};

#[derive(Parser)]
#[command(
    name = "brickvol",
    version,
    about = "Bricked multiresolution volumes far larger than memory",
    after_help = "Exit status: 0 on success. 1 when `verify` (or `demo`) finds the store damaged: \
                  STORE is a directory but not a good store (every problem is printed). 2 for \
                  every error, with one `error:` line saying what, where and what to do: bad \
                  arguments, a path that does not exist (`verify` of a missing path included), \
                  unreadable input, an output that is refused."
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

impl Cli {
    /// The clap command with every flag that takes a number accepting negative ones
    /// (`--zoom -1`, `--iso -1e-42`): the number is then parsed and validated (with what is
    /// wrong and the range it must be in) instead of taken for an unknown flag. clap's own
    /// negative-number test knows no negative exponent, so a flag whose value is a number
    /// takes any value that starts with '-' (another flag given there fails as a number).
    pub fn command_line() -> clap::Command {
        fn negatives(c: clap::Command) -> clap::Command {
            use std::any::TypeId;
            let numbers = [
                TypeId::of::<f32>(),
                TypeId::of::<f64>(),
                TypeId::of::<u32>(),
                TypeId::of::<u64>(),
                TypeId::of::<usize>(),
            ];
            c.mut_args(|a| {
                if !a.get_action().takes_values() || a.is_positional() {
                    return a;
                }
                let ty = a.get_value_parser().type_id();
                if numbers.iter().any(|t| ty == *t) {
                    a.allow_hyphen_values(true)
                } else {
                    a.allow_negative_numbers(true)
                }
            })
            .mut_subcommands(negatives)
        }
        negatives(<Cli as clap::CommandFactory>::command())
    }

    /// Parses the process's arguments through [`Cli::command_line`] (exits with clap's message
    /// on an error, as `parse` does).
    pub fn parse_args() -> Cli {
        use clap::FromArgMatches;
        let matches = Cli::command_line().get_matches();
        Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit())
    }
}

#[derive(Subcommand)]
pub enum Command {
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
    Gen(GenArgs),
    /// Stream a volume once into a bricked LOD store NAME.bvol.
    Build(BuildArgs),
    /// Print a store's manifest, level table and histogram.
    Info {
        store: PathBuf,
        #[arg(long)]
        json: bool,
        /// Also show one brick: its record and its value histogram (LEVEL,X,Y,Z).
        #[arg(long, value_parser = parse_brick)]
        brick: Option<[u32; 4]>,
    },
    /// Check every checksum, index bound and brick min/max: exit 1 if the store is damaged, 2 if
    /// STORE does not exist or is not a directory.
    Verify {
        store: PathBuf,
        /// Check min/max of every N-th brick (1 = all).
        #[arg(long, default_value_t = 1)]
        sample: usize,
        #[arg(long)]
        json: bool,
    },
    /// Read a level (or a region of it) back into a volume file (.raw, .nrrd or .vtk).
    Extract(ExtractArgs),
    /// Write a slice of a level as a PNG: axis-aligned or any plane (MPR), window/level,
    /// colormaps, isolines drawn over it.
    Slice(SliceArgs),
    /// Write the isolines of an axis-aligned slice (marching squares, asymptotic decider at
    /// saddles) in world units: an SVG drawing or the polylines as JSON.
    Contour(ContourArgs),
    /// Render a store level as a PNG: direct volume rendering under a transfer function.
    Render(RenderArgs),
    /// Extract an isosurface as a triangle mesh (PLY, OBJ, VTK legacy, STL): only the bricks
    /// whose range can cross the isovalue are read; one watertight mesh across bricks.
    Iso(IsoArgs),
    /// Plot the volume's value histogram as SVG or PNG (from the brick histograms, no voxel
    /// read) with a transfer function over it, or with --2d a level's value × gradient-magnitude
    /// histogram as a PNG heat map with a 2D transfer function's widgets.
    Histogram(HistogramArgs),
    /// Open a store in the interactive viewer: orbit, pan, zoom; modes; the transfer function
    /// editor over the histogram; frames refine from the coarsest level until complete.
    View(ViewArgs),
    /// Benchmarks with tables and plots in an output folder.
    Bench {
        #[command(subcommand)]
        what: BenchCommand,
    },
}

#[derive(Args)]
pub struct GenArgs {
    /// Dataset name (see --list); NAME:TYPE picks a stored type where offered.
    pub name: Option<String>,
    #[arg(short, long)]
    pub output: Option<PathBuf>,
    #[arg(long, value_parser = parse_dims)]
    pub dims: Option<[usize; 3]>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// List the datasets.
    #[arg(long)]
    pub list: bool,
    /// Replace an existing output file (and its sidecar).
    #[arg(long)]
    pub force: bool,
}

#[derive(Args)]
pub struct ExtractArgs {
    pub store: PathBuf,
    #[arg(long, default_value_t = 0)]
    pub level: usize,
    /// x0,y0,z0:x1,y1,z1 (half-open voxel indices of that level).
    #[arg(long)]
    pub region: Option<String>,
    #[arg(short, long)]
    pub output: PathBuf,
}

#[derive(Args)]
#[command(group(
    ArgGroup::new("axis_slice")
        .args(["axis", "index"])
        .multiple(true)
        .conflicts_with("plane")
))]
pub struct SliceArgs {
    pub store: PathBuf,
    /// Axis of an axis-aligned slice, one pixel per voxel (default z).
    #[arg(long, value_enum)]
    pub axis: Option<Axis>,
    /// Slice index along --axis in voxels of --level (default: the middle).
    #[arg(long)]
    pub index: Option<usize>,
    /// Any plane instead: a point and a normal in world units (the store's spacing and origin),
    /// sampled with square pixels of the level's smallest spacing; pixels outside the volume are
    /// black.
    #[arg(long, value_parser = parse_plane, value_name = "PX,PY,PZ,NX,NY,NZ", allow_hyphen_values = true)]
    pub plane: Option<[f64; 6]>,
    #[arg(long, default_value_t = 0)]
    pub level: usize,
    /// Window centre,width in data units (default: the value range).
    #[arg(long, value_parser = parse_window, allow_hyphen_values = true)]
    pub window: Option<(f64, f64)>,
    /// Colormap applied after the window: grey (8-bit grey PNG unless --iso), bone, hot, viridis.
    #[arg(long, value_enum, default_value_t = ColormapArg::Grey)]
    pub colormap: ColormapArg,
    /// Overlay isolines at these values (data units), 1 pixel wide, one colour each (RGB PNG).
    #[arg(long, value_name = "V[,V...]", value_delimiter = ',', value_parser = parse_finite, allow_hyphen_values = true)]
    pub iso: Vec<f64>,
    #[arg(short, long)]
    pub output: PathBuf,
    /// Print what was done as one JSON object.
    #[arg(long)]
    pub json: bool,
}

#[derive(Args)]
pub struct ContourArgs {
    pub store: PathBuf,
    /// Isovalues in data units (at least one); each gets its own colour in the SVG.
    #[arg(long, required = true, value_name = "V[,V...]", value_delimiter = ',', value_parser = parse_isovalue, allow_hyphen_values = true)]
    pub iso: Vec<f64>,
    /// The axis the slice is normal to: points are (y, z) world for x, (x, z) for y, (x, y) for z.
    #[arg(long, value_enum, default_value_t = Axis::Z)]
    pub axis: Axis,
    /// Slice index along --axis in voxels of --level (default: the middle).
    #[arg(long)]
    pub index: Option<usize>,
    #[arg(long, default_value_t = 0)]
    pub level: usize,
    /// SVG only: draw the slice in grey under the lines (the store's value range from black to
    /// white, as `brickvol slice` draws it).
    #[arg(long)]
    pub background: bool,
    /// OUT.svg (a drawing: world units, the second in-plane axis down the page) or OUT.json (the
    /// polylines).
    #[arg(short, long, value_name = "OUT.svg|OUT.json")]
    pub output: PathBuf,
    /// Print what was done as one JSON object.
    #[arg(long)]
    pub json: bool,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum ColormapArg {
    Grey,
    Bone,
    Hot,
    Viridis,
}

impl From<ColormapArg> for brickvol_render::Colormap {
    fn from(c: ColormapArg) -> Self {
        use brickvol_render::Colormap;
        match c {
            ColormapArg::Grey => Colormap::Grey,
            ColormapArg::Bone => Colormap::Bone,
            ColormapArg::Hot => Colormap::Hot,
            ColormapArg::Viridis => Colormap::Viridis,
        }
    }
}

#[derive(Args, Default)]
pub struct ViewArgs {
    pub store: PathBuf,
    /// A scene to start from (the JSON of `render --scene`; `save_scene` in a session writes
    /// one back).
    #[arg(long)]
    pub scene: Option<PathBuf>,
    /// Transfer function preset to start with: ct-bone, ct-soft, mri, grey (overrides the
    /// scene's).
    #[arg(long)]
    pub preset: Option<String>,
    /// The mode to start with: dvr, mip, minip, avg, iso.
    #[arg(long, value_enum)]
    pub mode: Option<RenderMode>,
    /// The window's size WxH in points. Default 1280x800 (a session may name its own).
    #[arg(long, value_parser = parse_size)]
    pub size: Option<(u32, u32)>,
    /// Draw with the CPU ray caster (the default where the only GPU adapter is a software one).
    #[arg(long, conflicts_with = "gpu")]
    pub cpu: bool,
    /// Draw with the wgpu renderer even on a software adapter (the default on a real GPU).
    #[arg(long)]
    pub gpu: bool,
    /// The GPU adapter (renderer and window): `vulkan`, `gl`, `BACKEND:TEXT` or part of its
    /// name; `render --adapter list` lists them.
    #[arg(long, value_name = "NAME")]
    pub adapter: Option<String>,
    /// GPU memory for the brick pool, in MiB.
    #[arg(long, default_value_t = 512, value_name = "MiB")]
    pub gpu_budget: u64,
    /// Brick cache budget in MiB.
    #[arg(long, default_value_t = 1024)]
    pub cache: u64,
    /// Threads decoding bricks (default: one per core).
    #[arg(long)]
    pub decode_threads: Option<usize>,
    /// Replay a session (JSON: input events, UI actions, waits, screenshots, scenes) and exit.
    #[arg(long)]
    pub script: Option<PathBuf>,
    /// Run without a window (with --script): the viewer is painted into an offscreen texture.
    #[arg(long, requires = "script")]
    pub offscreen: bool,
    /// Write the session, when it ends, as a script (JSON) that --script replays to the same
    /// view: every turn, zoom, pan and panel change as the action it amounts to.
    #[arg(long, value_name = "FILE")]
    pub record: Option<PathBuf>,
}

#[derive(Args, Default)]
pub struct RenderArgs {
    #[arg(required_unless_present = "adapter")]
    pub store: Option<PathBuf>,
    #[arg(short, long, required_unless_present = "adapter")]
    pub output: Option<PathBuf>,
    /// A scene file (JSON: size, camera, mode, iso, preset or tf, step, ert, tolerance, level,
    /// background, shading, ess); the flags below override its keys.
    #[arg(long)]
    pub scene: Option<PathBuf>,
    /// What each ray computes: dvr (emission–absorption), mip, minip, avg (projections mapped by
    /// the transfer function), iso (the first crossing of --iso, shaded). Default dvr.
    #[arg(long, value_enum)]
    pub mode: Option<RenderMode>,
    /// The isovalue of --mode iso, in data units.
    #[arg(long, allow_negative_numbers = true)]
    pub iso: Option<f32>,
    /// Transfer function preset: ct-bone, ct-soft (HU), mri, grey (over the value range).
    /// Default grey.
    #[arg(long)]
    pub preset: Option<String>,
    /// Transfer function file ({"points": [[value, r, g, b, a], ...]}); overrides --preset.
    #[arg(long)]
    pub tf: Option<PathBuf>,
    /// A 2D transfer function over value × gradient magnitude for DVR ({"kind": "2d",
    /// "widgets": [...]}, see `brickvol histogram --2d`); the 1D one still colours projections.
    #[arg(long, conflicts_with = "preset_2d")]
    pub tf2d: Option<PathBuf>,
    /// A 2D preset: ct-bone-surface, ct-skin-bone.
    #[arg(long)]
    pub preset_2d: Option<String>,
    /// Image size WxH in pixels. Default 512x512.
    #[arg(long, value_parser = parse_size)]
    pub size: Option<(u32, u32)>,
    /// Ray step in level-0 voxels. Default 0.5.
    #[arg(long, allow_negative_numbers = true)]
    pub step: Option<f32>,
    /// Early ray termination at opacity 1 − EPS (0 = off). Default 0.002.
    #[arg(long, allow_negative_numbers = true)]
    pub ert: Option<f32>,
    /// The finest level drawn (0 = the data). Default 0.
    #[arg(long)]
    pub level: Option<usize>,
    /// Level of detail: pixels a voxel may project to before its brick is refined (0 = every
    /// brick at --level). Default 1.
    #[arg(long, allow_negative_numbers = true)]
    pub tolerance: Option<f32>,
    /// Brick cache budget in MiB; the frame's bricks are kept within 3/4 of it (coarser if
    /// needed, reported as budget_limited).
    #[arg(long, default_value_t = 1024)]
    pub cache: u64,
    /// Draw the frame once the coarsest level over the view is in, from the finest bricks
    /// resident then (reported as progressive, with the bricks still missing), instead of
    /// waiting for every brick of the frame's cut.
    #[arg(long)]
    pub progressive: bool,
    /// The default now: wait for every brick of the frame (kept so that older scripts run).
    #[arg(long, hide = true, conflicts_with = "progressive")]
    pub until_complete: bool,
    /// Render on the GPU (wgpu: Vulkan, or GL through EGL; Mesa's software adapters work too),
    /// with the CPU renderer's semantics: bricks stream into a pool of 3D textures within
    /// --gpu-budget, the frames refine until nothing is missing (one frame with --progressive).
    #[arg(long)]
    pub gpu: bool,
    /// The GPU adapter: `list` prints those there and exits; otherwise `vulkan`, `gl`,
    /// `BACKEND:TEXT` or part of its name (default: a real GPU before a software one). The
    /// WGPU_BACKEND environment variable limits the backends tried.
    #[arg(long, value_name = "NAME|list")]
    pub adapter: Option<String>,
    /// GPU memory for the brick pool, in MiB.
    #[arg(long, default_value_t = 512, value_name = "MiB")]
    pub gpu_budget: u64,
    /// Bytes of bricks uploaded to the GPU per frame, in MiB (a complete frame takes as many
    /// frames as it needs).
    #[arg(long, default_value_t = 256, value_name = "MiB")]
    pub gpu_upload: u64,
    /// Threads decoding bricks (default: one per core).
    #[arg(long)]
    pub decode_threads: Option<usize>,
    /// Render this many frames of the same view in one process (the first loads the bricks, the
    /// others are warm); the JSON gives the first frame's `seconds` and the warm frames'
    /// `warm_seconds` (median) and `warm_seconds_all`.
    #[arg(long, default_value_t = 1)]
    pub frames: usize,
    /// Degrees about the volume's z axis (0 = from −y, the front in LPS). Default 0.
    #[arg(long, allow_negative_numbers = true)]
    pub azimuth: Option<f32>,
    /// Degrees above the xy plane, within ±89.9. Default 0.
    #[arg(long, allow_negative_numbers = true)]
    pub elevation: Option<f32>,
    /// 1 frames the whole volume; 2 shows half as much. Default 1.
    #[arg(long)]
    pub zoom: Option<f32>,
    /// Vertical field of view in degrees. Default 30.
    #[arg(long)]
    pub fov: Option<f32>,
    /// Orthographic projection instead of perspective.
    #[arg(long)]
    pub ortho: bool,
    /// Sample every brick, also those the transfer function makes invisible (for measuring).
    #[arg(long)]
    pub no_ess: bool,
    /// Unshaded colours (DVR shades with Blinn–Phong from gradients and a headlight by default).
    #[arg(long)]
    pub no_shade: bool,
    /// Pre-integrated classification of each segment between samples (Engel et al. 2001): for
    /// quality at large --step (DVR with a 1D transfer function).
    #[arg(long)]
    pub preintegrate: bool,
    /// Also write the image as 32-bit float RGB (PFM), for error measurements.
    #[arg(long, value_name = "OUT.pfm")]
    pub float: Option<PathBuf>,
    /// Write the scene this frame was rendered with (JSON), to render it again with --scene.
    #[arg(long, value_name = "OUT.json")]
    pub save_scene: Option<PathBuf>,
    #[arg(long)]
    pub json: bool,
}

#[derive(Args)]
pub struct HistogramArgs {
    pub store: PathBuf,
    /// The plot: .svg (with labels) or .png for the value histogram; .png for --2d.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Draw this preset's opacity (and colours, in a PNG) over the histogram.
    #[arg(long)]
    pub preset: Option<String>,
    /// Draw this transfer function's opacity (and colours, in a PNG) over the histogram.
    #[arg(long)]
    pub tf: Option<PathBuf>,
    /// A value × gradient-magnitude histogram (log counts as a heat map PNG) from the voxels of
    /// one level, read brick by brick, for designing 2D transfer functions.
    #[arg(long = "2d")]
    pub two_d: bool,
    /// With --2d: the level to read (default: the finest with at most 2^24 voxels).
    #[arg(long)]
    pub level: Option<usize>,
    /// With --2d: bins along value and gradient magnitude, VxG.
    #[arg(long, value_parser = parse_bins)]
    pub bins: Option<(usize, usize)>,
    /// With --2d: the top of the gradient axis in data units per world unit (HU/mm for CT in mm;
    /// default: the level's largest gradient); larger gradients go in the top row.
    #[arg(long)]
    pub gmax: Option<f64>,
    /// With --2d: outline this 2D transfer function's widgets ({"kind": "2d", "widgets": [...]}).
    #[arg(long, conflicts_with = "preset_2d")]
    pub tf2d: Option<PathBuf>,
    /// With --2d: outline this 2D preset's widgets (ct-bone-surface, ct-skin-bone).
    #[arg(long = "preset-2d")]
    pub preset_2d: Option<String>,
    #[arg(long)]
    pub json: bool,
}

fn parse_bins(s: &str) -> Result<(usize, usize), String> {
    let bad = || format!("'{s}' is not VxG (two positive integers, e.g. 256x128)");
    let (v, g) = s.split_once(['x', 'X', ',']).ok_or_else(bad)?;
    let v: usize = v.trim().parse().map_err(|_| bad())?;
    let g: usize = g.trim().parse().map_err(|_| bad())?;
    if v == 0 || g == 0 {
        return Err(bad());
    }
    Ok((v, g))
}

#[derive(Args, Clone)]
pub struct IsoArgs {
    pub store: PathBuf,
    /// The isovalue in data units; inside is value ≥ ISO.
    #[arg(long, allow_negative_numbers = true)]
    pub iso: f32,
    /// The mesh file: .ply (binary; --ascii for text), .obj, .vtk (legacy POLYDATA, opens in
    /// ParaView) or .stl. Without it only the statistics are made.
    #[arg(short, long)]
    pub output: Option<PathBuf>,
    /// Extract at this level (0 = finest).
    #[arg(long, conflicts_with_all = ["tolerance", "focus"])]
    pub level: Option<usize>,
    /// Mixed levels: each part of the surface from the coarsest brick whose error bound (data
    /// units, from the index) is at most E, the levels joined without cracks (mc33 only).
    #[arg(long, conflicts_with = "focus")]
    pub tolerance: Option<f64>,
    /// With --tolerance: one level for the whole surface instead, the coarsest whose bound is
    /// at most E over every brick the surface crosses.
    #[arg(long, requires = "tolerance")]
    pub single_level: bool,
    /// Mixed levels by distance from a point X,Y,Z (world units), as a viewer refines near the
    /// eye: level 0 within --focus-radius, level l within 2^l times it (mc33 only).
    #[arg(long, value_parser = parse_point, allow_negative_numbers = true)]
    pub focus: Option<[f64; 3]>,
    /// With --focus: the distance (world units) within which level 0 is used. Default: two
    /// bricks of level 0 along x.
    #[arg(long, requires = "focus")]
    pub focus_radius: Option<f64>,
    /// mc33 (asymptotic decider and interior test: topologically correct), mc-classic (the 1987
    /// table, for comparison: may leave holes), tetra (marching tetrahedra).
    #[arg(long, value_enum, default_value = "mc33")]
    pub method: IsoMethod,
    /// Brick cache budget in MiB (bounds the decoded bricks resident at once).
    #[arg(long, default_value_t = 512)]
    pub cache: u64,
    /// Write ASCII PLY or STL instead of binary.
    #[arg(long)]
    pub ascii: bool,
    /// Leave out vertex normals.
    #[arg(long)]
    pub no_normals: bool,
    /// Print the statistics as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Extract N times in this process (warm cache after the first) and report each time and
    /// the median of the warm ones.
    #[arg(long, default_value_t = 1)]
    pub repeat: usize,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Check the topology (Euler characteristic, closed, edge-manifold) of a surface written to
    /// a file even above 2 M triangles (it costs 36 bytes a triangle beyond the cache).
    #[arg(long)]
    pub topology: bool,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum IsoMethod {
    Mc33,
    McClassic,
    Tetra,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum RenderMode {
    Dvr,
    Mip,
    Minip,
    Avg,
    Iso,
}

impl RenderMode {
    /// The renderer's mode.
    pub fn mode(self) -> brickvol_render::Mode {
        use brickvol_render::Mode;
        match self {
            RenderMode::Dvr => Mode::Dvr,
            RenderMode::Mip => Mode::Mip,
            RenderMode::Minip => Mode::MinIp,
            RenderMode::Avg => Mode::Average,
            RenderMode::Iso => Mode::Iso,
        }
    }
}

fn parse_point(s: &str) -> Result<[f64; 3], String> {
    let bad = || format!("'{s}' is not X,Y,Z (three finite numbers, world units)");
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>().map_err(|_| bad()))
        .collect::<Result<_, _>>()?;
    match v[..] {
        [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok([x, y, z]),
        _ => Err(bad()),
    }
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let bad = || format!("'{s}' is not WxH (two positive integers, e.g. 512x512)");
    let (w, h) = s.split_once(['x', 'X', ',']).ok_or_else(bad)?;
    let w: u32 = w.trim().parse().map_err(|_| bad())?;
    let h: u32 = h.trim().parse().map_err(|_| bad())?;
    if w == 0 || h == 0 {
        return Err(bad());
    }
    Ok((w, h))
}

#[derive(Clone, Copy, ValueEnum)]
pub enum Axis {
    X,
    Y,
    Z,
}

impl Axis {
    pub fn index(self) -> usize {
        match self {
            Axis::X => 0,
            Axis::Y => 1,
            Axis::Z => 2,
        }
    }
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
    /// Where +x, +y, +z point in the patient: three letters from R/L, A/P, S/I (LPS = DICOM, RAS =
    /// NIfTI, LPI = slices numbered from the head). Overrides what a NIfTI or NRRD header says;
    /// recorded in the store so that views show the head up and the sides labelled.
    #[arg(long, value_parser = parse_orientation)]
    pub orientation: Option<brickvol_volume::Orientation>,
    /// Raw input: bytes to skip before the first voxel.
    #[arg(long, default_value_t = 0)]
    pub offset: u64,
    /// Brick edge (power of two).
    #[arg(long, default_value_t = BuildOptions::default().brick)]
    pub brick: usize,
    /// Apron voxels on every side.
    #[arg(long, default_value_t = BuildOptions::default().apron)]
    pub apron: usize,
    /// Number of levels (default: down to one brick).
    #[arg(long)]
    pub levels: Option<usize>,
    /// Memory budget for build buffers, MiB.
    #[arg(long, default_value_t = BuildOptions::default().memory >> 20)]
    pub memory: u64,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Downsampling filter from one level to the next.
    #[arg(long, value_enum, default_value_t = BuildOptions::default().filter.into())]
    pub filter: FilterArg,
    /// Do not byte-shuffle payloads before LZ4.
    #[arg(long)]
    pub no_shuffle: bool,
    /// Keep slab rings of levels with large slices in scratch files (auto: a ring over an eighth of --memory).
    #[arg(long, value_enum, default_value_t = BuildOptions::default().spill.into())]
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

impl From<Option<bool>> for SpillArg {
    fn from(v: Option<bool>) -> Self {
        match v {
            None => SpillArg::Auto,
            Some(true) => SpillArg::On,
            Some(false) => SpillArg::Off,
        }
    }
}

impl From<SpillArg> for Option<bool> {
    fn from(v: SpillArg) -> Self {
        match v {
            SpillArg::Auto => None,
            SpillArg::On => Some(true),
            SpillArg::Off => Some(false),
        }
    }
}

#[derive(Clone, Copy, ValueEnum)]
pub enum FilterArg {
    Mean,
    Max,
}

impl From<Filter> for FilterArg {
    fn from(f: Filter) -> Self {
        match f {
            Filter::Mean => FilterArg::Mean,
            Filter::Max => FilterArg::Max,
        }
    }
}

impl From<FilterArg> for Filter {
    fn from(f: FilterArg) -> Self {
        match f {
            FilterArg::Mean => Filter::Mean,
            FilterArg::Max => Filter::Max,
        }
    }
}

#[derive(Subcommand)]
pub enum BenchCommand {
    /// Build throughput (MB/s of input), ratio, peak RSS, time per level, decode GB/s, access latency.
    Build {
        /// Synthetic dataset to generate as the input file.
        #[arg(long, default_value = "ct-phantom")]
        dataset: String,
        #[arg(long, value_parser = parse_dims)]
        dims: Option<[usize; 3]>,
        /// Output folder (input file, stores, report).
        #[arg(long, default_value = "out/bench")]
        out: PathBuf,
        #[arg(long, default_value_t = 3)]
        runs: usize,
        /// Also sweep brick edge, apron and byte shuffle.
        #[arg(long)]
        sweep: bool,
        /// Drop the page cache before each run (needs root) so the input is read cold from disk.
        #[arg(long)]
        cold: bool,
        #[arg(long)]
        threads: Option<usize>,
    },
    /// Frame time against image error: baseline, + empty-space skipping, + early ray
    /// termination, + level of detail, against a reference frame; table, CSV and SVG.
    Render {
        /// Synthetic dataset to build the store from (when --store is not given).
        #[arg(long, default_value = "ct-phantom")]
        dataset: String,
        #[arg(long, value_parser = parse_dims)]
        dims: Option<[usize; 3]>,
        /// An existing store instead of the synthetic one.
        #[arg(long)]
        store: Option<PathBuf>,
        /// Output folder (store, report).
        #[arg(long, default_value = "out/bench")]
        out: PathBuf,
        #[arg(long, value_parser = parse_size, default_value = "512x512")]
        size: (u32, u32),
        #[arg(long, default_value_t = 3)]
        runs: usize,
        #[arg(long, default_value = "ct-bone")]
        preset: String,
        /// LOD tolerances in pixels, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "1,2,4")]
        tolerances: Vec<f32>,
        #[arg(long, default_value_t = 30.0, allow_negative_numbers = true)]
        azimuth: f32,
        #[arg(long, default_value_t = 10.0, allow_negative_numbers = true)]
        elevation: f32,
        /// Cache budget in MiB.
        #[arg(long, default_value_t = 2048)]
        cache: u64,
        /// Maximum intensity projection instead of DVR.
        #[arg(long)]
        mip: bool,
        /// Only the configurations whose name contains this (e.g. "ERT").
        #[arg(long)]
        only: Option<String>,
        /// Also draw every configuration on the GPU renderer (a row each, same reference).
        #[arg(long)]
        gpu: bool,
        /// The GPU adapter for --gpu (`vulkan`, `gl`, or a name; default: the first there).
        #[arg(long, requires = "gpu")]
        adapter: Option<String>,
    },
    /// The viewer's responsiveness: a scripted orbit offscreen from a cold cache, then until
    /// the frame is complete; UI-thread frame times (p50, p95, max), frames until complete.
    View {
        /// Synthetic dataset to build the store from (when --store is not given).
        #[arg(long, default_value = "ct-phantom")]
        dataset: String,
        #[arg(long, value_parser = parse_dims)]
        dims: Option<[usize; 3]>,
        /// An existing store instead of the synthetic one.
        #[arg(long)]
        store: Option<PathBuf>,
        /// Output folder (store, report).
        #[arg(long, default_value = "out/bench")]
        out: PathBuf,
        /// The window, in points.
        #[arg(long, value_parser = parse_size, default_value = "1280x800")]
        size: (u32, u32),
        /// UI frames of the orbit.
        #[arg(long, default_value_t = 120)]
        frames: u32,
        #[arg(long, default_value = "ct-bone")]
        preset: String,
        /// Cache budget in MiB.
        #[arg(long, default_value_t = 1024)]
        cache: u64,
        /// Renderers, comma-separated: cpu, gpu.
        #[arg(long, value_delimiter = ',', default_value = "cpu,gpu")]
        renderers: Vec<String>,
        /// The GPU adapter (renderer and painting).
        #[arg(long)]
        adapter: Option<String>,
        /// GPU memory for the brick pool, in MiB.
        #[arg(long, default_value_t = 512)]
        gpu_budget: u64,
    },
    /// Isosurface extraction: culled against a brute-force full scan of our own, per method
    /// and per level (time against Hausdorff distance and area error to level 0), and time
    /// against the fraction of active bricks over a sweep of isovalues.
    Iso {
        /// Synthetic dataset to build the store from (when --store is not given).
        #[arg(long, default_value = "marschner-lobb")]
        dataset: String,
        #[arg(long, value_parser = parse_dims)]
        dims: Option<[usize; 3]>,
        /// An existing store instead of the synthetic one.
        #[arg(long)]
        store: Option<PathBuf>,
        /// Isovalues, comma-separated (default: 0.5 for marschner-lobb, 400 (bone) and -500
        /// (skin) for the CT phantoms, else the middle of the value range).
        #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
        iso: Vec<f32>,
        /// Output folder (store, report).
        #[arg(long, default_value = "out/bench")]
        out: PathBuf,
        #[arg(long, default_value_t = 5)]
        runs: usize,
        /// Cache budget in MiB.
        #[arg(long, default_value_t = 2048)]
        cache: u64,
        /// Isovalues in the sweep of time against active bricks (0: no sweep).
        #[arg(long, default_value_t = 8)]
        sweep: usize,
    },
}

/// `LEVEL,X,Y,Z` of a brick.
pub fn parse_brick(s: &str) -> Result<[u32; 4], String> {
    let bad = || format!("'{s}' is not LEVEL,X,Y,Z (four non-negative integers)");
    let v: Vec<u32> = s
        .split(',')
        .map(|t| t.trim().parse::<u32>().map_err(|_| bad()))
        .collect::<Result<_, _>>()?;
    v.try_into().map_err(|_| bad())
}

pub fn parse_orientation(s: &str) -> Result<brickvol_volume::Orientation, String> {
    brickvol_volume::Orientation::parse(s)
}

pub fn parse_dims(s: &str) -> Result<[usize; 3], String> {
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

/// `PX,PY,PZ,NX,NY,NZ`: six finite numbers (the normal is checked when the plane is laid out).
fn parse_plane(s: &str) -> Result<[f64; 6], String> {
    let bad = || {
        format!(
            "'{s}' is not PX,PY,PZ,NX,NY,NZ (a point and a normal in world units, six numbers, e.g. 0,0,10,0,0,1)"
        )
    };
    let v: Vec<f64> = s
        .split(',')
        .map(|t| t.trim().parse::<f64>().map_err(|_| bad()))
        .collect::<Result<_, _>>()?;
    let v: [f64; 6] = v.try_into().map_err(|_| bad())?;
    if v.iter().any(|c| !c.is_finite()) {
        return Err(bad());
    }
    Ok(v)
}

/// A finite number.
fn parse_finite(s: &str) -> Result<f64, String> {
    s.trim()
        .parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .ok_or_else(|| format!("'{s}' is not a finite number"))
}

/// An isovalue: a finite number that the slice's (f32) values can reach.
fn parse_isovalue(s: &str) -> Result<f64, String> {
    let v = parse_finite(s).map_err(|e| {
        format!("{e}; give isovalues in data units, e.g. --iso 0 or --iso -0.5,0,0.5")
    })?;
    if v.abs() > f64::from(f32::MAX) {
        return Err(format!(
            "'{s}' is beyond the range of the slice's (f32) values; give a value within ±3.4e38"
        ));
    }
    Ok(v)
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

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn clap_definition_is_valid() {
        Cli::command().debug_assert();
        Cli::command_line().debug_assert();
    }

    /// Every flag that takes a value takes a negative number as its value (then validated),
    /// never as an unknown flag.
    #[test]
    fn negative_numbers_are_values() {
        use clap::FromArgMatches;
        let parse = |args: &[&str]| {
            let m = Cli::command_line().try_get_matches_from(args)?;
            Cli::from_arg_matches(&m)
        };
        for args in [
            &["brickvol", "render", "s", "-o", "x.png", "--zoom", "-1"][..],
            &[
                "brickvol",
                "render",
                "s",
                "-o",
                "x.png",
                "--tolerance",
                "-1",
            ],
            &["brickvol", "iso", "s", "--iso", "-1e-42"],
            &["brickvol", "iso", "s", "--iso", "1", "--tolerance", "-1"],
            &[
                "brickvol",
                "histogram",
                "s",
                "-o",
                "h.png",
                "--2d",
                "--gmax",
                "-3",
            ],
        ] {
            assert!(parse(args).is_ok(), "{args:?}: {:?}", parse(args).err());
        }
        // Integers: the value is refused as a number, with the flag named.
        let e = parse(&["brickvol", "slice", "s", "-o", "x.png", "--index", "-1"])
            .err()
            .expect("refused");
        let msg = e.to_string();
        assert!(msg.contains("-1") && msg.contains("--index"), "{msg}");
        assert!(!msg.contains("unexpected argument"), "{msg}");
    }

    /// The flags' defaults are the library's: parsing a bare `build` gives `BuildOptions::default()`.
    #[test]
    fn build_defaults_are_the_library_defaults() {
        let cli = Cli::parse_from(["brickvol", "build", "in.nrrd", "-o", "o.bvol"]);
        let Command::Build(args) = cli.command else {
            panic!("not build")
        };
        let got = crate::cmd::build::build_options(&args).unwrap();
        let want = BuildOptions::default();
        assert_eq!(format!("{got:?}"), format!("{want:?}"));
    }
}
