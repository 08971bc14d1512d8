//! Row-major `f32` kernels shared by the decoder's inference and training paths: a strided
//! matrix product on top of the `gemm` crate, lane-parallel sums and a vectorisable sine.

/// Defines `$name`, which runs `$portable` (an `#[inline(always)]` function) compiled for
/// AVX-512F or, failing that, AVX2 where the CPU has it (checked at run time) and as built
/// otherwise (baseline x86-64: SSE2). `$avx512` and `$avx2` name the clones. Their
/// element-wise loops run 16 and 8 lanes wide instead of 4; the operations and their order
/// stay the same (Rust never fuses or reorders float arithmetic), so every build gives the
/// same bits, and a model trained on one reproduces on the others.
macro_rules! dispatch_simd {
    ($(#[$attr:meta])* fn $name:ident / $avx512:ident, $avx2:ident => $portable:ident
        ($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)?) => {
        $(#[$attr])*
        fn $name($($arg: $ty),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            {
                if std::arch::is_x86_feature_detected!("avx512f") {
                    // SAFETY: the CPU runs AVX-512F, checked on the line above.
                    return unsafe { $avx512($($arg),*) };
                }
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: the CPU runs AVX2, checked on the line above.
                    return unsafe { $avx2($($arg),*) };
                }
            }
            $portable($($arg),*)
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx512f")]
        $(#[$attr])*
        fn $avx512($($arg: $ty),*) $(-> $ret)? {
            $portable($($arg),*)
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2")]
        $(#[$attr])*
        fn $avx2($($arg: $ty),*) $(-> $ret)? {
            $portable($($arg),*)
        }
    };
}
pub(crate) use dispatch_simd;

mod bf16;

/// How the decoder's large products are computed in training and inversion.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// f32 products and sums.
    #[default]
    F32,
    /// bf16 products with f32 sums ([`bf16`]) where the CPU has AVX-512 BF16, f32 elsewhere:
    /// 1.25x to 1.8x faster training steps and 1.36x faster inversions on the development
    /// machine (docs/experiments.md, "bf16 products").
    Bf16,
}

impl Precision {
    /// What this precision computes on this CPU.
    pub fn on_this_cpu(self) -> Self {
        match self {
            Self::Bf16 if bf16::available() => Self::Bf16,
            _ => Self::F32,
        }
    }
}

/// A right-hand operand made ready once for all the products it takes part in (a layer's
/// weights across a pass's row chunks): nothing to do for f32, bf16 pairs for bf16.
#[derive(Clone, Debug)]
pub enum Prepared {
    /// Read as it is.
    F32,
    /// Packed for bf16 products.
    Bf16(bf16::Packed),
}

impl Prepared {
    /// `b` made ready for products at `precision`; f32 where the CPU lacks bf16 products
    /// and for operands under 16 rows or columns (a register tile is 64 columns wide).
    pub fn new(b: MatRef<'_>, precision: Precision) -> Self {
        if precision.on_this_cpu() == Precision::Bf16 && b.rows >= 16 && b.cols >= 16 {
            Self::Bf16(bf16::Packed::new(b))
        } else {
            Self::F32
        }
    }
}

/// [`gemm`] with `b` as `prepared` made it ready (`b` itself is read for f32).
pub fn gemm_prepared(
    dst: MatMut<'_>,
    a: MatRef<'_>,
    b: MatRef<'_>,
    prepared: &Prepared,
    accumulate: bool,
    scale: f32,
) {
    match prepared {
        Prepared::F32 => gemm(dst, a, b, accumulate, scale),
        Prepared::Bf16(packed) => {
            assert_eq!(
                packed.shape(),
                (b.rows, b.cols),
                "a prepared operand's shape"
            );
            bf16::gemm(dst, a, packed, accumulate, scale)
        }
    }
}

/// Epsilon of every layer norm (burn's default).
pub const LAYER_NORM_EPSILON: f32 = 1e-5;

/// A read-only strided matrix view: element `(i, j)` is `data[i * row_stride + j * col_stride]`.
#[derive(Clone, Copy, Debug)]
pub struct MatRef<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    row_stride: usize,
    col_stride: usize,
}

impl<'a> MatRef<'a> {
    /// A row-major `rows x cols` matrix at the start of `data`.
    pub fn new(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Self::strided(data, rows, cols, cols, 1)
    }

    /// A view with explicit strides.
    pub fn strided(
        data: &'a [f32],
        rows: usize,
        cols: usize,
        row_stride: usize,
        col_stride: usize,
    ) -> Self {
        let view = Self {
            data,
            rows,
            cols,
            row_stride,
            col_stride,
        };
        assert!(view.fits(), "matrix view outside its buffer");
        view
    }

    /// The transpose (no copy).
    pub fn t(self) -> Self {
        Self {
            rows: self.cols,
            cols: self.rows,
            row_stride: self.col_stride,
            col_stride: self.row_stride,
            ..self
        }
    }

    /// Columns `start..start + len`.
    pub fn columns(self, start: usize, len: usize) -> Self {
        assert!(start + len <= self.cols);
        let offset = if len == 0 { 0 } else { start * self.col_stride };
        Self::strided(
            &self.data[offset..],
            self.rows,
            len,
            self.row_stride,
            self.col_stride,
        )
    }

    /// Rows `start..start + len`.
    pub fn rows(self, start: usize, len: usize) -> Self {
        assert!(start + len <= self.rows);
        let offset = if len == 0 { 0 } else { start * self.row_stride };
        Self::strided(
            &self.data[offset..],
            len,
            self.cols,
            self.row_stride,
            self.col_stride,
        )
    }

    fn fits(&self) -> bool {
        self.rows == 0
            || self.cols == 0
            || (self.rows - 1) * self.row_stride + (self.cols - 1) * self.col_stride
                < self.data.len()
    }
}

/// A writable strided matrix view (see [`MatRef`]).
#[derive(Debug)]
pub struct MatMut<'a> {
    data: &'a mut [f32],
    rows: usize,
    cols: usize,
    row_stride: usize,
    col_stride: usize,
}

impl<'a> MatMut<'a> {
    /// A row-major `rows x cols` matrix at the start of `data`.
    pub fn new(data: &'a mut [f32], rows: usize, cols: usize) -> Self {
        Self::strided(data, rows, cols, cols, 1)
    }

    /// A view with explicit strides.
    pub fn strided(
        data: &'a mut [f32],
        rows: usize,
        cols: usize,
        row_stride: usize,
        col_stride: usize,
    ) -> Self {
        let fits = rows == 0
            || cols == 0
            || (rows - 1) * row_stride + (cols - 1) * col_stride < data.len();
        assert!(fits, "matrix view outside its buffer");
        Self {
            data,
            rows,
            cols,
            row_stride,
            col_stride,
        }
    }

    /// Columns `start..start + len` of a row-major `rows x total` buffer.
    pub fn columns(
        data: &'a mut [f32],
        rows: usize,
        total: usize,
        start: usize,
        len: usize,
    ) -> Self {
        assert!(start + len <= total);
        let offset = if len == 0 { 0 } else { start };
        Self::strided(&mut data[offset..], rows, len, total, 1)
    }
}

/// Panics unless `dst = a b` fits, `b` being `[rows, cols]`.
fn check_shapes(dst: &MatMut<'_>, a: &MatRef<'_>, (rows, cols): (usize, usize)) {
    assert!(
        a.rows == dst.rows && cols == dst.cols && a.cols == rows,
        "gemm shapes: [{}, {}] x [{rows}, {cols}] into [{}, {}]",
        a.rows,
        a.cols,
        dst.rows,
        dst.cols
    );
}

/// `dst = scale a b`, or `dst += scale a b` with `accumulate`; single-threaded (callers
/// parallelise over independent work).
pub fn gemm(dst: MatMut<'_>, a: MatRef<'_>, b: MatRef<'_>, accumulate: bool, scale: f32) {
    check_shapes(&dst, &a, (b.rows, b.cols));
    if dst.rows == 0 || dst.cols == 0 {
        return;
    }
    if a.cols == 0 {
        if !accumulate {
            for i in 0..dst.rows {
                for j in 0..dst.cols {
                    dst.data[i * dst.row_stride + j * dst.col_stride] = 0.0;
                }
            }
        }
        return;
    }
    // SAFETY: every view was checked to lie inside its buffer at construction, `dst` is a
    // unique borrow so it aliases neither input, and the shapes agree (asserted above).
    unsafe {
        gemm::gemm(
            dst.rows,
            dst.cols,
            a.cols,
            dst.data.as_mut_ptr(),
            dst.col_stride as isize,
            dst.row_stride as isize,
            accumulate,
            a.data.as_ptr(),
            a.col_stride as isize,
            a.row_stride as isize,
            b.data.as_ptr(),
            b.col_stride as isize,
            b.row_stride as isize,
            if accumulate { 1.0 } else { 0.0 },
            scale,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// `dst (+)= a b` for row-major `a` `[m, k]`, `b` `[k, n]`, `dst` `[m, n]`.
pub fn matmul(
    dst: &mut [f32],
    a: &[f32],
    b: &[f32],
    m: usize,
    k: usize,
    n: usize,
    accumulate: bool,
) {
    gemm(
        MatMut::new(dst, m, n),
        MatRef::new(a, m, k),
        MatRef::new(b, k, n),
        accumulate,
        1.0,
    );
}

/// `dst += a^T b` for row-major `a` `[n, r]`, `b` `[n, c]`, `dst` `[r, c]`: a weight's
/// gradient from a layer's inputs and output gradients.
#[inline(always)]
pub fn add_transposed_product(
    dst: &mut [f32],
    a: &[f32],
    b: &[f32],
    (n, r, c): (usize, usize, usize),
    precision: Precision,
) {
    let b = MatRef::new(b, n, c);
    gemm_prepared(
        MatMut::new(dst, r, c),
        MatRef::new(a, n, r).t(),
        b,
        &Prepared::new(b, precision),
        true,
        1.0,
    );
}

/// `dst = a w^T` for row-major `a` `[n, c]`, `w` `[k, c]`, `dst` `[n, k]`: an input's gradient
/// from a layer's output gradients and its weight, `prepared` from `w^T`.
#[inline(always)]
pub fn product_transposed(
    dst: &mut [f32],
    a: &[f32],
    w: &[f32],
    (n, k, c): (usize, usize, usize),
    prepared: &Prepared,
) {
    gemm_prepared(
        MatMut::new(dst, n, k),
        MatRef::new(a, n, c),
        MatRef::new(w, k, c).t(),
        prepared,
        false,
        1.0,
    );
}

/// `sum f(v)` over `row` in 16 independent lanes, so the compiler can vectorise it.
#[inline(always)]
pub fn lane_sum(row: &[f32], f: impl Fn(f32) -> f32) -> f32 {
    let mut lanes = [0.0f32; 16];
    let chunks = row.chunks_exact(16);
    let rest: f32 = chunks.remainder().iter().map(|&v| f(v)).sum();
    for c in chunks {
        for (l, &v) in lanes.iter_mut().zip(c) {
            *l += f(v);
        }
    }
    lanes.iter().sum::<f32>() + rest
}

/// `sin x` for the encoding's arguments: reduction by pi in two parts (Cody-Waite), then an
/// odd polynomial on `[-pi/2, pi/2]`; absolute error below 1e-6 for `|x| < 2500` (tested),
/// branch-free so loops over it vectorise.
#[inline(always)]
pub fn fast_sin(x: f32) -> f32 {
    const PI_HI: f32 = 3.140625;
    const PI_LO: f32 = 9.676_536e-4;
    let k = round_half_away(x * std::f32::consts::FRAC_1_PI);
    let r = (x - k * PI_HI) - k * PI_LO;
    let r2 = r * r;
    let p = r
        * (1.0
            + r2 * (-1.666_666_6e-1
                + r2 * (8.333_331e-3
                    + r2 * (-1.984_083e-4 + r2 * (2.752_397e-6 + r2 * -2.386_834e-8)))));
    // (-1)^k without a branch: flip the sign bit when k is odd.
    let odd = (integer_bits(k) & 1) as u32;
    f32::from_bits(p.to_bits() ^ (odd << 31))
}

/// Rounding's shift, `1.5 * 2^23`: from `2^23` to `2^24` consecutive integers are consecutive
/// bit patterns.
const SHIFT: f32 = 12_582_912.0;

/// `k as i32` for an integer-valued `|k| < 2^22`, in plain arithmetic: `k + SHIFT` is exact
/// and its bits are `SHIFT`'s plus `k`. Rust's saturating `as` conversion compiles to
/// compares and conditional moves that stop loops from vectorising; this does not.
#[inline(always)]
fn integer_bits(k: f32) -> i32 {
    (k + SHIFT).to_bits() as i32 - SHIFT.to_bits() as i32
}

/// `f32::round` (ties away from zero) for `|x| < 2^22` in plain arithmetic, so loops over it
/// vectorise (`f32::round` is a library call on x86-64): adding and removing `1.5 * 2^23`
/// rounds to the nearest integer with ties to even, and ties rounded down are moved up.
/// Exactly `f32::round` there (tested), so training arithmetic is unchanged.
#[inline(always)]
fn round_half_away(x: f32) -> f32 {
    let a = x.abs();
    let t = (a + SHIFT) - SHIFT;
    let t = if a - t == 0.5 { t + 1.0 } else { t };
    t.copysign(x)
}

/// `e^x` for `x <= 0` (softmax arguments once the maximum is subtracted): `2^k e^r` with `k`
/// the nearest integer to `x log2(e)`, `r` reduced in two parts (Cody-Waite) and Cephes'
/// polynomial for `e^r`; relative error below 1e-6 (tested), exactly 0 below -87, and
/// branch-free so loops over it vectorise.
#[inline(always)]
pub fn fast_exp(x: f32) -> f32 {
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let clamped = x.max(-87.0);
    let k = round_half_away(clamped * std::f32::consts::LOG2_E);
    let r = (clamped - k * LN2_HI) - k * LN2_LO;
    let p = ((((1.987_569_1e-4 * r + 1.398_199_9e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r
        + 1.666_666_5e-1)
        * r
        + 0.5;
    let e = p * r * r + r + 1.0;
    let scale = f32::from_bits(((integer_bits(k) + 127) as u32) << 23);
    if x < -87.0 { 0.0 } else { e * scale }
}

/// Mean and reciprocal standard deviation (with [`LAYER_NORM_EPSILON`]) of a row.
#[inline(always)]
pub fn row_statistics(row: &[f32]) -> (f32, f32) {
    let d = row.len() as f32;
    let mean = lane_sum(row, |v| v) / d;
    let var = lane_sum(row, |v| (v - mean) * (v - mean)) / d;
    (mean, 1.0 / (var + LAYER_NORM_EPSILON).sqrt())
}

/// Layer norm with its affine part, `out = (x - mean) rstd gamma + beta` per row, in one pass:
/// the same values as [`normalize`] followed by the affine map, for passes that keep nothing.
#[inline(always)]
pub fn layer_norm(x: &[f32], gamma: &[f32], beta: &[f32], out: &mut [f32]) {
    let d = gamma.len();
    for (row, o) in x.chunks_exact(d).zip(out.chunks_exact_mut(d)) {
        let (mean, rstd) = row_statistics(row);
        for (((o, &v), &g), &b) in o.iter_mut().zip(row).zip(gamma).zip(beta) {
            *o = (v - mean) * rstd * g + b;
        }
    }
}

/// Layer norm without the affine part: `xh = (x - mean) rstd` per row.
#[inline(always)]
pub fn normalize(x: &[f32], d: usize, xh: &mut [f32], rstd: &mut [f32]) {
    for ((row, o), r) in x.chunks_exact(d).zip(xh.chunks_exact_mut(d)).zip(rstd) {
        let mean;
        (mean, *r) = row_statistics(row);
        for (o, &v) in o.iter_mut().zip(row) {
            *o = (v - mean) * *r;
        }
    }
}

/// `max(x, 0)` in place.
#[inline(always)]
pub fn relu_in_place(x: &mut [f32]) {
    for v in x.iter_mut() {
        *v = if *v > 0.0 { *v } else { 0.0 };
    }
}

/// `grad` where `activation > 0` (a ReLU's output), else 0.
#[inline(always)]
pub fn relu_gradient(grad: &mut [f32], activation: &[f32]) {
    for (g, &a) in grad.iter_mut().zip(activation) {
        *g = if a > 0.0 { *g } else { 0.0 };
    }
}

/// Adds `bias` to every row of `x`.
#[inline(always)]
pub fn add_rows(x: &mut [f32], bias: &[f32]) {
    for row in x.chunks_exact_mut(bias.len()) {
        for (v, b) in row.iter_mut().zip(bias) {
            *v += b;
        }
    }
}

/// `[a | b]` row by row.
#[inline(always)]
pub fn join_columns(a: &[f32], b: &[f32], rows: usize) -> Vec<f32> {
    let (wa, wb) = (a.len() / rows, b.len() / rows);
    let mut out = Vec::with_capacity(a.len() + b.len());
    for r in 0..rows {
        out.extend_from_slice(&a[r * wa..(r + 1) * wa]);
        out.extend_from_slice(&b[r * wb..(r + 1) * wb]);
    }
    out
}

/// Softmax of `group` in place.
#[inline(always)]
pub fn softmax_in_place(group: &mut [f32]) {
    softmax_with(group, f32::exp);
}

/// Softmax of `group` in place with [`fast_exp`]: the inference path's. Training keeps
/// [`softmax_in_place`]'s exact exponential, so a committed model still reproduces bit for bit.
#[inline(always)]
pub fn fast_softmax_in_place(group: &mut [f32]) {
    softmax_with(group, fast_exp);
}

#[inline(always)]
fn softmax_with(group: &mut [f32], exp: impl Fn(f32) -> f32) {
    let max = group
        .iter()
        .fold(f32::NEG_INFINITY, |m, &v| if v > m { v } else { m });
    // The exponentials in a loop of their own, so it vectorises.
    for v in group.iter_mut() {
        *v = exp(*v - max);
    }
    let inv = 1.0 / group.iter().fold(0.0, |s, &x| s + x);
    for v in group.iter_mut() {
        *v *= inv;
    }
}

/// Adds the column sums of row-major `x` (`cols` wide) to `dst`.
#[inline(always)]
pub fn add_column_sums(dst: &mut [f32], x: &[f32], cols: usize) {
    for row in x.chunks_exact(cols) {
        for (d, &v) in dst.iter_mut().zip(row) {
            *d += v;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_sine_is_within_a_millionth() {
        let worst = (-2_000_000..2_000_000)
            .map(|i| i as f32 * 1.3e-3)
            .map(|x| (fast_sin(x) as f64 - (x as f64).sin()).abs())
            .fold(0.0, f64::max);
        assert!(worst < 1e-6, "{worst:e}");
    }

    #[test]
    fn integer_bits_equal_the_conversion_for_every_integer_in_range() {
        for k in -(1 << 22) + 1..1 << 22 {
            assert_eq!(integer_bits(k as f32), k);
        }
    }

    #[test]
    fn rounding_equals_the_standard_library_including_ties() {
        let ties = (-2000..2000).map(|k| k as f32 + 0.5);
        let near = (-3_000_000..3_000_000).map(|i| i as f32 * 3.3e-4);
        let below = [
            0.5f32 - f32::EPSILON / 4.0,
            -0.5 + f32::EPSILON / 4.0,
            -0.0,
            4_194_303.5,
        ];
        for x in ties.chain(near).chain(below) {
            assert_eq!(round_half_away(x).to_bits(), x.round().to_bits(), "{x}");
        }
    }

    #[test]
    fn fast_exponential_is_within_a_millionth_relative() {
        let worst = (0..2_000_000)
            .map(|i| -(i as f32) * 4.3e-5)
            .map(|x| (f64::from(fast_exp(x)) / f64::from(x).exp() - 1.0).abs())
            .fold(0.0, f64::max);
        assert!(worst < 1e-6, "{worst:e}");
        assert_eq!(fast_exp(0.0), 1.0);
        assert_eq!(fast_exp(-1e9), 0.0);
    }

    #[test]
    fn softmax_sums_to_one_and_ignores_masked_entries() {
        for softmax in [softmax_in_place, fast_softmax_in_place] {
            let mut g = [1.0f32, -1e9, 3.0, 0.5];
            softmax(&mut g);
            let total: f32 = g.iter().sum();
            assert!((total - 1.0).abs() < 1e-6 && g[1] == 0.0 && g[2] > g[0] && g[0] > g[3]);
        }
    }

    #[test]
    fn strided_products_match_the_naive_ones() {
        let (m, k, n) = (5, 7, 3);
        let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i as f32 * 0.91).cos()).collect();
        // dst[:, 2..5] of a 5 x 6 buffer += 2 (a^T)^T b, reading `a` through its transpose.
        let at: Vec<f32> = (0..k * m).map(|i| a[(i % m) * k + i / m]).collect();
        let mut dst = vec![1.0f32; m * 6];
        gemm(
            MatMut::columns(&mut dst, m, 6, 2, n),
            MatRef::new(&at, k, m).t(),
            MatRef::new(&b, k, n),
            true,
            2.0,
        );
        for i in 0..m {
            for j in 0..6 {
                let want = if (2..5).contains(&j) {
                    1.0 + 2.0 * (0..k).map(|c| a[i * k + c] * b[c * n + j - 2]).sum::<f32>()
                } else {
                    1.0
                };
                assert!((dst[i * 6 + j] - want).abs() < 1e-5, "({i}, {j})");
            }
        }
    }
}
