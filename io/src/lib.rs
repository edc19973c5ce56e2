//! # tetrad-io
//!
//! Frame and matrix I/O (work in progress).
#![warn(missing_docs)]
