//! Minimal writer of NumPy `.npy` files (format 1.0, little-endian, C order): what
//! `denkf extract` hands the Python training side, readable with `numpy.load`.

use std::io::Write;
use std::path::Path;

use anyhow::Context;

/// An element type `.npy` knows.
pub trait NpyElement: Copy {
    /// The dtype descriptor, e.g. `<f4`.
    const DESCR: &'static str;
    /// Appends the little-endian bytes.
    fn put(self, out: &mut Vec<u8>);
}

macro_rules! npy_element {
    ($t:ty, $d:literal) => {
        impl NpyElement for $t {
            const DESCR: &'static str = $d;
            fn put(self, out: &mut Vec<u8>) {
                out.extend_from_slice(&self.to_le_bytes());
            }
        }
    };
}
npy_element!(f32, "<f4");
npy_element!(f64, "<f8");
npy_element!(i64, "<i8");
npy_element!(u8, "|u1");

/// The bytes of a `.npy` file holding `values` with `shape` (row-major).
pub fn npy_bytes<T: NpyElement>(shape: &[usize], values: &[T]) -> Vec<u8> {
    debug_assert_eq!(shape.iter().product::<usize>(), values.len());
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape_text = match dims.len() {
        1 => format!("({},)", dims[0]),
        _ => format!("({})", dims.join(", ")),
    };
    let mut header = format!(
        "{{'descr': '{}', 'fortran_order': False, 'shape': {shape_text}, }}",
        T::DESCR
    );
    // Magic (6) + version (2) + header length (2) + header, padded to 64 bytes, ending in \n.
    let unpadded = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - unpadded % 64) % 64));
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + values.len() * 8);
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for v in values {
        v.put(&mut out);
    }
    out
}

/// Writes `values` with `shape` to `path`.
pub fn write_npy<T: NpyElement>(path: &Path, shape: &[usize], values: &[T]) -> anyhow::Result<()> {
    let mut f =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    f.write_all(&npy_bytes(shape, values))
        .with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_header_is_padded_to_64_bytes() {
        let b = npy_bytes(&[2, 3], &[0f32; 6]);
        let header_len = u16::from_le_bytes([b[8], b[9]]) as usize;
        assert_eq!((10 + header_len) % 64, 0);
        assert_eq!(b[10 + header_len - 1], b'\n');
        assert_eq!(b.len(), 10 + header_len + 24);
        let text = std::str::from_utf8(&b[10..10 + header_len]).unwrap();
        assert!(
            text.contains("'shape': (2, 3)") && text.contains("<f4"),
            "{text}"
        );
        let one = npy_bytes(&[4], &[1u8, 2, 3, 4]);
        assert!(std::str::from_utf8(&one[10..74]).unwrap().contains("(4,)"));
    }
}
