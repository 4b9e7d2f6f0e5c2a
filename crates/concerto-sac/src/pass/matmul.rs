//! Matrix products of the passes on the `gemm` crate, called directly.
//!
//! Why not through burn: at SAC's sizes (batch 128, layers of 32–128 units) an update of the
//! default preset is 30 small batched matmuls (47 `gemm` calls, one per network), and what burn
//! did around each one (a fresh output buffer, copies, dispatch, a separate pass for every bias
//! add, ReLU, mask and sum) was about a quarter of an update: elementwise kernels 10 %, copies
//! 10 %, allocator and dispatch 7 % (docs/performance.md's profile). Here the caller owns the
//! output buffer and fuses the elementwise work into one loop over it. The call is the one burn's flex backend makes for the same product
//! (`gemm::gemm`, `read_dst = false`, α = 0, β = 1, no parallelism), so the products are
//! bit-identical to the burn passes they replace.

/// A read-only `rows × cols` matrix in `data`, element `(i, j)` at `i·rs + j·cs`.
#[derive(Clone, Copy)]
pub(crate) struct Mat<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    rs: usize,
    cs: usize,
}

impl<'a> Mat<'a> {
    /// The row-major `rows × cols` matrix at the start of `data`.
    pub(crate) fn rows(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Mat {
            data,
            rows,
            cols,
            rs: cols,
            cs: 1,
        }
    }

    /// Rows `start..start + len` of this matrix.
    pub(crate) fn row_range(self, start: usize, len: usize) -> Self {
        debug_assert!(start + len <= self.rows);
        Mat {
            data: &self.data[start * self.rs..],
            rows: len,
            ..self
        }
    }

    /// The transpose (a view: no copy).
    pub(crate) fn t(self) -> Self {
        Mat {
            rows: self.cols,
            cols: self.rows,
            rs: self.cs,
            cs: self.rs,
            ..self
        }
    }

    /// Whether every element lies inside `data`.
    fn in_bounds(&self) -> bool {
        self.rows == 0
            || self.cols == 0
            || (self.rows - 1) * self.rs + (self.cols - 1) * self.cs < self.data.len()
    }
}

/// Appends `a · b`, row-major `a.rows × b.cols`, to `out`, with no pass over the new elements
/// before `gemm` writes them (zeroing them first was 4 % of an update).
///
/// Panics if the shapes do not chain or a view is too short: the passes compute every shape
/// from the configuration, so a mismatch is a bug, never input.
pub(crate) fn push_product(out: &mut Vec<f32>, a: Mat<'_>, b: Mat<'_>) {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    assert_eq!(b.rows, k, "matmul: inner dimensions {k} and {}", b.rows);
    assert!(a.in_bounds() && b.in_bounds(), "matmul: view out of bounds");
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        out.resize(out.len() + m * n, 0.0);
        return;
    }
    out.reserve(m * n);
    let dst = out.spare_capacity_mut()[..m * n].as_mut_ptr().cast::<f32>();
    // SAFETY: gemm reads `a` at `i·rs + p·cs` for `i < m`, `p < k` and `b` likewise, all inside
    // their slices (checked above). With `read_dst = false` it writes, and never reads, every
    // element `i·n + j` (`i < m`, `j < n`) of `dst`: the `m·n` reserved elements past `out`'s
    // length, which alias neither input (`out` is a unique borrow). So after the call those
    // elements are initialised and the length may cover them.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst,
            1,
            n as isize,
            false,
            a.data.as_ptr(),
            a.cs as isize,
            a.rs as isize,
            b.data.as_ptr(),
            b.cs as isize,
            b.rs as isize,
            0.0f32,
            1.0f32,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
        out.set_len(out.len() + m * n);
    }
}

/// `a · b`, row-major `a.rows × b.cols`.
#[cfg(test)]
fn product(a: Mat<'_>, b: Mat<'_>) -> Vec<f32> {
    let mut out = Vec::new();
    push_product(&mut out, a, b);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(a: &[f32], b: &[f32], m: usize, k: usize, n: usize) -> Vec<f32> {
        let mut out = vec![0.0f32; m * n];
        for i in 0..m {
            for j in 0..n {
                out[i * n + j] = (0..k).map(|p| a[i * k + p] * b[p * n + j]).sum();
            }
        }
        out
    }

    fn close(x: &[f32], y: &[f32]) {
        for (p, q) in x.iter().zip(y) {
            assert!((p - q).abs() <= 1e-4 * (1.0 + q.abs()), "{p} vs {q}");
        }
    }

    #[test]
    fn products_of_views_are_the_products_of_their_matrices() {
        let (m, k, n) = (7, 5, 3);
        let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i as f32 * 0.11).cos()).collect();
        let mut out = vec![f32::NAN];
        push_product(&mut out, Mat::rows(&a, m, k), Mat::rows(&b, k, n));
        assert!(out[0].is_nan(), "what was there stays");
        close(&out[1..], &naive(&a, &b, m, k, n));

        // aᵀ·a through the transposed view equals the product of the copied transpose.
        let at: Vec<f32> = (0..k * m).map(|i| a[(i % m) * k + i / m]).collect();
        let ata = product(Mat::rows(&a, m, k).t(), Mat::rows(&a, m, k));
        close(&ata, &naive(&at, &a, k, m, k));

        // Rows 2..5 of b, transposed.
        let a3: Vec<f32> = a.iter().take(m * 3).copied().collect();
        let part = product(
            Mat::rows(&a3, m, 3),
            Mat::rows(&b, k, n).row_range(2, 3).t().t(),
        );
        close(&part, &naive(&a3, &b[2 * n..5 * n], m, 3, n));
    }

    #[test]
    #[should_panic(expected = "out of bounds")]
    fn a_view_past_its_data_is_refused() {
        let a = vec![0.0f32; 5];
        product(Mat::rows(&a, 2, 3), Mat::rows(&a, 3, 1));
    }
}
