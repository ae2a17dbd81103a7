//! Convolution kernels of our own for an image network's convolution blocks (valid, stride-1
//! convolution, then ReLU and a 2×2 max-pool): the forward pass, over a whole map or a part of
//! it, and the pool. The forward pass works on blocks of 16 output columns that the compiler turns
//! into vector code (AVX-512 or AVX2 where the CPU has them, chosen at run time), over the batch on
//! rayon's pool. burn's own convolution spent most of the paper CNN's update here
//! (docs/ARCHITECTURE.md). The gradients are [`crate::conv_grad`]'s.
//!
//! Every output value is summed in one fixed order (input channel, kernel row, kernel column),
//! each step a fused multiply-add (`f32::mul_add`: one rounding, whether the CPU does it or libm),
//! so a value is the same bits on every x86-64 CPU, with any number of threads, and whichever
//! part of the map it is computed with ([`crate::conv_reuse`] relies on it).

use rayon::prelude::*;

/// Output columns computed together: one 512-bit or two 256-bit vectors.
pub(crate) const LANES: usize = 16;
/// Output channels computed together (each input value loaded once for all of them).
const CHANNEL_GROUP: usize = 4;

/// `fn $name($args)`: calls `$body` compiled for AVX-512F, else for AVX2 with FMA, else for the baseline
/// CPU, whichever this CPU has (the same loops, so the same results). `$body::<true>` may keep
/// twice as many sums in registers: AVX-512 has 32 vector registers of 16 lanes, AVX2 16 of 8, and
/// the tiles sized for AVX-512 spill to the stack under AVX2 (3-4x slower on an AVX2-only EPYC).
macro_rules! dispatch_by_cpu {
    ($name:ident, $body:ident, ($($arg:ident: $ty:ty),* $(,)?)) => {
        pub(crate) fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f")]
                fn avx512($($arg: $ty),*) {
                    $body::<true>($($arg),*)
                }
                #[target_feature(enable = "avx2,fma")]
                fn avx2($($arg: $ty),*) {
                    $body::<false>($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx512f") {
                    // SAFETY: the CPU has AVX-512F, checked just above.
                    return unsafe { avx512($($arg),*) };
                }
                if std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
                {
                    // SAFETY: the CPU has AVX2 and FMA, checked just above.
                    return unsafe { avx2($($arg),*) };
                }
            }
            $body::<false>($($arg),*)
        }
    };
}
pub(crate) use dispatch_by_cpu;

/// A valid, stride-1 convolution of square `side × side` maps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvGeometry {
    /// Input channels.
    pub in_channels: usize,
    /// Output channels.
    pub out_channels: usize,
    /// The kernel's side.
    pub kernel: usize,
    /// The input's side (square maps).
    pub side: usize,
}

impl ConvGeometry {
    /// The output's side (a valid convolution).
    pub fn out_side(&self) -> usize {
        self.side + 1 - self.kernel
    }
    /// Values of one input sample (`[channels, side, side]`).
    pub fn input_len(&self) -> usize {
        self.in_channels * self.side * self.side
    }
    /// Values of one output sample (`[out channels, out side, out side]`).
    pub fn output_len(&self) -> usize {
        self.out_channels * self.out_side() * self.out_side()
    }
    /// Values in the kernel tensor.
    pub fn weight_len(&self) -> usize {
        self.out_channels * self.in_channels * self.kernel * self.kernel
    }
    fn blocks(&self) -> usize {
        self.out_side().div_ceil(LANES)
    }
    /// The whole output map.
    pub(crate) fn whole(&self) -> Part {
        Part {
            rows: 0..self.out_side(),
            blocks: 0..self.blocks(),
        }
    }
    /// Row length of the padded input: every block may read `LANES + kernel - 1` values.
    fn padded_row(&self) -> usize {
        self.blocks() * LANES + self.kernel - 1
    }
    fn groups(&self) -> usize {
        self.out_channels.div_ceil(CHANNEL_GROUP)
    }
}

/// One sample's input rows, zero-padded on the right so that every block reads whole lanes.
pub(crate) fn pad_sample(g: &ConvGeometry, x: &[f32], out: &mut Vec<f32>) {
    let row = g.padded_row();
    // a buffer of this geometry already has zeros wherever the rows below do not write
    if out.len() != g.in_channels * g.side * row {
        out.clear();
        out.resize(g.in_channels * g.side * row, 0.0);
    }
    for (src, dst) in x.chunks_exact(g.side).zip(out.chunks_exact_mut(row)) {
        dst[..g.side].copy_from_slice(src);
    }
}

/// `w [out, in, k, k]` as groups of CHANNEL_GROUP output channels, tap-major
/// (`[group][in][k][k][CHANNEL_GROUP]`), missing channels zero.
pub(crate) fn group_weights(g: &ConvGeometry, w: &[f32]) -> Vec<f32> {
    let taps = g.in_channels * g.kernel * g.kernel;
    let mut out = vec![0.0; g.groups() * taps * CHANNEL_GROUP];
    for o in 0..g.out_channels {
        let (group, slot) = (o / CHANNEL_GROUP, o % CHANNEL_GROUP);
        for t in 0..taps {
            out[(group * taps + t) * CHANNEL_GROUP + slot] = w[o * taps + t];
        }
    }
    out
}

/// `x [n, in, side, side]`, `w [out, in, k, k]`, `bias [out]` → `[n, out, out_side, out_side]`.
pub fn forward(g: &ConvGeometry, x: &[f32], w: &[f32], bias: &[f32]) -> Vec<f32> {
    let n = x.len() / g.input_len();
    let grouped = group_weights(g, w);
    let mut out = vec![0.0f32; n * g.output_len()];
    let sample = |padded: &mut Vec<f32>, (xs, ys): (&[f32], &mut [f32])| {
        pad_sample(g, xs, padded);
        forward_sample(g, padded, &grouped, bias, g.whole(), ys);
    };
    if n > 1 {
        x.par_chunks_exact(g.input_len())
            .zip(out.par_chunks_exact_mut(g.output_len()))
            .for_each_init(Vec::new, sample);
    } else {
        let mut padded = Vec::new();
        x.chunks_exact(g.input_len())
            .zip(out.chunks_exact_mut(g.output_len()))
            .for_each(|pair| sample(&mut padded, pair));
    }
    out
}

dispatch_by_cpu!(
    forward_sample,
    forward_sample_body,
    (g: &ConvGeometry, padded: &[f32], grouped: &[f32], bias: &[f32], part: Part, y: &mut [f32])
);

/// The part of an output map a forward pass computes: output rows, and blocks of `LANES`
/// output columns. Values outside it are left as they are in `y`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Part {
    pub rows: std::ops::Range<usize>,
    pub blocks: std::ops::Range<usize>,
}

#[inline(always)]
fn forward_sample_body<const WIDE: bool>(
    g: &ConvGeometry,
    padded: &[f32],
    grouped: &[f32],
    bias: &[f32],
    part: Part,
    y: &mut [f32],
) {
    let taps = g.in_channels * g.kernel * g.kernel;
    for group in 0..g.groups() {
        let wg = &grouped[group * taps * CHANNEL_GROUP..][..taps * CHANNEL_GROUP];
        for oh in part.rows.clone() {
            let at = Block { group, oh };
            // several blocks at a time (AVX-512 only: one block's 4 channels × 16 lanes already
            // take 8 of AVX2's 16 registers): more independent sums keep both FMA units busy, and
            // each weight is loaded once for all of them
            let mut block = part.blocks.start;
            while block < part.blocks.end {
                block += match part.blocks.end - block {
                    4.. if WIDE => forward_blocks::<4>(g, padded, wg, bias, at, block, y),
                    2.. if WIDE => forward_blocks::<2>(g, padded, wg, bias, at, block, y),
                    _ => forward_blocks::<1>(g, padded, wg, bias, at, block, y),
                };
            }
        }
    }
}

/// Which output channels and row a run of blocks computes.
#[derive(Clone, Copy)]
struct Block {
    group: usize,
    oh: usize,
}

/// `B` blocks of output columns from `first_block` on, for one group of output channels in one
/// output row: every tap's input vector is loaded once for the group's channels. Returns `B`.
#[inline(always)]
fn forward_blocks<const B: usize>(
    g: &ConvGeometry,
    padded: &[f32],
    wg: &[f32],
    bias: &[f32],
    at: Block,
    first_block: usize,
    y: &mut [f32],
) -> usize {
    let (k, os, row) = (g.kernel, g.out_side(), g.padded_row());
    let mut acc = [[[0.0f32; LANES]; CHANNEL_GROUP]; B];
    let mut tap = 0;
    for c in 0..g.in_channels {
        for kh in 0..k {
            let line = (c * g.side + at.oh + kh) * row + first_block * LANES;
            // each block's inputs: LANES + k - 1 values (bounds checked once, here)
            let inputs: [&[f32]; B] =
                std::array::from_fn(|b| &padded[line + b * LANES..][..LANES + k - 1]);
            for kw in 0..k {
                let ws: [f32; CHANNEL_GROUP] = wg[tap * CHANNEL_GROUP..][..CHANNEL_GROUP]
                    .try_into()
                    .unwrap();
                for (sums, input) in acc.iter_mut().zip(&inputs) {
                    let xs: &[f32; LANES] = input[kw..kw + LANES].try_into().unwrap();
                    for (a, &wv) in sums.iter_mut().zip(&ws) {
                        for l in 0..LANES {
                            a[l] = wv.mul_add(xs[l], a[l]);
                        }
                    }
                }
                tap += 1;
            }
        }
    }
    for (b, sums) in acc.iter().enumerate() {
        let first = (first_block + b) * LANES;
        let width = LANES.min(os - first);
        for (slot, a) in sums.iter().enumerate() {
            let o = at.group * CHANNEL_GROUP + slot;
            if o >= g.out_channels {
                break;
            }
            let dst = &mut y[(o * os + at.oh) * os + first..][..width];
            for (d, v) in dst.iter_mut().zip(a) {
                *d = v + bias[o];
            }
        }
    }
    B
}

/// Side of the map a 2×2 max-pool of the convolution's output leaves (rounding down).
pub fn pooled_side(g: &ConvGeometry) -> usize {
    g.out_side() / 2
}

/// ReLU then a 2×2 max-pool of [`forward`]'s output `y`: the pooled values, and for each the
/// index in `y` of the value that won (the first maximum, rows before columns), or `u32::MAX`
/// where the ReLU gave 0, so that no gradient flows.
pub fn relu_pool(g: &ConvGeometry, y: &[f32]) -> (Vec<f32>, Vec<u32>) {
    let ps = pooled_side(g);
    let per_sample = g.out_channels * ps * ps;
    let n = y.len() / g.output_len().max(1);
    let mut pooled = vec![0.0f32; n * per_sample];
    let mut winners = vec![u32::MAX; n * per_sample];
    let cells = PoolCells {
        rows: 0..ps,
        cols: 0..ps,
    };
    for (s, ((ys, values), won)) in y
        .chunks_exact(g.output_len())
        .zip(pooled.chunks_exact_mut(per_sample))
        .zip(winners.chunks_exact_mut(per_sample))
        .enumerate()
    {
        pool_cells(g, ys, &cells, s * g.output_len(), values, won);
    }
    (pooled, winners)
}

/// A rectangle of a pooled map: its rows and columns.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct PoolCells {
    pub rows: std::ops::Range<usize>,
    pub cols: std::ops::Range<usize>,
}

/// [`relu_pool`] of the `cells` of every channel of one sample's output `y`, written into that
/// sample's `values` and `winners`; the winners index a batch in which this sample's output
/// begins at `base`.
pub(crate) fn pool_cells(
    g: &ConvGeometry,
    y: &[f32],
    cells: &PoolCells,
    base: usize,
    values: &mut [f32],
    winners: &mut [u32],
) {
    let (os, ps) = (g.out_side(), pooled_side(g));
    let offsets = [0, 1, os, os + 1];
    for o in 0..g.out_channels {
        for ph in cells.rows.clone() {
            let top = o * os * os + 2 * ph * os;
            let (upper, lower) = (&y[top..][..os], &y[top + os..][..os]);
            let at = (o * ps + ph) * ps;
            for pw in cells.cols.clone() {
                let window = [
                    upper[2 * pw],
                    upper[2 * pw + 1],
                    lower[2 * pw],
                    lower[2 * pw + 1],
                ];
                let (mut best, mut which) = (window[0], 0);
                for (k, &v) in window.iter().enumerate().skip(1) {
                    if v > best {
                        (best, which) = (v, k);
                    }
                }
                (values[at + pw], winners[at + pw]) = if best > 0.0 {
                    (best, (base + top + 2 * pw + offsets[which]) as u32)
                } else {
                    (0.0, u32::MAX)
                };
            }
        }
    }
}

/// The gradient of the convolution's output from that of [`relu_pool`]'s (`n` samples).
pub fn unpool(g: &ConvGeometry, n: usize, dpooled: &[f32], winners: &[u32]) -> Vec<f32> {
    let mut dy = vec![0.0f32; n * g.output_len()];
    for (&d, &w) in dpooled.iter().zip(winners) {
        if let Some(v) = dy.get_mut(w as usize) {
            *v = d;
        }
    }
    dy
}

/// What the kernels' tests share.
#[cfg(test)]
pub(crate) mod test_data {
    use super::ConvGeometry;

    /// `n` values in [-1, 1) from `seed` (xorshift).
    pub fn values(n: usize, seed: u32) -> Vec<f32> {
        let mut s = seed.wrapping_mul(2_654_435_761).wrapping_add(1);
        (0..n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 17;
                s ^= s << 5;
                (s % 2000) as f32 / 1000.0 - 1.0
            })
            .collect()
    }

    /// The paper CNN's three blocks on a 64 × 64 RGB image.
    pub const PAPER_LAYERS: [ConvGeometry; 3] = [
        ConvGeometry {
            in_channels: 3,
            out_channels: 4,
            kernel: 8,
            side: 64,
        },
        ConvGeometry {
            in_channels: 4,
            out_channels: 8,
            kernel: 4,
            side: 28,
        },
        ConvGeometry {
            in_channels: 8,
            out_channels: 16,
            kernel: 2,
            side: 12,
        },
    ];
}

#[cfg(test)]
mod tests {
    use super::test_data::{PAPER_LAYERS, values};
    use super::*;

    /// The textbook definition, summed in f64.
    fn naive(g: &ConvGeometry, x: &[f32], w: &[f32], bias: &[f32]) -> Vec<f64> {
        let (k, os, s) = (g.kernel, g.out_side(), g.side);
        let n = x.len() / g.input_len();
        let mut y = vec![0.0; n * g.output_len()];
        for b in 0..n {
            for o in 0..g.out_channels {
                for oh in 0..os {
                    for ow in 0..os {
                        let mut v = bias[o] as f64;
                        for c in 0..g.in_channels {
                            for kh in 0..k {
                                for kw in 0..k {
                                    let xi = ((b * g.in_channels + c) * s + oh + kh) * s + ow + kw;
                                    let wi = ((o * g.in_channels + c) * k + kh) * k + kw;
                                    v += x[xi] as f64 * w[wi] as f64;
                                }
                            }
                        }
                        y[((b * g.out_channels + o) * os + oh) * os + ow] = v;
                    }
                }
            }
        }
        y
    }

    const SHAPES: [ConvGeometry; 4] = [
        // the paper's first layer, and three that exercise the channel, column and tap tails
        PAPER_LAYERS[0],
        ConvGeometry {
            in_channels: 2,
            out_channels: 6,
            kernel: 3,
            side: 20,
        },
        ConvGeometry {
            in_channels: 1,
            out_channels: 1,
            kernel: 1,
            side: 5,
        },
        ConvGeometry {
            in_channels: 2,
            out_channels: 5,
            kernel: 7,
            side: 40,
        },
    ];

    #[test]
    fn the_forward_pass_is_the_textbook_convolution() {
        for g in SHAPES {
            let x = values(3 * g.input_len(), 1);
            let w = values(g.weight_len(), 2);
            let bias = values(g.out_channels, 3);
            let ours = forward(&g, &x, &w, &bias);
            let want = naive(&g, &x, &w, &bias);
            assert_eq!(ours.len(), want.len());
            for (a, b) in ours.iter().zip(&want) {
                assert!((*a as f64 - b).abs() < 1e-4, "{g:?}: {a} against {b}");
            }
            let one = forward(&g, &x[..g.input_len()], &w, &bias);
            assert_eq!(
                one[..],
                ours[..g.output_len()],
                "alone or in a batch, the same bits"
            );
        }
    }

    #[test]
    fn relu_and_pool_keep_the_first_positive_maximum_and_route_its_gradient() {
        let g = ConvGeometry {
            in_channels: 1,
            out_channels: 1,
            kernel: 1,
            side: 5,
        };
        #[rustfmt::skip]
        let y = [
            1.0, 3.0, -1.0, -2.0, 9.0,
            2.0, 3.0, -3.0, -1.0, 9.0,
            0.5, 0.0, 4.0, 4.0, 9.0,
            0.0, 0.0, 4.0, 1.0, 9.0,
            9.0, 9.0, 9.0, 9.0, 9.0,
        ];
        let (pooled, winners) = relu_pool(&g, &y);
        assert_eq!(
            pooled,
            [3.0, 0.0, 0.5, 4.0],
            "the odd last row and column are dropped"
        );
        assert_eq!(
            winners,
            [1, u32::MAX, 10, 12],
            "ties go to the first; ReLU cuts the negative"
        );
        let dy = unpool(&g, 1, &[1.0, 2.0, 3.0, 4.0], &winners);
        let mut want = [0.0f32; 25];
        (want[1], want[10], want[12]) = (1.0, 3.0, 4.0);
        assert_eq!(dy, want);
    }

    #[test]
    fn the_vector_code_gives_the_baseline_cpus_bits() {
        // the bodies called directly are compiled for the baseline x86-64 (libm's fused
        // multiply-add); through the dispatchers they run as AVX-512 or AVX2 where the CPU can.
        // Both tilings (AVX-512's wide one and the narrow one) sum every value in one order.
        for g in SHAPES {
            let x = values(g.input_len(), 10);
            let w = values(g.weight_len(), 11);
            let bias = values(g.out_channels, 12);
            let mut padded = Vec::new();
            pad_sample(&g, &x, &mut padded);
            let grouped = group_weights(&g, &w);
            let mut narrow = vec![0.0f32; g.output_len()];
            forward_sample_body::<false>(&g, &padded, &grouped, &bias, g.whole(), &mut narrow);
            let mut wide = vec![0.0f32; g.output_len()];
            forward_sample_body::<true>(&g, &padded, &grouped, &bias, g.whole(), &mut wide);
            assert_eq!(forward(&g, &x, &w, &bias), narrow, "{g:?} forward");
            assert_eq!(wide, narrow, "{g:?} forward, wide tiles");
        }
    }
}
