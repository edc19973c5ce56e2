//! The SLURM scripts on a real (one-node, localhost) SLURM cluster.
//!
//! The test starts `munged`, `slurmctld` and `slurmd` as child processes in a temporary folder
//! (private munge key and socket, free ports, its own `slurm.conf`), then
//!
//! 1. submits `sbatch --wrap hostname` (the cluster works);
//! 2. writes the library's scripts ([`tetrad_lab::slurm::write_scripts`]) for a fake
//!    `tetrad` that records its arguments, in folders whose names hold spaces, quotes, `#` and
//!    `%`, submits them with [`tetrad_lab::slurm::submit`] and checks the arguments of
//!    every task, the log names and that the merge ran after the array;
//! 3. runs `tetrad sweep slurm GRID --shards 2 --submit` on a tiny grid, waits for the merge
//!    job and checks that its `merged.csv` is byte for byte the one of the local runner
//!    (`tetrad sweep run` + `tetrad sweep merge`).
//!
//! It needs root and the `slurm-wlm` and `munge` packages (`slurmctld`, `slurmd`, `munged`,
//! `sbatch` on `PATH`); without them it prints `SKIPPED: ...` and returns. The daemons are
//! stopped by pid (the `Child` handles) when the test ends, also when it fails.

use std::env;
use std::fs;
use std::io::Read;
use std::net::TcpListener;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use tetrad_lab::slurm::{SlurmOptions, shell_quote, submit, write_scripts};

const TETRAD: &str = env!("CARGO_BIN_EXE_tetrad");

/// Why the test cannot run here, or `None`.
fn skip_reason() -> Option<String> {
    match Command::new("id").arg("-u").output() {
        Ok(out) if String::from_utf8_lossy(&out.stdout).trim() == "0" => {}
        Ok(out) => {
            return Some(format!(
                "not root (uid {}); the local SLURM cluster needs root",
                String::from_utf8_lossy(&out.stdout).trim()
            ));
        }
        Err(e) => return Some(format!("cannot run `id -u`: {e}")),
    }
    let missing: Vec<&str> = [
        "munged",
        "slurmctld",
        "slurmd",
        "sbatch",
        "squeue",
        "scontrol",
    ]
    .into_iter()
    .filter(|name| which(name).is_none())
    .collect();
    if !missing.is_empty() {
        return Some(format!(
            "{} not on PATH (install the Debian packages slurm-wlm and munge)",
            missing.join(", ")
        ));
    }
    None
}

fn which(name: &str) -> Option<PathBuf> {
    let path = env::var_os("PATH")?;
    env::split_paths(&path)
        .map(|dir| dir.join(name))
        .find(|p| p.is_file())
}

/// Polls `f` every `every` until it returns `Some`, or `None` after `timeout`.
fn poll<T>(timeout: Duration, every: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let start = Instant::now();
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if start.elapsed() > timeout {
            return None;
        }
        std::thread::sleep(every);
    }
}

fn free_port() -> TcpListener {
    TcpListener::bind("0.0.0.0:0").expect("bind a free port")
}

fn text(out: &Output) -> String {
    format!(
        "status {}\n--- stdout\n{}\n--- stderr\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

fn read_lossy(path: &Path) -> String {
    fs::read(path)
        .map(|b| String::from_utf8_lossy(&b).into_owned())
        .unwrap_or_else(|e| format!("(cannot read {}: {e})", path.display()))
}

/// One job (or array task) as `scontrol show job -o` prints it.
#[derive(Debug, Clone)]
struct Job {
    id: String,
    array_job_id: Option<String>,
    array_task_id: Option<String>,
    state: String,
    exit_code: String,
    start: String,
    end: String,
}

impl Job {
    fn terminal(&self) -> bool {
        matches!(
            self.state.as_str(),
            "COMPLETED"
                | "FAILED"
                | "CANCELLED"
                | "TIMEOUT"
                | "NODE_FAIL"
                | "PREEMPTED"
                | "BOOT_FAIL"
                | "DEADLINE"
                | "OUT_OF_MEMORY"
        )
    }
}

/// A one-node SLURM cluster on localhost: the daemons are children of this process, killed by
/// pid when it is dropped.
struct Cluster {
    dir: tempfile::TempDir,
    conf: PathBuf,
    children: Vec<(&'static str, Child)>,
    /// A daemon that forked away from its `Child` (munged without `--foreground`): its pid,
    /// from its pid file, stopped by pid too.
    forked: Vec<u32>,
    /// Daemon logs: (name, path).
    logs: Vec<(&'static str, PathBuf)>,
}

impl Cluster {
    fn start() -> Cluster {
        let dir = tempfile::Builder::new()
            .prefix("tetrad-slurm-")
            .tempdir()
            .expect("temp dir");
        let root = dir.path().to_path_buf();
        for sub in ["state", "spool", "log"] {
            fs::create_dir_all(root.join(sub)).expect("create dir");
        }
        let mut cluster = Cluster {
            dir,
            conf: root.join("slurm.conf"),
            children: Vec::new(),
            forked: Vec::new(),
            logs: vec![
                ("munged (stderr)", root.join("log/munged.stderr")),
                ("slurmctld", root.join("log/slurmctld.log")),
                ("slurmctld (stderr)", root.join("log/slurmctld.stderr")),
                ("slurmd", root.join("log/slurmd.log")),
                ("slurmd (stderr)", root.join("log/slurmd.stderr")),
            ],
        };

        // munge: a private key and socket.
        let key = root.join("munge.key");
        let mut bytes = vec![0u8; 1024];
        fs::File::open("/dev/urandom")
            .and_then(|mut f| f.read_exact(&mut bytes))
            .expect("read /dev/urandom");
        fs::write(&key, &bytes).expect("write munge key");
        fs::set_permissions(&key, fs::Permissions::from_mode(0o400)).expect("chmod munge key");
        let socket = root.join("munge.sock");
        let munged = Command::new("munged")
            .arg("--foreground")
            .arg("--force")
            .arg(format!("--key-file={}", key.display()))
            .arg(format!("--socket={}", socket.display()))
            .arg(format!("--pid-file={}", root.join("munged.pid").display()))
            .arg(format!(
                "--log-file={}",
                root.join("log/munged.log").display()
            ))
            .arg(format!(
                "--seed-file={}",
                root.join("munged.seed").display()
            ))
            .stdin(Stdio::null())
            .stdout(log_file(&root.join("log/munged.stderr")))
            .stderr(log_file(&root.join("log/munged.stderr")))
            .spawn()
            .expect("start munged");
        cluster.children.push(("munged", munged));
        if poll(Duration::from_secs(30), Duration::from_millis(100), || {
            socket.exists().then_some(())
        })
        .is_none()
        {
            cluster.fail("munged did not create its socket within 30 s");
        }
        // `--foreground`: the pid in the pid file is our child's. Should this munged have
        // forked anyway, stop the forked daemon by the pid in its pid file.
        let pid_file = root.join("munged.pid");
        let file_pid = poll(Duration::from_secs(10), Duration::from_millis(100), || {
            fs::read_to_string(&pid_file)
                .ok()?
                .trim()
                .parse::<u32>()
                .ok()
        });
        if let Some(pid) = file_pid.filter(|&pid| pid != cluster.children[0].1.id()) {
            cluster.forked.push(pid);
        }
        cluster.check_alive();

        // slurm.conf: this host as controller and only node, free ports, no cgroups.
        let host = String::from_utf8_lossy(
            &Command::new("hostname")
                .arg("-s")
                .output()
                .expect("hostname -s")
                .stdout,
        )
        .trim()
        .to_string();
        assert!(!host.is_empty(), "`hostname -s` printed nothing");
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        let (ctld_port, d_port) = {
            let (a, b) = (free_port(), free_port());
            (
                a.local_addr().unwrap().port(),
                b.local_addr().unwrap().port(),
            )
        };
        let r = root.display();
        let conf = format!(
            "ClusterName=tetradtest
SlurmctldHost={host}(127.0.0.1)
SlurmctldPort={ctld_port}
SlurmdPort={d_port}
AuthType=auth/munge
AuthInfo=socket={socket}
CredType=cred/munge
SlurmUser=root
SlurmdUser=root
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
SwitchType=switch/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
MpiDefault=none
ReturnToService=2
MinJobAge=3600
MailProg=/bin/true
StateSaveLocation={r}/state
SlurmdSpoolDir={r}/spool
SlurmctldPidFile={r}/slurmctld.pid
SlurmdPidFile={r}/slurmd.pid
SlurmctldLogFile={r}/log/slurmctld.log
SlurmdLogFile={r}/log/slurmd.log
NodeName={host} NodeAddr=127.0.0.1 CPUs={cpus} RealMemory=256 State=UNKNOWN
PartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP
",
            socket = socket.display()
        );
        fs::write(&cluster.conf, &conf).expect("write slurm.conf");

        for (name, args) in [
            ("slurmctld", vec!["-D", "-f"]),
            ("slurmd", vec!["-D", "-N", host.as_str(), "-f"]),
        ] {
            let stderr = root.join(format!("log/{name}.stderr"));
            let child = cluster
                .command(name)
                .args(args)
                .arg(&cluster.conf)
                .stdin(Stdio::null())
                .stdout(log_file(&stderr))
                .stderr(log_file(&stderr))
                .spawn()
                .unwrap_or_else(|e| panic!("start {name}: {e}"));
            cluster.children.push((name, child));
        }

        let idle = poll(Duration::from_secs(90), Duration::from_millis(250), || {
            cluster.check_alive();
            let out = cluster
                .command("sinfo")
                .args(["-h", "-N", "-o", "%N %T"])
                .output()
                .ok()?;
            let s = String::from_utf8_lossy(&out.stdout);
            (out.status.success() && s.trim() == format!("{host} idle")).then_some(())
        });
        if idle.is_none() {
            let sinfo = cluster.command("sinfo").arg("-N").output();
            cluster.fail(&format!(
                "the node did not become idle within 90 s; sinfo -N: {}\nslurm.conf:\n{conf}",
                sinfo.map(|o| text(&o)).unwrap_or_else(|e| e.to_string())
            ));
        }
        cluster
    }

    /// A command of this cluster: `SLURM_CONF` set, other `SLURM_*` variables removed.
    fn command(&self, program: &str) -> Command {
        let mut cmd = Command::new(program);
        for (key, _) in env::vars_os() {
            if key.to_string_lossy().starts_with("SLURM_") {
                cmd.env_remove(key);
            }
        }
        cmd.env("SLURM_CONF", &self.conf);
        cmd
    }

    fn run(&self, program: &str, args: &[&str]) -> Output {
        self.command(program)
            .args(args)
            .output()
            .unwrap_or_else(|e| self.fail(&format!("cannot run {program}: {e}")))
    }

    /// Panics (with the daemon logs) when a daemon has exited.
    fn check_alive(&mut self) {
        let mut dead = Vec::new();
        for (name, child) in &mut self.children {
            if let Ok(Some(status)) = child.try_wait() {
                dead.push(format!("{name} exited ({status})"));
            }
        }
        if !dead.is_empty() {
            self.fail(&dead.join("; "));
        }
    }

    fn logs(&self) -> String {
        let mut s = String::new();
        for (name, path) in &self.logs {
            if path.exists() {
                s.push_str(&format!(
                    "\n===== {name}: {}\n{}",
                    path.display(),
                    tail(&read_lossy(path), 60)
                ));
            }
        }
        s
    }

    fn fail(&self, msg: &str) -> ! {
        let jobs = Command::new("scontrol")
            .env("SLURM_CONF", &self.conf)
            .args(["show", "job"])
            .output()
            .map(|o| text(&o))
            .unwrap_or_default();
        panic!(
            "{msg}\n===== scontrol show job\n{}{}",
            tail(&jobs, 80),
            self.logs()
        );
    }

    /// All jobs the controller knows (array tasks one by one); panics with the logs when
    /// scontrol fails.
    fn jobs(&self) -> Vec<Job> {
        self.try_jobs()
            .unwrap_or_else(|e| self.fail(&format!("scontrol show job failed: {e}")))
    }

    /// [`Cluster::jobs`] without panicking (for `Drop`).
    fn try_jobs(&self) -> Result<Vec<Job>, String> {
        let out = self
            .command("scontrol")
            .args(["show", "job", "-o"])
            .output()
            .map_err(|e| e.to_string())?;
        if !out.status.success() {
            return Err(text(&out));
        }
        Ok(String::from_utf8_lossy(&out.stdout)
            .lines()
            .filter(|l| l.starts_with("JobId="))
            .map(|line| {
                let field = |key: &str| {
                    line.split_whitespace()
                        .find_map(|t| t.strip_prefix(key)?.strip_prefix('='))
                        .map(str::to_string)
                };
                Job {
                    id: field("JobId").unwrap_or_default(),
                    array_job_id: field("ArrayJobId"),
                    array_task_id: field("ArrayTaskId"),
                    state: field("JobState").unwrap_or_default(),
                    exit_code: field("ExitCode").unwrap_or_default(),
                    start: field("StartTime").unwrap_or_default(),
                    end: field("EndTime").unwrap_or_default(),
                }
            })
            .collect())
    }

    /// Waits until every job for which `mine` holds has ended; returns them.
    fn wait_jobs(
        &mut self,
        what: &str,
        timeout: Duration,
        mine: impl Fn(&Job) -> bool,
    ) -> Vec<Job> {
        let done = poll(timeout, Duration::from_millis(500), || {
            self.check_alive();
            let jobs: Vec<Job> = self.jobs().into_iter().filter(&mine).collect();
            (!jobs.is_empty() && jobs.iter().all(Job::terminal)).then_some(jobs)
        });
        done.unwrap_or_else(|| {
            self.fail(&format!(
                "{what}: the jobs did not end within {} s",
                timeout.as_secs()
            ))
        })
    }

    fn root(&self) -> &Path {
        self.dir.path()
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        // Cancel what is still queued or running (on this private controller only), so that no
        // job step outlives the daemons, then stop the daemons this test started, by pid.
        let controller_up = self
            .children
            .iter_mut()
            .any(|(name, c)| *name == "slurmctld" && matches!(c.try_wait(), Ok(None)));
        if let Some(jobs) = controller_up.then(|| self.try_jobs().ok()).flatten() {
            let live: Vec<String> = jobs
                .into_iter()
                .filter(|j| !j.terminal())
                .map(|j| j.id)
                .collect();
            if !live.is_empty() {
                let _ = self.command("scancel").args(&live).output();
                poll(Duration::from_secs(20), Duration::from_millis(250), || {
                    self.try_jobs()
                        .is_ok_and(|jobs| jobs.iter().all(Job::terminal))
                        .then_some(())
                });
            }
        }
        for (_, child) in self.children.iter_mut().rev() {
            if matches!(child.try_wait(), Ok(None)) {
                // SIGTERM first (slurmctld saves its state and exits), SIGKILL if that fails.
                let termed = Command::new("kill")
                    .args(["-TERM", &child.id().to_string()])
                    .status()
                    .is_ok_and(|s| s.success());
                let stopped = termed
                    && poll(Duration::from_secs(10), Duration::from_millis(100), || {
                        matches!(child.try_wait(), Ok(Some(_))).then_some(())
                    })
                    .is_some();
                if !stopped {
                    let _ = child.kill();
                }
            }
            let _ = child.wait();
        }
        for pid in &self.forked {
            let _ = Command::new("kill")
                .args(["-TERM", &pid.to_string()])
                .status();
        }
    }
}

fn log_file(path: &Path) -> fs::File {
    fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .expect("open log file")
}

fn tail(s: &str, lines: usize) -> String {
    let all: Vec<&str> = s.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

/// The job logs under `dir` (the `.out` files), for failure messages.
fn job_logs(dir: &Path) -> String {
    let mut s = String::new();
    let mut files: Vec<PathBuf> = fs::read_dir(dir)
        .map(|rd| rd.filter_map(|e| e.ok().map(|e| e.path())).collect())
        .unwrap_or_default();
    files.sort();
    for f in files {
        s.push_str(&format!(
            "\n===== {}\n{}",
            f.display(),
            tail(&read_lossy(&f), 40)
        ));
    }
    s
}

fn smoke(cluster: &mut Cluster) {
    let out_dir = cluster.root().join("smoke");
    fs::create_dir_all(&out_dir).unwrap();
    let pattern = format!("{}/wrap-%j.out", out_dir.display());
    let out = cluster.run(
        "sbatch",
        &["--parsable", "--output", &pattern, "--wrap", "hostname"],
    );
    if !out.status.success() {
        cluster.fail(&format!("sbatch --wrap hostname: {}", text(&out)));
    }
    let id = String::from_utf8_lossy(&out.stdout).trim().to_string();
    let jobs = cluster.wait_jobs("sbatch --wrap hostname", Duration::from_secs(60), |j| {
        j.id == id
    });
    assert_eq!(jobs[0].state, "COMPLETED", "{jobs:?}");
    let log = read_lossy(&out_dir.join(format!("wrap-{id}.out")));
    let hostname = String::from_utf8_lossy(&Command::new("hostname").output().unwrap().stdout)
        .trim()
        .to_string();
    assert_eq!(log.trim(), hostname, "the hostname job's output");
}

fn library_scripts(cluster: &mut Cluster) {
    let root = cluster.root().to_path_buf();
    // Names that need quoting in bash and escaping in #SBATCH lines.
    let record = root.join("record dir");
    let bin_dir = root.join("fake bin");
    let out = root.join("out 'q' #1 100%");
    let runs = root.join("runs \"cache\"");
    let grid = root.join("grid dir/g'rid $x.toml");
    fs::create_dir_all(&record).unwrap();
    fs::create_dir_all(&bin_dir).unwrap();
    let binary = bin_dir.join("te'trad");
    fs::write(
        &binary,
        format!(
            "#!/bin/bash\nprintf '%s\\n' \"$@\" > {}/args-\"${{SLURM_ARRAY_TASK_ID:-merge}}\".txt\n",
            shell_quote(&record.to_string_lossy())
        ),
    )
    .unwrap();
    fs::set_permissions(&binary, fs::Permissions::from_mode(0o755)).unwrap();

    let options = SlurmOptions {
        binary: binary.clone(),
        grid: grid.clone(),
        out: out.clone(),
        runs: Some(runs.clone()),
        scale: Some("quick".to_string()),
        shards: 3,
        jobs: 1,
        partition: Some("debug".to_string()),
        time: Some("00:05:00".to_string()),
        array_max: Some(2),
        job_name: "tetrad-lib 'x' \"y\"".to_string(),
    };
    let (array, merge) = write_scripts(&options).expect("write the scripts");
    let (array_id, merge_id) = submit(&array, &merge)
        .unwrap_or_else(|e| cluster.fail(&format!("submit the library scripts: {e}")));
    let jobs = cluster.wait_jobs("the library scripts", Duration::from_secs(120), |j| {
        j.array_job_id.as_deref() == Some(array_id.as_str()) || j.id == merge_id
    });
    let slurm_dir = out.join("slurm");
    let context = || format!("{jobs:#?}{}", job_logs(&slurm_dir));
    let tasks: Vec<&Job> = jobs.iter().filter(|j| j.id != merge_id).collect();
    let merge_job = jobs
        .iter()
        .find(|j| j.id == merge_id)
        .unwrap_or_else(|| panic!("no merge job: {}", context()));
    assert_eq!(tasks.len(), 3, "three array tasks: {}", context());
    for job in jobs.iter() {
        assert_eq!(job.state, "COMPLETED", "{}", context());
        assert_eq!(job.exit_code, "0:0", "{}", context());
    }
    // afterany: the merge started after every task had ended (ISO times compare as text).
    for task in &tasks {
        assert!(
            task.end <= merge_job.start,
            "merge started before a task ended: {}",
            context()
        );
    }

    let s = |p: &Path| p.to_string_lossy().into_owned();
    for i in 0..3 {
        let args = read_lossy(&record.join(format!("args-{i}.txt")));
        let expected = [
            "sweep".to_string(),
            "run".to_string(),
            s(&grid),
            "--out".to_string(),
            s(&out),
            "--scale".to_string(),
            "quick".to_string(),
            "--runs".to_string(),
            s(&runs),
            "--jobs".to_string(),
            "1".to_string(),
            "--shard".to_string(),
            format!("{i}/3"),
        ];
        assert_eq!(
            args.lines().collect::<Vec<_>>(),
            expected,
            "arguments of task {i}: {}",
            context()
        );
        let log = slurm_dir.join(format!("tetrad-lib 'x' \"y\"-{array_id}_{i}.out"));
        assert!(log.is_file(), "no log {}: {}", log.display(), context());
    }
    let args = read_lossy(&record.join("args-merge.txt"));
    assert_eq!(
        args.lines().collect::<Vec<_>>(),
        ["sweep", "merge", &s(&out), "--runs", &s(&runs)],
        "arguments of the merge: {}",
        context()
    );
    let log = slurm_dir.join(format!("tetrad-lib 'x' \"y\"-merge-{merge_id}.out"));
    assert!(log.is_file(), "no log {}: {}", log.display(), context());
}

const GRID: &str = r#"name = "slurm-test"
description = "the SLURM integration test: 2 magnitudes x noisy/denoised, 40 steps"
preset = "vlt-paper"
seeds = [1]

[set]
"run.iterations" = 40
"run.discard" = 10

[axes]
"run.magnitude" = [12.0, 15.0]

[[processors]]
name = "noisy"

[[processors]]
name = "denoised"
denoise = true
"#;

fn sweep(cluster: &mut Cluster) {
    let root = cluster.root().to_path_buf();
    let grid = root.join("grid.toml");
    fs::write(&grid, GRID).unwrap();
    let dir_slurm = root.join("sweep slurm");
    let dir_local = root.join("sweep local");
    let before: Vec<String> = cluster.jobs().into_iter().map(|j| j.id).collect();

    let out = cluster.run(
        TETRAD,
        &[
            "sweep",
            "slurm",
            &grid.to_string_lossy(),
            "--out",
            &dir_slurm.to_string_lossy(),
            "--shards",
            "2",
            "--jobs",
            "1",
            "--submit",
        ],
    );
    eprintln!("tetrad sweep slurm --submit: {}", text(&out));
    if !out.status.success() {
        cluster.fail(&format!("tetrad sweep slurm --submit: {}", text(&out)));
    }
    let jobs = cluster.wait_jobs("tetrad sweep slurm", Duration::from_secs(300), |j| {
        !before.contains(&j.id)
    });
    let context = || format!("{jobs:#?}{}", job_logs(&dir_slurm.join("slurm")));
    assert_eq!(
        jobs.len(),
        3,
        "two array tasks and the merge: {}",
        context()
    );
    assert_eq!(
        jobs.iter().filter(|j| j.array_task_id.is_some()).count(),
        2,
        "{}",
        context()
    );
    for job in &jobs {
        assert_eq!(job.state, "COMPLETED", "{}", context());
    }

    let local = |args: &[&str]| {
        let out = Command::new(TETRAD)
            .args(args)
            .output()
            .expect("run tetrad");
        assert!(out.status.success(), "tetrad {args:?}: {}", text(&out));
    };
    let grid_s = grid.to_string_lossy();
    let local_s = dir_local.to_string_lossy();
    local(&["sweep", "run", &grid_s, "--out", &local_s, "--jobs", "1"]);
    local(&["sweep", "merge", &local_s]);

    let merged_slurm = fs::read(dir_slurm.join("merged.csv"))
        .unwrap_or_else(|e| panic!("{}/merged.csv: {e}: {}", dir_slurm.display(), context()));
    let merged_local = fs::read(dir_local.join("merged.csv")).expect("local merged.csv");
    assert!(
        merged_slurm == merged_local,
        "merged.csv differs\n--- SLURM\n{}\n--- local\n{}",
        String::from_utf8_lossy(&merged_slurm),
        String::from_utf8_lossy(&merged_local)
    );
    let rows = String::from_utf8_lossy(&merged_local).lines().count();
    assert_eq!(rows, 5, "a header and 4 points in merged.csv");
}

#[test]
fn sweep_on_a_local_slurm_cluster() {
    if let Some(reason) = skip_reason() {
        eprintln!("SKIPPED: {reason}");
        return;
    }
    let start = Instant::now();
    let mut cluster = Cluster::start();
    // SAFETY: the only test of this binary, no other thread reads or writes the environment.
    // `submit` runs sbatch with the process environment, so this cluster's SLURM_CONF goes there.
    unsafe {
        for (key, _) in env::vars_os() {
            if key.to_string_lossy().starts_with("SLURM_") {
                env::remove_var(key);
            }
        }
        env::set_var("SLURM_CONF", &cluster.conf);
    }
    eprintln!("slurm cluster up in {:.1} s", start.elapsed().as_secs_f64());
    let t = Instant::now();
    smoke(&mut cluster);
    eprintln!("sbatch --wrap hostname: {:.1} s", t.elapsed().as_secs_f64());
    let t = Instant::now();
    library_scripts(&mut cluster);
    eprintln!("library scripts: {:.1} s", t.elapsed().as_secs_f64());
    let t = Instant::now();
    sweep(&mut cluster);
    eprintln!(
        "tetrad sweep slurm vs local: {:.1} s (total {:.1} s)",
        t.elapsed().as_secs_f64(),
        start.elapsed().as_secs_f64()
    );
}
