//! `brickvol bench build`: build throughput, compression, peak memory, decode speed and brick access
//! latency, as a markdown table and CSV headed by the machine, in an output folder.

use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use brickvol_benches::{machine, today};
use brickvol_store::{BrickKey, Store, StoreOptions};
use clap::Subcommand;
use rayon::prelude::*;

#[derive(Subcommand)]
pub enum BenchCommand {
    /// Build throughput (MB/s of input), ratio, peak RSS, time per level, decode GB/s, access latency.
    Build {
        /// Synthetic dataset to generate as the input file.
        #[arg(long, default_value = "ct-phantom")]
        dataset: String,
        #[arg(long, value_parser = super::parse_dims)]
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
}

pub fn run(cmd: BenchCommand) -> Result<ExitCode> {
    match cmd {
        BenchCommand::Build {
            dataset,
            dims,
            out,
            runs,
            sweep,
            cold,
            threads,
        } => bench_build(&dataset, dims, &out, runs.max(1), sweep, cold, threads),
    }
}

#[derive(Clone)]
struct Config {
    brick: usize,
    apron: usize,
    shuffle: bool,
}

struct Row {
    cfg: Config,
    seconds: Vec<f64>,
    mb_s: Vec<f64>,
    ratio: f64,
    store_mb: f64,
    rss_mib: f64,
    level_seconds: Vec<f64>,
    /// From disk, then from the page cache.
    decode_gb_s: (f64, f64),
    cold_us: (f64, f64),
    warm_us: (f64, f64),
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

fn drop_caches() -> bool {
    let _ = Command::new("sync").status();
    std::fs::write("/proc/sys/vm/drop_caches", "3").is_ok()
}

fn bench_build(
    dataset: &str,
    dims: Option<[usize; 3]>,
    out: &Path,
    runs: usize,
    sweep: bool,
    cold: bool,
    threads: Option<usize>,
) -> Result<ExitCode> {
    std::fs::create_dir_all(out)?;
    let dims = dims
        .or_else(|| brickvol_synthetic::default_dims(dataset))
        .context("unknown dataset")?;
    let input = out.join(format!("{dataset}-{}x{}x{}.raw", dims[0], dims[1], dims[2]));
    if !input.exists() {
        super::gen_file(dataset, Some(dims), 0, &input)?;
    }
    let exe = std::env::current_exe()?;
    let mut configs = vec![Config {
        brick: 64,
        apron: 1,
        shuffle: true,
    }];
    if sweep {
        for (b, a, s) in [
            (64, 1, false),
            (32, 1, true),
            (128, 1, true),
            (64, 2, true),
            (32, 2, true),
        ] {
            configs.push(Config {
                brick: b,
                apron: a,
                shuffle: s,
            });
        }
    }
    let mut rows = Vec::new();
    let mut cold_ok = true;
    for cfg in &configs {
        let store = out.join(format!(
            "bench-b{}-a{}-{}.bvol",
            cfg.brick,
            cfg.apron,
            if cfg.shuffle { "shuf" } else { "noshuf" }
        ));
        let (mut seconds, mut mb_s, mut last) = (Vec::new(), Vec::new(), serde_json::Value::Null);
        for run in 0..runs {
            if cold {
                cold_ok &= drop_caches();
            }
            let mut cmd = Command::new(&exe);
            cmd.arg("build")
                .arg(&input)
                .arg("-o")
                .arg(&store)
                .arg("--force")
                .arg("--json");
            cmd.arg("--brick")
                .arg(cfg.brick.to_string())
                .arg("--apron")
                .arg(cfg.apron.to_string());
            if !cfg.shuffle {
                cmd.arg("--no-shuffle");
            }
            if let Some(t) = threads {
                cmd.arg("--threads").arg(t.to_string());
            }
            let o = cmd.output().context("running brickvol build")?;
            if !o.status.success() {
                bail!("build failed: {}", String::from_utf8_lossy(&o.stderr));
            }
            let v: serde_json::Value = serde_json::from_slice(&o.stdout)?;
            let s = v["seconds"].as_f64().unwrap_or(0.0);
            eprintln!(
                "  B={} A={} shuffle={} run {}: {:.2} s, {:.0} MB/s",
                cfg.brick,
                cfg.apron,
                cfg.shuffle,
                run + 1,
                s,
                v["mb_per_s"].as_f64().unwrap_or(0.0)
            );
            seconds.push(s);
            mb_s.push(v["mb_per_s"].as_f64().unwrap_or(0.0));
            last = v;
        }
        let (decode_gb_s, cold_us, warm_us) = bench_access(&store)?;
        rows.push(Row {
            cfg: cfg.clone(),
            seconds,
            mb_s,
            ratio: last["level0_ratio"].as_f64().unwrap_or(0.0),
            store_mb: last["store_bytes"].as_f64().unwrap_or(0.0) / 1e6,
            rss_mib: last["peak_rss_bytes"].as_f64().unwrap_or(0.0) / 1048576.0,
            level_seconds: last["levels"]
                .as_array()
                .map(|a| {
                    a.iter()
                        .map(|l| l["encode_seconds"].as_f64().unwrap_or(0.0))
                        .collect()
                })
                .unwrap_or_default(),
            decode_gb_s,
            cold_us,
            warm_us,
        });
        if configs.len() > 1 {
            std::fs::remove_dir_all(&store).ok();
        }
    }
    let input_mb = std::fs::metadata(&input)?.len() as f64 / 1e6;
    let mut md = format!(
        "# brickvol bench build\n\n{}  \n{}  \ninput: {} ({dataset} {}×{}×{}, {:.0} MB){}\n\n",
        machine(),
        today(),
        input.display(),
        dims[0],
        dims[1],
        dims[2],
        input_mb,
        if cold {
            if cold_ok {
                ", page cache dropped before each run"
            } else {
                ", page cache could NOT be dropped (not root): warm input"
            }
        } else {
            ", input in page cache (warm)"
        }
    );
    md += "| brick | apron | shuffle | payload overhead | build s (median [min, max]) | MB/s (median) | level-0 ratio | store MB | peak RSS MiB | decode GB/s (disk/cached) | random brick µs cold (median/p99) | warm (median/p99) | encode s per level |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|\n";
    let mut csv = String::from(
        "brick,apron,shuffle,overhead,build_s_median,build_s_min,build_s_max,mb_s_median,ratio,store_mb,peak_rss_mib,decode_disk_gb_s,decode_cached_gb_s,cold_us_median,cold_us_p99,warm_us_median,warm_us_p99\n",
    );
    let mut points = Vec::new();
    for r in &mut rows {
        let (mb_lo, mb_hi) = (
            r.mb_s.iter().cloned().fold(f64::INFINITY, f64::min),
            r.mb_s.iter().cloned().fold(0.0, f64::max),
        );
        let over = ((r.cfg.brick + 2 * r.cfg.apron) as f64 / r.cfg.brick as f64).powi(3);
        let (mn, mx) = (
            r.seconds.iter().cloned().fold(f64::INFINITY, f64::min),
            r.seconds.iter().cloned().fold(0.0, f64::max),
        );
        let med = median(&mut r.seconds);
        let mbs = median(&mut r.mb_s);
        points.push(Point {
            label: format!(
                "B{} A{}{}",
                r.cfg.brick,
                r.cfg.apron,
                if r.cfg.shuffle { "" } else { " no-shuffle" }
            ),
            x: mbs,
            x_lo: mb_lo,
            x_hi: mb_hi,
            y: r.ratio,
        });
        md += &format!(
            "| {} | {} | {} | {:.3} | {:.2} [{:.2}, {:.2}] | {:.0} | {:.2} | {:.0} | {:.0} | {:.2}/{:.2} | {:.0}/{:.0} | {:.1}/{:.1} | {} |\n",
            r.cfg.brick,
            r.cfg.apron,
            r.cfg.shuffle,
            over,
            med,
            mn,
            mx,
            mbs,
            r.ratio,
            r.store_mb,
            r.rss_mib,
            r.decode_gb_s.0,
            r.decode_gb_s.1,
            r.cold_us.0,
            r.cold_us.1,
            r.warm_us.0,
            r.warm_us.1,
            r.level_seconds
                .iter()
                .map(|s| format!("{s:.2}"))
                .collect::<Vec<_>>()
                .join(" / ")
        );
        csv += &format!(
            "{},{},{},{over:.4},{med:.4},{mn:.4},{mx:.4},{mbs:.1},{:.4},{:.1},{:.1},{:.3},{:.3},{:.1},{:.1},{:.2},{:.2}\n",
            r.cfg.brick,
            r.cfg.apron,
            r.cfg.shuffle,
            r.ratio,
            r.store_mb,
            r.rss_mib,
            r.decode_gb_s.0,
            r.decode_gb_s.1,
            r.cold_us.0,
            r.cold_us.1,
            r.warm_us.0,
            r.warm_us.1
        );
    }
    md += "\nMB/s is input bytes over the wall time of the whole build (read, downsample, encode, write, fsync). \
           Ratio is input bytes over level-0 payload bytes. Decode GB/s: every level-0 brick decoded (checksum, LZ4, unshuffle) \
           on all cores, decoded bytes over time, first from disk (the build writes data.bin with O_DIRECT, so it is not in \
           the page cache), then again from the page cache. Brick access: 2000 random level-0 bricks through `Store::brick`; cold = the brick cache is emptied \
           before each access, so each one verifies and decodes its payload (data.bin in the page cache); warm = cache hits.\n";
    let stem = out.join("bench-build");
    std::fs::write(stem.with_extension("md"), &md)?;
    std::fs::write(stem.with_extension("csv"), &csv)?;
    std::fs::write(
        stem.with_extension("svg"),
        svg_scatter(
            &points,
            "build throughput, MB/s of input (median, bars: min–max)",
            "level-0 compression ratio",
            &format!(
                "brickvol build: {dataset} {}×{}×{} — {}",
                dims[0],
                dims[1],
                dims[2],
                machine()
            ),
        ),
    )?;
    crate::outln!("{md}");
    eprintln!(
        "wrote {}, {} and {}",
        stem.with_extension("md").display(),
        stem.with_extension("csv").display(),
        stem.with_extension("svg").display()
    );
    Ok(ExitCode::SUCCESS)
}

/// Decode throughput over all level-0 bricks, and random brick latency cold and warm.
/// Median and 99th percentile, microseconds.
type Latency = (f64, f64);

fn bench_access(path: &Path) -> Result<((f64, f64), Latency, Latency)> {
    let store = Arc::new(Store::open_with(
        path,
        &StoreOptions {
            cache_bytes: 1 << 30,
        },
    )?);
    let keys: Vec<BrickKey> = store.layout().bricks(0).collect();
    // Decode every level-0 brick twice: first from disk (the build wrote data.bin with O_DIRECT,
    // so none of it is in the page cache), then from the page cache.
    let decode_all = || -> Result<f64> {
        let t = Instant::now();
        let bytes: usize = keys
            .par_iter()
            .map(|k| store.decode(*k).map(|b| b.resident_bytes()))
            .collect::<Result<Vec<_>, _>>()?
            .iter()
            .sum();
        Ok(bytes as f64 / 1e9 / t.elapsed().as_secs_f64())
    };
    let decode_gb_s = (decode_all()?, decode_all()?);
    let mut rng = 0x2545_f491_4f6c_dd1du64;
    let sample: Vec<BrickKey> = (0..2000)
        .map(|_| {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            keys[(rng % keys.len() as u64) as usize]
        })
        .collect();
    // Cold: the brick cache is emptied (untimed) before every access, so each one decodes.
    let time = |store: &Store, cold: bool| -> Result<Latency> {
        let mut us: Vec<f64> = Vec::with_capacity(sample.len());
        for k in &sample {
            if cold {
                store.cache().clear();
            }
            let t = Instant::now();
            std::hint::black_box(store.brick(*k)?);
            us.push(t.elapsed().as_secs_f64() * 1e6);
        }
        us.sort_by(|a, b| a.partial_cmp(b).unwrap());
        Ok((us[us.len() / 2], us[us.len() * 99 / 100]))
    };
    let cold = time(&store, true)?;
    for k in &sample {
        store.brick(*k)?;
    }
    let warm = time(&store, false)?;
    Ok((decode_gb_s, cold, warm))
}

/// One configuration in a scatter plot: x with its min–max range, y.
pub struct Point {
    pub label: String,
    pub x: f64,
    pub x_lo: f64,
    pub x_hi: f64,
    pub y: f64,
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// A small self-contained SVG scatter plot with labelled points and horizontal range bars.
pub fn svg_scatter(points: &[Point], xlabel: &str, ylabel: &str, title: &str) -> String {
    let (w, h, ml, mr, mt, mb) = (760.0, 480.0, 70.0, 30.0, 50.0, 60.0);
    // Axes start at zero (ratios and throughputs are compared against it) with headroom on top.
    let span = |lo: f64, hi: f64| (lo.min(0.0), (hi * 1.15).max(lo + 1e-9));
    let (x0, x1) = span(
        points
            .iter()
            .map(|p| p.x_lo)
            .fold(f64::INFINITY, f64::min)
            .min(0.0),
        points
            .iter()
            .map(|p| p.x_hi)
            .fold(f64::NEG_INFINITY, f64::max),
    );
    let (y0, y1) = span(
        points
            .iter()
            .map(|p| p.y)
            .fold(f64::INFINITY, f64::min)
            .min(0.0),
        points.iter().map(|p| p.y).fold(f64::NEG_INFINITY, f64::max),
    );
    let px = |x: f64| ml + (x - x0) / (x1 - x0) * (w - ml - mr);
    let py = |y: f64| h - mb - (y - y0) / (y1 - y0) * (h - mt - mb);
    let mut o = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" font-family=\"sans-serif\" font-size=\"12\">\n\
         <rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n\
         <text x=\"{}\" y=\"24\" text-anchor=\"middle\" font-size=\"14\">{}</text>\n",
        w / 2.0,
        escape(title)
    );
    for i in 0..=5 {
        let (xv, yv) = (
            x0 + (x1 - x0) * i as f64 / 5.0,
            y0 + (y1 - y0) * i as f64 / 5.0,
        );
        o += &format!(
            "<line x1=\"{0}\" y1=\"{1}\" x2=\"{0}\" y2=\"{2}\" stroke=\"#ddd\"/><text x=\"{0}\" y=\"{3}\" text-anchor=\"middle\">{4:.0}</text>\n",
            px(xv),
            mt,
            h - mb,
            h - mb + 16.0,
            xv
        );
        o += &format!(
            "<line x1=\"{0}\" y1=\"{1}\" x2=\"{2}\" y2=\"{1}\" stroke=\"#ddd\"/><text x=\"{3}\" y=\"{4}\" text-anchor=\"end\">{5:.2}</text>\n",
            ml,
            py(yv),
            w - mr,
            ml - 6.0,
            py(yv) + 4.0,
            yv
        );
    }
    o += &format!(
        "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">{}</text>\n<text transform=\"translate(18,{}) rotate(-90)\" text-anchor=\"middle\">{}</text>\n",
        (ml + w - mr) / 2.0,
        h - 18.0,
        escape(xlabel),
        (mt + h - mb) / 2.0,
        escape(ylabel)
    );
    for p in points {
        let (x, y) = (px(p.x), py(p.y));
        o += &format!(
            "<line x1=\"{}\" y1=\"{y}\" x2=\"{}\" y2=\"{y}\" stroke=\"#36c\" stroke-width=\"2\"/><circle cx=\"{x}\" cy=\"{y}\" r=\"5\" fill=\"#36c\"/><text x=\"{}\" y=\"{}\">{}</text>\n",
            px(p.x_lo),
            px(p.x_hi),
            x + 8.0,
            y - 8.0,
            escape(&p.label)
        );
    }
    o + "</svg>\n"
}
