//! Column slices of a row-major matrix, copied row by row, and the reverse (the slice written
//! into the same columns of a zero matrix): the split of ∇ₛΦ into ∇ₓΦ and ∂ₜΦ at every RK4
//! stage, and its backward pass.

/// Columns `start .. start + len` of the row-major `[rows, cols]` matrix `x`, times `scale`:
/// `[rows, len]`.
///
/// # Panics
/// If `x.len()` is not a multiple of `cols` or the columns pass `cols`.
pub fn copy_columns(x: &[f32], cols: usize, start: usize, len: usize, scale: f32) -> Vec<f32> {
    assert!(
        start + len <= cols,
        "columns {start}..{} of {cols}",
        start + len
    );
    if cols == 0 {
        return Vec::new();
    }
    assert!(
        x.len().is_multiple_of(cols),
        "{} values are not rows of {cols}",
        x.len()
    );
    let mut out = Vec::with_capacity(x.len() / cols * len);
    for row in x.chunks_exact(cols) {
        out.extend_from_slice(&row[start..start + len]);
    }
    if scale != 1.0 {
        out.iter_mut().for_each(|v| *v *= scale);
    }
    out
}

/// The reverse of [`copy_columns`]: a `[rows, cols]` matrix of zeros with `scale` times
/// `slice` `[rows, len]` in columns `start .. start + len`.
///
/// # Panics
/// If `slice` is not `[rows, len]` for some `len` with `start + len <= cols`.
pub fn spread_columns(
    slice: &[f32],
    rows: usize,
    cols: usize,
    start: usize,
    scale: f32,
) -> Vec<f32> {
    let mut out = vec![0.0f32; rows * cols];
    if rows == 0 {
        return out;
    }
    assert!(
        slice.len().is_multiple_of(rows),
        "{} values are not {rows} rows",
        slice.len()
    );
    let len = slice.len() / rows;
    assert!(
        start + len <= cols,
        "columns {start}..{} of {cols}",
        start + len
    );
    if len == 0 {
        return out;
    }
    for (row, part) in out.chunks_exact_mut(cols).zip(slice.chunks_exact(len)) {
        let row = &mut row[start..start + len];
        if scale == 1.0 {
            row.copy_from_slice(part);
        } else {
            row.iter_mut().zip(part).for_each(|(o, &u)| *o = scale * u);
        }
    }
    out
}

#[cfg(test)]
mod tests;
