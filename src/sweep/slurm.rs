//! The Slurm backend: one job array, one task per unfinished cell.
//!
//! `DIR/sweep.sbatch` runs `oac2 sweep task DIR --index $SLURM_ARRAY_TASK_ID` (with `exec`, so
//! the task is the batch step's own process and receives Slurm's signals). `--requeue` lets a
//! preempted or node-failed task run again, and `--signal=B:TERM@grace` sends SIGTERM `grace`
//! seconds before a kill, so the task checkpoints first; whichever way it ends, the next attempt
//! continues from the newest checkpoint and the cell's result is byte-identical to an
//! uninterrupted run. The job id is recorded in `DIR/slurm_jobs` (one per submission).

use super::{Cell, SlurmSpec, SweepError, io_err};
use std::path::{Path, PathBuf};
use std::process::Command;

/// The file the submitted job ids are appended to.
pub const JOBS_FILE: &str = "slurm_jobs";

/// Default seconds between Slurm's SIGTERM and its kill.
pub const DEFAULT_GRACE: u32 = 120;

/// Checks every `[slurm]` string before it can reach the batch script: no control characters
/// (a newline would start a line of its own, a `#SBATCH` flag or a shell command), a non-empty
/// `partition`, `time` in one of Slurm's formats, `mem` as a size, `extra` entries as flags.
/// The error names the field and what was expected.
pub(super) fn check(slurm: &SlurmSpec) -> Result<(), String> {
    let named = [
        ("partition", &slurm.partition),
        ("time", &slurm.time),
        ("mem", &slurm.mem),
        ("account", &slurm.account),
    ];
    for (field, value) in named {
        if let Some(v) = value {
            no_control(&format!("slurm.{field}"), v)?;
        }
    }
    for (i, e) in slurm.extra.iter().enumerate() {
        no_control(&format!("slurm.extra[{i}]"), e)?;
        if !e.starts_with("--") {
            return Err(format!(
                "`slurm.extra[{i}]` = {e:?}: expected an sbatch flag starting with `--` \
                 (e.g. \"--qos=normal\")"
            ));
        }
    }
    if slurm.partition.as_deref() == Some("") {
        return Err("`slurm.partition` = \"\": expected a partition name".into());
    }
    // On an `#SBATCH` line a space would start another option (`"cpu --wrap=…"`); Slurm's
    // partition and account names hold none.
    for (field, value) in [("partition", &slurm.partition), ("account", &slurm.account)] {
        if let Some(v) = value
            && v.chars().any(char::is_whitespace)
        {
            return Err(format!(
                "`slurm.{field}` = {v:?}: expected one name without spaces"
            ));
        }
    }
    if let Some(t) = &slurm.time
        && !is_slurm_time(t)
    {
        return Err(format!(
            "`slurm.time` = {t:?}: expected one of Slurm's time formats: minutes, MM:SS, \
             HH:MM:SS, D-HH, D-HH:MM or D-HH:MM:SS (e.g. \"48:00:00\" or \"2-00:00:00\")"
        ));
    }
    if let Some(m) = &slurm.mem
        && !is_slurm_mem(m)
    {
        return Err(format!(
            "`slurm.mem` = {m:?}: expected a positive integer, optionally followed by K, M, G \
             or T (e.g. \"8G\")"
        ));
    }
    Ok(())
}

/// Refuses a string holding a control character (newline, carriage return, NUL, tab, …).
fn no_control(field: &str, v: &str) -> Result<(), String> {
    match v.chars().find(|c| c.is_control()) {
        Some(c) => Err(format!(
            "`{field}` = {v:?} holds the control character {:?}; expected a single line of \
             printable text",
            c
        )),
        None => Ok(()),
    }
}

/// Whether `s` is a run of ASCII digits.
fn digits(s: &str) -> bool {
    !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit())
}

/// Slurm's `--time` formats: `minutes`, `minutes:seconds`, `hours:minutes:seconds`,
/// `days-hours`, `days-hours:minutes`, `days-hours:minutes:seconds`.
fn is_slurm_time(t: &str) -> bool {
    let (days, rest) = match t.split_once('-') {
        Some((d, r)) => (Some(d), r),
        None => (None, t),
    };
    let parts: Vec<&str> = rest.split(':').collect();
    days.is_none_or(digits) && (1..=3).contains(&parts.len()) && parts.iter().all(|p| digits(p))
}

/// `--mem`: a positive integer with an optional unit K, M, G or T.
fn is_slurm_mem(m: &str) -> bool {
    let number = m.strip_suffix(['K', 'M', 'G', 'T']).unwrap_or(m);
    digits(number) && number.bytes().any(|b| b != b'0')
}

/// Single-quotes `s` for a POSIX shell.
fn sh_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}

/// Compresses sorted indices into Slurm's array syntax (`0-3,5,7-8`).
pub fn array_spec(indices: &[usize]) -> String {
    let mut parts = Vec::new();
    let mut i = 0;
    while i < indices.len() {
        let start = indices[i];
        let mut end = start;
        while i + 1 < indices.len() && indices[i + 1] == end + 1 {
            i += 1;
            end = indices[i];
        }
        parts.push(if start == end {
            start.to_string()
        } else {
            format!("{start}-{end}")
        });
        i += 1;
    }
    parts.join(",")
}

/// The batch script for `cells` (the unfinished ones) of the sweep in `dir` (absolute),
/// running `exe` (absolute).
pub fn script(dir: &Path, exe: &Path, cells: &[Cell], slurm: &SlurmSpec) -> String {
    let dir_s = dir.display().to_string();
    let mut s = String::from("#!/bin/bash\n");
    s.push_str(
        "# Written by `oac2 sweep run --backend slurm`; one array task per unfinished cell.\n",
    );
    s.push_str("#SBATCH --job-name=oac2-sweep\n");
    let indices: Vec<usize> = cells.iter().map(|c| c.index).collect();
    s.push_str(&format!("#SBATCH --array={}\n", array_spec(&indices)));
    s.push_str("#SBATCH --requeue\n");
    let grace = slurm.grace.unwrap_or(DEFAULT_GRACE);
    s.push_str(&format!("#SBATCH --signal=B:TERM@{grace}\n"));
    let cpus = slurm.cpus_per_task.unwrap_or(1);
    s.push_str(&format!("#SBATCH --cpus-per-task={cpus}\n"));
    s.push_str("#SBATCH --ntasks=1\n");
    for (flag, v) in [
        ("partition", &slurm.partition),
        ("time", &slurm.time),
        ("mem", &slurm.mem),
        ("account", &slurm.account),
    ] {
        if let Some(v) = v {
            s.push_str(&format!("#SBATCH --{flag}={v}\n"));
        }
    }
    for e in &slurm.extra {
        s.push_str(&format!("#SBATCH {e}\n"));
    }
    s.push_str(&format!(
        "#SBATCH --output={}/logs/slurm-%A_%a.out\n",
        dir_s
    ));
    s.push_str(&format!(
        "export RAYON_NUM_THREADS=${{SLURM_CPUS_PER_TASK:-{cpus}}}\n"
    ));
    s.push_str(&format!(
        "exec {} sweep task {} --index \"$SLURM_ARRAY_TASK_ID\"\n",
        sh_quote(&exe.display().to_string()),
        sh_quote(&dir_s)
    ));
    s
}

/// Runs a Slurm client command; its stdout on success.
fn slurm_command(program: &str, args: &[&str]) -> Result<String, SweepError> {
    let out = Command::new(program)
        .args(args)
        .output()
        .map_err(|e| SweepError::SlurmMissing {
            program: program.into(),
            message: e.to_string(),
        })?;
    if !out.status.success() {
        return Err(SweepError::Slurm {
            command: format!("{program} {}", args.join(" ")),
            message: String::from_utf8_lossy(&out.stderr).trim().to_string(),
        });
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// Writes `DIR/sweep.sbatch` and submits it with `sbatch --parsable`; records and returns the
/// job id.
pub fn submit(dir: &Path, script_text: &str) -> Result<String, SweepError> {
    let path = dir.join("sweep.sbatch");
    std::fs::write(&path, script_text).map_err(io_err(&path))?;
    let logs = dir.join("logs");
    std::fs::create_dir_all(&logs).map_err(io_err(&logs))?;
    let out = slurm_command("sbatch", &["--parsable", &path.display().to_string()])?;
    // `--parsable` prints `jobid[;cluster]`.
    let id = out.trim().split(';').next().unwrap_or("").to_string();
    if id.is_empty() || !id.bytes().all(|b| b.is_ascii_digit()) {
        return Err(SweepError::Slurm {
            command: "sbatch --parsable".into(),
            message: format!("unexpected output {out:?}"),
        });
    }
    let jobs = dir.join(JOBS_FILE);
    let mut text = std::fs::read_to_string(&jobs).unwrap_or_default();
    text.push_str(&id);
    text.push('\n');
    std::fs::write(&jobs, text).map_err(io_err(&jobs))?;
    Ok(id)
}

/// The job ids recorded in `dir`.
pub fn job_ids(dir: &Path) -> Vec<String> {
    std::fs::read_to_string(dir.join(JOBS_FILE))
        .map(|t| {
            t.lines()
                .map(str::trim)
                .filter(|l| !l.is_empty())
                .map(String::from)
                .collect()
        })
        .unwrap_or_default()
}

/// One array task as Slurm reports it.
#[derive(Clone, Debug, PartialEq)]
pub struct TaskView {
    pub job: String,
    pub index: usize,
    pub state: String,
}

/// Parses `JOBID_INDEX|STATE` lines (`squeue -o %i|%T` / `sacct -P -o JobID,State`); pending
/// ranges like `12_[3-5]` expand to their indices.
pub fn parse_task_lines(text: &str) -> Vec<TaskView> {
    let mut out = Vec::new();
    for line in text.lines() {
        let mut f = line.trim().split('|');
        let (Some(id), Some(state)) = (f.next(), f.next()) else {
            continue;
        };
        let Some((job, idx)) = id.split_once('_') else {
            continue;
        };
        let state = state.split_whitespace().next().unwrap_or("").to_string();
        let idx = idx.trim_start_matches('[').trim_end_matches(']');
        let idx = idx.split('%').next().unwrap_or("");
        for part in idx.split(',') {
            let range = match part.split_once('-') {
                Some((a, b)) => a.parse::<usize>().ok().zip(b.parse::<usize>().ok()),
                None => part.parse::<usize>().ok().map(|a| (a, a)),
            };
            if let Some((a, b)) = range {
                for index in a..=b {
                    out.push(TaskView {
                        job: job.to_string(),
                        index,
                        state: state.clone(),
                    });
                }
            }
        }
    }
    out
}

/// Slurm's view of the sweep's jobs: queued/running tasks from `squeue`, and finished ones from
/// `sacct` where accounting is available. `None` when Slurm's client is not installed.
pub fn queue_view(dir: &Path) -> Option<Vec<TaskView>> {
    let ids = job_ids(dir);
    if ids.is_empty() {
        return None;
    }
    let jobs = ids.join(",");
    let mut view = Vec::new();
    if let Ok(t) = slurm_command(
        "sacct",
        &["-n", "-X", "-P", "-j", &jobs, "-o", "JobID,State"],
    ) {
        view.extend(parse_task_lines(&t));
    }
    let queued = slurm_command("squeue", &["-h", "-r", "-j", &jobs, "-o", "%i|%T"]).ok()?;
    for t in parse_task_lines(&queued) {
        // squeue is the newer word for a task still in the queue.
        view.retain(|v: &TaskView| !(v.job == t.job && v.index == t.index));
        view.push(t);
    }
    view.sort_by(|a, b| (&a.job, a.index).cmp(&(&b.job, b.index)));
    Some(view)
}

/// The absolute form of `p` (relative to the current directory).
pub fn absolute(p: &Path) -> Result<PathBuf, SweepError> {
    std::path::absolute(p).map_err(io_err(p))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn array_ranges_compress_runs_of_indices() {
        assert_eq!(array_spec(&[0, 1, 2, 3, 5, 7, 8]), "0-3,5,7-8");
        assert_eq!(array_spec(&[4]), "4");
        assert_eq!(array_spec(&[]), "");
    }

    #[test]
    fn task_lines_parse_running_and_pending_ranges() {
        let v = parse_task_lines("12_3|RUNNING\n12_[5-6,9]|PENDING\n13|RUNNING\nbad\n");
        let got: Vec<(usize, &str)> = v.iter().map(|t| (t.index, t.state.as_str())).collect();
        assert_eq!(
            got,
            [
                (3, "RUNNING"),
                (5, "PENDING"),
                (6, "PENDING"),
                (9, "PENDING")
            ]
        );
        assert_eq!(
            parse_task_lines("7_2|CANCELLED by 0\n")[0].state,
            "CANCELLED"
        );
    }

    #[test]
    fn script_has_requeue_signal_array_and_exec() {
        let spec = super::super::Spec::parse(
            "envs = [\"Pendulum-v1\"]\nalgos = [\"sac\", \"oac\"]\nseeds = 2\ntotal_steps = 20000\n\
             [slurm]\npartition = \"cpu\"\ncpus_per_task = 2\ngrace = 90\nextra = [\"--qos=low\"]\n",
            Path::new("s"),
        )
        .unwrap();
        let cells = spec.cells(Path::new("s")).unwrap();
        let todo: Vec<Cell> = cells.into_iter().filter(|c| c.index != 2).collect();
        let s = script(
            Path::new("/sw eep"),
            Path::new("/bin/oac2"),
            &todo,
            &spec.slurm,
        );
        for want in [
            "#SBATCH --array=0-1,3\n",
            "#SBATCH --requeue\n",
            "#SBATCH --signal=B:TERM@90\n",
            "#SBATCH --cpus-per-task=2\n",
            "#SBATCH --partition=cpu\n",
            "#SBATCH --qos=low\n",
            "exec '/bin/oac2' sweep task '/sw eep' --index \"$SLURM_ARRAY_TASK_ID\"\n",
        ] {
            assert!(s.contains(want), "{want:?} not in\n{s}");
        }
    }
}
