//! Benchmark of the locomotion crate (written with it).
fn main() {}
