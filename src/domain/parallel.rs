//! Independent pure computations side by side on the cores the process may use.
//!
//! Scoped threads only: nothing outlives the call, and each result is exactly what the
//! sequential call gives (the pieces share no state). With one core allowed (its CPU
//! affinity, e.g. under `taskset -c 0`) everything runs on the caller's thread, so a
//! one-core measurement measures the sequential code.

use std::num::NonZeroUsize;
use std::sync::OnceLock;
use std::thread;

/// The cores this process may run on, read once (the lookup reads cgroup files).
pub fn cores() -> usize {
    static CORES: OnceLock<usize> = OnceLock::new();
    *CORES.get_or_init(|| thread::available_parallelism().map_or(1, NonZeroUsize::get))
}

/// `(a(), b())`, on two threads when more than one core is allowed.
///
/// ```
/// let (sum, product) = alfe::domain::parallel::join(|| 2 + 3, || 2 * 3);
/// assert_eq!((sum, product), (5, 6));
/// ```
pub fn join<A, B, RA, RB>(a: A, b: B) -> (RA, RB)
where
    A: FnOnce() -> RA + Send,
    B: FnOnce() -> RB + Send,
    RA: Send,
    RB: Send,
{
    if cores() < 2 {
        return (a(), b());
    }
    thread::scope(|scope| {
        let second = scope.spawn(b);
        let first = a();
        (first, joined(second))
    })
}

/// `items` mapped by `f`, in order, the items split into one contiguous share per core.
///
/// ```
/// let squares = alfe::domain::parallel::map((1..=5).collect(), |x: u64| x * x);
/// assert_eq!(squares, [1, 4, 9, 16, 25]);
/// ```
pub fn map<T, R, F>(items: Vec<T>, f: F) -> Vec<R>
where
    T: Send,
    R: Send,
    F: Fn(T) -> R + Sync,
{
    map_with(items, || (), |(), item| f(item))
}

/// [`map`] with a state per share, made by `init` and handed to every call of `f` on
/// that share: scratch buffers one item fills and the next reuses.
///
/// ```
/// let lengths = alfe::domain::parallel::map_with(
///     vec!["a", "bb", "ccc"],
///     String::new,
///     |buffer, s: &str| {
///         buffer.clear();
///         buffer.push_str(s);
///         buffer.len()
///     },
/// );
/// assert_eq!(lengths, [1, 2, 3]);
/// ```
pub fn map_with<T, S, R, I, F>(items: Vec<T>, init: I, f: F) -> Vec<R>
where
    T: Send,
    R: Send,
    I: Fn() -> S + Sync,
    F: Fn(&mut S, T) -> R + Sync,
{
    let threads = cores().min(items.len());
    let run_share = |share: Vec<T>| {
        let mut state = init();
        share
            .into_iter()
            .map(|item| f(&mut state, item))
            .collect::<Vec<R>>()
    };
    if threads < 2 {
        return run_share(items);
    }
    let share = items.len().div_ceil(threads);
    let mut shares: Vec<Vec<T>> = Vec::with_capacity(threads);
    let mut rest = items.into_iter();
    loop {
        let next: Vec<T> = rest.by_ref().take(share).collect();
        if next.is_empty() {
            break;
        }
        shares.push(next);
    }
    let run_share = &run_share;
    thread::scope(|scope| {
        let mut shares = shares.into_iter();
        let first = shares.next().expect("at least two shares");
        let others: Vec<_> = shares
            .map(|share| scope.spawn(move || run_share(share)))
            .collect();
        let mut out = run_share(first);
        for handle in others {
            out.extend(joined(handle));
        }
        out
    })
}

/// A scoped thread's result; its panic goes on in the caller, as in the sequential call.
fn joined<R>(handle: thread::ScopedJoinHandle<'_, R>) -> R {
    handle
        .join()
        .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn map_keeps_the_order_and_every_item_whatever_the_shares() {
        for n in [0usize, 1, 2, 3, 7, 100] {
            let items: Vec<usize> = (0..n).collect();
            let expected: Vec<usize> = items.iter().map(|x| x * 10 + 1).collect();
            assert_eq!(map(items, |x| x * 10 + 1), expected, "n = {n}");
        }
    }

    #[test]
    fn join_answers_both_in_order() {
        let text = String::from("borrowed");
        let (a, b) = join(|| text.len(), || text.to_uppercase());
        assert_eq!((a, b.as_str()), (8, "BORROWED"));
    }

    #[test]
    #[should_panic(expected = "second piece")]
    fn a_panic_in_a_piece_reaches_the_caller() {
        let _ = join(|| 1, || -> i32 { panic!("second piece") });
    }
}
