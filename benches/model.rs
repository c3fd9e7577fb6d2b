//! Benchmark of the model crate (written with it).
fn main() {}
