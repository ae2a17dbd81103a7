//! The forward pass of a batch of images that share most of their pixels: the navigation frames
//! are one background with the robot drawn over it, so two frames differ in a patch of about
//! 15 × 15 of their 64 × 64 pixels. An output value whose receptive field holds the same inputs
//! as a reference image's is that image's output to the bit (every value is summed in one fixed
//! order, [`crate::conv_kernels`]), so each sample computes only the rows and blocks of columns
//! that see a pixel it does not share with the reference, and copies the rest from the
//! reference's output. The result is the same bits as [`kernels::forward`]'s, however much the
//! images share; it is only faster when they share much.

use rayon::prelude::*;

use crate::conv_kernels::{self as kernels, ConvGeometry, LANES, Part, PoolCells};

/// A reference image for `n` samples of `len` values each: per value, the one that at least two
/// of the first, middle and last samples hold (bit for bit), else the first's. For frames that
/// share a background and show the robot in different places this is the background.
pub fn reference_of(x: &[f32], n: usize, len: usize) -> Vec<f32> {
    let sample = |i: usize| &x[i * len..][..len];
    let (a, b, c) = (sample(0), sample(n / 2), sample(n - 1));
    a.iter()
        .zip(b)
        .zip(c)
        .map(|((&a, &b), &c)| {
            if a.to_bits() != b.to_bits() && b.to_bits() == c.to_bits() {
                b
            } else {
                a
            }
        })
        .collect()
}

/// The outputs of `g` that see an input value in which `x` (one sample) differs from
/// `reference` (bit for bit), as whole rows and blocks: `None` when the two are the same.
pub(crate) fn changed_part(g: &ConvGeometry, x: &[f32], reference: &[f32]) -> Option<Part> {
    let side = g.side;
    let (mut rows, mut cols) = ((usize::MAX, 0), (usize::MAX, 0));
    for (i, (xs, rs)) in x
        .chunks_exact(side)
        .zip(reference.chunks_exact(side))
        .enumerate()
    {
        // most rows are the reference's: one comparison of their bytes says so
        if bytemuck::cast_slice::<f32, u8>(xs) == bytemuck::cast_slice::<f32, u8>(rs) {
            continue;
        }
        let differs = |(a, b): (&f32, &f32)| a.to_bits() != b.to_bits();
        let Some(first) = xs.iter().zip(rs).position(differs) else {
            continue;
        };
        let last = xs.iter().zip(rs).rposition(differs).unwrap_or(first);
        let row = i % side;
        rows = (rows.0.min(row), rows.1.max(row));
        cols = (cols.0.min(first), cols.1.max(last));
    }
    if rows.0 == usize::MAX {
        return None;
    }
    // input row r feeds output rows r + 1 - kernel ..= r (as far as the map goes); columns alike
    let (reach, last) = (g.kernel - 1, g.out_side() - 1);
    let first_col = cols.0.saturating_sub(reach);
    Some(Part {
        rows: rows.0.saturating_sub(reach)..rows.1.min(last) + 1,
        blocks: first_col / LANES..cols.1.min(last) / LANES + 1,
    })
}

/// A block's pooled output for a batch: the values and the pool's winners (as
/// [`kernels::relu_pool`] gives them), and the reference's pooled values.
pub struct Pooled {
    /// `[n, out, pooled, pooled]`.
    pub values: Vec<f32>,
    /// The index in the batch's convolution output of each value's winner.
    pub winners: Vec<u32>,
    /// The reference's pooled values: the next block's reference.
    pub reference: Vec<f32>,
}

/// [`kernels::forward`] then [`kernels::relu_pool`] of `x` (`n` samples), computing only what
/// each sample does not share with `reference` (one sample): the rest of its pooled values and
/// winners are the reference's. The convolution's output itself is never kept whole.
pub fn forward_pool_reusing(
    g: &ConvGeometry,
    x: &[f32],
    w: &[f32],
    bias: &[f32],
    reference: &[f32],
) -> Pooled {
    let reference_y = kernels::forward(g, reference, w, bias);
    let (reference_pooled, reference_won) = kernels::relu_pool(g, &reference_y);
    drop(reference_y);
    let grouped = kernels::group_weights(g, w);
    let per_sample = reference_pooled.len();
    let n = x.len() / g.input_len();
    let mut values = vec![0.0f32; n * per_sample];
    let mut winners = vec![0u32; n * per_sample];
    let scratch = || (Vec::new(), vec![0.0f32; g.output_len()]);
    x.par_chunks_exact(g.input_len())
        .zip(values.par_chunks_exact_mut(per_sample))
        .zip(winners.par_chunks_exact_mut(per_sample))
        .enumerate()
        .for_each_init(scratch, |(padded, y), (s, ((xs, vs), ws))| {
            let base = s * g.output_len();
            vs.copy_from_slice(&reference_pooled);
            for (won, &r) in ws.iter_mut().zip(&reference_won) {
                *won = if r == u32::MAX { r } else { r + base as u32 };
            }
            let Some(part) = changed_part(g, xs, reference) else {
                return;
            };
            // whole pooling windows: rows from an even one to an even one (blocks are even)
            let os = g.out_side();
            let part = Part {
                rows: (part.rows.start & !1)..((part.rows.end + 1) & !1).min(os),
                blocks: part.blocks,
            };
            kernels::pad_sample(g, xs, padded);
            kernels::forward_sample(g, padded, &grouped, bias, part.clone(), y);
            let ps = kernels::pooled_side(g);
            let cells = PoolCells {
                rows: part.rows.start / 2..(part.rows.end / 2).min(ps),
                cols: part.blocks.start * LANES / 2..(part.blocks.end * LANES / 2).min(ps),
            };
            kernels::pool_cells(g, y, &cells, base, vs, ws);
        });
    Pooled {
        values,
        winners,
        reference: reference_pooled,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::conv_kernels::test_data::PAPER_LAYERS;

    /// `n` frames of one background (noise) with a 5 × 4 patch of other values at a place of
    /// each frame's own, on every channel.
    fn frames(g: &ConvGeometry, n: usize) -> (Vec<f32>, Vec<f32>) {
        let len = g.input_len();
        let background: Vec<f32> = (0..len).map(|i| ((i * 37) % 101) as f32 / 101.0).collect();
        let mut x = Vec::with_capacity(n * len);
        for s in 0..n {
            let mut frame = background.clone();
            let (top, left) = ((s * 7) % (g.side - 5), (s * 13) % (g.side - 4));
            for c in 0..g.in_channels {
                for r in top..top + 5 {
                    for col in left..left + 4 {
                        frame[(c * g.side + r) * g.side + col] = 0.9 - s as f32 * 0.01;
                    }
                }
            }
            x.extend(frame);
        }
        (x, background)
    }

    /// The paper's three blocks: maps of four, two and one block of columns.
    const GEOMETRIES: [ConvGeometry; 3] = PAPER_LAYERS;

    fn weights(g: &ConvGeometry) -> (Vec<f32>, Vec<f32>) {
        let w = (0..g.weight_len())
            .map(|i| ((i * 53) % 97) as f32 / 97.0 - 0.5)
            .collect();
        let b = (0..g.out_channels).map(|o| o as f32 * 0.1 - 0.2).collect();
        (w, b)
    }

    #[test]
    fn the_reference_of_frames_is_their_background() {
        let g = GEOMETRIES[0];
        let (x, background) = frames(&g, 9);
        assert_eq!(reference_of(&x, 9, g.input_len()), background);
    }

    #[test]
    fn reusing_the_reference_gives_the_full_passs_bits() {
        for g in GEOMETRIES {
            let (w, bias) = weights(&g);
            let n = 9;
            let (x, _) = frames(&g, n);
            let full = kernels::relu_pool(&g, &kernels::forward(&g, &x, &w, &bias));
            let reference = reference_of(&x, n, g.input_len());
            let reused = forward_pool_reusing(&g, &x, &w, &bias, &reference);
            assert_eq!(reused.values, full.0, "{g:?}: frames over one background");
            assert_eq!(reused.winners, full.1, "{g:?}: the winners");
            let reference_y = kernels::forward(&g, &reference, &w, &bias);
            assert_eq!(reused.reference, kernels::relu_pool(&g, &reference_y).0);
            // a reference that shares nothing with the samples: every value is computed
            let other: Vec<f32> = reference.iter().map(|v| v + 1.0).collect();
            let apart = forward_pool_reusing(&g, &x, &w, &bias, &other);
            assert_eq!((apart.values, apart.winners), full, "{g:?}");
        }
    }

    #[test]
    fn a_patch_changes_only_the_outputs_that_see_it() {
        let g = GEOMETRIES[0];
        let reference = vec![0.0f32; g.input_len()];
        assert_eq!(changed_part(&g, &reference, &reference), None);
        let mut x = reference.clone();
        // one pixel of the last channel at row 20, column 40: output rows 13..=20 see it, and
        // output columns 33..=40, all in the third block of 16
        x[(2 * g.side + 20) * g.side + 40] = 1.0;
        let part = changed_part(&g, &x, &reference).unwrap();
        assert_eq!(part.rows, 13..21);
        assert_eq!(part.blocks, 2..3);
        // at the map's corner the part stops at its edges
        let mut corner = reference.clone();
        corner[g.input_len() - 1] = 1.0;
        let part = changed_part(&g, &corner, &reference).unwrap();
        assert_eq!(part.rows, 56..57);
        assert_eq!(part.blocks, 3..4);
    }
}
