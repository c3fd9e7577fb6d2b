//! `pbs`: the command line of the framework.
fn main() {}
