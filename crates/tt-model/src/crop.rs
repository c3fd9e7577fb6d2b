//! TT's context cropping: which part of a beam's history a forward pass sees.

/// Start (in the history) of the window a forward pass over `len` tokens sees, TT's rule: when
/// `len > max_window`, drop the excess rounded *up* to whole transitions of `transition_dim`
/// tokens, so that the window still begins at an `s^0` token.
pub fn window_start(len: usize, max_window: usize, transition_dim: usize) -> usize {
    if len <= max_window {
        0
    } else {
        (len - max_window).div_ceil(transition_dim) * transition_dim
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn tt_half_cheetah_numbers() {
        // D = 25, max_block = 5*25 - 1 = 124 (TT's HalfCheetah configuration).
        assert_eq!(window_start(124, 124, 25), 0);
        assert_eq!(window_start(125, 124, 25), 25);
        assert_eq!(window_start(149, 124, 25), 25);
        assert_eq!(window_start(150, 124, 25), 50);
    }

    proptest! {
        #[test]
        fn window_fits_and_starts_at_s0(len in 0usize..2000, d in 1usize..40, k in 1usize..12) {
            // Against TT's definition: the smallest multiple of D that leaves at most max tokens.
            let max = k * d - 1 + usize::from(d == 1);
            let s = window_start(len, max, d);
            prop_assert_eq!(s % d, 0);
            prop_assert!(len - s <= max);
            if s > 0 {
                prop_assert!(len - (s - d) > max);
            }
        }
    }
}
