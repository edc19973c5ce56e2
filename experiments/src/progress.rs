//! How a study reports its progress: the caller's [`Progress`] (the CLI draws progress bars),
//! or [`Silent`]. A study calls [`Progress::stage`] as each stage starts and counts within it.

/// A sink for a study's progress. Every method has a default that does nothing.
pub trait Progress: Sync {
    /// A new stage of `len` items (0: not known yet) starts, labelled `label`.
    fn stage(&self, label: &str, len: u64) {
        let _ = (label, len);
    }
    /// The current stage's length became known.
    fn set_length(&self, len: u64) {
        let _ = len;
    }
    /// `pos` items of the current stage are done.
    fn set_position(&self, pos: u64) {
        let _ = pos;
    }
    /// What the current stage is working on now.
    fn message(&self, msg: &str) {
        let _ = msg;
    }
    /// One more item of the current stage is done.
    fn inc(&self) {}
    /// The current stage is over.
    fn finish(&self) {}
    /// A line for the user (a stage's result).
    fn note(&self, line: &str) {
        let _ = line;
    }
}

/// No progress reported.
#[derive(Clone, Copy, Debug, Default)]
pub struct Silent;

impl Progress for Silent {}
