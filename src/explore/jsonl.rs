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
//! `{"mean":[..],"cov":[[..],..],"method_used":"oac"|"oac2","concave":bool|null,"lambda":x,"omega":x,"kl":x,"entropy":x,"objective":x,"fallback":null|"entropy-infeasible"}`
//! (`concave` is `null` for `"method":"oac"`, which does not test it), or
//! `{"error":"...","line":n}` for a bad line (`n` counts input lines from 1; the next line is
//! still processed). An answer whose numbers do not fit `f64` (e.g. `σ = 1e200`, whose
//! variance overflows) is an error line too: every number written is finite.
//!
//! The protocol, for clients that write a line and wait for its answer:
//! - every answer is flushed before the next read that could block, so output is delayed only
//!   while more input is already waiting (piped batches stay fast);
//! - empty or whitespace-only lines are skipped without an answer; a UTF-8 byte-order mark is
//!   accepted at the start of the stream and named as an error anywhere else;
//! - lines longer than [`MAX_LINE_BYTES`] and problems with `d` above [`MAX_DIM`] are error lines
//!   (checked before anything is sized from them), and the stream goes on;
//! - an error writing the answers (stdout closed, a full disk, a closed pipe) ends the run with
//!   that error.

use super::{Method, MethodUsed, Oac2Mode, Problem, Solution, solve};
use serde::{Deserialize, Serialize};
use std::io::{self, BufRead, Write};

/// The largest action dimension `oac2 explore` accepts (a `d = 4096` problem with a Hessian
/// needs about 0.5 GB for the line and the solver's `d×d` buffers, and its answer is ≈ 0.4 GB of
/// text).
pub const MAX_DIM: usize = 4096;

/// The longest input line accepted, in bytes (newline excluded): enough for a `d = 4096` Hessian
/// written with full precision.
pub const MAX_LINE_BYTES: usize = 1 << 30;

/// The UTF-8 byte-order mark.
const BOM: &[u8] = b"\xef\xbb\xbf";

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
    concave: Option<bool>,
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
    /// The input line (from 1); absent when [`answer_line`] is called on its own.
    #[serde(skip_serializing_if = "Option::is_none")]
    line: Option<usize>,
}

impl ErrorOutput {
    fn line(error: String, line: Option<usize>) -> String {
        serde_json::to_string(&ErrorOutput { error, line }).expect("a string always serialises")
    }
}

/// Solves one input line; `Err` carries the message for `{"error": ...}`.
pub fn solve_line(line: &str) -> Result<Solution, String> {
    solve_input(line).map(|(sol, _)| sol)
}

/// `msg` clipped in the middle past [`ECHO_CHARS`] characters: serde quotes the offending
/// value, which can be a line of megabytes, and ends with where it was (`at line 1 column …`).
fn clipped(msg: &str) -> String {
    crate::files::clipped(msg, ECHO_CHARS)
}

/// How much of an error message about an input line is kept.
const ECHO_CHARS: usize = 200;

/// The shortest problem line, quoted when a line is not an object.
const EXAMPLE_LINE: &str = r#"{"mean":[0],"std":[1],"grad":[1],"delta":1,"method":"oac"}"#;

/// What a line holds when it is valid JSON but not an object: serde's own answer to an array —
/// "invalid type: integer, expected a sequence", as if it were the first field — does not say
/// that a line is one object. Lines starting with `{` (every well-formed one) skip the second
/// parse; text that is not JSON at all keeps serde's answer (`None`).
fn not_an_object(line: &str) -> Option<&'static str> {
    if line.trim_start().starts_with('{') {
        return None;
    }
    match serde_json::from_str::<serde_json::Value>(line).ok()? {
        serde_json::Value::Array(_) => Some("an array"),
        serde_json::Value::String(_) => Some("a string"),
        serde_json::Value::Number(_) => Some("a number"),
        serde_json::Value::Bool(_) => Some("a boolean"),
        serde_json::Value::Null => Some("null"),
        serde_json::Value::Object(_) => None,
    }
}

/// [`solve_line`], with the method the line asked for.
fn solve_input(line: &str) -> Result<(Solution, Method), String> {
    if let Some(kind) = not_an_object(line) {
        return Err(format!(
            "bad JSON: expected one object per line, like {EXAMPLE_LINE}, got {kind}"
        ));
    }
    let input: Input =
        serde_json::from_str(line).map_err(|e| format!("bad JSON: {}", clipped(&e.to_string())))?;
    let d = input.mean.len();
    // Shapes first: nothing is sized from them before they are known to be sane.
    if d > MAX_DIM {
        return Err(format!(
            "mean has length {d}, above the limit of {MAX_DIM} dimensions"
        ));
    }
    for (field, len) in [("std", input.std.len()), ("grad", input.grad.len())] {
        if len != d {
            return Err(format!("{field} has length {len}, expected {d}"));
        }
    }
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
    let sol = solve(&problem, method).map_err(|e| e.to_string())?;
    Ok((sol, method))
}

/// The output line (without newline) for one input line.
pub fn answer_line(line: &str) -> String {
    answer(line, None)
}

/// The output line for input line number `number` (named by an error line, if given).
fn answer(line: &str, number: Option<usize>) -> String {
    let solved = solve_input(line).and_then(|(sol, method)| {
        // Σ_E = L Lᵀ may overflow where L does not: every number written must be finite.
        let cov = sol.try_cov().map_err(|e| e.to_string())?;
        Ok((sol, method, cov))
    });
    let (sol, method, cov) = match solved {
        Ok(s) => s,
        Err(error) => return ErrorOutput::line(error, number),
    };
    let d = sol.dim();
    let out = Output {
        mean: &sol.mean,
        cov: cov.chunks(d).collect(),
        method_used: match sol.stats.method_used {
            MethodUsed::Oac => "oac",
            MethodUsed::Oac2 => "oac2",
        },
        concave: (method != Method::Oac).then_some(sol.stats.concave),
        lambda: sol.stats.lambda,
        omega: sol.stats.omega,
        kl: sol.stats.kl,
        entropy: sol.stats.entropy,
        objective: sol.stats.objective,
        fallback: sol.stats.fallback.map(|f| f.name()),
    };
    serde_json::to_string(&out).expect("finite numbers always serialise")
}

/// One input line as read by [`LineReader`].
enum Line {
    /// A whole line (without its newline) in the buffer.
    Complete,
    /// A line longer than [`MAX_LINE_BYTES`], skipped up to its newline: its length.
    TooLong(usize),
    /// The end of the input.
    End,
}

/// Reads lines of at most `max` bytes from `input`, flushing `output` before every read that
/// could block (when nothing of the input is buffered), so that answers wait only while more
/// input is already there.
struct LineReader<R> {
    input: R,
    max: usize,
    /// Nothing of the input is buffered: the next `fill_buf` may block.
    drained: bool,
}

impl<R: BufRead> LineReader<R> {
    fn next(&mut self, buf: &mut Vec<u8>, output: &mut impl Write) -> io::Result<Line> {
        buf.clear();
        let (mut len, mut any) = (0usize, false);
        loop {
            if self.drained {
                output.flush()?;
            }
            let chunk = match self.input.fill_buf() {
                Ok(c) => c,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(e),
            };
            if chunk.is_empty() {
                self.drained = true;
                return Ok(match (any, len > self.max) {
                    (false, _) => Line::End,
                    (true, false) => Line::Complete,
                    (true, true) => Line::TooLong(len),
                });
            }
            any = true;
            let newline = chunk.iter().position(|&b| b == b'\n');
            let take = newline.map_or(chunk.len(), |i| i + 1);
            let body = &chunk[..newline.unwrap_or(chunk.len())];
            len += body.len();
            if len <= self.max {
                buf.extend_from_slice(body);
            } else {
                // Too long: keep nothing more of it (its length is still counted).
                buf.clear();
            }
            self.drained = take == chunk.len();
            self.input.consume(take);
            if newline.is_some() {
                return Ok(if len > self.max {
                    Line::TooLong(len)
                } else {
                    Line::Complete
                });
            }
        }
    }
}

/// Reads problems line by line from `input` and writes one answer line each to `output` (see
/// the module docs for the protocol). Returns `(answered, errors)`; `Err` only for an I/O error
/// reading the input or writing (or flushing) the answers.
pub fn run(input: impl BufRead, mut output: impl Write) -> io::Result<(usize, usize)> {
    let (mut ok, mut bad) = (0, 0);
    let mut reader = LineReader {
        input,
        max: MAX_LINE_BYTES,
        drained: true,
    };
    let mut buf = Vec::new();
    for number in 1.. {
        let answer = match reader.next(&mut buf, &mut output)? {
            Line::End => break,
            Line::TooLong(len) => Some(ErrorOutput::line(
                format!("line of {len} bytes is longer than the limit of {MAX_LINE_BYTES}"),
                Some(number),
            )),
            Line::Complete => {
                let bytes = buf.strip_suffix(b"\r").unwrap_or(&buf);
                let bytes = match bytes.strip_prefix(BOM) {
                    Some(rest) if number == 1 => rest,
                    _ => bytes,
                };
                if bytes.starts_with(BOM) {
                    Some(ErrorOutput::line(
                        "a UTF-8 byte-order mark (U+FEFF) starts this line; it is accepted only \
                         at the start of the stream"
                            .into(),
                        Some(number),
                    ))
                } else if bytes.iter().all(u8::is_ascii_whitespace) {
                    None
                } else {
                    Some(match std::str::from_utf8(bytes) {
                        Ok(line) => answer(line, Some(number)),
                        Err(e) => ErrorOutput::line(format!("bad UTF-8: {e}"), Some(number)),
                    })
                }
            }
        };
        let Some(answer) = answer else { continue };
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A writer that records, at each flush, how many bytes had been written.
    #[derive(Default)]
    struct Recorder {
        bytes: Vec<u8>,
        flushed_at: Vec<usize>,
    }

    impl Write for Recorder {
        fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
            self.bytes.extend_from_slice(buf);
            Ok(buf.len())
        }
        fn flush(&mut self) -> io::Result<()> {
            self.flushed_at.push(self.bytes.len());
            Ok(())
        }
    }

    const OAC: &str = EXAMPLE_LINE;

    #[test]
    fn a_line_that_is_not_an_object_is_told_so_with_an_example() {
        for (line, kind) in [
            ("[1, 2]", "an array"),
            (&format!("[{OAC}]"), "an array"),
            ("  \"mean\"", "a string"),
            ("-3", "a number"),
            ("7", "a number"),
            ("true", "a boolean"),
            ("false", "a boolean"),
            ("null", "null"),
        ] {
            let msg = solve_line(line).unwrap_err();
            assert_eq!(
                msg,
                format!("bad JSON: expected one object per line, like {EXAMPLE_LINE}, got {kind}"),
                "{line}"
            );
        }
        // Text that is not JSON at all is not named as a kind: serde says where it broke.
        for line in ["nonsense", "fals", "-x", "[1, 2"] {
            let msg = solve_line(line).unwrap_err();
            assert!(
                msg.starts_with("bad JSON: ") && !msg.contains("expected one object"),
                "{line}: {msg}"
            );
        }
        // The example it quotes is itself a line that solves.
        assert!(solve_line(EXAMPLE_LINE).is_ok());
        // An object, even a broken one, still gets serde's own answer.
        let msg = solve_line(r#"{"mean":1}"#).unwrap_err();
        assert!(msg.starts_with("bad JSON: invalid type: integer"), "{msg}");
    }

    #[test]
    fn an_error_quotes_a_long_input_clipped_keeping_where_it_was() {
        let line = format!(
            r#"{{"mean":"{}","std":[1],"grad":[1]}}"#,
            "é".repeat(1_000_000)
        );
        let msg = solve_line(&line).unwrap_err();
        assert!(
            msg.chars().count() < 300,
            "{} characters",
            msg.chars().count()
        );
        assert!(msg.starts_with("bad JSON: invalid type: string"), "{msg}");
        assert!(
            msg.contains("characters) …") && msg.contains(" at line 1 column "),
            "{msg}"
        );
        assert_eq!(clipped("short"), "short");
    }

    #[test]
    fn a_too_long_line_is_an_error_line_and_the_next_is_answered() {
        let input = format!("{}\n{OAC}\n", "x".repeat(100));
        let mut reader = LineReader {
            input: io::BufReader::with_capacity(16, input.as_bytes()),
            max: 64,
            drained: true,
        };
        let (mut buf, mut out) = (Vec::new(), Recorder::default());
        assert!(matches!(
            reader.next(&mut buf, &mut out).unwrap(),
            Line::TooLong(100)
        ));
        assert!(matches!(
            reader.next(&mut buf, &mut out).unwrap(),
            Line::Complete
        ));
        assert_eq!(buf, OAC.as_bytes());
        assert!(matches!(
            reader.next(&mut buf, &mut out).unwrap(),
            Line::End
        ));
    }

    #[test]
    fn answers_are_flushed_before_every_read_that_could_block() {
        // Small reads: the reader's buffer runs dry inside lines and between them.
        let input = format!("{OAC}\n{OAC}\n");
        let mut out = Recorder::default();
        run(io::BufReader::with_capacity(8, input.as_bytes()), &mut out).unwrap();
        let first = out.bytes.iter().position(|&b| b == b'\n').unwrap() + 1;
        assert!(
            out.flushed_at.contains(&first),
            "the first answer was flushed before the second line was read: {:?}",
            out.flushed_at
        );
    }
}
