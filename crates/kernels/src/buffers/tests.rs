use super::*;

#[test]
fn a_given_buffer_comes_back_with_its_length_and_zeroed_zeroes_it() {
    let mut v = take(7);
    assert_eq!(v.len(), 7);
    v.fill(3.0);
    give(v);
    let w = zeroed(7);
    assert_eq!(w, vec![0.0; 7]);
    give(w);
    assert_eq!(take(5).len(), 5);
    assert!(take(0).is_empty());
}
