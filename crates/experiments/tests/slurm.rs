//! The multi-machine path against a real single-node Slurm (Debian's slurm-wlm with munge):
//! the test brings the cluster up, submits the job-array script generated for a config, waits
//! for every array task, and checks the shards together ran every run exactly once. Needs root
//! and the packages `slurmctld slurmd slurm-client munge`; run it with `scripts/test-slurm.sh`.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::{raw_counts, scratch, setup, BASE};
use experiments::synthetic::validators;

/// The daemons, ended by PID when the test ends (pass or fail).
struct Cluster {
    daemons: Vec<Child>,
    conf: PathBuf,
}

impl Drop for Cluster {
    fn drop(&mut self) {
        for d in self.daemons.iter_mut().rev() {
            let _ = d.kill();
            let _ = d.wait();
        }
    }
}

/// Runs a Slurm client under `timeout` (clients hang when slurmctld is down).
fn client(cluster: &Cluster, args: &[&str]) -> (bool, String) {
    let out = Command::new("timeout")
        .arg("10")
        .args(args)
        .env("SLURM_CONF", &cluster.conf)
        .output()
        .expect("run timeout");
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    (out.status.success(), text)
}

fn wait_for(what: &str, limit: Duration, mut ok: impl FnMut() -> bool) {
    let deadline = Instant::now() + limit;
    while !ok() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(200));
    }
}

fn spawn(cmd: &str, args: &[&str], conf: &Path, log: &Path) -> Child {
    Command::new(cmd)
        .args(args)
        .env("SLURM_CONF", conf)
        .stdout(Stdio::from(
            std::fs::File::create(log.with_extension("stdout")).unwrap(),
        ))
        .stderr(Stdio::from(
            std::fs::File::create(log.with_extension("stderr")).unwrap(),
        ))
        .spawn()
        .unwrap_or_else(|e| {
            panic!("cannot start {cmd}: {e} (install slurmctld slurmd slurm-client munge)")
        })
}

fn start_cluster(dir: &Path) -> Cluster {
    let host = String::from_utf8(Command::new("hostname").arg("-s").output().unwrap().stdout)
        .unwrap()
        .trim()
        .to_string();
    let key = dir.join("munge.key");
    let sock = dir.join("munge.sock");
    assert!(
        sock.as_os_str().len() < 100,
        "socket path too long: {}",
        sock.display()
    );
    let st = Command::new("mungekey")
        .args(["-c", "-k"])
        .arg(&key)
        .status()
        .expect("mungekey (package munge)");
    assert!(st.success());
    let mut cluster = Cluster {
        daemons: Vec::new(),
        conf: dir.join("slurm.conf"),
    };
    let s = |p: &str| dir.join(p).display().to_string();
    cluster.daemons.push(spawn(
        "munged",
        &[
            "-F",
            "--force",
            &format!("--key-file={}", key.display()),
            &format!("--socket={}", sock.display()),
            &format!("--pid-file={}", s("munged.pid")),
            &format!("--seed-file={}", s("munged.seed")),
            &format!("--log-file={}", s("munged.log")),
        ],
        &cluster.conf,
        &dir.join("munged"),
    ));
    wait_for("the munge socket", Duration::from_secs(10), || {
        sock.exists()
    });
    for sub in ["state", "spool"] {
        std::fs::create_dir_all(dir.join(sub)).unwrap();
    }
    // Ports away from the defaults, so a system Slurm or a second test cluster does not clash.
    let conf = format!(
        "ClusterName=pbstest\nSlurmctldHost={host}(127.0.0.1)\nSlurmctldPort=7817\nSlurmdPort=7818\n\
         SlurmUser=root\nSlurmdUser=root\nAuthType=auth/munge\nCredType=cred/munge\nAuthInfo=socket={sock}\n\
         StateSaveLocation={state}\nSlurmdSpoolDir={spool}\nSlurmctldPidFile={cpid}\nSlurmdPidFile={dpid}\n\
         SlurmctldLogFile={clog}\nSlurmdLogFile={dlog}\nProctrackType=proctrack/linuxproc\nTaskPlugin=task/none\n\
         SelectType=select/cons_tres\nSchedulerParameters=batch_sched_delay=0\nAccountingStorageType=accounting_storage/none\n\
         JobAcctGatherType=jobacct_gather/none\nJobCompType=jobcomp/none\nMailProg=/bin/true\nReturnToService=2\nMpiDefault=none\n\
         NodeName={host} NodeAddr=127.0.0.1 CPUs=2 Sockets=1 CoresPerSocket=2 ThreadsPerCore=1 RealMemory=1000 State=UNKNOWN\n\
         PartitionName=test Nodes={host} Default=YES MaxTime=INFINITE State=UP\n",
        sock = sock.display(),
        state = s("state"),
        spool = s("spool"),
        cpid = s("slurmctld.pid"),
        dpid = s("slurmd.pid"),
        clog = s("slurmctld.log"),
        dlog = s("slurmd.log"),
    );
    std::fs::write(&cluster.conf, conf).unwrap();
    let conf_path = cluster.conf.clone();
    cluster.daemons.push(spawn(
        "slurmctld",
        &["-D", "-i"],
        &conf_path,
        &dir.join("slurmctld"),
    ));
    cluster
        .daemons
        .push(spawn("slurmd", &["-D"], &conf_path, &dir.join("slurmd")));
    wait_for("an idle node", Duration::from_secs(30), || {
        let (ok, out) = client(&cluster, &["sinfo", "-h", "-o", "%T"]);
        ok && out.trim() == "idle"
    });
    cluster
}

#[test]
#[ignore = "needs root and Debian's slurm-wlm + munge: run scripts/test-slurm.sh"]
fn slurm_job_array_runs_every_shard_once() {
    let dir = scratch("slurm");
    std::fs::set_permissions(&dir, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    let config = setup(&dir, BASE);
    let exp = experiments::load(&config, validators()).unwrap();
    let cluster = start_cluster(&dir);

    let shards = 3;
    let script = dir.join("job.sh");
    let bin = env!("CARGO_BIN_EXE_experiments-synthetic");
    let st = Command::new(bin)
        .args([
            "slurm",
            config.to_str().unwrap(),
            &shards.to_string(),
            script.to_str().unwrap(),
        ])
        .current_dir(&dir)
        .status()
        .unwrap();
    assert!(st.success());
    let text = std::fs::read_to_string(&script).unwrap();
    assert!(text.contains("#SBATCH --array=0-2"), "{text}");

    let (ok, out) = client(
        &cluster,
        &["sbatch", "--parsable", script.to_str().unwrap()],
    );
    assert!(ok, "sbatch failed: {out}");
    let job = out.trim().split(';').next().unwrap().to_string();
    wait_for("the job array to finish", Duration::from_secs(120), || {
        let (ok, out) = client(&cluster, &["squeue", "-h", "-j", &job]);
        ok && out.trim().is_empty()
    });
    let (_, show) = client(&cluster, &["scontrol", "show", "job", &job]);
    let completed = show.matches("JobState=COMPLETED").count();
    assert_eq!(completed, shards, "every array task completed:\n{show}");

    // Every shard wrote its own file; together they hold each run exactly once.
    let counts = raw_counts(&exp.output);
    let expected: Vec<String> = experiments::expand(&exp)
        .into_iter()
        .map(|r| r.run_id)
        .collect();
    assert_eq!(counts.len(), expected.len());
    assert!(expected.iter().all(|id| counts.get(id) == Some(&1)));
    let files = experiments::store::record_files(&exp.output).unwrap();
    for i in 0..shards {
        let tag = format!("shard-{i}-of-{shards}-");
        assert!(
            files
                .iter()
                .any(|f| f.file_name().unwrap().to_string_lossy().starts_with(&tag)),
            "no file of shard {i}"
        );
    }
    for i in 0..shards {
        let log = exp.output.join("slurm").join(format!("{job}_{i}.out"));
        let text =
            std::fs::read_to_string(&log).unwrap_or_else(|e| panic!("{}: {e}", log.display()));
        assert!(text.contains("completed"), "{text}");
    }
    drop(cluster);
}
