//! The commands of the `tetrad` binary: one module per command, each with its clap arguments
//! and its body; the helpers several commands share live in [`common`].

pub mod bench;
pub mod common;
pub mod compare_noise;
pub mod control;
pub mod denoise;
pub mod evaluate;
pub mod figure;
pub mod headroom;
pub mod learned;
pub mod quickstart;
pub mod simulate;
pub mod sweep;
pub mod tune;
