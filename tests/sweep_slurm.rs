//! `oac2 sweep --backend slurm` against a real Slurm: a 4-cell Pendulum sweep as a job array, one
//! task requeued mid-run (`scontrol requeue`), every cell byte-identical to the local backend's;
//! then a task cancelled (`scancel`), shown by `sweep status`, and finished by `sweep run` again.
//!
//! Needs a running single-node cluster: `.ci/run` starts one with
//! `scripts/slurm-single-node.sh start` (root, Debian's packages). Without one the test fails
//! when `CI=true` and is skipped with a message otherwise.

mod sweep_common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};
use sweep_common::{CELLS, has_checkpoint, oac2, read, text};

/// Whether a Slurm controller answers with an idle or busy node.
fn slurm_up() -> bool {
    Command::new("sinfo")
        .args(["-h", "-o", "%T"])
        .output()
        .is_ok_and(|o| {
            o.status.success() && {
                let s = String::from_utf8_lossy(&o.stdout);
                s.lines()
                    .any(|l| ["idle", "mixed", "allocated"].contains(&l.trim()))
            }
        })
}

/// 10 epochs of 200 steps with the paper's networks: long enough to requeue a task mid-run.
const SPEC: &str = "envs = [\"Pendulum-v1\"]\nalgos = [\"sac\", \"oac2\"]\nseeds = 2\n\
                    total_steps = 2300\n[base]\nwarmup = 300\nepoch_steps = 200\n\
                    eval_episodes = 2\ncheckpoint_every = 1\n[slurm]\ncpus_per_task = 1\n\
                    grace = 30\n";

fn submit(spec: &Path, out: &Path) -> String {
    let o = oac2()
        .args(["sweep", "run"])
        .arg(spec)
        .arg("--out")
        .arg(out)
        .args(["--backend", "slurm"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let id = String::from_utf8_lossy(&o.stdout).trim().to_string();
    assert!(
        id.bytes().all(|b| b.is_ascii_digit()) && !id.is_empty(),
        "{}",
        text(&o)
    );
    id
}

fn wait_for(what: &str, timeout: Duration, mut done: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !done() {
        assert!(t0.elapsed() < timeout, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(200));
    }
}

fn in_queue(job_task: &str) -> bool {
    let o = Command::new("squeue")
        .args(["-h", "-r", "-o", "%i"])
        .output()
        .unwrap();
    String::from_utf8_lossy(&o.stdout)
        .lines()
        .any(|l| l.trim() == job_task)
}

fn scontrol_or_scancel(program: &str, args: &[&str]) {
    let o = Command::new(program).args(args).output().unwrap();
    assert!(o.status.success(), "{program} {args:?}: {}", text(&o));
}

#[test]
fn slurm_sweep_survives_requeue_and_cancel_with_identical_bytes() {
    if !slurm_up() {
        let msg = "no Slurm cluster answers (`sinfo`); start one with \
                   `scripts/slurm-single-node.sh start` (root)";
        if std::env::var("CI").is_ok_and(|v| v == "true") {
            panic!("{msg}");
        }
        eprintln!("skipped: {msg}");
        return;
    }
    let tmp = tempfile::tempdir_in(std::env::temp_dir()).unwrap();
    let spec = tmp.path().join("spec.toml");
    std::fs::write(&spec, SPEC).unwrap();

    // The reference: the local backend.
    let local = tmp.path().join("local");
    let o = oac2()
        .args(["sweep", "run"])
        .arg(&spec)
        .arg("--out")
        .arg(&local)
        .args(["--jobs", "2"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));

    // Slurm, with task 0 requeued once it has a checkpoint.
    let remote: PathBuf = tmp.path().join("slurm");
    let job = submit(&spec, &remote);
    let run0 = remote.join(CELLS[0]);
    wait_for(
        "task 0's first checkpoint",
        Duration::from_secs(300),
        || has_checkpoint(&run0) || run0.join("summary.json").is_file(),
    );
    assert!(
        !run0.join("summary.json").is_file(),
        "task 0 finished before it could be requeued"
    );
    scontrol_or_scancel("scontrol", &["requeue", &format!("{job}_0")]);
    wait_for("every cell to finish", Duration::from_secs(900), || {
        CELLS
            .iter()
            .all(|c| remote.join(c).join("summary.json").is_file())
    });
    let events = read(&run0.join("events.jsonl"));
    assert!(
        events.contains("\"resumed\""),
        "task 0 never resumed:\n{events}"
    );
    for c in CELLS {
        assert_eq!(
            read(&remote.join(c).join("metrics.csv")),
            read(&local.join(c).join("metrics.csv")),
            "{c}: Slurm (requeued) and local differ"
        );
        assert_eq!(
            read(&remote.join(c).join("summary.json")),
            read(&local.join(c).join("summary.json"))
        );
    }

    // A second sweep: cancel task 1 mid-run; status shows it stopped; `sweep run` finishes it.
    let spec2 = tmp.path().join("spec2.toml");
    std::fs::write(&spec2, SPEC.replace("seeds = 2", "seeds = [0]")).unwrap();
    let remote2 = tmp.path().join("slurm2");
    let job2 = submit(&spec2, &remote2);
    let run1 = remote2.join("Pendulum-v1_oac2_s0");
    wait_for(
        "task 1's first checkpoint",
        Duration::from_secs(300),
        || has_checkpoint(&run1) || run1.join("summary.json").is_file(),
    );
    assert!(
        !run1.join("summary.json").is_file(),
        "task 1 finished before it could be cancelled"
    );
    let task = format!("{job2}_1");
    scontrol_or_scancel("scancel", &[&task]);
    wait_for(
        "the cancelled task to leave the queue",
        Duration::from_secs(120),
        || !in_queue(&task),
    );
    wait_for(
        "task 0 of the second sweep",
        Duration::from_secs(300),
        || {
            remote2
                .join("Pendulum-v1_sac_s0")
                .join("summary.json")
                .is_file()
        },
    );
    let st = oac2()
        .args(["sweep", "status"])
        .arg(&remote2)
        .output()
        .unwrap();
    let st = text(&st);
    assert!(
        st.contains("Pendulum-v1_oac2_s0") && st.contains("stopped"),
        "{st}"
    );
    assert!(st.contains("1 done") && st.contains("1 stopped"), "{st}");
    let job3 = submit(&spec2, &remote2);
    assert_ne!(job3, job2);
    assert!(read(&remote2.join("sweep.sbatch")).contains("#SBATCH --array=1\n"));
    wait_for(
        "the cancelled cell to finish",
        Duration::from_secs(600),
        || run1.join("summary.json").is_file(),
    );
    assert_eq!(
        read(&run1.join("metrics.csv")),
        read(&local.join("Pendulum-v1_oac2_s0").join("metrics.csv"))
    );
}
