//! Numerically stable linear least squares, accumulated row by row.
//!
//! Both spatial models solve `min ‖A·x − B‖` with a few right-hand sides (the three
//! angles). Forming `AᵀA` (the normal equations of the paper's eq 13) squares the
//! condition number of the design, so it is never done here. Instead the augmented
//! matrix `[A | B]` is reduced to an upper-triangular factor `R_aug` with Householder
//! reflections, a block of rows at a time ("sequential QR"): the factor of the rows
//! seen so far is stacked on the next block and reduced again. Memory is the
//! `(n + r)²` factor plus one block, and the cost is linear in the number of rows
//! (`≈ 2·(n + r)²` flops per row).
//!
//! Because the right-hand sides ride along as extra columns, the factor holds
//! everything the solution needs: with `R_aug = [[R, Qᵀb], [0, ·]]`, the solution is
//! `R⁻¹·(Qᵀb)`. Only the `n` columns of `A` are pivots: the `·` block (the residual's
//! part, which nothing here reads) is never formed, and stays zero. The leading `p × p` block of `R` with the first `p` rows of `Qᵀb` is
//! also the exact least-squares factor of the first `p` columns alone, so a model
//! with fewer basis functions (ordered first) is solved without another data pass.
//!
//! Exact zeros are preserved (a reflection only mixes rows that share a non-zero),
//! and a column whose block part is zero needs no reflection; banded systems fed in
//! band order therefore stay cheap.

/// The triangular factor of an augmented least-squares system `[A | B]`.
#[derive(Debug, Clone)]
pub(crate) struct StreamingQr {
    unknowns: usize,
    columns: usize,
    /// `columns × columns`, row-major: `[[R, Qᵀb], [0, 0]]`, `R` upper-triangular.
    factor: Vec<f64>,
    /// Pending rows, column-major with stride `block_capacity`; every row from `block_rows`
    /// on is zero (a flush or a clear zeroes the block in one fill), which sparse rows rely on.
    block: Vec<f64>,
    block_capacity: usize,
    block_rows: usize,
    /// Per column, whether the pending block may hold a non-zero there: a column that holds
    /// none, against a zero entry of the factor's row, is left out of a reflection, which
    /// would add exact zeros to it (banded systems touch a few columns of many).
    touched: Vec<bool>,
    rows_seen: usize,
}

impl StreamingQr {
    /// An empty system with `unknowns` columns in `A` and `right_hand_sides` in `B`,
    /// absorbing rows `block_capacity` at a time.
    pub(crate) fn new(unknowns: usize, right_hand_sides: usize, block_capacity: usize) -> Self {
        let columns = unknowns + right_hand_sides;
        let block_capacity = block_capacity.max(1);
        Self {
            unknowns,
            columns,
            factor: vec![0.0; columns * columns],
            block: vec![0.0; columns * block_capacity],
            block_capacity,
            block_rows: 0,
            touched: vec![false; columns],
            rows_seen: 0,
        }
    }

    /// Forget every row, keeping the allocation.
    pub(crate) fn clear(&mut self) {
        self.factor.fill(0.0);
        self.block.fill(0.0);
        self.touched.fill(false);
        self.block_rows = 0;
        self.rows_seen = 0;
    }

    /// Number of rows pushed since creation or the last [`Self::clear`].
    pub(crate) fn rows_seen(&self) -> usize {
        self.rows_seen
    }

    /// Append one row `[a_1 … a_n, b_1 … b_r]` (length `unknowns + right_hand_sides`).
    pub(crate) fn push_row(&mut self, row: &[f64]) {
        debug_assert_eq!(row.len(), self.columns);
        let stride = self.block_capacity;
        for (column, &value) in row.iter().enumerate() {
            self.block[column * stride + self.block_rows] = value;
        }
        self.touched.fill(true);
        self.block_rows += 1;
        self.rows_seen += 1;
        if self.block_rows == self.block_capacity {
            self.flush();
        }
    }

    /// Append a row given sparsely as `(column, value)` pairs (other entries are 0).
    pub(crate) fn push_sparse_row(&mut self, entries: &[(usize, f64)]) {
        let stride = self.block_capacity;
        // The block's pending rows are zero (see `block`), so only the entries are written.
        for &(column, value) in entries {
            self.block[column * stride + self.block_rows] += value;
            self.touched[column] = true;
        }
        self.block_rows += 1;
        self.rows_seen += 1;
        if self.block_rows == self.block_capacity {
            self.flush();
        }
    }

    /// Reduce the pending rows into the factor (Householder on `[R; block]`).
    pub(crate) fn flush(&mut self) {
        let rows = self.block_rows;
        if rows == 0 {
            return;
        }
        let columns = self.columns;
        let stride = self.block_capacity;
        // Only the unknowns' columns are pivots: the rows of `R_aug` below `unknowns` hold
        // the residual's part of `Qᵀb`, which no solution or rank reads, and a reflection
        // of pivot k changes rows k and below only.
        for k in 0..self.unknowns {
            if !self.touched[k] {
                continue;
            }
            let (head, tail) = self.block.split_at_mut((k + 1) * stride);
            let pivot_column = &mut head[k * stride..k * stride + rows];
            let sigma = sum_of_squares(pivot_column);
            if sigma == 0.0 {
                continue;
            }
            let alpha = self.factor[k * columns + k];
            let norm = alpha.hypot(sigma.sqrt());
            let beta = if alpha >= 0.0 { -norm } else { norm };
            // H = I − τ·v·vᵀ with v = [1; x / (α − β)], τ = (β − α)/β: maps the
            // stacked column [α; x] to [β; 0].
            let tau = (beta - alpha) / beta;
            let scale = 1.0 / (alpha - beta);
            pivot_column.iter_mut().for_each(|x| *x *= scale);
            self.factor[k * columns + k] = beta;
            for j in (k + 1)..columns {
                // Both zero: `w` below would be exactly zero.
                if !self.touched[j] && self.factor[k * columns + j] == 0.0 {
                    continue;
                }
                self.touched[j] = true;
                let other = &mut tail[(j - k - 1) * stride..(j - k - 1) * stride + rows];
                let factor_entry = &mut self.factor[k * columns + j];
                let w = *factor_entry + dot(pivot_column, other);
                if w == 0.0 {
                    continue;
                }
                let tw = tau * w;
                *factor_entry -= tw;
                other
                    .iter_mut()
                    .zip(pivot_column.iter())
                    .for_each(|(o, v)| *o -= tw * v);
            }
        }
        for (column, touched) in self.touched.iter_mut().enumerate() {
            if std::mem::take(touched) {
                self.block[column * stride..column * stride + rows].fill(0.0);
            }
        }
        self.block_rows = 0;
    }

    /// Row `i` of the factor (call [`Self::flush`] first).
    pub(crate) fn factor_row(&self, i: usize) -> &[f64] {
        &self.factor[i * self.columns..(i + 1) * self.columns]
    }

    /// How many leading columns of `A` are numerically independent: the largest `p`
    /// with every `|R_ii|, i < p`, above `relative_tolerance · max |R_ii|`.
    pub(crate) fn leading_rank(&self, relative_tolerance: f64) -> usize {
        debug_assert_eq!(self.block_rows, 0, "flush before asking for the rank");
        let diagonal = |i: usize| self.factor[i * self.columns + i].abs();
        let largest = (0..self.unknowns).map(diagonal).fold(0.0, f64::max);
        if largest == 0.0 || !largest.is_finite() {
            return 0;
        }
        (0..self.unknowns)
            .position(|i| diagonal(i) <= relative_tolerance * largest)
            .unwrap_or(self.unknowns)
    }

    /// Solve for the first `p` unknowns using only the first `p` columns of `A`
    /// (back substitution on the leading block). Returns `p` rows of
    /// `right_hand_sides` values each, row-major. The caller ensures `p` does not
    /// exceed [`Self::leading_rank`].
    pub(crate) fn solve_leading(&self, p: usize) -> Vec<f64> {
        debug_assert_eq!(self.block_rows, 0, "flush before solving");
        let rhs = self.columns - self.unknowns;
        let mut solution = vec![0.0; p * rhs];
        for i in (0..p).rev() {
            let row = self.factor_row(i);
            for c in 0..rhs {
                let mut value = row[self.unknowns + c];
                for j in (i + 1)..p {
                    value -= row[j] * solution[j * rhs + c];
                }
                solution[i * rhs + c] = value / row[i];
            }
        }
        solution
    }
}

/// `Σ xᵢ²` (see [`dot`]).
fn sum_of_squares(x: &[f64]) -> f64 {
    dot(x, x)
}

/// `Σ aᵢ·bᵢ` with four independent accumulators so the loop vectorises.
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut lanes = [0.0f64; 4];
    let chunks_a = a.chunks_exact(4);
    let chunks_b = b.chunks_exact(4);
    let rest: f64 = chunks_a
        .remainder()
        .iter()
        .zip(chunks_b.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (ca, cb) in chunks_a.zip(chunks_b) {
        for lane in 0..4 {
            lanes[lane] += ca[lane] * cb[lane];
        }
    }
    (lanes[0] + lanes[1]) + (lanes[2] + lanes[3]) + rest
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector};

    fn pseudo_random(seed: &mut u64) -> f64 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*seed >> 11) as f64) / ((1u64 << 53) as f64) - 0.5
    }

    #[test]
    fn matches_nalgebra_svd_least_squares() {
        let (rows, unknowns) = (257, 6);
        let mut seed = 7;
        let a = DMatrix::from_fn(rows, unknowns, |_, _| pseudo_random(&mut seed));
        let b = DMatrix::from_fn(rows, 2, |_, _| pseudo_random(&mut seed));
        let mut qr = StreamingQr::new(unknowns, 2, 16);
        for i in 0..rows {
            let row: Vec<f64> = (0..unknowns)
                .map(|j| a[(i, j)])
                .chain((0..2).map(|c| b[(i, c)]))
                .collect();
            qr.push_row(&row);
        }
        qr.flush();
        assert_eq!(qr.leading_rank(1e-12), unknowns);
        let ours = qr.solve_leading(unknowns);
        let reference = a.clone().svd(true, true).solve(&b, 1e-14).unwrap();
        for i in 0..unknowns {
            for c in 0..2 {
                assert!((ours[i * 2 + c] - reference[(i, c)]).abs() < 1e-12);
            }
        }
        // A leading sub-problem equals the fit with those columns only.
        let sub = a.columns(0, 3).into_owned();
        let reference_sub = sub
            .svd(true, true)
            .solve(&DVector::from_column_slice(b.column(1).as_slice()), 1e-14)
            .unwrap();
        let ours_sub = qr.solve_leading(3);
        for i in 0..3 {
            assert!((ours_sub[i * 2 + 1] - reference_sub[i]).abs() < 1e-12);
        }
    }

    #[test]
    fn sparse_and_dense_rows_mix_in_any_order_across_flushes() {
        let rows: Vec<[f64; 4]> = (0..23)
            .map(|i| {
                let x = f64::from(i);
                [1.0, x, if i % 3 == 0 { 0.0 } else { x * x }, 2.0 * x + 1.0]
            })
            .collect();
        let mut dense = StreamingQr::new(3, 1, 5);
        let mut mixed = StreamingQr::new(3, 1, 5);
        for (i, row) in rows.iter().enumerate() {
            dense.push_row(row);
            if i % 2 == 0 {
                mixed.push_row(row);
            } else {
                let entries: Vec<(usize, f64)> = row
                    .iter()
                    .enumerate()
                    .filter(|(_, v)| **v != 0.0)
                    .map(|(c, &v)| (c, v))
                    .collect();
                mixed.push_sparse_row(&entries);
            }
        }
        dense.flush();
        mixed.flush();
        assert_eq!(dense.solve_leading(3), mixed.solve_leading(3));
    }

    #[test]
    fn rank_of_a_repeated_column_is_detected() {
        let mut qr = StreamingQr::new(3, 1, 4);
        for i in 0..10 {
            let x = f64::from(i);
            qr.push_row(&[1.0, x, 2.0 * x, x * x]);
        }
        qr.flush();
        assert_eq!(qr.leading_rank(1e-10), 2);
        let solution = qr.solve_leading(2);
        // Best fit of x² by a + b·x over 0..9: b = 9, a = −12.
        assert!((solution[1] - 9.0).abs() < 1e-10);
        assert!((solution[0] + 12.0).abs() < 1e-10);
    }
}
