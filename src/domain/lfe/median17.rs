//! The median of 17 consecutive values for several consecutive rows at once, by a fixed
//! comparator network: at 4 Hz, eq (7)'s default median window of ±2 s holds 17 rows
//! everywhere inside a run, so almost every row of the LFE series takes this path.
//!
//! The network is Batcher's odd–even merge sort of 32 inputs restricted to the first 17 (the
//! other 15 stand for +∞, so no comparator touching them ever swaps) and pruned backwards to
//! the comparators whose outputs reach position 8; a comparator of which only one output is
//! needed keeps only its min or its max. That leaves 70 comparators (124 min/max), with no
//! branch and no data-dependent index, so each row of a group of [`LANES`] rows runs in its own
//! lane of the same instructions. The exhaustive 0–1 test below proves it a median network.

/// Rows solved side by side.
pub(super) const LANES: usize = 4;

/// Values the network takes.
pub(super) const WINDOW: usize = 17;

type Lanes = [f64; LANES];

// `<` rather than `f64::min`: the inputs are finite, and this is one `minpd` a pair of lanes.
fn lanes_min(a: Lanes, b: Lanes) -> Lanes {
    std::array::from_fn(|l| if a[l] < b[l] { a[l] } else { b[l] })
}

fn lanes_max(a: Lanes, b: Lanes) -> Lanes {
    std::array::from_fn(|l| if a[l] < b[l] { b[l] } else { a[l] })
}

macro_rules! network {
    ($v:ident; $(($a:literal, $b:literal, $kind:ident))*) => {
        $( network!(@ $v, $a, $b, $kind); )*
    };
    (@ $v:ident, $a:literal, $b:literal, both) => {
        ($v[$a], $v[$b]) = (lanes_min($v[$a], $v[$b]), lanes_max($v[$a], $v[$b]));
    };
    (@ $v:ident, $a:literal, $b:literal, min) => {
        $v[$a] = lanes_min($v[$a], $v[$b]);
    };
    (@ $v:ident, $a:literal, $b:literal, max) => {
        $v[$b] = lanes_max($v[$a], $v[$b]);
    };
}

/// `out[l]` = the median of `x[l..l + 17]`, for the `LANES` rows whose windows start at
/// `x[0]`, `x[1]`, …; `x` holds `WINDOW + LANES − 1` values.
pub(super) fn medians(x: &[f64; WINDOW + LANES - 1]) -> Lanes {
    let mut v: [Lanes; WINDOW] = std::array::from_fn(|k| std::array::from_fn(|l| x[k + l]));
    network!(v;
        (0, 1, both) (2, 3, both) (0, 2, both) (1, 3, both) (1, 2, both) (4, 5, both) (6, 7, both)
        (4, 6, both) (5, 7, both) (5, 6, both) (0, 4, both) (2, 6, both) (2, 4, both) (1, 5, both)
        (3, 7, both) (3, 5, both) (1, 2, both) (3, 4, both) (5, 6, both) (8, 9, both) (10, 11, both)
        (8, 10, both) (9, 11, both) (9, 10, both) (12, 13, both) (14, 15, both) (12, 14, both)
        (13, 15, both) (13, 14, both) (8, 12, both) (10, 14, both) (10, 12, both) (9, 13, both)
        (11, 15, both) (11, 13, both) (9, 10, both) (11, 12, both) (13, 14, both) (0, 8, both)
        (4, 12, both) (4, 8, both) (2, 10, both) (6, 14, min) (6, 10, both) (2, 4, max) (6, 8, both)
        (10, 12, both) (1, 9, max) (5, 13, both) (5, 9, both) (3, 11, both) (7, 15, min)
        (7, 11, both) (3, 5, both) (7, 9, both) (11, 13, min) (3, 4, max) (5, 6, both) (7, 8, both)
        (9, 10, both) (11, 12, min) (0, 16, max) (8, 16, min) (4, 8, max) (6, 10, min) (6, 8, max)
        (5, 9, max) (7, 11, min) (7, 9, min) (7, 8, max)
    );
    v[WINDOW / 2]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn median_by_sorting(values: &[f64]) -> f64 {
        let mut sorted = values.to_vec();
        sorted.sort_by(f64::total_cmp);
        sorted[sorted.len() / 2]
    }

    /// The 0–1 principle: a comparator network selects the median of every input if it does
    /// of every input of zeros and ones, and there are only 2¹⁷ of those.
    #[test]
    fn selects_the_median_of_every_zero_one_input() {
        let mut x = [0.0; WINDOW + LANES - 1];
        for pattern in 0u32..1 << WINDOW {
            for (k, value) in x[..WINDOW].iter_mut().enumerate() {
                *value = f64::from((pattern >> k) & 1);
            }
            let expected = f64::from(u8::from(pattern.count_ones() > WINDOW as u32 / 2));
            assert_eq!(medians(&x)[0], expected, "pattern {pattern:#019b}");
        }
    }

    #[test]
    fn every_lane_is_the_median_of_its_own_window() {
        let mut state = 0x2545_f491_4f6c_dd1d_u64;
        for _ in 0..2_000 {
            let x: [f64; WINDOW + LANES - 1] = std::array::from_fn(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                // Few distinct values, so ties are common.
                (state % 9) as f64 - 4.0
            });
            let fast = medians(&x);
            for (l, m) in fast.iter().enumerate() {
                assert_eq!(
                    *m,
                    median_by_sorting(&x[l..l + WINDOW]),
                    "lane {l} of {x:?}"
                );
            }
        }
    }
}
