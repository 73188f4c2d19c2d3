//! How the stages of a step share their chunks out over the threads.
//!
//! Rayon's work stealing hands the chunks of a stage to whichever thread is free, so from one
//! stage to the next a chunk changes thread about every other time, and its data (written by
//! the other core in the stage before) must move between the cores' caches. On a machine
//! whose two cores share no cache (a virtual machine's two vCPUs on different core complexes:
//! a cache line took 440 ns there and back), that made every stage of a 2-thread step about
//! 1.4 times slower. [`for_each_affine`] gives each thread the same share of the chunks in
//! every stage, and lets a thread that is done take what is left of the others' shares.
//! Which thread runs a chunk never changes a result: each chunk's output is its own, and the
//! callers combine them in chunk order.

use std::cell::UnsafeCell;
use std::sync::atomic::{AtomicU64, Ordering};

/// Items that threads claim one at a time, each exactly once.
struct Claims<T> {
    items: Vec<UnsafeCell<Option<T>>>,
    /// Per share: the next index to take from its front (low 32 bits) and one past the last
    /// left at its back (high 32 bits), each on cache lines of its own: every claim is a
    /// compare-and-swap, and two cursors on one line made each thread's claims wait for the
    /// line to come back from the other's core.
    shares: Vec<Cursor>,
}

/// A share's cursors, alone on their cache lines (128 bytes: a line and the one the core
/// fetches with it).
#[repr(align(128))]
struct Cursor(AtomicU64);

// SAFETY: an item is only reached through `take`, which hands each index out once (the claim
// is a compare-and-swap on its share's cursors), so no two threads ever touch the same item.
unsafe impl<T: Send> Sync for Claims<T> {}

impl<T> Claims<T> {
    /// Claims of `items` in the shares `bounds[s]..bounds[s + 1]`.
    fn new(items: Vec<T>, bounds: &[usize]) -> Self {
        let shares = bounds
            .windows(2)
            .map(|w| Cursor(AtomicU64::new(w[0] as u64 | ((w[1] as u64) << 32))))
            .collect();
        Claims {
            items: items
                .into_iter()
                .map(|t| UnsafeCell::new(Some(t)))
                .collect(),
            shares,
        }
    }

    /// Claims the first (`from_front`) or last item left in share `s`.
    fn take(&self, s: usize, from_front: bool) -> Option<(usize, T)> {
        let cursor = &self.shares[s].0;
        let mut now = cursor.load(Ordering::Acquire);
        loop {
            let (front, back) = (now & 0xffff_ffff, now >> 32);
            if front >= back {
                return None;
            }
            let (k, next) = if from_front {
                (front, (front + 1) | (back << 32))
            } else {
                (back - 1, front | ((back - 1) << 32))
            };
            match cursor.compare_exchange_weak(now, next, Ordering::AcqRel, Ordering::Acquire) {
                Ok(_) => {
                    let k = k as usize;
                    // SAFETY: index `k` left the share's range in the exchange above, so no
                    // other claim can return it (see the `Sync` impl).
                    let item = unsafe { (*self.items[k].get()).take() };
                    return item.map(|t| (k, t));
                }
                Err(seen) => now = seen,
            }
        }
    }
}

/// Where the shares of `n` items over `shares` threads begin: share `s` is
/// `bounds[s]..bounds[s + 1]` (`shares + 1` entries, from 0 to `n`).
pub fn share_bounds(n: usize, shares: usize) -> Vec<usize> {
    (0..=shares).map(|s| s * n / shares.max(1)).collect()
}

/// The first of `n` items in chunks of `chunk` that falls in the second of two threads'
/// shares of the chunks ([`share_bounds`]); `n` when there is no second share.
pub fn second_half(n: usize, chunk: usize) -> usize {
    (share_bounds(n.div_ceil(chunk), 2)[1] * chunk).min(n)
}

/// Runs `f(k, item)` for every item `k` on the current rayon pool: with `T` threads, thread
/// `t` takes the items of the `t`-th of `T` equal contiguous shares ([`share_bounds`]) first,
/// from the front, then what is left of the other shares, from their backs. Calls with the
/// same number of items so give each thread the same items unless one of them falls behind.
/// Returns once every item is done; `f` must not depend on the thread it runs on.
pub fn for_each_affine<T: Send>(items: Vec<T>, f: impl Fn(usize, T) + Sync) {
    for_each_owned(items, |k, t, _| f(k, t));
}

/// [`for_each_affine`], telling `f(k, item, owned)` whether the item is run by its share's own
/// thread. Each share's owned items run on one thread, one at a time, in order, and form a
/// prefix of the share: the items of a share taken by other threads are its last ones.
pub fn for_each_owned<T: Send>(items: Vec<T>, f: impl Fn(usize, T, bool) + Sync) {
    let bounds = share_bounds(items.len(), rayon::current_num_threads());
    for_each_owned_in(items, &bounds, f);
}

/// [`for_each_owned`] with the shares given: share `s` is `bounds[s]..bounds[s + 1]`, one per
/// thread of the current rayon pool (`bounds` runs from 0 to the item count, never down).
///
/// # Panics
/// If `bounds` does not have one entry more than the pool has threads, or does not run from 0
/// to the item count.
pub fn for_each_owned_in<T: Send>(
    items: Vec<T>,
    bounds: &[usize],
    f: impl Fn(usize, T, bool) + Sync,
) {
    let threads = rayon::current_num_threads();
    assert_eq!(bounds.len(), threads + 1, "one share per thread");
    assert!(
        bounds.first() == Some(&0) && bounds.last() == Some(&items.len()) && bounds.is_sorted(),
        "shares from 0 to the item count"
    );
    if threads == 1 || items.len() < 2 {
        items
            .into_iter()
            .enumerate()
            .for_each(|(k, t)| f(k, t, true));
        return;
    }
    let claims = Claims::new(items, bounds);
    let work = || {
        // Distinct for the threads of the pool, which run every job of the scope below.
        let me = rayon::current_thread_index().unwrap_or(0) % threads;
        while let Some((k, t)) = claims.take(me, true) {
            f(k, t, true);
        }
        for other in (1..threads).map(|d| (me + d) % threads) {
            while let Some((k, t)) = claims.take(other, false) {
                f(k, t, false);
            }
        }
    };
    rayon::scope(|s| {
        for _ in 1..threads {
            s.spawn(|_| work());
        }
        work();
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;

    #[test]
    fn every_item_runs_once_whatever_the_threads() {
        for threads in [1, 2, 3, 5] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("pool");
            for n in [0, 1, 2, 7, 64, 1000] {
                let seen = Mutex::new(vec![0u32; n]);
                let items: Vec<usize> = (0..n).map(|k| 10 * k).collect();
                pool.install(|| {
                    for_each_affine(items, |k, t| {
                        assert_eq!(t, 10 * k, "item {k} reaches f with its own index");
                        seen.lock().expect("no panic")[k] += 1;
                    })
                });
                assert!(
                    seen.into_inner().expect("no panic").iter().all(|&c| c == 1),
                    "{threads} threads, {n} items"
                );
            }
        }
    }

    #[test]
    fn shares_are_contiguous_and_emptied_from_both_ends() {
        let c = Claims::new((0..10).collect::<Vec<u32>>(), &share_bounds(10, 3));
        // Shares 0..3, 3..6, 6..10.
        assert_eq!(c.take(1, true), Some((3, 3)));
        assert_eq!(c.take(1, false), Some((5, 5)));
        assert_eq!(c.take(1, true), Some((4, 4)));
        assert_eq!(c.take(1, false), None);
        assert_eq!(c.take(2, false), Some((9, 9)));
        assert_eq!(c.take(2, true), Some((6, 6)));
        let rest: Vec<_> = std::iter::from_fn(|| c.take(0, true)).collect();
        assert_eq!(rest, vec![(0, 0), (1, 1), (2, 2)]);
    }
}
