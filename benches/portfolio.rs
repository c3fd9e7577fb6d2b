//! Benchmark of the portfolio crate (written with it).
fn main() {}
