//! The medians of 17 consecutive values for sixteen consecutive rows at once: at 4 Hz, eq (7)'s
//! default median window of ±2 s holds 17 rows everywhere inside a run, so almost every row of
//! the LFE series takes this path.
//!
//! Four consecutive windows `x[s..s + 17]`, …, `x[s + 3..s + 20]` share the 14 values
//! `x[s + 3..s + 17]`; each adds three of its own. So the shared 14 are put in order once —
//! only their ranks 5 to 8 are needed — and each window's median, the 9th smallest of the 14
//! sorted `A` and its three sorted extras `B`, is
//!
//! ```text
//! min(A₈, max(A₇, B₀), max(A₆, B₁), max(A₅, B₂))
//! ```
//!
//! (each term bounds the 9th smallest from above, since `A₀..=A₈₋ᵢ` and `B₀..Bᵢ` are nine values
//! no larger than it, and the term with `i` = how many of the extras are among the nine smallest
//! is it). The ranks 5–8 come from Batcher's odd–even merge sort of 16 inputs restricted to 14
//! (the other two stand for +∞, so no comparator touching them ever swaps) and pruned backwards
//! to what reaches those four outputs: 46 comparators, 82 min/max. A group of sixteen rows is
//! four such sub-groups, one in each lane of the same instructions, so a median costs about
//! eight vector min/max and no branch. Everything is min and max, so the 0–1 principle holds,
//! and the exhaustive test below proves every output a median.

/// Rows whose medians one call gives.
pub(super) const GROUP: usize = 16;

/// Values in each row's window.
pub(super) const WINDOW: usize = 17;

/// Values one call reads: the windows of [`GROUP`] consecutive rows.
pub(super) const INPUT: usize = WINDOW + GROUP - 1;

/// Sub-groups of four rows solved side by side.
const LANES: usize = 4;
/// Consecutive windows in one sub-group.
const ROWS_PER_LANE: usize = GROUP / LANES;
/// The values all windows of a sub-group share.
const SHARED: usize = WINDOW - (ROWS_PER_LANE - 1);

/// One value of each sub-group. `wide` keeps it one vector (two on SSE2) whatever the
/// optimiser thinks of the network's shape; `fast_min`/`fast_max` are `minpd`/`maxpd`, exact on
/// the finite values the LFE has.
type Lanes = wide::f64x4;

fn lanes_min(a: Lanes, b: Lanes) -> Lanes {
    a.fast_min(b)
}

fn lanes_max(a: Lanes, b: Lanes) -> Lanes {
    a.fast_max(b)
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

/// Puts ranks 5 to 8 of each lane's 14 values in `shared[5..=8]`, in order.
#[inline]
fn ranks_5_to_8(shared: &mut [Lanes; SHARED]) {
    network!(shared;
        (0, 1, both) (2, 3, both) (0, 2, both) (1, 3, both) (1, 2, both) (4, 5, both) (6, 7, both)
        (4, 6, both) (5, 7, both) (5, 6, both) (0, 4, both) (2, 6, both) (2, 4, both) (1, 5, both)
        (3, 7, both) (3, 5, both) (1, 2, both) (3, 4, both) (5, 6, both) (8, 9, both) (10, 11, both)
        (8, 10, both) (9, 11, both) (9, 10, both) (12, 13, both) (8, 12, both) (10, 12, both)
        (9, 13, both) (11, 13, both) (9, 10, both) (11, 12, both) (0, 8, max) (4, 12, min)
        (4, 8, max) (2, 10, max) (6, 10, min) (6, 8, both) (1, 9, max) (5, 13, min) (5, 9, both)
        (3, 11, both) (7, 11, min) (3, 5, max) (7, 9, min) (5, 6, both) (7, 8, both)
    );
}

/// `out[j]` = the median of `x[j..j + 17]`, for the [`GROUP`] rows whose windows start at
/// `x[0]`, `x[1]`, ….
pub(super) fn medians(x: &[f64; INPUT]) -> [f64; GROUP] {
    // Lane l is the sub-group of rows 4l..4l + 4; `at(k)` is each lane's value k past its start.
    let at = |k: usize| -> Lanes { Lanes::new(std::array::from_fn(|l| x[ROWS_PER_LANE * l + k])) };
    let first_shared = ROWS_PER_LANE - 1;
    let mut shared: [Lanes; SHARED] = std::array::from_fn(|k| at(first_shared + k));
    ranks_5_to_8(&mut shared);
    let mut out = [0.0; GROUP];
    // Row `offset` of each sub-group: the values of its window outside the shared ones.
    let last_shared = first_shared + SHARED;
    let extras = [
        [0, 1, 2],
        [1, 2, last_shared],
        [2, last_shared, last_shared + 1],
        [last_shared, last_shared + 1, last_shared + 2],
    ];
    for (offset, extra) in extras.into_iter().enumerate() {
        let mut b = extra.map(at);
        network!(b; (0, 1, both) (1, 2, both) (0, 1, both));
        let median = lanes_min(
            lanes_min(shared[8], lanes_max(shared[7], b[0])),
            lanes_min(lanes_max(shared[6], b[1]), lanes_max(shared[5], b[2])),
        );
        for (l, m) in median.to_array().into_iter().enumerate() {
            out[ROWS_PER_LANE * l + offset] = m;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn median_by_sorting(values: &[f64]) -> f64 {
        let mut sorted = values.to_vec();
        sorted.sort_by(f64::total_cmp);
        sorted[sorted.len() / 2]
    }

    /// The 0–1 principle: a network of min and max selects the median of every input if it
    /// does of every input of zeros and ones. Every lane runs the same instructions, so the
    /// 2²⁰ patterns of the first sub-group's values prove all four of its rows, and so all.
    #[test]
    fn selects_the_median_of_every_zero_one_input() {
        let span = WINDOW + ROWS_PER_LANE - 1;
        let mut x = [0.0; INPUT];
        for pattern in 0u32..1 << span {
            for (k, value) in x[..span].iter_mut().enumerate() {
                *value = f64::from((pattern >> k) & 1);
            }
            let out = medians(&x);
            for (row, median) in out[..ROWS_PER_LANE].iter().enumerate() {
                let ones = (pattern >> row) & ((1 << WINDOW) - 1);
                let expected = f64::from(u8::from(ones.count_ones() > WINDOW as u32 / 2));
                assert_eq!(*median, expected, "row {row} of pattern {pattern:#022b}");
            }
        }
    }

    #[test]
    fn every_row_is_the_median_of_its_own_window() {
        let mut state = 0x2545_f491_4f6c_dd1d_u64;
        for _ in 0..2_000 {
            let x: [f64; INPUT] = std::array::from_fn(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                // Few distinct values, so ties are common.
                (state % 9) as f64 - 4.0
            });
            let fast = medians(&x);
            for (row, m) in fast.iter().enumerate() {
                assert_eq!(
                    *m,
                    median_by_sorting(&x[row..row + WINDOW]),
                    "row {row} of {x:?}"
                );
            }
        }
    }
}
