//! The one report format of every benchmark (DESIGN.md "Benchmarks and reports"): a markdown
//! table and a CSV headed by the machine and the date, and an SVG scatter plot of one measure
//! against another (speed against error, throughput against ratio). `brickvol bench build` and the
//! criterion benches write through it; `bench iso` and `bench render` are meant to as well.
//!
//! ```
//! use brickvol_benches::report::{Align, Header, Point, Report, Scatter, Table};
//! let mut table = Table::new(&[("config", Align::Left), ("ms", Align::Right)]);
//! table.row(["B64", "1.25"]);
//! let mut report = Report::new("example", Header::now(), table);
//! report.plot = Some(Scatter::new("ms", "error", "example"));
//! report.plot.as_mut().unwrap().points.push(Point::new("B64", 1.25, 0.5));
//! # let dir = tempfile::tempdir().unwrap();
//! let written = report.write(dir.path(), "example").unwrap();
//! assert!(std::fs::read_to_string(&written.md).unwrap().contains("| B64 | 1.25 |"));
//! ```

use std::path::{Path, PathBuf};

/// CPU model, cores and memory, as every report is headed.
pub fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let mem = std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("MemTotal"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<u64>().ok())
        })
        .map(|kb| format!("{:.1} GiB", kb as f64 / 1048576.0))
        .unwrap_or_else(|| "? GiB".into());
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    format!("{cpu}, {cores} cores, {mem} RAM")
}

/// The current UTC date and time (from `date -u`; empty if that is unavailable).
pub fn today() -> String {
    std::process::Command::new("date")
        .args(["-u", "+%Y-%m-%d %H:%M UTC"])
        .output()
        .ok()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_default()
}

/// Where and when a report was measured.
#[derive(Clone, Debug, PartialEq)]
pub struct Header {
    pub machine: String,
    pub date: String,
}

impl Header {
    /// This machine, now.
    pub fn now() -> Header {
        Header {
            machine: machine(),
            date: today(),
        }
    }

    /// Two markdown lines (with hard line breaks).
    pub fn markdown(&self) -> String {
        format!("Machine: {}  \nDate: {}  \n", self.machine, self.date)
    }

    /// Two CSV comment lines.
    pub fn csv(&self) -> String {
        format!("# machine: {}\n# date: {}\n", self.machine, self.date)
    }
}

/// Alignment of a markdown column.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Align {
    Left,
    Right,
}

/// Rows of cells under named columns, written as a markdown table or as CSV.
#[derive(Clone, Debug, Default)]
pub struct Table {
    pub columns: Vec<(String, Align)>,
    pub rows: Vec<Vec<String>>,
}

impl Table {
    pub fn new(columns: &[(&str, Align)]) -> Table {
        Table {
            columns: columns.iter().map(|(n, a)| (n.to_string(), *a)).collect(),
            rows: Vec::new(),
        }
    }

    /// Appends a row. Panics if it does not have one cell per column (a bug in the bench).
    pub fn row<S: Into<String>>(&mut self, cells: impl IntoIterator<Item = S>) {
        let cells: Vec<String> = cells.into_iter().map(Into::into).collect();
        assert_eq!(
            cells.len(),
            self.columns.len(),
            "report row {cells:?} does not match the columns"
        );
        self.rows.push(cells);
    }

    /// A markdown table; `|` in a cell is escaped.
    pub fn markdown(&self) -> String {
        let cell = |s: &str| s.replace('|', "\\|");
        let mut o = String::from("|");
        for (name, _) in &self.columns {
            o += &format!(" {} |", cell(name));
        }
        o += "\n|";
        for (_, align) in &self.columns {
            o += match align {
                Align::Left => "---|",
                Align::Right => "---:|",
            };
        }
        o += "\n";
        for r in &self.rows {
            o += "|";
            for c in r {
                o += &format!(" {} |", cell(c));
            }
            o += "\n";
        }
        o
    }

    /// CSV (RFC 4180): a header line of column names, then the rows; fields holding a comma, a
    /// quote or a line break are quoted.
    pub fn csv(&self) -> String {
        let field = |s: &str| {
            if s.contains([',', '"', '\n', '\r']) {
                format!("\"{}\"", s.replace('"', "\"\""))
            } else {
                s.to_string()
            }
        };
        let line = |cells: &mut dyn Iterator<Item = &str>| {
            cells.map(field).collect::<Vec<_>>().join(",") + "\n"
        };
        let mut o = line(&mut self.columns.iter().map(|(n, _)| n.as_str()));
        for r in &self.rows {
            o += &line(&mut r.iter().map(String::as_str));
        }
        o
    }
}

/// One configuration in a scatter plot: `x` with its min–max range (a horizontal bar), and `y`.
#[derive(Clone, Debug, PartialEq)]
pub struct Point {
    pub label: String,
    pub x: f64,
    pub x_lo: f64,
    pub x_hi: f64,
    pub y: f64,
}

impl Point {
    /// A point without a range.
    pub fn new(label: impl Into<String>, x: f64, y: f64) -> Point {
        Point {
            label: label.into(),
            x,
            x_lo: x,
            x_hi: x,
            y,
        }
    }
}

/// A small self-contained SVG scatter plot with labelled points and horizontal range bars.
#[derive(Clone, Debug, PartialEq)]
pub struct Scatter {
    pub xlabel: String,
    pub ylabel: String,
    pub title: String,
    pub points: Vec<Point>,
}

impl Scatter {
    pub fn new(xlabel: &str, ylabel: &str, title: &str) -> Scatter {
        Scatter {
            xlabel: xlabel.into(),
            ylabel: ylabel.into(),
            title: title.into(),
            points: Vec::new(),
        }
    }

    pub fn svg(&self) -> String {
        let points = &self.points;
        let (w, h, ml, mr, mt, mb) = (760.0, 480.0, 70.0, 30.0, 50.0, 60.0);
        // Axes start at zero (ratios and throughputs are compared against it) with headroom on
        // top; an empty plot still gets finite axes.
        let span = |lo: f64, hi: f64| {
            let (lo, hi) = (lo.min(0.0), hi.max(lo.min(0.0)));
            (lo, (hi * 1.15).max(lo + 1e-9))
        };
        let finite = |v: f64, d: f64| if v.is_finite() { v } else { d };
        let (x0, x1) = span(
            finite(
                points.iter().map(|p| p.x_lo).fold(f64::INFINITY, f64::min),
                0.0,
            ),
            finite(
                points
                    .iter()
                    .map(|p| p.x_hi)
                    .fold(f64::NEG_INFINITY, f64::max),
                1.0,
            ),
        );
        let (y0, y1) = span(
            finite(
                points.iter().map(|p| p.y).fold(f64::INFINITY, f64::min),
                0.0,
            ),
            finite(
                points.iter().map(|p| p.y).fold(f64::NEG_INFINITY, f64::max),
                1.0,
            ),
        );
        let px = |x: f64| ml + (x - x0) / (x1 - x0) * (w - ml - mr);
        let py = |y: f64| h - mb - (y - y0) / (y1 - y0) * (h - mt - mb);
        let mut o = format!(
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" font-family=\"sans-serif\" font-size=\"12\">\n\
             <rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n\
             <text x=\"{}\" y=\"24\" text-anchor=\"middle\" font-size=\"14\">{}</text>\n",
            w / 2.0,
            escape(&self.title)
        );
        for i in 0..=5 {
            let (xv, yv) = (
                x0 + (x1 - x0) * i as f64 / 5.0,
                y0 + (y1 - y0) * i as f64 / 5.0,
            );
            o += &format!(
                "<line x1=\"{0}\" y1=\"{1}\" x2=\"{0}\" y2=\"{2}\" stroke=\"#ddd\"/><text x=\"{0}\" y=\"{3}\" text-anchor=\"middle\">{4}</text>\n",
                px(xv),
                mt,
                h - mb,
                h - mb + 16.0,
                tick(xv, x1 - x0)
            );
            o += &format!(
                "<line x1=\"{0}\" y1=\"{1}\" x2=\"{2}\" y2=\"{1}\" stroke=\"#ddd\"/><text x=\"{3}\" y=\"{4}\" text-anchor=\"end\">{5}</text>\n",
                ml,
                py(yv),
                w - mr,
                ml - 6.0,
                py(yv) + 4.0,
                tick(yv, y1 - y0)
            );
        }
        o += &format!(
            "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">{}</text>\n<text transform=\"translate(18,{}) rotate(-90)\" text-anchor=\"middle\">{}</text>\n",
            (ml + w - mr) / 2.0,
            h - 18.0,
            escape(&self.xlabel),
            (mt + h - mb) / 2.0,
            escape(&self.ylabel)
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
}

/// A tick label with as many decimals as the axis span needs (0 for spans of 10 and more).
fn tick(v: f64, span: f64) -> String {
    let decimals = if span >= 10.0 {
        0
    } else {
        (2.0 - span.log10().floor()).clamp(1.0, 6.0) as usize
    };
    format!("{v:.decimals$}")
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// A whole report: `# title`, the header, free markdown (`intro`, e.g. the input), the table and
/// `notes` (how to read it); the CSV (the `csv` table, or the markdown table when there is none,
/// headed by the same machine and date); and an optional plot.
#[derive(Clone, Debug)]
pub struct Report {
    pub title: String,
    pub header: Header,
    pub intro: String,
    pub table: Table,
    /// The table as data (unformatted numbers, one value per column) when it differs from `table`.
    pub csv: Option<Table>,
    pub notes: String,
    pub plot: Option<Scatter>,
}

/// The files [`Report::write`] wrote.
#[derive(Clone, Debug)]
pub struct Written {
    pub md: PathBuf,
    pub csv: PathBuf,
    pub svg: Option<PathBuf>,
}

impl Written {
    /// `A, B and C` for a "wrote ..." line.
    pub fn describe(&self) -> String {
        let mut v = vec![
            self.md.display().to_string(),
            self.csv.display().to_string(),
        ];
        if let Some(s) = &self.svg {
            v.push(s.display().to_string());
        }
        let last = v.pop().unwrap_or_default();
        if v.is_empty() {
            last
        } else {
            format!("{} and {last}", v.join(", "))
        }
    }
}

impl Report {
    pub fn new(title: &str, header: Header, table: Table) -> Report {
        Report {
            title: title.into(),
            header,
            intro: String::new(),
            table,
            csv: None,
            notes: String::new(),
            plot: None,
        }
    }

    pub fn markdown(&self) -> String {
        let mut md = format!("# {}\n\n{}", self.title, self.header.markdown());
        if !self.intro.is_empty() {
            md += &self.intro;
            if !self.intro.ends_with('\n') {
                md.push('\n');
            }
        }
        md += "\n";
        md += &self.table.markdown();
        if !self.notes.is_empty() {
            md += "\n";
            md += &self.notes;
            if !self.notes.ends_with('\n') {
                md.push('\n');
            }
        }
        md
    }

    pub fn csv_text(&self) -> String {
        self.header.csv() + &self.csv.as_ref().unwrap_or(&self.table).csv()
    }

    /// Writes `STEM.md`, `STEM.csv` and (with a plot) `STEM.svg` into `dir`, creating it.
    /// Errors name the path that failed.
    pub fn write(&self, dir: &Path, stem: &str) -> std::io::Result<Written> {
        let named = |path: &Path| {
            let path = path.display().to_string();
            move |e: std::io::Error| std::io::Error::new(e.kind(), format!("{path}: {e}"))
        };
        std::fs::create_dir_all(dir).map_err(named(dir))?;
        let md = dir.join(format!("{stem}.md"));
        let csv = dir.join(format!("{stem}.csv"));
        std::fs::write(&md, self.markdown()).map_err(named(&md))?;
        std::fs::write(&csv, self.csv_text()).map_err(named(&csv))?;
        let svg = match &self.plot {
            Some(p) => {
                let path = dir.join(format!("{stem}.svg"));
                std::fs::write(&path, p.svg()).map_err(named(&path))?;
                Some(path)
            }
            None => None,
        };
        Ok(Written { md, csv, svg })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header() -> Header {
        Header {
            machine: "cpu, 2 cores, 1.0 GiB RAM".into(),
            date: "2026-01-01 00:00 UTC".into(),
        }
    }

    #[test]
    fn markdown_and_csv() {
        let mut t = Table::new(&[("name", Align::Left), ("value", Align::Right)]);
        t.row(["a|b", "1"]);
        t.row(["c,\"d\"".to_string(), "2".to_string()]);
        assert_eq!(
            t.markdown(),
            "| name | value |\n|---|---:|\n| a\\|b | 1 |\n| c,\"d\" | 2 |\n"
        );
        assert_eq!(t.csv(), "name,value\na|b,1\n\"c,\"\"d\"\"\",2\n");
        let mut r = Report::new("T", header(), t);
        r.intro = "input: x".into();
        r.notes = "how to read it".into();
        let md = r.markdown();
        assert!(md.starts_with(
            "# T\n\nMachine: cpu, 2 cores, 1.0 GiB RAM  \nDate: 2026-01-01 00:00 UTC  \ninput: x\n\n| name"
        ));
        assert!(md.ends_with("| 2 |\n\nhow to read it\n"), "{md}");
        assert!(r.csv_text().starts_with(
            "# machine: cpu, 2 cores, 1.0 GiB RAM\n# date: 2026-01-01 00:00 UTC\nname,value\n"
        ));
    }

    #[test]
    #[should_panic(expected = "does not match the columns")]
    fn row_of_the_wrong_width_is_a_bug() {
        Table::new(&[("a", Align::Left)]).row(["1", "2"]);
    }

    #[test]
    fn svg_has_every_point_and_finite_axes() {
        let mut s = Scatter::new("MB/s", "ratio", "a <b> & c");
        assert!(!s.svg().contains("NaN"), "empty plot");
        s.points.push(Point {
            label: "B64".into(),
            x: 400.0,
            x_lo: 380.0,
            x_hi: 420.0,
            y: 1.4,
        });
        s.points.push(Point::new("B32", 300.0, 1.3));
        let svg = s.svg();
        assert!(svg.contains(">B64</text>") && svg.contains(">B32</text>"));
        assert!(svg.contains("a &lt;b&gt; &amp; c"));
        assert!(!svg.contains("NaN") && !svg.contains("inf"));
    }
}
