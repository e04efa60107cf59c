//! `cargo xtask bench-peers`: our figures and the peers' (`../shared/peers`), measured back to
//! back on this machine, written as one table of ratios (`docs/benchmarks.md`, issue #16).
//!
//! No process holds both sides (ours is Rust, the peers are Python), so every row alternates
//! ours / peer / ours / peer (two passes; one with `--quick`), the peer's repetitions split
//! between its passes. Ours comes from criterion's `estimates.json` (the median estimate) or
//! from `bench-record <key> <value>` lines the benches print; the peers' from the JSON that
//! `xtask/peers_driver.py` writes (the peer scripts' own case builders and timers, restricted
//! to the cases a row compares against). Every ratio is a speed ratio: above 1, ours is faster.
//!
//! Options: `--rows 1,3` (some rows), `--quick` (short repetitions, the end-to-end row from
//! step 2000 to 4000: a test of the tool, not a measurement), `--out FILE` (default
//! `docs/benchmarks.md`), `--keep-contended` (the peers re-run no repetition disturbed by other
//! processes and wait at most 1 s for a quiet machine: for trial runs on a loaded machine),
//! `--combine A.md B.md …` (measures nothing: merges the rows of files this task wrote, e.g.
//! rows 1–4 and row 5 taken in separate runs; the last file that has a row wins), `--windows
//! A.md B.md …` (measures nothing: every line across several runs of this task on one machine
//! — windows — with the median ratio, its range and in how many it met its goal; default
//! output `docs/benchmarks-windows.md`, see [`crate::bench_windows`]), `--repeat N` (the whole
//! measurement N times, each run's file in `target/peers/` named by its start, the last run
//! also as `--out`, and the windows table over them — and over earlier runs given with
//! `--windows` — beside it as `<out>-windows.md`: on a shared or virtual machine one run's
//! verdict is its half hour's, several say how often a line meets its goal).
//!
//! Every file says how much of the cores' time the host took meanwhile (steal, from
//! `/proc/stat`), over the whole run and per row: a virtual machine's vCPUs that wait for the
//! host slow every figure taken then, ours and the peers' alike but not always equally.
//!
//! Estimated time on 2 idle cores: ≈ 30 min for the whole pass, most of it row 5 (four
//! training runs of 20 000 steps, one after another).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

/// What the command line asked for.
#[derive(Debug, PartialEq)]
pub struct Options {
    pub rows: Vec<u8>,
    pub quick: bool,
    pub out: Option<PathBuf>,
    pub keep_contended: bool,
    /// `--combine A.md B.md …`: no measurement; the rows of files this task wrote, merged.
    pub combine: Vec<PathBuf>,
    /// `--windows A.md B.md …`: no measurement; every line across runs of this task
    /// ([`crate::bench_windows`]). With `--repeat`: earlier runs the windows table adds.
    pub windows: Vec<PathBuf>,
    /// `--repeat N`: the whole measurement N times, one file per run, then the windows
    /// table over them.
    pub repeat: usize,
}

/// The most runs `--repeat` takes (each is ≈ 20 minutes).
pub const MAX_REPEAT: usize = 12;

/// Parses the arguments after `bench-peers`.
pub fn parse_args(args: &[&str]) -> Result<Options, String> {
    let mut o = Options {
        rows: vec![1, 2, 3, 4, 5],
        quick: false,
        out: None,
        keep_contended: false,
        combine: Vec::new(),
        windows: Vec::new(),
        repeat: 1,
    };
    let mut it = args.iter();
    while let Some(&a) = it.next() {
        match a {
            "--quick" => o.quick = true,
            "--combine" => {
                o.combine = files_after(&mut it);
                if o.combine.is_empty() {
                    return Err("--combine needs the files to merge".into());
                }
            }
            "--windows" => {
                o.windows = files_after(&mut it);
                if o.windows.is_empty() {
                    return Err("--windows needs the files written by bench-peers".into());
                }
            }
            "--repeat" => {
                let v = it
                    .next()
                    .ok_or("--repeat needs a number of runs, e.g. `--repeat 3`")?;
                o.repeat = match v.parse::<usize>() {
                    Ok(n @ 2..=MAX_REPEAT) => n,
                    _ => {
                        return Err(format!(
                            "--repeat {v:?}: expected a number of runs from 2 to {MAX_REPEAT}"
                        ));
                    }
                };
            }
            "--keep-contended" => o.keep_contended = true,
            "--rows" => {
                let v = it.next().ok_or("--rows needs a value, e.g. `--rows 1,3`")?;
                o.rows = parse_rows(v)?;
            }
            "--out" => {
                let v = it.next().ok_or("--out needs a file name")?;
                o.out = Some(PathBuf::from(v));
            }
            other => {
                return Err(format!(
                    "bench-peers: unknown argument {other:?}; expected --rows LIST, --quick, \
                     --out FILE, --keep-contended, --repeat N, --combine FILE… or --windows \
                     FILE…"
                ));
            }
        }
    }
    Ok(o)
}

/// The arguments up to the next option (`--…`): the files of `--combine` / `--windows`.
fn files_after(it: &mut std::slice::Iter<'_, &str>) -> Vec<PathBuf> {
    let mut files = Vec::new();
    while let Some(f) = it.as_slice().first().filter(|f| !f.starts_with("--")) {
        files.push(PathBuf::from(f));
        it.next();
    }
    files
}

/// A file this task wrote, read and parsed; errors name the file.
pub fn read_written(path: &Path) -> Result<Written, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    parse_written(&text).map_err(|e| format!("{}: {e}", path.display()))
}

/// Writes one of the task's files and says so.
fn write_out(path: &Path, text: &str) -> Result<bool, String> {
    std::fs::write(path, text).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    eprintln!("bench-peers: wrote {}", path.display());
    Ok(true)
}

/// `1,3` → `[1, 3]`; every entry one of 1–5.
pub fn parse_rows(v: &str) -> Result<Vec<u8>, String> {
    let mut rows = Vec::new();
    for part in v.split(',') {
        match part.trim().parse::<u8>() {
            Ok(n @ 1..=5) if !rows.contains(&n) => rows.push(n),
            _ => {
                return Err(format!(
                    "--rows {v:?}: {part:?} is not a row number 1–5 (or is repeated)"
                ));
            }
        }
    }
    rows.sort_unstable();
    Ok(rows)
}

/// The median estimate (seconds) of a criterion `estimates.json`.
pub fn parse_estimate(json: &str) -> Result<f64, String> {
    let v: serde_json::Value = serde_json::from_str(json).map_err(|e| format!("not JSON: {e}"))?;
    v["median"]["point_estimate"]
        .as_f64()
        .map(|ns| ns * 1e-9)
        .ok_or_else(|| "no median.point_estimate".into())
}

/// The folder under `base` (criterion's output, `target/criterion`) whose `new/benchmark.json`
/// names the benchmark `full_id` (criterion turns some characters of an id into `_` in folder
/// names, so the id is matched, not the path).
pub fn find_criterion_dir(base: &Path, full_id: &str) -> Result<PathBuf, String> {
    let mut stack = vec![(base.to_path_buf(), 0)];
    while let Some((dir, depth)) = stack.pop() {
        if let Ok(text) = std::fs::read_to_string(dir.join("new/benchmark.json"))
            && let Ok(v) = serde_json::from_str::<serde_json::Value>(&text)
            && v["full_id"].as_str() == Some(full_id)
        {
            return Ok(dir);
        }
        if depth < 4
            && let Ok(rd) = std::fs::read_dir(&dir)
        {
            for e in rd.flatten() {
                let p = e.path();
                let name = e.file_name();
                if p.is_dir() && name != "new" && name != "base" && name != "report" {
                    stack.push((p, depth + 1));
                }
            }
        }
    }
    Err(format!(
        "no criterion results for {full_id:?} under {}",
        base.display()
    ))
}

/// The `bench-record <key> <value>` lines of a bench's output.
pub fn parse_records(stdout: &str) -> BTreeMap<String, f64> {
    stdout
        .lines()
        .filter_map(|l| {
            let mut w = l.strip_prefix("bench-record ")?.split_whitespace();
            let (k, v) = (w.next()?, w.next()?.parse().ok()?);
            w.next().is_none().then(|| (k.to_string(), v))
        })
        .collect()
}

/// The peer driver's output: case name → repetition samples (and flagged repetitions).
pub fn parse_peer(json: &str) -> Result<PeerSamples, String> {
    let v: serde_json::Value = serde_json::from_str(json).map_err(|e| format!("not JSON: {e}"))?;
    let cases = v["cases"].as_object().ok_or("no \"cases\" object")?;
    cases
        .iter()
        .map(|(k, c)| {
            let samples: Option<Vec<f64>> = c["samples"]
                .as_array()
                .map(|a| a.iter().filter_map(|x| x.as_f64()).collect());
            match samples {
                Some(s) if !s.is_empty() => Ok((k.clone(), (s, c["flagged"].as_u64()))),
                _ => Err(format!("case {k:?} has no samples")),
            }
        })
        .collect()
}

/// Median (the mean of the middle two for an even count); NaN for none.
pub fn median(xs: &[f64]) -> f64 {
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

/// `--` for a missing or non-finite figure; 3 significant digits otherwise (no exponent).
pub fn fmt_sig(x: f64) -> String {
    if !x.is_finite() {
        return "--".into();
    }
    let mag = if x == 0.0 {
        0
    } else {
        x.abs().log10().floor() as i32
    };
    let decimals = (2 - mag).clamp(0, 6) as usize;
    format!("{x:.decimals$}")
}

/// One line of the table.
#[derive(Clone, Debug, PartialEq)]
pub struct Line {
    pub what: String,
    pub ours: String,
    pub peer: String,
    /// Ours over the peer as speeds (or the share of peak), NaN when not measured.
    pub ratio: f64,
    /// The goal for `ratio` (`None`: reported only).
    pub goal: Option<f64>,
    /// `ratio` is a share (of a peak), printed without `×`.
    pub share: bool,
    /// The highest `ratio` this machine allows, from a bound measured in the same row (the
    /// row's notes say which); `None` where no bound is measured.
    pub ceiling: Option<f64>,
}

/// The table's header and rule, one column per field of [`Line::markdown`].
pub const TABLE_HEAD: &str = "| row | ours | peer | ratio | ceiling here | goal | |\n\
                              |---|---|---|---|---|---|---|\n";

impl Line {
    /// `| what | ours | peer | ratio | ceiling | goal | verdict |`; the verdict of a missed
    /// goal says whether the measured ceiling leaves room for it ("not met") or not ("above
    /// the ceiling").
    pub fn markdown(&self) -> String {
        let x = if self.share { "" } else { "×" };
        let shown = |v: f64| {
            if v.is_finite() {
                format!("{}{x}", fmt_sig(v))
            } else {
                "--".into()
            }
        };
        let ratio = shown(self.ratio);
        let ceiling = self.ceiling.map_or("—".into(), shown);
        let (goal, met) = match self.goal {
            None => ("—".to_string(), "—"),
            Some(g) => (
                format!("≥ {}{x}", fmt_sig(g)),
                if !self.ratio.is_finite() {
                    "--"
                } else if self.ratio >= g {
                    "met"
                } else if self.ceiling.is_some_and(|c| c < g) {
                    "not met: above the ceiling"
                } else {
                    "not met"
                },
            ),
        };
        format!(
            "| {} | {} | {} | {ratio} | {ceiling} | {goal} | {met} |",
            self.what, self.ours, self.peer
        )
    }
}

/// A measured row of the issue: its lines, commands, load and duration.
struct Section {
    /// Starts with the row number and a dot (`1. SAC update …`).
    title: String,
    /// UTC start time.
    date: String,
    lines: Vec<Line>,
    commands: Vec<String>,
    notes: Vec<String>,
    load_before: f64,
    load_after: f64,
    /// The host's steal over the row ([`steal_between`]).
    steal: Option<f64>,
    secs: f64,
}

/// A command to run, printed in the file exactly as run (environment, program, arguments).
struct Cmd {
    env: Vec<(String, String)>,
    program: String,
    args: Vec<String>,
    dir: PathBuf,
}

impl Cmd {
    fn new(dir: &Path, program: impl Into<String>) -> Cmd {
        Cmd {
            env: Vec::new(),
            program: program.into(),
            args: Vec::new(),
            dir: dir.to_path_buf(),
        }
    }
    fn env(mut self, k: &str, v: impl Into<String>) -> Cmd {
        self.env.push((k.into(), v.into()));
        self
    }
    fn args<S: Into<String>>(mut self, a: impl IntoIterator<Item = S>) -> Cmd {
        self.args.extend(a.into_iter().map(Into::into));
        self
    }
    /// The same command run by `taskset -c <cpu>`: on that one core only.
    fn pinned(self, cpu: usize) -> Cmd {
        let mut args = vec!["-c".to_string(), cpu.to_string(), self.program];
        args.extend(self.args);
        Cmd {
            program: "taskset".into(),
            args,
            ..self
        }
    }
    /// Shell form, run from the workspace root: paths relative to it, the peers' Python as
    /// `$PY`, cargo as `cargo`, and without the variables `.cargo/config.toml` sets anyway.
    fn shown(&self, ctx: &Ctx) -> String {
        let root = ctx.root.display().to_string();
        let parent = ctx.root.parent().map(|p| p.display().to_string());
        let short = |s: &str| {
            if s == ctx.cargo {
                return "cargo".to_string();
            }
            let s = s.replace(&ctx.py, "$PY");
            if let Some(rest) = s.strip_prefix(&format!("{root}/")) {
                return rest.to_string();
            }
            match parent
                .as_deref()
                .and_then(|p| s.strip_prefix(&format!("{p}/")))
            {
                Some(rest) => format!("../{rest}"),
                None => s,
            }
        };
        let quote = |s: String| {
            if s.chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_./=,:$".contains(c))
            {
                s
            } else {
                format!("'{s}'")
            }
        };
        let mut out: Vec<String> = self
            .env
            .iter()
            .filter(|(k, _)| k != "LD_LIBRARY_PATH" && k != "MUJOCO_DYNAMIC_LINK_DIR")
            .map(|(k, v)| format!("{k}={}", quote(short(v))))
            .collect();
        out.push(short(&self.program));
        out.extend(self.args.iter().map(|a| quote(short(a))));
        out.join(" ")
    }
    /// Runs it, its stdout returned (and appended to the log); stderr passes through.
    fn run(&self, ctx: &Ctx) -> Result<String, String> {
        eprintln!("bench-peers: {}", self.shown(ctx));
        let out = Command::new(&self.program)
            .args(&self.args)
            .envs(self.env.iter().map(|(k, v)| (k, v)))
            .current_dir(&self.dir)
            .stderr(std::process::Stdio::inherit())
            .output()
            .map_err(|e| format!("could not start {}: {e}", self.program))?;
        let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
        let mut log = format!("$ {}\n{stdout}\n", self.shown(ctx));
        if !out.status.success() {
            log.push_str(&format!("exit: {}\n", out.status));
        }
        let _ = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(ctx.results.join("bench-peers.log"))
            .and_then(|mut f| std::io::Write::write_all(&mut f, log.as_bytes()));
        if out.status.success() {
            Ok(stdout)
        } else {
            Err(format!(
                "`{}` failed ({}); its output is in {}",
                self.shown(ctx),
                out.status,
                ctx.results.join("bench-peers.log").display()
            ))
        }
    }
}

/// Paths and settings shared by the rows.
struct Ctx {
    root: PathBuf,
    lib: PathBuf,
    cargo: String,
    py: String,
    peers: PathBuf,
    results: PathBuf,
    quick: bool,
    keep_contended: bool,
}

impl Ctx {
    /// Ours/peer passes per row.
    fn passes(&self) -> usize {
        if self.quick { 1 } else { 2 }
    }
    /// Peer repetitions in pass `p` of `total` split over the passes.
    fn peer_reps(&self, total: usize, p: usize) -> usize {
        if self.quick {
            2
        } else {
            let n = self.passes();
            total / n + usize::from(p < total % n)
        }
    }
    fn cargo_bench(&self, bench: &str, filter: Option<&str>) -> Cmd {
        let (warm, meas) = if self.quick { ("0.5", "1") } else { ("1", "3") };
        let mut c = Cmd::new(&self.root, &self.cargo)
            .env("MUJOCO_DYNAMIC_LINK_DIR", self.lib.display().to_string())
            .args(["bench", "--bench", bench, "--"]);
        if let Some(f) = filter {
            c = c.args([f, "--warm-up-time", warm, "--measurement-time", meas]);
        }
        c
    }
    fn peer(&self, row: &str, reps: usize, pass: usize) -> (Cmd, PathBuf) {
        let out = self.results.join(format!("{row}-{pass}.json"));
        let mut c = Cmd::new(&self.root, &self.py)
            .env("PEERS_DIR", self.peers.display().to_string())
            .env("PEERS_RESULTS", self.results.display().to_string())
            .args([
                self.root
                    .join("xtask/peers_driver.py")
                    .display()
                    .to_string(),
                row.to_string(),
                "--reps".into(),
                reps.to_string(),
                "--out".into(),
                out.display().to_string(),
            ]);
        if self.keep_contended {
            c = c.args(["--keep-contended", "--max-wait", "1"]);
        }
        (c, out)
    }
    /// The median estimate (seconds) of the criterion benchmark `full_id` from its last run.
    fn criterion(&self, full_id: &str) -> Result<f64, String> {
        let base = self.root.join("target/criterion");
        let dir = find_criterion_dir(&base, full_id)?;
        let p = dir.join("new/estimates.json");
        let text =
            std::fs::read_to_string(&p).map_err(|e| format!("cannot read {}: {e}", p.display()))?;
        parse_estimate(&text).map_err(|e| format!("{}: {e}", p.display()))
    }
}

/// Peer samples merged over passes: case → (samples, flagged repetitions if counted).
type PeerSamples = BTreeMap<String, (Vec<f64>, Option<u64>)>;

fn merge(into: &mut PeerSamples, from: PeerSamples) {
    for (k, (s, f)) in from {
        let e = into.entry(k).or_insert((Vec::new(), Some(0)));
        e.0.extend(s);
        e.1 = match (e.1, f) {
            (Some(a), Some(b)) => Some(a + b),
            _ => None,
        };
    }
}

fn run_peer(
    ctx: &Ctx,
    row: &str,
    reps: usize,
    pass: usize,
) -> Result<(PeerSamples, String), String> {
    let (cmd, out) = ctx.peer(row, reps, pass);
    cmd.run(ctx)?;
    let text =
        std::fs::read_to_string(&out).map_err(|e| format!("cannot read {}: {e}", out.display()))?;
    Ok((
        parse_peer(&text).map_err(|e| format!("{}: {e}", out.display()))?,
        cmd.shown(ctx),
    ))
}

fn peer_median(p: &PeerSamples, case: &str) -> Result<f64, String> {
    p.get(case)
        .map(|(s, _)| median(s))
        .ok_or_else(|| format!("the peer reported no case {case:?}"))
}

fn flag_note(p: &PeerSamples) -> String {
    let (mut n, mut flagged, mut counted) = (0, 0, true);
    for (s, f) in p.values() {
        n += s.len();
        match f {
            Some(f) => flagged += f,
            None => counted = false,
        }
    }
    if counted {
        format!("peer: {n} samples kept, {flagged} of them flagged as contended by the peers' gate")
    } else {
        format!("peer: {n} samples, contention gate off (`--keep-contended`)")
    }
}

/// `lscpu`'s "Model name" line, with its family and model numbers ([`cpu_said`]).
fn cpu_model() -> String {
    Command::new("lscpu")
        .output()
        .ok()
        .and_then(|o| cpu_said(&String::from_utf8_lossy(&o.stdout)))
        .unwrap_or_else(|| "unknown (lscpu gave no model name)".into())
}

/// The CPU as `lscpu` names it, e.g. `AMD EPYC (family 26, model 2)`: a VM's model name is
/// often the vendor's line alone, the same for a Zen 3 and a Zen 5, and the family and model
/// numbers tell the generations apart. `None` without a "Model name" line.
pub fn cpu_said(lscpu: &str) -> Option<String> {
    let field = |name: &str| {
        lscpu.lines().find_map(|l| {
            let (k, v) = l.split_once(':')?;
            (k.trim() == name).then(|| v.trim().to_string())
        })
    };
    let name = field("Model name").filter(|n| !n.is_empty())?;
    Some(match (field("CPU family"), field("Model")) {
        (Some(f), Some(m)) if !f.is_empty() && !m.is_empty() => {
            format!("{name} (family {f}, model {m})")
        }
        _ => name,
    })
}

/// What the peers' Python prints for [`peer_versions`]: its version, then a line per package.
const VERSIONS_PY: &str = r#"import sys, importlib.metadata as m
print("Python", sys.version.split()[0])
for p in ("numpy", "scipy", "jax", "jaxlib", "torch", "stable-baselines3", "sbx-rl", "gymnasium", "mujoco"):
    try:
        print(p, m.version(p))
    except m.PackageNotFoundError:
        print(p, "missing")
"#;

/// The versions of the peers' Python and packages, one line for the file's head: a peer's
/// speed is its version's as much as the machine's (a scipy or JAX release can move a ratio
/// more than our code did), so a table names what it measured against.
fn peer_versions(ctx: &Ctx) -> String {
    Cmd::new(&ctx.root, &ctx.py)
        .args(["-c", VERSIONS_PY])
        .run(ctx)
        .map_or_else(|e| format!("not read ({e})"), |out| versions_said(&out))
}

/// `name version` lines joined as `Python 3.11.7; numpy 2.4.6, scipy 1.17.1, …`.
pub fn versions_said(out: &str) -> String {
    let mut python = None;
    let mut packages = Vec::new();
    for l in out.lines().map(str::trim).filter(|l| !l.is_empty()) {
        match l.split_once(' ') {
            Some(("Python", v)) => python = Some(v.trim()),
            Some((p, v)) => packages.push(format!("{p} {}", v.trim())),
            None => packages.push(l.to_string()),
        }
    }
    match python {
        Some(v) => format!("Python {v}; {}", packages.join(", ")),
        None => packages.join(", "),
    }
}

/// The widest x86 SIMD level in `/proc/cpuinfo`'s flags line.
pub fn simd_level(cpuinfo: &str) -> &'static str {
    let flags: Vec<&str> = cpuinfo
        .lines()
        .find(|l| l.starts_with("flags"))
        .map(|l| l.split_whitespace().collect())
        .unwrap_or_default();
    let has = |f: &str| flags.contains(&f);
    if has("avx512f") {
        "AVX-512"
    } else if has("avx2") && has("fma") {
        "AVX2 + FMA"
    } else if has("avx") {
        "AVX"
    } else if has("sse4_2") {
        "SSE4.2"
    } else {
        "unknown"
    }
}

/// The 1-minute load average.
fn load1() -> f64 {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse().ok())
        .unwrap_or(f64::NAN)
}

fn utc_now() -> String {
    Command::new("date")
        .args(["-u", "+%Y-%m-%d %H:%M UTC"])
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_default()
}

/// One core's f32 FMA peak as row 1 divides by.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Peak {
    /// GFLOP/s the shares are taken of.
    gflops: f64,
    /// The probe's best reading (below `gflops` when faer's GEMM ran faster).
    probe: f64,
}

impl Peak {
    /// Whether faer's GEMM ran faster than the probe read, so `gflops` is the GEMM's rate.
    fn raised_to_gemm(&self) -> bool {
        self.gflops > self.probe
    }
}

/// The peak from the probe's readings (one per pass) and faer's one-thread GEMM rates: the
/// best probe reading (the host and preemption only ever slow a run down), raised to the best
/// GEMM rate if that is higher — no kernel outruns the peak, so a probe read below one is low
/// (Zen 3, 2026-12-22: the probe 87.3 GFLOP/s, the GEMM 92.9). `None` without readings.
fn fma_peak(probe: &[f64], gemm: &[f64]) -> Option<Peak> {
    let best = |xs: &[f64]| {
        xs.iter()
            .copied()
            .filter(|x| x.is_finite())
            .reduce(f64::max)
    };
    let probe = best(probe)?;
    let gflops = best(gemm).map_or(probe, |g| g.max(probe));
    Some(Peak { gflops, probe })
}

/// Row 1: SAC update at three dims vs JAX jit + scan10 and PyTorch tuned; shares of peak.
fn row_sac(ctx: &Ctx) -> Result<Section, String> {
    const DIMS: [(&str, &str, &str); 3] = [
        ("Hopper", "hopper_11_3", "hopper"),
        ("HalfCheetah", "halfcheetah_17_6", "halfcheetah"),
        ("Ant", "ant_105_8", "ant"),
    ];
    let mut ours: BTreeMap<&str, Vec<f64>> = BTreeMap::new();
    let mut records = BTreeMap::new();
    // Per pass: `bench-record` figures that are medians over the passes (one-thread CPU
    // seconds per update, the one-thread GEMM rate).
    let mut per_pass: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let mut peer = PeerSamples::new();
    let mut commands = Vec::new();
    for p in 0..ctx.passes() {
        let cmd = ctx.cargo_bench("sac", Some("^sac_update/"));
        records = parse_records(&cmd.run(ctx)?);
        for (k, v) in &records {
            if k.starts_with("sac_update_one_thread_secs/")
                || k == "gemm_gflops_one_thread"
                || k == "fma_peak_gflops_one_core"
            {
                per_pass.entry(k.clone()).or_default().push(*v);
            }
        }
        commands.push(cmd.shown(ctx));
        for (_, id, _) in DIMS {
            ours.entry(id)
                .or_default()
                .push(1.0 / ctx.criterion(&format!("sac_update/{id}"))?);
        }
        let (s, shown) = run_peer(ctx, "sac_update", ctx.peer_reps(11, p), p)?;
        merge(&mut peer, s);
        commands.push(shown);
    }
    let of_passes = |k: &str| per_pass.get(k).map(|v| median(v));
    let gemm_one = of_passes("gemm_gflops_one_thread");
    let probe = per_pass.get("fma_peak_gflops_one_core");
    let gemm_runs = per_pass.get("gemm_gflops_one_thread");
    let peak = probe.and_then(|p| fma_peak(p, gemm_runs.map_or(&[][..], Vec::as_slice)));
    let mut lines = Vec::new();
    for (env, id, short) in DIMS {
        let o = median(&ours[id]);
        let jax = peer_median(&peer, &format!("{env}/jax_jit_scan10"))?;
        let torch = peer_median(&peer, &format!("{env}/pytorch_tuned"))?;
        let flops = records.get(&format!("sac_update_flops/{short}")).copied();
        // Updates/s if the update's GEMM FLOPs ran at the FMA peak on both cores.
        let at_peak = flops.zip(peak).map(|(f, g)| 2.0 * g.gflops * 1e9 / f);
        lines.push(Line {
            what: format!("SAC update, {env}: vs JAX jit + scan10 (updates/s)"),
            ours: fmt_sig(o),
            peer: fmt_sig(jax),
            ratio: o / jax,
            goal: Some(1.5),
            share: false,
            ceiling: at_peak.map(|u| u / jax),
        });
        lines.push(Line {
            what: format!("SAC update, {env}: vs PyTorch eager-tuned (updates/s)"),
            ours: fmt_sig(o),
            peer: fmt_sig(torch),
            ratio: o / torch,
            goal: None,
            share: false,
            ceiling: None,
        });
        let share = |ups: f64| match (flops, peak) {
            (Some(f), Some(g)) => ups * f / (2.0 * g.gflops * 1e9),
            _ => f64::NAN,
        };
        lines.push(Line {
            what: format!("SAC update, {env}: share of the FMA peak of 2 cores (ours, JAX)"),
            ours: fmt_sig(share(o)),
            peer: fmt_sig(share(jax)),
            ratio: share(o),
            goal: Some(0.75),
            share: true,
            ceiling: None,
        });
        // The goal as the issue words it: one core. CPU time of an update on a one-thread
        // pool; the ceiling is faer's 256³ GEMM on one thread (an update made of nothing but
        // such GEMMs).
        let one = of_passes(&format!("sac_update_one_thread_secs/{short}"));
        let one_share = match (flops, one, peak) {
            (Some(f), Some(t), Some(g)) => f / t / (g.gflops * 1e9),
            _ => f64::NAN,
        };
        lines.push(Line {
            what: format!(
                "SAC update, {env}: share of the FMA peak of one core, on one thread (ours)"
            ),
            ours: fmt_sig(one_share),
            peer: "—".into(),
            ratio: one_share,
            goal: Some(0.75),
            share: true,
            ceiling: gemm_one.zip(peak).map(|(r, g)| r / g.gflops),
        });
    }
    let mut notes = vec![flag_note(&peer)];
    notes.push(match peak {
        Some(g) => format!(
            "FMA peak (benches/sac.rs probe, one core, the best of its readings over the \
             passes{}): {} GFLOP/s; share = updates/s × GEMM \
             FLOPs per update / (2 × peak), both sides on 2 threads; the ratio column of the \
             share lines is ours; the ceiling of the JAX lines is the update's GEMM FLOPs at \
             that peak on both cores (nothing else costing time) over JAX's updates/s; the \
             one-core share is the GEMM FLOPs over the CPU time of an update on a one-thread \
             pool (median of the passes) and that peak, its ceiling faer's 256³ GEMM on one \
             thread ({} GFLOP/s) over the peak",
            if g.raised_to_gemm() {
                format!(
                    ", {} GFLOP/s, raised to faer's one-thread GEMM rate, which ran faster: a \
                     kernel's rate bounds the peak from below",
                    fmt_sig(g.probe)
                )
            } else {
                String::new()
            },
            fmt_sig(g.gflops),
            gemm_one.map_or("--".into(), fmt_sig)
        ),
        None => "no FMA peak: the CPU has neither AVX-512 nor AVX2 + FMA".into(),
    });
    Ok(Section {
        title: "1. SAC update, batch 256, [256, 256], f32 (`Sac::update`, 2 threads)".into(),
        lines,
        commands,
        notes,
        date: String::new(),
        load_before: 0.0,
        load_after: 0.0,
        steal: None,
        secs: 0.0,
    })
}

/// Row 2: `h + H` at B = 1 and 256, HalfCheetah and Ant dims, vs JAX.
fn row_qub(ctx: &Ctx) -> Result<Section, String> {
    const CASES: [(&str, &str, usize, f64); 4] = [
        ("HalfCheetah", "halfcheetah", 1, 5.0),
        ("HalfCheetah", "halfcheetah", 256, 1.5),
        ("Ant", "ant", 1, 5.0),
        ("Ant", "ant", 256, 1.5),
    ];
    let mut ours: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let mut records: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let mut peer = PeerSamples::new();
    let mut commands = Vec::new();
    for p in 0..ctx.passes() {
        let cmd = ctx.cargo_bench("tape", Some("^qub/h_and_H/(halfcheetah|ant)/B(1|256)$"));
        for (k, v) in parse_records(&cmd.run(ctx)?) {
            records.entry(k).or_default().push(v);
        }
        commands.push(cmd.shown(ctx));
        for (_, id, b, _) in CASES {
            let key = format!("qub/h_and_H/{id}/B{b}");
            let t = ctx.criterion(&key)?;
            ours.entry(key).or_default().push(t * 1e6);
        }
        let (s, shown) = run_peer(ctx, "qub", ctx.peer_reps(11, p), p)?;
        merge(&mut peer, s);
        commands.push(shown);
    }
    let mut lines = Vec::new();
    for (env, id, b, goal) in CASES {
        let o = median(&ours[&format!("qub/h_and_H/{id}/B{b}")]);
        let j = peer_median(&peer, &format!("{env}/B{b}"))?;
        // One state: each core reads one critic's weights once per call, at best at the
        // rate its cache delivers them.
        let read = records
            .get(&format!("qub/h_and_H/{id}/B{b}/l2_read_one_critic_us"))
            .map(|v| median(v));
        lines.push(Line {
            what: format!("h + H, {env}, B = {b}: vs JAX jit(vmap(grad, hessian)) (µs)"),
            ours: fmt_sig(o),
            peer: fmt_sig(j),
            ratio: j / o,
            goal: Some(goal),
            share: false,
            ceiling: read.map(|r| j / r),
        });
    }
    let mut notes = vec![
        flag_note(&peer),
        "the ceiling at B = 1: JAX's time over the time one core takes to read one \
         critic's weights from its cache (benches/tape.rs, the median of the L2 read \
         measured beside the row path): with a critic per core, no call can take less"
            .into(),
    ];
    for (env, id, b, _) in CASES.into_iter().filter(|c| c.2 == 1) {
        let of = |what: &str| {
            records
                .get(&format!("qub/h_and_H/{id}/B{b}/{what}"))
                .map(|v| median(v))
        };
        if let Some(n) = handoff_note(
            env,
            of("two_cores_us"),
            of("one_thread_us"),
            of("partner_handoff_us"),
        ) {
            notes.push(n);
        }
    }
    Ok(Section {
        title: "2. `h + H` of Q_UB (OAC2's gradient and Hessian in the action)".into(),
        lines,
        commands,
        notes,
        date: String::new(),
        load_before: 0.0,
        load_after: 0.0,
        steal: None,
        secs: 0.0,
    })
}

/// A one-state call on two cores and on one thread, and a bare round trip to the partner
/// thread and back (benches/tape.rs' interleaved medians, µs): what the second core brings and
/// what handing work to it costs by itself, in this window.
fn handoff_note(
    env: &str,
    two: Option<f64>,
    one: Option<f64>,
    handoff: Option<f64>,
) -> Option<String> {
    let (two, one, handoff) = (two?, one?, handoff?);
    Some(format!(
        "{env} at B = 1, in the same minutes (benches/tape.rs, interleaved, medians over the \
         passes): the call on two cores {} µs, on one thread {} µs ({}× on two; on one core \
         the two critics' weights share its L2), a bare round trip to the second core (a task \
         it must run, handed over and back) {} µs",
        fmt_sig(two),
        fmt_sig(one),
        fmt_sig(one / two),
        fmt_sig(handoff)
    ))
}

/// Row 3: one OAC2 solve, d = 6, lone and batched, vs SLSQP.
fn row_solve(ctx: &Ctx) -> Result<Section, String> {
    let mut lone = Vec::new();
    let mut batched = Vec::new();
    let mut peer = PeerSamples::new();
    let mut commands = Vec::new();
    for p in 0..ctx.passes() {
        let cmd = ctx
            .cargo_bench(
                "explore",
                Some("^explore_d6/oac2_paper/(single|batch256_1thread)$"),
            )
            .env("OAC2_EXPLORE_TABLE", "0");
        cmd.run(ctx)?;
        commands.push(cmd.shown(ctx));
        lone.push(ctx.criterion("explore_d6/oac2_paper/single")? * 1e6);
        batched.push(ctx.criterion("explore_d6/oac2_paper/batch256_1thread")? * 1e6 / 256.0);
        let (s, shown) = run_peer(ctx, "oac2_solve", ctx.peer_reps(7, p), p)?;
        merge(&mut peer, s);
        commands.push(shown);
    }
    let diag = peer_median(&peer, "d6/diag")? * 1e3;
    let full = peer_median(&peer, "d6/full")? * 1e3;
    let slsqp = diag.min(full);
    let lines = [
        ("lone state", median(&lone)),
        ("batch of 256, per state", median(&batched)),
    ]
    .into_iter()
    .map(|(what, o)| Line {
        what: format!("OAC2 solve, d = 6, {what}: vs scipy SLSQP (µs)"),
        ours: fmt_sig(o),
        peer: fmt_sig(slsqp),
        ratio: slsqp / o,
        goal: Some(1000.0),
        share: false,
        ceiling: None,
    })
    .collect();
    Ok(Section {
        title: "3. One OAC2 solve (eq. 14), d = 6, one thread".into(),
        lines,
        commands,
        notes: vec![
            flag_note(&peer),
            format!(
                "SLSQP with analytic Jacobians, median over 50 instances: diagonal covariance \
                 {} µs, full {} µs; the peer column is the faster one",
                fmt_sig(diag),
                fmt_sig(full)
            ),
        ],
        date: String::new(),
        load_before: 0.0,
        load_after: 0.0,
        steal: None,
        secs: 0.0,
    })
}

/// Row 4: physics at N = 64 vs `mujoco.rollout` on 2 threads and vs two raw `mj_step` threads.
fn row_physics(ctx: &Ctx) -> Result<Section, String> {
    let mut rec: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let mut peer = PeerSamples::new();
    let mut commands = Vec::new();
    let rounds = if ctx.quick { "2" } else { "4" };
    for p in 0..ctx.passes() {
        let cmd = ctx
            .cargo_bench("physics", None)
            .env("OAC2_PHYSICS_BENCH", "rounds")
            .env("OAC2_PHYSICS_ROUNDS", rounds);
        for (k, v) in parse_records(&cmd.run(ctx)?) {
            rec.entry(k).or_default().push(v);
        }
        commands.push(cmd.shown(ctx));
        let (s, shown) = run_peer(ctx, "physics", ctx.peer_reps(6, p), p)?;
        merge(&mut peer, s);
        commands.push(shown);
    }
    let get = |k: &str| {
        rec.get(k)
            .map(|v| median(v))
            .ok_or_else(|| format!("the physics bench printed no `bench-record {k}`"))
    };
    let mut lines = Vec::new();
    for env in ["Hopper-v5", "Ant-v5"] {
        let ours = get(&format!("physics/{env}/batch_env_n64"))?;
        let roll = peer_median(&peer, &format!("{env}/rollout_2_threads"))?;
        let raw2 = get(&format!("physics/{env}/raw_episodes_2_threads"))?;
        let of_raw2 = get(&format!("physics/{env}/batch_env_n64_of_raw_2_threads"))?;
        let same = get(&format!("physics/{env}/batch_env_n64_rollout_workload"))?;
        // One line against rollout: `case` names the workload, `goal` None for reported only.
        let vs_rollout = |case: &str, o: f64, goal: Option<f64>| Line {
            what: format!(
                "physics, {env}, N = 64{case}: vs mujoco.rollout 2 threads (physics steps/s)"
            ),
            ours: fmt_sig(o),
            peer: fmt_sig(roll),
            ratio: o / roll,
            goal,
            share: false,
            ceiling: None,
        };
        lines.push(vs_rollout("", ours, Some(1.0)));
        lines.push(vs_rollout(
            ", rollout's workload (no termination, 1000-step episodes)",
            same,
            Some(1.0),
        ));
        // Ant only: the same without the contact forces its observation needs (rollout
        // computes none), to show what they cost; reported, no goal.
        if let Ok(bare) = get(&format!(
            "physics/{env}/batch_env_n64_rollout_workload_no_cfrc"
        )) {
            lines.push(vs_rollout(
                ", rollout's workload without the contact forces (`mj_rnePostConstraint`, \
                 which rollout skips)",
                bare,
                None,
            ));
        }
        lines.push(Line {
            what: format!("physics, {env}, N = 64: vs two independent raw mj_step threads"),
            ours: fmt_sig(ours),
            peer: fmt_sig(raw2),
            ratio: of_raw2,
            goal: Some(0.95),
            share: false,
            ceiling: None,
        });
    }
    Ok(Section {
        title: "4. Physics, `BatchEnv` N = 64 on 2 threads".into(),
        lines,
        commands,
        notes: vec![
            flag_note(&peer),
            "the raw-thread ratio is the median over rounds of `BatchEnv` over the two-thread \
             raw loop measured on either side of it (benches/physics.rs); mujoco.rollout runs \
             64 states × 1000 physics steps without resets, while the first line's `BatchEnv` \
             runs the task as training does (auto-resets; Hopper's random-action episodes last \
             ≈ 22 steps); the rollout-workload line runs `BatchEnv` on the peer's workload \
             (`terminate_when_unhealthy = false`, a time limit of 1000 physics steps, reset \
             states and uniform random actions), the like-for-like comparison"
                .into(),
        ],
        date: String::new(),
        load_before: 0.0,
        load_after: 0.0,
        steal: None,
        secs: 0.0,
    })
}

/// The highest-numbered CPU this process may run on, from `Cpus_allowed_list` of
/// `/proc/self/status` (`0-1`, `0,2-5`, …).
pub fn last_allowed_cpu(status: &str) -> Option<usize> {
    let list = status
        .lines()
        .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))?;
    list.trim().rsplit([',', '-']).next()?.trim().parse().ok()
}

/// The data lines of a CSV and the indices of the columns `names`, in that order.
fn csv_columns<'a, const N: usize>(
    csv: &'a str,
    names: [&str; N],
) -> Result<(std::str::Lines<'a>, [usize; N]), String> {
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().ok_or("empty CSV")?.split(',').collect();
    let mut cols = [0; N];
    for (c, n) in cols.iter_mut().zip(names) {
        *c = header
            .iter()
            .position(|h| h.trim() == n)
            .ok_or(format!("no column {n:?}"))?;
    }
    Ok((lines, cols))
}

/// Environment steps per second between the metrics rows at `from` and `to` of a peer CSV
/// (`env_steps, …, wall_s` cumulative).
pub fn peer_csv_rate(csv: &str, from: u64, to: u64) -> Result<f64, String> {
    let (lines, [si, wi]) = csv_columns(csv, ["env_steps", "wall_s"])?;
    let mut at = BTreeMap::new();
    for l in lines {
        let f: Vec<&str> = l.split(',').collect();
        if let (Some(s), Some(w)) = (f.get(si), f.get(wi))
            && let (Ok(s), Ok(w)) = (s.trim().parse::<u64>(), w.trim().parse::<f64>())
        {
            at.insert(s, w);
        }
    }
    match (at.get(&from), at.get(&to)) {
        (Some(a), Some(b)) if b > a => Ok((to - from) as f64 / (b - a)),
        _ => Err(format!("no rows at env_steps {from} and {to}")),
    }
}

/// Environment steps per second over the epochs ending in `(from, to]` of our `timing.csv`
/// (`epoch, env_steps, wall_s, …`, seconds per epoch, evaluation included).
pub fn ours_timing_rate(csv: &str, from: u64, to: u64) -> Result<f64, String> {
    let (lines, [si, wi]) = csv_columns(csv, ["env_steps", "wall_s"])?;
    let (mut secs, mut last) = (0.0, from);
    for l in lines {
        let f: Vec<&str> = l.split(',').collect();
        let s: u64 = f
            .get(si)
            .and_then(|s| s.trim().parse().ok())
            .ok_or(format!("bad row {l:?}"))?;
        let w: f64 = f
            .get(wi)
            .and_then(|s| s.trim().parse().ok())
            .ok_or(format!("bad row {l:?}"))?;
        if s > from && s <= to {
            secs += w;
            last = s;
        }
    }
    if last != to || secs <= 0.0 {
        return Err(format!("timing.csv does not reach env_steps {to}"));
    }
    Ok((to - from) as f64 / secs)
}

/// The environment steps per second that the updates alone allow over the epochs ending in
/// `(from, to]` of our `timing.csv` (`updates_per_s` is per second spent updating): with one
/// update per environment step (one environment), each epoch spent its steps over that rate
/// updating. An epoch starts where the previous row ended, the first one in the window at
/// `from` (the warm-up has no row).
pub fn ours_update_bound(csv: &str, from: u64, to: u64) -> Result<f64, String> {
    let (lines, [si, ui]) = csv_columns(csv, ["env_steps", "updates_per_s"])?;
    let (mut secs, mut prev, mut last) = (0.0, None, from);
    for l in lines {
        let f: Vec<&str> = l.split(',').collect();
        let num = |i: usize| f.get(i).and_then(|s| s.trim().parse::<f64>().ok());
        let (Some(steps), Some(ups)) = (num(si), num(ui)) else {
            return Err(format!("bad row {l:?}"));
        };
        let steps = steps as u64;
        if steps > from && steps <= to {
            // The first epoch after the warm-up starts at `from` (no row before it).
            let start: u64 = prev.filter(|&p| p >= from).unwrap_or(from);
            if ups <= 0.0 {
                return Err(format!("updates_per_s {ups} at env_steps {steps}"));
            }
            secs += (steps - start) as f64 / ups;
            last = steps;
        }
        prev = Some(steps);
    }
    if last != to || secs <= 0.0 {
        return Err(format!("timing.csv does not reach env_steps {to}"));
    }
    Ok((to - from) as f64 / secs)
}

/// Row 5: end to end, Hopper-v5 SAC and OAC2 training steps/s vs SB3 and SBX, one thread each.
fn row_e2e(ctx: &Ctx) -> Result<Section, String> {
    let (from, to) = if ctx.quick {
        (2000, 4000)
    } else {
        (10_000, 20_000)
    };
    let dir = ctx.results.join("e2e");
    std::fs::create_dir_all(&dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let ours_cmd = |algo: &str| {
        // `oac2 train` needs total steps ≥ warm-up + one epoch; `--quick`'s 4000 steps take a
        // 1000-step warm-up (the peer script's stays 10 000: a test of the tool only).
        let warmup = if ctx.quick { "1000" } else { "10000" };
        Cmd::new(
            &ctx.root,
            ctx.root.join("target/release/oac2").display().to_string(),
        )
        .env("RAYON_NUM_THREADS", "1")
        .env("LD_LIBRARY_PATH", ctx.lib.display().to_string())
        .args(["train", "--env", "Hopper-v5", "--algo", algo, "--seed", "0"])
        .args(["--total-steps".to_string(), to.to_string()])
        .args([
            "--warmup",
            warmup,
            "--checkpoint-every",
            "1000",
            "--force",
            "--out",
        ])
        .args([dir.join(format!("ours-{algo}")).display().to_string()])
    };
    let peer_cmd = |lib: &str| {
        Cmd::new(&ctx.root, &ctx.py)
            .args([ctx.peers.join("sac_train.py").display().to_string()])
            .args([lib, "Hopper-v5", "0"])
            .args([
                to.to_string(),
                dir.join(format!("{lib}.csv")).display().to_string(),
            ])
            .args(["--threads", "1"])
    };
    // Every run on the same one core (JAX dispatches its work to a thread of its own, which a
    // free second core would run in parallel: `--threads 1` alone gives SBX ≈ 1.4 cores).
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let cpu =
        last_allowed_cpu(&status).ok_or("cannot read Cpus_allowed_list of /proc/self/status")?;
    let mut bound = BTreeMap::new();
    let mut commands = Vec::new();
    let mut rate = BTreeMap::new();
    for who in ["sac", "sb3", "sbx", "oac2"] {
        let t = Instant::now();
        let r = if who == "sac" || who == "oac2" {
            let cmd = ours_cmd(who).pinned(cpu);
            cmd.run(ctx)?;
            commands.push(cmd.shown(ctx));
            let p = dir.join(format!("ours-{who}/timing.csv"));
            let text = std::fs::read_to_string(&p)
                .map_err(|e| format!("cannot read {}: {e}", p.display()))?;
            let at = |e: String| format!("{}: {e}", p.display());
            bound.insert(who, ours_update_bound(&text, from, to).map_err(at)?);
            ours_timing_rate(&text, from, to).map_err(at)?
        } else {
            let cmd = peer_cmd(who).pinned(cpu);
            cmd.run(ctx)?;
            commands.push(cmd.shown(ctx));
            let p = dir.join(format!("{who}.csv"));
            let text = std::fs::read_to_string(&p)
                .map_err(|e| format!("cannot read {}: {e}", p.display()))?;
            peer_csv_rate(&text, from, to).map_err(|e| format!("{}: {e}", p.display()))?
        };
        eprintln!(
            "bench-peers: {who}: {} env steps/s ({from}→{to}); the run took {:.0} s",
            fmt_sig(r),
            t.elapsed().as_secs_f64()
        );
        rate.insert(who, r);
    }
    let mut lines = Vec::new();
    for (ours, name) in [("sac", "SAC"), ("oac2", "OAC2")] {
        for (peer, pname, goal) in [("sb3", "SB3", 3.0), ("sbx", "SBX", 1.5)] {
            lines.push(Line {
                what: format!(
                    "Hopper-v5 {name} training, steps {from}–{to}: vs {pname} SAC (env steps/s)"
                ),
                ours: fmt_sig(rate[ours]),
                peer: fmt_sig(rate[peer]),
                ratio: rate[ours] / rate[peer],
                goal: Some(goal),
                share: false,
                ceiling: Some(bound[ours] / rate[peer]),
            });
        }
    }
    Ok(Section {
        title: format!(
            "5. End to end: Hopper-v5 training from step {from} to {to}, one thread each"
        ),
        lines,
        commands,
        notes: vec![
            "runs in the order ours SAC, SB3, SBX, ours OAC2, one after another; evaluation \
             (10 episodes every 1000 steps) included on both sides; ours: the sum of \
             `timing.csv`'s per-epoch `wall_s` over the epochs ending after step "
                .to_string()
                + &format!(
                    "{from} (no checkpoint written: `--checkpoint-every 1000`); the peers: the \
                     difference of `sac_train.py`'s cumulative `wall_s` at steps {from} and {to}"
                ),
            format!(
                "every run pinned to CPU {cpu} (`taskset -c {cpu}`): one core each, whatever \
                 threads a library starts; the ceiling: the environment steps per second our \
                 run's updates alone allowed (its `timing.csv`: `updates_per_s` is per second \
                 spent updating, one update per step; SAC {} and OAC2 {} steps/s) over the \
                 peer's — what ours would reach if acting, physics and evaluation took no time",
                fmt_sig(bound["sac"]),
                fmt_sig(bound["oac2"])
            ),
        ],
        date: String::new(),
        load_before: 0.0,
        load_after: 0.0,
        steal: None,
        secs: 0.0,
    })
}

/// A file this task wrote, cut into its parts: the lines before the table, the table lines
/// and the row sections, each with its row number.
#[derive(Clone, Debug, Default)]
pub struct Written {
    pub head: Vec<String>,
    pub table: Vec<(u8, String)>,
    pub sections: Vec<(u8, String)>,
}

/// The row number of `1. …`.
fn row_number(s: &str) -> Option<u8> {
    s.split('.').next()?.trim().parse().ok()
}

/// Parses a file [`render`] wrote. Table lines without a row number (files from before
/// numbering) belong to the file's only section.
pub fn parse_written(text: &str) -> Result<Written, String> {
    let mut w = Written::default();
    let mut loose = Vec::new();
    let mut lines = text.lines().peekable();
    while let Some(l) = lines.next_if(|l| !l.starts_with("| row |")) {
        w.head.push(l.to_string());
    }
    lines.next().ok_or("no table (`| row | …`)")?;
    lines.next_if(|l| l.starts_with("|---"));
    while let Some(l) = lines.next_if(|l| l.starts_with("| ")) {
        match row_number(&l[2..]) {
            Some(n) => w.table.push((n, l.to_string())),
            None => loose.push(l.to_string()),
        }
    }
    for l in lines {
        if let Some(title) = l.strip_prefix("## ") {
            let n = row_number(title).ok_or(format!("section {title:?} has no row number"))?;
            w.sections.push((n, String::new()));
        }
        if let Some((_, body)) = w.sections.last_mut() {
            body.push_str(l);
            body.push('\n');
        }
    }
    if !loose.is_empty() {
        let [(n, _)] = w.sections[..] else {
            return Err("table lines without row numbers in a file of several rows".into());
        };
        w.table.extend(
            loose
                .into_iter()
                .map(|l| (n, format!("| {n}. {}", &l[2..]))),
        );
    }
    Ok(w)
}

/// The rows of several written files in one: the first file's head, then every row from the
/// last file that has it, in row order.
pub fn combine(files: &[(String, Written)]) -> Result<String, String> {
    let mut rows: BTreeMap<u8, (String, Vec<&str>, &str)> = BTreeMap::new();
    for (name, w) in files {
        // Where the row came from, with its run's start time (`- date: …` of the head).
        let date = w.head.iter().find_map(|l| l.strip_prefix("- date: "));
        let name = match date {
            Some(d) => format!("`{name}` (run started {d})"),
            None => format!("`{name}`"),
        };
        for (n, body) in &w.sections {
            let table = w
                .table
                .iter()
                .filter(|(m, _)| m == n)
                .map(|(_, l)| l.as_str());
            rows.insert(*n, (name.clone(), table.collect(), body.as_str()));
        }
    }
    let (_, first) = files.first().ok_or("nothing to combine")?;
    let mut s = first.head.join("\n");
    s.push_str("\nCombined by `cargo xtask bench-peers --combine` from separate runs:");
    for (n, (name, _, _)) in &rows {
        let _ = write!(s, " row {n} from {name};");
    }
    s.pop();
    s.push_str(" (each section says when it was measured).\n\n");
    s.push_str(TABLE_HEAD);
    for (_, table, _) in rows.values() {
        for l in table {
            s.push_str(l);
            s.push('\n');
        }
    }
    for (_, _, body) in rows.values() {
        s.push('\n');
        s.push_str(body.trim_end());
        s.push('\n');
    }
    Ok(s)
}

/// The whole task: set-up, the rows, the file.
pub fn run(args: &[&str], lib: &Path, root: &Path) -> Result<bool, String> {
    let opts = parse_args(args)?;
    if !opts.combine.is_empty() && !opts.windows.is_empty() {
        return Err("--combine and --windows each write a file of their own: give one".into());
    }
    let repeating = opts.repeat > 1;
    if repeating && !opts.combine.is_empty() {
        return Err("--repeat measures, --combine merges files already written: give one".into());
    }
    let merging = !opts.combine.is_empty() || (!opts.windows.is_empty() && !repeating);
    if merging && (opts.quick || opts.keep_contended || args.contains(&"--rows")) {
        return Err(
            "--combine and --windows measure nothing: --rows, --quick and --keep-contended do \
             not apply to them"
                .into(),
        );
    }
    if merging && opts.windows.len() == 1 {
        return Err(
            "--windows needs two or more files written by bench-peers (or --repeat N to \
             measure more)"
                .into(),
        );
    }
    if merging && !opts.windows.is_empty() {
        let out = opts
            .out
            .clone()
            .unwrap_or_else(|| root.join("docs/benchmarks-windows.md"));
        return write_out(&out, &crate::bench_windows::run(&opts.windows)?);
    }
    let out_path = opts
        .out
        .clone()
        .unwrap_or_else(|| root.join("docs/benchmarks.md"));
    if !opts.combine.is_empty() {
        let mut files = Vec::new();
        for f in &opts.combine {
            files.push((f.display().to_string(), read_written(f)?));
        }
        return write_out(&out_path, &combine(&files)?);
    }
    // What the run will write to must exist before it measures for half an hour, and so must
    // the earlier runs the windows table adds.
    for spec in &opts.windows {
        let spec = spec.to_string_lossy();
        read_written(Path::new(crate::bench_windows::parse_spec(&spec)?.0))?;
    }
    if let Some(dir) = out_path.parent().filter(|d| !d.as_os_str().is_empty())
        && !dir.is_dir()
    {
        return Err(format!(
            "--out {}: no folder {} to write it in",
            out_path.display(),
            dir.display()
        ));
    }
    let peers = std::env::var_os("PEERS_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("../shared/peers"));
    let setup = peers.join("setup.sh");
    if !setup.is_file() {
        return Err(format!(
            "no {} (the peer scripts); set PEERS_DIR to their folder",
            setup.display()
        ));
    }
    let results = root.join("target/peers");
    std::fs::create_dir_all(&results)
        .map_err(|e| format!("cannot create {}: {e}", results.display()))?;
    let out = Command::new("bash")
        .arg(&setup)
        .stderr(std::process::Stdio::inherit())
        .output()
        .map_err(|e| format!("could not run {}: {e}", setup.display()))?;
    if !out.status.success() {
        return Err(format!("{} failed ({})", setup.display(), out.status));
    }
    let py = String::from_utf8_lossy(&out.stdout).trim().to_string();
    let ctx = Ctx {
        root: root.to_path_buf(),
        lib: lib.to_path_buf(),
        cargo: std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()),
        py,
        peers: peers.canonicalize().unwrap_or(peers),
        results,
        quick: opts.quick,
        keep_contended: opts.keep_contended,
    };
    // Build first, so no row's timing includes compiling.
    let benches: Vec<&str> = [(1, "sac"), (2, "tape"), (3, "explore"), (4, "physics")]
        .into_iter()
        .filter(|(row, _)| opts.rows.contains(row))
        .map(|(_, b)| b)
        .collect();
    if !benches.is_empty() {
        Cmd::new(root, &ctx.cargo)
            .env("MUJOCO_DYNAMIC_LINK_DIR", lib.display().to_string())
            .args(["bench", "--no-run"])
            .args(benches.iter().flat_map(|b| ["--bench", b]))
            .run(&ctx)?;
    }
    if opts.rows.contains(&5) {
        Cmd::new(root, &ctx.cargo)
            .env("MUJOCO_DYNAMIC_LINK_DIR", lib.display().to_string())
            .args(["build", "--release", "--bin", "oac2"])
            .run(&ctx)?;
    }
    if !repeating {
        return measure(&ctx, &opts.rows, &command(args, None), &out_path);
    }
    // Several runs, one file each (named by their start, so no earlier run's file is
    // overwritten), the last one also as `--out`, and the windows table over them (and over
    // the earlier runs given with `--windows`) beside it.
    let stem = out_path
        .file_stem()
        .map_or("benchmarks".into(), |s| s.to_string_lossy().into_owned());
    let windows_path = out_path.with_file_name(format!("{stem}-windows.md"));
    let mut files: Vec<(String, PathBuf)> = opts
        .windows
        .iter()
        .map(|f| (f.display().to_string(), f.clone()))
        .collect();
    for k in 1..=opts.repeat {
        let file = fresh_file(&ctx.results, &stem, &utc_stamp());
        eprintln!(
            "bench-peers: run {k} of {} → {}",
            opts.repeat,
            file.display()
        );
        measure(
            &ctx,
            &opts.rows,
            &command(args, Some((k, opts.repeat))),
            &file,
        )?;
        // Listed relative to the workspace, as the docs name such files.
        let name = file
            .strip_prefix(root)
            .unwrap_or(&file)
            .display()
            .to_string();
        files.push((name, file));
    }
    let (_, last) = files.last().expect("two or more runs");
    let text = std::fs::read_to_string(last)
        .map_err(|e| format!("cannot read {}: {e}", last.display()))?;
    write_out(&out_path, &text)?;
    write_out(&windows_path, &crate::bench_windows::run_named(&files)?)
}

/// The command line a file names (`cargo xtask bench-peers …`), with which run of `--repeat`
/// it was.
fn command(args: &[&str], run: Option<(usize, usize)>) -> String {
    let c = std::iter::once("cargo xtask bench-peers")
        .chain(args.iter().copied())
        .collect::<Vec<_>>()
        .join(" ");
    match run {
        Some((k, n)) => format!("`{c}` (run {k} of {n})"),
        None => format!("`{c}`"),
    }
}

/// `dir/STEM-STAMP.md`, or with `-2`, `-3` … appended where that file exists already.
pub fn fresh_file(dir: &Path, stem: &str, stamp: &str) -> PathBuf {
    let mut file = dir.join(format!("{stem}-{stamp}.md"));
    let mut k = 2;
    while file.exists() {
        file = dir.join(format!("{stem}-{stamp}-{k}.md"));
        k += 1;
    }
    file
}

/// The UTC time as `YYYYMMDD-HHMM` (for file names).
fn utc_stamp() -> String {
    Command::new("date")
        .args(["-u", "+%Y%m%d-%H%M"])
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .ok()
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "run".into())
}

/// One whole measurement of `rows` (everything built already), written to `out_path`.
fn measure(ctx: &Ctx, rows: &[u8], command: &str, out_path: &Path) -> Result<bool, String> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let start_load = load1();
    // What the machine did over a few seconds with nothing of ours running (the 1-minute
    // load average just after the build above still counts the build).
    let others_busy = busy_share_over(std::time::Duration::from_secs(QUIET_CHECK_SECS));
    let date = utc_now();
    let (t0, stat0) = (Instant::now(), proc_stat());
    let mut sections = Vec::new();
    for &row in rows {
        let (before, t, row_date, stat) = (load1(), Instant::now(), utc_now(), proc_stat());
        let mut s = match row {
            1 => row_sac(ctx),
            2 => row_qub(ctx),
            3 => row_solve(ctx),
            4 => row_physics(ctx),
            _ => row_e2e(ctx),
        }?;
        s.load_before = before;
        s.date = row_date;
        s.load_after = load1();
        s.steal = steal_between(&stat, &proc_stat());
        s.secs = t.elapsed().as_secs_f64();
        eprintln!("bench-peers: row {row} took {:.0} s", s.secs);
        sections.push(s);
    }
    let head = Header {
        date,
        cpu: cpu_model(),
        simd: simd_level(&std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default()),
        peers: peer_versions(ctx),
        cores,
        start_load,
        others_busy,
        quick: ctx.quick,
        keep_contended: ctx.keep_contended,
        total_secs: t0.elapsed().as_secs_f64(),
        steal: steal_between(&stat0, &proc_stat()),
        command: command.to_string(),
    };
    write_out(out_path, &render(&head, &sections))
}

/// What the file's header says about the run.
struct Header {
    date: String,
    cpu: String,
    simd: &'static str,
    /// The peers' Python and package versions ([`versions_said`]).
    peers: String,
    cores: usize,
    start_load: f64,
    /// The share of all cores busy over [`QUIET_CHECK_SECS`] before the first row (`None`
    /// where `/proc/stat` cannot be read).
    others_busy: Option<f64>,
    quick: bool,
    keep_contended: bool,
    total_secs: f64,
    /// The host's steal over the whole run ([`steal_between`]).
    steal: Option<f64>,
    command: String,
}

/// Load (1-minute average) per core above which the file warns that it was measured under load,
/// where `/proc/stat` gives no busy share.
const LOADED_PER_CORE: f64 = 0.3;

/// Seconds over which the machine's busy share is measured before the first row.
const QUIET_CHECK_SECS: u64 = 3;

/// Share of all cores busy (not idle, not waiting for I/O) above which the file warns that
/// other processes shared the machine.
const BUSY_SHARE_LOADED: f64 = 0.1;

/// The first `cpu ` line of `/proc/stat` (all cores): user nice system idle iowait irq softirq
/// steal …, in ticks; `None` if it is missing or malformed.
fn cpu_ticks(stat: &str) -> Option<Vec<u64>> {
    let line = stat.lines().find(|l| l.starts_with("cpu "))?;
    let v: Vec<u64> = line
        .split_whitespace()
        .skip(1)
        .map(|x| x.parse().ok())
        .collect::<Option<_>>()?;
    (v.len() >= 5).then_some(v)
}

/// Ticks between two readings of `/proc/stat`: (all of them, idle + iowait, steal); `None` if
/// either is malformed or no time passed. Guest time is already counted in user and nice, so
/// only the first eight fields add up to the total.
fn ticks_between(before: &str, after: &str) -> Option<(u64, u64, u64)> {
    let (a, b) = (cpu_ticks(before)?, cpu_ticks(after)?);
    let sum = |v: &[u64]| v.iter().take(8).sum::<u64>();
    let dt = sum(&b).checked_sub(sum(&a)).filter(|&d| d > 0)?;
    let idle = |v: &[u64]| v[3] + v[4];
    let di = idle(&b).checked_sub(idle(&a))?.min(dt);
    let steal = |v: &[u64]| v.get(7).copied().unwrap_or(0);
    let ds = steal(&b).checked_sub(steal(&a))?.min(dt);
    Some((dt, di, ds))
}

/// The share of all cores' time that was busy between two readings of `/proc/stat` (not idle,
/// not waiting for I/O; the host's steal counts as busy).
pub fn busy_between(before: &str, after: &str) -> Option<f64> {
    let (dt, idle, _) = ticks_between(before, after)?;
    Some(1.0 - idle as f64 / dt as f64)
}

/// The share of all cores' time the hypervisor gave to something else between two readings
/// of `/proc/stat` (steal: the guest's vCPUs were ready to run and did not): 0 on bare metal.
pub fn steal_between(before: &str, after: &str) -> Option<f64> {
    let (dt, _, steal) = ticks_between(before, after)?;
    Some(steal as f64 / dt as f64)
}

/// `/proc/stat` now (empty where it cannot be read: the shares are then `None`).
fn proc_stat() -> String {
    std::fs::read_to_string("/proc/stat").unwrap_or_default()
}

/// The busy share of all cores over `d`, this process sleeping meanwhile.
fn busy_share_over(d: std::time::Duration) -> Option<f64> {
    let a = proc_stat();
    std::thread::sleep(d);
    busy_between(&a, &proc_stat())
}

/// The steal over `span` in words (`/proc/stat`'s steal column: time the host ran something
/// else while this machine's vCPUs were ready; it slows every figure taken meanwhile).
fn steal_said(steal: Option<f64>, span: &str) -> String {
    match steal {
        Some(s) => format!(
            "steal over {span} (the host's share of the cores' time, `/proc/stat`): {:.1} %",
            100.0 * s
        ),
        None => format!("steal over {span}: not measured (no /proc/stat)"),
    }
}

fn render(h: &Header, sections: &[Section]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# Performance against the peers, measured back to back\n"
    );
    match h.others_busy {
        Some(b) if b > BUSY_SHARE_LOADED => {
            let _ = writeln!(
                s,
                "**Warning: measured under load** — {:.0} % of the cores' time was busy over the \
                 {QUIET_CHECK_SECS} s before the first row, with nothing of this run going \
                 (above {:.0} %): other processes shared the cores, so these are not the quiet \
                 figures.\n",
                100.0 * b,
                100.0 * BUSY_SHARE_LOADED
            );
        }
        Some(_) => {}
        None if h.start_load > LOADED_PER_CORE * h.cores as f64 => {
            let _ = writeln!(
                s,
                "**Warning: measured under load** — the 1-minute load average was {:.2} at the \
                 start ({:.2} per core, above {LOADED_PER_CORE}): other processes shared the \
                 cores, so these are not the quiet figures.\n",
                h.start_load,
                h.start_load / h.cores as f64
            );
        }
        None => {}
    }
    if h.quick {
        let _ = writeln!(
            s,
            "**`--quick`**: short repetitions, end-to-end row over steps 2000–4000 (the peers' warm-up; ours after a 1000-step warm-up): \
             a test of the tool, not a measurement.\n"
        );
    }
    if h.keep_contended {
        let _ = writeln!(
            s,
            "**`--keep-contended`**: the peers' contention gate was off (no repetition re-run, \
             at most 1 s of waiting for a quiet machine).\n"
        );
    }
    let _ = writeln!(
        s,
        "Written by {} (`xtask/src/bench_peers.rs`; the peers are the scripts of \
         `../shared/peers`, run through `xtask/peers_driver.py`, Python from \
         `PY=$(../shared/peers/setup.sh)`). Each row alternates ours and the peer \
         ({}), so both sides of a ratio share the machine's state. Ratios are speed ratios: \
         above 1× ours is faster.\n",
        h.command,
        if h.quick {
            "one pass each"
        } else {
            "ours, peer, ours, peer"
        }
    );
    let _ = writeln!(s, "- date: {}", h.date);
    let _ = writeln!(
        s,
        "- CPU (`lscpu` model name): {}, {} logical cores",
        h.cpu, h.cores
    );
    let _ = writeln!(s, "- SIMD: {}", h.simd);
    let _ = writeln!(
        s,
        "- peers (the versions in the venv of `$PY`): {}",
        h.peers
    );
    let busy = h
        .others_busy
        .map_or("not measured (no /proc/stat)".into(), |b| {
            format!("{:.1} % of the cores' time", 100.0 * b)
        });
    let _ = writeln!(
        s,
        "- busy before the first row ({QUIET_CHECK_SECS} s, nothing of this run going): {busy}; \
         load average (1 min) at the start: {:.2} (it trails: it still counts the build this \
         run does first); whole run {:.0} s\n- {}\n",
        h.start_load,
        h.total_secs,
        steal_said(h.steal, "the run")
    );
    s.push_str(TABLE_HEAD);
    for sec in sections {
        let n = sec.title.split('.').next().unwrap_or("?");
        for l in &sec.lines {
            let _ = writeln!(s, "| {n}. {}", &l.markdown()[2..]);
        }
    }
    for sec in sections {
        let _ = writeln!(s, "\n## {}\n", sec.title);
        let _ = writeln!(
            s,
            "Measured from {}; load average (1 min) {:.2} before, {:.2} after; {}; the row \
             took {:.0} s.\n",
            sec.date,
            sec.load_before,
            sec.load_after,
            steal_said(sec.steal, "the row"),
            sec.secs
        );
        for n in &sec.notes {
            let _ = writeln!(s, "- {n}");
        }
        let _ = writeln!(
            s,
            "\nCommands, in the order run (a record of what ran, not checked by `cargo xtask check-docs`):\n\n```text"
        );
        for c in &sec.commands {
            let _ = writeln!(s, "{c}");
        }
        let _ = writeln!(s, "```");
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn criterion_estimate_is_the_median_in_seconds() {
        let json = r#"{"mean":{"confidence_interval":{"confidence_level":0.95,"lower_bound":1.0,
            "upper_bound":3.0},"point_estimate":2000.0,"standard_error":1.0},
            "median":{"confidence_interval":{"confidence_level":0.95,"lower_bound":1.0,
            "upper_bound":3.0},"point_estimate":1500.0,"standard_error":1.0}}"#;
        let t = parse_estimate(json).unwrap();
        assert!((t - 1.5e-6).abs() < 1e-18, "{t}");
        assert!(parse_estimate(r#"{"mean":{"point_estimate":1.0}}"#).is_err());
        assert!(parse_estimate("not json").is_err());
    }

    #[test]
    fn criterion_folder_found_by_full_id() {
        let base = std::env::temp_dir().join(format!("bench-peers-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&base);
        for (dir, id) in [
            ("sac_update_hopper_11_3", "sac_update/hopper_11_3"),
            (
                "explore_d6/oac2_paper/single",
                "explore_d6/oac2_paper/single",
            ),
        ] {
            let new = base.join(dir).join("new");
            std::fs::create_dir_all(&new).unwrap();
            let json = format!(r#"{{"group_id":"g","full_id":"{id}","directory_name":"{dir}"}}"#);
            std::fs::write(new.join("benchmark.json"), json).unwrap();
        }
        let found = find_criterion_dir(&base, "sac_update/hopper_11_3").unwrap();
        assert_eq!(found, base.join("sac_update_hopper_11_3"));
        let found = find_criterion_dir(&base, "explore_d6/oac2_paper/single").unwrap();
        assert_eq!(found, base.join("explore_d6/oac2_paper/single"));
        assert!(find_criterion_dir(&base, "explore_d6/oac2_paper").is_err());
        std::fs::remove_dir_all(&base).unwrap();
    }

    fn section(title: &str, what: &str, ratio: f64) -> Section {
        Section {
            title: title.into(),
            date: "2026-12-17 06:00 UTC".into(),
            lines: vec![Line {
                what: what.into(),
                ours: "2".into(),
                peer: "1".into(),
                ratio,
                goal: Some(1.5),
                share: false,
                ceiling: None,
            }],
            commands: vec!["cargo bench --bench sac".into()],
            notes: vec!["a note".into()],
            load_before: 2.0,
            load_after: 2.5,
            steal: Some(0.004),
            secs: 60.0,
        }
    }

    fn header() -> Header {
        Header {
            date: "2026-12-17 06:00 UTC".into(),
            cpu: "AMD EPYC".into(),
            simd: "AVX2 + FMA",
            peers: "Python 3.11.7; scipy 1.17.1".into(),
            cores: 2,
            start_load: 2.0,
            others_busy: Some(0.25),
            quick: false,
            keep_contended: false,
            total_secs: 60.0,
            steal: Some(0.012),
            command: "`cargo xtask bench-peers`".into(),
        }
    }

    #[test]
    fn the_cpu_is_named_with_its_family_and_model() {
        let lscpu = "Architecture:   x86_64\nModel name:     AMD EPYC\nCPU family:     26\n\
                     Model:          2\nStepping:       1\n";
        assert_eq!(cpu_said(lscpu).unwrap(), "AMD EPYC (family 26, model 2)");
        // Without the numbers, the name alone; without a name, nothing.
        assert_eq!(
            cpu_said("Model name: Neoverse-N1\n").unwrap(),
            "Neoverse-N1"
        );
        assert_eq!(cpu_said("CPU family: 25\nModel: 1\n"), None);
        assert_eq!(cpu_said("Model name:   \n"), None);
    }

    #[test]
    fn peer_versions_make_one_line() {
        let out = "Python 3.11.7\nnumpy 2.4.6\nscipy 1.17.1\ntorch missing\n\n";
        assert_eq!(
            versions_said(out),
            "Python 3.11.7; numpy 2.4.6, scipy 1.17.1, torch missing"
        );
        assert_eq!(versions_said("jax 0.10.2\n"), "jax 0.10.2");
        assert_eq!(versions_said(""), "");
    }

    #[test]
    fn written_file_round_trips_and_rows_combine() {
        let a = render(
            &header(),
            &[
                section("1. SAC update", "update A", 2.0),
                section("3. OAC2 solve", "solve A", 1.0),
            ],
        );
        assert!(a.contains("**Warning: measured under load**"), "{a}");
        assert!(
            a.contains("| 1. update A | 2 | 1 | 2.00× | — | ≥ 1.50× | met |"),
            "{a}"
        );
        let wa = parse_written(&a).unwrap();
        assert_eq!(wa.table.len(), 2);
        assert_eq!(wa.sections.iter().map(|s| s.0).collect::<Vec<_>>(), [1, 3]);
        // A file of one row whose table lines carry no row number (written before numbering).
        let b = render(&header(), &[section("3. OAC2 solve", "solve B", 1.6)])
            .replace("| 3. solve B", "| solve B");
        let wb = parse_written(&b).unwrap();
        assert_eq!(
            wb.table,
            [(
                3,
                "| 3. solve B | 2 | 1 | 1.60× | — | ≥ 1.50× | met |".into()
            )]
        );
        let c = combine(&[("a.md".into(), wa), ("b.md".into(), wb)]).unwrap();
        assert!(
            c.contains("row 1 from `a.md` (run started 2026-12-17 06:00 UTC); row 3 from `b.md`"),
            "{c}"
        );
        assert!(
            c.contains("| 3. solve B |") && !c.contains("solve A"),
            "{c}"
        );
        let wc = parse_written(&c).unwrap();
        assert_eq!(wc.table.iter().map(|t| t.0).collect::<Vec<_>>(), [1, 3]);
        assert_eq!(wc.sections.len(), 2);
        assert!(parse_written("# no table\n").is_err());
    }

    #[test]
    fn merging_refuses_the_measuring_options() {
        let none = Path::new("/nonexistent");
        for extra in [
            ["--quick"].as_slice(),
            &["--rows", "1"],
            &["--keep-contended"],
        ] {
            for merge in ["--combine", "--windows"] {
                let mut args = vec![merge, "a.md", "b.md"];
                args.extend_from_slice(extra);
                let err = run(&args, none, none).unwrap_err();
                assert!(err.contains("measure nothing"), "{args:?}: {err}");
            }
        }
        // A missing file is named.
        let err = run(&["--windows", "/nonexistent/a.md", "b.md"], none, none).unwrap_err();
        assert!(err.contains("cannot read /nonexistent/a.md"), "{err}");
        let err = run(&["--windows", "a.md"], none, none).unwrap_err();
        assert!(err.contains("two or more files"), "{err}");
    }

    #[test]
    fn repeat_takes_a_number_of_runs_and_checks_its_files_before_measuring() {
        assert_eq!(parse_args(&[]).unwrap().repeat, 1);
        assert_eq!(parse_args(&["--repeat", "3"]).unwrap().repeat, 3);
        for bad in ["1", "0", "x", "13", "-2"] {
            let err = parse_args(&["--repeat", bad]).unwrap_err();
            assert!(err.contains(&format!("--repeat {bad:?}")), "{err}");
        }
        assert!(
            parse_args(&["--repeat"])
                .unwrap_err()
                .contains("needs a number")
        );
        let none = Path::new("/nonexistent");
        let err = run(&["--repeat", "2", "--combine", "a.md", "b.md"], none, none).unwrap_err();
        assert!(err.contains("give one"), "{err}");
        // The earlier runs of `--windows` are read before anything is measured, and so is
        // the folder of `--out`: both fail here without the peers' set-up.
        let err = run(
            &["--repeat", "2", "--windows", "/nonexistent/a.md:1"],
            none,
            none,
        )
        .unwrap_err();
        assert!(err.contains("cannot read /nonexistent/a.md"), "{err}");
        let err = run(&["--out", "/nonexistent/dir/x.md"], none, none).unwrap_err();
        assert!(err.contains("no folder /nonexistent/dir"), "{err}");
        // With --repeat, --windows may name a single earlier run.
        assert_eq!(
            parse_args(&["--repeat", "2", "--windows", "a.md"])
                .unwrap()
                .windows,
            [PathBuf::from("a.md")]
        );
    }

    #[test]
    fn run_files_are_never_overwritten() {
        let dir = std::env::temp_dir().join(format!("bench-peers-fresh-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let a = fresh_file(&dir, "benchmarks", "20261218-0600");
        assert_eq!(a, dir.join("benchmarks-20261218-0600.md"));
        std::fs::write(&a, "first").unwrap();
        let b = fresh_file(&dir, "benchmarks", "20261218-0600");
        assert_eq!(b, dir.join("benchmarks-20261218-0600-2.md"));
        std::fs::write(&b, "second").unwrap();
        assert_eq!(
            fresh_file(&dir, "benchmarks", "20261218-0600"),
            dir.join("benchmarks-20261218-0600-3.md")
        );
        assert_eq!(std::fs::read_to_string(&a).unwrap(), "first");
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(
            command(&["--repeat", "2"], Some((1, 2))),
            "`cargo xtask bench-peers --repeat 2` (run 1 of 2)"
        );
        assert_eq!(command(&[], None), "`cargo xtask bench-peers`");
    }

    #[test]
    fn busy_share_from_two_readings_of_proc_stat() {
        // user nice system idle iowait irq softirq steal guest guest_nice
        let a = "cpu  100 0 50 800 50 0 0 0 0 0\ncpu0 1 2 3\n";
        let b = "cpu  160 0 70 1100 70 0 0 0 0 0\n";
        // 400 ticks passed, 320 of them idle or iowait: 20 % busy.
        let busy = busy_between(a, b).unwrap();
        assert!((busy - 0.2).abs() < 1e-12, "{busy}");
        assert_eq!(busy_between(a, a), None);
        assert_eq!(busy_between("cpu0 1 2", b), None);
        assert_eq!(busy_between("cpu  1 x 3 4", b), None);
        // A quiet header carries no warning and says what it measured.
        let mut h = header();
        h.others_busy = Some(0.01);
        let quiet = render(&h, &[]);
        assert!(!quiet.contains("Warning"), "{quiet}");
        assert!(quiet.contains("1.0 % of the cores' time"), "{quiet}");
        h.others_busy = Some(0.25);
        assert!(render(&h, &[]).contains("25 % of the cores' time was busy"));
    }

    #[test]
    fn steal_share_from_two_readings_of_proc_stat() {
        // 400 ticks in the first eight fields (the guest's 9 are inside user already), 40 of
        // them stolen, 310 idle or iowait.
        let a = "cpu  100 0 50 800 50 0 0 0 0 0\n";
        let b = "cpu  140 0 60 1100 60 0 0 40 9 0\n";
        let steal = steal_between(a, b).unwrap();
        assert!((steal - 0.1).abs() < 1e-12, "{steal}");
        let busy = busy_between(a, b).unwrap();
        assert!((busy - 0.225).abs() < 1e-12, "{busy}");
        // A kernel without the steal column: none stolen.
        assert_eq!(
            steal_between("cpu  1 0 1 5 1\n", "cpu  2 0 2 9 1\n"),
            Some(0.0)
        );
        assert_eq!(steal_between(a, a), None);
        assert_eq!(steal_between("", b), None);
        // The run's and each row's steal are in the file.
        let text = render(&header(), &[section("1. SAC update", "update A", 2.0)]);
        assert!(
            text.contains(
                "steal over the run (the host's share of the cores' time, `/proc/stat`): 1.2 %"
            ),
            "{text}"
        );
        assert!(
            text.contains(
                "steal over the row (the host's share of the cores' time, `/proc/stat`): 0.4 %"
            ),
            "{text}"
        );
        assert!(steal_said(None, "the row").contains("not measured"));
    }

    #[test]
    fn the_hand_off_note_splits_a_one_state_call() {
        let n = handoff_note("Ant", Some(9.0), Some(14.0), Some(0.5)).unwrap();
        assert!(
            n.contains("on two cores 9.00 µs, on one thread 14.0 µs (1.56× on two; on one core the two critics' weights share its L2), a bare round trip to the second core (a task it must run, handed over and back) 0.500 µs"),
            "{n}"
        );
        assert_eq!(handoff_note("Ant", Some(9.0), None, Some(0.5)), None);
    }

    #[test]
    fn the_peak_is_the_best_probe_reading_never_below_a_gemm_that_ran() {
        // The best of the passes' readings, however they are ordered.
        let p = fma_peak(&[87.3, 101.5, 95.0], &[92.9, 90.0]).unwrap();
        assert_eq!(
            (p.gflops, p.probe, p.raised_to_gemm()),
            (101.5, 101.5, false)
        );
        // A probe read below faer's GEMM is low: the GEMM's best rate is the peak.
        let p = fma_peak(&[87.3, 85.0], &[91.0, 92.9]).unwrap();
        assert_eq!((p.gflops, p.probe, p.raised_to_gemm()), (92.9, 87.3, true));
        // A failed reading (NaN) does not win; no GEMM rate leaves the probe alone.
        let p = fma_peak(&[f64::NAN, 80.0], &[]).unwrap();
        assert_eq!((p.gflops, p.raised_to_gemm()), (80.0, false));
        assert_eq!(fma_peak(&[], &[90.0]), None);
        assert_eq!(fma_peak(&[f64::NAN], &[90.0]), None);
    }

    #[test]
    fn records_are_key_value_lines_only() {
        let out = "baseline: 12 GFLOP/s\nbench-record fma_peak_gflops_one_core 27.5\n\
                   bench-record physics/Ant-v5/batch_env_n64 28700\n\
                   bench-record broken\nbench-record x 1 2\nbench-record y nan-ish\n";
        let r = parse_records(out);
        assert_eq!(r.len(), 2, "{r:?}");
        assert_eq!(r["fma_peak_gflops_one_core"], 27.5);
        assert_eq!(r["physics/Ant-v5/batch_env_n64"], 28700.0);
    }

    #[test]
    fn peer_json_gives_samples_and_flags() {
        let json = r#"{"row":"qub","cases":{"Ant/B1":{"unit":"us","samples":[3.0,1.0,2.0],
            "flagged":1},"Ant/B256":{"unit":"us","samples":[5.0],"flagged":null}}}"#;
        let p = parse_peer(json).unwrap();
        assert_eq!(p["Ant/B1"], (vec![3.0, 1.0, 2.0], Some(1)));
        assert_eq!(p["Ant/B256"], (vec![5.0], None));
        assert!(parse_peer(r#"{"cases":{"a":{"samples":[]}}}"#).is_err());
        let mut m = PeerSamples::new();
        merge(&mut m, p.clone());
        merge(&mut m, p);
        assert_eq!(median(&m["Ant/B1"].0), 2.0);
        assert_eq!(m["Ant/B1"].1, Some(2));
        assert_eq!(m["Ant/B256"].1, None);
    }

    #[test]
    fn median_of_odd_even_and_empty() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), 2.5);
        assert!(median(&[]).is_nan());
    }

    #[test]
    fn figures_keep_three_significant_digits() {
        assert_eq!(fmt_sig(103.4), "103");
        assert_eq!(fmt_sig(1.26), "1.26");
        assert_eq!(fmt_sig(0.04567), "0.0457");
        assert_eq!(fmt_sig(28_712.0), "28712");
        assert_eq!(fmt_sig(f64::NAN), "--");
    }

    #[test]
    fn table_line_states_ratio_ceiling_goal_and_verdict() {
        let mut l = Line {
            what: "x".into(),
            ours: "103".into(),
            peer: "97.6".into(),
            ratio: 103.0 / 97.6,
            goal: Some(1.5),
            share: false,
            ceiling: None,
        };
        assert_eq!(
            l.markdown(),
            "| x | 103 | 97.6 | 1.06× | — | ≥ 1.50× | not met |"
        );
        l.ceiling = Some(2.31);
        assert_eq!(
            l.markdown(),
            "| x | 103 | 97.6 | 1.06× | 2.31× | ≥ 1.50× | not met |"
        );
        l.ceiling = Some(1.2);
        assert!(
            l.markdown()
                .ends_with("| 1.20× | ≥ 1.50× | not met: above the ceiling |"),
            "{}",
            l.markdown()
        );
        l.ratio = 1.5;
        assert!(l.markdown().ends_with("| met |"), "{}", l.markdown());
        l.goal = None;
        l.ceiling = None;
        assert!(
            l.markdown().ends_with("| 1.50× | — | — | — |"),
            "{}",
            l.markdown()
        );
        l.ratio = f64::NAN;
        l.goal = Some(1.0);
        assert!(
            l.markdown().ends_with("| -- | — | ≥ 1.00× | -- |"),
            "{}",
            l.markdown()
        );
        l.share = true;
        l.ratio = 0.5;
        l.goal = Some(0.75);
        assert!(
            l.markdown().ends_with("| 0.500 | — | ≥ 0.750 | not met |"),
            "{}",
            l.markdown()
        );
        // Every line has the header's number of columns.
        let columns = |t: &str| t.matches('|').count();
        assert_eq!(
            columns(&l.markdown()),
            columns(TABLE_HEAD.lines().next().unwrap())
        );
    }

    #[test]
    fn rows_option_is_checked() {
        assert_eq!(parse_args(&["--rows", "3,1"]).unwrap().rows, vec![1, 3]);
        assert!(parse_args(&["--rows", "0"]).is_err());
        assert!(parse_args(&["--rows", "1,1"]).is_err());
        assert!(parse_args(&["--rows"]).is_err());
        assert!(parse_args(&["--fast"]).unwrap_err().contains("--fast"));
        let o = parse_args(&["--quick", "--out", "a.md"]).unwrap();
        assert!(o.quick && o.out == Some(PathBuf::from("a.md")));
    }

    #[test]
    fn simd_level_from_cpuinfo_flags() {
        assert_eq!(
            simd_level("flags\t: fpu sse4_2 avx avx2 fma\n"),
            "AVX2 + FMA"
        );
        assert_eq!(simd_level("flags\t: avx2 fma avx512f\n"), "AVX-512");
        assert_eq!(simd_level("flags\t: sse4_2\n"), "SSE4.2");
        assert_eq!(simd_level(""), "unknown");
    }

    #[test]
    fn training_rates_between_two_steps() {
        let peer = "env_steps,eval_return_mean,eval_return_std,wall_s\n\
                    1000,1,0,2.0\n10000,1,0,20.0\n15000,1,0,120.0\n20000,1,0,220.0\n";
        assert_eq!(peer_csv_rate(peer, 10_000, 20_000).unwrap(), 50.0);
        assert!(peer_csv_rate(peer, 10_000, 30_000).is_err());
        let ours = "epoch,env_steps,wall_s,env_steps_per_s,updates_per_s\n\
                    1,10000,9.0,1,1\n2,15000,40.0,1,1\n3,20000,60.0,1,1\n";
        assert_eq!(ours_timing_rate(ours, 10_000, 20_000).unwrap(), 100.0);
        assert!(ours_timing_rate(ours, 10_000, 25_000).is_err());
        // Updates alone: 5000 steps at 125/s and 5000 at 500/s take 40 + 10 s.
        let ours = "epoch,env_steps,wall_s,env_steps_per_s,updates_per_s\n\
                    1,10000,9.0,1,90\n2,15000,41.0,1,125\n3,20000,11.0,1,500\n";
        assert_eq!(ours_update_bound(ours, 10_000, 20_000).unwrap(), 200.0);
        assert!(ours_update_bound(ours, 10_000, 25_000).is_err());
        // As `oac2 train` writes it: the first row is the first epoch after the warm-up.
        let after_warmup = "epoch,env_steps,wall_s,env_steps_per_s,updates_per_s\n\
                            1,15000,41.0,1,125\n2,20000,11.0,1,500\n";
        assert_eq!(
            ours_update_bound(after_warmup, 10_000, 20_000).unwrap(),
            200.0
        );
        let zero = ours.replace(",500\n", ",0\n");
        assert!(ours_update_bound(&zero, 10_000, 20_000).is_err());
    }

    #[test]
    fn the_last_cpu_the_process_may_use() {
        let status =
            |list: &str| format!("Name:\tx\nCpus_allowed:\t3\nCpus_allowed_list:\t{list}\n");
        assert_eq!(last_allowed_cpu(&status("0-1")), Some(1));
        assert_eq!(last_allowed_cpu(&status("0,2-5")), Some(5));
        assert_eq!(last_allowed_cpu(&status("7")), Some(7));
        assert_eq!(last_allowed_cpu(&status("3,9")), Some(9));
        assert_eq!(last_allowed_cpu("Name:\tx\n"), None);
        let own = std::fs::read_to_string("/proc/self/status").unwrap();
        assert!(last_allowed_cpu(&own).is_some(), "{own}");
    }
}
