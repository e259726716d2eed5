//! The branch-free, division-free prefilter of the colour test: a superset of every
//! class's test, run over whole RGB rows with contiguous `u8` arithmetic (portable code,
//! compiled also for AVX2 and AVX-512BW and picked at run time), and the scan of its
//! flags for the pixels to test exactly.

use super::classes::IntClass;

/// A cheap, division-free superset of the classes' colour tests: value at least the
/// smallest `min_value` and chroma c = max − min at least max >> `shift`, with 2^−shift
/// no larger than the smallest saturation threshold. Every pixel of any class passes it
/// (and almost no background pixel does); the exact test follows on those that pass.
#[derive(Debug, Clone, Copy)]
pub(super) struct Prefilter {
    pub(super) shift: u32,
    pub(super) min_value: u8,
    /// The build of [`Prefilter::test_row`] to run.
    pub(super) simd: Simd,
}

/// Byte masks of the pixel starts (byte offsets ≡ 0 mod 3) in an 8-byte word whose
/// first byte has offset ≡ `o` mod 3, indexed by o.
const PIXEL_START_MASKS: [u64; 3] = {
    let mut m = [0u64; 3];
    let mut o = 0;
    while o < 3 {
        let mut k = 0;
        while k < 8 {
            if (o + k) % 3 == 0 {
                m[o] |= 0xFF << (8 * k);
            }
            k += 1;
        }
        o += 1;
    }
    m
};

impl Prefilter {
    pub(super) fn new(classes: &[IntClass]) -> Self {
        let sat256 = classes.iter().map(|c| c.sat256).min().unwrap_or(0).clamp(0, 256);
        // Smallest shift with sat256 · 2^shift ≥ 256: then c·256 ≥ sat256·max implies
        // c ≥ max / 2^shift ≥ max >> shift.
        let shift = (0..8).find(|&k| sat256 << k >= 256).unwrap_or(8);
        Self {
            shift,
            min_value: classes.iter().map(|c| c.min_value).min().unwrap_or(0).clamp(0, 255) as u8,
            simd: Simd::detect(),
        }
    }

    /// Whether a pixel may belong to a class.
    #[inline(always)]
    pub(super) fn test(&self, r: u8, g: u8, b: u8) -> bool {
        let max = r.max(g).max(b);
        let min = r.min(g).min(b);
        let c = max - min;
        max >= self.min_value && c >= ((max as u32) >> self.shift) as u8
    }

    /// [`Prefilter::test`] at every byte offset i of an RGB row, on the bytes i, i + 1,
    /// i + 2, into `flags` (length ≥ row length − 2): contiguous u8 arithmetic, which the
    /// compiler vectorises. The offsets 3x are the pixels; the others are ignored.
    /// Returns whether any flag was set (a row without one needs no scan).
    #[inline]
    pub(super) fn test_row(&self, row: &[u8], flags: &mut [u8]) -> bool {
        #[cfg(target_arch = "x86_64")]
        match self.simd {
            // SAFETY: the CPU supports AVX-512BW (checked at run time in `Simd::detect`).
            Simd::Avx512 => return unsafe { test_row_avx512(self, row, flags) },
            // SAFETY: the CPU supports AVX2 (checked at run time in `Simd::detect`).
            Simd::Avx2 => return unsafe { test_row_avx2(self, row, flags) },
            Simd::Portable => {}
        }
        self.test_row_portable(row, flags)
    }

    /// The row test with the shift as a constant (a u8 shift by a constant vectorises
    /// without widening to u16).
    #[inline(always)]
    fn test_row_portable(&self, row: &[u8], flags: &mut [u8]) -> bool {
        match self.shift {
            0 => self.test_row_k::<0>(row, flags),
            1 => self.test_row_k::<1>(row, flags),
            2 => self.test_row_k::<2>(row, flags),
            3 => self.test_row_k::<3>(row, flags),
            4 => self.test_row_k::<4>(row, flags),
            5 => self.test_row_k::<5>(row, flags),
            6 => self.test_row_k::<6>(row, flags),
            7 => self.test_row_k::<7>(row, flags),
            _ => self.test_row_k::<8>(row, flags),
        }
    }

    #[inline(always)]
    fn test_row_k<const K: u32>(&self, row: &[u8], flags: &mut [u8]) -> bool {
        let minv = self.min_value;
        let one = |a: u8, b: u8, c: u8| {
            let max = a.max(b).max(c);
            let min = a.min(b).min(c);
            // `max >> K` (K ≤ 8; a u8 shift by 8 would overflow).
            let need = if K >= 8 { 0 } else { max >> (K & 7) };
            ((max >= minv) & (max - min >= need)) as u8
        };
        let n = row.len().saturating_sub(2).min(flags.len());
        // Blocks of B offsets with fixed-size arrays, so that the loop has no bounds
        // checks and vectorises.
        const B: usize = 64;
        let mut i = 0;
        let mut any = 0u8;
        while i + B + 2 <= row.len() && i + B <= n {
            let Ok(win) = <&[u8; B + 2]>::try_from(&row[i..i + B + 2]) else {
                break;
            };
            let Ok(out) = <&mut [u8; B]>::try_from(&mut flags[i..i + B]) else {
                break;
            };
            let mut acc = 0u8;
            for k in 0..B {
                out[k] = one(win[k], win[k + 1], win[k + 2]);
                acc |= out[k];
            }
            any |= acc;
            i += B;
        }
        while i < n {
            flags[i] = one(row[i], row[i + 1], row[i + 2]);
            any |= flags[i];
            i += 1;
        }
        any != 0
    }
}

/// Which build of [`Prefilter::test_row`] the CPU can run (ordered: each needs more of
/// the CPU than the one before).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub(super) enum Simd {
    Portable,
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    Avx2,
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    Avx512,
}

impl Simd {
    /// The best build for this CPU (feature detection is cached by the standard library).
    pub(super) fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512bw") {
                return Simd::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                return Simd::Avx2;
            }
        }
        Simd::Portable
    }
}

/// [`Prefilter::test_row`]'s portable code compiled for AVX2 (32 bytes per operation).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn test_row_avx2(pre: &Prefilter, row: &[u8], flags: &mut [u8]) -> bool {
    pre.test_row_portable(row, flags)
}

/// [`Prefilter::test_row`]'s portable code compiled for AVX-512BW (64 bytes per
/// operation).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw")]
fn test_row_avx512(pre: &Prefilter, row: &[u8], flags: &mut [u8]) -> bool {
    pre.test_row_portable(row, flags)
}

/// Calls `f(x)` for each pixel x whose flag (at byte offset 3x, see
/// [`Prefilter::test_row`]) is set, in increasing order.
#[inline]
pub(super) fn for_each_flagged_pixel(flags: &[u8], width: usize, mut f: impl FnMut(usize)) {
    let flags = &flags[..flags.len().min(3 * width)];
    let mut chunks = flags.chunks_exact(8);
    let mut base = 0usize;
    for chunk in &mut chunks {
        let word = u64::from_le_bytes([
            chunk[0], chunk[1], chunk[2], chunk[3], chunk[4], chunk[5], chunk[6], chunk[7],
        ]);
        let mut word = word & PIXEL_START_MASKS[base % 3];
        while word != 0 {
            let k = (word.trailing_zeros() / 8) as usize;
            f((base + k) / 3);
            word &= !(0xFFu64 << (8 * k));
        }
        base += 8;
    }
    for (k, &v) in chunks.remainder().iter().enumerate() {
        if v != 0 && (base + k).is_multiple_of(3) {
            f((base + k) / 3);
        }
    }
}
