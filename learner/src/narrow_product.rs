//! Products into a few columns: a Q-network's last layer (one column per action) and that
//! layer's weight gradient. [`crate::relu_product`] sums each output row on its own, which for
//! two columns is two chains of dependent multiply-adds and a list of nonzero terms per row: its
//! time went into the waiting, not the arithmetic. Here eight rows lie in one vector, so every
//! multiply-add of a tile of rows and columns is independent of the others.
//!
//! `out[r][c] = Σ_j a[r][j] · b[j][c]` over every term, `j` in increasing order, each one fused
//! multiply-add into a running sum that starts at zero. Those are `gemm`'s sums where
//! [`crate::relu_product::sums_like_gemm`], and `relu_product`'s: a zero term adds +0 or −0 to a
//! sum that is never −0, which leaves the sum as it was.
//!
//! The left operand comes transposed (`a_t[j][r]`), so that consecutive rows are adjacent: a
//! weight gradient `xᵀ · dz` has it as `x` itself.

/// The most columns this path takes; wider products go to [`crate::relu_product`] or `gemm`.
const MAX_COLUMNS: usize = 7;

/// Rows in one vector of eight lanes.
const LANES: usize = 8;

/// Whether a product into `cols` columns takes this path.
pub(crate) fn takes(cols: usize) -> bool {
    (1..=MAX_COLUMNS).contains(&cols)
}

/// `out[rows × cols] = a · b` from `a_t[inner × rows]` (the transpose of `a`) and
/// `b[inner × cols]`, row-major, for `cols` that [`takes`] allows.
pub(crate) fn product_of_transposed(
    a_t: &[f32],
    b: &[f32],
    out: &mut [f32],
    (rows, inner, cols): (usize, usize, usize),
) {
    assert!(
        takes(cols)
            && a_t.len() >= inner * rows
            && b.len() >= inner * cols
            && out.len() >= rows * cols,
        "a narrow product's operands do not fit their shapes"
    );
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU has AVX2 and FMA, checked just above.
            return unsafe { by_columns_avx2(a_t, b, out, (rows, inner, cols)) };
        }
    }
    by_columns(a_t, b, out, (rows, inner, cols));
}

/// [`tiles_avx2`] with the columns as a constant (see [`by_columns`]).
///
/// # Safety
/// The CPU has AVX2 and FMA; the operands fit their shapes (checked by the caller).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn by_columns_avx2(a_t: &[f32], b: &[f32], out: &mut [f32], dims: (usize, usize, usize)) {
    // SAFETY: as this function's.
    unsafe {
        match dims.2 {
            1 => tiles_avx2::<1, 4>(a_t, b, out, dims),
            2 => tiles_avx2::<2, 4>(a_t, b, out, dims),
            3 => tiles_avx2::<3, 2>(a_t, b, out, dims),
            4 => tiles_avx2::<4, 2>(a_t, b, out, dims),
            5 => tiles_avx2::<5, 1>(a_t, b, out, dims),
            6 => tiles_avx2::<6, 1>(a_t, b, out, dims),
            _ => tiles_avx2::<7, 1>(a_t, b, out, dims),
        }
    }
}

/// [`tiles`] in AVX2 registers: `G × C` vectors of sums, `G` of rows and one broadcast column
/// value, at most 13 of the 16 registers.
///
/// # Safety
/// The CPU has AVX2 and FMA; `a_t` holds `inner × rows` values, `b` `inner × C` and `out`
/// `rows × C`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn tiles_avx2<const C: usize, const G: usize>(
    a_t: &[f32],
    b: &[f32],
    out: &mut [f32],
    (rows, inner, cols): (usize, usize, usize),
) {
    use std::arch::x86_64::*;
    let tile = G * LANES;
    let mut r0 = 0;
    while r0 + tile <= rows {
        let mut sum = [[_mm256_setzero_ps(); C]; G];
        for j in 0..inner {
            // SAFETY: rows r0..r0 + tile of row j of a_t lie inside it.
            unsafe {
                let a = a_t.as_ptr().add(j * rows + r0);
                let rows_of: [__m256; G] =
                    std::array::from_fn(|g| _mm256_loadu_ps(a.add(g * LANES)));
                for (c, &value) in b[j * C..(j + 1) * C].iter().enumerate() {
                    let bc = _mm256_set1_ps(value);
                    for (sums, &row) in sum.iter_mut().zip(&rows_of) {
                        sums[c] = _mm256_fmadd_ps(row, bc, sums[c]);
                    }
                }
            }
        }
        for (g, sums) in sum.iter().enumerate() {
            for (c, &v) in sums.iter().enumerate() {
                let mut lanes = [0.0f32; LANES];
                // SAFETY: `lanes` holds eight values.
                unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), v) };
                for (l, s) in lanes.into_iter().enumerate() {
                    out[(r0 + g * LANES + l) * C + c] = s;
                }
            }
        }
        r0 += tile;
    }
    // The rows the tiles leave, one at a time (the portable path's remainder).
    remainder::<C>(a_t, b, out, (rows, inner, cols), r0);
}

/// The columns as a constant, and with them how many vectors of rows a tile holds: at most
/// eight vectors of sums. The portable path, and the reference of the AVX2 one.
#[inline(always)]
fn by_columns(a_t: &[f32], b: &[f32], out: &mut [f32], dims: (usize, usize, usize)) {
    match dims.2 {
        1 => tiles::<1, 4>(a_t, b, out, dims),
        2 => tiles::<2, 4>(a_t, b, out, dims),
        3 => tiles::<3, 2>(a_t, b, out, dims),
        4 => tiles::<4, 2>(a_t, b, out, dims),
        5 => tiles::<5, 1>(a_t, b, out, dims),
        6 => tiles::<6, 1>(a_t, b, out, dims),
        _ => tiles::<7, 1>(a_t, b, out, dims),
    }
}

/// Tiles of `G` vectors of rows by `C` columns, then the rows they leave one at a time.
#[inline(always)]
fn tiles<const C: usize, const G: usize>(
    a_t: &[f32],
    b: &[f32],
    out: &mut [f32],
    (rows, inner, cols): (usize, usize, usize),
) {
    let tile = G * LANES;
    let mut r0 = 0;
    while r0 + tile <= rows {
        let mut sum = [[[0.0f32; LANES]; C]; G];
        for j in 0..inner {
            let a = &a_t[j * rows + r0..j * rows + r0 + tile];
            let bj = &b[j * C..j * C + C];
            for g in 0..G {
                for c in 0..C {
                    for l in 0..LANES {
                        sum[g][c][l] = a[g * LANES + l].mul_add(bj[c], sum[g][c][l]);
                    }
                }
            }
        }
        for (g, sums) in sum.iter().enumerate() {
            for (c, lanes) in sums.iter().enumerate() {
                for (l, &s) in lanes.iter().enumerate() {
                    out[(r0 + g * LANES + l) * C + c] = s;
                }
            }
        }
        r0 += tile;
    }
    remainder::<C>(a_t, b, out, (rows, inner, cols), r0);
}

/// Rows `from..rows`, one at a time.
#[inline(always)]
fn remainder<const C: usize>(
    a_t: &[f32],
    b: &[f32],
    out: &mut [f32],
    (rows, inner, _): (usize, usize, usize),
    from: usize,
) {
    for r in from..rows {
        let mut sum = [0.0f32; C];
        for j in 0..inner {
            let a = a_t[j * rows + r];
            for c in 0..C {
                sum[c] = a.mul_add(b[j * C + c], sum[c]);
            }
        }
        out[r * C..(r + 1) * C].copy_from_slice(&sum);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::relu_product::{bits, sequential_product};

    #[test]
    fn a_narrow_product_gives_the_sums_of_every_term_in_order() {
        let mut rng = bpa_protocol::rng::Rng::new(5);
        for (rows, inner, cols) in [
            (64, 256, 2),
            (256, 64, 2),
            (37, 70, 3),
            (5, 9, 7),
            (64, 64, 1),
        ] {
            // A ReLU's output on the left: zeros among its terms.
            let a: Vec<f32> = (0..rows * inner)
                .map(|_| rng.uniform(-1.0, 1.0).max(0.0) as f32)
                .collect();
            let b: Vec<f32> = (0..inner * cols)
                .map(|_| rng.uniform(-1.0, 1.0) as f32)
                .collect();
            let mut a_t = Vec::new();
            crate::relu_product::transpose(&a, rows, inner, &mut a_t);
            let mut got = vec![f32::NAN; rows * cols];
            product_of_transposed(&a_t, &b, &mut got, (rows, inner, cols));
            let want = bits(&sequential_product(&a, &b, (rows, inner, cols)));
            assert_eq!(bits(&got), want, "({rows}, {inner}, {cols})");
            let mut sparse = vec![f32::NAN; rows * cols];
            crate::relu_product::product(&a, &b, &mut sparse, (rows, inner, cols));
            assert_eq!(
                bits(&sparse),
                want,
                "({rows}, {inner}, {cols}): zeros skipped"
            );
            let mut portable = vec![f32::NAN; rows * cols];
            by_columns(&a_t, &b, &mut portable, (rows, inner, cols));
            assert_eq!(
                bits(&portable),
                want,
                "({rows}, {inner}, {cols}): the portable path"
            );
        }
    }
}
