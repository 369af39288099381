//! `brickvol bench build`: build throughput, compression, peak memory, decode speed and brick access
//! latency, as a markdown table and CSV headed by the machine, and a plot, in an output folder.

use std::path::Path;
use std::process::{Command, ExitCode};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use brickvol_benches::report::{Align, Header, Point, Report, Scatter, Table};
use brickvol_store::{BrickKey, BuildOptions, Store, StoreOptions};
use rayon::prelude::*;

use super::{median, min_max};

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

fn drop_caches() -> bool {
    let _ = Command::new("sync").status();
    std::fs::write("/proc/sys/vm/drop_caches", "3").is_ok()
}

pub fn run(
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
        crate::cmd::generate::gen_file(dataset, Some(dims), 0, &input, false)?;
    }
    let exe = std::env::current_exe()?;
    // The library's defaults first, then (with --sweep) the alternatives README compares.
    let default = BuildOptions::default();
    let mut configs = vec![Config {
        brick: default.brick,
        apron: default.apron,
        shuffle: default.shuffle,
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
    let report = report(&mut rows, dataset, dims, &input, input_mb, cold, cold_ok);
    let written = report.write(out, "bench-build")?;
    crate::outln!("{}", report.markdown());
    eprintln!("wrote {}", written.describe());
    Ok(ExitCode::SUCCESS)
}

fn report(
    rows: &mut [Row],
    dataset: &str,
    dims: [usize; 3],
    input: &Path,
    input_mb: f64,
    cold: bool,
    cold_ok: bool,
) -> Report {
    use Align::{Left, Right};
    let header = Header::now();
    let mut table = Table::new(&[
        ("brick", Right),
        ("apron", Right),
        ("shuffle", Left),
        ("payload overhead", Right),
        ("build s (median [min, max])", Right),
        ("MB/s (median)", Right),
        ("level-0 ratio", Right),
        ("store MB", Right),
        ("peak RSS MiB", Right),
        ("decode GB/s (disk/cached)", Right),
        ("random brick µs cold (median/p99)", Right),
        ("warm (median/p99)", Right),
        ("encode s per level", Right),
    ]);
    let mut csv = Table::new(
        &[
            "brick",
            "apron",
            "shuffle",
            "overhead",
            "build_s_median",
            "build_s_min",
            "build_s_max",
            "mb_s_median",
            "ratio",
            "store_mb",
            "peak_rss_mib",
            "decode_disk_gb_s",
            "decode_cached_gb_s",
            "cold_us_median",
            "cold_us_p99",
            "warm_us_median",
            "warm_us_p99",
        ]
        .map(|c| (c, Left)),
    );
    let mut plot = Scatter::new(
        "build throughput, MB/s of input (median, bars: min–max)",
        "level-0 compression ratio",
        &format!(
            "brickvol build: {dataset} {}×{}×{} — {}",
            dims[0], dims[1], dims[2], header.machine
        ),
    );
    for r in rows.iter_mut() {
        let (mb_lo, mb_hi) = min_max(&r.mb_s);
        let (mn, mx) = min_max(&r.seconds);
        let over = ((r.cfg.brick + 2 * r.cfg.apron) as f64 / r.cfg.brick as f64).powi(3);
        let med = median(&mut r.seconds);
        let mbs = median(&mut r.mb_s);
        plot.points.push(Point {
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
        table.row([
            r.cfg.brick.to_string(),
            r.cfg.apron.to_string(),
            r.cfg.shuffle.to_string(),
            format!("{over:.3}"),
            format!("{med:.2} [{mn:.2}, {mx:.2}]"),
            format!("{mbs:.0}"),
            format!("{:.2}", r.ratio),
            format!("{:.0}", r.store_mb),
            format!("{:.0}", r.rss_mib),
            format!("{:.2}/{:.2}", r.decode_gb_s.0, r.decode_gb_s.1),
            format!("{:.0}/{:.0}", r.cold_us.0, r.cold_us.1),
            format!("{:.1}/{:.1}", r.warm_us.0, r.warm_us.1),
            r.level_seconds
                .iter()
                .map(|s| format!("{s:.2}"))
                .collect::<Vec<_>>()
                .join(" / "),
        ]);
        csv.row([
            r.cfg.brick.to_string(),
            r.cfg.apron.to_string(),
            r.cfg.shuffle.to_string(),
            format!("{over:.4}"),
            format!("{med:.4}"),
            format!("{mn:.4}"),
            format!("{mx:.4}"),
            format!("{mbs:.1}"),
            format!("{:.4}", r.ratio),
            format!("{:.1}", r.store_mb),
            format!("{:.1}", r.rss_mib),
            format!("{:.3}", r.decode_gb_s.0),
            format!("{:.3}", r.decode_gb_s.1),
            format!("{:.1}", r.cold_us.0),
            format!("{:.1}", r.cold_us.1),
            format!("{:.2}", r.warm_us.0),
            format!("{:.2}", r.warm_us.1),
        ]);
    }
    let mut report = Report::new("brickvol bench build", header, table);
    report.intro = format!(
        "input: {} ({dataset} {}×{}×{}, {input_mb:.0} MB){}",
        input.display(),
        dims[0],
        dims[1],
        dims[2],
        if !cold {
            ", input in page cache (warm)"
        } else if cold_ok {
            ", page cache dropped before each run"
        } else {
            ", page cache could NOT be dropped (not root): warm input"
        }
    );
    report.notes = "MB/s is input bytes over the wall time of the whole build (read, downsample, encode, write, fsync). \
           Ratio is input bytes over level-0 payload bytes. Decode GB/s: every level-0 brick decoded (checksum, LZ4, unshuffle) \
           on all cores, decoded bytes over time, first from disk (the build writes data.bin with O_DIRECT, so it is not in \
           the page cache), then again from the page cache. Brick access: 2000 random level-0 bricks through `Store::brick`; cold = the brick cache is emptied \
           before each access, so each one verifies and decodes its payload (data.bin in the page cache); warm = cache hits.\n".into();
    report.csv = Some(csv);
    report.plot = Some(plot);
    report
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
