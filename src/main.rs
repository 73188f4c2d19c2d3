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
