//! Matrix products whose left operand is mostly zeros: a ReLU's output, or a gradient that went
//! back through one. About half of a hidden layer's outputs are zero, and so is half of the
//! gradient at its input; a product that skips them does half the multiply-adds.
//!
//! `out[r][·] = Σ_j a[r][j] · b[j][·]` over the nonzero `a[r][j]` only, `j` in increasing order,
//! each term one fused multiply-add into the running sum, which starts at zero. Those are the
//! sums `gemm` forms for these shapes (one accumulator per output, the inner index in order), and
//! a zero term adds nothing, so the results are `gemm`'s to the bit where `gemm` sums in order
//! ([`sums_like_gemm`]; `dense_step`'s tests compare whole updates with burn's).

/// Whether a product over an inner dimension of `inner` takes this path: `gemm` forms its sums
/// in order for 64 to 256 terms (this crate's tests compare the two on 64-64 and 256-128
/// networks); for shorter sums it takes another order, and longer ones it splits into blocks.
pub(crate) fn sums_like_gemm(inner: usize) -> bool {
    (64..=256).contains(&inner)
}

/// Columns summed at once: 8 vectors of 8 lanes under AVX2, which stay in registers.
const BLOCK: usize = 64;

/// `out[rows × cols] = a[rows × inner] · b[inner × cols]`, row-major, skipping zeros of `a`.
pub(crate) fn product(
    a: &[f32],
    b: &[f32],
    out: &mut [f32],
    (rows, inner, cols): (usize, usize, usize),
) {
    assert!(
        a.len() >= rows * inner && b.len() >= inner * cols && out.len() >= rows * cols,
        "a product's operands do not fit their shapes"
    );
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU has AVX2 and FMA, checked just above.
            return unsafe { product_avx2(a, b, out, (rows, inner, cols)) };
        }
    }
    product_body(a, b, out, (rows, inner, cols));
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn product_avx2(a: &[f32], b: &[f32], out: &mut [f32], dims: (usize, usize, usize)) {
    product_body(a, b, out, dims);
}

#[inline(always)]
fn product_body(a: &[f32], b: &[f32], out: &mut [f32], (rows, inner, cols): (usize, usize, usize)) {
    let mut all: Vec<(usize, f32)> = vec![(0, 0.0); inner];
    for r in 0..rows {
        // The nonzero terms, gathered without a branch (which way a ReLU went is a coin toss
        // for the branch predictor): every term is written, and the count moves past nonzero ones.
        let mut n = 0;
        for (j, &v) in a[r * inner..(r + 1) * inner].iter().enumerate() {
            all[n] = (j, v);
            n += usize::from(v != 0.0);
        }
        let nonzero = &all[..n];
        let row = &mut out[r * cols..(r + 1) * cols];
        let mut c0 = 0;
        while c0 + BLOCK <= cols {
            let mut sum = [0.0f32; BLOCK];
            for &(j, v) in nonzero {
                let from: &[f32; BLOCK] = b[j * cols + c0..][..BLOCK]
                    .try_into()
                    .expect("a block of BLOCK");
                for l in 0..BLOCK {
                    sum[l] = v.mul_add(from[l], sum[l]);
                }
            }
            row[c0..c0 + BLOCK].copy_from_slice(&sum);
            c0 += BLOCK;
        }
        if c0 < cols {
            let rest = &mut row[c0..];
            rest.fill(0.0);
            for &(j, v) in nonzero {
                for (s, &w) in rest.iter_mut().zip(&b[j * cols + c0..(j + 1) * cols]) {
                    *s = v.mul_add(w, *s);
                }
            }
        }
    }
}

/// `to[cols × rows]` = the transpose of `from[rows × cols]`.
pub(crate) fn transpose(from: &[f32], rows: usize, cols: usize, to: &mut Vec<f32>) {
    /// Tiles of this side, so that the rows written stay in the cache while a tile fills them.
    const TILE: usize = 16;
    to.resize(rows * cols, 0.0);
    for r0 in (0..rows).step_by(TILE) {
        for c0 in (0..cols).step_by(TILE) {
            for r in r0..(r0 + TILE).min(rows) {
                for c in c0..(c0 + TILE).min(cols) {
                    to[c * rows + r] = from[r * cols + c];
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn skipping_zeros_gives_the_sums_of_every_term_in_order() {
        let mut rng = bpa_protocol::rng::Rng::new(4);
        for (rows, inner, cols) in [(5, 70, 130), (64, 256, 256), (3, 9, 2), (1, 1, 64)] {
            let a: Vec<f32> = (0..rows * inner)
                .map(|_| {
                    let v = rng.uniform(-1.0, 1.0) as f32;
                    if v < 0.0 { 0.0 } else { v }
                })
                .collect();
            let b: Vec<f32> = (0..inner * cols)
                .map(|_| rng.uniform(-1.0, 1.0) as f32)
                .collect();
            let mut got = vec![f32::NAN; rows * cols];
            product(&a, &b, &mut got, (rows, inner, cols));
            for r in 0..rows {
                for c in 0..cols {
                    let mut want = 0.0f32;
                    for j in 0..inner {
                        want = a[r * inner + j].mul_add(b[j * cols + c], want);
                    }
                    assert_eq!(
                        got[r * cols + c],
                        want,
                        "({rows}, {inner}, {cols}) at {r}, {c}"
                    );
                }
            }
        }
    }

    #[test]
    fn a_transpose_swaps_rows_and_columns() {
        let mut t = Vec::new();
        transpose(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], 2, 3, &mut t);
        assert_eq!(t, vec![1.0, 4.0, 2.0, 5.0, 3.0, 6.0]);
    }
}
