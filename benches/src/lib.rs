//! Benchmarks only: see `stages.rs`.
