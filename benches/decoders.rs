//! Benchmark of the decoders crate (written with it).
fn main() {}
