//! Shared helpers: finding the `brickvol` binary, running it, test volumes and the independent
//! box-filter reference the store's levels are checked against.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// Path of the `brickvol` CLI under test.
///
/// Cargo builds a package's binaries for that package's own integration tests only
/// (`CARGO_BIN_EXE_<name>`); `cargo test -p brickvol-tests` (and `cargo test --workspace`, which
/// builds the `brickvol` package's test harness but not its plain executable) leaves the CLI unbuilt
/// or stale. A bin-only package cannot be a dev-dependency and artifact dependencies are unstable,
/// so the first call runs `$CARGO build -p brickvol` once per test process (a `OnceLock`), with
/// the profile of this test binary, and takes the executable's path from cargo's JSON messages
/// rather than guessing it. When the binary is up to date this costs a fraction of a second;
/// after a change it compiles exactly what `cargo build -p brickvol` would. The outer `cargo test`
/// does not hold the build lock while tests run, so this cannot deadlock. `BRICKVOL_BIN=PATH`
/// skips the build and tests that binary instead.
pub fn bin() -> &'static Path {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(|| {
        if let Some(p) = std::env::var_os("BRICKVOL_BIN") {
            return PathBuf::from(p);
        }
        let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
        // This binary is target/<profile dir>/deps/cli-HASH; "debug" is where `cargo test` (the
        // `test` profile) puts it, any other directory is named after its profile.
        let exe = std::env::current_exe().expect("current_exe");
        let profile_dir = exe
            .parent()
            .and_then(Path::parent)
            .and_then(Path::file_name)
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "debug".into());
        let profile = if profile_dir == "debug" {
            "test".to_string()
        } else {
            profile_dir
        };
        let out = Command::new(cargo)
            .args(["build", "-p", "brickvol", "--profile", &profile])
            .arg("--message-format=json-render-diagnostics")
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .stderr(std::process::Stdio::inherit())
            .output()
            .expect("cannot run cargo to build the brickvol CLI");
        assert!(
            out.status.success(),
            "cargo build -p brickvol --profile {profile} failed"
        );
        let stdout = String::from_utf8_lossy(&out.stdout);
        for line in stdout.lines() {
            let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else {
                continue;
            };
            if v["reason"] == "compiler-artifact"
                && v["target"]["name"] == "brickvol"
                && let Some(e) = v["executable"].as_str()
            {
                return PathBuf::from(e);
            }
        }
        panic!("cargo build -p brickvol reported no executable:\n{stdout}");
    })
}

/// What one run of the CLI produced.
#[derive(Debug)]
pub struct Out {
    pub code: Option<i32>,
    pub stdout: String,
    pub stderr: String,
}

impl Out {
    pub fn both(&self) -> String {
        format!("{}{}", self.stdout, self.stderr)
    }
}

impl std::fmt::Display for Out {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "exit {:?}\n--- stdout\n{}\n--- stderr\n{}",
            self.code, self.stdout, self.stderr
        )
    }
}

/// Runs `brickvol ARGS`.
pub fn run(args: &[&str]) -> Out {
    let o = Command::new(bin())
        .args(args)
        .output()
        .expect("cannot run brickvol");
    Out {
        code: o.status.code(),
        stdout: String::from_utf8_lossy(&o.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&o.stderr).into_owned(),
    }
}

/// Runs `brickvol ARGS` and asserts it succeeded.
pub fn ok(args: &[&str]) -> Out {
    let o = run(args);
    assert_eq!(o.code, Some(0), "brickvol {args:?} failed:\n{o}");
    assert!(!o.stderr.contains("panicked"), "brickvol {args:?}:\n{o}");
    o
}

/// Runs `brickvol ARGS` and asserts a clean failure: exit 2, stderr starting with "error:", no
/// panic, and every `hints` substring in stderr (case-insensitive).
pub fn fails(args: &[&str], hints: &[&str]) -> Out {
    let o = run(args);
    assert_eq!(
        o.code,
        Some(2),
        "brickvol {args:?} should fail with 2:\n{o}"
    );
    assert!(
        o.stderr.starts_with("error:"),
        "brickvol {args:?}: stderr should start with 'error:':\n{o}"
    );
    assert!(!o.stderr.contains("panicked"), "brickvol {args:?}:\n{o}");
    let lower = o.stderr.to_lowercase();
    for h in hints {
        assert!(
            lower.contains(&h.to_lowercase()),
            "brickvol {args:?}: stderr should mention '{h}':\n{o}"
        );
    }
    o
}

/// Runs `brickvol ARGS` that fail after work began (a build whose input breaks midway): exit 2,
/// no panic, and the last line of stderr is the `error:` naming every `hints` substring.
pub fn fails_midway(args: &[&str], hints: &[&str]) -> Out {
    let o = run(args);
    assert_eq!(
        o.code,
        Some(2),
        "brickvol {args:?} should fail with 2:\n{o}"
    );
    assert!(!o.stderr.contains("panicked"), "brickvol {args:?}:\n{o}");
    let last = o.stderr.trim_end().lines().last().unwrap_or("");
    assert!(
        last.starts_with("error:"),
        "brickvol {args:?}: stderr should end with the error:\n{o}"
    );
    let lower = last.to_lowercase();
    for h in hints {
        assert!(
            lower.contains(&h.to_lowercase()),
            "brickvol {args:?}: the error should mention '{h}':\n{o}"
        );
    }
    o
}

/// A path as &str (temp dirs are UTF-8).
pub fn s(p: &Path) -> &str {
    p.to_str().expect("UTF-8 path")
}

/// `brickvol info STORE --json`, parsed.
pub fn info_json(store: &Path) -> serde_json::Value {
    let o = ok(&["info", s(store), "--json"]);
    serde_json::from_str(&o.stdout)
        .unwrap_or_else(|e| panic!("info --json is not JSON ({e}):\n{o}"))
}

/// Deterministic random numbers (SplitMix64), so every failure reproduces.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(seed ^ 0x9e37_79b9_7f4a_7c15)
    }
    pub fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// The four stored voxel types.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Ty {
    U8,
    U16,
    I16,
    F32,
}

impl Ty {
    pub const ALL: [Ty; 4] = [Ty::U8, Ty::U16, Ty::I16, Ty::F32];

    pub fn name(self) -> &'static str {
        match self {
            Ty::U8 => "u8",
            Ty::U16 => "u16",
            Ty::I16 => "i16",
            Ty::F32 => "f32",
        }
    }

    pub fn size(self) -> usize {
        match self {
            Ty::U8 => 1,
            Ty::U16 | Ty::I16 => 2,
            Ty::F32 => 4,
        }
    }

    pub fn range(self) -> (f64, f64) {
        match self {
            Ty::U8 => (0.0, 255.0),
            Ty::U16 => (0.0, 65535.0),
            Ty::I16 => (-32768.0, 32767.0),
            Ty::F32 => (-f32::MAX as f64, f32::MAX as f64),
        }
    }

    pub fn volume_type(self) -> brickvol_volume::ScalarType {
        use brickvol_volume::ScalarType as S;
        match self {
            Ty::U8 => S::U8,
            Ty::U16 => S::U16,
            Ty::I16 => S::I16,
            Ty::F32 => S::F32,
        }
    }

    /// Little-endian bytes of `v`: integers rounded half away from zero (`f64::round`) and
    /// clamped; f32 rounded to nearest.
    pub fn encode(self, v: f64, out: &mut Vec<u8>) {
        let (lo, hi) = self.range();
        let int = |v: f64| -> f64 {
            assert!(!v.is_nan(), "NaN in an integer volume");
            v.round().clamp(lo, hi)
        };
        match self {
            Ty::U8 => out.push(int(v) as u8),
            Ty::U16 => out.extend((int(v) as u16).to_le_bytes()),
            Ty::I16 => out.extend((int(v) as i16).to_le_bytes()),
            Ty::F32 => out.extend((v as f32).to_le_bytes()),
        }
    }

    pub fn decode(self, b: &[u8]) -> f64 {
        match self {
            Ty::U8 => b[0] as f64,
            Ty::U16 => u16::from_le_bytes([b[0], b[1]]) as f64,
            Ty::I16 => i16::from_le_bytes([b[0], b[1]]) as f64,
            Ty::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
        }
    }
}

/// A small volume in memory: little-endian voxels, x fastest.
#[derive(Clone, Debug, PartialEq)]
pub struct Vol {
    pub ty: Ty,
    pub dims: [usize; 3],
    pub bytes: Vec<u8>,
}

impl Vol {
    pub fn voxels(&self) -> usize {
        self.dims.iter().product()
    }

    pub fn from_fn(ty: Ty, dims: [usize; 3], mut f: impl FnMut(usize, usize, usize) -> f64) -> Vol {
        let mut bytes = Vec::with_capacity(dims.iter().product::<usize>() * ty.size());
        for z in 0..dims[2] {
            for y in 0..dims[1] {
                for x in 0..dims[0] {
                    ty.encode(f(x, y, z), &mut bytes);
                }
            }
        }
        Vol { ty, dims, bytes }
    }

    pub fn from_bytes(ty: Ty, dims: [usize; 3], bytes: Vec<u8>) -> Vol {
        assert_eq!(
            bytes.len(),
            dims.iter().product::<usize>() * ty.size(),
            "{dims:?} {} volume has the wrong byte count",
            ty.name()
        );
        Vol { ty, dims, bytes }
    }

    pub fn index(&self, x: usize, y: usize, z: usize) -> usize {
        (z * self.dims[1] + y) * self.dims[0] + x
    }

    pub fn at(&self, x: usize, y: usize, z: usize) -> f64 {
        let i = self.index(x, y, z) * self.ty.size();
        self.ty.decode(&self.bytes[i..i + self.ty.size()])
    }

    /// The box `[lo, hi)`.
    pub fn sub(&self, lo: [usize; 3], hi: [usize; 3]) -> Vol {
        let size = self.ty.size();
        let mut bytes = Vec::new();
        for z in lo[2]..hi[2] {
            for y in lo[1]..hi[1] {
                let i = self.index(lo[0], y, z) * size;
                bytes.extend_from_slice(&self.bytes[i..i + (hi[0] - lo[0]) * size]);
            }
        }
        Vol::from_bytes(self.ty, std::array::from_fn(|a| hi[a] - lo[a]), bytes)
    }

    /// The next level by the documented box filter, computed independently of the store: each
    /// voxel is the f64 mean of its existing 2×2×2 children (at odd sizes the last voxel has fewer
    /// children), NaN children excluded, NaN when all are NaN, then rounded half away from zero
    /// for integer types. Children are summed z, then y, then x.
    pub fn downsample(&self) -> Vol {
        let d = self.dims;
        let nd = d.map(|v| v.div_ceil(2));
        Vol::from_fn(self.ty, nd, |x, y, z| {
            let (mut sum, mut n) = (0.0f64, 0u32);
            for zz in 2 * z..(2 * z + 2).min(d[2]) {
                for yy in 2 * y..(2 * y + 2).min(d[1]) {
                    for xx in 2 * x..(2 * x + 2).min(d[0]) {
                        let v = self.at(xx, yy, zz);
                        if !v.is_nan() {
                            sum += v;
                            n += 1;
                        }
                    }
                }
            }
            if n == 0 { f64::NAN } else { sum / n as f64 }
        })
    }

    /// Writes the voxels to a headerless file.
    pub fn write_raw(&self, path: &Path) {
        std::fs::write(path, &self.bytes).unwrap();
    }
}

/// Asserts two volumes agree: bit for bit, except that any NaN equals any NaN when `nan_any` is set
/// (a computed mean of NaNs has no particular payload).
pub fn assert_same(got: &Vol, want: &Vol, nan_any: bool, what: &str) {
    assert_eq!(got.ty, want.ty, "{what}: type");
    assert_eq!(got.dims, want.dims, "{what}: dims");
    if got.bytes == want.bytes {
        return;
    }
    let size = got.ty.size();
    let mut bad = Vec::new();
    for (i, (g, w)) in got
        .bytes
        .chunks_exact(size)
        .zip(want.bytes.chunks_exact(size))
        .enumerate()
    {
        if g == w {
            continue;
        }
        let (gv, wv) = (got.ty.decode(g), want.ty.decode(w));
        if nan_any && gv.is_nan() && wv.is_nan() {
            continue;
        }
        let d = got.dims;
        bad.push(format!(
            "({},{},{}): got {gv} ({g:02x?}) want {wv} ({w:02x?})",
            i % d[0],
            i / d[0] % d[1],
            i / (d[0] * d[1])
        ));
    }
    assert!(
        bad.is_empty(),
        "{what}: {} of {} voxels differ, first: {:?}",
        bad.len(),
        got.voxels(),
        &bad[..bad.len().min(8)]
    );
}

/// Reads a raw output of `brickvol extract`.
pub fn read_raw(path: &Path, ty: Ty, dims: [usize; 3]) -> Vol {
    Vol::from_bytes(ty, dims, std::fs::read(path).unwrap())
}

/// Reads any volume file through `brickvol_volume::open`.
pub fn read_volume(path: &Path) -> (brickvol_volume::VolumeInfo, Vec<u8>) {
    let mut r = brickvol_volume::open(path, &Default::default())
        .unwrap_or_else(|e| panic!("cannot open {}: {e}", path.display()));
    let info = r.info().clone();
    let bytes = brickvol_volume::read_all(r.as_mut()).unwrap();
    (info, bytes)
}

/// Writes `vol` with the library's writer for the path's extension (.nrrd, .vtk, .raw).
pub fn write_with_library(vol: &Vol, path: &Path, spacing: [f64; 3]) {
    let grid = brickvol_volume::Grid::new(vol.dims).with_spacing(spacing);
    let mut w = brickvol_volume::create_writer(path, grid, vol.ty.volume_type()).unwrap();
    w.write_slices(&vol.bytes).unwrap();
    w.finish().unwrap();
}

/// One brick record of index.bin (64-byte header, then 64-byte records; see format.rs).
#[derive(Clone, Copy, Debug)]
pub struct Rec {
    pub offset: u64,
    pub length: u32,
    pub flags: u32,
    pub coord: [u32; 3],
    pub level: u32,
}

pub fn index_records(store: &Path) -> Vec<Rec> {
    let b = std::fs::read(store.join("index.bin")).unwrap();
    assert_eq!(&b[..8], b"BVOLIDX\0");
    let u32_at = |o: usize| u32::from_le_bytes(b[o..o + 4].try_into().unwrap());
    let u64_at = |o: usize| u64::from_le_bytes(b[o..o + 8].try_into().unwrap());
    assert_eq!(u32_at(16), 64, "record size");
    let n = u64_at(24) as usize;
    assert_eq!(b.len(), 64 + 64 * n);
    (0..n)
        .map(|i| {
            let r = 64 + 64 * i;
            Rec {
                offset: u64_at(r),
                length: u32_at(r + 16),
                flags: u32_at(r + 20),
                coord: [u32_at(r + 40), u32_at(r + 44), u32_at(r + 48)],
                level: u32_at(r + 52),
            }
        })
        .collect()
}

/// XORs one byte of a file.
pub fn flip_byte(path: &Path, at: u64) {
    let mut b = std::fs::read(path).unwrap();
    b[at as usize] ^= 0x5a;
    std::fs::write(path, b).unwrap();
}

/// Level dims the way the design defines them: halve (rounding up) until one brick holds a level.
pub fn level_dims(dims: [usize; 3], brick: usize) -> Vec<[usize; 3]> {
    let mut out = vec![dims];
    let mut d = dims;
    while d.iter().any(|&v| v > brick) {
        d = d.map(|v| v.div_ceil(2));
        out.push(d);
    }
    out
}

/// Runs `brickvol ARGS` in `cwd` (`None`: this process's directory), killing it after `limit`;
/// `None` when it had to be killed (a hang). `shell_prefix` runs it under `sh -c` with that
/// prefix (e.g. `ulimit -v 1000000;`), so a runaway allocation fails instead of exhausting the
/// machine.
pub fn run_limited(
    args: &[&str],
    cwd: Option<&Path>,
    limit: std::time::Duration,
    shell_prefix: Option<&str>,
) -> Option<Out> {
    use std::io::Read;
    let mut cmd = match shell_prefix {
        Some(prefix) => {
            let mut c = Command::new("sh");
            c.arg("-c")
                .arg(format!("{prefix} exec \"$0\" \"$@\""))
                .arg(bin())
                .args(args);
            c
        }
        None => {
            let mut c = Command::new(bin());
            c.args(args);
            c
        }
    };
    if let Some(d) = cwd {
        cmd.current_dir(d);
    }
    let mut child = cmd
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("cannot run brickvol");
    // Drain both pipes on threads, so a chatty child cannot block on a full pipe.
    let mut so = child.stdout.take().unwrap();
    let mut se = child.stderr.take().unwrap();
    let t_out = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = so.read_to_string(&mut s);
        s
    });
    let t_err = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = se.read_to_string(&mut s);
        s
    });
    let start = std::time::Instant::now();
    let status = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break Some(st);
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    };
    let (stdout, stderr) = (t_out.join().unwrap(), t_err.join().unwrap());
    status.map(|st| Out {
        code: st.code(),
        stdout,
        stderr,
    })
}

/// Runs `brickvol ARGS` in `cwd` and returns what it produced (no assertion).
pub fn run_in(cwd: &Path, args: &[&str]) -> Out {
    let o = Command::new(bin())
        .args(args)
        .current_dir(cwd)
        .output()
        .expect("cannot run brickvol");
    Out {
        code: o.status.code(),
        stdout: String::from_utf8_lossy(&o.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&o.stderr).into_owned(),
    }
}

/// A small CT phantom store `ct.bvol` (48×48×64, 16³ bricks: three levels) in `dir`.
pub fn ct_store(dir: &Path) -> PathBuf {
    let store = dir.join("ct.bvol");
    ok(&[
        "build",
        "synthetic:ct-phantom",
        "--dims",
        "48,48,64",
        "--brick",
        "16",
        "-o",
        s(&store),
    ]);
    store
}

/// A small u8 store `NAME` in `dir` (20³ ramp, brick 8: three levels), built from `in-NAME.raw`.
pub fn small_store(dir: &Path, name: &str) -> PathBuf {
    let vol = Vol::from_fn(Ty::U8, [20, 20, 20], |x, y, z| {
        ((x + 3 * y + 5 * z) % 251) as f64
    });
    let input = dir.join(format!("in-{name}.raw"));
    vol.write_raw(&input);
    let out = dir.join(name);
    ok(&[
        "build",
        s(&input),
        "--dims",
        "20,20,20",
        "--type",
        "u8",
        "-o",
        s(&out),
        "--brick",
        "8",
    ]);
    out
}

/// The files of a freshly built store (format 1.1), sorted: what a store directory must still
/// hold, and only that, after a command that must not write into it.
pub fn store_files() -> Vec<String> {
    ["data.bin", "histograms.bin", "index.bin", "manifest.json"]
        .map(String::from)
        .to_vec()
}

/// The names in `dir`, sorted.
pub fn names_in(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// Asserts that `dir` holds no temporary file of an output (`.brickvol-…`) and no build
/// working directory (`….partial`, `….old`).
pub fn assert_no_leftovers(dir: &Path) {
    let bad: Vec<String> = names_in(dir)
        .into_iter()
        .filter(|n| n.starts_with(".brickvol") || n.ends_with(".partial") || n.ends_with(".old"))
        .collect();
    assert!(bad.is_empty(), "{} holds leftovers {bad:?}", dir.display());
}

/// Asserts that `path` holds exactly `bytes`.
pub fn assert_file(path: &Path, bytes: &[u8]) {
    let got = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(got == bytes, "{} was changed", path.display());
}

/// Makes a FIFO (named pipe) at `path`.
pub fn mkfifo(path: &Path) {
    let st = Command::new("mkfifo").arg(path).status().expect("mkfifo");
    assert!(st.success(), "mkfifo {}", path.display());
}
