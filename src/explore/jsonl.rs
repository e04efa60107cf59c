//! The JSON-lines front end of `oac2 explore`: one problem per input line, one answer per
//! output line, so anyone can check our answers from another language.
//!
//! Input line:
//! `{"mean":[..],"std":[..],"grad":[..],"hess":[[..],..],"delta":23.53,"min_entropy":-6.0,"method":"oac"|"oac2"|"oac2-trust-region"}`
//! (`hess` optional — the linear model without it; `min_entropy` required for the OAC2 methods
//! only; `"oac2"` is [`Oac2Mode::Paper`]; optional `"entropy_bound":"fallback"|"strict"`, default
//! `"fallback"`: whether a state whose entropy bound cannot be met within `δ` gets eq. 10's
//! answer, flagged, or an error — see [`Method::Oac2Strict`]).
//!
//! Output line:
//! `{"mean":[..],"cov":[[..],..],"method_used":"oac"|"oac2","concave":bool,"lambda":x,"omega":x,"kl":x,"entropy":x,"objective":x,"fallback":null|"entropy-infeasible"}`
//! or `{"error":"..."}` for a bad line (the next line is still processed).

use super::{Method, MethodUsed, Oac2Mode, Problem, Solution, solve};
use serde::{Deserialize, Serialize};
use std::io::{self, BufRead, Write};

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Input {
    mean: Vec<f64>,
    std: Vec<f64>,
    grad: Vec<f64>,
    #[serde(default)]
    hess: Option<Vec<Vec<f64>>>,
    delta: f64,
    #[serde(default)]
    min_entropy: Option<f64>,
    method: MethodName,
    #[serde(default)]
    entropy_bound: EntropyBound,
}

/// What to do with a state whose entropy bound is infeasible.
#[derive(Deserialize, Clone, Copy, Default)]
enum EntropyBound {
    #[default]
    #[serde(rename = "fallback")]
    Fallback,
    #[serde(rename = "strict")]
    Strict,
}

#[derive(Deserialize, Clone, Copy)]
enum MethodName {
    #[serde(rename = "oac")]
    Oac,
    #[serde(rename = "oac2")]
    Oac2,
    #[serde(rename = "oac2-trust-region")]
    Oac2TrustRegion,
}

#[derive(Serialize)]
struct Output<'a> {
    mean: &'a [f64],
    cov: Vec<&'a [f64]>,
    method_used: &'static str,
    concave: bool,
    lambda: f64,
    omega: f64,
    kl: f64,
    entropy: f64,
    objective: f64,
    fallback: Option<&'static str>,
}

#[derive(Serialize)]
struct ErrorOutput {
    error: String,
}

/// Solves one input line; `Err` carries the message for `{"error": ...}`.
pub fn solve_line(line: &str) -> Result<Solution, String> {
    let input: Input = serde_json::from_str(line).map_err(|e| format!("bad JSON: {e}"))?;
    let d = input.mean.len();
    let hess = match &input.hess {
        None => None,
        Some(rows) => {
            if rows.len() != d {
                return Err(format!("hess has {} rows, expected {d}", rows.len()));
            }
            if let Some((i, row)) = rows.iter().enumerate().find(|(_, r)| r.len() != d) {
                return Err(format!(
                    "hess row {i} has length {}, expected {d}",
                    row.len()
                ));
            }
            Some(rows.concat())
        }
    };
    let mode = match input.method {
        MethodName::Oac => None,
        MethodName::Oac2 => Some(Oac2Mode::Paper),
        MethodName::Oac2TrustRegion => Some(Oac2Mode::TrustRegion),
    };
    let method = match (mode, input.entropy_bound) {
        (None, _) => Method::Oac,
        (Some(mode), EntropyBound::Fallback) => Method::Oac2(mode),
        (Some(mode), EntropyBound::Strict) => Method::Oac2Strict(mode),
    };
    let min_entropy = match (mode, input.min_entropy) {
        (_, Some(e)) => e,
        (None, None) => f64::NEG_INFINITY,
        (Some(_), None) => return Err("min_entropy is required for oac2".into()),
    };
    let problem = Problem {
        mean: &input.mean,
        std: &input.std,
        grad: &input.grad,
        hess: hess.as_deref(),
        delta: input.delta,
        min_entropy,
    };
    solve(&problem, method).map_err(|e| e.to_string())
}

/// The output line (without newline) for one input line.
pub fn answer_line(line: &str) -> String {
    match solve_line(line) {
        Ok(sol) => {
            let d = sol.dim();
            let cov = sol.cov();
            let out = Output {
                mean: &sol.mean,
                cov: cov.chunks(d).collect(),
                method_used: match sol.stats.method_used {
                    MethodUsed::Oac => "oac",
                    MethodUsed::Oac2 => "oac2",
                },
                concave: sol.stats.concave,
                lambda: sol.stats.lambda,
                omega: sol.stats.omega,
                kl: sol.stats.kl,
                entropy: sol.stats.entropy,
                objective: sol.stats.objective,
                fallback: sol.stats.fallback.map(|f| f.name()),
            };
            serde_json::to_string(&out).expect("finite numbers always serialise")
        }
        Err(error) => {
            serde_json::to_string(&ErrorOutput { error }).expect("a string always serialises")
        }
    }
}

/// Reads problems line by line from `input`, writes one answer line each to `output`.
/// Returns `(answered, errors)`.
pub fn run(mut input: impl BufRead, mut output: impl Write) -> io::Result<(usize, usize)> {
    let (mut ok, mut bad) = (0, 0);
    let mut buf = Vec::new();
    loop {
        buf.clear();
        if input.read_until(b'\n', &mut buf)? == 0 {
            break;
        }
        let bytes = buf.strip_suffix(b"\n").unwrap_or(&buf);
        let bytes = bytes.strip_suffix(b"\r").unwrap_or(bytes);
        let answer = match std::str::from_utf8(bytes) {
            Ok(line) => answer_line(line),
            Err(e) => serde_json::to_string(&ErrorOutput {
                error: format!("bad UTF-8: {e}"),
            })
            .expect("a string always serialises"),
        };
        if answer.starts_with("{\"error\"") {
            bad += 1;
        } else {
            ok += 1;
        }
        writeln!(output, "{answer}")?;
    }
    output.flush()?;
    Ok((ok, bad))
}
