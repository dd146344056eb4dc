use super::*;

/// Both functions against index arithmetic, over edge shapes (no rows, one column, the whole
/// width, a slice at the end) and with a scale.
#[test]
fn copies_and_spreads_match_indexing() {
    for (rows, cols, start, len, scale) in [
        (0, 3, 1, 2, 1.0),
        (1, 1, 0, 1, 1.0),
        (7, 5, 4, 1, 1.0),
        (7, 5, 0, 5, -1.0),
        (3, 6, 2, 3, 0.5),
        (4, 3, 3, 0, 2.0),
    ] {
        let x: Vec<f32> = (0..rows * cols).map(|i| i as f32 * 0.7 - 3.0).collect();
        let got = copy_columns(&x, cols, start, len, scale);
        let want: Vec<f32> = (0..rows)
            .flat_map(|r| (start..start + len).map(move |c| (r, c)))
            .map(|(r, c)| scale * x[r * cols + c])
            .collect();
        assert_eq!(got, want, "copy [{rows}, {cols}] {start}+{len}");
        let spread = spread_columns(&want, rows, cols, start, 1.0 / scale);
        for r in 0..rows {
            for c in 0..cols {
                let inside = (start..start + len).contains(&c);
                let expect = if inside {
                    scale * x[r * cols + c] * (1.0 / scale)
                } else {
                    0.0
                };
                assert_eq!(spread[r * cols + c], expect, "spread [{r}, {c}]");
            }
        }
    }
}

#[test]
#[should_panic(expected = "columns")]
fn columns_past_the_width_panic() {
    copy_columns(&[0.0; 6], 3, 2, 2, 1.0);
}
