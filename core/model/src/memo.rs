//! A process-wide table of a pure computation's results, keyed by the bits of its inputs.
//!
//! The studies every controller pipeline needs of its rig (the App. D delay limit, the
//! forcing monitor's switching band: tens of simulations of the switched rig, 0.1 s of CPU)
//! and the forcing monitor's noise gain (a 3·10⁴-sample impulse response) are asked for by
//! every pipeline a sweep builds, for a handful of rigs, and the gain again inside a sample
//! when a pipeline learns its noise at arming. So the table is fixed in size: found again,
//! or stored, without allocating. The value is computed outside the lock, so another key's
//! computation is not held up (two threads on one key compute it twice, once each); the same
//! computation, so the same bits. Past `N` keys a value is computed each time.

use std::sync::Mutex;

/// Up to `N` results of keys of `K` words.
pub struct Memo<const K: usize, const N: usize> {
    table: Mutex<Table<K, N>>,
}

struct Table<const K: usize, const N: usize> {
    len: usize,
    entries: [([u64; K], f64); N],
}

impl<const K: usize, const N: usize> Table<K, N> {
    fn find(&self, key: &[u64; K]) -> Option<f64> {
        self.entries[..self.len]
            .iter()
            .find(|e| e.0 == *key)
            .map(|e| e.1)
    }
}

impl<const K: usize, const N: usize> Memo<K, N> {
    pub const fn new() -> Self {
        Self {
            table: Mutex::new(Table {
                len: 0,
                entries: [([0; K], 0.0); N],
            }),
        }
    }

    /// `f()`, or what it gave the last time for `key`.
    pub fn get_or(&self, key: [u64; K], f: impl FnOnce() -> f64) -> f64 {
        let lock = || self.table.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(v) = lock().find(&key) {
            return v;
        }
        let v = f();
        let mut t = lock();
        if t.find(&key).is_none() && t.len < N {
            let n = t.len;
            t.entries[n] = (key, v);
            t.len += 1;
        }
        v
    }
}

impl<const K: usize, const N: usize> Default for Memo<K, N> {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_key_is_computed_once_and_a_full_table_still_answers() {
        let memo: Memo<2, 2> = Memo::new();
        let mut calls = 0;
        for _ in 0..3 {
            assert_eq!(
                memo.get_or([1, 2], || {
                    calls += 1;
                    3.5
                }),
                3.5
            );
        }
        assert_eq!(calls, 1);
        assert_eq!(memo.get_or([2, 1], || 4.0), 4.0);
        // Full: computed each time, never another key's value.
        let mut calls = 0;
        for _ in 0..2 {
            assert_eq!(
                memo.get_or([9, 9], || {
                    calls += 1;
                    5.0
                }),
                5.0
            );
        }
        assert_eq!(calls, 2);
        assert_eq!(memo.get_or([1, 2], || unreachable!()), 3.5);
    }
}
