//! The scheduler for real (issue 22): a one-node Slurm cluster of Debian's `slurm-wlm` and
//! `munge`, started as root in a scratch directory on free localhost ports and stopped when the
//! test ends, runs `tools/slurm/`'s scripts as a user would submit them:
//!
//! 1. the robustness sweep as a 4-task array, and the merge job after it (`afterok`); the
//!    merged summary is the same bytes as the sweep run here, unsharded;
//! 2. again, with one array task killed (SIGKILL, as a node failure) mid-run: its report is
//!    absent, a merge of the rest names the missing shard, and that index resubmitted alone
//!    resumes its runs and gives the same merged bytes.
//!
//! Skipped without Slurm or root; under `MM_REQUIRE_SLURM=1` (`tools/test`) that fails.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

const PROGRAMS: [&str; 7] = [
    "munged",
    "slurmctld",
    "slurmd",
    "sbatch",
    "squeue",
    "scancel",
    "sinfo",
];

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn find(program: &str) -> Option<PathBuf> {
    let path = std::env::var_os("PATH").unwrap_or_default();
    std::env::split_paths(&path)
        .chain(["/usr/sbin", "/usr/bin", "/sbin"].map(PathBuf::from))
        .map(|d| d.join(program))
        .find(|p| p.is_file())
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// munged, slurmctld and slurmd, killed on drop.
struct Cluster {
    dir: PathBuf,
    conf: PathBuf,
    daemons: Vec<Child>,
}

impl Cluster {
    fn start(dir: &Path) -> Cluster {
        let _ = std::fs::remove_dir_all(dir);
        for sub in ["state", "spool", "logs", "munge"] {
            std::fs::create_dir_all(dir.join(sub)).unwrap();
        }
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(dir.join("munge"), std::fs::Permissions::from_mode(0o700)).unwrap();
        let key = dir.join("munge/munge.key");
        let mut bytes = vec![0; 1024];
        std::io::Read::read_exact(&mut std::fs::File::open("/dev/urandom").unwrap(), &mut bytes).unwrap();
        std::fs::write(&key, &bytes).unwrap();
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o400)).unwrap();
        let socket = dir.join("munge/munge.socket");
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
            .unwrap()
            .trim()
            .to_string();
        let host = host.split('.').next().unwrap().to_string();
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        let d = dir.display();
        let conf = dir.join("slurm.conf");
        std::fs::write(
            &conf,
            format!(
                "ClusterName=mmtest\nSlurmctldHost={host}(127.0.0.1)\nSlurmctldPort={}\nSlurmdPort={}\n\
                 AuthType=auth/munge\nCredType=cred/munge\nAuthInfo=socket={}\n\
                 SlurmUser=root\nSlurmdUser=root\nStateSaveLocation={d}/state\nSlurmdSpoolDir={d}/spool\n\
                 SlurmctldPidFile={d}/slurmctld.pid\nSlurmdPidFile={d}/slurmd.pid\n\
                 SlurmctldLogFile={d}/logs/slurmctld.log\nSlurmdLogFile={d}/logs/slurmd.log\n\
                 ProctrackType=proctrack/linuxproc\nTaskPlugin=task/none\nSelectType=select/cons_tres\n\
                 SelectTypeParameters=CR_CPU\nJobAcctGatherType=jobacct_gather/none\n\
                 AccountingStorageType=accounting_storage/none\nMpiDefault=none\nReturnToService=2\n\
                 MailProg=/bin/true\nSlurmdParameters=config_overrides\nKillWait=2\n\
                 NodeName={host} NodeAddr=127.0.0.1 CPUs={cpus} State=UNKNOWN\n\
                 PartitionName=test Nodes={host} Default=YES MaxTime=INFINITE State=UP\n",
                free_port(),
                free_port(),
                socket.display()
            ),
        )
        .unwrap();
        let log = |name: &str| std::fs::File::create(dir.join("logs").join(name)).unwrap();
        let spawn = |command: &mut Command, name: &str| {
            command
                .stdin(Stdio::null())
                .stdout(log(&format!("{name}.stdout")))
                .stderr(log(&format!("{name}.stderr")))
                .spawn()
                .unwrap_or_else(|e| panic!("{name}: {e}"))
        };
        let mut cluster = Cluster {
            dir: dir.to_path_buf(),
            conf: conf.clone(),
            daemons: Vec::new(),
        };
        cluster.daemons.push(spawn(
            Command::new(find("munged").unwrap())
                .arg("--foreground")
                .arg("--force")
                .arg(format!("--key-file={}", key.display()))
                .arg(format!("--socket={}", socket.display()))
                .arg(format!("--pid-file={}/munge/munged.pid", d))
                .arg(format!("--log-file={}/logs/munged.log", d))
                .arg(format!("--seed-file={}/munge/munged.seed", d)),
            "munged",
        ));
        cluster.wait_for("munge's socket", || socket.exists());
        cluster.daemons.push(spawn(
            Command::new(find("slurmctld").unwrap())
                .args(["-D", "-i", "-f"])
                .arg(&conf),
            "slurmctld",
        ));
        cluster.daemons.push(spawn(
            Command::new(find("slurmd").unwrap())
                .args(["-D", "-N", &host, "-f"])
                .arg(&conf),
            "slurmd",
        ));
        cluster.wait_for("the node to be idle", || {
            let o = cluster
                .client("sinfo")
                .args(["-h", "-N", "-o", "%T"])
                .output()
                .unwrap();
            String::from_utf8_lossy(&o.stdout).trim() == "idle"
        });
        cluster
    }

    /// A Slurm client command that talks to this cluster.
    fn client(&self, program: &str) -> Command {
        let mut command = Command::new(find(program).unwrap());
        command.env("SLURM_CONF", &self.conf).current_dir(root());
        for name in ["SLURM_ARRAY_TASK_ID", "JOB_COMPLETION_INDEX", "MM_SHARD_COUNT"] {
            command.env_remove(name);
        }
        command
    }

    fn wait_for(&self, what: &str, mut ready: impl FnMut() -> bool) {
        let started = Instant::now();
        while !ready() {
            assert!(
                started.elapsed() < Duration::from_secs(120),
                "waited 2 min for {what}\n{}",
                self.logs()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// The daemons' logs' ends, for a failure's message.
    fn logs(&self) -> String {
        let mut out = String::new();
        for name in [
            "munged.log",
            "slurmctld.log",
            "slurmd.log",
            "munged.stderr",
            "slurmctld.stderr",
            "slurmd.stderr",
        ] {
            let text = std::fs::read_to_string(self.dir.join("logs").join(name)).unwrap_or_default();
            let tail: Vec<&str> = text.lines().rev().take(15).collect();
            out += &format!(
                "--- {name}\n{}\n",
                tail.into_iter().rev().collect::<Vec<_>>().join("\n")
            );
        }
        out
    }

    /// `sbatch --parsable ARGS`, with mm's binaries named for the scripts; the job id.
    fn submit(&self, args: &[&str]) -> String {
        let o = self
            .client("sbatch")
            .arg("--parsable")
            .arg(format!("--output={}/logs/%x-%A_%a.out", self.dir.display()))
            .args(args)
            .env("MM_SWEEP", env!("CARGO_BIN_EXE_mm-sweep"))
            .env("MM_SWEEP_ARGS", "--no-record")
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "sbatch {args:?}: {}\n{}",
            text(&o.stderr),
            self.logs()
        );
        text(&o.stdout).trim().split(';').next().unwrap().to_string()
    }

    /// Waits until no task of job `id` is queued or running.
    fn wait_job(&self, id: &str) {
        self.wait_for(&format!("job {id}"), || {
            let o = self
                .client("squeue")
                .args(["-h", "-j", id, "-o", "%i %T"])
                .output()
                .unwrap();
            text(&o.stdout).trim().is_empty()
        });
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        // slurmd and slurmctld first, munge last.
        for child in self.daemons.iter_mut().rev() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

fn mm_sweep(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mm-sweep"))
        .args(args)
        .current_dir(root())
        .env_remove("SLURM_ARRAY_TASK_ID")
        .env_remove("JOB_COMPLETION_INDEX")
        .output()
        .unwrap()
}

#[test]
fn a_sweep_on_a_slurm_array_merges_to_the_unsharded_summary_and_survives_a_killed_task() {
    let required = std::env::var("MM_REQUIRE_SLURM").is_ok_and(|v| v == "1");
    let missing: Vec<&str> = PROGRAMS.iter().copied().filter(|p| find(p).is_none()).collect();
    let is_root = std::fs::read_to_string("/proc/self/status")
        .unwrap_or_default()
        .lines()
        .any(|l| l.starts_with("Uid:") && l.split_whitespace().nth(1) == Some("0"));
    if !missing.is_empty() || !is_root {
        let why =
            format!("missing {missing:?}, root: {is_root} (apt-get install slurm-wlm munge; run as root)");
        assert!(!required, "MM_REQUIRE_SLURM=1 but Slurm cannot run here: {why}");
        eprintln!("skipped: {why}");
        return;
    }
    let scratch = std::env::temp_dir().join(format!("mm-slurm-{}", std::process::id()));
    // A pid is reused on a CI machine: start from an empty directory, not an earlier process's.
    let _ = std::fs::remove_dir_all(&scratch);
    let cluster = Cluster::start(&scratch.join("cluster"));
    let sweep = "fixtures/sweeps/robustness.toml";
    let local = scratch.join("local");
    let o = mm_sweep(&[sweep, "--no-record", "--out", local.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o.stderr));
    let whole = std::fs::read(local.join("summary.json")).unwrap();

    // 1. The array and the merge after it.
    let out = scratch.join("one");
    let out_arg = out.to_str().unwrap();
    let array = cluster.submit(&["--array=0-3", "tools/slurm/sweep.sbatch", sweep, out_arg]);
    let merge = cluster.submit(&[
        &format!("--dependency=afterok:{array}"),
        "tools/slurm/merge.sbatch",
        "sweep",
        out_arg,
    ]);
    cluster.wait_job(&merge);
    let merged = std::fs::read(out.join("merged/summary.json"))
        .unwrap_or_else(|e| panic!("no merged summary ({e})\n{}", cluster.logs()));
    assert!(
        merged == whole,
        "the merged summary differs from the unsharded one"
    );

    // 2. Task 2 killed mid-run, then resubmitted alone.
    let out = scratch.join("two");
    let out_arg = out.to_str().unwrap();
    let array = cluster.submit(&["--array=0-3", "tools/slurm/sweep.sbatch", sweep, out_arg]);
    let shard_dir = out.join("shard-2");
    let report = out.join("reports/shard-2.json");
    let entries = |dir: &Path| {
        std::fs::read_dir(dir).map_or(0, |d| {
            d.flatten()
                .filter(|e| {
                    e.file_name().to_string_lossy().ends_with(".json")
                        && e.file_name().to_string_lossy().starts_with("run-")
                })
                .count()
        })
    };
    cluster.wait_for("shard 2 to have run some of its runs", || {
        entries(&shard_dir) >= 2 || report.exists()
    });
    assert!(!report.exists(), "shard 2 finished before it could be killed");
    let o = cluster
        .client("scancel")
        .args(["--signal=KILL", "--full", &format!("{array}_2")])
        .output()
        .unwrap();
    assert!(o.status.success(), "scancel: {}", text(&o.stderr));
    cluster.wait_job(&array);
    let finished = entries(&shard_dir);
    assert!(!report.exists(), "a killed task left a report");
    assert!(
        (2..48).contains(&finished),
        "{finished} of shard 2's 48 runs finished"
    );
    let reports: Vec<String> = (0..4)
        .map(|k| out.join(format!("reports/shard-{k}.json")))
        .filter(|p| p.exists())
        .map(|p| p.to_string_lossy().into_owned())
        .collect();
    assert_eq!(reports.len(), 3, "{reports:?}");
    let mut args = vec!["merge"];
    args.extend(reports.iter().map(String::as_str));
    let o = mm_sweep(&args);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        text(&o.stderr).contains("of 4 shards, shard 2 is missing"),
        "{}",
        text(&o.stderr)
    );

    let again = cluster.submit(&["--array=2", "tools/slurm/sweep.sbatch", sweep, out_arg, "4"]);
    let merge = cluster.submit(&[
        &format!("--dependency=afterok:{again}"),
        "tools/slurm/merge.sbatch",
        "sweep",
        out_arg,
    ]);
    cluster.wait_job(&merge);
    let log =
        std::fs::read_to_string(cluster.dir.join(format!("logs/mm-sweep-{again}_2.out"))).unwrap_or_default();
    assert!(
        log.contains(&format!("{finished} of 48 runs kept, {} run", 48 - finished)),
        "the resubmitted task did not resume: {log}"
    );
    let merged = std::fs::read(out.join("merged/summary.json"))
        .unwrap_or_else(|e| panic!("no merged summary ({e})\n{}", cluster.logs()));
    assert!(
        merged == whole,
        "the merged summary after the resubmission differs"
    );
    drop(cluster);
    let _ = std::fs::remove_dir_all(&scratch);
}
