//! `Mask`: the 20-bit set of SMA actuators, one bit per spring.
//!
//! This module owns the numbering of the SMAs (bit `i` = SMA `i` = limb `i / 4`,
//! spring `i % 4`) and the bit arithmetic; it must not know what an ON bit means
//! to the robot (leases and limits live in the onboard crate).

use core::fmt;
use core::ops::{BitAnd, BitOr, Not};

/// Number of SMA actuators on PATRICK: five limbs with four springs each.
pub const SMA_COUNT: usize = 20;
/// Number of limbs.
pub const LIMB_COUNT: usize = 5;
/// Number of SMA springs per limb.
pub const SPRINGS_PER_LIMB: usize = 4;

/// A set of SMAs, one bit each; bits 20..=31 are always zero.
///
/// Bit `i` is SMA `i`, which is spring `i % 4` of limb `i / 4`. On the wire a
/// mask is a little-endian `u32` whose top 12 bits must be zero (a frame with
/// any of them set is rejected as malformed).
#[derive(Clone, Copy, PartialEq, Eq, Hash, Default, PartialOrd, Ord)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(try_from = "u32", into = "u32"))]
pub struct Mask(u32);

/// A `u32` with bits at or above [`SMA_COUNT`] set was offered as a [`Mask`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MaskOutOfRange(pub u32);

impl fmt::Display for MaskOutOfRange {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "mask {:#010x} has bits above SMA {} set (valid bits: 0x000fffff)",
            self.0,
            SMA_COUNT - 1
        )
    }
}

impl Mask {
    /// The bits that may be set.
    pub const VALID_BITS: u32 = (1 << SMA_COUNT) - 1;
    /// No SMA.
    pub const EMPTY: Mask = Mask(0);
    /// All 20 SMAs.
    pub const ALL: Mask = Mask(Self::VALID_BITS);

    /// The mask with exactly these bits, or `None` if a bit at or above 20 is set.
    pub const fn from_bits(bits: u32) -> Option<Mask> {
        if bits & !Self::VALID_BITS == 0 {
            Some(Mask(bits))
        } else {
            None
        }
    }

    /// The mask with these bits, bits at or above 20 dropped.
    pub const fn from_bits_truncate(bits: u32) -> Mask {
        Mask(bits & Self::VALID_BITS)
    }

    /// The raw bits (bit `i` = SMA `i`).
    pub const fn bits(self) -> u32 {
        self.0
    }

    /// The mask holding only SMA `index`, or `None` if `index >= 20`.
    pub const fn single(index: usize) -> Option<Mask> {
        if index < SMA_COUNT {
            Some(Mask(1 << index))
        } else {
            None
        }
    }

    /// The SMA index of spring `spring` on limb `limb` (`limb * 4 + spring`), or
    /// `None` if either is out of range.
    pub const fn sma_index(limb: usize, spring: usize) -> Option<usize> {
        if limb < LIMB_COUNT && spring < SPRINGS_PER_LIMB {
            Some(limb * SPRINGS_PER_LIMB + spring)
        } else {
            None
        }
    }

    /// All four springs of `limb`, or `None` if `limb >= 5`.
    pub const fn limb(limb: usize) -> Option<Mask> {
        if limb < LIMB_COUNT {
            Some(Mask(0b1111 << (limb * SPRINGS_PER_LIMB)))
        } else {
            None
        }
    }

    /// Whether SMA `index` is in the set (false for `index >= 20`).
    pub const fn contains(self, index: usize) -> bool {
        index < SMA_COUNT && self.0 & (1 << index) != 0
    }

    /// This mask with SMA `index` added (unchanged if `index >= 20`).
    #[must_use]
    pub const fn with(self, index: usize) -> Mask {
        if index < SMA_COUNT {
            Mask(self.0 | (1 << index))
        } else {
            self
        }
    }

    /// This mask with SMA `index` removed.
    #[must_use]
    pub const fn without(self, index: usize) -> Mask {
        if index < SMA_COUNT {
            Mask(self.0 & !(1 << index))
        } else {
            self
        }
    }

    /// Sets or clears SMA `index` in place (ignored if `index >= 20`).
    pub fn set(&mut self, index: usize, on: bool) {
        *self = if on {
            self.with(index)
        } else {
            self.without(index)
        };
    }

    /// Number of SMAs in the set.
    pub const fn count(self) -> u32 {
        self.0.count_ones()
    }

    /// Whether no SMA is in the set.
    pub const fn is_empty(self) -> bool {
        self.0 == 0
    }

    /// SMAs in either set.
    #[must_use]
    pub const fn union(self, other: Mask) -> Mask {
        Mask(self.0 | other.0)
    }

    /// SMAs in both sets.
    #[must_use]
    pub const fn intersection(self, other: Mask) -> Mask {
        Mask(self.0 & other.0)
    }

    /// SMAs in `self` but not in `other`.
    #[must_use]
    pub const fn difference(self, other: Mask) -> Mask {
        Mask(self.0 & !other.0)
    }

    /// Whether every SMA of `self` is also in `other`.
    pub const fn is_subset(self, other: Mask) -> bool {
        self.0 & !other.0 == 0
    }

    /// The SMA indices in the set, lowest first.
    pub fn iter(self) -> MaskIter {
        MaskIter(self.0)
    }
}

/// Iterator over the SMA indices of a [`Mask`], lowest first.
#[derive(Clone, Debug)]
pub struct MaskIter(u32);

impl Iterator for MaskIter {
    type Item = usize;
    fn next(&mut self) -> Option<usize> {
        if self.0 == 0 {
            return None;
        }
        let i = self.0.trailing_zeros() as usize;
        self.0 &= self.0 - 1;
        Some(i)
    }
    fn size_hint(&self) -> (usize, Option<usize>) {
        let n = self.0.count_ones() as usize;
        (n, Some(n))
    }
}

impl ExactSizeIterator for MaskIter {}

impl IntoIterator for Mask {
    type Item = usize;
    type IntoIter = MaskIter;
    fn into_iter(self) -> MaskIter {
        self.iter()
    }
}

impl FromIterator<usize> for Mask {
    /// Collects SMA indices; indices `>= 20` are ignored.
    fn from_iter<I: IntoIterator<Item = usize>>(iter: I) -> Mask {
        iter.into_iter().fold(Mask::EMPTY, Mask::with)
    }
}

impl TryFrom<u32> for Mask {
    type Error = MaskOutOfRange;
    fn try_from(bits: u32) -> Result<Mask, MaskOutOfRange> {
        Mask::from_bits(bits).ok_or(MaskOutOfRange(bits))
    }
}

impl From<Mask> for u32 {
    fn from(m: Mask) -> u32 {
        m.0
    }
}

impl BitOr for Mask {
    type Output = Mask;
    fn bitor(self, rhs: Mask) -> Mask {
        self.union(rhs)
    }
}

impl BitAnd for Mask {
    type Output = Mask;
    fn bitand(self, rhs: Mask) -> Mask {
        self.intersection(rhs)
    }
}

impl Not for Mask {
    type Output = Mask;
    /// The complement within the 20 valid bits.
    fn not(self) -> Mask {
        Mask(!self.0 & Self::VALID_BITS)
    }
}

impl fmt::Debug for Mask {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Mask({:#07x})", self.0)
    }
}

impl fmt::Display for Mask {
    /// Limb groups, SMA 0 first: `1000.0000.0000.0000.0001` has SMAs 0 and 19 on.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for i in 0..SMA_COUNT {
            if i > 0 && i % SPRINGS_PER_LIMB == 0 {
                f.write_str(".")?;
            }
            f.write_str(if self.contains(i) { "1" } else { "0" })?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bits_outside_twenty_are_rejected() {
        assert_eq!(Mask::from_bits(1 << 20), None);
        assert_eq!(Mask::from_bits(0xfffff), Some(Mask::ALL));
        assert_eq!(Mask::from_bits_truncate(u32::MAX), Mask::ALL);
        assert!(Mask::try_from(0x8000_0000).is_err());
    }

    #[test]
    fn helpers_agree() {
        let m = Mask::EMPTY.with(0).with(19).with(25);
        assert_eq!(m.bits(), 0x80001);
        assert_eq!(m.count(), 2);
        assert!(m.contains(19) && !m.contains(20) && !m.contains(1));
        assert_eq!(m.iter().collect::<Vec<_>>(), vec![0, 19]);
        assert_eq!(m.without(0), Mask::single(19).unwrap());
        assert_eq!(Mask::limb(4).unwrap().bits(), 0xf0000);
        assert_eq!(Mask::sma_index(2, 3), Some(11));
        assert_eq!(Mask::sma_index(5, 0), None);
        assert_eq!(!Mask::EMPTY, Mask::ALL);
        assert_eq!([1usize, 2, 30].into_iter().collect::<Mask>().bits(), 0b110);
        assert_eq!(format!("{m}"), "1000.0000.0000.0000.0001");
        let mut n = Mask::EMPTY;
        n.set(3, true);
        assert!(n.is_subset(Mask::limb(0).unwrap()));
        n.set(3, false);
        assert!(n.is_empty());
    }

    #[test]
    fn an_out_of_range_mask_names_its_bits_and_the_valid_ones() {
        assert_eq!(
            MaskOutOfRange(0x0010_0001).to_string(),
            "mask 0x00100001 has bits above SMA 19 set (valid bits: 0x000fffff)"
        );
    }

    #[test]
    fn every_helper_at_the_edge_of_the_twenty_smas() {
        assert_eq!(Mask::VALID_BITS, 0x000f_ffff);
        assert_eq!(Mask::single(19).map(Mask::bits), Some(1 << 19));
        assert_eq!(Mask::single(20), None);
        assert_eq!(Mask::sma_index(4, 3), Some(19));
        assert_eq!(Mask::sma_index(0, 4), None);
        assert_eq!(Mask::sma_index(1, 2), Some(6));
        assert_eq!(Mask::limb(0).map(Mask::bits), Some(0b1111));
        assert_eq!(Mask::limb(5), None);
        assert!(Mask::ALL.contains(19) && !Mask::ALL.contains(20));
        assert!(Mask::ALL.contains(0) && !Mask::EMPTY.contains(0));
        assert_eq!(Mask::EMPTY.with(20), Mask::EMPTY);
        assert_eq!(Mask::ALL.without(20), Mask::ALL);
        assert_eq!(Mask::ALL.without(19).bits(), 0x7ffff);
        assert_eq!(Mask::ALL.without(0).bits(), 0xffffe);
        let a = Mask::from_bits_truncate(0b1100);
        let b = Mask::from_bits_truncate(0b1010);
        assert_eq!(a.union(b).bits(), 0b1110);
        assert_eq!((a | b).bits(), 0b1110);
        assert_eq!(a.intersection(b).bits(), 0b1000);
        assert_eq!((a & b).bits(), 0b1000);
        assert_eq!(a.difference(b).bits(), 0b0100);
        assert!(!a.is_subset(b) && a.intersection(b).is_subset(a));
        assert!(Mask::EMPTY.is_subset(Mask::EMPTY) && !Mask::ALL.is_subset(a));
        assert_eq!((!a).bits(), 0xffff3);
        assert_eq!(u32::from(a), 0b1100);
        assert_eq!(Mask::try_from(0b1100), Ok(a));
        assert_eq!(Mask::try_from(1 << 20), Err(MaskOutOfRange(1 << 20)));
        let it = b.iter();
        assert_eq!(it.size_hint(), (2, Some(2)));
        assert_eq!(it.len(), 2);
        assert_eq!(b.into_iter().collect::<Vec<_>>(), vec![1, 3]);
        assert_eq!(Mask::ALL.iter().count(), 20);
        assert_eq!(format!("{:?}", a), "Mask(0x0000c)");
        assert_eq!(
            format!("{}", Mask::limb(1).unwrap()),
            "0000.1111.0000.0000.0000"
        );
        assert!(!a.is_empty() && Mask::EMPTY.is_empty());
        assert_eq!(Mask::ALL.count(), 20);
        // Adding an SMA already in the set keeps it; set() adds and removes.
        assert_eq!(a.with(2), a);
        assert_eq!(a.with(0).bits(), 0b1101);
        let mut n = a;
        n.set(0, true);
        n.set(3, false);
        assert_eq!(n.bits(), 0b0101);
        n.set(0, true);
        assert_eq!(n.bits(), 0b0101);
    }
}
