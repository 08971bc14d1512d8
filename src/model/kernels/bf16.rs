//! Matrix products in bf16 with f32 sums, on CPUs with AVX-512 BF16 (`vdpbf16ps`): both
//! operands are rounded to bf16 (to nearest, ties to even) and packed in pairs along the
//! shared dimension; every pair's two products are exact in f32 and summed into f32
//! accumulators. With both operands packed ahead, a product runs 4.7x to 4.9x as fast as the
//! `gemm` crate's f32 one at the decoder's sizes on the development machine, a training step
//! 1.25x to 1.8x (docs/experiments.md, "bf16 products").
//!
//! The right-hand operand is packed once ([`Packed`]) for all the products it takes part in
//! (a layer's weights across a call's row chunks); the left-hand one is packed by each
//! product.

use super::{MatMut, MatRef};

/// Rows of a register tile.
const MR: usize = 6;
/// 16-lane vectors across a register tile.
const NV: usize = 4;
/// Columns of a register tile.
const NR: usize = 16 * NV;

/// Whether this CPU runs the bf16 products.
pub fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512bf16")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// `x` rounded to bf16 (to nearest, ties to even; denormals flushed to zero, NaN kept NaN), as
/// the hardware conversion does.
fn to_bf16(x: f32) -> u32 {
    let bits = x.to_bits();
    if x.is_nan() {
        return (bits >> 16) | 0x40;
    }
    if bits & 0x7f80_0000 == 0 {
        return (bits >> 16) & 0x8000;
    }
    (bits + 0x7fff + ((bits >> 16) & 1)) >> 16
}

/// The bf16 pair of `m`'s elements `(r, 2p)` and `(r, 2p + 1)` (the second 0 past the end),
/// the first in the low half.
fn pair(m: &MatRef<'_>, r: usize, p: usize) -> u32 {
    let at = |c: usize| m.data[r * m.row_stride + c * m.col_stride];
    let lo = to_bf16(at(2 * p));
    let hi = if 2 * p + 1 < m.cols {
        to_bf16(at(2 * p + 1))
    } else {
        0
    };
    lo | (hi << 16)
}

/// `dst[r, c0..c0 + sums.len()] = scale sums`, or `+=` with `accumulate`.
fn write_row(
    dst: &mut MatMut<'_>,
    r: usize,
    c0: usize,
    sums: &[f32],
    accumulate: bool,
    scale: f32,
) {
    let (rs, cs) = (dst.row_stride, dst.col_stride);
    if cs == 1 {
        let row = &mut dst.data[r * rs + c0..][..sums.len()];
        if accumulate {
            row.iter_mut().zip(sums).for_each(|(d, s)| *d += scale * s);
        } else {
            row.iter_mut().zip(sums).for_each(|(d, s)| *d = scale * s);
        }
        return;
    }
    for (j, s) in sums.iter().enumerate() {
        let d = &mut dst.data[r * rs + (c0 + j) * cs];
        *d = if accumulate {
            *d + scale * s
        } else {
            scale * s
        };
    }
}

/// A right-hand operand `[k, n]` packed for [`gemm`]: column panels of [`NR`], each
/// `[pair][NR]` bf16 pairs of rows `2p` and `2p + 1`, the columns past the end zero.
#[derive(Clone, Debug)]
pub struct Packed {
    panels: Vec<u32>,
    rows: usize,
    cols: usize,
}

impl Packed {
    /// Packs `b`.
    ///
    /// # Panics
    /// If the CPU lacks AVX-512 BF16 ([`available`]).
    pub fn new(b: MatRef<'_>) -> Self {
        assert!(available(), "bf16 products need AVX-512 BF16");
        let pairs = b.rows.div_ceil(2);
        let mut panels = vec![0u32; b.cols.div_ceil(NR) * pairs * NR];
        let at = |c: usize, p: usize| ((c / NR) * pairs + p) * NR + c % NR;
        if b.row_stride == 1 && b.col_stride != 1 {
            // A transposed view: copied row-major first, so that rows go in 16 at a time.
            let mut row_major = vec![0.0f32; b.rows * b.cols];
            for (r, row) in row_major.chunks_exact_mut(b.cols.max(1)).enumerate() {
                for (c, v) in row.iter_mut().enumerate() {
                    *v = b.data[r + c * b.col_stride];
                }
            }
            let copy = MatRef::new(&row_major, b.rows, b.cols);
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the CPU runs AVX-512F and AVX-512 BF16 (asserted above).
            unsafe {
                x86::pack(&copy.t(), &mut panels, at)
            };
        } else {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above.
            unsafe {
                x86::pack(&b.t(), &mut panels, at)
            };
        }
        Self {
            panels,
            rows: b.rows,
            cols: b.cols,
        }
    }

    /// Rows and columns of the operand.
    pub fn shape(&self) -> (usize, usize) {
        (self.rows, self.cols)
    }
}

/// `dst = scale a b`, or `dst += scale a b` with `accumulate`, in bf16 products; single-threaded.
///
/// # Panics
/// If the shapes disagree.
pub fn gemm(dst: MatMut<'_>, a: MatRef<'_>, b: &Packed, accumulate: bool, scale: f32) {
    super::check_shapes(&dst, &a, b.shape());
    if dst.rows == 0 || dst.cols == 0 {
        return;
    }
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a `Packed` exists only where the CPU runs AVX-512F and AVX-512 BF16.
    unsafe {
        x86::gemm(dst, a, b, accumulate, scale)
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{MR, NR, NV, Packed, pair, write_row};
    use crate::model::kernels::{MatMut, MatRef};
    use std::arch::x86_64::*;

    /// Packs `m` (`R x K`) as bf16 pairs along its columns: pair `p` of row `r` goes to
    /// `out[at(r, p)]`. Where `m`'s columns are adjacent and `at` steps by one along `p`, 16
    /// pairs of a row go at a time; where its rows are adjacent and `at` steps by one along
    /// `r` in runs of 16 rows from multiples of 16, 16 rows of a pair go at a time.
    #[target_feature(enable = "avx512f,avx512bf16")]
    pub(super) fn pack(m: &MatRef<'_>, out: &mut [u32], at: impl Fn(usize, usize) -> usize) {
        let (rows, k) = (m.rows, m.cols);
        let pairs = k.div_ceil(2);
        if m.col_stride == 1 && pairs > 1 && at(0, 1) == at(0, 0) + 1 {
            for r in 0..rows {
                let row = &m.data[r * m.row_stride..][..k];
                let mut p = 0;
                while 2 * p + 32 <= k {
                    let dst = &mut out[at(r, p)..][..16];
                    // SAFETY: 32 floats from 2p lie in the row, 16 u32 in `dst`.
                    unsafe {
                        let lo = _mm512_loadu_ps(row.as_ptr().add(2 * p));
                        let hi = _mm512_loadu_ps(row.as_ptr().add(2 * p + 16));
                        let v =
                            std::mem::transmute::<__m512bh, __m512i>(_mm512_cvtne2ps_pbh(hi, lo));
                        _mm512_storeu_si512(dst.as_mut_ptr().cast(), v);
                    }
                    p += 16;
                }
                for q in p..pairs {
                    out[at(r, q)] = pair(m, r, q);
                }
            }
            return;
        }
        let mut done_rows = 0;
        if m.row_stride == 1 && rows > 1 && at(1, 0) == at(0, 0) + 1 {
            // Lane i of the result takes 16-bit element i / 2 of the even column's half, or
            // of the odd column's half (elements 16..32) for odd i: the two interleaved.
            let lanes: [i16; 32] = std::array::from_fn(|i| (i / 2 + 16 * (i % 2)) as i16);
            // SAFETY: 32 i16 are 64 bytes.
            let interleave = unsafe { _mm512_loadu_si512(lanes.as_ptr().cast()) };
            // Pair by pair, so the two columns are read front to back.
            let full = rows / 16 * 16;
            for p in 0..pairs {
                let column = |c: usize| &m.data[c * m.col_stride..][..full];
                let (even, odd) = (column(2 * p), (2 * p + 1 < k).then(|| column(2 * p + 1)));
                for r in (0..full).step_by(16) {
                    let dst = &mut out[at(r, p)..][..16];
                    // SAFETY: both columns hold `full` floats, `dst` 16 u32.
                    unsafe {
                        let lo = _mm512_loadu_ps(even.as_ptr().add(r));
                        let hi = match odd {
                            Some(odd) => _mm512_loadu_ps(odd.as_ptr().add(r)),
                            None => _mm512_setzero_ps(),
                        };
                        let v =
                            std::mem::transmute::<__m512bh, __m512i>(_mm512_cvtne2ps_pbh(hi, lo));
                        let v = _mm512_permutexvar_epi16(interleave, v);
                        _mm512_storeu_si512(dst.as_mut_ptr().cast(), v);
                    }
                }
            }
            done_rows = full;
        }
        for r in done_rows..rows {
            for p in 0..pairs {
                out[at(r, p)] = pair(m, r, p);
            }
        }
    }

    /// The packed left-hand operand: pair `p` of row `r` at `data[r * row_step + p * pair_step]`.
    struct Left {
        data: Vec<u32>,
        row_step: usize,
        pair_step: usize,
    }

    /// The left-hand operand against one panel of the right-hand one, into columns
    /// `col0..col0 + cols` of the destination.
    struct PanelProduct<'p> {
        left: &'p Left,
        panel: &'p [u32],
        pairs: usize,
        col0: usize,
        cols: usize,
        accumulate: bool,
        scale: f32,
    }

    /// One register tile of `job`: its `R` rows from `row0`.
    #[target_feature(enable = "avx512f,avx512bf16")]
    fn tile<const R: usize>(job: &PanelProduct<'_>, row0: usize, dst: &mut MatMut<'_>) {
        let PanelProduct {
            left: a,
            panel,
            pairs,
            col0,
            cols,
            accumulate,
            scale,
        } = *job;
        let mut acc = [[_mm512_setzero_ps(); NV]; R];
        // Checked once here, so the loop below reads without bounds checks (which made the
        // accumulators spill to the stack).
        assert!(panel.len() >= pairs * NR, "a panel shorter than its pairs");
        assert!(
            pairs == 0 || (row0 + R - 1) * a.row_step + (pairs - 1) * a.pair_step < a.data.len(),
            "a tile's rows past the packed operand"
        );
        let (left, right) = (a.data.as_ptr(), panel.as_ptr());
        for p in 0..pairs {
            // SAFETY: every offset lies inside the two buffers (asserted above).
            unsafe {
                let bv: [__m512i; NV] =
                    std::array::from_fn(|q| _mm512_loadu_si512(right.add(p * NR + 16 * q).cast()));
                for (r, acc) in acc.iter_mut().enumerate() {
                    let pair = *left.add((row0 + r) * a.row_step + p * a.pair_step);
                    let av =
                        std::mem::transmute::<__m512i, __m512bh>(_mm512_set1_epi32(pair as i32));
                    for (acc, b) in acc.iter_mut().zip(&bv) {
                        let b = std::mem::transmute::<__m512i, __m512bh>(*b);
                        *acc = _mm512_dpbf16_ps(*acc, av, b);
                    }
                }
            }
        }
        let scale_v = _mm512_set1_ps(scale);
        for (r, acc) in acc.iter().enumerate() {
            let row = row0 + r;
            if cols == NR && dst.col_stride == 1 {
                let out = &mut dst.data[row * dst.row_stride + col0..][..NR];
                for (q, v) in acc.iter().enumerate() {
                    // SAFETY: 16 floats from 16 q lie in `out`.
                    unsafe {
                        let at = out.as_mut_ptr().add(16 * q);
                        let v = if accumulate {
                            _mm512_fmadd_ps(scale_v, *v, _mm512_loadu_ps(at))
                        } else {
                            _mm512_mul_ps(scale_v, *v)
                        };
                        _mm512_storeu_ps(at, v);
                    }
                }
            } else {
                let mut sums = [0.0f32; NR];
                for (q, v) in acc.iter().enumerate() {
                    // SAFETY: 16 floats from 16 q lie in `sums`.
                    unsafe { _mm512_storeu_ps(sums.as_mut_ptr().add(16 * q), *v) };
                }
                write_row(dst, row, col0, &sums[..cols], accumulate, scale);
            }
        }
    }

    #[target_feature(enable = "avx512f,avx512bf16")]
    pub(super) fn gemm(
        mut dst: MatMut<'_>,
        a: MatRef<'_>,
        b: &Packed,
        accumulate: bool,
        scale: f32,
    ) {
        let (m, n) = (dst.rows, dst.cols);
        let pairs = a.cols.div_ceil(2);
        // Rows of pairs, or pairs of rows where `a`'s rows are adjacent (a transposed view),
        // so that packing writes 16 adjacent pairs at a time either way.
        let (row_step, pair_step) = if a.col_stride != 1 && a.row_stride == 1 {
            (1, m)
        } else {
            (pairs, 1)
        };
        let mut left = Left {
            data: vec![0u32; m * pairs],
            row_step,
            pair_step,
        };
        pack(&a, &mut left.data, |r, p| r * row_step + p * pair_step);
        for panel in 0..n.div_ceil(NR) {
            let col0 = panel * NR;
            let cols = NR.min(n - col0);
            let job = PanelProduct {
                left: &left,
                panel: &b.panels[panel * pairs * NR..],
                pairs,
                col0,
                cols,
                accumulate,
                scale,
            };
            for row0 in (0..m).step_by(MR) {
                match MR.min(m - row0) {
                    6 => tile::<6>(&job, row0, &mut dst),
                    5 => tile::<5>(&job, row0, &mut dst),
                    4 => tile::<4>(&job, row0, &mut dst),
                    3 => tile::<3>(&job, row0, &mut dst),
                    2 => tile::<2>(&job, row0, &mut dst),
                    _ => tile::<1>(&job, row0, &mut dst),
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::{Precision, Prepared};
    use super::*;

    fn rounded(x: f32) -> f64 {
        f64::from(f32::from_bits(to_bf16(x) << 16))
    }

    /// `n` values of mixed sign and size.
    fn wave(n: usize, f: f32) -> Vec<f32> {
        (0..n)
            .map(|i| (i as f32 * f).sin() * (1.0 + (i % 7) as f32))
            .collect()
    }

    #[test]
    fn products_are_the_f32_sums_of_the_rounded_operands() {
        if !available() {
            let b = wave(16 * 16, 0.3);
            let prepared = Prepared::new(MatRef::new(&b, 16, 16), Precision::Bf16);
            assert!(
                matches!(prepared, Prepared::F32),
                "f32 without AVX-512 BF16"
            );
            return;
        }
        // Odd sizes (edge tiles and an unpaired last row), transposed and strided views.
        for (m, k, n) in [
            (1, 16, 16),
            (7, 33, 65),
            (13, 64, 130),
            (6, 2, 64),
            (40, 31, 17),
        ] {
            let a = wave(m * k, 0.37);
            let b = wave(k * n, 0.91);
            let a_t: Vec<f32> = (0..k * m).map(|i| a[(i % m) * k + i / m]).collect();
            let b_t: Vec<f32> = (0..n * k).map(|i| b[(i % k) * n + i / k]).collect();
            for (transpose_a, transpose_b) in
                [(false, false), (true, false), (false, true), (true, true)]
            {
                let av = if transpose_a {
                    MatRef::new(&a_t, k, m).t()
                } else {
                    MatRef::new(&a, m, k)
                };
                let bv = if transpose_b {
                    MatRef::new(&b_t, n, k).t()
                } else {
                    MatRef::new(&b, k, n)
                };
                let packed = Packed::new(bv);
                for accumulate in [false, true] {
                    // Columns 1..n + 1 of an m x (n + 2) buffer.
                    let mut dst = vec![1.0f32; m * (n + 2)];
                    gemm(
                        MatMut::columns(&mut dst, m, n + 2, 1, n),
                        av,
                        &packed,
                        accumulate,
                        0.5,
                    );
                    for i in 0..m {
                        for j in 0..n + 2 {
                            let got = f64::from(dst[i * (n + 2) + j]);
                            if j == 0 || j == n + 1 {
                                assert_eq!(got, 1.0, "outside the view ({i}, {j})");
                                continue;
                            }
                            let terms =
                                (0..k).map(|c| rounded(a[i * k + c]) * rounded(b[c * n + j - 1]));
                            let (sum, size) =
                                terms.fold((0.0, 0.0), |(s, z), t| (s + t, z + t.abs()));
                            let want = f64::from(accumulate) + 0.5 * sum;
                            assert!(
                                (got - want).abs() <= 1e-6 * (1.0 + size),
                                "{m}x{k}x{n} {transpose_a} {transpose_b} {accumulate} ({i}, {j}): {got} against {want}"
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn rounding_is_the_hardware_conversion() {
        if !available() {
            return;
        }
        let mut values = vec![
            0.0f32,
            -0.0,
            1.0,
            -1.5,
            f32::MAX,
            f32::MIN_POSITIVE,
            f32::MIN_POSITIVE / 4.0,
            -f32::MIN_POSITIVE / 3.0,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            f32::from_bits(0x3f80_8000),
            f32::from_bits(0x3f81_8000),
            f32::from_bits(0x3f80_8001),
            f32::from_bits(0x7f7f_ffff),
        ];
        values.extend(wave(17, 1.3));
        values.resize(32, 0.25);
        // One 1 x 32 row goes through the vector conversion; the same values as 32 rows of one
        // element, every other one of a buffer, through the scalar one.
        let a = MatRef::new(&values, 1, 32);
        let spread: Vec<f32> = values.iter().flat_map(|&v| [v, 7.0]).collect();
        let column = MatRef::strided(&spread, 32, 1, 2, 1);
        let mut vector = vec![0u32; 16];
        let mut scalar = vec![0u32; 32];
        // SAFETY: the CPU runs AVX-512F and AVX-512 BF16 (checked above).
        unsafe {
            x86::pack(&a, &mut vector, |_, p| p);
            x86::pack(&column, &mut scalar, |r, _| r);
        }
        for (i, v) in values.iter().enumerate() {
            let hardware = (vector[i / 2] >> (16 * (i % 2))) & 0xffff;
            assert_eq!(hardware, scalar[i] & 0xffff, "{v:e} ({:#x})", v.to_bits());
        }
    }
}
