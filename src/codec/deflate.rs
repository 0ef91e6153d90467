//! PNG image data (the zlib stream of an `IDAT` chunk): every row Paeth-filtered, then a
//! DEFLATE encoder made for filtered image bytes, run on row bands in parallel.
//!
//! Why hand-written: the response path's PNG outputs (colour map, png16, `/enhance`) spent
//! most of their time in `fdeflate`'s single pass, and a faster general deflate does not
//! exist here (zlib-rs at level 1 took 2.3× `fdeflate`'s time on our colour maps, and was
//! larger). `fdeflate` cannot be split either: it writes one final block with no way to join
//! streams. This encoder keeps `fdeflate`'s model (literals plus runs of zero bytes, the only
//! matches that filtered image rows have in any number) and adds three things:
//!
//! - **a Huffman code per band** from a sample of that band's own bytes (every fourth row),
//!   instead of one fixed table, so files come out smaller;
//! - **two literals per table lookup**: a 65 536-entry table holds the joined code of every
//!   byte pair (codes are limited to 12 bits, so a pair fits in 24);
//! - **row bands in parallel** (rayon), each a complete dynamic block closed by an empty
//!   stored block, the way `pigz` joins its pieces, so the bands form one zlib stream; the
//!   Adler-32 is combined from the bands' own.
//!
//! Every block is standard DEFLATE (RFC 1951); the tests read the output back with two
//! independent inflaters.

use rayon::prelude::*;

/// Bands hold at least this many filtered bytes: below it the per-band Huffman header and
/// the task hand-off cost more than splitting saves.
const BAND_MIN_BYTES: usize = 1 << 20;
/// Longest literal/length code: a pair of literals then fits in 24 bits of a table entry.
const MAX_CODE_BITS: u8 = 12;
/// Longest code of the code-length alphabet (RFC 1951 §3.2.7).
const MAX_CODE_LENGTH_BITS: u8 = 7;
/// Upper bound of a block header (≈ 170 bytes) and of a block's closing bits.
const HEADER_BYTES: usize = 512;
/// One sampled row in this many feeds the band's symbol counts.
const SAMPLE_EVERY: usize = 4;
/// Literal/length alphabet used: 256 literals, end of block, the 29 length codes.
const LITLEN_SYMBOLS: usize = 286;
const END_OF_BLOCK: usize = 256;
/// PNG filter type byte of a Paeth row.
const PAETH: u8 = 4;
/// Order in which the code-length code's lengths are sent (RFC 1951 §3.2.7).
const CODE_LENGTH_ORDER: [usize; 19] = [
    16, 17, 18, 0, 8, 7, 9, 6, 10, 5, 11, 4, 12, 3, 13, 2, 14, 1, 15,
];

/// The zlib stream of an image of `height` rows of `stride` bytes (`bpp` bytes per pixel),
/// every row Paeth-filtered, as PNG's `IDAT` data. `fill(y, out)` writes raw row `y` into
/// `out`, so callers that compute their pixels (a colour map, png16 levels) never hold the
/// whole raw image: rows are made, filtered and compressed while they are in cache.
pub(crate) fn paeth_zlib<F>(height: usize, stride: usize, bpp: usize, fill: F) -> Vec<u8>
where
    F: Fn(usize, &mut [u8]) + Sync,
{
    assert!(stride > 0 && bpp > 0);
    let filtered_len = height * (stride + 1);
    let bands = (filtered_len / BAND_MIN_BYTES).clamp(1, rayon::current_num_threads().max(1));
    paeth_zlib_in_bands(height, stride, bpp, &fill, bands)
}

/// [`paeth_zlib`] with the rows cut into `bands` bands (at most one per row).
fn paeth_zlib_in_bands<F>(
    height: usize,
    stride: usize,
    bpp: usize,
    fill: &F,
    bands: usize,
) -> Vec<u8>
where
    F: Fn(usize, &mut [u8]) + Sync,
{
    let bands = bands.clamp(1, height.max(1));
    let band = |b: usize| {
        let (r0, r1) = (height * b / bands, height * (b + 1) / bands);
        encode_band(fill, stride, bpp, r0..r1, b + 1 == bands)
    };
    // One band stays on the calling thread (the request's own pool worker).
    let parts: Vec<Band> = if bands == 1 {
        vec![band(0)]
    } else {
        (0..bands).into_par_iter().map(band).collect()
    };
    let mut out = Vec::with_capacity(parts.iter().map(|p| p.deflate.len()).sum::<usize>() + 6);
    // CMF 0x78 (deflate, 32 KiB window), FLG 0x01: "fastest" level, check bits valid.
    out.extend_from_slice(&[0x78, 0x01]);
    let mut adler = 1u32;
    for p in &parts {
        out.extend_from_slice(&p.deflate);
        adler = adler32_combine(adler, p.adler, p.len);
    }
    out.extend_from_slice(&adler.to_be_bytes());
    out
}

/// One band's DEFLATE blocks and the Adler-32 of its filtered bytes.
struct Band {
    deflate: Vec<u8>,
    adler: u32,
    len: usize,
}

/// Filter and encode rows `band` as one dynamic block (a row at a time, so the filtered bytes
/// never exist as a whole), closed by an empty stored block unless it is the `last` band.
fn encode_band<F>(
    fill: &F,
    stride: usize,
    bpp: usize,
    band: std::ops::Range<usize>,
    last: bool,
) -> Band
where
    F: Fn(usize, &mut [u8]) + Sync,
{
    let row_len = stride + 1;
    let mut row = vec![PAETH; row_len];
    let (mut cur, mut prev) = (vec![0u8; stride], vec![0u8; stride]);
    let mut counts = Counts::new();
    for y in band.clone().step_by(SAMPLE_EVERY) {
        fill(y, &mut cur);
        if y > 0 {
            fill(y - 1, &mut prev);
        }
        paeth_row(&mut row[1..], &cur, (y > 0).then_some(&prev[..]), bpp);
        tokenize(&row, &mut counts);
    }
    let code = Code::new(&counts.total());
    let mut w = BitWriter::default();
    w.reserve(HEADER_BYTES);
    code.write_header(&mut w, last);
    let mut adler = simd_adler32::Adler32::new();
    if band.start > 0 {
        fill(band.start - 1, &mut prev);
    }
    for y in band.clone() {
        fill(y, &mut cur);
        paeth_row(&mut row[1..], &cur, (y > 0).then_some(&prev[..]), bpp);
        std::mem::swap(&mut cur, &mut prev);
        adler.write(&row);
        // At most 12 bits a byte.
        w.reserve(row_len + row_len / 2);
        tokenize(
            &row,
            &mut Emit {
                w: &mut w,
                code: &code,
            },
        );
    }
    w.reserve(HEADER_BYTES);
    w.put(
        code.codes[END_OF_BLOCK].into(),
        code.lengths[END_OF_BLOCK].into(),
    );
    w.flush();
    if !last {
        // Empty stored block: ends on a byte boundary, so the next band's block follows.
        w.put(0, 3);
        w.align();
        w.put(0xFFFF_0000, 32);
        w.flush();
    }
    w.align();
    Band {
        deflate: w.finish(),
        adler: adler.finish(),
        len: band.len() * row_len,
    }
}

/// Paeth-filter one row: `out[x] = cur[x] − paeth(left, up, up-left)` (PNG spec §9.4), with
/// zeros outside the image.
#[multiversion::multiversion(targets("x86_64+avx2"))]
fn paeth_row(out: &mut [u8], cur: &[u8], prev: Option<&[u8]>, bpp: usize) {
    let n = cur.len();
    let bpp = bpp.min(n);
    match prev {
        None => {
            // Up and up-left are zero: the predictor is the left neighbour.
            out[..bpp].copy_from_slice(&cur[..bpp]);
            for ((o, &x), &a) in out[bpp..].iter_mut().zip(&cur[bpp..]).zip(&cur[..n - bpp]) {
                *o = x.wrapping_sub(a);
            }
        }
        Some(prev) => {
            // Left and up-left are zero: the predictor is the pixel above.
            for ((o, &x), &b) in out[..bpp].iter_mut().zip(&cur[..bpp]).zip(&prev[..bpp]) {
                *o = x.wrapping_sub(b);
            }
            let it = out[bpp..]
                .iter_mut()
                .zip(&cur[bpp..])
                .zip(&cur[..n - bpp])
                .zip(&prev[bpp..])
                .zip(&prev[..n - bpp]);
            for ((((o, &x), &a), &b), &c) in it {
                *o = x.wrapping_sub(paeth(a, b, c));
            }
        }
    }
}

/// The Paeth predictor in branch-free form (the spec's tie order: left, up, up-left).
#[inline(always)]
fn paeth(a: u8, b: u8, c: u8) -> u8 {
    let (a16, b16, c16) = (i16::from(a), i16::from(b), i16::from(c));
    let pa = (b16 - c16).abs();
    let pb = (a16 - c16).abs();
    let pc = (a16 + b16 - 2 * c16).abs();
    let b_or_c = if pb <= pc { b } else { c };
    if pa <= pb && pa <= pc { a } else { b_or_c }
}

/// Where [`tokenize`] sends the symbols: counted for the code, or written.
trait Sink {
    fn literal(&mut self, b: u8);
    /// Eight literals, the bytes of `w` in little-endian order.
    fn literals8(&mut self, w: u64);
    /// A match of `len` (3..=258) at distance 1.
    fn run_match(&mut self, len: usize);
}

/// Cut filtered bytes into literals and runs of zeros. The same function counts and writes,
/// so the code always has a length for every symbol that is written.
///
/// Runs are whole 8-byte words of zeros; any other word goes out as eight literals, its zero
/// bytes included (a bit or two each), so that almost every word takes the two-lookup path.
#[inline(always)]
fn tokenize<S: Sink>(data: &[u8], sink: &mut S) {
    let mut zeros = 0usize;
    // Whether the byte before the run is a zero, which a distance-1 match can then copy.
    let mut after_zero = false;
    let mut words = data.chunks_exact(8);
    for chunk in &mut words {
        let w = u64::from_le_bytes(chunk.try_into().expect("8 bytes"));
        if w == 0 {
            zeros += 8;
            continue;
        }
        if zeros > 0 {
            zero_run(sink, zeros, after_zero);
            zeros = 0;
        }
        sink.literals8(w);
        after_zero = w >> 56 == 0;
    }
    zero_run(sink, zeros, after_zero);
    for &b in words.remainder() {
        sink.literal(b);
    }
}

/// `n` zero bytes, as distance-1 matches copying the zero before them (written as a literal
/// first unless `after_zero`). Runs are whole zero words, so `n` is 0 or at least 8, which
/// also makes every run longer than a literal zero (a bit or two each) would be.
#[inline(always)]
fn zero_run<S: Sink>(sink: &mut S, n: usize, after_zero: bool) {
    debug_assert!(n == 0 || n >= 8);
    if n == 0 {
        return;
    }
    let mut left = n;
    if !after_zero {
        sink.literal(0);
        left -= 1;
    }
    while left > 0 {
        // Never leave a remainder of 1 or 2, which no match can carry.
        let len = match left {
            0..=258 => left,
            259..=260 => left - 3,
            _ => 258,
        };
        sink.run_match(len);
        left -= len;
    }
}

/// Symbol counts of the literal/length alphabet. Literals go to four tables by position, so
/// repeated bytes (zeros, mostly) do not wait on each other's increments.
struct Counts {
    literals: [[u32; 256]; 4],
    matches: [u32; LITLEN_SYMBOLS],
}

impl Counts {
    fn new() -> Self {
        Counts {
            literals: [[0; 256]; 4],
            matches: [0; LITLEN_SYMBOLS],
        }
    }

    fn total(&self) -> [u32; LITLEN_SYMBOLS] {
        let mut freq = self.matches;
        for t in &self.literals {
            for (f, &c) in freq.iter_mut().zip(t) {
                *f += c;
            }
        }
        freq
    }
}

impl Sink for Counts {
    #[inline(always)]
    fn literal(&mut self, b: u8) {
        self.literals[0][usize::from(b)] += 1;
    }
    #[inline(always)]
    fn literals8(&mut self, w: u64) {
        for (i, b) in w.to_le_bytes().into_iter().enumerate() {
            self.literals[i % 4][usize::from(b)] += 1;
        }
    }
    #[inline(always)]
    fn run_match(&mut self, len: usize) {
        self.matches[length_symbol(len).0] += 1;
    }
}

/// The length symbol of a match length (3..=258), its extra-bit count and extra value
/// (RFC 1951 §3.2.5).
fn length_symbol(len: usize) -> (usize, u8, u32) {
    debug_assert!((3..=258).contains(&len));
    if len == 258 {
        return (285, 0, 0);
    }
    let v = len - 3;
    if v < 8 {
        return (257 + v, 0, 0);
    }
    // From 11 on, each group of four symbols doubles its span and adds one extra bit.
    let extra = (usize::BITS - 1 - v.leading_zeros()) as usize - 2;
    let group_base = 1usize << (extra + 2);
    let within = (v - group_base) >> extra;
    let symbol = 257 + 4 * (extra + 1) + within;
    let base = group_base + (within << extra);
    (symbol, extra as u8, (v - base) as u32)
}

/// A dynamic block's literal/length code (the distance code is one 1-bit code: distance 1).
struct Code {
    lengths: [u8; LITLEN_SYMBOLS],
    /// Codes bit-reversed, ready to be written least significant bit first.
    codes: [u16; LITLEN_SYMBOLS],
    /// Joined code of every byte pair `b0 | b1 << 8`: bits in 0..24, length from bit 24.
    pairs: Vec<u32>,
    /// Code, extra bits and the distance bit of every match length, the same packing.
    matches: Vec<u32>,
}

impl Code {
    /// A code for `counts`: every symbol gets a length (counts come from a sample, so unseen
    /// symbols can still occur), at most [`MAX_CODE_BITS`].
    fn new(counts: &[u32; LITLEN_SYMBOLS]) -> Self {
        // Scaled back to the whole band, plus one so that every symbol has a code.
        let freq: Vec<u32> = counts
            .iter()
            .map(|&c| c.saturating_mul(SAMPLE_EVERY as u32).saturating_add(1))
            .collect();
        let lengths: [u8; LITLEN_SYMBOLS] = limited_lengths(&freq, MAX_CODE_BITS)
            .try_into()
            .expect("one length per symbol");
        let codes: [u16; LITLEN_SYMBOLS] = canonical_codes(&lengths)
            .try_into()
            .expect("one code per symbol");
        let single: Vec<u32> = (0..256)
            .map(|b| u32::from(codes[b]) | (u32::from(lengths[b]) << 24))
            .collect();
        let mut pairs = vec![0u32; 1 << 16];
        for (b1, row) in pairs.chunks_exact_mut(256).enumerate() {
            let (c1, n1) = (single[b1] & 0xFF_FFFF, single[b1] >> 24);
            for (e, &s0) in row.iter_mut().zip(&single) {
                let (c0, n0) = (s0 & 0xFF_FFFF, s0 >> 24);
                *e = (c0 | (c1 << n0)) | ((n0 + n1) << 24);
            }
        }
        let matches = (0..=258usize)
            .map(|len| {
                if len < 3 {
                    return 0;
                }
                let (sym, extra_bits, extra) = length_symbol(len);
                let (c, n) = (u32::from(codes[sym]), u32::from(lengths[sym]));
                let bits = c | (extra << n); // then the distance code: one 0 bit
                bits | ((n + u32::from(extra_bits) + 1) << 24)
            })
            .collect();
        Code {
            lengths,
            codes,
            pairs,
            matches,
        }
    }

    /// Block header: BFINAL, BTYPE = dynamic, then both codes' lengths (RFC 1951 §3.2.7).
    fn write_header(&self, w: &mut BitWriter, last: bool) {
        w.put(u64::from(last), 1);
        w.put(2, 2);
        // All 286 literal/length lengths and one distance length (1 bit: distance 1), each
        // sent as a plain code-length symbol; no repeat codes, at ~150 bytes per band.
        let mut all: Vec<u8> = self.lengths.to_vec();
        all.push(1);
        let mut freq = [0u32; 19];
        for &l in &all {
            freq[usize::from(l)] += 1;
        }
        // A code-length code needs two symbols to be complete; length 0 is never used here.
        if freq.iter().filter(|&&f| f > 0).count() < 2 {
            freq[0] = 1;
        }
        let cl_lengths = limited_lengths(&freq, MAX_CODE_LENGTH_BITS);
        let cl_codes = canonical_codes(&cl_lengths);
        w.put((LITLEN_SYMBOLS - 257) as u64, 5); // HLIT
        w.put(0, 5); // HDIST: one distance code
        w.put(19 - 4, 4); // HCLEN: all 19
        w.flush();
        for &s in &CODE_LENGTH_ORDER {
            w.put(u64::from(cl_lengths[s]), 3);
            w.flush();
        }
        for &l in &all {
            let l = usize::from(l);
            w.put(u64::from(cl_codes[l]), u32::from(cl_lengths[l]));
            w.flush();
        }
    }
}

/// Writes the band's symbols.
struct Emit<'a> {
    w: &'a mut BitWriter,
    code: &'a Code,
}

impl Sink for Emit<'_> {
    #[inline(always)]
    fn literal(&mut self, b: u8) {
        let b = usize::from(b);
        self.w
            .put(self.code.codes[b].into(), self.code.lengths[b].into());
        self.w.flush();
    }
    #[inline(always)]
    fn literals8(&mut self, w: u64) {
        let p = &self.code.pairs;
        let e0 = p[(w & 0xFFFF) as usize];
        let e1 = p[((w >> 16) & 0xFFFF) as usize];
        let e2 = p[((w >> 32) & 0xFFFF) as usize];
        let e3 = p[(w >> 48) as usize];
        let (n0, n2) = (e0 >> 24, e2 >> 24);
        let lo = u64::from(e0 & 0xFF_FFFF) | (u64::from(e1 & 0xFF_FFFF) << n0);
        self.w.put(lo, n0 + (e1 >> 24));
        self.w.flush();
        let hi = u64::from(e2 & 0xFF_FFFF) | (u64::from(e3 & 0xFF_FFFF) << n2);
        self.w.put(hi, n2 + (e3 >> 24));
        self.w.flush();
    }
    #[inline(always)]
    fn run_match(&mut self, len: usize) {
        let e = self.code.matches[len];
        self.w.put(u64::from(e & 0xFF_FFFF), e >> 24);
        self.w.flush();
    }
}

/// Least-significant-bit-first bit writer. `put` adds bits while at most 63 are pending (a
/// flush leaves at most 7); `flush` stores 8 bytes (callers [`reserve`](Self::reserve) room
/// first) and keeps the rest.
#[derive(Default)]
struct BitWriter {
    out: Vec<u8>,
    pos: usize,
    acc: u64,
    nbits: u32,
}

impl BitWriter {
    /// Room for `bytes` more output bytes plus a flush's 8-byte store. Only the growth is
    /// zeroed, so the buffer stays about the size of the output.
    fn reserve(&mut self, bytes: usize) {
        let need = self.pos + bytes + 16;
        if self.out.len() < need {
            self.out.resize(need, 0);
        }
    }

    #[inline(always)]
    fn put(&mut self, bits: u64, n: u32) {
        debug_assert!(self.nbits + n <= 63 && bits >> n == 0);
        self.acc |= bits << self.nbits;
        self.nbits += n;
    }

    #[inline(always)]
    fn flush(&mut self) {
        let bytes = self.nbits / 8;
        self.out[self.pos..self.pos + 8].copy_from_slice(&self.acc.to_le_bytes());
        self.pos += bytes as usize;
        // nbits ≤ 63, so the shift stays below 64.
        self.acc >>= bytes * 8;
        self.nbits -= bytes * 8;
    }

    /// Pad with zero bits to a byte boundary.
    fn align(&mut self) {
        self.nbits = self.nbits.div_ceil(8) * 8;
        self.flush();
    }

    fn finish(mut self) -> Vec<u8> {
        debug_assert_eq!(self.nbits, 0);
        self.out.truncate(self.pos);
        self.out
    }
}

/// Huffman code lengths for `freq` (0 = symbol unused), none longer than `limit`, forming a
/// complete code when two or more symbols are used (inflaters reject incomplete ones).
fn limited_lengths(freq: &[u32], limit: u8) -> Vec<u8> {
    let mut lengths = vec![0u8; freq.len()];
    let mut used: Vec<usize> = (0..freq.len()).filter(|&s| freq[s] > 0).collect();
    match used.len() {
        0 => return lengths,
        1 => {
            lengths[used[0]] = 1;
            return lengths;
        }
        _ => {}
    }
    // Huffman's merge over leaves sorted by frequency, with a second queue of merged nodes.
    used.sort_by_key(|&s| (freq[s], s));
    let n = used.len();
    let mut weight: Vec<u64> = used.iter().map(|&s| u64::from(freq[s])).collect();
    let mut parent = vec![usize::MAX; 2 * n - 1];
    let (mut leaf, mut merged) = (0usize, n);
    for node in n..2 * n - 1 {
        let mut pick = || {
            if leaf < n && (merged >= node || weight[leaf] <= weight[merged]) {
                leaf += 1;
                leaf - 1
            } else {
                merged += 1;
                merged - 1
            }
        };
        let (x, y) = (pick(), pick());
        weight.push(weight[x] + weight[y]);
        parent[x] = node;
        parent[y] = node;
    }
    // Depths top-down: a node's parent always has a larger index.
    let mut depth = vec![0u32; 2 * n - 1];
    for node in (0..2 * n - 2).rev() {
        depth[node] = depth[parent[node]] + 1;
    }
    let limit_u = u32::from(limit);
    let mut len: Vec<u32> = (0..n).map(|i| depth[i].min(limit_u)).collect();
    // Kraft sum in units of 2^-limit; clamping can only have pushed it above 2^limit.
    let target = 1u64 << limit;
    let mut kraft: u64 = len.iter().map(|&l| 1u64 << (limit_u - l)).sum();
    // Lengthen the rarest among the longest codes still below the limit until it fits...
    while kraft > target {
        let i = (0..n)
            .filter(|&i| len[i] < limit_u)
            .max_by_key(|&i| (len[i], std::cmp::Reverse(i)))
            .expect("a code below the limit");
        kraft -= 1u64 << (limit_u - len[i] - 1);
        len[i] += 1;
    }
    // ...then shorten the most frequent of the longest codes while room is left. The slack
    // is a multiple of the longest code's share, so this ends exactly at 2^limit.
    while kraft < target {
        let slack = target - kraft;
        let i = (0..n)
            .filter(|&i| len[i] > 1 && (1u64 << (limit_u - len[i])) <= slack)
            .max_by_key(|&i| (len[i], i))
            .expect("a code that fits the slack");
        kraft += 1u64 << (limit_u - len[i]);
        len[i] -= 1;
    }
    for (i, &s) in used.iter().enumerate() {
        lengths[s] = len[i] as u8;
    }
    lengths
}

/// Canonical codes for `lengths` (RFC 1951 §3.2.2), bit-reversed for LSB-first writing.
fn canonical_codes(lengths: &[u8]) -> Vec<u16> {
    let max = usize::from(lengths.iter().copied().max().unwrap_or(0));
    let mut count = vec![0u32; max + 1];
    for &l in lengths {
        count[usize::from(l)] += 1;
    }
    count[0] = 0;
    let mut next = vec![0u32; max + 2];
    let mut code = 0u32;
    for bits in 1..=max {
        code = (code + count[bits - 1]) << 1;
        next[bits] = code;
    }
    lengths
        .iter()
        .map(|&l| {
            if l == 0 {
                return 0;
            }
            let c = next[usize::from(l)];
            next[usize::from(l)] += 1;
            (c.reverse_bits() >> (32 - u32::from(l))) as u16
        })
        .collect()
}

/// Adler-32 of `a ‖ b` from `adler(a)`, `adler(b)` and `b`'s length: b's running sums
/// started at 1 instead of at `adler(a)`'s sum, which shifts each of its `len_b` second-sum
/// terms by `sum1(a) − 1`.
fn adler32_combine(a: u32, b: u32, len_b: usize) -> u32 {
    const BASE: u64 = 65521;
    let (a1, a2) = (u64::from(a & 0xFFFF), u64::from(a >> 16));
    let (b1, b2) = (u64::from(b & 0xFFFF), u64::from(b >> 16));
    let s1 = (a1 + b1 + BASE - 1) % BASE;
    let s2 = (a2 + b2 + (len_b as u64 % BASE) * ((a1 + BASE - 1) % BASE)) % BASE;
    (s1 | (s2 << 16)) as u32
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic bytes: a smooth ramp with noise and flat stretches, like image rows.
    fn image_like(len: usize, seed: u32) -> Vec<u8> {
        let mut x = seed.wrapping_mul(2_654_435_761).max(1);
        (0..len)
            .map(|i| {
                x ^= x << 13;
                x ^= x >> 17;
                x ^= x << 5;
                let flat = (i / 997) % 3 == 0;
                if flat {
                    40
                } else {
                    ((i / 7) as u32 + (x & 7)) as u8
                }
            })
            .collect()
    }

    /// Both independent inflaters give back exactly the Paeth-filtered rows.
    fn check_roundtrip(rows: &[u8], stride: usize, bpp: usize, bands: usize) {
        let fill =
            |y: usize, out: &mut [u8]| out.copy_from_slice(&rows[y * stride..(y + 1) * stride]);
        let z = paeth_zlib_in_bands(rows.len() / stride, stride, bpp, &fill, bands);
        let mut expected = Vec::new();
        for y in 0..rows.len() / stride {
            let mut out = vec![0u8; stride];
            let prev = (y > 0).then(|| &rows[(y - 1) * stride..y * stride]);
            reference_paeth_row(&mut out, &rows[y * stride..(y + 1) * stride], prev, bpp);
            expected.push(PAETH);
            expected.extend_from_slice(&out);
        }
        let miniz = miniz_oxide::inflate::decompress_to_vec_zlib(&z).expect("miniz inflates it");
        assert_eq!(
            miniz, expected,
            "miniz_oxide, {stride}×? bpp {bpp}, {bands} bands"
        );
        let fd = fdeflate::decompress_to_vec(&z).expect("fdeflate inflates it");
        assert_eq!(fd, expected, "fdeflate, bpp {bpp}, {bands} bands");
    }

    /// The PNG specification's Paeth filter, written with its branches.
    fn reference_paeth_row(out: &mut [u8], cur: &[u8], prev: Option<&[u8]>, bpp: usize) {
        for x in 0..cur.len() {
            let a = if x >= bpp { i16::from(cur[x - bpp]) } else { 0 };
            let b = prev.map_or(0, |p| i16::from(p[x]));
            let c = if x >= bpp {
                prev.map_or(0, |p| i16::from(p[x - bpp]))
            } else {
                0
            };
            let p = a + b - c;
            let (pa, pb, pc) = ((p - a).abs(), (p - b).abs(), (p - c).abs());
            let pred = if pa <= pb && pa <= pc {
                a
            } else if pb <= pc {
                b
            } else {
                c
            };
            out[x] = cur[x].wrapping_sub(pred as u8);
        }
    }

    #[test]
    fn paeth_matches_the_specification_on_every_byte_triple_pattern() {
        let rows = image_like(3 * 301 * 4, 7);
        for bpp in [1, 2, 3, 6] {
            let stride = 301 * 3 / bpp * bpp;
            for y in 1..3 {
                let (cur, prev) = (
                    &rows[y * stride..(y + 1) * stride],
                    &rows[(y - 1) * stride..y * stride],
                );
                let (mut fast, mut slow) = (vec![0; stride], vec![0; stride]);
                paeth_row(&mut fast, cur, Some(prev), bpp);
                reference_paeth_row(&mut slow, cur, Some(prev), bpp);
                assert_eq!(fast, slow, "bpp {bpp}");
                paeth_row(&mut fast, cur, None, bpp);
                reference_paeth_row(&mut slow, cur, None, bpp);
                assert_eq!(fast, slow, "first row, bpp {bpp}");
            }
        }
        // All 2^24 (a, b, c) would be slow at opt-level 1; every a, b with c on a grid.
        for a in 0..=255u8 {
            for b in 0..=255u8 {
                for c in (0..=255u8).step_by(17) {
                    let p = i16::from(a) + i16::from(b) - i16::from(c);
                    let (pa, pb, pc) = (
                        (p - i16::from(a)).abs(),
                        (p - i16::from(b)).abs(),
                        (p - i16::from(c)).abs(),
                    );
                    let want = if pa <= pb && pa <= pc {
                        a
                    } else if pb <= pc {
                        b
                    } else {
                        c
                    };
                    assert_eq!(paeth(a, b, c), want, "a {a} b {b} c {c}");
                }
            }
        }
    }

    #[test]
    fn image_rows_round_trip_through_two_inflaters_in_any_number_of_bands() {
        for (stride, bpp, height) in [(968 * 3, 3, 40), (640 * 2, 2, 33), (5, 1, 7), (3, 3, 1)] {
            let rows = image_like(stride * height, stride as u32);
            for bands in [1, 2, 3, 5, 64] {
                check_roundtrip(&rows, stride, bpp, bands);
            }
        }
    }

    #[test]
    fn zero_runs_of_every_awkward_length_round_trip() {
        // Filtered zeros come from flat rows; run lengths around the match limits (3, 258,
        // 259, 260, 261, 516) and the word boundaries of the scanner.
        let stride = 1200;
        let mut rows = vec![9u8; stride * 12];
        let mut at = 1;
        for run in [
            1, 2, 3, 5, 6, 7, 8, 9, 15, 16, 17, 257, 258, 259, 260, 261, 262, 516, 517,
        ] {
            // A flat stretch filters to zeros after its first pixel; a marker ends it.
            rows[at + run] = 200;
            at += run + 2;
        }
        check_roundtrip(&rows, stride, 1, 1);
        check_roundtrip(&vec![0u8; stride * 12], stride, 1, 3);
        check_roundtrip(&[0u8; 7], 7, 1, 1);
    }

    #[test]
    fn random_bytes_round_trip() {
        let mut x = 12345u32;
        let rows: Vec<u8> = (0..200 * 301)
            .map(|_| {
                x = x.wrapping_mul(1_103_515_245).wrapping_add(12345);
                (x >> 16) as u8
            })
            .collect();
        check_roundtrip(&rows, 301, 1, 1);
        check_roundtrip(&rows, 301, 1, 4);
    }

    #[test]
    fn length_symbols_follow_rfc_1951() {
        // (first length, symbol, extra bits) of every group in RFC 1951 §3.2.5.
        let table = [
            (3, 257, 0),
            (10, 264, 0),
            (11, 265, 1),
            (13, 266, 1),
            (17, 268, 1),
            (19, 269, 2),
            (31, 272, 2),
            (35, 273, 3),
            (59, 276, 3),
            (67, 277, 4),
            (115, 280, 4),
            (131, 281, 5),
            (227, 284, 5),
            (258, 285, 0),
        ];
        for (len, sym, extra) in table {
            assert_eq!(length_symbol(len), (sym, extra, 0), "length {len}");
        }
        assert_eq!(length_symbol(257), (284, 5, 30));
        assert_eq!(length_symbol(12), (265, 1, 1));
        // Every length maps into its symbol's span.
        for len in 3..258 {
            let (sym, extra, value) = length_symbol(len);
            assert!(
                (257..=284).contains(&sym) && value < (1 << extra),
                "length {len}"
            );
        }
    }

    #[test]
    fn limited_codes_are_complete_and_within_the_limit() {
        let fib: Vec<u32> = (0..40)
            .scan((1u32, 1u32), |s, _| {
                let v = s.0;
                *s = (s.1, s.0.saturating_add(s.1));
                Some(v)
            })
            .collect();
        let mut cases = vec![fib, vec![1; 286], vec![5, 1], vec![0, 0, 3, 0, 9]];
        let mut x = 99u32;
        for n in [3usize, 19, 286] {
            for _ in 0..20 {
                cases.push(
                    (0..n)
                        .map(|_| {
                            x = x.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                            (x >> 8) % 1000 * ((x >> 28) % 2) + (x >> 31)
                        })
                        .collect(),
                );
            }
        }
        for freq in cases {
            for limit in [7u8, 12, 15] {
                let used = freq.iter().filter(|&&f| f > 0).count();
                if used > 1 << limit {
                    continue;
                }
                let lengths = limited_lengths(&freq, limit);
                for (f, l) in freq.iter().zip(&lengths) {
                    assert_eq!(*f > 0, *l > 0, "used symbols, and only those, get a code");
                    assert!(*l <= limit);
                }
                if used >= 2 {
                    let kraft: u64 = lengths
                        .iter()
                        .filter(|&&l| l > 0)
                        .map(|&l| 1u64 << (limit - l))
                        .sum();
                    assert_eq!(kraft, 1 << limit, "complete code for {freq:?} at {limit}");
                }
            }
        }
        // An unlimited Huffman code keeps its optimal lengths: 1, 2, 3, 3 for 8, 4, 2, 2.
        assert_eq!(limited_lengths(&[8, 4, 2, 2], 15), vec![1, 2, 3, 3]);
    }

    #[test]
    fn canonical_codes_follow_rfc_1951_example() {
        // RFC 1951 §3.2.2: lengths (3, 3, 3, 3, 3, 2, 4, 4) give 010 011 100 101 110 00 1110
        // 1111, here bit-reversed.
        let codes = canonical_codes(&[3, 3, 3, 3, 3, 2, 4, 4]);
        let want = [0b010, 0b011, 0b100, 0b101, 0b110, 0b00, 0b1110, 0b1111];
        let lens = [3, 3, 3, 3, 3, 2, 4, 4];
        for i in 0..8 {
            assert_eq!(
                u32::from(codes[i]),
                (want[i] as u32).reverse_bits() >> (32 - lens[i])
            );
        }
    }

    #[test]
    fn adler32_of_joined_bands_equals_the_whole() {
        let data = image_like(300_001, 3);
        for cut in [0, 1, 65_520, 65_521, 65_522, 300_001] {
            let (a, b) = data.split_at(cut);
            let joined = adler32_combine(
                simd_adler32::adler32(&a),
                simd_adler32::adler32(&b),
                b.len(),
            );
            assert_eq!(joined, simd_adler32::adler32(&data.as_slice()), "cut {cut}");
        }
    }
}
