//! End-to-end tests of the `brickvol` CLI: one test binary, one module per area. Every test runs
//! the real binary (see [`common::bin`] for how it is found) on small volumes in its own temp dir.

mod bad_input;
mod bench_flags;
mod build_flags;
mod build_output;
mod common;
mod contour;
mod crash;
mod demo;
mod errors;
mod gpu;
mod histogram;
mod hostile;
mod info;
mod iso;
mod memory;
mod memory_budgets;
mod open;
mod outputs;
mod render;
mod roundtrip;
mod safety;
mod slice;
mod synthetic;
mod verify;
mod view;
