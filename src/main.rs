use std::alloc::{GlobalAlloc, Layout, System};

#[global_allocator]
static ALLOCATOR: HugePages = HugePages;

fn main() {
    return_freed_arrays_to_the_system();
    std::process::exit(grainbreak::cli::main());
}

/// glibc raises its mmap threshold (up to 32 MiB) each time a large block is freed, after which
/// the per-step arrays of a big sample (8–48 MiB each at a million grains, reallocated at every
/// Verlet rebuild) come from the heap, where freed blocks stay resident. A fixed threshold of
/// 128 KiB keeps them in their own mappings, returned to the system when freed: peak memory at
/// 90,000 grains fell from 108 to 75 MiB (measured with `/usr/bin/time -v grainbreak bench
/// --tiles 3`).
fn return_freed_arrays_to_the_system() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets an allocator parameter; called before any thread starts.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 128 * 1024);
    }
}

/// The system allocator, with every block of at least [`HUGE_MIN`] bytes marked for
/// transparent huge pages (2 MiB), where the kernel gives them only to regions asked for
/// (`/sys/kernel/mm/transparent_hugepage/enabled` at `madvise`, as on Debian). A million
/// grains' arrays span 130,000 pages of 4 KiB, far more than a core's TLB holds, and the
/// fresh arrays of each Verlet rebuild fault once per page at their first touch. With huge
/// pages the million-grain bench ran 2.6 % faster, most of it in the rebuilds
/// (docs/performance.md, section 3). The results are the same bits: only the pages change.
struct HugePages;

/// Blocks smaller than this are left as they come: at most one 2 MiB page fits in them.
#[cfg_attr(not(target_os = "linux"), allow(dead_code))]
const HUGE_MIN: usize = 4 << 20;

/// Bytes of a huge page on x86-64 and arm64 Linux with 4 KiB base pages.
#[cfg_attr(not(target_os = "linux"), allow(dead_code))]
const HUGE: usize = 2 << 20;

/// The whole huge pages inside the block of `size` bytes at address `p`, as `(start, end)`
/// addresses; `None` for a block under [`HUGE_MIN`] or one that holds no whole huge page.
#[cfg_attr(not(target_os = "linux"), allow(dead_code))]
fn huge_range(p: usize, size: usize) -> Option<(usize, usize)> {
    let start = p.next_multiple_of(HUGE);
    let end = (p + size) & !(HUGE - 1);
    (p != 0 && size >= HUGE_MIN && end > start).then_some((start, end))
}

/// Asks for huge pages over [`huge_range`] of the block at `p` (a hint: a failure, or a kernel
/// without them, leaves the block on small pages).
fn advise_huge_pages(p: *mut u8, size: usize) {
    #[cfg(target_os = "linux")]
    if let Some((start, end)) = huge_range(p as usize, size) {
        // SAFETY: the range lies inside the block just allocated; madvise with MADV_HUGEPAGE
        // changes how its pages are backed, never their contents. A failure (a kernel without
        // huge pages) sets errno, which the allocator's caller may be about to read: it is put
        // back.
        unsafe {
            let errno = *libc::__errno_location();
            libc::madvise(start as *mut libc::c_void, end - start, libc::MADV_HUGEPAGE);
            *libc::__errno_location() = errno;
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = (p, size);
}

// SAFETY: every call is the system allocator's own; the advice changes no contents.
unsafe impl GlobalAlloc for HugePages {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: the caller's contract, passed on.
        let p = unsafe { System.alloc(layout) };
        advise_huge_pages(p, layout.size());
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        // SAFETY: the caller's contract, passed on.
        let p = unsafe { System.alloc_zeroed(layout) };
        advise_huge_pages(p, layout.size());
        p
    }

    unsafe fn dealloc(&self, p: *mut u8, layout: Layout) {
        // SAFETY: the caller's contract, passed on.
        unsafe { System.dealloc(p, layout) }
    }

    unsafe fn realloc(&self, p: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: the caller's contract, passed on.
        let q = unsafe { System.realloc(p, layout, new_size) };
        advise_huge_pages(q, new_size);
        q
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn huge_pages_are_asked_for_only_whole_and_inside_large_blocks() {
        // A block of 5 MiB starting 1 MiB past a huge page holds the two pages after it.
        let p = 7 * HUGE + (1 << 20);
        assert_eq!(huge_range(p, 5 << 20), Some((8 * HUGE, 10 * HUGE)));
        // Aligned at both ends: all of it.
        assert_eq!(huge_range(4 * HUGE, 3 * HUGE), Some((4 * HUGE, 7 * HUGE)));
        // Under 4 MiB, or a null block: nothing.
        assert_eq!(huge_range(4 * HUGE, HUGE_MIN - 1), None);
        assert_eq!(huge_range(0, 8 * HUGE), None);
        // 4 MiB off the alignment: the one whole page inside.
        assert_eq!(huge_range(HUGE + 1, HUGE_MIN), Some((2 * HUGE, 3 * HUGE)));
    }

    #[test]
    fn large_blocks_keep_their_contents_through_growth() {
        let mut v: Vec<u64> = (0..(1u64 << 20)).collect();
        v.extend(0..(1u64 << 20));
        assert_eq!(v[(1 << 20) - 1], (1 << 20) - 1);
        assert_eq!(v[(2 << 20) - 1], (1 << 20) - 1);
        let z = vec![0u8; 16 << 20];
        assert!(z.iter().all(|&b| b == 0));
    }
}
