//! The gradient at a hidden layer's input, `dx = dz · Wᵀ`, over the units that were on for some
//! row of the batch only, an output column at a time.
//!
//! A unit that was off for every row of the batch gives `dz` a zero column, and most of a
//! CartPole network's second-layer units are off for whole batches; a unit of the layer below
//! that was off for every row needs no gradient (its ReLU zeroes it). Once both are taken out,
//! what is left of `dz` is mostly nonzero, so this product does not skip zeros: it keeps `dzᵀ`'s
//! few live rows in the first-level cache and sums eight rows of the batch in each vector.
//!
//! `out_t[c][r] = Σ_k a_t[k][r] · b_t[c][k]`, `k` in increasing order, each term (zeros too)
//! one fused multiply-add into a running sum that starts at zero: the sums `gemm` and
//! [`crate::relu_product`] form for the same output, less the terms of the zero columns, which
//! add nothing.

/// Rows of the batch in one vector of eight lanes.
const LANES: usize = 8;

/// `out_t[cols × rows]` from `a_t[inner × rows]` and `b_t[cols × inner]`, row-major:
/// `out = a · b` with every operand transposed.
pub(crate) fn product_into_transposed(
    a_t: &[f32],
    b_t: &[f32],
    out_t: &mut [f32],
    (rows, inner, cols): (usize, usize, usize),
) {
    assert!(
        a_t.len() >= inner * rows && b_t.len() >= cols * inner && out_t.len() >= cols * rows,
        "a product's operands do not fit their shapes"
    );
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU has AVX2 and FMA, checked just above; the operands fit their
            // shapes (checked above).
            return unsafe { by_columns_avx2(a_t, b_t, out_t, (rows, inner, cols)) };
        }
    }
    for c in 0..cols {
        rows_one_by_one(a_t, b_t, out_t, (rows, inner), c, 0);
    }
}

/// Rows `from..rows` of output column `c`, one at a time (the portable path, and the rows the
/// vectors leave).
fn rows_one_by_one(
    a_t: &[f32],
    b_t: &[f32],
    out_t: &mut [f32],
    (rows, inner): (usize, usize),
    c: usize,
    from: usize,
) {
    let weights = &b_t[c * inner..(c + 1) * inner];
    for r in from..rows {
        let mut sum = 0.0f32;
        for (k, &w) in weights.iter().enumerate() {
            sum = a_t[k * rows + r].mul_add(w, sum);
        }
        out_t[c * rows + r] = sum;
    }
}

/// # Safety
/// The CPU has AVX2 and FMA; `a_t` holds `inner × rows` values, `b_t` `cols × inner` and
/// `out_t` `cols × rows`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn by_columns_avx2(
    a_t: &[f32],
    b_t: &[f32],
    out_t: &mut [f32],
    (rows, inner, cols): (usize, usize, usize),
) {
    for c in 0..cols {
        let mut r0 = 0;
        // SAFETY: as this function's; each call stays inside rows r0..r0 + G · 8.
        unsafe {
            while r0 + 8 * LANES <= rows {
                vectors::<8>(a_t, b_t, out_t, (rows, inner), c, r0);
                r0 += 8 * LANES;
            }
            while r0 + LANES <= rows {
                vectors::<1>(a_t, b_t, out_t, (rows, inner), c, r0);
                r0 += LANES;
            }
        }
        rows_one_by_one(a_t, b_t, out_t, (rows, inner), c, r0);
    }
}

/// Rows `r0..r0 + G · 8` of output column `c`: `G` vectors of sums.
///
/// # Safety
/// As [`by_columns_avx2`]'s, and `r0 + G · 8 ≤ rows`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn vectors<const G: usize>(
    a_t: &[f32],
    b_t: &[f32],
    out_t: &mut [f32],
    (rows, inner): (usize, usize),
    c: usize,
    r0: usize,
) {
    use std::arch::x86_64::*;
    let mut sum = [_mm256_setzero_ps(); G];
    for (k, &w) in b_t[c * inner..(c + 1) * inner].iter().enumerate() {
        let w = _mm256_set1_ps(w);
        // SAFETY: rows r0..r0 + G · 8 of row k of a_t lie inside it.
        let a = unsafe { a_t.as_ptr().add(k * rows + r0) };
        for (g, s) in sum.iter_mut().enumerate() {
            // SAFETY: as above.
            *s = _mm256_fmadd_ps(unsafe { _mm256_loadu_ps(a.add(g * LANES)) }, w, *s);
        }
    }
    for (g, s) in sum.iter().enumerate() {
        // SAFETY: rows r0..r0 + G · 8 of row c of out_t lie inside it.
        unsafe { _mm256_storeu_ps(out_t.as_mut_ptr().add(c * rows + r0 + g * LANES), *s) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_product_by_columns_gives_the_sums_of_every_term_in_order() {
        let mut rng = bpa_protocol::rng::Rng::new(12);
        for (rows, inner, cols) in [(64, 80, 208), (72, 9, 3), (5, 16, 2), (64, 1, 1)] {
            let a_t: Vec<f32> = (0..inner * rows)
                .map(|_| rng.uniform(-1.0, 1.0) as f32)
                .collect();
            let b_t: Vec<f32> = (0..cols * inner)
                .map(|_| rng.uniform(-1.0, 1.0) as f32)
                .collect();
            let mut got = vec![f32::NAN; cols * rows];
            product_into_transposed(&a_t, &b_t, &mut got, (rows, inner, cols));
            let mut portable = vec![f32::NAN; cols * rows];
            for c in 0..cols {
                rows_one_by_one(&a_t, &b_t, &mut portable, (rows, inner), c, 0);
            }
            for c in 0..cols {
                for r in 0..rows {
                    let mut want = 0.0f32;
                    for k in 0..inner {
                        want = a_t[k * rows + r].mul_add(b_t[c * inner + k], want);
                    }
                    let at = c * rows + r;
                    assert_eq!(
                        got[at].to_bits(),
                        want.to_bits(),
                        "({rows}, {inner}, {cols}) {c} {r}"
                    );
                    assert_eq!(portable[at].to_bits(), want.to_bits(), "portable, {c} {r}");
                }
            }
        }
    }
}
