//! Finite-difference helpers shared by the tape tests (f64).
#![allow(dead_code, clippy::needless_range_loop)]

use oac2::autodiff::{Seed, Tape, Var};
use oac2::rng::{self, Purpose};
use rand_chacha::ChaCha8Rng;

pub fn rng(index: u64) -> ChaCha8Rng {
    rng::stream(2026, Purpose::Testing, index)
}

pub fn uniform_vec(rng: &mut ChaCha8Rng, n: usize, lo: f64, hi: f64) -> Vec<f64> {
    (0..n).map(|_| rng::uniform(rng, lo, hi)).collect()
}

pub fn normal_vec(rng: &mut ChaCha8Rng, n: usize) -> Vec<f64> {
    (0..n).map(|_| rng::standard_normal(rng)).collect()
}

/// A leaf of a test function: column-major data.
#[derive(Clone, Debug)]
pub struct Leaf {
    pub rows: usize,
    pub cols: usize,
    pub data: Vec<f64>,
}

/// Builds a scalar (`1 × 1`) output from the leaves.
pub trait Build: Fn(&mut Tape<'_, f64>, &[Var]) -> Var {}
impl<F: Fn(&mut Tape<'_, f64>, &[Var]) -> Var> Build for F {}

fn record<'a>(tape: &mut Tape<'a, f64>, leaves: &[Leaf], f: &impl Build) -> (Vec<Var>, Var) {
    let vars: Vec<Var> = leaves
        .iter()
        .map(|l| tape.input_slice(l.rows, l.cols, &l.data, true))
        .collect();
    let y = f(tape, &vars);
    (vars, y)
}

/// `f(leaves)`, summing the output's entries.
pub fn value(leaves: &[Leaf], f: &impl Build) -> f64 {
    let mut tape = Tape::new();
    let (_, y) = record(&mut tape, leaves, f);
    tape.value(y).iter().sum()
}

/// Reverse-mode gradient with respect to leaf `i` (zeros if unreached).
pub fn grad(leaves: &[Leaf], f: &impl Build, i: usize) -> Vec<f64> {
    let mut tape = Tape::new();
    let (vars, y) = record(&mut tape, leaves, f);
    tape.backward(y).unwrap();
    tape.grad(vars[i])
        .map_or_else(|| vec![0.0; leaves[i].data.len()], |g| g.to_vec())
}

/// Forward-over-reverse: `(gradient, k stacked HVPs)` with respect to leaf `i`.
pub fn hvp(
    leaves: &[Leaf],
    f: &impl Build,
    i: usize,
    k: usize,
    dirs: &[f64],
) -> (Vec<f64>, Vec<f64>) {
    let mut tape = Tape::new();
    let (vars, y) = record(&mut tape, leaves, f);
    tape.backward_hvp(y, vars[i], Seed::Dirs { k, data: dirs })
        .unwrap();
    let n = leaves[i].data.len();
    let g = tape
        .grad(vars[i])
        .map_or_else(|| vec![0.0; n], |g| g.to_vec());
    let h = tape
        .grad_tangent(vars[i])
        .map_or_else(|| vec![0.0; k * n], |h| h.to_vec());
    (g, h)
}

/// Central finite-difference gradient of `f` with respect to leaf `i`, step `h`.
pub fn fd_grad(leaves: &[Leaf], f: &impl Build, i: usize, h: f64) -> Vec<f64> {
    let n = leaves[i].data.len();
    (0..n)
        .map(|e| {
            let mut p = leaves.to_vec();
            p[i].data[e] += h;
            let mut m = leaves.to_vec();
            m[i].data[e] -= h;
            (value(&p, f) - value(&m, f)) / (2.0 * h)
        })
        .collect()
}

/// Direction `j` of a stacked `(k·r) × c` matrix as a plain `r × c` column-major vector.
pub fn unstack(stacked: &[f64], k: usize, j: usize, r: usize, c: usize) -> Vec<f64> {
    let mut out = vec![0.0; r * c];
    for col in 0..c {
        for b in 0..r {
            out[col * r + b] = stacked[col * k * r + j * r + b];
        }
    }
    out
}

/// Central differences of the (reverse-mode) gradient along direction `dir` of leaf `i`.
pub fn fd_hvp(leaves: &[Leaf], f: &impl Build, i: usize, dir: &[f64], h: f64) -> Vec<f64> {
    let mut p = leaves.to_vec();
    let mut m = leaves.to_vec();
    for e in 0..dir.len() {
        p[i].data[e] += h * dir[e];
        m[i].data[e] -= h * dir[e];
    }
    let gp = grad(&p, f, i);
    let gm = grad(&m, f, i);
    gp.iter()
        .zip(&gm)
        .map(|(a, b)| (a - b) / (2.0 * h))
        .collect()
}

/// `|a − b| ≤ atol + rtol·|b|` entrywise, with a message naming the entry.
pub fn assert_close(what: &str, got: &[f64], want: &[f64], atol: f64, rtol: f64) {
    assert_eq!(got.len(), want.len(), "{what}: lengths");
    for (e, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() <= atol + rtol * w.abs(),
            "{what}: entry {e}: got {g}, want {w} (diff {})",
            (g - w).abs()
        );
    }
}
