//! What the GPU test files share: the adapters to test on, and one test at a time.

use std::sync::Mutex;

use brickvol_gpu::device::backend_name;
use brickvol_gpu::{AdapterSummary, Gpu, GpuOptions, list_adapters};

/// One GPU test at a time: the software adapters share the machine's cores, and GL contexts
/// are happier unshared.
pub static SERIAL: Mutex<()> = Mutex::new(());

/// The adapters to test on, each with the options that open it. Empty: skipped (or, under
/// `CI=true`, a failure naming the fix).
pub fn adapters(test: &str) -> Vec<(AdapterSummary, GpuOptions)> {
    let all = list_adapters(&GpuOptions::default());
    if all.is_empty() {
        let why = Gpu::new(&GpuOptions::default())
            .err()
            .map_or_else(|| "no adapter".to_owned(), |e| e.to_string());
        if std::env::var("CI").is_ok_and(|v| v == "true") {
            panic!("{test}: {why}");
        }
        eprintln!("{test}: skipped, {why}");
        return Vec::new();
    }
    all.into_iter()
        .map(|a| {
            let options = GpuOptions {
                backends: Some(a.backend.into()),
                adapter: Some(format!("{}:{}", backend_name(a.backend), a.name)),
            };
            (a, options)
        })
        .collect()
}
