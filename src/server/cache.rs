//! The fit cache: answers keyed by a 128-bit hash of the request's content, bounded
//! by bytes and evicted least recently used first.
//!
//! Concurrent requests for the same key are coalesced: one computes, the others wait
//! for its answer, so the same mesh posted twice (even at the same moment) is fitted
//! once. A computation that fails or is cancelled leaves nothing behind, and the next
//! waiter computes instead. The hash is SipHash with two random per-process keys, so
//! no client can construct colliding keys.
//!
//! # Why not `moka`
//!
//! `moka::future::Cache` (a weigher for the byte bound, `try_get_with` for the
//! single flight) covers most of this, and was weighed against it. What this cache
//! does that `moka` does not, or not as simply:
//! - the bound is exact at every return: an insert evicts before the lock is let go,
//!   where `moka` settles its weighted size in deferred housekeeping and can hold
//!   more than its capacity until then;
//! - eviction is plain least recently used: an answer that took seconds of fitting is
//!   always stored if it fits, where `moka`'s default TinyLFU admission may turn a
//!   first-seen entry away;
//! - [`CacheStats`] (hits, misses, and the requests waiting now on another's
//!   computation, reported by the service) come from the same lock as the entries;
//! - `Lookup::Hit` for a request that waited on a concurrent identical one.
//!
//! Fits take milliseconds to seconds and are admitted a few at a time, so one mutex
//! held for a map operation is never contended; `moka`'s concurrent design would buy
//! nothing here and would add its dependency tree to the service build.

use std::collections::{BTreeMap, HashMap};
use std::hash::{BuildHasher, Hasher, RandomState};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};

use axum::body::Bytes;
use tokio::sync::OnceCell;

/// Bytes charged per entry on top of its value (map slots, order index, key).
const ENTRY_OVERHEAD: usize = 128;

/// A cache key: a 128-bit hash of the content plus its length.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct CacheKey {
    hash: [u64; 2],
    len: u64,
}

/// Whether an answer came from the cache.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Lookup {
    /// Computed by this request.
    Miss,
    /// Found in the cache, or computed by a concurrent request with the same key.
    Hit,
}

/// Counters, for logs and tests.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CacheStats {
    /// Entries held (ready answers).
    pub entries: usize,
    /// Bytes charged for them.
    pub bytes: usize,
    /// Answers served without computing.
    pub hits: u64,
    /// Answers computed.
    pub misses: u64,
    /// Requests waiting now for the answer another request with the same key is
    /// computing.
    pub waiting: usize,
}

/// A bounded, coalescing cache of computed byte answers.
#[derive(Debug)]
pub struct FitCache {
    capacity: usize,
    keys: [RandomState; 2],
    state: Mutex<State>,
}

#[derive(Debug, Default)]
struct State {
    slots: HashMap<CacheKey, Slot>,
    /// Ready entries by last use (oldest first).
    order: BTreeMap<u64, CacheKey>,
    bytes: usize,
    tick: u64,
    hits: u64,
    misses: u64,
    waiting: usize,
}

#[derive(Debug)]
struct Slot {
    cell: Arc<OnceCell<Bytes>>,
    /// `Some((last use, cost))` once the answer is in; `None` while computing.
    ready: Option<(u64, usize)>,
}

impl State {
    fn touch(&mut self, key: CacheKey) {
        self.tick += 1;
        let tick = self.tick;
        if let Some(slot) = self.slots.get_mut(&key)
            && let Some((last, _)) = slot.ready.as_mut()
        {
            self.order.remove(last);
            *last = tick;
            self.order.insert(tick, key);
        }
    }

    fn evict_to(&mut self, capacity: usize) {
        while self.bytes > capacity {
            let Some((_, key)) = self.order.pop_first() else {
                break;
            };
            if let Some(Slot {
                ready: Some((_, cost)),
                ..
            }) = self.slots.remove(&key)
            {
                self.bytes -= cost;
            }
        }
    }
}

impl FitCache {
    /// A cache holding at most `capacity` bytes of answers (0 disables storing, but
    /// concurrent identical requests are still computed once).
    pub fn new(capacity: usize) -> FitCache {
        FitCache {
            capacity,
            keys: [RandomState::new(), RandomState::new()],
            state: Mutex::new(State::default()),
        }
    }

    /// The key of a request made of `parts` (e.g. a body and its canonical parameters).
    /// Each part is length-prefixed, so moving bytes between parts changes the key.
    pub fn key(&self, parts: &[&[u8]]) -> CacheKey {
        let mut hashers = [self.keys[0].build_hasher(), self.keys[1].build_hasher()];
        let mut len = 0u64;
        for part in parts {
            len += part.len() as u64;
            for h in &mut hashers {
                h.write_u64(part.len() as u64);
                h.write(part);
            }
        }
        CacheKey {
            hash: [hashers[0].finish(), hashers[1].finish()],
            len,
        }
    }

    fn lock(&self) -> MutexGuard<'_, State> {
        // The state is consistent between statements, so a panic elsewhere cannot leave
        // it half-updated; carry on with it.
        self.state.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// The cached answer for `key`, or the answer `compute` gives (stored if it fits).
    /// Concurrent callers with the same key wait for one computation.
    pub async fn get_or_try_insert<F, Fut, E>(
        &self,
        key: CacheKey,
        compute: F,
    ) -> Result<(Bytes, Lookup), E>
    where
        F: FnOnce() -> Fut,
        Fut: Future<Output = Result<Bytes, E>>,
    {
        let (cell, joined) = {
            let mut st = self.lock();
            let found = st.slots.get(&key).map(|s| (s.cell.clone(), s.ready));
            match found {
                Some((cell, Some(_))) => {
                    if let Some(value) = cell.get() {
                        st.hits += 1;
                        st.touch(key);
                        return Ok((value.clone(), Lookup::Hit));
                    }
                    (cell, false)
                }
                Some((cell, None)) => {
                    st.waiting += 1;
                    (cell, true)
                }
                None => {
                    let cell = Arc::new(OnceCell::new());
                    st.slots.insert(
                        key,
                        Slot {
                            cell: cell.clone(),
                            ready: None,
                        },
                    );
                    (cell, false)
                }
            }
        };
        // Counts this request among the waiting until its computation is over.
        let waiting = joined.then_some(Waiting { cache: self });
        // Removes a pending slot nobody filled (error or cancellation), on every exit.
        let _guard = PendingGuard {
            cache: self,
            key,
            cell: &cell,
        };
        let mut computed = false;
        let value = cell
            .get_or_try_init(|| {
                computed = true;
                compute()
            })
            .await?
            .clone();
        drop(waiting);
        let mut st = self.lock();
        if !computed {
            st.hits += 1;
            return Ok((value, Lookup::Hit));
        }
        st.misses += 1;
        let cost = value.len() + ENTRY_OVERHEAD;
        if cost > self.capacity {
            if st
                .slots
                .get(&key)
                .is_some_and(|s| Arc::ptr_eq(&s.cell, &cell))
            {
                st.slots.remove(&key);
            }
            return Ok((value, Lookup::Miss));
        }
        st.tick += 1;
        let tick = st.tick;
        let slot = st.slots.entry(key).or_insert_with(|| Slot {
            cell: cell.clone(),
            ready: None,
        });
        if slot.ready.is_none() && Arc::ptr_eq(&slot.cell, &cell) {
            slot.ready = Some((tick, cost));
            st.order.insert(tick, key);
            st.bytes += cost;
            st.evict_to(self.capacity);
        }
        Ok((value, Lookup::Miss))
    }

    /// Current counters.
    pub fn stats(&self) -> CacheStats {
        let st = self.lock();
        CacheStats {
            entries: st.order.len(),
            bytes: st.bytes,
            hits: st.hits,
            misses: st.misses,
            waiting: st.waiting,
        }
    }
}

/// One request counted in [`CacheStats::waiting`], until dropped.
struct Waiting<'a> {
    cache: &'a FitCache,
}

impl Drop for Waiting<'_> {
    fn drop(&mut self) {
        let mut st = self.cache.lock();
        st.waiting = st.waiting.saturating_sub(1);
    }
}

struct PendingGuard<'a> {
    cache: &'a FitCache,
    key: CacheKey,
    cell: &'a Arc<OnceCell<Bytes>>,
}

impl Drop for PendingGuard<'_> {
    fn drop(&mut self) {
        if self.cell.initialized() {
            return;
        }
        let mut st = self.cache.lock();
        if st
            .slots
            .get(&self.key)
            .is_some_and(|s| s.ready.is_none() && Arc::ptr_eq(&s.cell, self.cell))
        {
            st.slots.remove(&self.key);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};

    fn rt() -> tokio::runtime::Runtime {
        tokio::runtime::Builder::new_current_thread()
            .enable_time()
            .build()
            .unwrap()
    }

    /// Looks `k` up, computing `v` on a miss; returns what came back and how.
    async fn get(cache: &FitCache, k: &[u8], v: &[u8]) -> (Bytes, Lookup) {
        let value = Bytes::copy_from_slice(v);
        cache
            .get_or_try_insert(cache.key(&[k]), || async { Ok::<_, ()>(value) })
            .await
            .unwrap()
    }

    async fn put(cache: &FitCache, k: &[u8], v: &[u8]) -> Lookup {
        let (got, lookup) = get(cache, k, v).await;
        assert_eq!(&got[..], v);
        lookup
    }

    #[test]
    fn keys_separate_parts_and_content() {
        let c = FitCache::new(1 << 20);
        assert_eq!(c.key(&[b"ab", b"c"]), c.key(&[b"ab", b"c"]));
        assert_ne!(c.key(&[b"ab", b"c"]), c.key(&[b"a", b"bc"]));
        assert_ne!(c.key(&[b"abc"]), c.key(&[b"abd"]));
        // Keys are per cache (random SipHash keys), so they cannot be precomputed.
        let d = FitCache::new(1 << 20);
        assert_ne!(c.key(&[b"abc"]).hash, d.key(&[b"abc"]).hash);
    }

    #[test]
    fn second_request_is_a_hit() {
        rt().block_on(async {
            let c = FitCache::new(1 << 20);
            assert_eq!(put(&c, b"k", b"v").await, Lookup::Miss);
            let (got, lookup) = get(&c, b"k", b"other").await;
            assert_eq!((&got[..], lookup), (&b"v"[..], Lookup::Hit));
            let s = c.stats();
            assert_eq!((s.entries, s.hits, s.misses), (1, 1, 1));
            assert_eq!(s.bytes, 1 + ENTRY_OVERHEAD);
        });
    }

    #[test]
    fn evicts_least_recently_used_by_bytes() {
        rt().block_on(async {
            // Room for exactly two 100-byte values.
            let c = FitCache::new(2 * (100 + ENTRY_OVERHEAD));
            let v = [7u8; 100];
            put(&c, b"a", &v).await;
            put(&c, b"b", &v).await;
            assert_eq!(put(&c, b"a", &v).await, Lookup::Hit); // a is now the newest
            put(&c, b"c", &v).await; // evicts b
            assert_eq!(c.stats().entries, 2);
            assert!(c.stats().bytes <= 2 * (100 + ENTRY_OVERHEAD));
            assert_eq!(put(&c, b"a", &v).await, Lookup::Hit);
            assert_eq!(put(&c, b"c", &v).await, Lookup::Hit);
            assert_eq!(put(&c, b"b", &v).await, Lookup::Miss);
        });
    }

    #[test]
    fn oversized_answers_are_not_stored() {
        rt().block_on(async {
            let c = FitCache::new(50);
            assert_eq!(put(&c, b"a", &[1u8; 10]).await, Lookup::Miss);
            assert_eq!(put(&c, b"a", &[1u8; 10]).await, Lookup::Miss);
            assert_eq!(c.stats().entries, 0);
            assert_eq!(c.stats().bytes, 0);
        });
    }

    #[test]
    fn errors_are_not_cached_and_leave_nothing() {
        rt().block_on(async {
            let c = FitCache::new(1 << 20);
            let key = c.key(&[b"k"]);
            let r = c
                .get_or_try_insert(key, || async { Err::<Bytes, _>("boom") })
                .await;
            assert_eq!(r, Err("boom"));
            assert!(c.lock().slots.is_empty());
            assert_eq!(put(&c, b"k", b"v").await, Lookup::Miss);
        });
    }

    #[test]
    fn cancelled_computation_leaves_nothing() {
        rt().block_on(async {
            let c = FitCache::new(1 << 20);
            let key = c.key(&[b"k"]);
            let fut = c.get_or_try_insert(key, || async {
                std::future::pending::<Result<Bytes, ()>>().await
            });
            let r = tokio::time::timeout(std::time::Duration::from_millis(5), fut).await;
            assert!(r.is_err());
            assert!(c.lock().slots.is_empty());
        });
    }

    #[test]
    fn concurrent_identical_requests_compute_once() {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(4)
            .enable_time()
            .build()
            .unwrap();
        rt.block_on(async {
            let c = Arc::new(FitCache::new(1 << 20));
            let calls = Arc::new(AtomicUsize::new(0));
            let mut tasks = Vec::new();
            for _ in 0..16 {
                let (c, calls) = (c.clone(), calls.clone());
                tasks.push(tokio::spawn(async move {
                    let key = c.key(&[b"same"]);
                    c.get_or_try_insert(key, || async {
                        calls.fetch_add(1, Ordering::SeqCst);
                        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
                        Ok::<_, ()>(Bytes::from_static(b"answer"))
                    })
                    .await
                    .unwrap()
                }));
            }
            let mut misses = 0;
            for t in tasks {
                let (v, lookup) = t.await.unwrap();
                assert_eq!(&v[..], b"answer");
                misses += usize::from(lookup == Lookup::Miss);
            }
            assert_eq!(calls.load(Ordering::SeqCst), 1);
            assert_eq!(misses, 1);
        });
    }
}
