//! `cargo xtask bench-peers --windows A.md B.md …`: one table of every line's ratio across
//! several runs of `bench-peers` on the same machine (measurement windows), measuring nothing.
//!
//! On a shared VM a ratio moves by 10–40 % from one window to the next (the two-vCPU rows
//! most), so a single window's "met" or "not met" can be the window's as much as the code's.
//! Here each line (identified by its text) gets the number of windows that measured it, the
//! median ratio with its range, the range of its ceiling, and in how many windows it met its
//! goal. The files must come from runs of this task on one CPU (their `- CPU` lines must agree;
//! a file written by `--combine` is refused, since it already mixes windows), and the caller
//! says which code they measured: the tool cannot tell two versions of a row apart.

#[cfg(test)]
use crate::bench_peers::parse_written;
use crate::bench_peers::{Written, fmt_sig, median, read_written};
use std::collections::BTreeMap;
use std::fmt::Write as _;

/// One table line of a written file, parsed back.
#[derive(Clone, Debug, PartialEq)]
pub struct Parsed {
    pub what: String,
    /// NaN when the window did not measure it (`--`).
    pub ratio: f64,
    pub ceiling: Option<f64>,
    pub goal: Option<f64>,
    /// The ratio is a share (no `×`).
    pub share: bool,
}

/// `1.02×` → (1.02, false), `0.516` → (0.516, true), `--` → NaN.
fn number(cell: &str) -> Result<(f64, bool), String> {
    let c = cell.trim();
    if c == "--" {
        return Ok((f64::NAN, false));
    }
    let (v, share) = match c.strip_suffix('×') {
        Some(v) => (v, false),
        None => (c, true),
    };
    v.trim()
        .parse::<f64>()
        .map(|x| (x, share))
        .map_err(|_| format!("{cell:?} is not a ratio (e.g. `1.02×` or `0.516`)"))
}

/// `—` → None, else a number as [`number`].
fn optional(cell: &str) -> Result<Option<f64>, String> {
    let c = cell.trim();
    if c == "—" {
        return Ok(None);
    }
    number(c.trim_start_matches('≥')).map(|(v, _)| Some(v))
}

/// A table line `| what | ours | peer | ratio | [ceiling |] goal | verdict |` (files from
/// before the ceiling column have six cells).
pub fn parse_line(line: &str) -> Result<Parsed, String> {
    let inner = line
        .trim()
        .strip_prefix('|')
        .and_then(|l| l.strip_suffix('|'))
        .ok_or_else(|| format!("not a table line: {line:?}"))?;
    let cells: Vec<&str> = inner.split(" | ").map(str::trim).collect();
    let (ratio, ceiling, goal) = match cells.len() {
        7 => (cells[3], optional(cells[4])?, cells[5]),
        6 => (cells[3], None, cells[4]),
        n => {
            return Err(format!(
                "a table line has {n} cells, expected 7 (or 6 in files from \
                 before the ceiling column): {line:?}"
            ));
        }
    };
    let (ratio, share) = number(ratio)?;
    Ok(Parsed {
        what: cells[0].to_string(),
        ratio,
        ceiling,
        goal: optional(goal)?,
        share,
    })
}

/// What identifies a line across windows: its text without a final parenthesised unit
/// (`… 2 threads (physics steps/s)` and `… 2 threads` are the same line: a later version of
/// the tool added the unit).
fn line_key(what: &str) -> &str {
    match what.strip_suffix(')').and_then(|w| w.rfind(" (")) {
        Some(i) => &what[..i],
        None => what,
    }
}

/// `- date: …` and `- CPU …: …` of a file's head.
fn head_field<'a>(w: &'a Written, prefix: &str) -> Option<&'a str> {
    w.head.iter().find_map(|l| l.strip_prefix(prefix))
}

/// Every line's figures across the files (`(name, parsed file)`, in the order given).
pub fn across(files: &[(String, Written)]) -> Result<String, String> {
    if files.len() < 2 {
        return Err("--windows needs at least two files written by bench-peers".into());
    }
    let cpu = |w: &Written| head_field(w, "- CPU (`lscpu` model name): ").map(str::to_string);
    let first_cpu = cpu(&files[0].1);
    for (name, w) in files {
        if w.head.iter().any(|l| l.starts_with("Combined by")) {
            return Err(format!(
                "{name} was written by --combine (its rows come from several windows); pass \
                 the files of the runs themselves"
            ));
        }
        if cpu(w) != first_cpu {
            return Err(format!(
                "{name} was measured on {:?}, {} on {:?}: windows of different machines do not \
                 combine",
                cpu(w).unwrap_or_default(),
                files[0].0,
                first_cpu.clone().unwrap_or_default()
            ));
        }
    }
    // Every file's table lines, parsed once: (row, line) in the file's order.
    let mut parsed: Vec<Vec<(u8, Parsed)>> = Vec::new();
    for (name, w) in files {
        let lines: Result<Vec<_>, String> = w
            .table
            .iter()
            .map(|(n, l)| Ok((*n, parse_line(l).map_err(|e| format!("{name}: {e}"))?)))
            .collect();
        parsed.push(lines?);
    }
    // Lines by row number, matched by [`line_key`], each with its windows' figures and shown
    // with the text of the last window that has it; in each row, the order of the last file
    // that has the row (a later version of the tool may have added lines in the middle),
    // lines it lacks after those in their first file's order.
    let mut lines: BTreeMap<u8, Vec<(String, Vec<Parsed>)>> = BTreeMap::new();
    for file in &parsed {
        for (n, p) in file {
            let row = lines.entry(*n).or_default();
            match row
                .iter_mut()
                .find(|(what, _)| line_key(what) == line_key(&p.what))
            {
                Some((what, v)) => {
                    what.clone_from(&p.what);
                    v.push(p.clone());
                }
                None => row.push((p.what.clone(), vec![p.clone()])),
            }
        }
    }
    for (n, row) in lines.iter_mut() {
        let last = parsed.iter().rev().find(|f| f.iter().any(|(m, _)| m == n));
        let order: Vec<&str> = last
            .into_iter()
            .flatten()
            .filter(|(m, _)| m == n)
            .map(|(_, p)| line_key(&p.what))
            .collect();
        row.sort_by_key(|(what, _)| {
            order
                .iter()
                .position(|k| *k == line_key(what))
                .unwrap_or(usize::MAX)
        });
    }
    let mut s = String::from("# Performance across measurement windows\n\n");
    let _ = writeln!(
        s,
        "Written by `cargo xtask bench-peers --windows` from {} runs of `cargo xtask \
         bench-peers` on one machine (CPU: {}). Each line: how many of the runs measured it, \
         the median of their ratios and the range, the range of the ceiling measured beside \
         it, and in how many of them it met its goal; the last column is the verdict of the \
         median. Ratios are speed ratios (above 1× ours is faster); the share lines are shares \
         of a peak.\n",
        files.len(),
        first_cpu.as_deref().unwrap_or("not recorded")
    );
    s.push_str("The runs (windows):\n\n");
    for (name, w) in files {
        let rows: Vec<String> = w.sections.iter().map(|(n, _)| n.to_string()).collect();
        let steals: Vec<String> = w
            .sections
            .iter()
            .filter_map(|(n, body)| Some(format!("row {n} {} %", row_steal(body)?)))
            .collect();
        let steal = if steals.is_empty() {
            String::new()
        } else {
            format!("; the host's steal: {}", steals.join(", "))
        };
        let _ = writeln!(
            s,
            "- `{name}`: run started {}; rows {}{steal}",
            head_field(w, "- date: ").unwrap_or("(no date)"),
            rows.join(", ")
        );
    }
    s.push_str(
        "\n| row | windows | median ratio | min–max | ceiling here (min–max) | goal | met in | \
         by the median |\n|---|---|---|---|---|---|---|---|\n",
    );
    for row in lines.values() {
        for (what, v) in row {
            s.push_str(&summary_line(what, v));
            s.push('\n');
        }
    }
    Ok(s)
}

/// One line of the table from the windows that have it.
fn summary_line(what: &str, v: &[Parsed]) -> String {
    let x = if v.iter().all(|p| p.share) { "" } else { "×" };
    let measured: Vec<f64> = v
        .iter()
        .map(|p| p.ratio)
        .filter(|r| r.is_finite())
        .collect();
    let range = |xs: &[f64]| match (
        xs.iter().copied().reduce(f64::min),
        xs.iter().copied().reduce(f64::max),
    ) {
        (Some(lo), Some(hi)) if fmt_sig(lo) == fmt_sig(hi) => format!("{}{x}", fmt_sig(lo)),
        (Some(lo), Some(hi)) => format!("{}–{}{x}", fmt_sig(lo), fmt_sig(hi)),
        _ => "—".into(),
    };
    let ceilings: Vec<f64> = v.iter().filter_map(|p| p.ceiling).collect();
    let med = median(&measured);
    let goal = v.iter().find_map(|p| p.goal);
    let (goal_txt, met_in, by_median) = match goal {
        None => ("—".to_string(), "—".to_string(), "—"),
        Some(g) => {
            let met = measured.iter().filter(|&&r| r >= g).count();
            let verdict = if !med.is_finite() {
                "--"
            } else if med >= g {
                "met"
            } else if !ceilings.is_empty() && ceilings.iter().all(|&c| c < g) {
                "not met: above the ceiling"
            } else {
                "not met"
            };
            (
                format!("≥ {}{x}", fmt_sig(g)),
                format!("{met} of {}", measured.len()),
                verdict,
            )
        }
    };
    let med_txt = if med.is_finite() {
        format!("{}{x}", fmt_sig(med))
    } else {
        "--".into()
    };
    format!(
        "| {what} | {} | {med_txt} | {} | {} | {goal_txt} | {met_in} | {by_median} |",
        measured.len(),
        range(&measured),
        range(&ceilings),
    )
}

/// `FILE` or `FILE:ROWS` (`target/peers/a.md:1,3`: only those rows of it, e.g. where a later
/// change of the code makes the file's other rows a different version).
pub fn parse_spec(spec: &str) -> Result<(&str, Option<Vec<u8>>), String> {
    match spec.rsplit_once(':') {
        Some((file, rows))
            if !rows.is_empty() && rows.chars().all(|c| c.is_ascii_digit() || c == ',') =>
        {
            let rows = crate::bench_peers::parse_rows(rows)
                .map_err(|e| format!("--windows {spec:?}: {e}"))?;
            Ok((file, Some(rows)))
        }
        _ => Ok((spec, None)),
    }
}

/// Keeps only `rows` of a parsed file (its table lines and sections).
fn only_rows(w: &mut Written, rows: &[u8]) {
    w.table.retain(|(n, _)| rows.contains(n));
    w.sections.retain(|(n, _)| rows.contains(n));
}

/// The steal a row's section states (`… steal over the row (…): 0.4 %` → `0.4`); `None` in
/// files from before it was measured.
fn row_steal(body: &str) -> Option<&str> {
    let (_, after) = body.split_once("steal over the row (")?;
    let (_, v) = after.split_once("): ")?;
    let (v, _) = v.split_once(" %")?;
    v.parse::<f64>().is_ok().then_some(v)
}

/// Reads and parses the files (`FILE[:ROWS]`, see [`parse_spec`]), then [`across`].
pub fn run(specs: &[std::path::PathBuf]) -> Result<String, String> {
    let named: Vec<_> = specs
        .iter()
        .map(|s| (s.to_string_lossy().into_owned(), s.clone()))
        .collect();
    run_named(&named)
}

/// [`run`] on `(name, FILE[:ROWS])` pairs: each file read from its spec, listed by its name
/// (e.g. relative to the workspace while read by its full path).
pub fn run_named(specs: &[(String, std::path::PathBuf)]) -> Result<String, String> {
    let mut files = Vec::new();
    for (name, spec) in specs {
        let spec = spec.to_string_lossy();
        let (f, rows) = parse_spec(&spec)?;
        let mut w = read_written(std::path::Path::new(f))?;
        if let Some(rows) = &rows {
            only_rows(&mut w, rows);
            if w.sections.is_empty() {
                return Err(format!("{spec}: the file has none of rows {rows:?}"));
            }
        }
        files.push((name.clone(), w));
    }
    across(&files)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(date: &str, cpu: &str, lines: &[&str]) -> Written {
        let mut text = format!(
            "# t\n\n- date: {date}\n- CPU (`lscpu` model name): {cpu}\n\n| row | ours | peer | \
             ratio | ceiling here | goal | |\n|---|---|---|---|---|---|---|\n"
        );
        for l in lines {
            text.push_str(l);
            text.push('\n');
        }
        text.push_str("\n## 1. a row\n\nbody\n\n## 2. another\n\nbody\n");
        parse_written(&text).expect("parses")
    }

    #[test]
    fn lines_parse_with_and_without_the_ceiling_column() {
        let p = parse_line("| 1. SAC update, Hopper: vs JAX (updates/s) | 154 | 151 | 1.02× | 1.98× | ≥ 1.50× | not met |").unwrap();
        assert_eq!(
            (p.ratio, p.ceiling, p.goal, p.share),
            (1.02, Some(1.98), Some(1.5), false)
        );
        let p =
            parse_line("| 1. share (ours, JAX) | 0.516 | 0.505 | 0.516 | — | ≥ 0.750 | not met |")
                .unwrap();
        assert_eq!(
            (p.ratio, p.ceiling, p.goal, p.share),
            (0.516, None, Some(0.75), true)
        );
        let p = parse_line("| 5. e2e vs SB3 | 98.5 | 38.7 | 2.54× | ≥ 3.00× | not met |").unwrap();
        assert_eq!((p.ratio, p.ceiling, p.goal), (2.54, None, Some(3.0)));
        let p = parse_line("| 2. h + H | -- | 38 | -- | — | ≥ 5.00× | -- |").unwrap();
        assert!(p.ratio.is_nan());
        assert!(parse_line("| 1. x | 1 | 2 | fast | — | — | — |").is_err());
        assert!(parse_line("| 1. x | 1 | 2 |").is_err());
    }

    fn out_a() -> Written {
        file(
            "d0",
            "AMD EPYC, 2 logical cores",
            &["| 1. update vs JAX | 1 | 1 | 1.20× | 2.00× | ≥ 1.50× | not met |"],
        )
    }

    #[test]
    fn windows_give_median_range_and_count_of_met_goals() {
        let a = file(
            "d1",
            "AMD EPYC, 2 logical cores",
            &[
                "| 1. update vs JAX | 1 | 1 | 1.20× | 2.00× | ≥ 1.50× | not met |",
                "| 2. h + H B = 1 | 1 | 1 | 4.00× | 13.0× | ≥ 5.00× | not met |",
            ],
        );
        let b = file(
            "d2",
            "AMD EPYC, 2 logical cores",
            &[
                "| 1. update vs JAX | 1 | 1 | 1.60× | 1.90× | ≥ 1.50× | met |",
                "| 2. h + H B = 1 | 1 | 1 | 6.00× | 14.0× | ≥ 5.00× | met |",
            ],
        );
        let c = file(
            "d3",
            "AMD EPYC, 2 logical cores",
            &["| 2. h + H B = 1 | 1 | 1 | 5.50× | 12.0× | ≥ 5.00× | met |"],
        );
        let out = across(&[("a".into(), a), ("b".into(), b), ("c".into(), c)]).unwrap();
        assert!(out.contains("from 3 runs"), "{out}");
        assert!(out.contains("- `a`: run started d1; rows 1, 2"), "{out}");
        // Even count: the mean of the middle two; 1 of 2 met, the median (1.40×) not.
        assert!(
            out.contains("| 1. update vs JAX | 2 | 1.40× | 1.20–1.60× | 1.90–2.00× | ≥ 1.50× | 1 of 2 | not met |"),
            "{out}"
        );
        assert!(
            out.contains(
                "| 2. h + H B = 1 | 3 | 5.50× | 4.00–6.00× | 12.0–14.0× | ≥ 5.00× | 2 of 3 | met |"
            ),
            "{out}"
        );
        // A line the last file added in the middle of its row comes where that file has it.
        let d = file(
            "d4",
            "AMD EPYC, 2 logical cores",
            &[
                "| 1. new line | 1 | 1 | 0.70 | — | ≥ 0.750 | not met |",
                "| 1. update vs JAX | 1 | 1 | 1.30× | 1.90× | ≥ 1.50× | not met |",
            ],
        );
        let out2 = across(&[("a".into(), out_a()), ("d".into(), d)]).unwrap();
        assert!(
            out2.find("| 1. new line").unwrap() < out2.find("| 1. update").unwrap(),
            "{out2}"
        );
        // Row 1's line before row 2's, whatever order the files list them in.
        assert!(out.find("| 1. update").unwrap() < out.find("| 2. h + H").unwrap());
    }

    #[test]
    fn the_runs_list_says_each_rows_steal_where_the_file_has_it() {
        let mut text = String::from(
            "# t\n\n- date: d1\n- CPU (`lscpu` model name): AMD EPYC, 2 logical cores\n\n| row | ours | peer | ratio | \
             ceiling here | goal | |\n|---|---|---|---|---|---|---|\n\
             | 1. a | 1 | 1 | 1.00× | — | — | — |\n| 2. b | 1 | 1 | 1.00× | — | — | — |\n",
        );
        text.push_str(
            "\n## 1. a row\n\nMeasured from d1; load average (1 min) 0.10 before, 0.20 after; \
             steal over the row (the host's share of the cores' time, `/proc/stat`): 2.5 %; \
             the row took 60 s.\n\n## 2. another\n\nMeasured from d1; no steal here.\n",
        );
        let w = parse_written(&text).unwrap();
        let out = across(&[("a".into(), w), ("b".into(), out_a())]).unwrap();
        assert!(
            out.contains("- `a`: run started d1; rows 1, 2; the host's steal: row 1 2.5 %\n"),
            "{out}"
        );
        assert!(out.contains("- `b`: run started d0; rows 1, 2\n"), "{out}");
        assert_eq!(row_steal("steal over the row (x): n/a %"), None);
    }

    #[test]
    fn a_file_can_give_only_some_of_its_rows() {
        assert_eq!(parse_spec("a.md").unwrap(), ("a.md", None));
        assert_eq!(
            parse_spec("t/a.md:1,3").unwrap(),
            ("t/a.md", Some(vec![1, 3]))
        );
        assert_eq!(parse_spec("c:/x.md").unwrap(), ("c:/x.md", None));
        assert!(parse_spec("a.md:7").is_err());
        let mut w = file(
            "d1",
            "X",
            &[
                "| 1. update vs JAX | 1 | 1 | 1.20× | — | ≥ 1.50× | not met |",
                "| 2. h + H B = 1 | 1 | 1 | 4.00× | — | ≥ 5.00× | not met |",
            ],
        );
        only_rows(&mut w, &[2]);
        assert_eq!(w.table.len(), 1);
        assert_eq!(w.sections.len(), 1);
        assert_eq!(w.sections[0].0, 2);
        let out = across(&[("a".into(), w.clone()), ("b".into(), w)]).unwrap();
        assert!(out.contains("rows 2\n"), "{out}");
        assert!(!out.contains("update vs JAX"), "{out}");
    }

    #[test]
    fn a_line_whose_unit_was_added_later_is_the_same_line() {
        let out = across(&[
            ("a".into(), file("d1", "X", &["| 4. physics vs rollout | 1 | 1 | 1.10× | — | ≥ 1.00× | met |"])),
            ("b".into(), file("d2", "X", &["| 4. physics vs rollout (physics steps/s) | 1 | 1 | 0.90× | — | ≥ 1.00× | not met |"])),
        ])
        .unwrap();
        assert!(
            out.contains("| 4. physics vs rollout (physics steps/s) | 2 | 1.00× | 0.900–1.10× | — | ≥ 1.00× | 1 of 2 | met |"),
            "{out}"
        );
        assert_eq!(line_key("a (b) c"), "a (b) c");
        assert_eq!(line_key("share (ours, JAX)"), "share");
    }

    #[test]
    fn a_goal_above_every_ceiling_says_so() {
        let l = "| 5. e2e vs SB3 | 1 | 1 | 2.40× | 2.45× | ≥ 3.00× | not met: above the ceiling |";
        let out = across(&[
            ("a".into(), file("d1", "X", &[l])),
            (
                "b".into(),
                file("d2", "X", &[l.replace("2.45×", "2.50×").as_str()]),
            ),
        ])
        .unwrap();
        assert!(
            out.contains("| 0 of 2 | not met: above the ceiling |"),
            "{out}"
        );
        // Equal figures: one value, not a range.
        assert!(out.contains("| 2 | 2.40× | 2.40× | 2.45–2.50× |"), "{out}");
    }

    #[test]
    fn other_machines_combined_files_and_single_files_are_refused() {
        let l = "| 1. x | 1 | 1 | 1.20× | — | — | — |";
        let err = across(&[
            ("a".into(), file("d1", "AMD EPYC", &[l])),
            ("b".into(), file("d2", "Intel Xeon", &[l])),
        ])
        .unwrap_err();
        assert!(err.contains("b was measured on \"Intel Xeon\""), "{err}");
        let mut combined = file("d1", "X", &[l]);
        combined
            .head
            .push("Combined by `cargo xtask bench-peers --combine` …".into());
        let err =
            across(&[("a".into(), file("d1", "X", &[l])), ("c".into(), combined)]).unwrap_err();
        assert!(err.contains("c was written by --combine"), "{err}");
        assert!(across(&[("a".into(), file("d1", "X", &[l]))]).is_err());
    }
}
