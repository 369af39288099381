//! The validation of the numbers a user gives on the command line beyond a scene's (those are
//! `brickvol_render::limits` (the frame layer's), applied by `Scene::resolve`): thread counts, memory sizes in MiB,
//! repetitions. Each check names the flag, says the limit and why, and is done before anything is
//! allocated or started.

use anyhow::{Result, bail};

pub use brickvol_render::limits::num;

/// The most frames or runs one command repeats (`--frames`, `--repeat`).
pub const MAX_REPEAT: usize = 1000;
/// Where a number came from, for messages: the flag when it was given, else the scene key.
pub fn source(flag: &str, given: bool, key: &str) -> String {
    if given {
        flag.to_string()
    } else {
        format!("the scene's \"{key}\"")
    }
}

/// A thread count for `flag`: 1 to [`brickvol_store::MAX_THREADS`].
pub fn threads(flag: &str, n: usize) -> Result<usize> {
    if brickvol_store::check_threads(n, "threads").is_err() {
        bail!(
            "{flag} {n}: give 1 to {} threads (this machine has {} cores; more threads than \
             cores only add memory)",
            brickvol_store::MAX_THREADS,
            cores()
        );
    }
    Ok(n)
}

/// The cores of this machine.
pub fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
}

/// A size in MiB for `flag`, in bytes: at least 1 MiB and without overflow.
pub fn mib(flag: &str, n: u64) -> Result<u64> {
    match n.checked_mul(1 << 20) {
        Some(b) if b > 0 => Ok(b),
        _ => bail!(
            "{flag} {n}: give a positive number of MiB (at most {})",
            u64::MAX >> 20
        ),
    }
}

/// A repetition count (`--frames`, `--repeat`): 1 to [`MAX_REPEAT`].
pub fn repeat(flag: &str, n: usize) -> Result<usize> {
    if !(1..=MAX_REPEAT).contains(&n) {
        bail!("{flag} {n}: give a count ≥ 1 (at most {MAX_REPEAT})");
    }
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_refuse_with_the_limit_named() {
        assert!(threads("--threads", 0).is_err());
        assert!(threads("--threads", usize::MAX).is_err());
        assert_eq!(threads("--threads", 4).unwrap(), 4);
        assert!(mib("--cache", 0).is_err());
        let e = mib("--cache", 17592186044416).unwrap_err().to_string();
        assert!(e.contains("--cache 17592186044416"), "{e}");
        assert_eq!(mib("--cache", 2).unwrap(), 2 << 20);
        assert!(repeat("--frames", 0).is_err() && repeat("--frames", 1001).is_err());
    }
}
