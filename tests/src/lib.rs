//! Cross-crate integration tests live in `tests/`. The README's Rust example is compiled and run
//! as a doc test here.

#[cfg(doctest)]
#[doc = include_str!("../../README.md")]
pub struct ReadmeDoctests;
