//! Step 2 (SPEC §1): Gray-World-guided simplest colour balance of the step-1 image (scaled to
//! 0..255). Per channel the low/high saturation levels are `q1 = alpha·r_c` and `q2 = 1 − q1`,
//! `s1`/`s2` the channel's exact q1/q2 quantiles (numpy's default linear interpolation), and
//! the channel is clipped to [s1, s2] and stretched to 0..255, rounded to 8 bits.
//!
//! The quantiles are exact: they are order statistics of a multiset of at most 65 536 distinct
//! values (see `compensate`), selected through a fine bucket histogram and a sort of the one
//! bucket that holds the wanted rank.

use super::compensate::{PAIRS, PairHistograms, Step1Tables};

/// `r_c = max(avg) / avg_c` (Gray World). A channel whose mean is 0 gets `+∞` (its level
/// then clamps to 0.5); an all-black image gets ratio 1 everywhere.
pub fn gray_world_ratios(avg: [f64; 3]) -> [f64; 3] {
    let max = avg.iter().copied().fold(0.0, f64::max);
    if max <= 0.0 {
        return [1.0; 3];
    }
    avg.map(|a| if a > 0.0 { max / a } else { f64::INFINITY })
}

/// The quantile levels of one channel: `q1 = min(alpha·r_c, 0.5)` and `q2 = 1 − q1`.
/// (Clamping q1 keeps q1 ≤ q2, so the stretch is never inverted.)
pub fn quantile_levels(alpha: f64, ratio: f64) -> (f64, f64) {
    let q1 = (alpha * ratio).min(0.5);
    (q1, 1.0 - q1)
}

/// numpy's linear interpolation between neighbouring order statistics (`_lerp`, which
/// interpolates from the nearer end for accuracy).
#[inline]
fn lerp(a: f64, b: f64, t: f64) -> f64 {
    let d = b - a;
    if t >= 0.5 {
        b - d * (1.0 - t)
    } else {
        a + d * t
    }
}

/// The q-quantile of sorted values, as `numpy.quantile(values, q)` (method "linear",
/// `pos = q·(n − 1)`). `sorted` must not be empty.
pub fn quantile_sorted(sorted: &[f32], q: f64) -> f32 {
    let n = sorted.len();
    let pos = q * (n - 1) as f64;
    let lo = (pos.floor() as usize).min(n - 1);
    let hi = (lo + 1).min(n - 1);
    lerp(
        f64::from(sorted[lo]),
        f64::from(sorted[hi]),
        pos - lo as f64,
    ) as f32
}

/// Buckets of the order-statistic search, over 0..256 (1/64 of a level each).
const BUCKETS: usize = 256 * 64;

#[inline]
fn bucket(v: f32) -> usize {
    // v·64 then truncation is monotone in v, so bucket order is value order.
    ((v * 64.0) as usize).min(BUCKETS - 1)
}

/// Exact order statistics of a multiset given as (value, count) entries, values in [0, 255].
pub struct OrderStatistics<'a> {
    values: &'a [f32],
    counts: &'a [u32],
    /// `cum[b]`: number of elements in buckets before `b`.
    cum: Vec<u64>,
    total: u64,
    sum: f64,
}

impl<'a> OrderStatistics<'a> {
    pub fn new(values: &'a [f32], counts: &'a [u32]) -> Self {
        let mut cum = vec![0u64; BUCKETS + 1];
        let mut sum = 0.0f64;
        // Most of the 65 536 (channel, green) pairs of a frame never occur: skip them.
        for (&v, &c) in values.iter().zip(counts).filter(|(_, c)| **c > 0) {
            cum[bucket(v) + 1] += u64::from(c);
            sum += f64::from(v) * f64::from(c);
        }
        for b in 0..BUCKETS {
            cum[b + 1] += cum[b];
        }
        let total = cum[BUCKETS];
        OrderStatistics {
            values,
            counts,
            cum,
            total,
            sum,
        }
    }

    /// Number of elements.
    pub fn len(&self) -> u64 {
        self.total
    }

    pub fn is_empty(&self) -> bool {
        self.total == 0
    }

    /// Mean of the elements (0 when empty).
    pub fn mean(&self) -> f64 {
        if self.total == 0 {
            0.0
        } else {
            self.sum / self.total as f64
        }
    }

    /// The k-th smallest element (0-based); `k < len()`.
    pub fn kth(&self, k: u64) -> f32 {
        self.kth_many(&[k])[0]
    }

    /// Several order statistics with one scan of the entries: each wanted rank's bucket is
    /// found from the cumulative counts, and only those buckets' entries are sorted.
    pub fn kth_many(&self, ks: &[u64]) -> Vec<f32> {
        let buckets: Vec<usize> = ks
            .iter()
            .map(|&k| {
                assert!(k < self.total, "rank {k} of {} elements", self.total);
                self.cum.partition_point(|&c| c <= k) - 1
            })
            .collect();
        let mut wanted = vec![false; BUCKETS];
        for &b in &buckets {
            wanted[b] = true;
        }
        let mut items: Vec<(u16, f32, u32)> = Vec::new();
        for (&v, &c) in self.values.iter().zip(self.counts).filter(|(_, c)| **c > 0) {
            let id = bucket(v);
            if wanted[id] {
                items.push((id as u16, v, c));
            }
        }
        items.sort_unstable_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)));
        buckets
            .iter()
            .zip(ks)
            .map(|(&b, &k)| {
                let mut rank = k - self.cum[b];
                for &(_, v, c) in items.iter().filter(|it| it.0 as usize == b) {
                    if rank < u64::from(c) {
                        return v;
                    }
                    rank -= u64::from(c);
                }
                unreachable!("bucket counts and entries disagree")
            })
            .collect()
    }

    /// The q-quantile with numpy's default linear interpolation. `len()` must be > 0.
    pub fn quantile(&self, q: f64) -> f32 {
        self.quantiles(&[q])[0]
    }

    /// Several quantiles at once (one scan of the entries).
    pub fn quantiles(&self, qs: &[f64]) -> Vec<f32> {
        let n = self.total;
        let pos: Vec<f64> = qs.iter().map(|q| q * (n - 1) as f64).collect();
        let lo: Vec<u64> = pos.iter().map(|p| (p.floor() as u64).min(n - 1)).collect();
        let ks: Vec<u64> = lo.iter().flat_map(|&l| [l, (l + 1).min(n - 1)]).collect();
        let v = self.kth_many(&ks);
        (0..qs.len())
            .map(|i| {
                let t = pos[i] - lo[i] as f64;
                lerp(f64::from(v[2 * i]), f64::from(v[2 * i + 1]), t) as f32
            })
            .collect()
    }
}

/// Round a value in 0..255 (clamped) to 8 bits, half up.
#[inline(always)]
pub fn round_u8(x: f32) -> u8 {
    (x.clamp(0.0, 255.0) + 0.5) as u8
}

/// One channel's clip-and-stretch: `[s1, s2] → [0, 255]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stretch {
    pub s1: f32,
    pub s2: f32,
}

impl Stretch {
    /// `round((clamp(v, s1, s2) − s1)/(s2 − s1)·255)` for `v` in 0..255. When `s2 ≤ s1` (the
    /// channel is constant between its levels) there is nothing to stretch: `v` is only
    /// rounded.
    #[inline]
    pub fn apply(&self, v: f32) -> u8 {
        if self.s2 > self.s1 {
            round_u8((v.clamp(self.s1, self.s2) - self.s1) / (self.s2 - self.s1) * 255.0)
        } else {
            round_u8(v)
        }
    }
}

/// Per-channel statistics of step 2, from the step-1 tables and the pair histograms.
#[derive(Debug, Clone, PartialEq)]
pub struct WhiteBalance {
    /// `avg_c` of the step-1 image on 0..255.
    pub avg: [f64; 3],
    pub ratios: [f64; 3],
    pub levels: [(f64, f64); 3],
    pub stretch: [Stretch; 3],
}

impl WhiteBalance {
    pub fn new(hist: &PairHistograms, step1: &Step1Tables, alpha: f32) -> Self {
        let red = &step1.red255;
        let blue = &step1.blue255;
        let green = &step1.green255;
        // The green marginal sums at most `pixels` ≤ u32::MAX counts.
        let green_counts = hist.marginal(1).map(|c| c as u32);

        let os = [
            OrderStatistics::new(red, &hist.rg),
            OrderStatistics::new(green, &green_counts),
            OrderStatistics::new(blue, &hist.bg),
        ];
        let avg = [os[0].mean(), os[1].mean(), os[2].mean()];
        let ratios = gray_world_ratios(avg);
        let alpha = f64::from(alpha);
        let levels = ratios.map(|r| quantile_levels(alpha, r));
        let channel = |c: usize| {
            if os[c].is_empty() {
                return Stretch { s1: 0.0, s2: 255.0 };
            }
            let s = os[c].quantiles(&[levels[c].0, levels[c].1]);
            Stretch { s1: s[0], s2: s[1] }
        };
        let stretch = [channel(0), channel(1), channel(2)];
        WhiteBalance {
            avg,
            ratios,
            levels,
            stretch,
        }
    }
}

/// 8-bit output tables of a colour step: `red[(r << 8) | g]`, `green[g]`, `blue[(b << 8) | g]`.
#[derive(Debug, Clone)]
pub struct PairLuts {
    pub red: Vec<u8>,
    pub green: [u8; 256],
    pub blue: Vec<u8>,
}

impl PairLuts {
    /// Step 1 rounded to 8 bits (method `compensate`).
    pub fn compensate(step1: &Step1Tables) -> Self {
        let map = |t: &[f32]| t.iter().map(|&v| round_u8(v)).collect::<Vec<u8>>();
        let mut green = [0u8; 256];
        for (o, &v) in green.iter_mut().zip(&step1.green255) {
            *o = round_u8(v);
        }
        PairLuts {
            red: map(&step1.red255),
            green,
            blue: map(&step1.blue255),
        }
    }

    /// Steps 1 and 2 together (method `whitebalance`, the input of steps 3a/3b).
    pub fn whitebalance(step1: &Step1Tables, wb: &WhiteBalance) -> Self {
        let map = |t: &[f32], s: Stretch| {
            let mut out = vec![0u8; PAIRS];
            // Stretch::apply with its branch hoisted out of the loop, so the loop vectorises.
            if s.s2 > s.s1 {
                let (s1, s2) = (s.s1, s.s2);
                for (o, &v) in out.iter_mut().zip(t) {
                    *o = round_u8((v.clamp(s1, s2) - s1) / (s2 - s1) * 255.0);
                }
            } else {
                for (o, &v) in out.iter_mut().zip(t) {
                    *o = round_u8(v);
                }
            }
            out
        };
        let mut green = [0u8; 256];
        for (o, &v) in green.iter_mut().zip(&step1.green255) {
            *o = wb.stretch[1].apply(v);
        }
        PairLuts {
            red: map(&step1.red255, wb.stretch[0]),
            green,
            blue: map(&step1.blue255, wb.stretch[2]),
        }
    }

    /// Apply to interleaved RGB `src`, writing `dst`; returns the histogram of
    /// `V = max(R, G, B)` of the output (what step 3a needs), counted on the way.
    pub fn apply(&self, src: &[u8], dst: &mut [u8]) -> [u64; 256] {
        let mut hist = [0u32; 256];
        let mut wide = [0u64; 256];
        for (band_s, band_d) in src
            .chunks(3 * super::compensate::MAX_BAND_PIXELS)
            .zip(dst.chunks_mut(3 * super::compensate::MAX_BAND_PIXELS))
        {
            for (s, d) in band_s.chunks_exact(3).zip(band_d.chunks_exact_mut(3)) {
                let g = s[1] as usize;
                let r = self.red[((s[0] as usize) << 8) | g];
                let gg = self.green[g];
                let b = self.blue[((s[2] as usize) << 8) | g];
                d[0] = r;
                d[1] = gg;
                d[2] = b;
                hist[r.max(gg).max(b) as usize] += 1;
            }
            for (w, h) in wide.iter_mut().zip(hist.iter_mut()) {
                *w += u64::from(std::mem::take(h));
            }
        }
        wide
    }
}
