//! Kernels used by the ensemble: strided gemm, a vectorisable tanh, and column
//! sums. They run on the calling thread (parallelism is one task per ensemble
//! member), except a matmul asked to use every core. Each output element is
//! computed in a fixed order, so results do not depend on scheduling.

/// How many threads a matmul may use.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Threads {
    One,
    /// rayon's pool, for a large enough product.
    All,
}

/// A strided view of a slice as a matrix operand: element `(i, j)` is
/// `data[i * rs + j * cs]`. It borrows the slice, and [`matmul`] checks that
/// every element its shape reaches lies inside it, so the view cannot outlive
/// its data or read past it.
#[derive(Clone, Copy)]
pub(crate) struct Mat<'a> {
    data: &'a [f32],
    rs: usize,
    cs: usize,
}

impl<'a> Mat<'a> {
    /// A row-major view of `data` with row stride `rs`, starting at column `col`.
    pub fn rows(data: &'a [f32], col: usize, rs: usize) -> Mat<'a> {
        Mat { data: &data[col..], rs, cs: 1 }
    }
    /// The transpose of a row-major view (reads columns as rows, no copy).
    pub fn t(self) -> Mat<'a> {
        Mat { data: self.data, rs: self.cs, cs: self.rs }
    }
    /// Panics unless an `r x c` matrix through this view stays inside its slice.
    fn check(&self, r: usize, c: usize, what: &str) {
        if r > 0 && c > 0 {
            let last = (r - 1).checked_mul(self.rs).zip((c - 1).checked_mul(self.cs)).and_then(|(a, b)| a.checked_add(b));
            assert!(last.is_some_and(|l| l < self.data.len()), "matmul {what}: a {r} x {c} view reaches past its slice");
        }
    }
}

/// `dst[m x n] = lhs[m x k] * rhs[k x n]`, `dst` row-major with row stride `dst_rs`
/// starting at `dst_col` of `dst`. Panics when an operand's shape reaches past its
/// slice (so the unsafe gemm call below only reads and writes inside them).
#[allow(clippy::too_many_arguments)]
pub(crate) fn matmul(
    dst: &mut [f32],
    dst_col: usize,
    dst_rs: usize,
    m: usize,
    n: usize,
    k: usize,
    lhs: Mat<'_>,
    rhs: Mat<'_>,
    threads: Threads,
) {
    assert!(m == 0 || n == 0 || dst.len() >= dst_col + (m - 1) * dst_rs + n, "matmul destination too small");
    assert!(n <= dst_rs || m <= 1, "matmul destination rows overlap");
    lhs.check(m, k, "lhs");
    rhs.check(k, n, "rhs");
    // gemm's thread pool only pays off above a few hundred kFLOP.
    let parallelism = if threads == Threads::All && m * n * k >= 1 << 18 && !super::calling_thread_only() {
        gemm::Parallelism::Rayon(rayon::current_num_threads())
    } else {
        gemm::Parallelism::None
    };
    // SAFETY: every element gemm reads is inside `lhs.data` or `rhs.data` and every
    // element it writes inside `dst` (checked above); `dst` is borrowed mutably, so it
    // cannot alias the operands, which are shared borrows.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst[dst_col..].as_mut_ptr(),
            1,
            dst_rs as isize,
            false,
            lhs.data.as_ptr(),
            lhs.cs as isize,
            lhs.rs as isize,
            rhs.data.as_ptr(),
            rhs.cs as isize,
            rhs.rs as isize,
            0.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}

/// tanh with a rational approximation that LLVM vectorises (no branches, no libm).
/// Max abs error vs f64 `tanh` is under 1e-6 (tested). The coefficients are the
/// usual minimax fit on [-7.9, 7.9], beyond which f32 tanh is +-1.
#[inline(always)]
fn tanh_approx(x: f32) -> f32 {
    const CLAMP: f32 = 7.905_311;
    let x = x.clamp(-CLAMP, CLAMP);
    let x2 = x * x;
    let mut p = -2.760_768_5e-16_f32;
    p = p.mul_add(x2, 2.000_188e-13);
    p = p.mul_add(x2, -8.604_672e-11);
    p = p.mul_add(x2, 5.122_297e-8);
    p = p.mul_add(x2, 1.485_722_4e-5);
    p = p.mul_add(x2, 6.372_619e-4);
    p = p.mul_add(x2, 4.893_524_6e-3);
    let mut q = 1.198_258_4e-6_f32;
    q = q.mul_add(x2, 1.185_347_1e-4);
    q = q.mul_add(x2, 2.268_434_6e-3);
    q = q.mul_add(x2, 4.893_525e-3);
    x * p / q
}

/// Generates plain, AVX2+FMA and AVX-512 copies of a slice kernel and picks
/// one at run time, so a portable binary still uses the wide units where they exist.
macro_rules! dispatch {
    ($(#[$m:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),*) $(-> $ret:ty)? $body:block) => {
        $(#[$m])* $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            fn generic($($arg: $ty),*) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx2,fma")]
                unsafe fn avx512($($arg: $ty),*) $(-> $ret)? { generic($($arg),*) }
                #[target_feature(enable = "avx2,fma")]
                unsafe fn avx2($($arg: $ty),*) $(-> $ret)? { generic($($arg),*) }
                if std::arch::is_x86_feature_detected!("avx512f") {
                    // SAFETY: the CPU supports the features this copy was compiled for.
                    return unsafe { avx512($($arg),*) };
                }
                if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                    // SAFETY: as above.
                    return unsafe { avx2($($arg),*) };
                }
            }
            generic($($arg),*)
        }
    };
}

dispatch! {
    /// `z = tanh(z + bias)` on one row.
    fn bias_tanh_row(z: &mut [f32], bias: &[f32]) {
        for (z, b) in z.iter_mut().zip(bias) {
            *z = tanh_approx(*z + b);
        }
    }
}

dispatch! {
    /// In-place tanh of a slice.
    pub fn tanh_inplace(z: &mut [f32]) {
        for z in z.iter_mut() {
            *z = tanh_approx(*z);
        }
    }
}

dispatch! {
    /// `dist[j] += (a - col[j])^2`: one feature's term of the squared distances from
    /// a point to every row, with the columns of the rows stored contiguously so the
    /// loop runs across rows in vector lanes.
    pub(crate) fn add_squared_differences(dist: &mut [f32], a: f32, col: &[f32]) {
        for (d, &c) in dist.iter_mut().zip(col) {
            let diff = a - c;
            *d += diff * diff;
        }
    }
}

/// `cos(2 pi t)` to within 4e-15: `t` reduced to `h` in `[0, 1/2]` (whole turns
/// dropped, and the sign), then to `[0, 1/4]` by `cos(2 pi (1/2 - h)) = -cos(2 pi h)`,
/// where the Taylor series to `x^18` is that close. Branch-free, so it runs in
/// vector lanes; `mul_add` keeps it the same on CPUs with and without FMA.
#[inline(always)]
fn cos_turns(t: f64) -> f64 {
    let h = (t - (t + 0.5).floor()).abs();
    let flip = h > 0.25;
    let x = std::f64::consts::TAU * if flip { 0.5 - h } else { h };
    let x2 = x * x;
    // (-1)^k / (2k)! for k = 9 down to 1.
    const C: [f64; 9] = [
        -1.0 / 6_402_373_705_728_000.0,
        1.0 / 20_922_789_888_000.0,
        -1.0 / 87_178_291_200.0,
        1.0 / 479_001_600.0,
        -1.0 / 3_628_800.0,
        1.0 / 40_320.0,
        -1.0 / 720.0,
        1.0 / 24.0,
        -0.5,
    ];
    let mut p = C[0];
    for &c in &C[1..] {
        p = p.mul_add(x2, c);
    }
    let c = p.mul_add(x2, 1.0);
    if flip {
        -c
    } else {
        c
    }
}

dispatch! {
    /// The sum of `cos(2 pi d * inv_l)` over the `d` in `diffs` with `|d| >= min`,
    /// and how many there are: the lattice score of spacing `1 / inv_l`. Eight
    /// partial sums, added in a fixed order, so every copy gives the same result.
    pub(crate) fn cos_turns_sum(diffs: &[f32], inv_l: f64, min: f64) -> (f64, usize) {
        const LANES: usize = 8;
        let (mut sums, mut counts) = ([0.0f64; LANES], [0.0f64; LANES]);
        let mut add = |lane: usize, d: f32| {
            let d = d as f64;
            let keep = d.abs() >= min;
            let c = cos_turns(d * inv_l);
            sums[lane] += if keep { c } else { 0.0 };
            counts[lane] += if keep { 1.0 } else { 0.0 };
        };
        let chunks = diffs.chunks_exact(LANES);
        let tail = chunks.remainder();
        for chunk in chunks {
            for (lane, &d) in chunk.iter().enumerate() {
                add(lane, d);
            }
        }
        for (lane, &d) in tail.iter().enumerate() {
            add(lane, d);
        }
        (sums.iter().sum(), counts.iter().sum::<f64>() as usize)
    }
}

/// `z[i, j] = tanh(z[i, j] + bias[j])` for a row-major `[rows x bias.len()]` matrix.
pub(crate) fn bias_tanh(z: &mut [f32], bias: &[f32]) {
    for row in z.chunks_exact_mut(bias.len()) {
        bias_tanh_row(row, bias);
    }
}

/// `z[i, col + j] += bias[j]` for rows of stride `rs`.
pub(crate) fn add_bias(z: &mut [f32], col: usize, rs: usize, bias: &[f32]) {
    for row in z.chunks_mut(rs) {
        for (z, b) in row[col..col + bias.len()].iter_mut().zip(bias) {
            *z += b;
        }
    }
}

dispatch! {
    /// One row of `tanh_grad_sums`.
    fn tanh_grad_sum_row(g: &mut [f32], h: &[f32], acc: &mut [f32]) {
        for ((g, h), a) in g.iter_mut().zip(h).zip(acc.iter_mut()) {
            *g *= 1.0 - h * h;
            *a += *g;
        }
    }
}

/// For `[rows, width]` buffers with `width = sums.len()`: `g *= 1 - h^2` (the
/// tanh derivative from the saved output `h`), and `sums[j] = sum_i g[i, j]`
/// (the bias gradient), in one pass over memory.
pub(crate) fn tanh_grad_sums(g: &mut [f32], h: &[f32], sums: &mut [f32]) {
    sums.fill(0.0);
    let width = sums.len();
    for (g, h) in g.chunks_exact_mut(width).zip(h.chunks_exact(width)) {
        tanh_grad_sum_row(g, h, sums);
    }
}

/// `out[j] = sum_i m[i, col + j]` over `rows` rows of stride `rs`, `j < out.len()`.
/// Each column is summed in row order.
pub(crate) fn col_sums(m: &[f32], rows: usize, col: usize, rs: usize, out: &mut [f32]) {
    out.fill(0.0);
    for i in 0..rows {
        add_row(out, &m[i * rs + col..i * rs + col + out.len()]);
    }
}

dispatch! {
    /// `acc += row`.
    pub(crate) fn add_row(acc: &mut [f32], row: &[f32]) {
        for (a, v) in acc.iter_mut().zip(row) {
            *a += v;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tanh_matches_libm() {
        let mut worst = 0.0f64;
        let xs: Vec<f32> = (-200_000..=200_000).map(|i| i as f32 * 1e-4).chain([f32::MAX, f32::MIN, 50.0, -50.0]).collect();
        let mut ys = xs.clone();
        tanh_inplace(&mut ys);
        for (x, y) in xs.iter().zip(&ys) {
            worst = worst.max((*y as f64 - (*x as f64).tanh()).abs());
        }
        assert!(worst < 1e-6, "max abs error {worst}");
    }

    #[test]
    fn cos_turns_sum_matches_libm_masks_and_counts_the_tail() {
        // Differences across many turns of several spacings, both signs, and a
        // length that leaves a tail of 5 after the 8-lane chunks.
        let diffs: Vec<f32> = (0..100_005).map(|i| ((i as f32) * 0.7371).sin() * 40.0 + (i % 13) as f32 * 0.01).collect();
        for (l, steps) in [(0.37, 0.5), (1.0, 0.5), (2.5, 1.5), (13.0, 0.5), (1e-3, 0.5)] {
            let (mut sum, mut n) = (0.0f64, 0usize);
            for &d in &diffs {
                let d = d as f64;
                if d.abs() >= steps * l {
                    sum += (std::f64::consts::TAU * d / l).cos();
                    n += 1;
                }
            }
            let (fast, count) = cos_turns_sum(&diffs, 1.0 / l, steps * l);
            assert_eq!(count, n, "spacing {l}");
            assert!((fast - sum).abs() <= 1e-9 * n as f64, "spacing {l}: {fast} against {sum}");
        }
        let mut worst = 0.0f64;
        for i in -400_000..=400_000 {
            let t = i as f64 * 1.37e-5;
            worst = worst.max((cos_turns(t) - (std::f64::consts::TAU * t).cos()).abs());
        }
        assert!(worst < 1e-13, "max abs error {worst}");
        assert_eq!(cos_turns_sum(&[], 1.0, 0.5), (0.0, 0));
    }

    #[test]
    fn tanh_grad_sums_scales_and_sums() {
        let mut g = vec![1.0f32, 2.0, 3.0, 4.0];
        let h = vec![0.0f32, 0.5, -0.5, 1.0];
        let mut sums = vec![7.0f32; 2];
        tanh_grad_sums(&mut g, &h, &mut sums);
        assert_eq!(g, vec![1.0, 1.5, 2.25, 0.0]);
        assert_eq!(sums, vec![3.25, 1.5]);
    }

    #[test]
    fn col_sums_sum_strided_columns() {
        // 3 rows of stride 5; sum columns 1..4.
        let m: Vec<f32> = (0..15).map(|v| v as f32).collect();
        let mut out = vec![9.0; 3];
        col_sums(&m, 3, 1, 5, &mut out);
        assert_eq!(out, vec![1.0 + 6.0 + 11.0, 2.0 + 7.0 + 12.0, 3.0 + 8.0 + 13.0]);
    }

    #[test]
    fn matmul_reads_transposed_views() {
        // a = [[1,2],[3,4]] row-major; a^T * a = [[10,14],[14,20]].
        let a = [1.0f32, 2.0, 3.0, 4.0];
        let mut dst = vec![0.0f32; 4];
        let v = Mat::rows(&a, 0, 2);
        matmul(&mut dst, 0, 2, 2, 2, 2, v.t(), v, Threads::One);
        assert_eq!(dst, vec![10.0, 14.0, 14.0, 20.0]);
    }

    #[test]
    #[should_panic(expected = "reaches past its slice")]
    fn matmul_refuses_a_view_that_reaches_past_its_slice() {
        // Three elements cannot hold a 2 x 2 operand: the fourth read would be out of bounds.
        let short = [1.0f32, 2.0, 3.0];
        let full = [1.0f32; 4];
        let mut dst = vec![0.0f32; 4];
        matmul(&mut dst, 0, 2, 2, 2, 2, Mat::rows(&short, 0, 2), Mat::rows(&full, 0, 2), Threads::One);
    }
}
