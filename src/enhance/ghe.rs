//! Step 3a (SPEC §1): global histogram equalisation of V = max(R, G, B) with hue and
//! saturation kept, i.e. every channel scaled by `V'/V`.
//!
//! Both the equalisation LUT and the per-channel scaling are computed with exact integer
//! rounding (half up), so the result does not depend on float evaluation order.

use image::RgbImage;

/// Histogram of `V = max(R, G, B)` over interleaved RGB samples.
pub fn value_histogram(px: &[u8]) -> [u64; 256] {
    let mut h = [0u64; 256];
    for p in px.chunks_exact(3) {
        h[p[0].max(p[1]).max(p[2]) as usize] += 1;
    }
    h
}

/// The classic equalisation LUT: `i0` = first non-empty bin, `lut[i0] = 0`,
/// `lut[i] = round(255·(cdf[i] − hist[i0]) / (N − hist[i0]))`. A histogram with a single
/// non-empty bin (a constant V) gives the identity, so such an image maps to itself.
/// Bins below `i0` hold no pixels; they map to 0.
pub fn equalisation_lut(hist: &[u64; 256]) -> [u8; 256] {
    let n: u64 = hist.iter().sum();
    let Some(i0) = hist.iter().position(|&c| c > 0) else {
        return std::array::from_fn(|i| i as u8);
    };
    let den = n - hist[i0];
    if den == 0 {
        return std::array::from_fn(|i| i as u8);
    }
    let mut lut = [0u8; 256];
    let mut cdf = 0u64;
    for i in 0..256 {
        cdf += hist[i];
        if i >= i0 {
            let num = cdf - hist[i0];
            // round(255·num/den), half up, in integers: floor((510·num + den) / (2·den)).
            lut[i] = ((510 * u128::from(num) + u128::from(den)) / (2 * u128::from(den))) as u8;
        }
    }
    lut
}

/// One channel scaled by `v_new / v`: `round(c·v_new/v)` half up; 0 when `v` = 0.
/// (`c ≤ v` for a channel of a pixel whose max is `v`, so the result is ≤ `v_new`.)
#[inline]
pub fn scale_channel(c: u8, v: u8, v_new: u8) -> u8 {
    if v == 0 {
        return 0;
    }
    let (c, v, n) = (u32::from(c), u32::from(v), u32::from(v_new));
    ((2 * c * n + v) / (2 * v)).min(255) as u8
}

/// Per-pixel table of step 3a for one image: `table[(v << 8) | c]` = channel `c` of a pixel
/// with max `v`, after equalisation.
pub fn scale_table(lut: &[u8; 256]) -> Vec<u8> {
    let mut t = vec![0u8; 256 * 256];
    for (v, row) in t.chunks_exact_mut(256).enumerate().skip(1) {
        // scale_channel(c, v, n) = floor((2cn + v) / 2v), kept as quotient and remainder while
        // c counts up: no division per entry.
        let (step, den) = (2 * u32::from(lut[v]), 2 * v as u32);
        let (mut q, mut rem) = (0u32, v as u32);
        for slot in row.iter_mut().take(v + 1) {
            while rem >= den {
                rem -= den;
                q += 1;
            }
            *slot = q.min(255) as u8;
            rem += step;
        }
    }
    t
}

/// Length of a [`scale_table`] padded for the vector path: a gather reads 4 bytes at the
/// last entry.
pub const PADDED_TABLE_LEN: usize = 256 * 256 + 3;

/// [`scale_table`] padded to [`PADDED_TABLE_LEN`] (what the row functions run fastest on).
pub fn padded_scale_table(lut: &[u8; 256]) -> Vec<u8> {
    let mut t = scale_table(lut);
    t.resize(PADDED_TABLE_LEN, 0);
    t
}

/// Apply the step-3a table to one row of interleaved RGB.
#[inline]
pub(crate) fn ghe_row(src: &[u8], table: &[u8], out: &mut [u8]) {
    let done = simd::lookup_rows(src, table, out, false);
    ghe_row_scalar(&src[done..], table, &mut out[done..]);
}

pub(crate) fn ghe_row_scalar(src: &[u8], table: &[u8], out: &mut [u8]) {
    for (s, o) in src.chunks_exact(3).zip(out.chunks_exact_mut(3)) {
        let v = (s[0].max(s[1]).max(s[2]) as usize) << 8;
        o[0] = table[v | s[0] as usize];
        o[1] = table[v | s[1] as usize];
        o[2] = table[v | s[2] as usize];
    }
}

/// The AVX-512 form of the per-pixel table lookup `table[(max(R, G, B) << 8) | C]`.
pub(crate) mod simd {
    /// Runs the lookup over the whole 16-pixel groups of `src` where the CPU has AVX-512
    /// F/BW/VBMI and `table` is padded; writes the looked-up value (or, with `fuse`, its
    /// rounded-up mean with what `out` holds) and returns how many samples it did (0 when
    /// it cannot run). The caller finishes the rest with the scalar loop.
    #[inline]
    pub(crate) fn lookup_rows(src: &[u8], table: &[u8], out: &mut [u8], fuse: bool) -> usize {
        #[cfg(target_arch = "x86_64")]
        if table.len() >= super::PADDED_TABLE_LEN
            && std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512bw")
            && std::arch::is_x86_feature_detected!("avx512vbmi")
        {
            // SAFETY: the CPU features were checked just above and the table is padded.
            return unsafe {
                if fuse {
                    lookup_avx512::<true>(src, table, out)
                } else {
                    lookup_avx512::<false>(src, table, out)
                }
            };
        }
        let _ = (src, table, out, fuse);
        0
    }

    /// `PICK[k][j]` = byte `k` of the pixel that byte `j` belongs to (`j < 48`).
    #[cfg(target_arch = "x86_64")]
    const PICK: [[u8; 64]; 3] = [pick(0), pick(1), pick(2)];

    #[cfg(target_arch = "x86_64")]
    const fn pick(k: usize) -> [u8; 64] {
        let mut b = [0u8; 64];
        let mut j = 0;
        while j < 48 {
            b[j] = (3 * (j / 3) + k) as u8;
            j += 1;
        }
        b
    }

    /// # Safety
    /// The CPU must have AVX-512 F/BW/VBMI, and `table.len() >= PADDED_TABLE_LEN`.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
    unsafe fn lookup_avx512<const FUSE: bool>(src: &[u8], table: &[u8], out: &mut [u8]) -> usize {
        use std::arch::x86_64::*;
        const MASK48: u64 = (1 << 48) - 1;
        let n = src.len().min(out.len()) / 48 * 48;
        let pick = PICK.map(|p| unsafe { _mm512_loadu_si512(p.as_ptr().cast()) });
        let base = table.as_ptr().cast::<i32>();
        let mut i = 0;
        while i < n {
            // SAFETY (whole loop): i + 48 ≤ n ≤ both lengths and the masks cover 48 bytes;
            // gather offsets are (v << 8) | c ≤ 65 535, and 4 bytes from there lie within the
            // padded table.
            unsafe {
                let x = _mm512_maskz_loadu_epi8(MASK48, src.as_ptr().add(i).cast());
                // Every byte lane gets V = max(R, G, B) of its own pixel.
                let v = _mm512_max_epu8(
                    _mm512_max_epu8(
                        _mm512_permutexvar_epi8(pick[0], x),
                        _mm512_permutexvar_epi8(pick[1], x),
                    ),
                    _mm512_permutexvar_epi8(pick[2], x),
                );
                let look = |v: __m128i, c: __m128i| {
                    let idx = _mm512_or_si512(
                        _mm512_slli_epi32::<8>(_mm512_cvtepu8_epi32(v)),
                        _mm512_cvtepu8_epi32(c),
                    );
                    // Truncating each dword to its low byte is the table entry.
                    _mm512_cvtepi32_epi8(_mm512_i32gather_epi32::<1>(idx, base))
                };
                let t0 = look(_mm512_castsi512_si128(v), _mm512_castsi512_si128(x));
                let t1 = look(
                    _mm512_extracti32x4_epi32::<1>(v),
                    _mm512_extracti32x4_epi32::<1>(x),
                );
                let t2 = look(
                    _mm512_extracti32x4_epi32::<2>(v),
                    _mm512_extracti32x4_epi32::<2>(x),
                );
                let mut t = _mm512_inserti32x4::<2>(
                    _mm512_inserti32x4::<1>(_mm512_castsi128_si512(t0), t1),
                    t2,
                );
                if FUSE {
                    // vpavgb is (a + b + 1) >> 1, the fusion rule.
                    let u = _mm512_maskz_loadu_epi8(MASK48, out.as_ptr().add(i).cast());
                    t = _mm512_avg_epu8(t, u);
                }
                _mm512_mask_storeu_epi8(out.as_mut_ptr().add(i).cast(), MASK48, t);
            }
            i += 48;
        }
        n
    }
}

/// Step 3a alone, on `img` taken as the step-2 image.
pub fn ghe(img: &RgbImage) -> RgbImage {
    let table = padded_scale_table(&equalisation_lut(&value_histogram(img.as_raw())));
    let mut out = vec![0u8; img.as_raw().len()];
    ghe_row(img.as_raw(), &table, &mut out);
    RgbImage::from_raw(img.width(), img.height(), out).expect("same dimensions")
}
