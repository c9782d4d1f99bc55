//! Little-endian numbers read in place from bytes: the views a weight file's tensors are read
//! through ([`LeF32`], [`I16s`], [`LeI64s`], and the int8 kernels' weight and integer
//! parameter views [`I8s`], [`LeI32s`]) and the header's single fields ([`u16_at`],
//! [`u32_at`]).
//!
//! Every number in a weight file is little-endian and may sit at any alignment (a tensor is
//! read where it lies, e.g. in flash), so nothing here casts bytes to wider types except
//! [`LeF32::as_f32s`], which checks alignment first. A view is made once with `new`, which
//! checks that the length is a whole number of elements; after that `len` is exact and a read
//! can only miss past the end. [`I8s`] and [`LeI32s`] are built directly over the bytes of a
//! validated model (their reads return 0 past the end, which a validated model never reaches).
//!
//! ```
//! use agtrl_core::le::{I16s, LeF32, u32_at};
//!
//! let bytes = [0x00, 0x00, 0x80, 0x3f, 0xfe, 0xff]; // 1.0f32, then -2i16
//! assert_eq!(LeF32::new(&bytes[..4]).unwrap().get(0), Some(1.0));
//! assert_eq!(I16s::new(&bytes[4..]).unwrap().get(0), -2);
//! assert!(I16s::new(&bytes[..5]).is_none()); // not a whole number of i16s
//! assert_eq!(u32_at(&bytes, 0), Some(0x3f80_0000));
//! assert_eq!(u32_at(&bytes, 3), None); // past the end
//! ```

/// The parts every view shares: the struct over `&[u8]`, the checked constructor, the length,
/// sub-views and iteration in order.
macro_rules! le_view {
    ($(#[$doc:meta])* $name:ident, $t:ty, $width:literal) => {
        $(#[$doc])*
        #[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
        pub struct $name<'a> {
            bytes: &'a [u8],
        }

        impl<'a> $name<'a> {
            #[doc = concat!("A view over `bytes`; `None` unless the length is a multiple of ", $width, ".")]
            pub const fn new(bytes: &'a [u8]) -> Option<Self> {
                if bytes.len().is_multiple_of($width) {
                    Some(Self { bytes })
                } else {
                    None
                }
            }

            /// Number of values.
            pub const fn len(&self) -> usize {
                self.bytes.len() / $width
            }

            /// `true` when the view holds no values.
            pub const fn is_empty(&self) -> bool {
                self.bytes.is_empty()
            }

            /// The raw little-endian bytes.
            pub const fn as_bytes(&self) -> &'a [u8] {
                self.bytes
            }

            /// Values `start..start + len` as a view, or `None` when out of range.
            pub fn slice(&self, start: usize, len: usize) -> Option<Self> {
                let a = start.checked_mul($width)?;
                let b = a.checked_add(len.checked_mul($width)?)?;
                Some(Self {
                    bytes: self.bytes.get(a..b)?,
                })
            }

            /// The values in order.
            pub fn iter(&self) -> impl ExactSizeIterator<Item = $t> + Clone + 'a {
                self.bytes
                    .chunks_exact($width)
                    .map(|c| <$t>::from_le_bytes(c.try_into().unwrap_or([0; $width])))
            }
        }
    };
}

le_view!(
    /// A borrowed run of little-endian f32 values (weights stay in flash; no alignment needed).
    LeF32,
    f32,
    4
);

impl<'a> LeF32<'a> {
    /// Value `i`, or `None` past the end.
    pub fn get(&self, i: usize) -> Option<f32> {
        let start = i.checked_mul(4)?;
        let b = self.bytes.get(start..start.checked_add(4)?)?;
        Some(f32::from_le_bytes(b.try_into().ok()?))
    }

    /// Consecutive rows of `cols` values (a row-major matrix); empty when `cols` is 0.
    pub fn rows(&self, cols: usize) -> impl Iterator<Item = LeF32<'a>> + 'a {
        let chunk = cols.saturating_mul(4).max(4);
        let bytes = if cols == 0 { &[][..] } else { self.bytes };
        bytes.chunks_exact(chunk).map(|bytes| LeF32 { bytes })
    }

    /// The values as a native `&[f32]`, zero-copy, when the bytes are 4-byte aligned on a
    /// little-endian target (a validated model's tensors are 16-byte aligned within the file,
    /// so a file placed at a 16-byte-aligned address qualifies); `None` otherwise, and then
    /// the byte path ([`LeF32::get`], [`LeF32::iter`]) reads the same values.
    #[inline]
    pub fn as_f32s(&self) -> Option<&'a [f32]> {
        #[cfg(target_endian = "little")]
        {
            bytemuck::try_cast_slice(self.bytes).ok()
        }
        #[cfg(not(target_endian = "little"))]
        {
            None
        }
    }

    /// Value `i`, or `0.0` past the end (for kernels whose indices a validated model keeps in
    /// range).
    #[inline]
    pub fn at(&self, i: usize) -> f32 {
        self.get(i).unwrap_or(0.0)
    }
}

le_view!(
    /// A borrowed run of little-endian `i16` values stored as raw bytes (any alignment): the
    /// int8 model's int16 embedding weights.
    I16s,
    i16,
    2
);

impl I16s<'_> {
    /// Value `i`, or `0` past the end (never reached on a validated model).
    #[inline]
    pub fn get(&self, i: usize) -> i16 {
        let at = i.wrapping_mul(2);
        match at.checked_add(2).and_then(|end| self.bytes.get(at..end)) {
            Some(&[a, b]) => i16::from_le_bytes([a, b]),
            _ => 0,
        }
    }
}

le_view!(
    /// A borrowed run of little-endian `i64` values stored as raw bytes (any alignment): the
    /// int8 model's int64 embedding biases.
    LeI64s,
    i64,
    8
);

impl LeI64s<'_> {
    /// Value `i`, or `0` past the end (never reached on a validated model).
    #[inline]
    pub fn get(&self, i: usize) -> i64 {
        let at = i.wrapping_mul(8);
        match at
            .checked_add(8)
            .and_then(|end| self.bytes.get(at..end))
            .and_then(|b| <[u8; 8]>::try_from(b).ok())
        {
            Some(b) => i64::from_le_bytes(b),
            None => 0,
        }
    }
}

/// A borrowed run of int8 values stored as raw bytes (two's complement).
#[derive(Clone, Copy, Debug, Default)]
pub struct I8s<'a>(pub &'a [u8]);

impl<'a> I8s<'a> {
    /// Number of values.
    #[inline]
    pub fn len(self) -> usize {
        self.0.len()
    }
    /// `true` when empty.
    #[inline]
    pub fn is_empty(self) -> bool {
        self.0.is_empty()
    }
    /// Value `i`, or `0` past the end (never reached on a validated model).
    #[inline]
    pub fn get(self, i: usize) -> i8 {
        self.0.get(i).map_or(0, |b| *b as i8)
    }
    /// Values `start..start + len` as raw bytes (empty when out of range).
    #[inline]
    pub fn window(self, start: usize, len: usize) -> &'a [u8] {
        start
            .checked_add(len)
            .and_then(|end| self.0.get(start..end))
            .unwrap_or(&[])
    }
}

/// A borrowed run of little-endian `i32` values stored as raw bytes (any alignment).
#[derive(Clone, Copy, Debug, Default)]
pub struct LeI32s<'a>(pub &'a [u8]);

impl<'a> LeI32s<'a> {
    /// Number of values.
    #[inline]
    pub fn len(self) -> usize {
        self.0.len() / 4
    }
    /// `true` when empty.
    #[inline]
    pub fn is_empty(self) -> bool {
        self.0.len() < 4
    }
    /// The values as a native `&[i32]`, zero-copy, when the bytes are 4-byte aligned on a
    /// little-endian target (a validated model's tensors are 16-byte aligned within the file);
    /// `None` otherwise.
    #[inline]
    pub fn as_i32s(self) -> Option<&'a [i32]> {
        if cfg!(target_endian = "little") {
            bytemuck::try_cast_slice(self.0).ok()
        } else {
            None
        }
    }

    /// Value `i`, or `0` past the end (never reached on a validated model).
    #[inline]
    pub fn get(self, i: usize) -> i32 {
        let at = i.wrapping_mul(4);
        match at.checked_add(4).and_then(|end| self.0.get(at..end)) {
            Some(&[a, b, c, d]) => i32::from_le_bytes([a, b, c, d]),
            _ => 0,
        }
    }
}

/// The little-endian `u16` at byte offset `at`, or `None` when it does not fit in `bytes`.
pub fn u16_at(bytes: &[u8], at: usize) -> Option<u16> {
    let b = bytes.get(at..at.checked_add(2)?)?;
    Some(u16::from_le_bytes([*b.first()?, *b.get(1)?]))
}

/// The little-endian `u32` at byte offset `at`, or `None` when it does not fit in `bytes`.
pub fn u32_at(bytes: &[u8], at: usize) -> Option<u32> {
    let b = bytes.get(at..at.checked_add(4)?)?;
    Some(u32::from_le_bytes(b.try_into().ok()?))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Hand-encoded values: `-2i16 = 0xfffe`, `-3i64`, `1.5f32 = 0x3fc00000`.
    #[test]
    fn views_read_hand_encoded_values() {
        let i16s = [0xfe, 0xff, 0x05, 0x00];
        let v = I16s::new(&i16s).unwrap();
        assert_eq!((v.len(), v.get(0), v.get(1), v.get(2)), (2, -2, 5, 0));
        assert!(v.iter().eq([-2, 5]));
        assert_eq!(v.slice(1, 1).unwrap().get(0), 5);
        assert!(v.slice(1, 2).is_none());

        let mut i64s = [0xff; 8];
        i64s[0] = 0xfd;
        let v = LeI64s::new(&i64s).unwrap();
        assert_eq!((v.len(), v.get(0), v.get(1)), (1, -3, 0));
        assert!(LeI64s::new(&i64s[..7]).is_none());

        let f = [0x00, 0x00, 0xc0, 0x3f];
        let v = LeF32::new(&f).unwrap();
        assert_eq!((v.get(0), v.get(1), v.at(1)), (Some(1.5), None, 0.0));
        assert!(LeF32::new(&f[..3]).is_none());
        assert!(LeF32::default().is_empty());
    }

    #[test]
    fn header_fields_read_at_offsets() {
        let b = [0x01, 0x02, 0x03, 0x04, 0x05];
        assert_eq!(u16_at(&b, 3), Some(0x0504));
        assert_eq!(u16_at(&b, 4), None);
        assert_eq!(u32_at(&b, 1), Some(0x0504_0302));
        assert_eq!(u32_at(&b, 2), None);
        assert_eq!(u32_at(&b, usize::MAX), None);
    }
}
