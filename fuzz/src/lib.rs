//! The fuzz targets' properties ([`checks`]), one function per target, shared by
//! the cargo-fuzz binaries in `fuzz_targets/` and the corpus test of the main
//! crate (`tests/it/fuzz_corpus.rs`).
pub mod checks;
