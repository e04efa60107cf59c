//! End to end: `oac2 explore` reads JSON lines and answers each, errors included.

use oac2::explore::{Method, Oac2Mode, Problem, solve};
use serde_json::Value;
use std::io::Write;
use std::process::{Command, Stdio};

fn run(input: &str) -> Vec<Value> {
    let mut child = Command::new(env!("CARGO_BIN_EXE_oac2"))
        .arg("explore")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(input.as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success());
    String::from_utf8(out.stdout)
        .unwrap()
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
