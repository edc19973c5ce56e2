//! SLURM job-array scripts for sweeps.
//!
//! `tetrad sweep slurm GRID.toml --out DIR --shards N ...` splits a sweep over a SLURM job
//! array: the array has `N` tasks, task `i` (`$SLURM_ARRAY_TASK_ID`, 0-based) runs
//! `tetrad sweep run GRID.toml --out DIR --shard i/N`, i.e. the unique runs whose index in the
//! hash order is `i` modulo `N`. A second job, submitted with `--dependency=afterany:ARRAY`,
//! runs `tetrad sweep merge DIR` once every array task has ended, successfully or not. The merge
//! therefore always runs: when a task failed or was killed (time limit, node failure), the merge
//! job fails and lists the missing and failed points by name in its log and in
//! `DIR/summary.md`. Runs are cached by hash, so resubmitting the same scripts (or
//! `sbatch --array=3 DIR/slurm/sweep.sbatch` for one shard) only runs what is missing.
//!
//! [`write_scripts`] writes the two scripts, `DIR/slurm/sweep.sbatch` and
//! `DIR/slurm/merge.sbatch`; [`submit`] submits them with `sbatch --parsable`. They are plain
//! bash scripts and can also be submitted, edited or inspected by hand:
//!
//! ```text
//! id=$(sbatch --parsable DIR/slurm/sweep.sbatch)
//! sbatch --dependency=afterany:${id%%;*} DIR/slurm/merge.sbatch
//! ```
//!
//! The logs go to `DIR/slurm/<job-name>-<array job id>_<task>.out` and
//! `DIR/slurm/<job-name>-merge-<job id>.out`.
//!
//! # On a real cluster
//!
//! - **Shared filesystem.** `DIR` (the output folder) and `RUNS` (`--runs`, default `DIR/runs`)
//!   must be on a filesystem that the submit host and every compute node see under the same
//!   absolute path (the scripts contain absolute paths): the tasks write their runs there and
//!   the merge job reads them all. Node-local `/tmp` does not work.
//! - **The binary.** The scripts call the `tetrad` executable by the absolute path it had when
//!   the scripts were written. That path must exist on the compute nodes (a shared home or
//!   project directory, not a node-local build), and the binary must run there (same CPU
//!   family and libc as the build host; build with `--release`).
//! - **Partition and time.** `--partition P` and `--time T` are passed through as
//!   `#SBATCH --partition`/`--time` (T in SLURM's format: `MM`, `MM:SS`, `HH:MM:SS`, `D-HH`,
//!   `D-HH:MM`, `D-HH:MM:SS`, `INFINITE`). Without them the cluster's defaults apply, which on many clusters
//!   is a short time limit: one task runs about `runs / shards` runs with `--jobs` threads, so
//!   size `--time` from the `ms_per_step` of a short local sweep. A task that hits its limit
//!   keeps the runs it finished; resubmit to finish the rest.
//! - **Array size and throttle.** `--shards N` is the array size (SLURM's default
//!   `MaxArraySize` allows at most 1001 tasks); `--array-max M` adds the `%M` throttle so at
//!   most `M` tasks run at once (be kind to a shared queue). `--jobs J` is both
//!   `--cpus-per-task` and the thread count of each task.
//!   The merge job asks for the same partition and time limit, one CPU.
//! - **Environment.** `sbatch` exports the submitting shell's environment by default; the
//!   scripts need nothing from it (SLURM itself sets `SLURM_ARRAY_TASK_ID`).
//! - **Paths.** In the bash body every path is single-quoted, so spaces, quotes and `$` are
//!   safe; in the `#SBATCH` lines a value with spaces, quotes or `#` is double-quoted and a `%`
//!   of the output folder is written `%%`. A path with a line break, and an output folder with
//!   a backslash (sbatch would ignore the `%x`/`%A`/`%a` of the log names), are refused.

use std::ffi::OsStr;
use std::fmt::Write as _;
use std::io;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The options of `tetrad sweep slurm`: what the array and merge scripts run, and the `#SBATCH`
/// resources they ask for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SlurmOptions {
    /// Absolute path of the `tetrad` executable (visible on the compute nodes).
    pub binary: PathBuf,
    /// Absolute path of the grid file (`GRID.toml`).
    pub grid: PathBuf,
    /// Absolute path of the sweep's output folder (`--out`, on a shared filesystem).
    pub out: PathBuf,
    /// The run cache (`--runs`); `None`: the default `OUT/runs`.
    pub runs: Option<PathBuf>,
    /// The grid scale (`--scale quick|paper`); `None`: the grid's top level.
    pub scale: Option<String>,
    /// Number of array tasks (shards), at least 1.
    pub shards: usize,
    /// Threads per task (`tetrad sweep run --jobs`, and `sbatch --cpus-per-task`), at least 1.
    pub jobs: usize,
    /// SLURM partition (`--partition`); `None`: the cluster's default.
    pub partition: Option<String>,
    /// Time limit of each task (`--time`, e.g. `"01:00:00"`); `None`: the partition's default.
    pub time: Option<String>,
    /// At most this many array tasks at once (the `%M` of `--array=0-(N-1)%M`).
    pub array_max: Option<usize>,
    /// Job name of both jobs (`--job-name`; `%x` in the log names).
    pub job_name: String,
}

/// Errors of the SLURM scripts and their submission.
#[derive(Debug, thiserror::Error)]
pub enum SlurmError {
    /// A count option (`--shards`, `--jobs`, `--array-max`) is below 1.
    #[error("{option} must be at least 1 (got {value})")]
    TooSmall {
        /// The option, as on the command line.
        option: &'static str,
        /// The value given.
        value: usize,
    },
    /// An option's value cannot be used (empty, bad format, characters a script cannot hold).
    #[error("invalid {option} {value:?}: {reason}")]
    Invalid {
        /// The option, as on the command line.
        option: &'static str,
        /// The value given.
        value: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A path that the scripts need as an absolute path is relative.
    #[error(
        "{option} must be an absolute path (the scripts run on other nodes, from another \
         directory), got {path:?}"
    )]
    RelativePath {
        /// The option (or `the tetrad binary`).
        option: &'static str,
        /// The path given.
        path: PathBuf,
    },
    /// Creating `OUT/slurm` or writing a script failed.
    #[error("could not write {path:?}: {source}")]
    Write {
        /// The file or folder.
        path: PathBuf,
        /// The cause.
        #[source]
        source: io::Error,
    },
    /// `sbatch` is not on `PATH`.
    #[error(
        "sbatch not found on PATH: run this on a SLURM submit host, or submit the scripts \
         there by hand"
    )]
    SbatchNotFound,
    /// `sbatch` could not be started.
    #[error("could not run sbatch: {0}")]
    Spawn(#[source] io::Error),
    /// `sbatch` exited with a failure.
    #[error("sbatch {script:?} failed ({status}): {stderr}")]
    SbatchFailed {
        /// The script submitted.
        script: PathBuf,
        /// The exit status.
        status: String,
        /// What sbatch printed on stderr.
        stderr: String,
    },
    /// The job array was submitted, the merge job was not.
    #[error(
        "the job array {array_id} was submitted but the merge job was not: {source}; submit it \
         with `sbatch --dependency=afterany:{array_id} {merge:?}`"
    )]
    MergeNotSubmitted {
        /// The id of the submitted job array.
        array_id: String,
        /// The merge script.
        merge: PathBuf,
        /// Why its submission failed.
        #[source]
        source: Box<SlurmError>,
    },
    /// `sbatch --parsable` succeeded but printed no job id.
    #[error("sbatch {script:?} printed no job id (stdout {stdout:?}, stderr {stderr:?})")]
    NoJobId {
        /// The script submitted.
        script: PathBuf,
        /// What sbatch printed on stdout.
        stdout: String,
        /// What sbatch printed on stderr.
        stderr: String,
    },
}

impl SlurmOptions {
    /// Checks the options: counts at least 1, absolute UTF-8 paths without line breaks, a
    /// SLURM time format, a non-empty job name and partition. [`write_scripts`] calls it;
    /// [`array_script`] and [`merge_script`] assume it passed.
    pub fn validate(&self) -> Result<(), SlurmError> {
        for (option, value) in [("--shards", self.shards), ("--jobs", self.jobs)] {
            if value < 1 {
                return Err(SlurmError::TooSmall { option, value });
            }
        }
        if let Some(value) = self.array_max
            && value < 1
        {
            return Err(SlurmError::TooSmall {
                option: "--array-max",
                value,
            });
        }
        check_path("the tetrad binary", &self.binary)?;
        check_path("GRID", &self.grid)?;
        check_path("--out", &self.out)?;
        if self.out.to_string_lossy().contains('\\') {
            return Err(invalid(
                "--out",
                &self.out.to_string_lossy(),
                "a backslash in the output path turns off sbatch's %x/%A/%a log name patterns",
            ));
        }
        if let Some(runs) = &self.runs {
            check_path("--runs", runs)?;
        }
        if let Some(scale) = &self.scale {
            check_word("--scale", scale)?;
        }
        if let Some(partition) = &self.partition {
            check_word("--partition", partition)?;
        }
        if let Some(time) = &self.time {
            check_time(time)?;
        }
        if self.job_name.is_empty() || self.job_name.chars().any(char::is_control) {
            return Err(invalid(
                "--job-name",
                &self.job_name,
                "the job name must be non-empty, on one line, without control characters",
            ));
        }
        Ok(())
    }
}

fn invalid(option: &'static str, value: &str, reason: &str) -> SlurmError {
    SlurmError::Invalid {
        option,
        value: value.to_string(),
        reason: reason.to_string(),
    }
}

fn check_path(option: &'static str, path: &Path) -> Result<(), SlurmError> {
    let Some(text) = path.to_str() else {
        return Err(invalid(
            option,
            &path.to_string_lossy(),
            "the path is not valid UTF-8",
        ));
    };
    if text.contains(['\n', '\r', '\0']) {
        return Err(invalid(option, text, "the path contains a line break"));
    }
    if !path.is_absolute() {
        return Err(SlurmError::RelativePath {
            option,
            path: path.to_path_buf(),
        });
    }
    Ok(())
}

/// A value that must be non-empty and on one line, without whitespace.
fn check_word(option: &'static str, value: &str) -> Result<(), SlurmError> {
    if value.is_empty() {
        return Err(invalid(option, value, "it is empty"));
    }
    if value.chars().any(|c| c.is_whitespace() || c.is_control()) {
        return Err(invalid(
            option,
            value,
            "it contains whitespace or control characters",
        ));
    }
    Ok(())
}

/// SLURM's time formats: `MM`, `MM:SS`, `HH:MM:SS`, `D-HH`, `D-HH:MM`, `D-HH:MM:SS`, or
/// `INFINITE`/`UNLIMITED`.
fn check_time(time: &str) -> Result<(), SlurmError> {
    const FORMATS: &str = "expected MM, MM:SS, HH:MM:SS, D-HH, D-HH:MM, D-HH:MM:SS or INFINITE \
                           (e.g. 01:00:00)";
    let bad = |reason: &str| invalid("--time", time, reason);
    if time.is_empty() {
        return Err(bad(&format!("it is empty; {FORMATS}")));
    }
    if time.eq_ignore_ascii_case("infinite") || time.eq_ignore_ascii_case("unlimited") {
        return Ok(());
    }
    let numbers = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    let (days, clock) = match time.split_once('-') {
        Some((days, clock)) => (Some(days), clock),
        None => (None, time),
    };
    let fields: Vec<&str> = clock.split(':').collect();
    let fields_ok = fields.iter().all(|f| numbers(f))
        && match days {
            Some(d) => numbers(d) && (1..=3).contains(&fields.len()),
            None => (1..=3).contains(&fields.len()),
        };
    if !fields_ok {
        return Err(bad(FORMATS));
    }
    let zero = |s: &str| s.bytes().all(|b| b == b'0');
    if fields.iter().all(|f| zero(f)) && days.is_none_or(zero) {
        return Err(bad("a zero time limit would never let a task run"));
    }
    Ok(())
}

/// Quotes `s` as one bash word: single quotes, with each `'` written as `'\''`. Safe for any
/// text (spaces, quotes, `$`, backquotes, globs); an empty string gives `''`.
pub fn shell_quote(s: &str) -> String {
    let safe = !s.is_empty()
        && s.bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"/._-+,:=@%".contains(&b));
    if safe {
        return s.to_string();
    }
    let mut quoted = String::with_capacity(s.len() + 2);
    quoted.push('\'');
    for c in s.chars() {
        if c == '\'' {
            quoted.push_str("'\\''");
        } else {
            quoted.push(c);
        }
    }
    quoted.push('\'');
    quoted
}

/// Quotes a value for an `#SBATCH --option=VALUE` line. sbatch splits these lines on
/// whitespace, an unquoted `#` starts a comment, and (in SLURM 22.05) a backslash escapes only
/// inside quotes; so a value with any of these characters is written in double quotes, with
/// `"` and `\` backslash-escaped. Line breaks cannot be written ([`SlurmOptions::validate`]
/// rejects them).
fn sbatch_arg(value: &str) -> String {
    let plain = !value.is_empty()
        && !value
            .chars()
            .any(|c| c.is_whitespace() || matches!(c, '"' | '\'' | '\\' | '#'));
    if plain {
        return value.to_string();
    }
    let mut quoted = String::with_capacity(value.len() + 2);
    quoted.push('"');
    for c in value.chars() {
        if matches!(c, '"' | '\\') {
            quoted.push('\\');
        }
        quoted.push(c);
    }
    quoted.push('"');
    quoted
}

/// An sbatch filename pattern for the folder `dir`: a literal `%` is `%%`.
fn sbatch_pattern_dir(dir: &Path) -> String {
    dir.to_string_lossy().replace('%', "%%")
}

fn text(path: &Path) -> String {
    path.to_string_lossy().into_owned()
}

/// The `#SBATCH` header shared by both scripts.
fn header(options: &SlurmOptions, script: &mut String, log_name: &str) {
    let out_dir = options.out.join("slurm");
    let _ = writeln!(script, "#!/bin/bash");
    let _ = writeln!(
        script,
        "#SBATCH --job-name={}",
        sbatch_arg(&options.job_name)
    );
    let _ = writeln!(
        script,
        "#SBATCH --output={}",
        sbatch_arg(&format!("{}/{log_name}", sbatch_pattern_dir(&out_dir)))
    );
    if let Some(partition) = &options.partition {
        let _ = writeln!(script, "#SBATCH --partition={}", sbatch_arg(partition));
    }
    if let Some(time) = &options.time {
        let _ = writeln!(script, "#SBATCH --time={}", sbatch_arg(time));
    }
}

/// The paths as bash variables, so the command lines below read plainly.
fn variables(options: &SlurmOptions, script: &mut String) {
    let _ = writeln!(script, "set -euo pipefail");
    let _ = writeln!(script, "BINARY={}", shell_quote(&text(&options.binary)));
    let _ = writeln!(script, "GRID={}", shell_quote(&text(&options.grid)));
    let _ = writeln!(script, "OUT={}", shell_quote(&text(&options.out)));
    if let Some(runs) = &options.runs {
        let _ = writeln!(script, "RUNS={}", shell_quote(&text(runs)));
    }
}

/// The job-array script (`OUT/slurm/sweep.sbatch`): `--array=0-(N-1)[%M]`, one task per shard,
/// task `i` running `tetrad sweep run GRID --out OUT ... --shard i/N`. Assumes
/// [`SlurmOptions::validate`] passed.
pub fn array_script(options: &SlurmOptions) -> String {
    let n = options.shards;
    let mut script = String::new();
    header(options, &mut script, "%x-%A_%a.out");
    let throttle = options
        .array_max
        .map(|m| format!("%{m}"))
        .unwrap_or_default();
    let _ = writeln!(
        script,
        "#SBATCH --array=0-{}{throttle}",
        n.saturating_sub(1)
    );
    let _ = writeln!(script, "#SBATCH --ntasks=1");
    let _ = writeln!(script, "#SBATCH --cpus-per-task={}", options.jobs);
    let _ = writeln!(
        script,
        "# Written by `tetrad sweep slurm`: task i of this array runs shard i/{n} of the sweep;"
    );
    let _ = writeln!(
        script,
        "# merge.sbatch (submitted with --dependency=afterany on this array) merges them."
    );
    variables(options, &mut script);
    let mut command = String::from("\"$BINARY\" sweep run \"$GRID\" --out \"$OUT\"");
    if let Some(scale) = &options.scale {
        let _ = write!(command, " --scale {}", shell_quote(scale));
    }
    if options.runs.is_some() {
        command.push_str(" --runs \"$RUNS\"");
    }
    let _ = write!(
        command,
        " --jobs {} --shard \"$SLURM_ARRAY_TASK_ID/{n}\"",
        options.jobs
    );
    let _ = writeln!(script, "{command}");
    script
}

/// The merge script (`OUT/slurm/merge.sbatch`): `tetrad sweep merge OUT [--runs RUNS]`, one
/// task on one CPU. Assumes [`SlurmOptions::validate`] passed.
pub fn merge_script(options: &SlurmOptions) -> String {
    let mut script = String::new();
    header(options, &mut script, "%x-merge-%j.out");
    let _ = writeln!(script, "#SBATCH --ntasks=1");
    let _ = writeln!(script, "#SBATCH --cpus-per-task=1");
    let _ = writeln!(
        script,
        "# Written by `tetrad sweep slurm`: merges the shards of sweep.sbatch (run it after the"
    );
    let _ = writeln!(
        script,
        "# array with --dependency=afterany:ARRAY_ID); fails, naming them, if points are missing."
    );
    variables(options, &mut script);
    let mut command = String::from("\"$BINARY\" sweep merge \"$OUT\"");
    if options.runs.is_some() {
        command.push_str(" --runs \"$RUNS\"");
    }
    let _ = writeln!(script, "{command}");
    script
}

/// Validates the options, creates `OUT/slurm` and writes `OUT/slurm/sweep.sbatch` (the array)
/// and `OUT/slurm/merge.sbatch` atomically; returns their paths (array, merge).
pub fn write_scripts(options: &SlurmOptions) -> Result<(PathBuf, PathBuf), SlurmError> {
    options.validate()?;
    let dir = options.out.join("slurm");
    std::fs::create_dir_all(&dir).map_err(|source| SlurmError::Write {
        path: dir.clone(),
        source,
    })?;
    let array = dir.join("sweep.sbatch");
    let merge = dir.join("merge.sbatch");
    for (path, script) in [
        (&array, array_script(options)),
        (&merge, merge_script(options)),
    ] {
        tetrad_io::write_bytes_atomic(path, script.as_bytes()).map_err(|source| {
            SlurmError::Write {
                path: path.clone(),
                source,
            }
        })?;
    }
    Ok((array, merge))
}

/// Runs `sbatch --parsable [extra...] SCRIPT` and returns the job id (without the `;cluster`
/// suffix that federated clusters add).
fn sbatch(extra: &[&OsStr], script: &Path) -> Result<String, SlurmError> {
    let output = Command::new("sbatch")
        .arg("--parsable")
        .args(extra)
        .arg(script)
        .output()
        .map_err(|e| match e.kind() {
            io::ErrorKind::NotFound => SlurmError::SbatchNotFound,
            _ => SlurmError::Spawn(e),
        })?;
    let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&output.stderr).trim().to_string();
    if !output.status.success() {
        return Err(SlurmError::SbatchFailed {
            script: script.to_path_buf(),
            status: output.status.to_string(),
            stderr,
        });
    }
    parse_job_id(&stdout).ok_or_else(|| SlurmError::NoJobId {
        script: script.to_path_buf(),
        stdout,
        stderr,
    })
}

/// The job id in `sbatch --parsable`'s output: the last non-empty line (some sites print
/// notices first), without a `;cluster` suffix; `None` unless it is a number.
fn parse_job_id(stdout: &str) -> Option<String> {
    let line = stdout.lines().map(str::trim).rfind(|l| !l.is_empty())?;
    let id = line.split(';').next()?.trim();
    (!id.is_empty() && id.bytes().all(|b| b.is_ascii_digit())).then(|| id.to_string())
}

/// Submits the array script, then the merge script with `--dependency=afterany:ARRAY_ID` (the
/// merge runs once every task has ended, however it ended, and names what is missing); returns
/// the two job ids (array, merge). `sbatch` must be on `PATH` (it reads `SLURM_CONF` and the
/// rest of the environment as usual).
pub fn submit(array: &Path, merge: &Path) -> Result<(String, String), SlurmError> {
    let array_id = sbatch(&[], array)?;
    let dependency = format!("--dependency=afterany:{array_id}");
    let merge_id = sbatch(&[OsStr::new(&dependency)], merge).map_err(|source| {
        SlurmError::MergeNotSubmitted {
            array_id: array_id.clone(),
            merge: merge.to_path_buf(),
            source: Box::new(source),
        }
    })?;
    Ok((array_id, merge_id))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn options() -> SlurmOptions {
        SlurmOptions {
            binary: PathBuf::from("/opt/tetrad/bin/tetrad"),
            grid: PathBuf::from("/home/me/grids/fig4.toml"),
            out: PathBuf::from("/scratch/me/fig4"),
            runs: None,
            scale: None,
            shards: 8,
            jobs: 4,
            partition: None,
            time: None,
            array_max: None,
            job_name: "tetrad-fig4".to_string(),
        }
    }

    fn lines(script: &str) -> Vec<&str> {
        script.lines().collect()
    }

    #[test]
    fn array_script_has_the_range_resources_and_shard() {
        let script = array_script(&options());
        let l = lines(&script);
        assert_eq!(l[0], "#!/bin/bash");
        assert!(l.contains(&"#SBATCH --array=0-7"), "{script}");
        assert!(l.contains(&"#SBATCH --cpus-per-task=4"), "{script}");
        assert!(l.contains(&"#SBATCH --job-name=tetrad-fig4"), "{script}");
        assert!(
            l.contains(&"#SBATCH --output=/scratch/me/fig4/slurm/%x-%A_%a.out"),
            "{script}"
        );
        assert!(!script.contains("--partition"), "{script}");
        assert!(!script.contains("--time"), "{script}");
        assert!(l.contains(&"set -euo pipefail"), "{script}");
        assert!(
            l.contains(
                &"\"$BINARY\" sweep run \"$GRID\" --out \"$OUT\" --jobs 4 --shard \
                  \"$SLURM_ARRAY_TASK_ID/8\""
            ),
            "{script}"
        );
        // All #SBATCH lines come before the first command (sbatch stops reading them there).
        let first_command = l
            .iter()
            .position(|x| !x.starts_with('#'))
            .expect("a command");
        assert!(l[first_command..].iter().all(|x| !x.starts_with("#SBATCH")));
    }

    #[test]
    fn array_script_options() {
        let mut o = options();
        o.shards = 1;
        o.array_max = Some(3);
        o.partition = Some("gpu-long".to_string());
        o.time = Some("1-12:00:00".to_string());
        o.scale = Some("quick".to_string());
        o.runs = Some(PathBuf::from("/scratch/me/cache"));
        let script = array_script(&o);
        let l = lines(&script);
        assert!(l.contains(&"#SBATCH --array=0-0%3"), "{script}");
        assert!(l.contains(&"#SBATCH --partition=gpu-long"), "{script}");
        assert!(l.contains(&"#SBATCH --time=1-12:00:00"), "{script}");
        assert!(l.contains(&"RUNS=/scratch/me/cache"), "{script}");
        assert!(
            l.contains(
                &"\"$BINARY\" sweep run \"$GRID\" --out \"$OUT\" --scale quick --runs \"$RUNS\" \
                  --jobs 4 --shard \"$SLURM_ARRAY_TASK_ID/1\""
            ),
            "{script}"
        );
        o.shards = 100;
        o.array_max = Some(10);
        assert!(array_script(&o).contains("\n#SBATCH --array=0-99%10\n"));
    }

    #[test]
    fn merge_script_runs_merge() {
        let mut o = options();
        let script = merge_script(&o);
        let l = lines(&script);
        assert!(
            l.contains(&"#SBATCH --output=/scratch/me/fig4/slurm/%x-merge-%j.out"),
            "{script}"
        );
        assert!(l.contains(&"\"$BINARY\" sweep merge \"$OUT\""), "{script}");
        assert!(!script.contains("--array"), "{script}");
        o.runs = Some(PathBuf::from("/scratch/me/cache"));
        o.time = Some("10".to_string());
        let script = merge_script(&o);
        assert!(
            script.contains("\n\"$BINARY\" sweep merge \"$OUT\" --runs \"$RUNS\"\n"),
            "{script}"
        );
        assert!(script.contains("\n#SBATCH --time=10\n"), "{script}");
    }

    #[test]
    fn paths_with_spaces_and_quotes_are_quoted() {
        let mut o = options();
        o.binary = PathBuf::from("/opt/my tools/tetrad");
        o.grid = PathBuf::from("/home/o'brien/grid \"4\".toml");
        o.out = PathBuf::from("/scratch/o'brien/run #1 100%");
        let script = array_script(&o);
        let l = lines(&script);
        assert!(l.contains(&"BINARY='/opt/my tools/tetrad'"), "{script}");
        assert!(
            l.contains(&"GRID='/home/o'\\''brien/grid \"4\".toml'"),
            "{script}"
        );
        assert!(
            l.contains(&"OUT='/scratch/o'\\''brien/run #1 100%'"),
            "{script}"
        );
        // sbatch's #SBATCH parser: in double quotes; '%' doubled for the filename pattern.
        assert!(
            l.contains(&"#SBATCH --output=\"/scratch/o'brien/run #1 100%%/slurm/%x-%A_%a.out\""),
            "{script}"
        );
        assert_eq!(sbatch_arg("a \"b\" \\c"), "\"a \\\"b\\\" \\\\c\"");
        assert_eq!(sbatch_arg("plain-name_1"), "plain-name_1");
        assert_eq!(sbatch_arg("x#y"), "\"x#y\"");
    }

    #[test]
    fn quoted_words_survive_bash() {
        let Ok(bash) = which_bash() else {
            eprintln!("SKIPPED: bash not found");
            return;
        };
        for word in [
            "plain",
            "with space",
            "it's",
            "\"double\"",
            "$HOME `id` $(id) * ? [a] ~ \\ ! ;&|<>",
            "",
            "'",
            "''\"'",
        ] {
            let out = Command::new(&bash)
                .arg("-c")
                .arg(format!("printf %s {}", shell_quote(word)))
                .output()
                .expect("run bash");
            assert!(out.status.success());
            assert_eq!(String::from_utf8_lossy(&out.stdout), word, "{word:?}");
        }
    }

    fn which_bash() -> Result<PathBuf, ()> {
        ["/bin/bash", "/usr/bin/bash"]
            .iter()
            .map(PathBuf::from)
            .find(|p| p.exists())
            .ok_or(())
    }

    #[test]
    fn scripts_pass_bash_syntax_check() {
        let Ok(bash) = which_bash() else {
            eprintln!("SKIPPED: bash not found");
            return;
        };
        let mut o = options();
        o.grid = PathBuf::from("/home/o'brien/grid \"4\" $x.toml");
        o.runs = Some(PathBuf::from("/a b/`c`"));
        o.scale = Some("quick".to_string());
        for script in [array_script(&o), merge_script(&o)] {
            let out = Command::new(&bash)
                .arg("-n")
                .arg("-c")
                .arg(&script)
                .output()
                .expect("run bash");
            assert!(
                out.status.success(),
                "{script}\n{}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
    }

    fn err(o: &SlurmOptions) -> String {
        o.validate().expect_err("invalid options").to_string()
    }

    #[test]
    fn validation_names_the_option() {
        assert!(options().validate().is_ok());
        let mut o = options();
        o.shards = 0;
        assert!(
            err(&o).starts_with("--shards must be at least 1"),
            "{}",
            err(&o)
        );
        let mut o = options();
        o.jobs = 0;
        assert!(
            err(&o).starts_with("--jobs must be at least 1"),
            "{}",
            err(&o)
        );
        let mut o = options();
        o.array_max = Some(0);
        assert!(err(&o).starts_with("--array-max must be at least 1"));
        let mut o = options();
        o.time = Some(String::new());
        assert!(err(&o).starts_with("invalid --time \"\""), "{}", err(&o));
        for bad in [
            "1h",
            "01:00:00:00",
            "1-",
            "-1",
            ":30",
            "1-2:3:4:5",
            "00:00",
            "a-01",
        ] {
            o.time = Some(bad.to_string());
            assert!(err(&o).starts_with("invalid --time"), "{bad}: {}", err(&o));
        }
        for good in [
            "30",
            "30:00",
            "01:00:00",
            "2-0",
            "2-12:30",
            "2-12:30:00",
            "INFINITE",
        ] {
            o.time = Some(good.to_string());
            assert!(o.validate().is_ok(), "{good}");
        }
        let mut o = options();
        o.partition = Some("a b".to_string());
        assert!(err(&o).starts_with("invalid --partition"), "{}", err(&o));
        o.partition = Some(String::new());
        assert!(err(&o).starts_with("invalid --partition"), "{}", err(&o));
        let mut o = options();
        o.job_name = String::new();
        assert!(err(&o).starts_with("invalid --job-name"), "{}", err(&o));
        o.job_name = "a\nb".to_string();
        assert!(err(&o).starts_with("invalid --job-name"), "{}", err(&o));
        o.job_name = "tetrad-fig 4 \"x\"".to_string();
        assert!(o.validate().is_ok());
        assert!(
            array_script(&o).contains("\n#SBATCH --job-name=\"tetrad-fig 4 \\\"x\\\"\"\n"),
            "{}",
            array_script(&o)
        );
        let mut o = options();
        o.scale = Some("quick paper".to_string());
        assert!(err(&o).starts_with("invalid --scale"), "{}", err(&o));
        let mut o = options();
        o.out = PathBuf::from("relative/out");
        assert!(
            err(&o).starts_with("--out must be an absolute path"),
            "{}",
            err(&o)
        );
        let mut o = options();
        o.runs = Some(PathBuf::from("runs"));
        assert!(err(&o).starts_with("--runs must be an absolute path"));
        let mut o = options();
        o.grid = PathBuf::from("/a\nb.toml");
        assert!(err(&o).contains("line break"), "{}", err(&o));
        let mut o = options();
        o.out = PathBuf::from("/a\\b");
        assert!(err(&o).starts_with("invalid --out"), "{}", err(&o));
    }

    #[test]
    fn job_ids_from_sbatch_parsable() {
        assert_eq!(parse_job_id("123\n").as_deref(), Some("123"));
        assert_eq!(parse_job_id("4567;cluster-a\n").as_deref(), Some("4567"));
        assert_eq!(parse_job_id("notice: x\n  89 \n\n").as_deref(), Some("89"));
        assert_eq!(parse_job_id(""), None);
        assert_eq!(parse_job_id("Submitted batch job 12\n"), None);
    }

    #[test]
    fn write_scripts_writes_both() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut o = options();
        o.out = dir.path().join("out dir");
        let (array, merge) = write_scripts(&o).expect("write");
        assert_eq!(array, o.out.join("slurm/sweep.sbatch"));
        assert_eq!(merge, o.out.join("slurm/merge.sbatch"));
        assert_eq!(std::fs::read_to_string(&array).unwrap(), array_script(&o));
        assert_eq!(std::fs::read_to_string(&merge).unwrap(), merge_script(&o));
        o.shards = 0;
        assert!(matches!(
            write_scripts(&o),
            Err(SlurmError::TooSmall {
                option: "--shards",
                ..
            })
        ));
    }
}
