use super::*;

/// The three parts of an f32 add up to it exactly, each is the bfloat16 nearest what the
/// parts before it left (so |x₂| ≤ 2⁻⁸|x|, |x₃| ≤ 2⁻¹⁶|x|), and the vector split agrees
/// with the scalar definition bit for bit; NaN stays NaN.
#[test]
fn parts_add_up_to_the_value_exactly() {
    if !usable() {
        eprintln!("skipped: this CPU has no AMX tile unit (or NEURAL_OC_AMX=0)");
        return;
    }
    let mut xs: Vec<f32> = vec![0.0, -0.0, 1.0, -1.0, 1.0 + f32::EPSILON, 3.0e-30, 7.5e29];
    xs.extend([
        f32::MAX / 2.0,
        1.0 / 3.0,
        -2.0 / 3.0,
        65_535.0,
        1.0 - f32::EPSILON / 2.0,
    ]);
    let mut state = 0x2545_f491_4f6c_dd1d_u64;
    while xs.len() < 16 * 4096 {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        // Sign, an exponent in 2⁻¹⁰⁰ … 2¹⁰⁰ and all 23 mantissa bits at random.
        let bits = ((state >> 40) as u32 & 0x807F_FFFF) | ((27 + (state % 200) as u32) << 23);
        xs.push(f32::from_bits(bits));
    }
    xs.push(f32::NAN);
    xs.resize(xs.len().next_multiple_of(16), 0.5);
    for chunk in xs.chunks_exact(16) {
        let mut parts = [[0u16; 16]; PARTS];
        // SAFETY: `usable` checked AVX-512F and its bfloat16 conversions.
        unsafe {
            let lanes = split16(_mm512_loadu_ps(chunk.as_ptr()));
            for (p, v) in parts.iter_mut().zip(lanes) {
                store16(p, v);
            }
        }
        for (i, &x) in chunk.iter().enumerate() {
            let vector = [parts[0][i], parts[1][i], parts[2][i]];
            let as_f32 = vector.map(|p| f32::from_bits((p as u32) << 16));
            if x.is_nan() {
                assert!(as_f32[0].is_nan(), "NaN split into {as_f32:?}");
                continue;
            }
            assert_eq!(vector, split(x), "{x:e}: vector and scalar splits differ");
            let sum: f64 = as_f32.iter().map(|&p| p as f64).sum();
            assert_eq!(sum, x as f64, "{x:e} = {as_f32:?} does not add up");
            let size = x.abs() as f64;
            assert!(
                (as_f32[1].abs() as f64) <= size / 256.0 * (1.0 + 1e-6),
                "{x:e}"
            );
            assert!(
                (as_f32[2].abs() as f64) <= size / 65_536.0 * (1.0 + 1e-5),
                "{x:e}"
            );
        }
    }
}

/// Every 16 lines are transposed as 16 × 16 words of 32 bits, and twice is the identity.
#[test]
fn tiles_transpose_as_words() {
    if !usable() {
        eprintln!("skipped: this CPU has no AMX tile unit (or NEURAL_OC_AMX=0)");
        return;
    }
    let word = |tile: usize, r: usize, w: usize| ((tile << 20) | (r << 8) | w) as u32;
    let mut lines = vec![ZERO; 3 * TILE_ROWS];
    for (i, line) in lines.iter_mut().enumerate() {
        for w in 0..16 {
            let v = word(i / TILE_ROWS, i % TILE_ROWS, w);
            line.0[2 * w] = v as u16;
            line.0[2 * w + 1] = (v >> 16) as u16;
        }
    }
    let before: Vec<[u16; TILE_K]> = lines.iter().map(|l| l.0).collect();
    // SAFETY: `usable` checked AVX-512F.
    unsafe { transpose_tiles_avx512(&mut lines) };
    for (i, line) in lines.iter().enumerate() {
        for w in 0..16 {
            let got = line.0[2 * w] as u32 | ((line.0[2 * w + 1] as u32) << 16);
            assert_eq!(
                got,
                word(i / TILE_ROWS, w, i % TILE_ROWS),
                "line {i}, word {w}"
            );
        }
    }
    // SAFETY: `usable` checked AVX-512F (above).
    unsafe { transpose_tiles_avx512(&mut lines) };
    assert!(lines.iter().zip(&before).all(|(l, b)| l.0 == *b));
}
