//! Scalar types: the four a store keeps ([`ScalarType`]), the wider set files may hold ([`SourceType`]),
//! and the one conversion path between them ([`Decoder`]).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Result, VolumeError};

/// The voxel types a store holds natively. Files with other types are converted on read (see
/// [`SourceType::stored`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ScalarType {
    U8,
    U16,
    I16,
    F32,
}

impl ScalarType {
    pub const ALL: [ScalarType; 4] = [
        ScalarType::U8,
        ScalarType::U16,
        ScalarType::I16,
        ScalarType::F32,
    ];

    pub fn size(self) -> usize {
        match self {
            ScalarType::U8 => 1,
            ScalarType::U16 | ScalarType::I16 => 2,
            ScalarType::F32 => 4,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            ScalarType::U8 => "u8",
            ScalarType::U16 => "u16",
            ScalarType::I16 => "i16",
            ScalarType::F32 => "f32",
        }
    }

    pub fn parse(text: &str) -> Result<ScalarType> {
        match SourceType::parse(text)? {
            SourceType::U8 => Ok(ScalarType::U8),
            SourceType::U16 => Ok(ScalarType::U16),
            SourceType::I16 => Ok(ScalarType::I16),
            SourceType::F32 => Ok(ScalarType::F32),
            other => Err(VolumeError::Invalid(format!(
                "type '{text}' is read by converting to {}; stores hold u8, u16, i16 or f32",
                other.stored().name()
            ))),
        }
    }

    /// The type as it appears in files ([`SourceType`]).
    pub fn source(self) -> SourceType {
        match self {
            ScalarType::U8 => SourceType::U8,
            ScalarType::U16 => SourceType::U16,
            ScalarType::I16 => SourceType::I16,
            ScalarType::F32 => SourceType::F32,
        }
    }
}

impl std::fmt::Display for ScalarType {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Voxel types files may hold. Each maps to a stored [`ScalarType`]; the conversion is lossless for
/// u8, i8, u16, i16 and f32 and may round for u32, i32, u64, i64 and f64 (readers count and report
/// the values that changed).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SourceType {
    U8,
    I8,
    U16,
    I16,
    U32,
    I32,
    U64,
    I64,
    F32,
    F64,
}

impl SourceType {
    pub fn size(self) -> usize {
        match self {
            SourceType::U8 | SourceType::I8 => 1,
            SourceType::U16 | SourceType::I16 => 2,
            SourceType::U32 | SourceType::I32 | SourceType::F32 => 4,
            SourceType::U64 | SourceType::I64 | SourceType::F64 => 8,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            SourceType::U8 => "u8",
            SourceType::I8 => "i8",
            SourceType::U16 => "u16",
            SourceType::I16 => "i16",
            SourceType::U32 => "u32",
            SourceType::I32 => "i32",
            SourceType::U64 => "u64",
            SourceType::I64 => "i64",
            SourceType::F32 => "f32",
            SourceType::F64 => "f64",
        }
    }

    /// Parses our short names (`u16`) and the common long ones (`uint16`, `unsigned short`, `float`).
    pub fn parse(text: &str) -> Result<SourceType> {
        let t = text.trim().to_ascii_lowercase();
        Ok(match t.as_str() {
            "u8" | "uint8" | "uchar" | "unsigned char" | "uint8_t" => SourceType::U8,
            "i8" | "int8" | "char" | "signed char" | "int8_t" => SourceType::I8,
            "u16" | "uint16" | "ushort" | "unsigned short" | "uint16_t" => SourceType::U16,
            "i16" | "int16" | "short" | "signed short" | "int16_t" => SourceType::I16,
            "u32" | "uint32" | "uint" | "unsigned int" | "uint32_t" => SourceType::U32,
            "i32" | "int32" | "int" | "signed int" | "int32_t" => SourceType::I32,
            "u64" | "uint64" | "unsigned long long" | "uint64_t" => SourceType::U64,
            "i64" | "int64" | "long long" | "int64_t" => SourceType::I64,
            "f32" | "float" | "float32" => SourceType::F32,
            "f64" | "double" | "float64" => SourceType::F64,
            _ => {
                return Err(VolumeError::Invalid(format!(
                    "unknown scalar type '{text}'; use one of u8, i8, u16, i16, u32, i32, u64, i64, f32, f64"
                )));
            }
        })
    }

    /// The stored type this source type is read into.
    pub fn stored(self) -> ScalarType {
        match self {
            SourceType::U8 => ScalarType::U8,
            SourceType::I8 | SourceType::I16 => ScalarType::I16,
            SourceType::U16 => ScalarType::U16,
            _ => ScalarType::F32,
        }
    }

    /// The smallest and largest value of an integer type; `None` for f32 and f64.
    pub fn integer_range(self) -> Option<(f64, f64)> {
        Some(match self {
            SourceType::U8 => (0.0, u8::MAX as f64),
            SourceType::I8 => (i8::MIN as f64, i8::MAX as f64),
            SourceType::U16 => (0.0, u16::MAX as f64),
            SourceType::I16 => (i16::MIN as f64, i16::MAX as f64),
            SourceType::U32 => (0.0, u32::MAX as f64),
            SourceType::I32 => (i32::MIN as f64, i32::MAX as f64),
            SourceType::U64 => (0.0, u64::MAX as f64),
            SourceType::I64 => (i64::MIN as f64, i64::MAX as f64),
            SourceType::F32 | SourceType::F64 => return None,
        })
    }

    /// Whether converting to [`SourceType::stored`] can change a value.
    pub fn may_lose_precision(self) -> bool {
        matches!(
            self,
            SourceType::U32 | SourceType::I32 | SourceType::U64 | SourceType::I64 | SourceType::F64
        )
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Endian {
    #[default]
    Little,
    Big,
}

impl Endian {
    pub fn parse(text: &str) -> Result<Endian> {
        match text.trim().to_ascii_lowercase().as_str() {
            "little" | "le" => Ok(Endian::Little),
            "big" | "be" => Ok(Endian::Big),
            _ => Err(VolumeError::Invalid(format!(
                "unknown endianness '{text}'; use little or big"
            ))),
        }
    }
}

/// A voxel type held in memory. Implemented for the four [`ScalarType`]s.
pub trait Scalar:
    bytemuck::Pod + Copy + Send + Sync + PartialOrd + PartialEq + std::fmt::Debug + 'static
{
    const TYPE: ScalarType;
    fn to_f64(self) -> f64;
    /// The value as f32: exact for u8, u16 and i16 (and f32 itself), the one conversion kernels use.
    fn to_f32(self) -> f32;
    /// Nearest value of this type (rounding half away from zero, clamped to the type's range; NaN
    /// becomes 0 for integer types).
    fn from_f64(v: f64) -> Self;
    fn is_nan(self) -> bool;
    /// The smaller of two values, ignoring a NaN operand (the other is returned), as `f32::min`.
    fn min_num(self, other: Self) -> Self;
    /// The larger of two values, ignoring a NaN operand, as `f32::max`.
    fn max_num(self, other: Self) -> Self;
}

macro_rules! int_scalar {
    ($t:ty, $st:expr) => {
        impl Scalar for $t {
            const TYPE: ScalarType = $st;
            #[inline]
            fn to_f64(self) -> f64 {
                self as f64
            }
            #[inline]
            fn to_f32(self) -> f32 {
                self as f32
            }
            #[inline]
            fn from_f64(v: f64) -> Self {
                // Round half away from zero without a libm call (this is on the build's hot path);
                // `as` truncates toward zero, saturates, and maps NaN to 0.
                (if v >= 0.0 { v + 0.5 } else { v - 0.5 }) as $t
            }
            #[inline]
            fn is_nan(self) -> bool {
                false
            }
            #[inline]
            fn min_num(self, other: Self) -> Self {
                Ord::min(self, other)
            }
            #[inline]
            fn max_num(self, other: Self) -> Self {
                Ord::max(self, other)
            }
        }
    };
}
int_scalar!(u8, ScalarType::U8);
int_scalar!(u16, ScalarType::U16);
int_scalar!(i16, ScalarType::I16);

impl Scalar for f32 {
    const TYPE: ScalarType = ScalarType::F32;
    #[inline]
    fn to_f64(self) -> f64 {
        self as f64
    }
    #[inline]
    fn to_f32(self) -> f32 {
        self
    }
    #[inline]
    fn from_f64(v: f64) -> Self {
        v as f32
    }
    #[inline]
    fn is_nan(self) -> bool {
        self.is_nan()
    }
    #[inline]
    fn min_num(self, other: Self) -> Self {
        f32::min(self, other)
    }
    #[inline]
    fn max_num(self, other: Self) -> Self {
        f32::max(self, other)
    }
}

/// Runs `$body` with `$T` bound to the Rust type of a [`ScalarType`] value.
#[macro_export]
macro_rules! with_scalar {
    ($ty:expr, $T:ident => $body:expr) => {
        match $ty {
            $crate::ScalarType::U8 => {
                type $T = u8;
                $body
            }
            $crate::ScalarType::U16 => {
                type $T = u16;
                $body
            }
            $crate::ScalarType::I16 => {
                type $T = i16;
                $body
            }
            $crate::ScalarType::F32 => {
                type $T = f32;
                $body
            }
        }
    };
}

/// A number for messages: plain when moderate, else in scientific notation with 5 digits
/// (`1e38` read from an f32 field prints as `1.0000e38`, not 39 digits).
pub(crate) fn short_num(v: f64) -> String {
    if v == 0.0 || !v.is_finite() || (1e-4..1e9).contains(&v.abs()) {
        format!("{v}")
    } else {
        format!("{v:.4e}")
    }
}

/// What converting voxels to the stored type changed, summed over reads: values rounded, and
/// among them finite values beyond f32's range (|v| > 3.4028235e38, e.g. from f64 input) that
/// became ±Inf.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lost {
    /// Values that changed (the overflowed ones included); NaN stays NaN and is not counted.
    pub changed: u64,
    /// Finite values that became +Inf.
    pub to_pos_inf: u64,
    /// Finite values that became −Inf.
    pub to_neg_inf: u64,
    /// The smallest and largest of the values that became ±Inf (`[+Inf, −Inf]` when none).
    pub overflow_range: [f64; 2],
}

impl Default for Lost {
    fn default() -> Self {
        Lost {
            changed: 0,
            to_pos_inf: 0,
            to_neg_inf: 0,
            overflow_range: [f64::INFINITY, f64::NEG_INFINITY],
        }
    }
}

impl Lost {
    /// Notes `v` stored as `f`.
    #[inline]
    pub fn note(&mut self, v: f64, f: f32) {
        if (f as f64) != v && !v.is_nan() {
            self.changed += 1;
            if f.is_infinite() {
                self.overflowed(v, f);
            }
        }
    }

    #[cold]
    fn overflowed(&mut self, v: f64, f: f32) {
        if f > 0.0 {
            self.to_pos_inf += 1;
        } else {
            self.to_neg_inf += 1;
        }
        self.overflow_range = [self.overflow_range[0].min(v), self.overflow_range[1].max(v)];
    }

    /// Finite values that became ±Inf.
    pub fn overflowed_count(&self) -> u64 {
        self.to_pos_inf + self.to_neg_inf
    }

    /// Both counts.
    pub fn add(&mut self, o: &Lost) {
        self.changed += o.changed;
        self.to_pos_inf += o.to_pos_inf;
        self.to_neg_inf += o.to_neg_inf;
        self.overflow_range = [
            self.overflow_range[0].min(o.overflow_range[0]),
            self.overflow_range[1].max(o.overflow_range[1]),
        ];
    }

    /// The reader's warnings for the input `path` converted from `from` (e.g. "f64", "f64 text")
    /// to `to`: the values beyond f32's range that became ±Inf, how many and their range, and
    /// the other values rounded.
    pub fn warnings(&self, path: &Path, from: &str, to: &str) -> Vec<String> {
        let mut w = Vec::new();
        let over = self.overflowed_count();
        if over > 0 {
            let [lo, hi] = self.overflow_range;
            let values = if lo == hi {
                format!("the value {}", short_num(lo))
            } else {
                format!("values from {} to {}", short_num(lo), short_num(hi))
            };
            w.push(format!(
                "{}: {over} voxel{} beyond f32's range (±{:e}) became ±Inf converting {from} to \
                 {to} ({} to +Inf, {} to −Inf; {values}); they are not finite in the store",
                path.display(),
                if over == 1 { "" } else { "s" },
                f32::MAX,
                self.to_pos_inf,
                self.to_neg_inf,
            ));
        }
        let rounded = self.changed - over;
        if rounded > 0 {
            w.push(format!(
                "{}: {rounded} voxel values changed converting {from} to {to} (precision lost)",
                path.display()
            ));
        }
        w
    }
}

/// Converts voxels as a file holds them (type, byte order, optional linear scaling such as NIfTI's
/// `scl_slope`/`scl_inter`) into the stored type in native byte order. Every reader goes through it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Decoder {
    pub source: SourceType,
    pub endian: Endian,
    /// `value * slope + inter`, applied in f64; `None` for identity.
    pub scale: Option<(f64, f64)>,
}

impl Decoder {
    pub fn new(source: SourceType, endian: Endian) -> Self {
        Decoder {
            source,
            endian,
            scale: None,
        }
    }

    /// Adds a linear scaling; an identity (1, 0) or a zero slope (NIfTI's "no scaling") is ignored,
    /// and so is a non-finite slope or intercept: callers that read scale factors from a file
    /// validate them first and refuse the ones that make no sense (see the NIfTI reader).
    pub fn with_scale(mut self, slope: f64, inter: f64) -> Self {
        if slope != 0.0 && slope.is_finite() && inter.is_finite() && (slope != 1.0 || inter != 0.0)
        {
            self.scale = Some((slope, inter));
        }
        self
    }

    /// The type voxels are stored as after decoding: scaled data always becomes f32.
    pub fn stored(&self) -> ScalarType {
        if self.scale.is_some() {
            ScalarType::F32
        } else {
            self.source.stored()
        }
    }

    /// Whether the bytes can be copied as they are (same type, native order, no scaling).
    pub fn is_identity(&self) -> bool {
        self.scale.is_none()
            && self.source.stored().source() == self.source
            && (self.endian == Endian::Little) == cfg!(target_endian = "little")
    }

    /// Decodes `src` (whole source voxels) into `dst` (the same count of stored voxels, native
    /// order). Returns how many values changed in the conversion (rounding to f32). A finite
    /// voxel that the scaling takes beyond f32's finite range is an error.
    pub fn decode(&self, src: &[u8], dst: &mut [u8]) -> Result<u64> {
        Ok(self
            .decode_at(src, dst, Path::new("decoded data"), 0)?
            .changed)
    }

    /// [`Decoder::decode`] for voxels `first_voxel..` of the file `path`, which errors name; what
    /// the conversion changed, with the values that overflowed f32 to ±Inf.
    pub fn decode_at(
        &self,
        src: &[u8],
        dst: &mut [u8],
        path: &Path,
        first_voxel: u64,
    ) -> Result<Lost> {
        let n = src.len() / self.source.size();
        if !src.len().is_multiple_of(self.source.size()) || dst.len() != n * self.stored().size() {
            return Err(VolumeError::Invalid(format!(
                "decoder given {} source bytes of {} for {} destination bytes of {}",
                src.len(),
                self.source.name(),
                dst.len(),
                self.stored().name()
            )));
        }
        if self.is_identity() {
            dst.copy_from_slice(src);
            return Ok(Lost::default());
        }
        let big = self.endian == Endian::Big;
        macro_rules! read_src {
            ($t:ty, $chunk:expr) => {{
                let bytes: [u8; std::mem::size_of::<$t>()] = $chunk.try_into().unwrap();
                if big {
                    <$t>::from_be_bytes(bytes)
                } else {
                    <$t>::from_le_bytes(bytes)
                }
            }};
        }
        // Every source value as f64 (exact for all but 64-bit integers beyond 2^53, which are counted
        // as changed through the f32 round trip below anyway).
        let value = |chunk: &[u8]| -> f64 {
            match self.source {
                SourceType::U8 => chunk[0] as f64,
                SourceType::I8 => chunk[0] as i8 as f64,
                SourceType::U16 => read_src!(u16, chunk) as f64,
                SourceType::I16 => read_src!(i16, chunk) as f64,
                SourceType::U32 => read_src!(u32, chunk) as f64,
                SourceType::I32 => read_src!(i32, chunk) as f64,
                SourceType::U64 => read_src!(u64, chunk) as f64,
                SourceType::I64 => read_src!(i64, chunk) as f64,
                SourceType::F32 => read_src!(f32, chunk) as f64,
                SourceType::F64 => read_src!(f64, chunk),
            }
        };
        let ss = self.source.size();
        let mut lost = Lost::default();
        match self.stored() {
            ScalarType::F32 => {
                let out: &mut [f32] = bytemuck::cast_slice_mut(dst);
                for (i, (o, chunk)) in out.iter_mut().zip(src.chunks_exact(ss)).enumerate() {
                    let mut v = value(chunk);
                    if let Some((slope, inter)) = self.scale {
                        let x = v;
                        v = v * slope + inter;
                        if x.is_finite() && (v as f32).is_infinite() {
                            return Err(VolumeError::format(
                                path,
                                format!(
                                    "voxel {} holds {}, which the header's scaling ({} * x + \
                                     {}) turns into {}, beyond f32's finite range (±{:e}) in \
                                     which scaled voxels are stored; the scale factors do not fit \
                                     these data",
                                    first_voxel + i as u64,
                                    short_num(x),
                                    short_num(slope),
                                    short_num(inter),
                                    short_num(v),
                                    f32::MAX
                                ),
                            ));
                        }
                    }
                    let f = v as f32;
                    lost.note(v, f);
                    *o = f;
                }
            }
            stored => with_scalar!(stored, T => {
                // Integer to integer of at least the same range: exact.
                let out: &mut [T] = bytemuck::cast_slice_mut(dst);
                for (o, chunk) in out.iter_mut().zip(src.chunks_exact(ss)) {
                    *o = T::from_f64(value(chunk));
                }
            }),
        }
        Ok(lost)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn big_endian_i16_decodes() {
        let d = Decoder::new(SourceType::I16, Endian::Big);
        let src = [0x80u8, 0x00, 0x00, 0x01, 0xff, 0xff];
        let mut dst = [0u8; 6];
        assert_eq!(d.decode(&src, &mut dst).unwrap(), 0);
        let v: &[i16] = bytemuck::cast_slice(&dst);
        assert_eq!(v, &[i16::MIN, 1, -1]);
    }

    #[test]
    fn i8_widens_to_i16_exactly() {
        let d = Decoder::new(SourceType::I8, Endian::Little);
        let src = [0x80u8, 0x7f];
        let mut dst = [0u8; 4];
        d.decode(&src, &mut dst).unwrap();
        assert_eq!(bytemuck::cast_slice::<u8, i16>(&dst), &[-128, 127]);
    }

    #[test]
    fn u32_to_f32_counts_lost_values() {
        let d = Decoder::new(SourceType::U32, Endian::Little);
        let vals = [1u32, 16_777_217, u32::MAX];
        let src: Vec<u8> = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
        let mut dst = [0u8; 12];
        assert_eq!(d.decode(&src, &mut dst).unwrap(), 2);
        assert_eq!(bytemuck::cast_slice::<u8, f32>(&dst)[0], 1.0);
    }

    #[test]
    fn scaling_applies_and_makes_f32() {
        let d = Decoder::new(SourceType::I16, Endian::Little).with_scale(2.0, -1024.0);
        assert_eq!(d.stored(), ScalarType::F32);
        let src: Vec<u8> = [0i16, 600].iter().flat_map(|v| v.to_le_bytes()).collect();
        let mut dst = [0u8; 8];
        d.decode(&src, &mut dst).unwrap();
        assert_eq!(bytemuck::cast_slice::<u8, f32>(&dst), &[-1024.0, 176.0]);
        let ident = Decoder::new(SourceType::I16, Endian::Little).with_scale(1.0, 0.0);
        assert!(ident.is_identity());
        let nifti_none = Decoder::new(SourceType::I16, Endian::Little).with_scale(0.0, 5.0);
        assert!(nifti_none.scale.is_none());
    }

    #[test]
    fn type_names_parse() {
        assert_eq!(
            SourceType::parse("unsigned short").unwrap(),
            SourceType::U16
        );
        assert_eq!(SourceType::parse("float").unwrap(), SourceType::F32);
        assert!(SourceType::parse("complex").is_err());
        assert!(ScalarType::parse("f64").is_err());
        assert_eq!(ScalarType::parse("i16").unwrap(), ScalarType::I16);
    }
}
