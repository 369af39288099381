//! Marching squares: the isolines of a scalar field sampled on a 2D grid, as polylines.
//!
//! The input is a row-major grid of `width × height` f32 values (`values[y · width + x]`), sample
//! `(x, y)` at the point `(x, y)`; the output points are in the same units (`[x, y]`, column and
//! row, fractional along the cell edges they lie on). Rules, each chosen so that the result is
//! well defined on the inputs the project must survive (DESIGN.md "Hard cases"):
//!
//! - **Classification**: a sample is *inside* when `value >= iso`. A value exactly equal to the
//!   isovalue is therefore inside (a symbolic perturbation), which decides every cell without ties.
//! - **Crossings** lie on cell edges whose two ends are classified differently, at the linear
//!   interpolation `t = (iso − a) / (b − a)` from the edge's lower-index end `a`, computed in f64
//!   from that one edge's values: the two cells that share an edge compute the same point bit for
//!   bit, and polylines are joined by edge (and vertex) identity, never by comparing positions.
//! - **Saddles** (the two diagonals classified differently) are resolved by the asymptotic
//!   decider (Nielson & Hamann 1991): the bilinear interpolant's saddle value
//!   [`saddle_value`] `(ad − bc) / (a + d − b − c)` is compared with the isovalue; when it is
//!   inside, the inside corners are joined through the cell centre and each outside corner is cut
//!   off by its own segment, otherwise each inside corner is cut off. The isolines are then the
//!   topologically correct level set of the piecewise bilinear interpolant.
//! - **Non-finite corners**: a cell with a NaN or ±Inf corner emits nothing (a linear crossing
//!   towards an infinite or undefined value has no meaningful position), so lines end at the
//!   border of such regions, as they end at the grid's border.
//! - **Values equal to the isovalue**: a crossing that lands exactly on a grid vertex is that
//!   vertex's point, shared by every edge meeting there, and a segment whose two ends are the same
//!   point is dropped: no zero-length segment is ever emitted (a plateau at the isovalue gives
//!   lines along its border only, a constant grid gives nothing).
//!
//! Segments are joined into maximal polylines through the points where exactly two segments
//! meet. A polyline that returns to where it started is *closed*: its first point is not
//! repeated and [`Polyline::closed`] marks the segment from the last point back to the first.
//! Where more than two segments meet (two lines touching at a vertex of value exactly `iso`), the
//! polylines end there. The orientation of a polyline is unspecified; the order of the polylines
//! is deterministic (by the first cell of each).

/// One isoline: points in grid units (`[x, y]`: column, row).
#[derive(Clone, Debug, PartialEq)]
pub struct Polyline {
    /// The points in order; at least two, every consecutive pair distinct.
    pub points: Vec<[f32; 2]>,
    /// Whether the last point connects back to the first (the first point is not repeated).
    pub closed: bool,
}

impl Polyline {
    /// The number of segments: points − 1, or points for a closed polyline.
    pub fn segments(&self) -> usize {
        if self.closed {
            self.points.len()
        } else {
            self.points.len().saturating_sub(1)
        }
    }

    /// The total length in grid units (the closing segment included).
    pub fn length(&self) -> f64 {
        let d = |a: [f32; 2], b: [f32; 2]| {
            let (dx, dy) = (f64::from(b[0] - a[0]), f64::from(b[1] - a[1]));
            dx.hypot(dy)
        };
        let open: f64 = self.points.windows(2).map(|w| d(w[0], w[1])).sum();
        match (self.closed, self.points.first(), self.points.last()) {
            (true, Some(&f), Some(&l)) => open + d(l, f),
            _ => open,
        }
    }
}

/// What is wrong with an isoline request.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum IsolineError {
    /// The value slice does not hold `width × height` values.
    #[error(
        "isolines: the grid is {width}×{height} but {len} values were given; pass exactly width·height row-major values"
    )]
    Shape {
        /// Width given.
        width: usize,
        /// Height given.
        height: usize,
        /// Values given.
        len: usize,
    },
    /// The isovalue is NaN or infinite.
    #[error("isolines: the isovalue {0} is not a finite number")]
    Iso(f32),
}

/// The saddle value of the bilinear interpolant of a cell with corners `a` at (0, 0), `b` at
/// (1, 0), `c` at (0, 1) and `d` at (1, 1): `(ad − bc) / (a + d − b − c)`, the interpolant's value
/// where its gradient vanishes (Nielson & Hamann 1991). Infinite or NaN when the denominator is 0,
/// which never happens in a saddle cell (there `a, d` and `b, c` lie on different sides of the
/// isovalue, so `a + d − b − c ≠ 0`).
pub fn saddle_value(a: f64, b: f64, c: f64, d: f64) -> f64 {
    (a * d - b * c) / (a + d - b - c)
}

/// The isolines of `values` (row-major, `width × height`) at `iso`; see the module documentation
/// for the rules. A grid with fewer than two samples along an axis has no cells and no isolines.
pub fn isolines(
    values: &[f32],
    width: usize,
    height: usize,
    iso: f32,
) -> Result<Vec<Polyline>, IsolineError> {
    if width.checked_mul(height) != Some(values.len()) {
        return Err(IsolineError::Shape {
            width,
            height,
            len: values.len(),
        });
    }
    if !iso.is_finite() {
        return Err(IsolineError::Iso(iso));
    }
    let segs = segments(values, width, height, iso);
    Ok(join(&segs))
}

/// One end of a segment: its node (a vertex or an edge of the grid) and its position.
#[derive(Clone, Copy, Debug)]
struct End {
    key: u64,
    pos: [f32; 2],
}

/// The crossing on the edge from sample `(x, y)` to its neighbour along `axis` (0: x + 1, 1:
/// y + 1), whose two ends are classified differently. The key is the edge's, or the vertex's
/// where the point lands exactly on one: node keys are `3·(y·width + x)` for vertex `(x, y)`, plus 1
/// for the edge along x from it, plus 2 for the edge along y.
fn crossing(values: &[f32], width: usize, x: usize, y: usize, axis: usize, iso: f32) -> End {
    let i0 = y * width + x;
    let i1 = if axis == 0 { i0 + 1 } else { i0 + width };
    let (a, b) = (f64::from(values[i0]), f64::from(values[i1]));
    // The ends differ in class, so b ≠ a and t is in [0, 1] up to rounding.
    let t = ((f64::from(iso) - a) / (b - a)).clamp(0.0, 1.0);
    let (fx, fy) = (x as f64, y as f64);
    let pos = if axis == 0 {
        [(fx + t) as f32, fy as f32]
    } else {
        [fx as f32, (fy + t) as f32]
    };
    let vertex = |i: usize| End {
        key: 3 * i as u64,
        pos: [(i % width) as f32, (i / width) as f32],
    };
    // A point that is (or rounds to) a vertex is that vertex, whichever edge found it.
    let along = pos[axis];
    let start = [x as f32, y as f32][axis];
    if along == start {
        vertex(i0)
    } else if along == start + 1.0 {
        vertex(i1)
    } else {
        End {
            key: 3 * i0 as u64 + 1 + axis as u64,
            pos,
        }
    }
}

/// Every non-degenerate segment, cell by cell (rows from y = 0, x fastest).
fn segments(values: &[f32], width: usize, height: usize, iso: f32) -> Vec<[End; 2]> {
    let mut out = Vec::new();
    if width < 2 || height < 2 {
        return out;
    }
    let iso64 = f64::from(iso);
    for y in 0..height - 1 {
        for x in 0..width - 1 {
            let i = y * width + x;
            // Corners counter-clockwise: 0 = (x, y), 1 = (x+1, y), 2 = (x+1, y+1), 3 = (x, y+1);
            // edge k runs from corner k to corner k + 1.
            let v = [
                values[i],
                values[i + 1],
                values[i + width + 1],
                values[i + width],
            ];
            if v.iter().any(|c| !c.is_finite()) {
                continue;
            }
            let inside = v.map(|c| c >= iso);
            let case = inside
                .iter()
                .enumerate()
                .fold(0u8, |m, (k, &b)| m | (u8::from(b) << k));
            if case == 0 || case == 15 {
                continue;
            }
            let edge = |k: usize| match k {
                0 => crossing(values, width, x, y, 0, iso),
                1 => crossing(values, width, x + 1, y, 1, iso),
                2 => crossing(values, width, x, y + 1, 0, iso),
                _ => crossing(values, width, x, y, 1, iso),
            };
            let mut push = |a: End, b: End| {
                if a.key != b.key {
                    out.push([a, b]);
                }
            };
            if case == 0b0101 || case == 0b1010 {
                // A saddle: which corners the centre joins decides the pairing.
                let [a, b, d, c] = v.map(f64::from);
                let centre_inside = saddle_value(a, b, c, d) >= iso64;
                // Cut off each corner of the class the centre is not in: corner k is cut off by
                // the segment between edges k − 1 and k.
                for (k, &corner_inside) in inside.iter().enumerate() {
                    if corner_inside != centre_inside {
                        push(edge((k + 3) % 4), edge(k));
                    }
                }
            } else {
                let mut crossed = (0..4).filter(|&k| inside[k] != inside[(k + 1) % 4]);
                let (e0, e1) = (crossed.next(), crossed.next());
                if let (Some(e0), Some(e1)) = (e0, e1) {
                    push(edge(e0), edge(e1));
                }
            }
        }
    }
    out
}

/// Joins segments into maximal polylines through the nodes where exactly two segments meet.
fn join(segs: &[[End; 2]]) -> Vec<Polyline> {
    let n = segs.len();
    // Segment ends sorted by node: each node's incident ends form one run.
    let mut ends: Vec<(u64, usize)> = (0..2 * n).map(|e| (segs[e / 2][e % 2].key, e)).collect();
    ends.sort_unstable();
    // run[e] = (start, len) of the run of end e's node in `ends`.
    let mut run = vec![(0usize, 0usize); 2 * n];
    let mut s = 0;
    while s < ends.len() {
        let mut t = s;
        while t < ends.len() && ends[t].0 == ends[s].0 {
            t += 1;
        }
        for &(_, e) in &ends[s..t] {
            run[e] = (s, t - s);
        }
        s = t;
    }
    let degree = |e: usize| run[e].1;
    let mut used = vec![false; n];
    let mut out = Vec::new();
    // Walks from end `e0` of its segment until a node that is not of degree 2 or a used segment.
    let walk = |e0: usize, used: &mut Vec<bool>| -> Polyline {
        let start_key = segs[e0 / 2][e0 % 2].key;
        let mut points = vec![segs[e0 / 2][e0 % 2].pos];
        let mut e = e0;
        let end_key = loop {
            let seg = e / 2;
            used[seg] = true;
            let other = e ^ 1;
            let here = segs[seg][other % 2];
            points.push(here.pos);
            if degree(other) != 2 {
                break here.key;
            }
            let (start, _) = run[other];
            let pair = &ends[start..start + 2];
            let next = if pair[0].1 == other {
                pair[1].1
            } else {
                pair[0].1
            };
            if used[next / 2] {
                break here.key;
            }
            e = next;
        };
        let closed = end_key == start_key && points.len() > 3;
        if closed {
            points.pop();
        }
        Polyline { points, closed }
    };
    // Open polylines first: from every end at a node that is not of degree 2 (the grid border,
    // the border of non-finite cells, a vertex where two lines touch).
    for e in 0..2 * n {
        if !used[e / 2] && degree(e) != 2 {
            out.push(walk(e, &mut used));
        }
    }
    // What remains are loops through degree-2 nodes only.
    for seg in 0..n {
        if !used[seg] {
            out.push(walk(2 * seg, &mut used));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(w: usize, h: usize, f: impl Fn(f64, f64) -> f64) -> Vec<f32> {
        (0..w * h)
            .map(|i| f((i % w) as f64, (i / w) as f64) as f32)
            .collect()
    }

    /// The value at an edge point, linearly interpolated along the edge the point lies on, and
    /// whether that edge's ends straddle the isovalue (one ≥ iso, the other < iso). A vertex lies
    /// on its four edges: one of them must straddle.
    fn on_straddling_edge(values: &[f32], w: usize, h: usize, iso: f32, p: [f32; 2]) -> bool {
        let at = |x: usize, y: usize| values[y * w + x];
        let straddles =
            |a: f32, b: f32| a.is_finite() && b.is_finite() && ((a >= iso) != (b >= iso));
        let (x, y) = (p[0], p[1]);
        let (xi, yi) = (x.floor() as usize, y.floor() as usize);
        let x_int = x.fract() == 0.0;
        let y_int = y.fract() == 0.0;
        match (x_int, y_int) {
            (true, true) => {
                let (i, j) = (x as usize, y as usize);
                let v = at(i, j);
                // A crossing lands on a vertex only when the vertex's value is the isovalue (up to
                // rounding of t), and then one of its edges straddles.
                let mut nb = Vec::new();
                if i > 0 {
                    nb.push(at(i - 1, j));
                }
                if i + 1 < w {
                    nb.push(at(i + 1, j));
                }
                if j > 0 {
                    nb.push(at(i, j - 1));
                }
                if j + 1 < h {
                    nb.push(at(i, j + 1));
                }
                nb.iter().any(|&n| straddles(v, n))
            }
            (false, true) => {
                let (a, b) = (at(xi, yi), at(xi + 1, yi));
                let t = x - xi as f32;
                straddles(a, b)
                    && ((a + (b - a) * t) - iso).abs() <= 1e-3 * (1.0 + iso.abs() + (b - a).abs())
            }
            (true, false) => {
                let (a, b) = (at(xi, yi), at(xi, yi + 1));
                let t = y - yi as f32;
                straddles(a, b)
                    && ((a + (b - a) * t) - iso).abs() <= 1e-3 * (1.0 + iso.abs() + (b - a).abs())
            }
            (false, false) => false,
        }
    }

    fn assert_well_formed(lines: &[Polyline]) {
        for l in lines {
            assert!(l.points.len() >= 2, "{l:?}");
            if l.closed {
                assert!(l.points.len() >= 3, "{l:?}");
                assert_ne!(
                    l.points.first(),
                    l.points.last(),
                    "closed loops do not repeat"
                );
            }
            for w in l.points.windows(2) {
                assert_ne!(w[0], w[1], "zero-length segment in {l:?}");
            }
        }
    }

    #[test]
    fn circle_gives_one_closed_loop_on_the_circle() {
        let (w, h, r) = (64, 64, 20.0);
        let (cx, cy) = (31.3, 30.7);
        let v = grid(w, h, |x, y| (x - cx).hypot(y - cy) - r);
        let lines = isolines(&v, w, h, 0.0).unwrap();
        assert_eq!(lines.len(), 1, "{lines:?}");
        let l = &lines[0];
        assert!(l.closed);
        assert_well_formed(&lines);
        // Linear interpolation of the distance along an edge: the crossing is off the circle by
        // at most about h²/(8r) for cell size h = 1 (the sagitta of a unit chord); 0.01 covers it.
        for p in &l.points {
            let d = (f64::from(p[0]) - cx).hypot(f64::from(p[1]) - cy) - r;
            assert!(d.abs() < 0.01, "{p:?} is {d} off the circle");
        }
        // An inscribed polygon with ~1-unit edges: perimeter a fraction of a percent short.
        let per = l.length();
        let want = 2.0 * std::f64::consts::PI * r;
        assert!(
            (per - want).abs() / want < 2e-3,
            "perimeter {per} vs {want}"
        );
        assert_eq!(l.segments(), l.points.len());
    }

    /// Two nested rings and a line through the whole grid: loops close, the open line ends at the
    /// border.
    #[test]
    fn open_lines_end_at_the_border_and_loops_close() {
        let (w, h) = (40, 30);
        let v = grid(w, h, |x, _| x - 10.3);
        let lines = isolines(&v, w, h, 0.0).unwrap();
        assert_eq!(lines.len(), 1);
        assert!(!lines[0].closed);
        assert_eq!(lines[0].points.len(), h);
        assert!(lines[0].points.iter().all(|p| (p[0] - 10.3).abs() < 1e-5));
        let v = grid(w, h, |x, y| {
            let r = (x - 20.0).hypot(y - 15.0);
            (r - 5.5).abs() - 2.0 // inside where r < 3.5 or r > 7.5
        });
        let lines = isolines(&v, w, h, 0.0).unwrap();
        assert_eq!(lines.len(), 2);
        assert!(lines.iter().all(|l| l.closed));
        assert_well_formed(&lines);
    }

    /// One saddle cell, both ways for both diagonals: corners (0,0) = a, (1,0) = b, (0,1) = c,
    /// (1,1) = d, saddle value 0.5.
    #[test]
    fn saddles_follow_the_asymptotic_decider() {
        // Which corners each polyline cuts off, as the set of edges its two points lie on:
        // "b" bottom (y = 0), "r" right (x = 1), "t" top (y = 1), "l" left (x = 0).
        let sides = |l: &Polyline| {
            let mut s: Vec<&str> = l
                .points
                .iter()
                .map(|p| match (p[0], p[1]) {
                    (_, 0.0) => "b",
                    (1.0, _) => "r",
                    (_, 1.0) => "t",
                    _ => "l",
                })
                .collect();
            s.sort();
            s.concat()
        };
        let run = |a: f32, b: f32, c: f32, d: f32, iso: f32| {
            let lines = isolines(&[a, b, c, d], 2, 2, iso).unwrap();
            assert_eq!(lines.len(), 2, "{lines:?}");
            assert_well_formed(&lines);
            let mut s: Vec<String> = lines.iter().map(sides).collect();
            s.sort();
            s
        };
        assert_eq!(saddle_value(1.0, 0.0, 0.0, 1.0), 0.5);
        // a = d = 1 inside at iso 0.4; the saddle (0.5) is inside: a and d are joined, the
        // outside corners b = (1,0) and c = (0,1) are cut off.
        assert_eq!(run(1.0, 0.0, 0.0, 1.0, 0.4), ["br", "lt"]);
        // iso 0.6: the saddle is outside: a = (0,0) and d = (1,1) are cut off.
        assert_eq!(run(1.0, 0.0, 0.0, 1.0, 0.6), ["bl", "rt"]);
        // The other diagonal inside.
        assert_eq!(run(0.0, 1.0, 1.0, 0.0, 0.4), ["bl", "rt"]);
        assert_eq!(run(0.0, 1.0, 1.0, 0.0, 0.6), ["br", "lt"]);
        // Exactly at the saddle value: the centre counts as inside (value ≥ iso).
        assert_eq!(run(1.0, 0.0, 0.0, 1.0, 0.5), ["br", "lt"]);
        // An asymmetric one: a = 4, d = 1, b = c = 0: saddle 4/5 = 0.8.
        assert_eq!(run(4.0, 0.0, 0.0, 1.0, 0.7), ["br", "lt"]);
        assert_eq!(run(4.0, 0.0, 0.0, 1.0, 0.9), ["bl", "rt"]);
    }

    #[test]
    fn constant_grid_and_plateau_at_the_isovalue() {
        let v = vec![3.0f32; 100];
        for iso in [2.0, 3.0, 4.0] {
            assert!(isolines(&v, 10, 10, iso).unwrap().is_empty(), "iso {iso}");
        }
        // A plateau at exactly the isovalue on lower ground: its border, no degenerate segment.
        let (w, h) = (12, 10);
        let v = grid(w, h, |x, y| {
            if (3.0..=7.0).contains(&x) && (2.0..=6.0).contains(&y) {
                5.0
            } else {
                1.0
            }
        });
        let lines = isolines(&v, w, h, 5.0).unwrap();
        assert_well_formed(&lines);
        assert_eq!(lines.len(), 1, "{lines:?}");
        assert!(lines[0].closed);
        // The plateau's border runs along grid lines: its perimeter is 2·(4 + 4).
        assert!((lines[0].length() - 16.0).abs() < 1e-9, "{lines:?}");
        // A single vertex at the isovalue: the contour is one point, so nothing is drawn.
        let mut v = vec![0.0f32; 25];
        v[12] = 1.0;
        assert!(isolines(&v, 5, 5, 1.0).unwrap().is_empty());
        // The two diagonals, through vertices of value exactly iso, crossing at (3, 3): four
        // open polylines from the centre to the corners, no zero-length segment.
        let v = grid(7, 7, |x, y| (x - 3.0).abs() - (y - 3.0).abs());
        let lines = isolines(&v, 7, 7, 0.0).unwrap();
        assert_well_formed(&lines);
        assert_eq!(lines.len(), 4, "{lines:?}");
        for l in &lines {
            assert!(!l.closed);
            assert_eq!(l.points.len(), 4, "{l:?}");
            assert!(
                l.points
                    .iter()
                    .all(|p| (p[0] - 3.0).abs() == (p[1] - 3.0).abs())
            );
            let ends = [l.points[0], l.points[3]];
            assert!(ends.contains(&[3.0, 3.0]), "{l:?}");
        }
    }

    #[test]
    fn non_finite_cells_emit_nothing_and_bad_input_is_refused() {
        let (w, h) = (20, 20);
        let mut v = grid(w, h, |x, y| (x - 9.5).hypot(y - 9.5) - 6.0);
        v[9 * w + 15] = f32::NAN; // on the circle's row
        v[3 * w + 3] = f32::INFINITY;
        let lines = isolines(&v, w, h, 0.0).unwrap();
        assert_well_formed(&lines);
        // The loop is cut open where it met the NaN's four cells.
        assert_eq!(lines.len(), 1);
        assert!(!lines[0].closed);
        for l in &lines {
            for p in &l.points {
                assert!(on_straddling_edge(&v, w, h, 0.0, *p), "{p:?}");
            }
        }
        assert!(isolines(&[f32::NAN; 4], 2, 2, 0.0).unwrap().is_empty());
        assert_eq!(
            isolines(&[0.0; 5], 2, 2, 0.0),
            Err(IsolineError::Shape {
                width: 2,
                height: 2,
                len: 5
            })
        );
        assert!(matches!(
            isolines(&[0.0; 4], 2, 2, f32::NAN),
            Err(IsolineError::Iso(_))
        ));
        assert!(isolines(&[], 0, 7, 0.0).unwrap().is_empty());
        assert!(isolines(&[1.0, 2.0, 3.0], 3, 1, 2.0).unwrap().is_empty());
    }

    mod property {
        use super::*;
        use proptest::prelude::*;

        /// Values from a small set (so that many equal the isovalue and each other), wide floats,
        /// and a few NaNs.
        fn value() -> impl Strategy<Value = f32> {
            prop_oneof![
                6 => (0i32..5).prop_map(|v| v as f32),
                3 => -10.0f32..10.0,
                1 => Just(f32::NAN),
            ]
        }

        proptest! {
            #![proptest_config(ProptestConfig { cases: 400, failure_persistence: None, rng_seed: proptest::test_runner::RngSeed::Fixed(11), ..ProptestConfig::default() })]

            /// Every vertex lies on a cell edge whose ends straddle the isovalue, at the linear
            /// interpolation of the isovalue; no segment has zero length; each grid edge is used
            /// by at most its two cells; loops do not repeat their first point.
            #[test]
            fn vertices_lie_on_straddling_edges(
                (w, h, v) in (1usize..12, 1usize..12).prop_flat_map(|(w, h)| {
                    (Just(w), Just(h), proptest::collection::vec(value(), w * h))
                }),
                iso in prop_oneof![(0i32..5).prop_map(|v| v as f32), -10.0f32..10.0],
            ) {
                let lines = isolines(&v, w, h, iso).unwrap();
                assert_well_formed(&lines);
                let mut count = std::collections::HashMap::new();
                for l in &lines {
                    for p in &l.points {
                        prop_assert!(on_straddling_edge(&v, w, h, iso, *p), "{p:?} of {l:?} in {v:?} at {iso}");
                        *count.entry((p[0].to_bits(), p[1].to_bits())).or_insert(0) += 1;
                    }
                }
                // An edge point is met by at most two cells, so it appears at most twice over
                // all polylines (as an end of two open ones or once inside one); only vertices
                // where lines touch can appear more often.
                for ((x, y), n) in count {
                    let (x, y) = (f32::from_bits(x), f32::from_bits(y));
                    if x.fract() != 0.0 || y.fract() != 0.0 {
                        prop_assert!(n <= 2, "({x},{y}) used {n} times");
                    }
                }
            }

            /// Between two isovalues the lines are the same whatever the rows' order: flipping the
            /// grid upside down flips the lines (the rules have no hidden direction).
            #[test]
            fn flipping_the_grid_flips_the_lines(
                (w, h, v) in (2usize..9, 2usize..9).prop_flat_map(|(w, h)| {
                    (Just(w), Just(h), proptest::collection::vec(value(), w * h))
                }),
                iso in (0i32..5).prop_map(|v| v as f32 + 0.5),
            ) {
                let flipped: Vec<f32> = (0..w * h).map(|i| v[(h - 1 - i / w) * w + i % w]).collect();
                let pts = |lines: Vec<Polyline>, flip: bool| {
                    let mut s: Vec<(u32, u32)> = lines
                        .iter()
                        .flat_map(|l| l.points.iter())
                        .map(|p| {
                            let y = if flip { (h - 1) as f32 - p[1] } else { p[1] };
                            ((p[0] * 1024.0).round() as u32, (y * 1024.0).round() as u32)
                        })
                        .collect();
                    s.sort();
                    s
                };
                let a = pts(isolines(&v, w, h, iso).unwrap(), false);
                let b = pts(isolines(&flipped, w, h, iso).unwrap(), true);
                prop_assert_eq!(a, b);
            }
        }
    }
}
