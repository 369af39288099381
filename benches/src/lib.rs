//! Benchmark helpers: an in-memory slice reader, so a build bench times the build and not the
//! generation of its input; [`report`], the one report format (markdown table and CSV headed by
//! machine and date, SVG plot) of every benchmark, `brickvol bench` and the criterion benches
//! alike (DESIGN.md "Benchmarks and reports"); and [`write_report`], which turns criterion's saved
//! samples into such a report.

use std::path::{Path, PathBuf};
use std::time::SystemTime;

use brickvol_volume::{Result, VolumeError, VolumeInfo, VolumeReader};

pub mod report;

use report::{Align, Report, Table};
pub use report::{Header, machine, today};

/// A [`VolumeReader`] over voxels already in memory (x fastest), borrowed rather than copied, so a
/// build bench can rebuild from the same bytes every iteration without a 32 MiB copy.
pub struct SliceReader<'a> {
    info: VolumeInfo,
    bytes: &'a [u8],
}

impl<'a> SliceReader<'a> {
    /// `info` describes `bytes` (typically the info of the reader `bytes` were read from).
    /// Panics if `bytes` is not exactly the volume.
    pub fn new(info: VolumeInfo, bytes: &'a [u8]) -> Self {
        assert_eq!(
            bytes.len(),
            info.grid.dims.iter().product::<usize>() * info.scalar.size(),
            "bytes do not fill the grid"
        );
        SliceReader { info, bytes }
    }
}

impl VolumeReader for SliceReader<'_> {
    fn info(&self) -> &VolumeInfo {
        &self.info
    }

    fn read_slices(&mut self, z0: usize, dst: &mut [u8]) -> Result<()> {
        let sb = self.info.slice_bytes();
        let start = z0.checked_mul(sb);
        match start.and_then(|s| Some((s, s.checked_add(dst.len())?))) {
            Some((s, e)) if sb > 0 && dst.len().is_multiple_of(sb) && e <= self.bytes.len() => {
                dst.copy_from_slice(&self.bytes[s..e]);
                Ok(())
            }
            _ => Err(VolumeError::Invalid(format!(
                "memory: read of {} bytes at slice {z0} is not whole slices inside the volume",
                dst.len()
            ))),
        }
    }
}

/// Deterministic pseudo-random numbers (SplitMix64), so every run samples the same points.
pub struct SplitMix(pub u64);

impl SplitMix {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in `[0, 1)`.
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in `0..n`.
    pub fn below(&mut self, n: usize) -> usize {
        (self.unit() * n as f64) as usize
    }
}

/// What a bench knows about one of its benchmarks beyond criterion's timings.
#[derive(Clone, Debug)]
pub struct Meta {
    /// Criterion's full id, `group/function/parameter`.
    pub id: String,
    /// Name of the elements counted by an `Elements` throughput ("samples", "bricks").
    pub unit: &'static str,
    /// Error of this configuration against its reference.
    pub error: String,
    /// Anything else worth a column: compression ratio, bricks decoded.
    pub note: String,
}

/// One benchmark of this run as criterion saved it.
#[derive(Clone, Debug, PartialEq)]
pub struct Measured {
    pub id: String,
    /// Seconds per iteration: median, min and max over criterion's samples.
    pub median: f64,
    pub min: f64,
    pub max: f64,
    pub samples: usize,
    /// `("Bytes" | "Elements" | ..., count per iteration)`.
    pub throughput: Option<(String, u64)>,
}

/// Criterion's output folder, found the way criterion finds it (`$CRITERION_HOME`,
/// `$CARGO_TARGET_DIR/criterion`, else the workspace's `target/criterion`).
pub fn criterion_dir() -> PathBuf {
    if let Some(v) = std::env::var_os("CRITERION_HOME") {
        return PathBuf::from(v);
    }
    if let Some(v) = std::env::var_os("CARGO_TARGET_DIR") {
        return PathBuf::from(v).join("criterion");
    }
    workspace_root().join("target").join("criterion")
}

/// The workspace root (the parent of this package).
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map_or_else(|| PathBuf::from("."), Path::to_path_buf)
}

/// The benchmarks criterion saved under `dir` since `since` (its `*/new/benchmark.json` and
/// `sample.json`), sorted by id. Unreadable entries are skipped.
pub fn collect(dir: &Path, since: SystemTime) -> Vec<Measured> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
                continue;
            }
            let in_new = p
                .parent()
                .and_then(Path::file_name)
                .is_some_and(|n| n == "new");
            if !in_new || p.file_name().is_none_or(|n| n != "benchmark.json") {
                continue;
            }
            let fresh = e
                .metadata()
                .and_then(|m| m.modified())
                .is_ok_and(|t| t >= since);
            if !fresh {
                continue;
            }
            let (Ok(bench), Ok(sample)) = (
                std::fs::read_to_string(&p),
                std::fs::read_to_string(p.with_file_name("sample.json")),
            ) else {
                continue;
            };
            if let Some(m) = parse(&bench, &sample) {
                out.push(m);
            }
        }
    }
    out.sort_by(|a, b| a.id.cmp(&b.id));
    out
}

/// Reads criterion's `benchmark.json` (id, throughput) and `sample.json` (iterations and total
/// nanoseconds per sample). Criterion is pinned at 0.8 by the workspace; these are its formats.
pub fn parse(benchmark_json: &str, sample_json: &str) -> Option<Measured> {
    let id = string_field(benchmark_json, "full_id")?;
    let throughput = after(benchmark_json, "\"throughput\":").and_then(|t| {
        let t = t.trim_start().strip_prefix('{')?;
        let (kind, rest) = t.trim_start().strip_prefix('"')?.split_once('"')?;
        let rest = rest.trim_start().strip_prefix(':')?.trim_start();
        let end = rest
            .find(|c: char| !c.is_ascii_digit())
            .unwrap_or(rest.len());
        Some((kind.to_string(), rest[..end].parse().ok()?))
    });
    let iters = number_array(sample_json, "iters")?;
    let times = number_array(sample_json, "times")?;
    if iters.is_empty() || iters.len() != times.len() {
        return None;
    }
    let mut per: Vec<f64> = times
        .iter()
        .zip(&iters)
        .map(|(t, n)| t / n.max(1.0) * 1e-9)
        .collect();
    per.sort_by(f64::total_cmp);
    let n = per.len();
    let median = if n % 2 == 1 {
        per[n / 2]
    } else {
        0.5 * (per[n / 2 - 1] + per[n / 2])
    };
    Some(Measured {
        id,
        median,
        min: per[0],
        max: per[n - 1],
        samples: n,
        throughput,
    })
}

fn after<'a>(s: &'a str, pat: &str) -> Option<&'a str> {
    s.find(pat).map(|i| &s[i + pat.len()..])
}

fn string_field(s: &str, name: &str) -> Option<String> {
    let rest = after(s, &format!("\"{name}\":"))?.trim_start();
    let (v, _) = rest.strip_prefix('"')?.split_once('"')?;
    Some(v.to_string())
}

fn number_array(s: &str, name: &str) -> Option<Vec<f64>> {
    let rest = after(s, &format!("\"{name}\":"))?.trim_start();
    let (body, _) = rest.strip_prefix('[')?.split_once(']')?;
    body.split(',')
        .map(str::trim)
        .filter(|v| !v.is_empty())
        .map(|v| v.parse().ok())
        .collect()
}

/// Human time: ns, µs, ms or s.
pub fn fmt_time(s: f64) -> String {
    if s < 1e-6 {
        format!("{:.1} ns", s * 1e9)
    } else if s < 1e-3 {
        format!("{:.2} µs", s * 1e6)
    } else if s < 1.0 {
        format!("{:.2} ms", s * 1e3)
    } else {
        format!("{s:.3} s")
    }
}

/// Throughput at the median time: MB/s (10⁶ bytes) for bytes, `unit`/s for elements.
pub fn fmt_throughput(m: &Measured, unit: &str) -> String {
    match &m.throughput {
        Some((kind, n)) if kind.starts_with("Bytes") => {
            format!("{:.1} MB/s", *n as f64 / m.median / 1e6)
        }
        Some((kind, n)) if kind == "Elements" => {
            let r = *n as f64 / m.median;
            let unit = if unit.is_empty() { "elements" } else { unit };
            if r >= 1e6 {
                format!("{:.2} M{unit}/s", r / 1e6)
            } else if r >= 1e3 {
                format!("{:.1} k{unit}/s", r / 1e3)
            } else {
                format!("{r:.1} {unit}/s")
            }
        }
        _ => String::new(),
    }
}

/// Writes `NAME.md` and `NAME.csv` into `dir`: one row per measured benchmark, joined with `meta`
/// by id, headed by machine and date. Returns the markdown path.
pub fn write_report(
    dir: &Path,
    name: &str,
    title: &str,
    rows: &[Measured],
    meta: &[Meta],
) -> std::io::Result<PathBuf> {
    use Align::{Left, Right};
    let mut table = Table::new(&[
        ("benchmark", Left),
        ("median", Right),
        ("min", Right),
        ("max", Right),
        ("samples", Right),
        ("throughput", Right),
        ("error", Left),
        ("notes", Left),
    ]);
    let mut csv = Table::new(
        &[
            "benchmark",
            "median_s",
            "min_s",
            "max_s",
            "samples",
            "throughput_kind",
            "throughput_per_iter",
            "throughput",
            "error",
            "notes",
        ]
        .map(|c| (c, Left)),
    );
    for m in rows {
        let extra = meta.iter().find(|x| x.id == m.id);
        let unit = extra.map_or("", |x| x.unit);
        let error = extra.map_or("", |x| x.error.as_str());
        let note = extra.map_or("", |x| x.note.as_str());
        let tp = fmt_throughput(m, unit);
        table.row([
            m.id.clone(),
            fmt_time(m.median),
            fmt_time(m.min),
            fmt_time(m.max),
            m.samples.to_string(),
            tp.clone(),
            error.into(),
            note.into(),
        ]);
        let (kind, per) = m
            .throughput
            .as_ref()
            .map_or((String::new(), String::new()), |(k, n)| {
                (k.clone(), n.to_string())
            });
        csv.row([
            m.id.clone(),
            format!("{:.6e}", m.median),
            format!("{:.6e}", m.min),
            format!("{:.6e}", m.max),
            m.samples.to_string(),
            kind,
            per,
            tp,
            error.into(),
            note.into(),
        ]);
    }
    let mut report = Report::new(title, Header::now(), table);
    report.intro = "Median, min and max are per iteration over criterion's samples; throughput is at the median (MB = 10⁶ bytes).".into();
    report.csv = Some(csv);
    Ok(report.write(dir, name)?.md)
}

#[cfg(test)]
mod tests {
    use super::*;

    const BENCH: &str = r#"{"group_id":"codec","function_id":"encode/shuffle","value_str":"66x66x66-i16","throughput":{"Bytes":574992},"full_id":"codec/encode/shuffle/66x66x66-i16","directory_name":"codec/encode_shuffle/66x66x66-i16","title":"codec/encode/shuffle/66x66x66-i16"}"#;
    const SAMPLE: &str =
        r#"{"sampling_mode":"Linear","iters":[1.0,2.0,3.0],"times":[300.0,400.0,1200.0]}"#;

    #[test]
    fn parses_criterion_files() {
        let m = parse(BENCH, SAMPLE).unwrap();
        assert_eq!(m.id, "codec/encode/shuffle/66x66x66-i16");
        assert_eq!(m.throughput, Some(("Bytes".into(), 574992)));
        assert_eq!(m.samples, 3);
        assert!((m.min - 200e-9).abs() < 1e-15);
        assert!((m.median - 300e-9).abs() < 1e-15);
        assert!((m.max - 400e-9).abs() < 1e-15);
        let none = BENCH.replace(r#"{"Bytes":574992}"#, "null");
        assert_eq!(parse(&none, SAMPLE).unwrap().throughput, None);
        assert!(parse(BENCH, r#"{"iters":[],"times":[]}"#).is_none());
    }

    #[test]
    fn slice_reader_reads_whole_slices_only() {
        let mut r = brickvol_synthetic::dataset("sphere", Some([4, 3, 2]), 0).unwrap();
        let info = r.info().clone();
        let bytes = brickvol_volume::read_all(r.as_mut()).unwrap();
        let mut s = SliceReader::new(info, &bytes);
        let sb = bytes.len() / 2;
        let mut dst = vec![0u8; sb];
        s.read_slices(1, &mut dst).unwrap();
        assert_eq!(dst, bytes[sb..]);
        assert!(s.read_slices(2, &mut dst).is_err());
        assert!(s.read_slices(0, &mut dst[..sb - 1]).is_err());
    }

    #[test]
    fn split_mix_is_uniform_enough() {
        let mut r = SplitMix(1);
        let mean = (0..10000).map(|_| r.unit()).sum::<f64>() / 10000.0;
        assert!((mean - 0.5).abs() < 0.02);
        assert!((0..1000).all(|_| r.below(7) < 7));
    }
}
