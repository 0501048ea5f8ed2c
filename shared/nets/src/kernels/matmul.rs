//! Matrix products for the kernels: the gemm crate (the library flex itself uses) on one thread,
//! and the split of a batch over rayon's threads, one task per thread.

use std::mem::MaybeUninit;

use rayon::prelude::*;

/// A matrix operand: its values, row stride and column stride.
pub(crate) type Operand<'a> = (&'a [f32], usize, usize);

/// `dst[m, n] (+)= lhs[m, k] * rhs[k, n]` on this thread, `dst` row-major; adds to `dst` when
/// `accumulate`.
pub(crate) fn matmul(
    dst: &mut [f32],
    m: usize,
    n: usize,
    k: usize,
    accumulate: bool,
    lhs: Operand<'_>,
    rhs: Operand<'_>,
) {
    let ((a, a_rs, a_cs), (b, b_rs, b_cs)) = (lhs, rhs);
    assert!(dst.len() >= m * n, "matmul: destination too small");
    let last = |rows: usize, cols: usize, rs: usize, cs: usize| (rows - 1) * rs + (cols - 1) * cs;
    if m == 0 || n == 0 || k == 0 {
        if !accumulate {
            dst[..m * n].fill(0.0);
        }
        return;
    }
    assert!(last(m, k, a_rs, a_cs) < a.len() && last(k, n, b_rs, b_cs) < b.len(), "matmul: operand too small");
    // SAFETY: every index gemm touches, (m-1, n-1) of dst and the last element of each operand
    // under its strides, was checked above to lie inside the slices; dst is borrowed mutably and
    // does not alias the operands.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            a.as_ptr(),
            a_cs as isize,
            a_rs as isize,
            b.as_ptr(),
            b_cs as isize,
            b_rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// Samples per parallel task for `batch` samples of `work_per_sample` each (multiply-adds of a
/// product, or elements of a pass): the batch split evenly over rayon's threads, one task per
/// thread, when the whole is at least `min_work`; else one task. Waking a thread costs tens of
/// microseconds on the development VM, and when processes outnumber cores a stolen half waits for
/// the thief's time slice, so small work stays on the calling thread; the finer splits within
/// the matrix library cost more than they gained.
pub(crate) fn samples_per_task(batch: usize, work_per_sample: usize, min_work: usize) -> usize {
    if batch.saturating_mul(work_per_sample) < min_work {
        batch.max(1)
    } else {
        batch.div_ceil(rayon::current_num_threads()).max(1)
    }
}

/// Elements below which a pass over memory runs as one task.
pub(crate) const PARALLEL_MIN_ELEMENTS: usize = 1 << 16;

/// Multiply-adds below which a product runs as one task (about 150 us at this machine's rate;
/// splitting the teacher's 4M-multiply-add inference layers cost more than it gained).
pub(crate) const PARALLEL_MIN_PRODUCT: usize = 1 << 24;

/// `lhs[rows, k] * rhs[k, n]`, plus `bias[n]` on every row when given, as a new row-major
/// `rows x n` buffer, for a row-major `lhs` given with its `k`, where the rows are `batch`
/// samples of `rows_per_sample` rows, split by samples over the threads.
///
/// Each task writes the bias (or zeros) into its own rows just before its product adds to them,
/// rather than the caller initialising the whole buffer in a pass of its own on one thread.
pub(crate) fn product_by_samples(
    (batch, rows_per_sample): (usize, usize),
    n: usize,
    bias: Option<&[f32]>,
    (lhs, k): (&[f32], usize),
    rhs: Operand<'_>,
) -> Vec<f32> {
    let rows = batch * rows_per_sample;
    assert!(lhs.len() >= rows * k, "product_by_samples: left operand too small");
    if k == 0 {
        // An empty sum: the bias or zeros alone (and no task to initialise the rows).
        return bias.map_or_else(|| vec![0.0; rows * n], |bias| bias.repeat(rows));
    }
    let per_task = samples_per_task(batch, rows_per_sample * n * k, PARALLEL_MIN_PRODUCT) * rows_per_sample;
    let mut dst = Vec::with_capacity(rows * n);
    let tasks = dst.spare_capacity_mut().par_chunks_mut(per_task * n.max(1)).zip(lhs.par_chunks(per_task * k));
    tasks.for_each(|(dst, lhs)| {
        match bias {
            Some(bias) => dst.chunks_exact_mut(n).for_each(|row| _ = row.write_copy_of_slice(bias)),
            None => dst.fill(MaybeUninit::new(0.0)),
        }
        // SAFETY: every element was written just above.
        let dst = unsafe { dst.assume_init_mut() };
        matmul(dst, dst.len() / n, n, k, true, (lhs, k, 1), rhs);
    });
    // SAFETY: the tasks' chunks cover the capacity, and each task initialised its whole chunk.
    unsafe { dst.set_len(rows * n) };
    dst
}

/// `a^T * b` for row-major `a[rows, a_cols]` and `b[rows, b_cols]`, `a_cols x b_cols` row-major,
/// where the rows are `batch` samples of `rows_per_sample` rows: each thread sums over its
/// samples' rows, then the partial sums are added.
pub(crate) fn transposed_product_by_samples(
    (batch, rows_per_sample): (usize, usize),
    (a, a_cols): (&[f32], usize),
    (b, b_cols): (&[f32], usize),
) -> Vec<f32> {
    let per_task = samples_per_task(batch, rows_per_sample * a_cols * b_cols, PARALLEL_MIN_PRODUCT) * rows_per_sample;
    let partials: Vec<Vec<f32>> = a
        .par_chunks(per_task * a_cols)
        .zip(b.par_chunks(per_task * b_cols))
        .map(|(a, b)| {
            let mut partial = vec![0.0f32; a_cols * b_cols];
            matmul(&mut partial, a_cols, b_cols, a.len() / a_cols, false, (a, 1, a_cols), (b, b_cols, 1));
            partial
        })
        .collect();
    let mut sum = vec![0.0f32; a_cols * b_cols];
    for partial in &partials {
        sum.iter_mut().zip(partial).for_each(|(s, p)| *s += p);
    }
    sum
}

/// The column sums of a row-major `a[rows, cols]` whose rows are `batch` samples of
/// `rows_per_sample` rows: each thread sums its samples' rows, then the partial sums are added.
pub(crate) fn column_sums_by_samples((batch, rows_per_sample): (usize, usize), (a, cols): (&[f32], usize)) -> Vec<f32> {
    let per_task = samples_per_task(batch, rows_per_sample * cols, PARALLEL_MIN_ELEMENTS) * rows_per_sample;
    let partials: Vec<Vec<f32>> = a
        .par_chunks(per_task * cols)
        .map(|a| {
            let mut sums = vec![0.0f32; cols];
            for row in a.chunks_exact(cols) {
                sums.iter_mut().zip(row).for_each(|(s, v)| *s += v);
            }
            sums
        })
        .collect();
    let mut sums = vec![0.0f32; cols];
    for partial in &partials {
        sums.iter_mut().zip(partial).for_each(|(s, p)| *s += p);
    }
    sums
}
