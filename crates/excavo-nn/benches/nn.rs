//! Benchmarks of excavo-nn (filled in below).
fn main() {}
