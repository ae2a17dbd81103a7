//! The backward pass of a convolution block (convolution, ReLU, 2×2 max-pool), taken from the
//! pool's side. Only a pool's winner passes a gradient back, and only where the ReLU let it
//! through, so at most one output value in four has one: both gradients sum over those winners
//! instead of over the whole output map. A winner `(o, oh, ow)` with gradient `d` adds
//! - to the kernel row `w[o][c][kh][..]`, `d · x[c][oh + kh][ow .. ow + k]`;
//! - to the input's gradient row `dx[c][oh + kh][ow .. ow + k]`, `d · w[o][c][kh][..]`;
//!
//! each a vector of `k` neighbouring taps.
//!
//! The order is fixed: for the kernel, chunks of [`GRAD_CHUNK`] samples (their sums added in
//! chunk order), and inside a chunk sample, output channel and pooled position in order; for the
//! input, output channel and pooled position in order, sample by sample. Each step is a fused
//! multiply-add, so the results are the same bits on any number of threads and on every x86-64
//! CPU.

use rayon::prelude::*;

use crate::conv_kernels::{ConvGeometry, dispatch_by_cpu, pooled_side};

/// Samples whose gradient one task sums; the partial sums are added in chunk order.
const GRAD_CHUNK: usize = 4;

/// The gradients of the loss with respect to a block's kernel `[out, in, k, k]` and bias
/// `[out]`, from its input `x` (`n` samples), the gradient `dpooled` of its pooled output and
/// the pool's `winners` ([`crate::conv_kernels::relu_pool`], both `[n, out, pooled, pooled]`).
pub fn weight_grad(
    g: &ConvGeometry,
    x: &[f32],
    dpooled: &[f32],
    winners: &[u32],
) -> (Vec<f32>, Vec<f32>) {
    let n = x.len() / g.input_len();
    let ps = pooled_side(g);
    let per_sample = g.out_channels * ps * ps;
    let chunks: Vec<Vec<f32>> = (0..n.div_ceil(GRAD_CHUNK))
        .into_par_iter()
        .map(|chunk| {
            let mut sums = vec![0.0f32; g.weight_len() + g.out_channels];
            for s in chunk * GRAD_CHUNK..((chunk + 1) * GRAD_CHUNK).min(n) {
                let pooled = s * per_sample..(s + 1) * per_sample;
                let (Some(d), Some(won)) = (dpooled.get(pooled.clone()), winners.get(pooled))
                else {
                    continue;
                };
                let xs = &x[s * g.input_len()..][..g.input_len()];
                grad_sample(g, xs, d, won, s * g.output_len(), &mut sums);
            }
            sums
        })
        .collect();
    let mut total = vec![0.0f32; g.weight_len() + g.out_channels];
    for sums in chunks {
        total.iter_mut().zip(sums).for_each(|(a, v)| *a += v);
    }
    let db = total.split_off(g.weight_len());
    (total, db)
}

dispatch_by_cpu!(
    grad_sample,
    grad_sample_body,
    (g: &ConvGeometry, x: &[f32], dpooled: &[f32], winners: &[u32], first: usize, sums: &mut [f32])
);

/// Adds one sample to `sums` (the kernel's gradient, then the bias's). `winners` index the
/// batch's output; this sample's begins at `first`.
#[inline(always)]
fn grad_sample_body<const WIDE: bool>(
    g: &ConvGeometry,
    x: &[f32],
    dpooled: &[f32],
    winners: &[u32],
    first: usize,
    sums: &mut [f32],
) {
    let (c_in, side, k) = (g.in_channels, g.side, g.kernel);
    let (dw, db) = sums.split_at_mut(g.weight_len());
    // x[c][oh + kh][ow ..] times d, into the kernel row w[o][c][kh][..]
    let at = |t: Tap| {
        (
            (t.c * side + t.oh + t.kh) * side + t.ow,
            ((t.o * c_in + t.c) * k + t.kh) * k,
        )
    };
    let bias = |o: usize, d: f32| db[o] += d;
    add_rows(g, dpooled, winners, first, x, dw, at, bias);
}

/// The gradient with respect to a block's input (`[n, in, side, side]`), from the gradient
/// `dpooled` of its pooled output, the pool's `winners` and the kernel `w` `[out, in, k, k]`.
pub fn input_grad(g: &ConvGeometry, dpooled: &[f32], winners: &[u32], w: &[f32]) -> Vec<f32> {
    let ps = pooled_side(g);
    let per_sample = (g.out_channels * ps * ps).max(1);
    let n = dpooled.len() / per_sample;
    let mut dx = vec![0.0f32; n * g.input_len()];
    dx.par_chunks_exact_mut(g.input_len())
        .enumerate()
        .for_each(|(s, dxs)| {
            let pooled = s * per_sample..(s + 1) * per_sample;
            if let (Some(d), Some(won)) = (dpooled.get(pooled.clone()), winners.get(pooled)) {
                input_grad_sample(g, d, won, s * g.output_len(), w, dxs);
            }
        });
    dx
}

dispatch_by_cpu!(
    input_grad_sample,
    input_grad_sample_body,
    (g: &ConvGeometry, dpooled: &[f32], winners: &[u32], first: usize, w: &[f32], dx: &mut [f32])
);

/// One sample's input gradient `dx`; `winners` index the batch's output, this sample's begins
/// at `first`.
#[inline(always)]
fn input_grad_sample_body<const WIDE: bool>(
    g: &ConvGeometry,
    dpooled: &[f32],
    winners: &[u32],
    first: usize,
    w: &[f32],
    dx: &mut [f32],
) {
    let (c_in, side, k) = (g.in_channels, g.side, g.kernel);
    // the kernel row w[o][c][kh][..] times d, into dx[c][oh + kh][ow ..]
    let at = |t: Tap| {
        (
            ((t.o * c_in + t.c) * k + t.kh) * k,
            (t.c * side + t.oh + t.kh) * side + t.ow,
        )
    };
    add_rows(g, dpooled, winners, first, w, dx, at, |_, _| {});
}

/// The winners of one sample that pass a gradient: `(o, oh, ow, d)`.
fn passing<'a>(
    g: &'a ConvGeometry,
    dpooled: &'a [f32],
    winners: &'a [u32],
    first: usize,
) -> impl Iterator<Item = (usize, usize, usize, f32)> + 'a {
    let (os, ps) = (g.out_side(), pooled_side(g));
    dpooled
        .iter()
        .zip(winners)
        .enumerate()
        .filter_map(move |(i, (&d, &won))| {
            let o = i / (ps * ps);
            let at = (won as usize).checked_sub(first + o * os * os)?;
            (d != 0.0 && at < os * os).then_some((o, at / os, at % os, d))
        })
}

/// One tap row of one winner: output channel `o` at `(oh, ow)`, input channel `c`, kernel row
/// `kh`.
#[derive(Clone, Copy)]
struct Tap {
    o: usize,
    c: usize,
    kh: usize,
    oh: usize,
    ow: usize,
}

/// For every winner of one sample that passes a gradient `d`, and each of its tap rows `t`:
/// `dst[j..j + k] += d · src[i..i + k]` where `(i, j) = at(t)`; `each(o, d)` once per winner.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn add_rows(
    g: &ConvGeometry,
    dpooled: &[f32],
    winners: &[u32],
    first: usize,
    src: &[f32],
    dst: &mut [f32],
    at: impl Fn(Tap) -> (usize, usize),
    mut each: impl FnMut(usize, f32),
) {
    // a kernel side known at compile time makes each row one vector (0: any side)
    match g.kernel {
        8 => add_rows_k::<8>(g, dpooled, winners, first, src, dst, &at, &mut each),
        4 => add_rows_k::<4>(g, dpooled, winners, first, src, dst, &at, &mut each),
        2 => add_rows_k::<2>(g, dpooled, winners, first, src, dst, &at, &mut each),
        _ => add_rows_k::<0>(g, dpooled, winners, first, src, dst, &at, &mut each),
    }
}

/// [`add_rows`] for a kernel of side `K` (0: `g.kernel`).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn add_rows_k<const K: usize>(
    g: &ConvGeometry,
    dpooled: &[f32],
    winners: &[u32],
    first: usize,
    src: &[f32],
    dst: &mut [f32],
    at: &impl Fn(Tap) -> (usize, usize),
    each: &mut impl FnMut(usize, f32),
) {
    let k = if K == 0 { g.kernel } else { K };
    for (o, oh, ow, d) in passing(g, dpooled, winners, first) {
        each(o, d);
        for c in 0..g.in_channels {
            for kh in 0..k {
                let (i, j) = at(Tap { o, c, kh, oh, ow });
                let (from, to) = (&src[i..][..k], &mut dst[j..][..k]);
                if K > 0 {
                    // as arrays of K, the row is one vector
                    let from: &[f32; K] = from.try_into().expect("a row of K");
                    let to: &mut [f32; K] = to.try_into().expect("a row of K");
                    for l in 0..K {
                        to[l] = d.mul_add(from[l], to[l]);
                    }
                } else {
                    for (a, &v) in to.iter_mut().zip(from) {
                        *a = d.mul_add(v, *a);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::conv_kernels::test_data::{PAPER_LAYERS, values};
    use crate::conv_kernels::{forward, relu_pool, unpool};

    const SHAPES: [ConvGeometry; 4] = [
        // the paper's layers, kernels of 8, 4 and 2, and a kernel of 3 (no vector path)
        PAPER_LAYERS[0],
        PAPER_LAYERS[1],
        ConvGeometry {
            in_channels: 2,
            out_channels: 5,
            kernel: 3,
            side: 21,
        },
        PAPER_LAYERS[2],
    ];

    /// A block's input, the pool's winners of its forward pass, and a gradient of the pooled
    /// output, for `n` samples.
    fn case(g: &ConvGeometry, n: usize) -> (Vec<f32>, Vec<f32>, Vec<u32>) {
        let x = values(n * g.input_len(), 4);
        let y = forward(
            g,
            &x,
            &values(g.weight_len(), 5),
            &values(g.out_channels, 6),
        );
        let (pooled, winners) = relu_pool(g, &y);
        (x, values(pooled.len(), 7), winners)
    }

    #[test]
    fn the_weight_gradient_is_the_derivative_of_a_weighted_sum() {
        // L = Σ dy · y with dy the unpooled gradient, so dL/dw = Σ dy · x over every tap, and
        // dL/db = Σ dy.
        for g in SHAPES {
            let n = 5;
            let (x, dpooled, winners) = case(&g, n);
            let dy = unpool(&g, n, &dpooled, &winners);
            let (dw, db) = weight_grad(&g, &x, &dpooled, &winners);
            let (k, os, s) = (g.kernel, g.out_side(), g.side);
            for o in 0..g.out_channels {
                let mut want_b = 0.0f64;
                for b in 0..n {
                    for p in 0..os * os {
                        want_b += dy[(b * g.out_channels + o) * os * os + p] as f64;
                    }
                }
                assert!((db[o] as f64 - want_b).abs() < 1e-3, "{g:?} bias {o}");
                for c in 0..g.in_channels {
                    for kh in 0..k {
                        for kw in 0..k {
                            let mut want = 0.0f64;
                            for b in 0..n {
                                for oh in 0..os {
                                    for ow in 0..os {
                                        let d = dy[((b * g.out_channels + o) * os + oh) * os + ow];
                                        let xi =
                                            ((b * g.in_channels + c) * s + oh + kh) * s + ow + kw;
                                        want += d as f64 * x[xi] as f64;
                                    }
                                }
                            }
                            let got = dw[((o * g.in_channels + c) * k + kh) * k + kw] as f64;
                            assert!((got - want).abs() < 1e-3, "{g:?}: {got} against {want}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn the_input_gradient_is_the_derivative_of_a_weighted_sum() {
        // L = Σ dy · y with dy the unpooled gradient, so
        // dL/dx[c][i][j] = Σ dy[o][i-kh][j-kw] · w[o][c][kh][kw].
        for g in SHAPES {
            let n = 2;
            let (_, dpooled, winners) = case(&g, n);
            let dy = unpool(&g, n, &dpooled, &winners);
            let w = values(g.weight_len(), 8);
            let dx = input_grad(&g, &dpooled, &winners, &w);
            assert_eq!(dx.len(), n * g.input_len());
            let (k, os, s) = (g.kernel, g.out_side(), g.side);
            for b in 0..n {
                for c in 0..g.in_channels {
                    for i in 0..s {
                        for j in 0..s {
                            let mut want = 0.0f64;
                            for o in 0..g.out_channels {
                                for kh in 0..k.min(i + 1) {
                                    for kw in 0..k.min(j + 1) {
                                        let (oh, ow) = (i - kh, j - kw);
                                        if oh < os && ow < os {
                                            let d =
                                                dy[((b * g.out_channels + o) * os + oh) * os + ow];
                                            let wi = ((o * g.in_channels + c) * k + kh) * k + kw;
                                            want += d as f64 * w[wi] as f64;
                                        }
                                    }
                                }
                            }
                            let got = dx[((b * g.in_channels + c) * s + i) * s + j] as f64;
                            assert!((got - want).abs() < 1e-4, "{g:?}: {got} against {want}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn the_weight_gradient_is_the_same_bits_on_any_number_of_threads_and_cpus() {
        for g in SHAPES {
            let n = 9;
            let (x, dpooled, winners) = case(&g, n);
            let pool = |threads| {
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap()
                    .install(|| weight_grad(&g, &x, &dpooled, &winners))
            };
            let one = pool(1);
            assert_eq!(one, pool(3), "{g:?}");
            // the body called directly is compiled for the baseline x86-64 (libm's fused
            // multiply-add); `weight_grad` runs it as AVX-512 or AVX2 where the CPU can
            let mut baseline = vec![0.0f32; g.weight_len() + g.out_channels];
            let per_sample = dpooled.len() / n;
            for s in 0..GRAD_CHUNK {
                let at = s * per_sample..(s + 1) * per_sample;
                let xs = &x[s * g.input_len()..][..g.input_len()];
                let first = s * g.output_len();
                grad_sample_body::<false>(
                    &g,
                    xs,
                    &dpooled[at.clone()],
                    &winners[at],
                    first,
                    &mut baseline,
                );
            }
            let first_chunk = weight_grad(
                &g,
                &x[..GRAD_CHUNK * g.input_len()],
                &dpooled[..GRAD_CHUNK * per_sample],
                &winners[..GRAD_CHUNK * per_sample],
            );
            let db = baseline.split_off(g.weight_len());
            assert_eq!(first_chunk, (baseline, db), "{g:?}");

            // the input gradient, sample by sample
            let w = values(g.weight_len(), 8);
            let dx = input_grad(&g, &dpooled, &winners, &w);
            let one = rayon::ThreadPoolBuilder::new()
                .num_threads(1)
                .build()
                .unwrap()
                .install(|| input_grad(&g, &dpooled, &winners, &w));
            assert_eq!(dx, one, "{g:?} input gradient");
            let mut baseline = vec![0.0f32; g.input_len()];
            input_grad_sample_body::<false>(
                &g,
                &dpooled[..per_sample],
                &winners[..per_sample],
                0,
                &w,
                &mut baseline,
            );
            assert_eq!(dx[..g.input_len()], baseline[..], "{g:?} input gradient");
        }
    }
}
