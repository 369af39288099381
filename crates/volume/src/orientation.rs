//! Where a volume's voxel axes point in the patient: the anatomical orientation.
//!
//! An [`Orientation`] names, for each voxel axis `i`, `j`, `k` (x, y, z), the anatomical direction
//! its index **increases towards**: `LPI` says that +x runs to the patient's left, +y to the
//! posterior and +z to the inferior (slice 0 at the head, as the Visible Human is numbered). This
//! is the convention of NRRD's `space` names (`left-posterior-superior`), of nibabel's axis codes
//! and of DICOM's patient axes (LPS); ITK's "RAI"-style codes name the *opposite* ends.
//!
//! brickvol grids stay axis-aligned: the orientation does not move a voxel, it tells the renderers
//! where the head is. An oblique qform/sform is reduced to the nearest axis codes (as nibabel's
//! `io_orientation` does), so a scan tilted by a few degrees keeps its labels.

use std::fmt;

use serde::{Deserialize, Serialize};

/// An anatomical direction: the end of a patient axis.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Direction {
    /// The patient's right.
    Right,
    /// The patient's left.
    Left,
    /// The front.
    Anterior,
    /// The back.
    Posterior,
    /// Towards the head.
    Superior,
    /// Towards the feet.
    Inferior,
}

impl Direction {
    /// Every direction, in the order of DICOM's LPS axes and their opposites.
    pub const ALL: [Direction; 6] = [
        Direction::Left,
        Direction::Posterior,
        Direction::Superior,
        Direction::Right,
        Direction::Anterior,
        Direction::Inferior,
    ];

    /// The one-letter code: R, L, A, P, S or I.
    pub fn letter(self) -> char {
        match self {
            Direction::Right => 'R',
            Direction::Left => 'L',
            Direction::Anterior => 'A',
            Direction::Posterior => 'P',
            Direction::Superior => 'S',
            Direction::Inferior => 'I',
        }
    }

    /// The direction of a letter (either case).
    pub fn from_letter(c: char) -> Option<Direction> {
        Some(match c.to_ascii_uppercase() {
            'R' => Direction::Right,
            'L' => Direction::Left,
            'A' => Direction::Anterior,
            'P' => Direction::Posterior,
            'S' => Direction::Superior,
            'I' => Direction::Inferior,
            _ => return None,
        })
    }

    /// The patient axis (0 = left–right, 1 = anterior–posterior, 2 = inferior–superior) and the
    /// sign of this direction along DICOM's LPS axes (+1 for L, P, S).
    pub fn lps_axis(self) -> (usize, f64) {
        match self {
            Direction::Left => (0, 1.0),
            Direction::Right => (0, -1.0),
            Direction::Posterior => (1, 1.0),
            Direction::Anterior => (1, -1.0),
            Direction::Superior => (2, 1.0),
            Direction::Inferior => (2, -1.0),
        }
    }

    /// The direction at the other end of the same patient axis.
    pub fn opposite(self) -> Direction {
        match self {
            Direction::Right => Direction::Left,
            Direction::Left => Direction::Right,
            Direction::Anterior => Direction::Posterior,
            Direction::Posterior => Direction::Anterior,
            Direction::Superior => Direction::Inferior,
            Direction::Inferior => Direction::Superior,
        }
    }

    fn of_lps(axis: usize, sign: f64) -> Direction {
        let positive = [Direction::Left, Direction::Posterior, Direction::Superior][axis];
        if sign >= 0.0 {
            positive
        } else {
            positive.opposite()
        }
    }
}

/// The anatomical directions of the voxel axes x, y, z (see the module documentation).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Orientation([Direction; 3]);

impl Orientation {
    /// DICOM's patient axes: +x left, +y posterior, +z superior (what brickvol assumes for a
    /// volume whose orientation is unknown).
    pub const LPS: Orientation =
        Orientation([Direction::Left, Direction::Posterior, Direction::Superior]);
    /// NIfTI's world axes: +x right, +y anterior, +z superior.
    pub const RAS: Orientation =
        Orientation([Direction::Right, Direction::Anterior, Direction::Superior]);

    /// The orientation whose axes point towards `dirs`, if they name three different patient axes.
    pub fn new(dirs: [Direction; 3]) -> Option<Orientation> {
        let axes = dirs.map(|d| d.lps_axis().0);
        (axes[0] != axes[1] && axes[1] != axes[2] && axes[0] != axes[2])
            .then_some(Orientation(dirs))
    }

    /// Parses a three-letter code such as `LPS`, `RAS` or `LPI` (either case).
    pub fn parse(code: &str) -> Result<Orientation, String> {
        let bad = || {
            format!(
                "orientation '{code}': give three letters, one from each pair R/L, A/P and S/I, \
                 naming where +x, +y and +z point (e.g. LPS for DICOM, RAS for NIfTI, LPI for \
                 slices numbered from the head)"
            )
        };
        let letters: Vec<char> = code.trim().chars().collect();
        if letters.len() != 3 {
            return Err(bad());
        }
        let mut dirs = [Direction::Left; 3];
        for (d, &c) in dirs.iter_mut().zip(&letters) {
            *d = Direction::from_letter(c).ok_or_else(bad)?;
        }
        Orientation::new(dirs).ok_or_else(bad)
    }

    /// The directions of +x, +y and +z.
    pub fn directions(&self) -> [Direction; 3] {
        self.0
    }

    /// The three-letter code, e.g. `LPI`.
    pub fn code(&self) -> String {
        self.0.iter().map(|d| d.letter()).collect()
    }

    /// The voxel-axis vector (x, y, z components, unit length) pointing towards `dir`.
    pub fn toward(&self, dir: Direction) -> [f64; 3] {
        let (axis, sign) = dir.lps_axis();
        let mut v = [0.0; 3];
        for (a, d) in self.0.iter().enumerate() {
            let (da, ds) = d.lps_axis();
            if da == axis {
                v[a] = ds * sign;
            }
        }
        v
    }

    /// Whether the voxel axes, taken as the patient's physical axes, are right-handed (as LPS and
    /// RAS are). A left-handed grid (e.g. LPI) shows the patient's mirror image unless a view
    /// mirrors it back, which the renderers do.
    pub fn right_handed(&self) -> bool {
        let [x, y, z] =
            [Direction::Left, Direction::Posterior, Direction::Superior].map(|d| self.toward(d));
        // det[toward(L), toward(P), toward(S)]: +1 when the grid's axes are a rotation of LPS.
        let det = x[0] * (y[1] * z[2] - y[2] * z[1]) - x[1] * (y[0] * z[2] - y[2] * z[0])
            + x[2] * (y[0] * z[1] - y[1] * z[0]);
        det > 0.0
    }

    /// The direction a vector of voxel-axis components points to most, and the share of its length
    /// along it (1 for an axis-aligned vector); `None` for the zero vector.
    pub fn nearest(&self, v: [f64; 3]) -> Option<(Direction, f64)> {
        let len = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        if !(len > 0.0 && len.is_finite()) {
            return None;
        }
        let a = (0..3).max_by(|&a, &b| v[a].abs().total_cmp(&v[b].abs()))?;
        let d = if v[a] >= 0.0 {
            self.0[a]
        } else {
            self.0[a].opposite()
        };
        Some((d, v[a].abs() / len))
    }

    /// The orientation nearest to a direction matrix: `columns[a]` is the world vector of voxel
    /// axis `a` (any length), in a patient space whose axes are `space` (RAS for NIfTI, or a NRRD
    /// `space`). Each voxel axis takes the patient axis it is most aligned with, the largest
    /// component first (nibabel's `io_orientation`); `None` when a column is zero or not finite.
    pub fn from_directions(columns: [[f64; 3]; 3], space: Orientation) -> Option<Orientation> {
        // Each column in LPS components.
        let mut m = [[0.0f64; 3]; 3];
        for (a, col) in columns.iter().enumerate() {
            let len = col.iter().map(|c| c * c).sum::<f64>().sqrt();
            if !(len > 0.0 && len.is_finite()) {
                return None;
            }
            for (s, &c) in col.iter().enumerate() {
                let (axis, sign) = space.0[s].lps_axis();
                m[a][axis] += sign * c / len;
            }
        }
        let mut dirs: [Option<Direction>; 3] = [None; 3];
        let mut used = [false; 3];
        for _ in 0..3 {
            let mut best: Option<(usize, usize, f64)> = None;
            for (a, row) in m.iter().enumerate() {
                if dirs[a].is_some() {
                    continue;
                }
                for (p, &c) in row.iter().enumerate() {
                    if !used[p] && best.is_none_or(|(_, _, b)| c.abs() > b.abs()) {
                        best = Some((a, p, c));
                    }
                }
            }
            let (a, p, c) = best?;
            dirs[a] = Some(Direction::of_lps(p, c));
            used[p] = true;
        }
        Orientation::new([dirs[0]?, dirs[1]?, dirs[2]?])
    }
}

impl fmt::Display for Orientation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.code())
    }
}

impl Serialize for Orientation {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.code())
    }
}

impl<'de> Deserialize<'de> for Orientation {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Orientation, D::Error> {
        let code = String::deserialize(d)?;
        Orientation::parse(&code).map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_parse_round_trip_and_reject_repeats() {
        for code in ["LPS", "RAS", "LPI", "ASL", "irp"] {
            let o = Orientation::parse(code).unwrap();
            assert_eq!(o.code(), code.to_ascii_uppercase());
        }
        for bad in ["LRS", "LP", "LPSX", "XPS", "SSI", ""] {
            assert!(Orientation::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn handedness_and_directions() {
        assert!(Orientation::LPS.right_handed());
        assert!(Orientation::RAS.right_handed());
        let lpi = Orientation::parse("LPI").unwrap();
        assert!(!lpi.right_handed());
        assert_eq!(lpi.toward(Direction::Superior), [0.0, 0.0, -1.0]);
        assert_eq!(lpi.toward(Direction::Right), [-1.0, 0.0, 0.0]);
        let asl = Orientation::parse("ASL").unwrap();
        // +x anterior, +y superior, +z left: towards the patient's left is +z.
        assert_eq!(asl.toward(Direction::Left), [0.0, 0.0, 1.0]);
        assert_eq!(
            asl.nearest([0.1, -0.9, 0.2]).map(|(d, _)| d),
            Some(Direction::Inferior)
        );
    }

    #[test]
    fn direction_matrices_give_the_nearest_codes() {
        // NIfTI's RAS space with an identity matrix is RAS; negated x and y columns are LPS.
        let id = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        assert_eq!(
            Orientation::from_directions(id, Orientation::RAS),
            Some(Orientation::RAS)
        );
        let lps = [[-2.0, 0.0, 0.0], [0.0, -2.0, 0.0], [0.0, 0.0, 3.0]];
        assert_eq!(
            Orientation::from_directions(lps, Orientation::RAS),
            Some(Orientation::LPS)
        );
        // A sagittal acquisition tilted by 10°: x runs anterior, y inferior-ish, z left.
        let (c, s) = (10f64.to_radians().cos(), 10f64.to_radians().sin());
        let sag = [[0.0, c, s], [0.0, s, -c], [-1.0, 0.0, 0.0]];
        assert_eq!(
            Orientation::from_directions(sag, Orientation::RAS).map(|o| o.code()),
            Some("AIL".into())
        );
        assert_eq!(
            Orientation::from_directions(
                [[0.0; 3], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                Orientation::LPS
            ),
            None
        );
    }
}
