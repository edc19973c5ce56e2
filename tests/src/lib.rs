//! Cross-crate integration tests live in `tests/`. The Rust examples of the README and of the
//! user guide's library page (`docs/library.md`) are compiled and run as doc tests here.

#[cfg(doctest)]
#[doc = include_str!("../../README.md")]
pub struct ReadmeDoctests;

#[cfg(doctest)]
#[doc = include_str!("../../docs/library.md")]
pub struct LibraryDoctests;
