//! Growable buffers backed by transparent huge pages, for the arrays that a search streams.
//!
//! An exhaustive search reads every stored byte once per query (1M × 512 int8 codes: 512 MiB),
//! so its latency is the time the cores take to stream that memory. With 4 KiB pages the stream
//! crosses a page boundary every 64 cache lines: a TLB miss each time, and the hardware
//! prefetchers stop at the boundary. With 2 MiB pages both go away. Measured on this project's
//! 2-vCPU machine (AMD EPYC), two threads summing a 512 MiB buffer: 20.7 ms with 4 KiB pages,
//! 16.8 ms with 2 MiB pages; the index benchmark (`benches/index_query.rs`) prints the read time
//! with either page size next to each scan.
//!
//! Linux hands out huge pages for anonymous memory only where `madvise(MADV_HUGEPAGE)` asked for
//! them (when `/sys/kernel/mm/transparent_hugepage/enabled` is `madvise`, the common default).
//! [`HugePageVec`] is a `Vec` that gives that advice for the 2 MiB-aligned interior of its
//! allocation whenever the allocation changes, before the new memory is first touched. The
//! advice is a hint: where it is refused (other systems, THP disabled) the buffer is an ordinary
//! `Vec`, with the same contents and behaviour.

/// Huge page size the advice is aligned to.
const HUGE_PAGE: usize = 2 << 20;

/// Allocations below this are left alone (at most a few huge pages: nothing to gain).
const MIN_ADVISED_BYTES: usize = 4 * HUGE_PAGE;

/// A `Vec<T>` whose allocation is advised to use transparent huge pages.
#[derive(Debug)]
pub(crate) struct HugePageVec<T> {
    vec: Vec<T>,
}

impl<T> Default for HugePageVec<T> {
    fn default() -> Self {
        Self { vec: Vec::new() }
    }
}

impl<T: Copy> HugePageVec<T> {
    pub(crate) fn as_slice(&self) -> &[T] {
        &self.vec
    }

    pub(crate) fn as_mut_slice(&mut self) -> &mut [T] {
        &mut self.vec
    }

    pub(crate) fn len(&self) -> usize {
        self.vec.len()
    }

    pub(crate) fn capacity(&self) -> usize {
        self.vec.capacity()
    }

    pub(crate) fn reserve_exact(&mut self, additional: usize) {
        let len = self.vec.len() + additional;
        if len > self.vec.capacity() {
            self.reallocate(len);
        }
    }

    /// Grows to `len` elements, new ones set to `value`.
    pub(crate) fn resize(&mut self, len: usize, value: T) {
        self.grow_for(len.saturating_sub(self.vec.len()));
        self.vec.resize(len, value);
    }

    pub(crate) fn extend_from_slice(&mut self, values: &[T]) {
        self.grow_for(values.len());
        self.vec.extend_from_slice(values);
    }

    /// Makes room for `additional` more elements, growing as `Vec` would (doubling).
    fn grow_for(&mut self, additional: usize) {
        let len = self.vec.len() + additional;
        if len > self.vec.capacity() {
            self.reallocate(len.max(self.vec.capacity().saturating_mul(2)));
        }
    }

    /// Moves the contents into a new allocation of `capacity` elements, advised before the
    /// contents are copied into it, so all of it can be backed by huge pages (`Vec`'s own
    /// reallocation would copy into 4 KiB pages first).
    fn reallocate(&mut self, capacity: usize) {
        let mut grown: Vec<T> = Vec::with_capacity(capacity);
        advise_huge_pages(grown.as_ptr().cast(), grown.capacity() * size_of::<T>());
        grown.extend_from_slice(&self.vec);
        self.vec = grown;
    }
}

/// `madvise(MADV_HUGEPAGE)` over the 2 MiB-aligned pages inside `[ptr, ptr + bytes)`, for an
/// allocation not yet written; allocations under 8 MiB are left alone. Public so that a
/// benchmark's read floor can advise its buffer exactly as the index does.
pub fn advise_huge_pages(ptr: *const u8, bytes: usize) {
    if bytes < MIN_ADVISED_BYTES {
        return;
    }
    let start = (ptr as usize).next_multiple_of(HUGE_PAGE);
    let end = (ptr as usize + bytes) / HUGE_PAGE * HUGE_PAGE;
    if end <= start {
        return;
    }
    #[cfg(target_os = "linux")]
    {
        // SAFETY: `[start, end)` lies inside the live allocation of `bytes` bytes at `ptr`, and
        // MADV_HUGEPAGE changes only how the kernel backs those pages, never their contents.
        let rc =
            unsafe { libc::madvise(start as *mut libc::c_void, end - start, libc::MADV_HUGEPAGE) };
        if rc != 0 {
            tracing::debug!(
                error = %std::io::Error::last_os_error(),
                "madvise(MADV_HUGEPAGE) refused; the index uses 4 KiB pages"
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Growth by `resize` and `extend_from_slice` keeps every value, whatever the advice did.
    #[test]
    fn contents_survive_growth_and_advice() {
        let mut v = HugePageVec::<u32>::default();
        let mut reference = Vec::new();
        for round in 0..40u32 {
            let chunk: Vec<u32> = (0..(round * 100_003) % 700_001)
                .map(|i| i ^ round)
                .collect();
            v.extend_from_slice(&chunk);
            reference.extend_from_slice(&chunk);
            v.extend_from_slice(&[]);
        }
        v.reserve_exact(10_000_000);
        assert!(v.capacity() >= reference.len() + 10_000_000);
        assert_eq!(v.as_slice(), &reference[..]);
        v.resize(v.len() + 3, 7);
        assert_eq!(&v.as_slice()[reference.len()..], &[7, 7, 7]);
    }
}
