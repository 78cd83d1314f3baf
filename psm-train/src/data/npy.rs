//! NumPy `.npy` files of little-endian `f32`, `f64`, `i32` or `i64` (`<f4`, `<f8`, `<i4`, `<i8`)
//! in C order, any shape: what `psm export --npy` and `psm collect --npy` write so that the
//! dequantized basis and the datasets can be loaded with `numpy.load`.
//!
//! The writer produces exactly the bytes `numpy.save` writes for such an array (format 1.0: magic,
//! version, `u16` header length, the header dict with numpy's spare room for growing the first
//! axis, padded with spaces and a final `'\n'` so that the data starts at a multiple of 64 bytes).
//! The reader also accepts format versions 2.0 and 3.0 (a `u32` header length).
//! It is hand-written because no well-kept pure-Rust `.npy` crate is worth a dependency for four dtypes.

use std::fmt;
use std::io;
use std::path::Path;

/// The six bytes every `.npy` file starts with.
pub const MAGIC: [u8; 6] = *b"\x93NUMPY";
/// The data of a file starts at a multiple of this many bytes (numpy's `ARRAY_ALIGN`).
const ALIGN: usize = 64;
/// numpy leaves room for this many digits of the first axis so a file can grow in place.
const GROWTH_AXIS_MAX_DIGITS: usize = 21;

/// Why a `.npy` file was rejected.
#[derive(Debug)]
pub enum NpyError {
    /// The file could not be read.
    Io(io::Error),
    /// The file does not start with the `.npy` magic bytes.
    BadMagic,
    /// The format version (major, minor) is not 1.0, 2.0 or 3.0.
    UnsupportedVersion(u8, u8),
    /// The header dict is not the `{'descr': …, 'fortran_order': …, 'shape': …}` literal.
    BadHeader(&'static str),
    /// The array's dtype is not the one asked for.
    UnsupportedDtype {
        /// The `descr` found in the file.
        found: String,
        /// The `descr` of the element type asked for.
        expected: &'static str,
    },
    /// The array is stored in Fortran (column-major) order.
    FortranOrder,
    /// The file ends before its header, or before the data its shape requires, is complete.
    Truncated {
        /// Bytes the header and data need.
        needed: usize,
        /// Bytes the file has.
        available: usize,
    },
    /// The file holds more data bytes than its shape describes.
    LengthMismatch {
        /// Data bytes the shape describes.
        expected: usize,
        /// Data bytes present.
        actual: usize,
    },
}

impl fmt::Display for NpyError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            NpyError::Io(e) => write!(f, "cannot read the .npy file: {e}"),
            NpyError::BadMagic => write!(f, "not a .npy file: the magic bytes are wrong"),
            NpyError::UnsupportedVersion(major, minor) => {
                write!(f, ".npy format version {major}.{minor} is not supported")
            }
            NpyError::BadHeader(what) => write!(f, "the .npy header is malformed: {what}"),
            NpyError::UnsupportedDtype { found, expected } => {
                write!(f, ".npy dtype {found:?} is not the expected {expected:?}")
            }
            NpyError::FortranOrder => {
                write!(f, "the .npy array is in Fortran order (only C order)")
            }
            NpyError::Truncated { needed, available } => write!(
                f,
                "the .npy file is truncated: {available} bytes where {needed} are needed"
            ),
            NpyError::LengthMismatch { expected, actual } => write!(
                f,
                "the .npy data is {actual} bytes but its shape describes {expected}"
            ),
        }
    }
}

impl std::error::Error for NpyError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            NpyError::Io(e) => Some(e),
            _ => None,
        }
    }
}

impl From<io::Error> for NpyError {
    fn from(e: io::Error) -> Self {
        NpyError::Io(e)
    }
}

fn invalid_input(message: String) -> io::Error {
    io::Error::new(io::ErrorKind::InvalidInput, message)
}

/// Python's `repr` of a shape tuple: `()`, `(3,)`, `(3, 2)`.
fn shape_repr(shape: &[usize]) -> String {
    match shape {
        [n] => format!("({n},)"),
        _ => {
            let dims: Vec<String> = shape.iter().map(usize::to_string).collect();
            format!("({})", dims.join(", "))
        }
    }
}

/// An element type of a `.npy` array: a little-endian number of fixed size.
pub trait Element: Copy {
    /// numpy's `descr` of the type, e.g. `<f4`.
    const DESCR: &'static str;
    /// Bytes per element.
    const SIZE: usize;
    /// Appends the element's little-endian bytes to `out`.
    fn put(self, out: &mut Vec<u8>);
    /// The element whose little-endian bytes are `bytes` (exactly [`Element::SIZE`] of them).
    fn get(bytes: &[u8]) -> Self;
}

macro_rules! element {
    ($t:ty, $descr:literal) => {
        impl Element for $t {
            const DESCR: &'static str = $descr;
            const SIZE: usize = std::mem::size_of::<$t>();
            fn put(self, out: &mut Vec<u8>) {
                out.extend(self.to_le_bytes());
            }
            fn get(bytes: &[u8]) -> Self {
                let mut raw = [0u8; std::mem::size_of::<$t>()];
                raw.copy_from_slice(bytes);
                <$t>::from_le_bytes(raw)
            }
        }
    };
}

element!(f32, "<f4");
element!(f64, "<f8");
element!(i32, "<i4");
element!(i64, "<i8");

/// The preamble and header numpy writes for a C-order array of `descr` and `shape`.
fn header(descr: &str, shape: &[usize]) -> io::Result<Vec<u8>> {
    let mut dict = format!(
        "{{'descr': '{descr}', 'fortran_order': False, 'shape': {}, }}",
        shape_repr(shape)
    );
    if let Some(first) = shape.first() {
        let digits = first.to_string().len();
        dict.extend(std::iter::repeat_n(
            ' ',
            GROWTH_AXIS_MAX_DIGITS.saturating_sub(digits),
        ));
    }
    // numpy's padding: a full block of spaces when the header is already aligned.
    let with_newline = dict.len() + 1;
    let pad = ALIGN - (MAGIC.len() + 2 + 2 + with_newline) % ALIGN;
    let len = u16::try_from(with_newline + pad)
        .map_err(|_| invalid_input(format!("shape {shape:?} needs a header over 64 KiB")))?;
    let mut out = Vec::with_capacity(MAGIC.len() + 4 + usize::from(len));
    out.extend(MAGIC);
    out.extend([1, 0]);
    out.extend(len.to_le_bytes());
    out.extend(dict.bytes());
    out.extend(std::iter::repeat_n(b' ', pad));
    out.push(b'\n');
    Ok(out)
}

/// Encodes `data` as a `.npy` file of `shape`, byte for byte what `numpy.save` writes.
///
/// Fails with [`io::ErrorKind::InvalidInput`] when `data` does not hold exactly the number of
/// values `shape` describes.
pub fn encode<T: Element>(shape: &[usize], data: &[T]) -> io::Result<Vec<u8>> {
    let count = shape.iter().try_fold(1usize, |n, &d| n.checked_mul(d));
    if count != Some(data.len()) {
        return Err(invalid_input(format!(
            "shape {shape:?} does not hold the {} values given",
            data.len()
        )));
    }
    let mut out = header(T::DESCR, shape)?;
    out.reserve(data.len() * T::SIZE);
    for &v in data {
        v.put(&mut out);
    }
    Ok(out)
}

/// [`encode`] for `f32`.
pub fn encode_f32(shape: &[usize], data: &[f32]) -> io::Result<Vec<u8>> {
    encode(shape, data)
}

/// Writes `data` (C order) as a `.npy` file of `shape` to `path`.
pub fn write<T: Element>(path: &Path, shape: &[usize], data: &[T]) -> io::Result<()> {
    std::fs::write(path, encode(shape, data)?)
}

/// [`write`](fn@write) for `f32`.
pub fn write_f32(path: &Path, shape: &[usize], data: &[f32]) -> io::Result<()> {
    write(path, shape, data)
}

/// A cursor over the header dict text, a Python literal.
struct Literal<'a> {
    text: &'a [u8],
    at: usize,
}

enum Value {
    Str(String),
    Bool(bool),
    Tuple(Vec<usize>),
}

impl Literal<'_> {
    fn skip_space(&mut self) {
        while self.text.get(self.at).is_some_and(u8::is_ascii_whitespace) {
            self.at += 1;
        }
    }

    fn peek(&mut self) -> Option<u8> {
        self.skip_space();
        self.text.get(self.at).copied()
    }

    fn eat(&mut self, byte: u8) -> bool {
        let found = self.peek() == Some(byte);
        if found {
            self.at += 1;
        }
        found
    }

    fn string(&mut self) -> Result<String, NpyError> {
        let quote = self.peek().filter(|q| matches!(q, b'\'' | b'"'));
        let quote = quote.ok_or(NpyError::BadHeader("expected a quoted string"))?;
        let start = self.at + 1;
        let len = self.text[start..]
            .iter()
            .position(|&c| c == quote)
            .ok_or(NpyError::BadHeader("unterminated string"))?;
        self.at = start + len + 1;
        Ok(String::from_utf8_lossy(&self.text[start..start + len]).into_owned())
    }

    fn integer(&mut self) -> Result<usize, NpyError> {
        self.skip_space();
        let start = self.at;
        while self.text.get(self.at).is_some_and(u8::is_ascii_digit) {
            self.at += 1;
        }
        let digits = std::str::from_utf8(&self.text[start..self.at]).unwrap_or_default();
        let n = digits
            .parse()
            .map_err(|_| NpyError::BadHeader("a shape entry is not a nonnegative integer"))?;
        // Python 2's numpy wrote long integers as `3L`.
        if self.text.get(self.at) == Some(&b'L') {
            self.at += 1;
        }
        Ok(n)
    }

    fn value(&mut self) -> Result<Value, NpyError> {
        match self.peek() {
            Some(b'\'' | b'"') => self.string().map(Value::Str),
            Some(b'(') => {
                self.at += 1;
                let mut dims = Vec::new();
                while !self.eat(b')') {
                    dims.push(self.integer()?);
                    if !self.eat(b',') && self.peek() != Some(b')') {
                        return Err(NpyError::BadHeader("the shape is not a tuple of integers"));
                    }
                }
                Ok(Value::Tuple(dims))
            }
            _ => {
                let rest = &self.text[self.at..];
                for (word, value) in [(&b"True"[..], true), (&b"False"[..], false)] {
                    if rest.starts_with(word) {
                        self.at += word.len();
                        return Ok(Value::Bool(value));
                    }
                }
                Err(NpyError::BadHeader(
                    "a value is not a string, boolean or tuple",
                ))
            }
        }
    }
}

/// Parses the header dict into `(descr, fortran_order, shape)`.
fn parse_dict(text: &[u8]) -> Result<(String, bool, Vec<usize>), NpyError> {
    let mut lit = Literal { text, at: 0 };
    if !lit.eat(b'{') {
        return Err(NpyError::BadHeader("the header is not a dict"));
    }
    let (mut descr, mut fortran, mut shape) = (None, None, None);
    while !lit.eat(b'}') {
        let key = lit.string()?;
        if !lit.eat(b':') {
            return Err(NpyError::BadHeader("a key is not followed by ':'"));
        }
        match (key.as_str(), lit.value()?) {
            ("descr", Value::Str(s)) => descr = Some(s),
            ("fortran_order", Value::Bool(b)) => fortran = Some(b),
            ("shape", Value::Tuple(t)) => shape = Some(t),
            ("descr" | "fortran_order" | "shape", _) => {
                return Err(NpyError::BadHeader("a key has a value of the wrong type"))
            }
            _ => return Err(NpyError::BadHeader("the dict has an unexpected key")),
        }
        if !lit.eat(b',') && lit.peek() != Some(b'}') {
            return Err(NpyError::BadHeader("dict entries are not separated by ','"));
        }
    }
    if lit.peek().is_some() {
        return Err(NpyError::BadHeader("text follows the dict"));
    }
    match (descr, fortran, shape) {
        (Some(d), Some(f), Some(s)) => Ok((d, f, s)),
        _ => Err(NpyError::BadHeader(
            "the dict lacks 'descr', 'fortran_order' or 'shape'",
        )),
    }
}

/// Decodes a `.npy` file of element type `T` in C order into its shape and values.
pub fn decode<T: Element>(bytes: &[u8]) -> Result<(Vec<usize>, Vec<T>), NpyError> {
    let truncated = |needed| NpyError::Truncated {
        needed,
        available: bytes.len(),
    };
    if bytes.len() < MAGIC.len() + 2 {
        return Err(if MAGIC.starts_with(bytes) {
            truncated(MAGIC.len() + 2)
        } else {
            NpyError::BadMagic
        });
    }
    if bytes[..MAGIC.len()] != MAGIC {
        return Err(NpyError::BadMagic);
    }
    let (major, minor) = (bytes[6], bytes[7]);
    let len_bytes = match (major, minor) {
        (1, 0) => 2,
        (2 | 3, 0) => 4,
        _ => return Err(NpyError::UnsupportedVersion(major, minor)),
    };
    let prefix = MAGIC.len() + 2 + len_bytes;
    let len_field = bytes.get(8..prefix).ok_or_else(|| truncated(prefix))?;
    let header_len = len_field
        .iter()
        .rev()
        .fold(0usize, |n, &b| (n << 8) | usize::from(b));
    let data_start = prefix + header_len;
    let text = bytes
        .get(prefix..data_start)
        .ok_or_else(|| truncated(data_start))?;
    let (descr, fortran, shape) = parse_dict(text)?;
    // `=` is the native byte order, little-endian on every host this runs on.
    let native = if cfg!(target_endian = "little") {
        descr.replacen('=', "<", 1)
    } else {
        descr.clone()
    };
    if native != T::DESCR {
        return Err(NpyError::UnsupportedDtype {
            found: descr,
            expected: T::DESCR,
        });
    }
    if fortran {
        return Err(NpyError::FortranOrder);
    }
    let expected = shape
        .iter()
        .try_fold(T::SIZE, |n, &d| n.checked_mul(d))
        .ok_or(NpyError::BadHeader("the shape's size overflows"))?;
    let data = &bytes[data_start..];
    if data.len() < expected {
        return Err(truncated(data_start.saturating_add(expected)));
    }
    if data.len() > expected {
        return Err(NpyError::LengthMismatch {
            expected,
            actual: data.len(),
        });
    }
    let values = data.chunks_exact(T::SIZE).map(T::get).collect();
    Ok((shape, values))
}

/// [`decode`] for `f32`.
pub fn decode_f32(bytes: &[u8]) -> Result<(Vec<usize>, Vec<f32>), NpyError> {
    decode(bytes)
}

/// Reads a `.npy` file of element type `T` in C order into its shape and values.
pub fn read<T: Element>(path: &Path) -> Result<(Vec<usize>, Vec<T>), NpyError> {
    decode(&std::fs::read(path)?)
}

/// [`read`] for `f32`.
pub fn read_f32(path: &Path) -> Result<(Vec<usize>, Vec<f32>), NpyError> {
    read(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What `numpy.save` writes before the data of a `(3, 2)` `<f4` array (numpy 2.4).
    fn numpy_header_3x2() -> Vec<u8> {
        let mut expected =
            b"\x93NUMPY\x01\x00\x76\x00{'descr': '<f4', 'fortran_order': False, 'shape': (3, 2), }"
                .to_vec();
        expected.extend([b' '; 58]);
        expected.push(b'\n');
        expected
    }

    fn with_header(dict: &str) -> Vec<u8> {
        let mut bytes = MAGIC.to_vec();
        bytes.extend([1, 0]);
        bytes.extend((dict.len() as u16).to_le_bytes());
        bytes.extend(dict.bytes());
        bytes
    }

    #[test]
    fn header_is_byte_identical_to_numpy() {
        let data = [1.0, -0.0, f32::NAN, 1e-45, 3.5, -2.0];
        let bytes = encode_f32(&[3, 2], &data).unwrap();
        assert_eq!(bytes.len(), 128 + 24);
        assert_eq!(bytes[..128], numpy_header_3x2()[..]);
        // numpy's data bytes for the same values (`np.save`, then `.hex()`).
        let hex: String = bytes[128..].iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(hex, "0000803f000000800000c07f0100000000006040000000c0");
    }

    #[test]
    fn headers_of_other_shapes_match_numpy() {
        for (shape, repr) in [
            (&[3][..], "(3,)"),
            (&[][..], "()"),
            (&[20480, 32][..], "(20480, 32)"),
        ] {
            let bytes = encode_f32(shape, &vec![0.0; shape.iter().product()]).unwrap();
            let text = std::str::from_utf8(&bytes[10..128]).unwrap();
            let dict = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {repr}, }}");
            assert_eq!(text.trim_end(), dict);
            assert!(text.ends_with(" \n") && bytes[8..10] == [0x76, 0]);
        }
        // A dict that would end exactly on a boundary gets numpy's extra block of 64 spaces:
        // `np.save` of `np.zeros((1,) * 36, '<f4')` has a 246-byte header, data at byte 256.
        let bytes = encode_f32(&[1; 36], &[0.0]).unwrap();
        assert_eq!(
            (bytes.len(), &bytes[8..10]),
            (256 + 4, &246u16.to_le_bytes()[..])
        );
        assert_eq!(
            bytes[256 - 65..256],
            *format!("{}\n", " ".repeat(64)).as_bytes()
        );
    }

    #[test]
    fn round_trips_bit_for_bit() {
        let bits = [
            0x7FC0_0000u32, // quiet NaN
            0x7FC0_1234,    // quiet NaN with a payload
            0xFFA0_0001,    // negative signalling NaN with a payload
            0x8000_0000,    // -0.0
            0x0000_0001,    // smallest subnormal
            0x807F_FFFF,    // largest negative subnormal
            0x7F80_0000,    // +inf
            0x3F80_0000,    // 1.0
        ];
        let data: Vec<f32> = bits.iter().map(|&b| f32::from_bits(b)).collect();
        let dir = std::env::temp_dir().join(format!("psm-npy-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for shape in [vec![8], vec![4, 2], vec![2, 2, 2]] {
            let path = dir.join("x.npy");
            write_f32(&path, &shape, &data).unwrap();
            let (read_shape, read) = read_f32(&path).unwrap();
            assert_eq!(read_shape, shape);
            let read_bits: Vec<u32> = read.iter().map(|v| v.to_bits()).collect();
            assert_eq!(read_bits, bits);
        }
        let (shape, empty) = decode_f32(&encode_f32(&[0, 5], &[]).unwrap()).unwrap();
        assert_eq!((shape, empty.len()), (vec![0, 5], 0));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn reads_what_other_writers_produce() {
        let mut bytes = with_header("{ \"shape\":(2L,),'fortran_order' :False, 'descr':'<f4'}\n");
        bytes.extend([0, 0, 128, 63, 0, 0, 0, 64]);
        assert_eq!(decode_f32(&bytes).unwrap(), (vec![2], vec![1.0, 2.0]));
        let mut v2 = MAGIC.to_vec();
        v2.extend([2, 0]);
        let dict = "{'descr': '<f4', 'fortran_order': False, 'shape': (1,), }\n";
        v2.extend((dict.len() as u32).to_le_bytes());
        v2.extend(dict.bytes());
        v2.extend(1.5f32.to_le_bytes());
        assert_eq!(decode_f32(&v2).unwrap(), (vec![1], vec![1.5]));
    }

    #[test]
    fn rejects_malformed_files_with_their_error() {
        let good = encode_f32(&[3, 2], &[0.5; 6]).unwrap();
        let mut bad = good.clone();
        bad[1] = b'X';
        assert!(matches!(decode_f32(&bad), Err(NpyError::BadMagic)));
        assert!(matches!(decode_f32(b"PK\x03\x04"), Err(NpyError::BadMagic)));
        let mut bad = good.clone();
        bad[6] = 4;
        assert!(matches!(
            decode_f32(&bad),
            Err(NpyError::UnsupportedVersion(4, 0))
        ));
        assert!(matches!(
            decode_f32(&good[..5]),
            Err(NpyError::Truncated { needed: 8, .. })
        ));
        assert!(matches!(
            decode_f32(&good[..100]),
            Err(NpyError::Truncated { needed: 128, .. })
        ));
        assert!(matches!(
            decode_f32(&good[..good.len() - 1]),
            Err(NpyError::Truncated {
                needed: 152,
                available: 151
            })
        ));
        let mut longer = good.clone();
        longer.extend([0; 4]);
        assert!(matches!(
            decode_f32(&longer),
            Err(NpyError::LengthMismatch {
                expected: 24,
                actual: 28
            })
        ));
        let f8 = with_header("{'descr': '<f8', 'fortran_order': False, 'shape': (1,), }\n");
        assert!(matches!(
            decode_f32(&f8),
            Err(NpyError::UnsupportedDtype { found, expected: "<f4" }) if found == "<f8"
        ));
        let big = with_header("{'descr': '>f4', 'fortran_order': False, 'shape': (), }\n");
        assert!(matches!(
            decode_f32(&big),
            Err(NpyError::UnsupportedDtype { .. })
        ));
        let fortran = with_header("{'descr': '<f4', 'fortran_order': True, 'shape': (), }\n");
        assert!(matches!(decode_f32(&fortran), Err(NpyError::FortranOrder)));
        for dict in [
            "['descr', '<f4']",
            "{'descr': '<f4', 'fortran_order': False}",
            "{'descr': '<f4', 'fortran_order': False, 'shape': (-1,)}",
            "{'descr': '<f4', 'fortran_order': False, 'shape': (1,), 'extra': 1}",
            "{'descr': '<f4' 'fortran_order': False, 'shape': (1,)}",
            "{'descr': '<f4', 'fortran_order': 0, 'shape': (1,)}",
            "{'descr': '<f4, 'fortran_order': False, 'shape': (1,)}",
            "{'descr': '<f4', 'fortran_order': False, 'shape': (1,)} x",
            "{'descr': '<f4', 'fortran_order': False, 'shape': (99999999999, 99999999999)}",
        ] {
            let bytes = with_header(dict);
            assert!(
                matches!(decode_f32(&bytes), Err(NpyError::BadHeader(_))),
                "{dict}"
            );
        }
    }

    #[test]
    fn other_dtypes_round_trip_and_match_numpy() {
        // `np.save` of `np.array([[1, -2, 3]], '<i8')`: the same header layout as `<f4`.
        let bytes = encode::<i64>(&[1, 3], &[1, -2, 3]).unwrap();
        let text = std::str::from_utf8(&bytes[10..128]).unwrap();
        assert_eq!(
            text.trim_end(),
            "{'descr': '<i8', 'fortran_order': False, 'shape': (1, 3), }"
        );
        let hex: String = bytes[128..].iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(hex, "0100000000000000feffffffffffffff0300000000000000");
        assert_eq!(decode::<i64>(&bytes).unwrap(), (vec![1, 3], vec![1, -2, 3]));
        let values = [i32::MIN, -1, 0, i32::MAX];
        assert_eq!(
            decode::<i32>(&encode(&[4], &values).unwrap()).unwrap().1,
            values
        );
        let doubles = [f64::from_bits(0x7FF8_0000_0000_1234), -0.0, 5e-324, 0.1];
        let back = decode::<f64>(&encode(&[2, 2], &doubles).unwrap())
            .unwrap()
            .1;
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&back), bits(&doubles));
        assert!(matches!(
            decode::<f64>(&bytes),
            Err(NpyError::UnsupportedDtype {
                expected: "<f8",
                ..
            })
        ));
        let mut native = with_header("{'descr': '=i4', 'fortran_order': False, 'shape': (1,), }\n");
        native.extend(7i32.to_le_bytes());
        assert_eq!(decode::<i32>(&native).unwrap().1, [7]);
    }

    #[test]
    fn writing_checks_the_shape_against_the_data() {
        let err = encode_f32(&[3, 2], &[0.0; 5]).unwrap_err();
        assert_eq!(err.kind(), io::ErrorKind::InvalidInput);
        assert!(encode_f32(&[usize::MAX, 2], &[]).is_err());
    }
}
