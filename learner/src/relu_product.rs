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
        if std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
            && std::arch::is_x86_feature_detected!("popcnt")
        {
            // SAFETY: the CPU has AVX2, FMA and POPCNT, checked just above.
            return unsafe { product_avx2(a, b, out, (rows, inner, cols)) };
        }
    }
    product_body(a, b, out, (rows, inner, cols), nonzero_terms);
}

/// # Safety
/// The CPU has AVX2, FMA and POPCNT.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma,popcnt")]
unsafe fn product_avx2(a: &[f32], b: &[f32], out: &mut [f32], dims: (usize, usize, usize)) {
    // SAFETY: as this function's; `product_body` gives the gathering buffers of a row's length
    // and eight more.
    product_body(a, b, out, dims, |row, terms| unsafe {
        nonzero_terms_avx2(row, terms)
    });
}

/// A row's nonzero terms: their positions and values, in increasing position. The buffers hold
/// eight values more than a row, for [`nonzero_terms_avx2`]'s whole-vector stores.
#[derive(Default)]
struct Terms {
    at: Vec<u32>,
    value: Vec<f32>,
}

/// Gathers the nonzero values of `row` (NaN counts as nonzero, as `!= 0.0` has it) into
/// `terms`; returns how many there are. Every value is written, and the count moves past the
/// nonzero ones: no branch on which way a ReLU went (a coin toss for the branch predictor).
fn nonzero_terms(row: &[f32], terms: &mut Terms) -> usize {
    let mut n = 0;
    for (j, &v) in row.iter().enumerate() {
        terms.at[n] = j as u32;
        terms.value[n] = v;
        n += usize::from(v != 0.0);
    }
    n
}

/// For each mask of eight lanes, the lanes that are set, in increasing order, one byte each.
#[cfg(target_arch = "x86_64")]
const SET_LANES: [u64; 256] = {
    let mut table = [0u64; 256];
    let mut mask = 0;
    while mask < 256 {
        let (mut packed, mut n, mut lane) = (0u64, 0, 0);
        while lane < 8 {
            if mask & (1 << lane) != 0 {
                packed |= (lane as u64) << (8 * n);
                n += 1;
            }
            lane += 1;
        }
        table[mask] = packed;
        mask += 1;
    }
    table
};

/// [`nonzero_terms`] eight values at a time: a vector's nonzero lanes are moved to its front
/// (a permutation looked up by their mask) and the whole vector is stored; the count moves on by
/// the number of them.
///
/// # Safety
/// The CPU has AVX2 and POPCNT; `terms` holds `row.len() + 8` values.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,popcnt")]
unsafe fn nonzero_terms_avx2(row: &[f32], terms: &mut Terms) -> usize {
    use std::arch::x86_64::*;
    let (at, value) = (terms.at.as_mut_ptr(), terms.value.as_mut_ptr());
    let mut n = 0;
    let whole = row.len() / 8 * 8;
    let mut positions = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    for j0 in (0..whole).step_by(8) {
        // SAFETY: values j0..j0 + 8 of `row` exist; at most n + 8 ≤ row.len() + 8 values of
        // `terms` are written.
        unsafe {
            let v = _mm256_loadu_ps(row.as_ptr().add(j0));
            let mask = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_NEQ_UQ>(v, _mm256_setzero_ps()));
            let mask = mask as usize & 0xff;
            let order = _mm256_cvtepu8_epi32(_mm_cvtsi64_si128(SET_LANES[mask] as i64));
            _mm256_storeu_ps(value.add(n), _mm256_permutevar8x32_ps(v, order));
            _mm256_storeu_si256(
                at.add(n).cast::<__m256i>(),
                _mm256_permutevar8x32_epi32(positions, order),
            );
            n += mask.count_ones() as usize;
        }
        positions = _mm256_add_epi32(positions, _mm256_set1_epi32(8));
    }
    for (j, &v) in row.iter().enumerate().skip(whole) {
        terms.at[n] = j as u32;
        terms.value[n] = v;
        n += usize::from(v != 0.0);
    }
    n
}

#[inline(always)]
fn product_body(
    a: &[f32],
    b: &[f32],
    out: &mut [f32],
    (rows, inner, cols): (usize, usize, usize),
    gather: impl Fn(&[f32], &mut Terms) -> usize,
) {
    let mut terms = Terms {
        at: vec![0; inner + 8],
        value: vec![0.0; inner + 8],
    };
    for r in 0..rows {
        let n = gather(&a[r * inner..(r + 1) * inner], &mut terms);
        let nonzero = terms.at[..n].iter().zip(&terms.value[..n]);
        let row = &mut out[r * cols..(r + 1) * cols];
        // Blocks of 64 columns, then one each of 32, 16 and 8, then single columns: every
        // block's sums stay in registers.
        let mut c0 = blocks::<BLOCK>(nonzero.clone(), b, cols, row, 0);
        c0 = blocks::<32>(nonzero.clone(), b, cols, row, c0);
        c0 = blocks::<16>(nonzero.clone(), b, cols, row, c0);
        c0 = blocks::<8>(nonzero.clone(), b, cols, row, c0);
        if c0 < cols {
            let rest = &mut row[c0..];
            rest.fill(0.0);
            for (&j, &v) in nonzero {
                let j = j as usize;
                for (s, &w) in rest.iter_mut().zip(&b[j * cols + c0..(j + 1) * cols]) {
                    *s = v.mul_add(w, *s);
                }
            }
        }
    }
}

/// The sums of `row`'s columns `c0..` in blocks of `W`, as many as fit; returns the first
/// column left.
#[inline(always)]
fn blocks<'t, const W: usize>(
    nonzero: impl Iterator<Item = (&'t u32, &'t f32)> + Clone,
    b: &[f32],
    cols: usize,
    row: &mut [f32],
    mut c0: usize,
) -> usize {
    while c0 + W <= cols {
        let mut sum = [0.0f32; W];
        for (&j, &v) in nonzero.clone() {
            let from: &[f32; W] = b[j as usize * cols + c0..][..W]
                .try_into()
                .expect("a block of W");
            for l in 0..W {
                sum[l] = v.mul_add(from[l], sum[l]);
            }
        }
        row[c0..c0 + W].copy_from_slice(&sum);
        c0 += W;
    }
    c0
}

/// The columns of `m[rows × cols]` with a nonzero value (NaN counts), in increasing order.
pub(crate) fn live_columns(m: &[f32], rows: usize, cols: usize, live: &mut Vec<usize>) {
    let mut any = vec![false; cols];
    for row in m[..rows * cols].chunks_exact(cols) {
        for (a, &v) in any.iter_mut().zip(row) {
            *a |= v != 0.0;
        }
    }
    live.clear();
    live.extend(any.iter().enumerate().filter(|(_, a)| **a).map(|(c, _)| c));
}

/// `to[rows × width]` = the columns `live` of `from[rows × cols]`, then zeros up to `width`.
pub(crate) fn gather_columns(
    from: &[f32],
    (rows, cols): (usize, usize),
    live: &[usize],
    width: usize,
    to: &mut Vec<f32>,
) {
    to.clear();
    to.resize(rows * width, 0.0);
    if width == 0 || cols == 0 {
        return;
    }
    for (row, out) in from[..rows * cols]
        .chunks_exact(cols)
        .zip(to.chunks_exact_mut(width))
    {
        for (o, &c) in out.iter_mut().zip(live) {
            *o = row[c];
        }
    }
}

/// `to[rows × cols]` = zeros, with `from[rows × width]`'s first `live.len()` columns put back
/// at the columns `live`.
pub(crate) fn scatter_columns(
    from: &[f32],
    (rows, width): (usize, usize),
    live: &[usize],
    cols: usize,
    to: &mut [f32],
) {
    if width == 0 || cols == 0 {
        to[..rows * cols].fill(0.0);
        return;
    }
    for (row, out) in from[..rows * width]
        .chunks_exact(width)
        .zip(to[..rows * cols].chunks_exact_mut(cols))
    {
        out.fill(0.0);
        for (&v, &c) in row.iter().zip(live) {
            out[c] = v;
        }
    }
}

/// How many of `values` are zero.
pub(crate) fn zeros(values: &[f32]) -> usize {
    values.iter().map(|&v| usize::from(v == 0.0)).sum()
}

/// The transpose of `from[rows × cols]` into the first `cols × rows` values of `to`, which
/// grows to hold them and never shrinks: a buffer that takes operands of several sizes in turn
/// is not zeroed again each time it grows back.
pub(crate) fn transpose(from: &[f32], rows: usize, cols: usize, to: &mut Vec<f32>) {
    if to.len() < rows * cols {
        to.resize(rows * cols, 0.0);
    }
    transpose_into(from, rows, cols, to);
}

/// [`transpose`] into a buffer of `rows × cols` values (or more).
pub(crate) fn transpose_into(from: &[f32], rows: usize, cols: usize, to: &mut [f32]) {
    assert!(
        from.len() >= rows * cols && to.len() >= rows * cols,
        "a transpose's operands do not fit their shape"
    );
    let (mut rows8, mut cols8) = (0, 0);
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            (rows8, cols8) = (rows / 8 * 8, cols / 8 * 8);
            // SAFETY: the CPU has AVX2 (checked just above); `from` holds `rows × cols` values
            // and `to` as many (checked and resized above).
            unsafe { transpose_8x8_blocks(from, rows, cols, to) };
        }
    }
    // What the 8 × 8 blocks left: the last rows and columns (all of it without AVX2).
    for r in 0..rows {
        let c_from = if r < rows8 { cols8 } else { 0 };
        for c in c_from..cols {
            to[c * rows + r] = from[r * cols + c];
        }
    }
}

/// The transpose of every whole 8 × 8 block, eight rows of eight lanes at a time.
///
/// # Safety
/// The CPU has AVX2; `from` and `to` hold at least `rows × cols` values.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn transpose_8x8_blocks(from: &[f32], rows: usize, cols: usize, to: &mut [f32]) {
    use std::arch::x86_64::*;
    let (f, t) = (from.as_ptr(), to.as_mut_ptr());
    for r0 in (0..rows / 8 * 8).step_by(8) {
        for c0 in (0..cols / 8 * 8).step_by(8) {
            // SAFETY: rows r0..r0+8 and columns c0..c0+8 lie inside both matrices.
            unsafe {
                let row = |i: usize| _mm256_loadu_ps(f.add((r0 + i) * cols + c0));
                let (a0, a1, a2, a3) = (row(0), row(1), row(2), row(3));
                let (a4, a5, a6, a7) = (row(4), row(5), row(6), row(7));
                // Pairs of rows interleaved, then quadruples, then the two halves swapped.
                let (t0, t1) = (_mm256_unpacklo_ps(a0, a1), _mm256_unpackhi_ps(a0, a1));
                let (t2, t3) = (_mm256_unpacklo_ps(a2, a3), _mm256_unpackhi_ps(a2, a3));
                let (t4, t5) = (_mm256_unpacklo_ps(a4, a5), _mm256_unpackhi_ps(a4, a5));
                let (t6, t7) = (_mm256_unpacklo_ps(a6, a7), _mm256_unpackhi_ps(a6, a7));
                let s0 = _mm256_shuffle_ps::<0x44>(t0, t2);
                let s1 = _mm256_shuffle_ps::<0xEE>(t0, t2);
                let s2 = _mm256_shuffle_ps::<0x44>(t1, t3);
                let s3 = _mm256_shuffle_ps::<0xEE>(t1, t3);
                let s4 = _mm256_shuffle_ps::<0x44>(t4, t6);
                let s5 = _mm256_shuffle_ps::<0xEE>(t4, t6);
                let s6 = _mm256_shuffle_ps::<0x44>(t5, t7);
                let s7 = _mm256_shuffle_ps::<0xEE>(t5, t7);
                let column = |j: usize, v| _mm256_storeu_ps(t.add((c0 + j) * rows + r0), v);
                column(0, _mm256_permute2f128_ps::<0x20>(s0, s4));
                column(1, _mm256_permute2f128_ps::<0x20>(s1, s5));
                column(2, _mm256_permute2f128_ps::<0x20>(s2, s6));
                column(3, _mm256_permute2f128_ps::<0x20>(s3, s7));
                column(4, _mm256_permute2f128_ps::<0x31>(s0, s4));
                column(5, _mm256_permute2f128_ps::<0x31>(s1, s5));
                column(6, _mm256_permute2f128_ps::<0x31>(s2, s6));
                column(7, _mm256_permute2f128_ps::<0x31>(s3, s7));
            }
        }
    }
}

/// `a · b` one term at a time, the inner index in order, from zero: the sums that every
/// product of this crate gives.
#[cfg(test)]
pub(crate) fn sequential_product(
    a: &[f32],
    b: &[f32],
    (rows, inner, cols): (usize, usize, usize),
) -> Vec<f32> {
    let mut out = vec![0.0f32; rows * cols];
    for r in 0..rows {
        for c in 0..cols {
            for j in 0..inner {
                out[r * cols + c] = a[r * inner + j].mul_add(b[j * cols + c], out[r * cols + c]);
            }
        }
    }
    out
}

/// The bit patterns of `values`, for comparisons in which −0 and +0 differ.
#[cfg(test)]
pub(crate) fn bits(values: &[f32]) -> Vec<u32> {
    values.iter().map(|v| v.to_bits()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn skipping_zeros_gives_the_sums_of_every_term_in_order() {
        let mut rng = bpa_protocol::rng::Rng::new(4);
        for (rows, inner, cols) in [
            (5, 70, 130),
            (64, 256, 256),
            (3, 9, 2),
            (1, 1, 64),
            (4, 64, 120),
            (2, 30, 61),
        ] {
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
            assert_eq!(
                bits(&got),
                bits(&sequential_product(&a, &b, (rows, inner, cols))),
                "({rows}, {inner}, {cols})"
            );
        }
    }

    #[test]
    fn both_gatherings_find_the_same_nonzero_terms() {
        // Negative zero is zero; NaN is not (as `!= 0.0` has it); rows of whole vectors and not.
        let mut rng = bpa_protocol::rng::Rng::new(6);
        for len in [0, 1, 7, 8, 9, 64, 70, 256] {
            let row: Vec<f32> = (0..len)
                .map(|j| match j % 11 {
                    3 => -0.0,
                    7 => f32::NAN,
                    _ => rng.uniform(-1.0, 1.0).max(0.0) as f32,
                })
                .collect();
            let buffers = || Terms {
                at: vec![0; len + 8],
                value: vec![0.0; len + 8],
            };
            let mut scalar = buffers();
            let n = nonzero_terms(&row, &mut scalar);
            let want: Vec<u32> = (0..len as u32)
                .filter(|&j| row[j as usize] != 0.0)
                .collect();
            assert_eq!(scalar.at[..n], want[..], "length {len}");
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("popcnt")
            {
                let mut simd = buffers();
                // SAFETY: the CPU has AVX2 and POPCNT; the buffers hold len + 8 values.
                let m = unsafe { nonzero_terms_avx2(&row, &mut simd) };
                assert_eq!(simd.at[..m], want[..], "length {len}");
                assert_eq!(
                    bits(&simd.value[..m]),
                    bits(&scalar.value[..n]),
                    "length {len}"
                );
            }
        }
    }

    #[test]
    fn a_weight_gradient_skips_the_zeros_of_either_factor_with_the_same_bits() {
        // dW = xᵀ · dz, and its transpose dzᵀ · x: the same terms in the same order.
        let mut rng = bpa_protocol::rng::Rng::new(8);
        let (rows, inputs, units) = (64, 96, 130);
        let mut sparse = |n: usize, zero_below: f64| -> Vec<f32> {
            (0..n)
                .map(|_| {
                    let v = rng.uniform(-1.0, 1.0);
                    if v < zero_below { 0.0 } else { v as f32 }
                })
                .collect()
        };
        let x = sparse(rows * inputs, 0.0);
        let dz = sparse(rows * units, 0.5);
        let (mut xt, mut dzt) = (Vec::new(), Vec::new());
        transpose(&x, rows, inputs, &mut xt);
        transpose(&dz, rows, units, &mut dzt);
        let mut dw = vec![0.0; inputs * units];
        product(&xt, &dz, &mut dw, (inputs, rows, units));
        let mut dwt = vec![0.0; units * inputs];
        product(&dzt, &x, &mut dwt, (units, rows, inputs));
        let mut back = vec![0.0; inputs * units];
        transpose_into(&dwt, units, inputs, &mut back);
        assert_eq!(back, dw);
        assert!(zeros(&dz) > zeros(&x));
    }

    #[test]
    fn a_weight_gradient_over_the_live_columns_only_has_the_same_bits() {
        // dz with columns that are zero in every row (units off for the whole batch).
        let mut rng = bpa_protocol::rng::Rng::new(10);
        let (rows, inputs, units) = (64, 96, 130);
        let x: Vec<f32> = (0..rows * inputs)
            .map(|_| rng.uniform(-1.0, 1.0).max(0.0) as f32)
            .collect();
        let dz: Vec<f32> = (0..rows * units)
            .map(|k| {
                let v = rng.uniform(-1.0, 1.0) as f32;
                if (k % units) % 3 == 0 || v < -0.5 {
                    0.0
                } else {
                    v
                }
            })
            .collect();
        let mut xt = Vec::new();
        transpose(&x, rows, inputs, &mut xt);
        let mut want = vec![f32::NAN; inputs * units];
        product(&xt, &dz, &mut want, (inputs, rows, units));
        let mut live = Vec::new();
        live_columns(&dz, rows, units, &mut live);
        assert_eq!(live, (0..units).filter(|c| c % 3 != 0).collect::<Vec<_>>());
        let width = live.len().div_ceil(8) * 8;
        let mut compact = Vec::new();
        gather_columns(&dz, (rows, units), &live, width, &mut compact);
        let mut narrow = vec![f32::NAN; inputs * width];
        product(&xt, &compact, &mut narrow, (inputs, rows, width));
        let mut got = vec![f32::NAN; inputs * units];
        scatter_columns(&narrow, (inputs, width), &live, units, &mut got);
        assert_eq!(bits(&got), bits(&want));
        // No live column at all: an empty gather, and zeros scattered.
        gather_columns(&dz, (rows, units), &[], 0, &mut compact);
        assert!(compact.is_empty());
        scatter_columns(&compact, (inputs, 0), &[], units, &mut got);
        assert!(got.iter().all(|&v| v == 0.0));
    }

    #[test]
    fn a_transpose_swaps_rows_and_columns() {
        let mut t = Vec::new();
        transpose(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], 2, 3, &mut t);
        assert_eq!(t, vec![1.0, 4.0, 2.0, 5.0, 3.0, 6.0]);
        // A smaller one into the same buffer: its first values, the rest left.
        transpose(&[7.0, 8.0], 1, 2, &mut t);
        assert_eq!(t, vec![7.0, 8.0, 2.0, 5.0, 3.0, 6.0]);
        // Whole 8 × 8 blocks and the rows and columns they leave.
        for (rows, cols) in [(8, 8), (64, 256), (19, 13), (7, 24)] {
            let from: Vec<f32> = (0..rows * cols).map(|i| i as f32).collect();
            transpose(&from, rows, cols, &mut t);
            for r in 0..rows {
                for c in 0..cols {
                    assert_eq!(
                        t[c * rows + r],
                        from[r * cols + c],
                        "{rows} × {cols} at {r}, {c}"
                    );
                }
            }
        }
    }
}
