//! The iso crate's only `unsafe`: large zeroed buffers that ask Linux for transparent huge pages.
//!
//! A mesh in memory is filled in parallel into buffers allocated zeroed (fresh pages no one has
//! touched). With 4 KiB pages the first touch of each is a page fault: on Marschner–Lobb 512³
//! (2 M vertices with normals, 4 M triangles: 96 MB) 27 000 faults per extraction, most of the
//! merge's time. With `MADV_HUGEPAGE` on the untouched range the kernel maps 2 MiB pages where it
//! can (when `/sys/kernel/mm/transparent_hugepage/enabled` is `madvise` or `always`): 2 900 faults,
//! merge 0.06–0.09 s → 0.03–0.05 s, one thread's whole extraction 0.39 → 0.34 s (measured
//! 2026-12-24 on a 2-core EPYC). The advice is a hint: it changes no byte, and where the kernel has
//! no huge pages to give, the buffer is an ordinary one.
#![allow(unsafe_code)]

/// Buffers below this are left to ordinary pages (a huge page would mostly be waste).
const HUGE_FROM: usize = 4 << 20;

/// `vec![zero; n]` (`zero` all-zero bits, so the allocator hands out fresh zeroed pages), with
/// transparent huge pages asked for when it is large.
pub(crate) fn zeroed_vec<T: Copy>(n: usize, zero: T) -> Vec<T> {
    let mut v = vec![zero; n];
    advise_huge(&mut v);
    v
}

#[cfg(any(target_os = "linux", target_os = "android"))]
fn advise_huge<T>(v: &mut [T]) {
    let bytes = std::mem::size_of_val(v);
    if bytes < HUGE_FROM {
        return;
    }
    const PAGE: usize = 4096;
    let start = v.as_mut_ptr() as usize;
    // Whole pages inside the buffer only, so the advice covers no one else's memory.
    let lo = start.div_ceil(PAGE) * PAGE;
    let hi = (start + bytes) / PAGE * PAGE;
    if hi > lo {
        // SAFETY: [lo, hi) lies inside `v`'s allocation, which this function borrows mutably;
        // MADV_HUGEPAGE only sets a flag on the mapping and never changes its contents, and a
        // failure (an older kernel, huge pages disabled) leaves ordinary pages, so it is ignored.
        unsafe {
            libc::madvise(lo as *mut libc::c_void, hi - lo, libc::MADV_HUGEPAGE);
        }
    }
}

#[cfg(not(any(target_os = "linux", target_os = "android")))]
fn advise_huge<T>(_: &mut [T]) {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zeroed_buffers_are_zero_and_writable_large_or_small() {
        for n in [0, 1, 1000, (HUGE_FROM / 12) + 4097, 3 << 20] {
            let mut v = zeroed_vec(n, [0.0f32; 3]);
            assert_eq!(v.len(), n);
            assert!(v.iter().all(|x| *x == [0.0; 3]));
            for (i, x) in v.iter_mut().enumerate().step_by(1009) {
                *x = [i as f32; 3];
            }
            assert!(
                v.iter()
                    .enumerate()
                    .step_by(1009)
                    .all(|(i, x)| *x == [i as f32; 3])
            );
        }
    }
}
