//! End to end: `oac2 explore` reads JSON lines and answers each, errors included.

use oac2::explore::{Method, Oac2Mode, Problem, solve};
use serde_json::Value;
use std::io::Write;
use std::process::{Command, Stdio};

/// `oac2 explore`'s output for `input` (it must exit 0).
fn run_text(input: &str) -> String {
    let mut child = Command::new(env!("CARGO_BIN_EXE_oac2"))
        .arg("explore")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    // Written from another thread: answers come while input is still being written, and a
    // large answer would fill the pipe while this thread is still writing.
    let mut stdin = child.stdin.take().unwrap();
    let input = input.to_string();
    let writer = std::thread::spawn(move || stdin.write_all(input.as_bytes()).unwrap());
    let out = child.wait_with_output().unwrap();
    writer.join().unwrap();
    assert!(out.status.success());
    String::from_utf8(out.stdout).unwrap()
}

fn run(input: &str) -> Vec<Value> {
    run_text(input)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

#[test]
fn explore_answers_every_line_and_reports_bad_lines() {
    let input = concat!(
        r#"{"mean":[0.1,-0.2],"std":[0.5,0.3],"grad":[1.0,2.0],"hess":[[-1.0,0.2],[0.2,-0.5]],"delta":23.53,"min_entropy":-6.0,"method":"oac2"}"#,
        "\n",
        "not json\n",
        r#"{"mean":[0.1,-0.2],"std":[0.5,-0.3],"grad":[1.0,2.0],"delta":1.0,"method":"oac"}"#,
        "\n",
        r#"{"mean":[0.1,-0.2],"std":[0.5,0.3],"grad":[1.0,2.0],"hess":[[1.0,0.2],[0.2,-0.5]],"delta":23.53,"min_entropy":-6.0,"method":"oac2-trust-region"}"#,
        "\n",
        r#"{"mean":[0.1,-0.2],"std":[0.5,0.3],"grad":[1.0,2.0],"delta":23.53,"method":"oac"}"#,
        "\n",
        r#"{"mean":[0.1,-0.2],"std":[0.5,0.3],"grad":[1.0,2.0],"hess":[[1.0,0.2]],"delta":1.0,"min_entropy":-6.0,"method":"oac2"}"#,
        "\n",
        r#"{"mean":[0.1,-0.2],"std":[0.5,0.3],"grad":[1.0,2.0],"delta":1.0,"method":"oac2"}"#,
        "\n",
    );
    let out = run(input);
    assert_eq!(out.len(), 7);
    for k in [1, 2, 5, 6] {
        assert!(out[k]["error"].is_string(), "line {k}: {}", out[k]);
    }
    assert!(out[2]["error"].as_str().unwrap().contains("std[1] = -0.3"));

    // Answers carry exactly the documented keys and agree with the library.
    let keys = [
        "mean",
        "cov",
        "method_used",
        "concave",
        "lambda",
        "omega",
        "kl",
        "entropy",
        "objective",
        "fallback",
    ];
    let cases: [(usize, Option<[f64; 4]>, Method); 3] = [
        (
            0,
            Some([-1.0, 0.2, 0.2, -0.5]),
            Method::Oac2(Oac2Mode::Paper),
        ),
        (
            3,
            Some([1.0, 0.2, 0.2, -0.5]),
            Method::Oac2(Oac2Mode::TrustRegion),
        ),
        (4, None, Method::Oac),
    ];
    for (k, hess, method) in cases {
        let obj = out[k].as_object().unwrap();
        assert_eq!(obj.len(), keys.len(), "{}", out[k]);
        for key in keys {
            assert!(obj.contains_key(key), "line {k} lacks {key}");
        }
        let p = Problem {
            mean: &[0.1, -0.2],
            std: &[0.5, 0.3],
            grad: &[1.0, 2.0],
            hess: hess.as_ref().map(|h| &h[..]),
            delta: 23.53,
            min_entropy: -6.0,
        };
        let sol = solve(&p, method).unwrap();
        assert_eq!(floats(&out[k]["mean"]), sol.mean);
        let cov: Vec<f64> = out[k]["cov"]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(floats)
            .collect();
        assert_eq!(cov, sol.cov());
        assert_eq!(out[k]["kl"].as_f64().unwrap(), sol.stats.kl);
        assert_eq!(out[k]["objective"].as_f64().unwrap(), sol.stats.objective);
        assert!(out[k]["kl"].as_f64().unwrap() <= 23.53 * (1.0 + 1e-9));
    }
    assert_eq!(out[0]["method_used"], "oac2");
    assert_eq!(out[0]["concave"], true);
    assert_eq!(out[3]["method_used"], "oac2");
    assert_eq!(out[3]["concave"], false);
    assert_eq!(out[4]["method_used"], "oac");
}

/// The issue's reproduction (d = 8, σ = 0.0369, δ = 23.53, ε = −6): the least KL at entropy
/// ≥ ε exceeds δ. A concave state gets eq. 10's answer flagged `entropy-infeasible`, or an error
/// with `"entropy_bound":"strict"`; a non-concave one is OAC's in paper mode, unflagged; and a
/// feasible σ (0.0498) answers with the second-order solution.
#[test]
fn infeasible_entropy_bound_falls_back_to_eq_10_unless_strict() {
    let line = |std: f64, h00: f64, method: &str, bound: &str| {
        let d = 8;
        let hess: Vec<Vec<f64>> = (0..d)
            .map(|i| {
                (0..d)
                    .map(|j| match (i == j, i) {
                        (true, 0) => h00,
                        (true, _) => -1.0,
                        _ => 0.0,
                    })
                    .collect()
            })
            .collect();
        let mut v = serde_json::json!({
            "mean": vec![0.0; d], "std": vec![std; d], "grad": vec![1.0; d], "hess": hess,
            "delta": 23.53, "min_entropy": -6.0, "method": method,
        });
        if !bound.is_empty() {
            v["entropy_bound"] = bound.into();
        }
        format!("{v}\n")
    };
    let input = [
        line(0.0369, -1.0, "oac2", ""),
        line(0.0369, -1.0, "oac2", "strict"),
        line(0.0369, 1.0, "oac2", "strict"),
        line(0.0369, 1.0, "oac2-trust-region", ""),
        line(0.0498, -1.0, "oac2", ""),
        line(0.0369, -1.0, "oac2", "lenient"),
    ]
    .concat();
    let out = run(&input);
    assert_eq!(out.len(), 6);
    assert_eq!(out[0]["fallback"], "entropy-infeasible");
    assert_eq!(out[0]["method_used"], "oac");
    assert_eq!(out[0]["concave"], true);
    let kl = out[0]["kl"].as_f64().unwrap();
    assert!((kl - 23.53).abs() < 1e-9, "{kl}");
    let cov = out[0]["cov"][3][3].as_f64().unwrap();
    assert_eq!(cov, 0.0369 * 0.0369);
    let err = out[1]["error"].as_str().unwrap();
    assert!(err.contains("infeasible entropy bound"), "{err}");
    assert_eq!(out[2]["method_used"], "oac");
    assert!(out[2]["fallback"].is_null());
    assert_eq!(out[3]["fallback"], "entropy-infeasible");
    assert_eq!(out[3]["concave"], false);
    assert_eq!(out[4]["method_used"], "oac2");
    assert!(out[4]["fallback"].is_null());
    assert!(out[5]["error"].as_str().unwrap().contains("lenient"));
}

const OAC_LINE: &str = r#"{"mean":[0.1],"std":[0.5],"grad":[1.0],"delta":1.0,"method":"oac"}"#;

/// A client that writes one line and waits for its answer gets it while stdin is still open.
#[test]
fn issue_12_each_answer_is_written_before_the_next_line_arrives() {
    use std::io::{BufRead, BufReader};
    let mut child = Command::new(env!("CARGO_BIN_EXE_oac2"))
        .arg("explore")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let stdout = child.stdout.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines() {
            if tx.send(line.unwrap()).is_err() {
                break;
            }
        }
    });
    for k in 0..3 {
        writeln!(stdin, "{OAC_LINE}").unwrap();
        stdin.flush().unwrap();
        let answer = rx
            .recv_timeout(std::time::Duration::from_secs(20))
            .unwrap_or_else(|_| panic!("no answer to line {k} while stdin stays open"));
        assert!(answer.starts_with("{\"mean\""), "{answer}");
    }
    drop(stdin);
    assert!(child.wait().unwrap().success());
}

/// Shapes are checked before anything is sized from them: a 100 000-long `mean` (which asked
/// for 80 GB and aborted) is an error line, and the stream goes on, earlier answers intact.
#[test]
fn issue_12_huge_or_mismatched_dimensions_are_error_lines_not_aborts() {
    let d = 100_000;
    let huge = format!(
        r#"{{"mean":{:?},"std":[1.0],"grad":[1.0],"delta":1.0,"method":"oac2","min_entropy":-6}}"#,
        vec![0.0; d]
    );
    let huge_ok_shape = serde_json::json!({
        "mean": vec![0.0; 5000], "std": vec![1.0; 5000], "grad": vec![1.0; 5000],
        "delta": 1.0, "method": "oac",
    });
    let input = format!("{OAC_LINE}\n{huge}\n{huge_ok_shape}\n{OAC_LINE}\n");
    let out = run(&input);
    assert_eq!(out.len(), 4);
    assert!(out[0]["mean"].is_array());
    let e1 = out[1]["error"].as_str().unwrap();
    assert!(e1.contains("100000") && e1.contains("4096"), "{e1}");
    assert_eq!(out[1]["line"], 2);
    let e2 = out[2]["error"].as_str().unwrap();
    assert!(e2.contains("5000") && e2.contains("4096"), "{e2}");
    assert!(out[3]["mean"].is_array());
}

/// OAC needs no d³ work: d = 3000 with and without a Hessian answers in seconds (55 s before).
#[test]
fn issue_12_oac_at_d_3000_takes_no_cubic_time() {
    let d = 3000;
    let mut hess = vec![vec![0.0; d]; d];
    for (i, row) in hess.iter_mut().enumerate() {
        row[i] = -1.0;
        row[(i + 1) % d] = 0.25;
        row[(i + d - 1) % d] = 0.25;
    }
    let linear = serde_json::json!({
        "mean": vec![0.0; d], "std": vec![0.5; d], "grad": vec![1.0; d],
        "delta": 23.53, "method": "oac",
    });
    let mut quadratic = linear.clone();
    quadratic["hess"] = serde_json::json!(hess);
    let t0 = std::time::Instant::now();
    let out = run(&format!("{linear}\n{quadratic}\n"));
    let secs = t0.elapsed().as_secs_f64();
    assert_eq!(out.len(), 2);
    for o in &out {
        assert_eq!(o["method_used"], "oac", "{}", &o.to_string()[..200]);
        assert!(o["concave"].is_null(), "OAC does not test concavity");
        assert_eq!(o["cov"][7][7].as_f64(), Some(0.25));
        assert_eq!(o["cov"][7][8].as_f64(), Some(0.0));
        assert!((o["kl"].as_f64().unwrap() - 23.53).abs() < 1e-9);
    }
    assert!(secs < 30.0, "d = 3000 OAC took {secs:.1} s");
}

/// Every number written is finite: an answer whose covariance overflows is an error line.
#[test]
fn issue_12_a_non_finite_answer_is_an_error_line() {
    let line = |std: f64, method: &str| {
        format!(
            r#"{{"mean":[0.0],"std":[{std:e}],"grad":[1.0],"delta":1.0,"min_entropy":-6,"method":"{method}"}}"#
        )
    };
    let input = [
        line(1e200, "oac"),
        line(1e160, "oac"),
        line(1e200, "oac2-trust-region"),
        line(1e200, "oac2"),
        line(1.0, "oac"),
    ]
    .join("\n");
    let text = run_text(&input);
    assert!(!text.contains("[null") && !text.contains("null]"), "{text}");
    let out: Vec<Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(out.len(), 5, "{text}");
    for o in &out[..4] {
        assert!(o["error"].as_str().unwrap().contains("overflow"), "{o}");
    }
    assert_eq!(out[4]["cov"][0][0], 1.0);
}

/// Blank lines get no answer; a byte-order mark is accepted at the start and named elsewhere.
#[test]
fn issue_12_blank_lines_are_skipped_and_a_bom_is_accepted_at_the_start() {
    let input = format!("\u{feff}{OAC_LINE}\n\n   \r\n\t\n{OAC_LINE}\r\n\u{feff}{OAC_LINE}\n");
    let out = run(&input);
    assert_eq!(out.len(), 3, "{out:?}");
    assert!(out[0]["mean"].is_array() && out[1]["mean"].is_array());
    let e = out[2]["error"].as_str().unwrap();
    assert!(e.contains("byte-order mark"), "{e}");
    assert_eq!(out[2]["line"], 6);
}

/// With stdout closed (`>&-`) every answer would be lost: that is an error, not exit 0.
#[test]
fn issue_12_a_closed_stdout_is_an_error() {
    let bin = env!("CARGO_BIN_EXE_oac2");
    let out = Command::new("sh")
        .arg("-c")
        .arg(format!("echo '{OAC_LINE}' | '{bin}' explore >&-"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("stdout is closed"), "{stderr}");
    // Sending the answers to /dev/null on purpose is fine.
    let out = Command::new("sh")
        .arg("-c")
        .arg(format!("echo '{OAC_LINE}' | '{bin}' explore >/dev/null"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
}
