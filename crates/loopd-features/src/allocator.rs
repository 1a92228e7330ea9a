//! Settings of mimalloc, the global allocator of loopd's binaries and benchmarks, for the
//! networks' large buffers.
//!
//! DISK allocates its feature maps per convolution (up to 64 channels × 544 × 960 f32, 134 MiB,
//! at 960×540) and frees them soon after. mimalloc (v3, as libmimalloc-sys 0.1.49 builds it)
//! returns freed memory to the OS `purge_delay` after it is freed (1000 ms by default), which
//! is less than the time between two keyframes' extractions, so the next extraction faults its
//! pages in again and the kernel zeroes every one: at 960×540, 23 800 page faults in six extractions, and 13 % of the
//! samples of a DISK + LightGlue run in the kernel's `clear_page_erms`. Never purging left 690 faults; DISK's time against
//! the same FLOPs of GEMM went from 1.12–1.30× to 1.03–1.11× (three alternations, session 19).
//! The price: freed memory stays mapped, so the process keeps its high-water mark (about
//! 1.1 GiB after DISK at 960×540) instead of shrinking between keyframes.

/// `mi_option_purge_delay`, the 16th entry of `mi_option_e` in mimalloc's `mimalloc.h` (v3, as
/// libmimalloc-sys 0.1.49 builds it; the crate names no constant for it).
const PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// Keep freed memory mapped for reuse (mimalloc's `purge_delay = -1`) unless the environment
/// sets `MIMALLOC_PURGE_DELAY`, which then wins. Call once at the start of a binary whose global
/// allocator is `mimalloc::MiMalloc`; elsewhere it changes nothing.
pub fn keep_freed_memory() {
    if std::env::var_os("MIMALLOC_PURGE_DELAY").is_some() {
        return;
    }
    // SAFETY: `mi_option_set` stores an integer in mimalloc's option table; any option index
    // and value are valid arguments, and it may be called at any time from any thread.
    unsafe { libmimalloc_sys::mi_option_set(PURGE_DELAY, -1) };
}

/// The current purge delay in milliseconds (`-1`: never).
// `c_long` is `i64` here and `i32` on Windows.
#[allow(clippy::useless_conversion)]
pub fn purge_delay_ms() -> i64 {
    // SAFETY: reads mimalloc's option table (initialising it on first use); no preconditions.
    i64::from(unsafe { libmimalloc_sys::mi_option_get(PURGE_DELAY) })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Index 15 is the purge delay: its default is v3's 1000 ms (`options.c`; or the
    /// environment's value), and setting it reads back.
    #[test]
    fn the_option_is_the_purge_delay() {
        match std::env::var("MIMALLOC_PURGE_DELAY") {
            Ok(v) => assert_eq!(purge_delay_ms().to_string(), v),
            Err(_) => {
                assert_eq!(purge_delay_ms(), 1000);
                keep_freed_memory();
                assert_eq!(purge_delay_ms(), -1);
            }
        }
    }
}
