//! A batch of rows as one typed value: `rows x cols` f32 values, row-major, with its length
//! checked once when it is built. Batches cross the seams between the planner, the models and
//! the arms as [`Rows`], so a buffer whose length does not match its shape cannot exist, and
//! what is left to check at a seam is whether the columns are the ones a network reads.

use super::ShapeError;

/// `rows x cols` values, row-major. Built only through constructors that check the length,
/// and never resized, so every row access is within the buffer.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Rows {
    rows: usize,
    cols: usize,
    data: Vec<f32>,
}

impl Rows {
    /// `data` as `rows` rows of `cols`; a [`ShapeError`] naming `what` when it does not hold
    /// exactly `rows x cols` values.
    pub fn new(what: &str, data: Vec<f32>, rows: usize, cols: usize) -> Result<Self, ShapeError> {
        ShapeError::check(what, &data, rows, cols)?;
        Ok(Self { rows, cols, data })
    }

    /// `data` as rows of `cols`, as many as it holds; a [`ShapeError`] when its length is not
    /// a multiple of `cols` (or `cols` is 0 and `data` is not empty).
    pub fn of_cols(what: &str, data: Vec<f32>, cols: usize) -> Result<Self, ShapeError> {
        let rows = data.len().checked_div(cols).unwrap_or(0);
        Self::new(what, data, rows, cols)
    }

    /// One row.
    pub fn one(row: Vec<f32>) -> Self {
        Self {
            rows: 1,
            cols: row.len(),
            data: row,
        }
    }

    /// `rows` rows of zeros.
    pub fn zeros(rows: usize, cols: usize) -> Self {
        Self {
            rows,
            cols,
            data: vec![0.0; rows * cols],
        }
    }

    /// `row` repeated `rows` times.
    pub fn repeated(row: &[f32], rows: usize) -> Self {
        Self {
            rows,
            cols: row.len(),
            data: row.repeat(rows),
        }
    }

    /// Rows built one at a time by `f(i)`, each of `cols` values; a [`ShapeError`] naming
    /// `what` when a row has another length.
    pub fn from_fn(
        what: &str,
        rows: usize,
        cols: usize,
        mut f: impl FnMut(usize) -> Vec<f32>,
    ) -> Result<Self, ShapeError> {
        let mut data = Vec::with_capacity(rows * cols);
        for i in 0..rows {
            let row = f(i);
            ShapeError::check(what, &row, 1, cols)?;
            data.extend(row);
        }
        Ok(Self { rows, cols, data })
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Values per row.
    pub fn cols(&self) -> usize {
        self.cols
    }

    /// Whether there are no rows.
    pub fn is_empty(&self) -> bool {
        self.rows == 0
    }

    /// The values, row-major.
    pub fn as_slice(&self) -> &[f32] {
        &self.data
    }

    /// The values, row-major, for changes in place (the shape stays).
    pub fn as_mut_slice(&mut self) -> &mut [f32] {
        &mut self.data
    }

    /// The values, row-major.
    pub fn into_vec(self) -> Vec<f32> {
        self.data
    }

    /// Row `i`, or None past the last row.
    pub fn row(&self, i: usize) -> Option<&[f32]> {
        (i < self.rows).then(|| &self.data[i * self.cols..(i + 1) * self.cols])
    }

    /// The rows in order.
    pub fn iter(&self) -> impl ExactSizeIterator<Item = &[f32]> + '_ {
        (0..self.rows).map(|i| &self.data[i * self.cols..(i + 1) * self.cols])
    }

    /// The rows in order, for changes in place.
    pub fn iter_mut(&mut self) -> impl Iterator<Item = &mut [f32]> + '_ {
        // chunks_exact_mut needs a non-zero size; rows of no values have nothing to change.
        self.data.chunks_exact_mut(self.cols.max(1))
    }

    /// A [`ShapeError`] naming `what` unless the rows have `cols` values each.
    pub fn expect_cols(&self, what: &str, cols: usize) -> Result<(), ShapeError> {
        if self.cols == cols {
            Ok(())
        } else {
            Err(self.error(what, self.rows, cols))
        }
    }

    /// A [`ShapeError`] naming `what` unless there are `rows` rows of `cols` values.
    pub fn expect_shape(&self, what: &str, rows: usize, cols: usize) -> Result<(), ShapeError> {
        if (self.rows, self.cols) == (rows, cols) {
            Ok(())
        } else {
            Err(self.error(what, rows, cols))
        }
    }

    fn error(&self, what: &str, rows: usize, cols: usize) -> ShapeError {
        ShapeError {
            what: format!("{what} ({} rows x {} columns given)", self.rows, self.cols),
            got: self.data.len(),
            rows,
            cols,
        }
    }

    /// Rows `idx`, in that order; a [`ShapeError`] when an index is past the last row.
    pub fn gather(&self, idx: &[usize]) -> Result<Self, ShapeError> {
        let mut data = Vec::with_capacity(idx.len() * self.cols);
        for &i in idx {
            let row = self
                .row(i)
                .ok_or_else(|| self.error("rows to gather", i + 1, self.cols))?;
            data.extend_from_slice(row);
        }
        Ok(Self {
            rows: idx.len(),
            cols: self.cols,
            data,
        })
    }

    /// Writes row `j` of `src` into row `idx[j]`; a [`ShapeError`] when `src` does not have
    /// one row per index of this batch's size, or an index is past the last row.
    pub fn scatter(&mut self, idx: &[usize], src: &Rows) -> Result<(), ShapeError> {
        src.expect_shape("rows to scatter", idx.len(), self.cols)?;
        for (&i, row) in idx.iter().zip(src.iter()) {
            if i >= self.rows {
                return Err(self.error("rows to scatter into", i + 1, self.cols));
            }
            self.data[i * self.cols..(i + 1) * self.cols].copy_from_slice(row);
        }
        Ok(())
    }

    /// Row-wise concatenation `[x_i, y_i]`; a [`ShapeError`] when the row counts differ.
    pub fn beside(x: &Rows, y: &Rows) -> Result<Self, ShapeError> {
        y.expect_shape("rows to concatenate (right)", x.rows, y.cols)?;
        Ok(Self {
            rows: x.rows,
            cols: x.cols + y.cols,
            data: x
                .iter()
                .zip(y.iter())
                .flat_map(|(a, b)| a.iter().chain(b))
                .copied()
                .collect(),
        })
    }

    /// Each row of `x` repeated `k` times beside its own `k` rows of `y`: row `r` is
    /// `[x_{r / k}, y_r]`, the input of a critic over `k` candidates per row. A
    /// [`ShapeError`] unless `y` has `k` rows per row of `x`.
    pub fn each_beside(x: &Rows, y: &Rows, k: usize) -> Result<Self, ShapeError> {
        y.expect_shape("candidates beside their rows", x.rows * k, y.cols)?;
        Ok(Self {
            rows: y.rows,
            cols: x.cols + y.cols,
            data: y
                .iter()
                .enumerate()
                .flat_map(|(r, b)| {
                    x.data[(r / k) * x.cols..(r / k + 1) * x.cols]
                        .iter()
                        .chain(b)
                })
                .copied()
                .collect(),
        })
    }

    /// The mean of each consecutive group of `k` rows of one column (n k x 1 -> n values); a
    /// [`ShapeError`] unless there is one column and a whole number of groups.
    pub fn group_means(&self, what: &str, k: usize) -> Result<Vec<f32>, ShapeError> {
        let k = k.max(1);
        self.expect_shape(what, self.rows / k * k, 1)?;
        Ok(self
            .data
            .chunks(k)
            .map(|c| c.iter().sum::<f32>() / k as f32)
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_batch_is_built_only_at_its_length() {
        assert!(Rows::new("x", vec![0.0; 5], 2, 3).is_err());
        assert!(Rows::of_cols("x", vec![0.0; 5], 2).is_err());
        assert!(Rows::of_cols("x", vec![0.0; 1], 0).is_err());
        let r = Rows::of_cols("x", (0..6).map(|v| v as f32).collect(), 3).expect("rows");
        assert_eq!((r.rows(), r.cols()), (2, 3));
        assert_eq!(r.row(1), Some(&[3.0, 4.0, 5.0][..]));
        assert_eq!(r.row(2), None);
        assert!(Rows::from_fn("f", 2, 2, |i| vec![i as f32; 2 + i]).is_err());
        let empty = Rows::zeros(3, 0);
        assert_eq!(empty.iter().count(), 3);
    }

    #[test]
    fn row_operations_refuse_what_does_not_fit() {
        let x = Rows::new("x", vec![1.0, 2.0], 2, 1).expect("x");
        let y = Rows::new("y", vec![5.0, 6.0], 2, 1).expect("y");
        assert_eq!(
            Rows::each_beside(&x, &y, 1).expect("ok").into_vec(),
            vec![1.0, 5.0, 2.0, 6.0]
        );
        let four = Rows::new("a", vec![5.0, 6.0, 7.0, 8.0], 4, 1).expect("a");
        assert_eq!(
            Rows::each_beside(&x, &four, 2).expect("ok").into_vec(),
            vec![1.0, 5.0, 1.0, 6.0, 2.0, 7.0, 2.0, 8.0]
        );
        assert!(Rows::each_beside(&x, &four, 1).is_err());
        assert!(Rows::beside(&x, &four).is_err());
        assert_eq!(
            Rows::beside(&x, &y).expect("ok").into_vec(),
            vec![1.0, 5.0, 2.0, 6.0]
        );
        assert!(x.gather(&[0, 2]).is_err());
        assert_eq!(four.gather(&[3, 0]).expect("ok").into_vec(), vec![8.0, 5.0]);
        let mut z = Rows::zeros(4, 1);
        z.scatter(&[2, 0], &y).expect("scatter");
        assert_eq!(z.as_slice(), &[6.0, 0.0, 5.0, 0.0]);
        assert!(z.scatter(&[5, 0], &y).is_err());
        assert!(z.scatter(&[0], &y).is_err());
        assert_eq!(four.group_means("q", 2).expect("means"), vec![5.5, 7.5]);
        assert!(four.group_means("q", 3).is_err());
    }
}
