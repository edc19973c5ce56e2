//! Which code made a result: every result file (`simulate`, `evaluate`, `quickstart`, sweep
//! runs and merged results, the experiments' JSON) carries a `tetrad` key with the tool's
//! version and the commit it was built from ([`tool`]), so that a result can be traced to its
//! code. The commit is the checkout's `HEAD` when the crate was built (`unknown` outside a git
//! checkout); edits not yet committed are not marked.

/// The key every result JSON carries.
pub const KEY: &str = "tetrad";

/// The tool's version (the workspace's `version`).
pub const VERSION: &str = env!("CARGO_PKG_VERSION");

/// The commit the crate was built from, or `unknown`.
pub const COMMIT: &str = env!("TETRAD_COMMIT");

/// `{"version": VERSION, "commit": COMMIT}`.
pub fn tool() -> serde_json::Value {
    serde_json::json!({ "version": VERSION, "commit": COMMIT })
}

/// `doc` with the [`KEY`] entry set to [`tool`] (an object; anything else is returned as it is).
pub fn stamp(mut doc: serde_json::Value) -> serde_json::Value {
    if let Some(m) = doc.as_object_mut() {
        m.insert(KEY.to_string(), tool());
    }
    doc
}

/// `VERSION (commit COMMIT)`, for `tetrad --version`.
pub const LONG_VERSION: &str = concat!(
    env!("CARGO_PKG_VERSION"),
    " (commit ",
    env!("TETRAD_COMMIT"),
    ")"
);

#[cfg(test)]
mod tests {
    #[test]
    fn stamps_objects_only() {
        let d = super::stamp(serde_json::json!({"a": 1}));
        assert_eq!(d["tetrad"]["version"], super::VERSION);
        assert!(!d["tetrad"]["commit"].as_str().unwrap().is_empty());
        assert_eq!(super::stamp(serde_json::json!([1])), serde_json::json!([1]));
    }
}
