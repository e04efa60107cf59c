//! Every tape op: reverse-mode gradient and forward-over-reverse Hessian-vector products against
#![allow(clippy::needless_range_loop)]
//! central finite differences in f64, on seeded random shapes including 1×1 and empty batches.
//!
//! Tolerances: gradients `|g − fd| ≤ 1e-7 + 1e-6·|fd|` (step 1e-5: truncation ~1e-10, rounding
//! ~1e-11); HVPs against central differences of the exact gradient, same tolerance.
//! Each op is checked alone (`sum(w ⊙ op(x))`) and inside a smooth chain
//! (`sum(w ⊙ tanh(op(pre(x))))`) so that non-zero forward tangents *and* non-zero incoming
//! adjoint tangents pass through it.

mod common;
use common::*;
use oac2::autodiff::{Tape, Unary, Var};

const H: f64 = 1e-5;
const ATOL: f64 = 1e-7;
const RTOL: f64 = 1e-6;

/// One op under test: its leaf shapes for a given `(r, c)`, a pre-map keeping inputs in the
/// op's domain, and the op.
struct Case {
    name: &'static str,
    shapes: fn(usize, usize) -> Vec<(usize, usize)>,
    pre: Unary,
    op: fn(&mut Tape<'_, f64>, &[Var]) -> Var,
    /// Input range.
    lo: f64,
    hi: f64,
}

fn same1(r: usize, c: usize) -> Vec<(usize, usize)> {
    vec![(r, c)]
}
fn same2(r: usize, c: usize) -> Vec<(usize, usize)> {
    vec![(r, c), (r, c)]
}

fn cases() -> Vec<Case> {
    let un = |name, f: Unary, pre: Unary, lo, hi| Case {
        name,
        shapes: same1,
        pre,
        op: match f {
            Unary::Relu => |t, v| t.relu(v[0]),
            Unary::Tanh => |t, v| t.tanh(v[0]),
            Unary::Elu => |t, v| t.elu(v[0]),
            Unary::Silu => |t, v| t.silu(v[0]),
            Unary::Softplus => |t, v| t.softplus(v[0]),
            Unary::Sigmoid => |t, v| t.sigmoid(v[0]),
            Unary::Abs => |t, v| t.abs(v[0]),
            Unary::Exp => |t, v| t.exp(v[0]),
            Unary::Log => |t, v| t.log(v[0]),
            Unary::Square => |t, v| t.square(v[0]),
            Unary::Clamp { .. } => |t, v| t.clamp(v[0], -0.5, 0.7),
        },
        lo,
        hi,
    };
    vec![
        un("relu", Unary::Relu, Unary::Tanh, -2.0, 2.0),
        un("tanh", Unary::Tanh, Unary::Tanh, -2.0, 2.0),
        un("elu", Unary::Elu, Unary::Tanh, -2.0, 2.0),
        un("silu", Unary::Silu, Unary::Tanh, -2.0, 2.0),
        un("softplus", Unary::Softplus, Unary::Tanh, -2.0, 2.0),
        un("sigmoid", Unary::Sigmoid, Unary::Tanh, -2.0, 2.0),
        un("abs", Unary::Abs, Unary::Tanh, -2.0, 2.0),
        un("exp", Unary::Exp, Unary::Tanh, -2.0, 2.0),
        un("log", Unary::Log, Unary::Exp, 0.3, 2.0),
        un("square", Unary::Square, Unary::Tanh, -2.0, 2.0),
        un(
            "clamp",
            Unary::Clamp { lo: -0.5, hi: 0.7 },
            Unary::Tanh,
            -2.0,
            2.0,
        ),
        Case {
            name: "add",
            shapes: same2,
            pre: Unary::Tanh,
            op: |t, v| t.add(v[0], v[1]),
            lo: -2.0,
            hi: 2.0,
        },
        Case {
            name: "sub",
            shapes: same2,
            pre: Unary::Tanh,
            op: |t, v| t.sub(v[0], v[1]),
            lo: -2.0,
            hi: 2.0,
        },
        Case {
            name: "mul",
            shapes: same2,
            pre: Unary::Tanh,
            op: |t, v| t.mul(v[0], v[1]),
            lo: -2.0,
            hi: 2.0,
        },
        Case {
            name: "mul_self",
            shapes: same1,
            pre: Unary::Tanh,
            op: |t, v| t.mul(v[0], v[0]),
            lo: -2.0,
            hi: 2.0,
        },
        Case {
            name: "min",
            shapes: same2,
            pre: Unary::Tanh,
            op: |t, v| t.min(v[0], v[1]),
            lo: -2.0,
            hi: 2.0,
        },
        Case {
            name: "scale",
            shapes: same1,
            pre: Unary::Tanh,
            op: |t, v| t.scale(v[0], -1.7),
            lo: -2.0,
            hi: 2.0,
        },
        Case {
            name: "add_scalar",
            shapes: same1,
            pre: Unary::Tanh,
            op: |t, v| t.add_scalar(v[0], 0.3),
            lo: -2.0,
            hi: 2.0,
        },
        Case {
            name: "matmul",
            shapes: |r, c| vec![(r, c), (c, 3)],
            pre: Unary::Tanh,
            op: |t, v| t.matmul(v[0], v[1]),
            lo: -2.0,
            hi: 2.0,
        },
        Case {
            name: "matmul_self_square",
            shapes: |_, c| vec![(c, c)],
            pre: Unary::Tanh,
            op: |t, v| t.matmul(v[0], v[0]),
            lo: -2.0,
            hi: 2.0,
        },
        Case {
            name: "linear",
            shapes: |r, c| vec![(r, c), (c, 3), (1, 3)],
            pre: Unary::Tanh,
            op: |t, v| t.linear(v[0], v[1], v[2]),
            lo: -2.0,
            hi: 2.0,
        },
        Case {
            name: "add_bias",
            shapes: |r, c| vec![(r, c), (1, c)],
            pre: Unary::Tanh,
            op: |t, v| t.add_bias(v[0], v[1]),
            lo: -2.0,
            hi: 2.0,
        },
        Case {
            name: "concat_cols",
            shapes: |r, c| vec![(r, c), (r, 2)],
            pre: Unary::Tanh,
            op: |t, v| t.concat_cols(v[0], v[1]),
            lo: -2.0,
            hi: 2.0,
        },
        Case {
            name: "slice_cols",
            shapes: |r, c| vec![(r, c + 2)],
            pre: Unary::Tanh,
            op: |t, v| t.slice_cols(v[0], 1, 2),
            lo: -2.0,
            hi: 2.0,
        },
        Case {
            name: "sum",
            shapes: same1,
            pre: Unary::Tanh,
            op: |t, v| t.sum(v[0]),
            lo: -2.0,
            hi: 2.0,
        },
        Case {
            name: "mean",
            shapes: same1,
            pre: Unary::Tanh,
            op: |t, v| t.mean(v[0]),
            lo: -2.0,
            hi: 2.0,
        },
        Case {
            name: "sum_cols",
            shapes: same1,
            pre: Unary::Tanh,
            op: |t, v| t.sum_cols(v[0]),
            lo: -2.0,
            hi: 2.0,
        },
    ]
}

/// Runs one case on shapes `(r, c)`, `chain` selecting the smooth-chain variant.
fn check(case: &Case, r: usize, c: usize, chain: bool, seed: u64) {
    let mut g = rng(seed);
    let shapes = (case.shapes)(r, c);
    let leaves: Vec<Leaf> = shapes
        .iter()
        .map(|&(rows, cols)| Leaf {
            rows,
            cols,
            data: uniform_vec(&mut g, rows * cols, case.lo, case.hi),
        })
        .collect();
    // The op's output shape, for the weights.
    let out_shape = {
        let mut t = Tape::new();
        let vars: Vec<Var> = leaves
            .iter()
            .map(|l| t.input_slice(l.rows, l.cols, &l.data, true))
            .collect();
        let y = (case.op)(&mut t, &vars);
        t.shape(y)
    };
    let w = uniform_vec(&mut g, out_shape.0 * out_shape.1, -1.5, 1.5);
    let (op, pre) = (case.op, case.pre);
    let f = move |t: &mut Tape<'_, f64>, v: &[Var]| -> Var {
        let ins: Vec<Var> = if chain {
            v.iter().map(|&x| t.unary(x, pre)).collect()
        } else {
            v.to_vec()
        };
        let mut y = op(t, &ins);
        if chain {
            y = t.tanh(y);
        }
        let (rr, cc) = t.shape(y);
        let wv = t.input_slice(rr, cc, &w, false);
        let p = t.mul(y, wv);
        t.sum(p)
    };
    let tag = format!("{} ({r}×{c}, chain {chain})", case.name);
    for i in 0..leaves.len() {
        let got = grad(&leaves, &f, i);
        let want = fd_grad(&leaves, &f, i, H);
        assert_close(
            &format!("{tag}: gradient wrt input {i}"),
            &got,
            &want,
            ATOL,
            RTOL,
        );

        let n = leaves[i].data.len();
        let k = 2;
        let dirs_plain: Vec<Vec<f64>> = (0..k).map(|_| normal_vec(&mut g, n)).collect();
        // Stack the directions into the tape's (k·rows) × cols layout.
        let (lr, lc) = (leaves[i].rows, leaves[i].cols);
        let mut stacked = vec![0.0; k * n];
        for (j, d) in dirs_plain.iter().enumerate() {
            for col in 0..lc {
                for b in 0..lr {
                    stacked[col * k * lr + j * lr + b] = d[col * lr + b];
                }
            }
        }
        let (g_hvp, hv) = hvp(&leaves, &f, i, k, &stacked);
        assert_close(
            &format!("{tag}: hvp-sweep gradient wrt {i}"),
            &g_hvp,
            &got,
            1e-12,
            1e-12,
        );
        for (j, d) in dirs_plain.iter().enumerate() {
            let got_j = unstack(&hv, k, j, lr, lc);
            let want_j = fd_hvp(&leaves, &f, i, d, H);
            assert_close(
                &format!("{tag}: HVP wrt {i}, direction {j}"),
                &got_j,
                &want_j,
                ATOL,
                RTOL,
            );
        }
    }
}

#[test]
fn every_op_gradient_and_hvp_match_finite_differences() {
    let mut g = rng(1);
    let mut shapes = vec![(1, 1), (0, 2), (0, 1), (3, 1), (1, 4)];
    for _ in 0..3 {
        let r = 1 + (oac2::rng::uniform01(&mut g) * 6.0) as usize;
        let c = 1 + (oac2::rng::uniform01(&mut g) * 4.0) as usize;
        shapes.push((r, c));
    }
    for (ci, case) in cases().iter().enumerate() {
        for (si, &(r, c)) in shapes.iter().enumerate() {
            for chain in [false, true] {
                check(
                    case,
                    r,
                    c,
                    chain,
                    1000 + (ci * 100 + si * 2) as u64 + chain as u64,
                );
            }
        }
    }
}

#[test]
fn basis_seed_gives_the_full_hessian_of_a_scalar() {
    // f(x) = sum(w ⊙ tanh(x·A)) for a 1×3 x: compare the Basis seed with FD of the gradient.
    let mut g = rng(7);
    let a = uniform_vec(&mut g, 3 * 4, -1.0, 1.0);
    let w = uniform_vec(&mut g, 4, -1.0, 1.0);
    let x = Leaf {
        rows: 1,
        cols: 3,
        data: uniform_vec(&mut g, 3, -1.0, 1.0),
    };
    let f = |t: &mut Tape<'_, f64>, v: &[Var]| {
        let av = t.input_slice(3, 4, &a, false);
        let wv = t.input_slice(1, 4, &w, false);
        let z = t.matmul(v[0], av);
        let h = t.tanh(z);
        let p = t.mul(h, wv);
        t.sum(p)
    };
    let mut tape = Tape::new();
    let xv = tape.input_slice(1, 3, &x.data, false);
    let y = f(&mut tape, &[xv]);
    tape.backward_hvp(y, xv, oac2::autodiff::Seed::Basis)
        .unwrap();
    let hess = tape.grad_tangent(xv).unwrap().to_vec();
    for j in 0..3 {
        let mut e = vec![0.0; 3];
        e[j] = 1.0;
        let want = fd_hvp(std::slice::from_ref(&x), &f, 0, &e, H);
        let got = unstack(&hess, 3, j, 1, 3);
        assert_close(&format!("Hessian column {j}"), &got, &want, ATOL, RTOL);
    }
    // Symmetric to rounding.
    for i in 0..3 {
        for j in 0..3 {
            let (hij, hji) = (hess[i * 3 + j], hess[j * 3 + i]);
            assert!(
                (hij - hji).abs() <= 1e-14 * (1.0 + hij.abs()),
                "H[{i}][{j}]"
            );
        }
    }
}

#[test]
fn relu_chain_needs_no_forward_tangents_beyond_the_seed() {
    // y = sum(relu(relu(x·W1)·W2)): Hessian is exactly zero and no tangent is computed.
    let mut g = rng(8);
    let w1 = uniform_vec(&mut g, 3 * 5, -1.0, 1.0);
    let w2 = uniform_vec(&mut g, 5 * 2, -1.0, 1.0);
    let x = uniform_vec(&mut g, 4 * 3, -1.0, 1.0);
    let mut t = Tape::new();
    let xv = t.input_slice(4, 3, &x, false);
    let a = t.constant(3, 5, &w1);
    let b = t.constant(5, 2, &w2);
    let z = t.matmul(xv, a);
    let h = t.relu(z);
    let z2 = t.matmul(h, b);
    let y = t.relu(z2);
    t.backward_hvp(y, xv, oac2::autodiff::Seed::Basis).unwrap();
    assert!(t.grad(xv).is_some());
    assert!(t.grad_tangent(xv).is_none(), "structurally zero");
    for v in [z, h, z2, y] {
        assert!(!t.tangent_computed(v), "dead tangent computed");
    }
}

/// Gradient and HVPs of `sum(w ⊙ tanh(op(tanh(x))))` on a tape made from `ws`.
fn run_on(
    ws: oac2::autodiff::Workspace<f64>,
    case: &Case,
    leaves: &[Leaf],
    w: &[f64],
    dirs: &[f64],
) -> (Vec<f64>, Vec<f64>, Vec<f64>, oac2::autodiff::Workspace<f64>) {
    let mut t = Tape::with_workspace(ws);
    let vars: Vec<Var> = leaves
        .iter()
        .map(|l| t.input_slice(l.rows, l.cols, &l.data, true))
        .collect();
    let pre: Vec<Var> = vars.iter().map(|&v| t.tanh(v)).collect();
    let y = (case.op)(&mut t, &pre);
    let y = t.tanh(y);
    let (r, c) = t.shape(y);
    let wv = t.input_slice(r, c, &w[..r * c], false);
    let p = t.mul(y, wv);
    let s = t.sum(p);
    t.backward(s).unwrap();
    let g = t.grad(vars[0]).map_or(vec![], |g| g.to_vec());
    t.backward_hvp(s, vars[0], oac2::autodiff::Seed::Dirs { k: 2, data: dirs })
        .unwrap();
    let g2 = t.grad(vars[0]).map_or(vec![], |g| g.to_vec());
    let h = t.grad_tangent(vars[0]).map_or(vec![], |h| h.to_vec());
    (g, g2, h, t.into_workspace())
}

#[test]
fn reused_workspaces_give_the_same_bits_as_fresh_tapes() {
    // Buffers keep stale content between graphs; every op must overwrite what it reads.
    let mut ws = oac2::autodiff::Workspace::new();
    let mut g = rng(9);
    for pass in 0..2 {
        let mut all = cases();
        if pass == 1 {
            all.reverse();
        }
        for case in &all {
            let (r, c) = (1 + pass * 3, 2 + pass);
            let leaves: Vec<Leaf> = (case.shapes)(r, c)
                .iter()
                .map(|&(rows, cols)| Leaf {
                    rows,
                    cols,
                    data: uniform_vec(&mut g, rows * cols, case.lo, case.hi),
                })
                .collect();
            let w = uniform_vec(&mut g, 64, -1.0, 1.0);
            let dirs = normal_vec(&mut g, 2 * leaves[0].data.len());
            let fresh = run_on(oac2::autodiff::Workspace::new(), case, &leaves, &w, &dirs);
            let (g1, g2, h, back) = run_on(ws, case, &leaves, &w, &dirs);
            ws = back;
            assert_eq!(
                (&g1, &g2, &h),
                (&fresh.0, &fresh.1, &fresh.2),
                "{}",
                case.name
            );
        }
    }
}
