//! Our authored model files (`models/<EnvId>.xml`) compile, through MuJoCo 3.17.0, to the
//! numbers of the Gymnasium v5 models recorded in `tests/fixtures/models/<EnvId>.facts.json`:
//! options, sizes, statistics, the initial state, and every body, joint, dof, geom, actuator,
//! site, pair, exclude, sensor and keyframe field that affects physics or observations, each
//! within 1e-12 (the files are written so that they match bit for bit).
//!
//! Free (rendering-only) facts: the numbers of cameras, lights, materials, textures and custom
//! fields, and the `*_name` labels that only restate an enum value already compared as a number.
#![cfg(feature = "mujoco")]

use mujoco_rs::prelude::*;
use serde_json::{Value, json};
use std::path::PathBuf;

const TOL: f64 = 1e-12;

/// Sizes that only concern rendering or user metadata.
const FREE_SIZES: &[&str] = &[
    "ncam",
    "nlight",
    "nmat",
    "ntex",
    "nnumeric",
    "ntext",
    "ntuple",
    "nuser_geom",
];

/// Provenance fields of a facts file (not numbers of the compiled model).
const PROVENANCE: &[&str] = &[
    "env_id",
    "mujoco_version",
    "gymnasium_version",
    "model_xml",
    "model_xml_sha256",
];

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn load(env_id: &str) -> (Value, MjModel) {
    let facts_path = root().join(format!("tests/fixtures/models/{env_id}.facts.json"));
    let facts: Value = serde_json::from_str(
        &std::fs::read_to_string(&facts_path)
            .unwrap_or_else(|e| panic!("reading {}: {e}", facts_path.display())),
    )
    .unwrap_or_else(|e| panic!("parsing {}: {e}", facts_path.display()));
    let xml_path = root().join(format!("models/{env_id}.xml"));
    let xml = std::fs::read_to_string(&xml_path)
        .unwrap_or_else(|e| panic!("reading {}: {e}", xml_path.display()));
    let model = MjModel::from_xml_string(&xml)
        .unwrap_or_else(|e| panic!("MuJoCo rejects {}: {e}", xml_path.display()));
    (facts, model)
}

fn name(m: &MjModel, obj: MjtObjBase, id: usize) -> Value {
    match m.id_to_name(obj, id) {
        Some(n) if !n.is_empty() => json!(n),
        _ => Value::Null,
    }
}

fn count(n: impl TryInto<usize>) -> usize {
    n.try_into().ok().expect("MuJoCo counts are non-negative")
}

/// The compiled model in the layout of the facts files.
fn extract(m: &MjModel) -> Value {
    let o = m.opt();
    let s = m.stat();
    let opt = json!({
        "ccd_iterations": o.ccd_iterations, "ccd_tolerance": o.ccd_tolerance, "cone": o.cone,
        "density": o.density, "disableactuator": o.disableactuator,
        "disableflags": o.disableflags, "enableflags": o.enableflags, "gravity": o.gravity,
        "impratio": o.impratio, "integrator": o.integrator, "iterations": o.iterations,
        "jacobian": o.jacobian, "ls_iterations": o.ls_iterations,
        "ls_tolerance": o.ls_tolerance, "magnetic": o.magnetic,
        "noslip_iterations": o.noslip_iterations, "noslip_tolerance": o.noslip_tolerance,
        "o_friction": o.o_friction, "o_margin": o.o_margin, "o_solimp": o.o_solimp,
        "o_solref": o.o_solref, "sdf_initpoints": o.sdf_initpoints,
        "sdf_iterations": o.sdf_iterations, "sleep_tolerance": o.sleep_tolerance,
        "solver": o.solver, "timestep": o.timestep, "tolerance": o.tolerance,
        "viscosity": o.viscosity, "wind": o.wind,
    });
    let sizes = json!({
        "nq": m.nq(), "nv": m.nv(), "nu": m.nu(), "na": m.na(), "nbody": m.nbody(),
        "njnt": m.njnt(), "ngeom": m.ngeom(), "nsite": m.nsite(), "nsensor": m.nsensor(),
        "nsensordata": m.nsensordata(), "ntendon": m.ntendon(), "nwrap": m.nwrap(),
        "neq": m.neq(), "npair": m.npair(), "nexclude": m.nexclude(), "nmocap": m.nmocap(),
        "nkey": m.nkey(), "nmesh": m.nmesh(), "nhfield": m.nhfield(), "nflex": m.nflex(),
        "nskin": m.nskin(), "nplugin": m.nplugin(), "nuserdata": m.nuserdata(),
        "ntree": m.ntree(), "ngravcomp": m.ngravcomp(), "nM": m.ffi().nM, "nD": m.ffi().nD,
        "nB": m.ffi().nB, "nconmax": m.nconmax(), "njmax": m.njmax(),
        "nuser_body": m.nuser_body(), "nuser_jnt": m.nuser_jnt(),
        "nuser_site": m.nuser_site(), "nuser_actuator": m.nuser_actuator(),
        "nuser_sensor": m.nuser_sensor(),
    });
    let stat = json!({
        "meaninertia": s.meaninertia, "meanmass": s.meanmass, "meansize": s.meansize,
        "extent": s.extent, "center": s.center,
    });

    let bodies: Vec<Value> = (0..count(m.nbody()))
        .map(|i| {
            json!({
                "id": i, "name": name(m, MjtObjBase::mjOBJ_BODY, i),
                "parentid": m.body_parentid()[i], "rootid": m.body_rootid()[i],
                "weldid": m.body_weldid()[i], "jntadr": m.body_jntadr()[i],
                "jntnum": m.body_jntnum()[i], "dofadr": m.body_dofadr()[i],
                "dofnum": m.body_dofnum()[i], "geomadr": m.body_geomadr()[i],
                "geomnum": m.body_geomnum()[i], "pos": m.body_pos()[i],
                "quat": m.body_quat()[i], "ipos": m.body_ipos()[i],
                "iquat": m.body_iquat()[i], "mass": m.body_mass()[i],
                "inertia": m.body_inertia()[i], "subtreemass": m.body_subtreemass()[i],
                "gravcomp": m.body_gravcomp()[i], "mocapid": m.body_mocapid()[i],
                "invweight0": m.body_invweight0()[i],
            })
        })
        .collect();

    let joints: Vec<Value> = (0..count(m.njnt()))
        .map(|i| {
            let jtype = m.jnt_type()[i] as i32;
            let adr = count(m.jnt_qposadr()[i]);
            let nqpos = match jtype {
                0 => 7,
                1 => 4,
                _ => 1,
            };
            let spring = &m.qpos_spring()[adr..adr + nqpos];
            json!({
                "id": i, "name": name(m, MjtObjBase::mjOBJ_JOINT, i), "type": jtype,
                "bodyid": m.jnt_bodyid()[i], "qposadr": adr, "dofadr": m.jnt_dofadr()[i],
                "pos": m.jnt_pos()[i], "axis": m.jnt_axis()[i], "range": m.jnt_range()[i],
                "limited": i32::from(m.jnt_limited()[i]), "actfrclimited": i32::from(m.jnt_actfrclimited()[i]),
                "actfrcrange": m.jnt_actfrcrange()[i], "actgravcomp": i32::from(m.jnt_actgravcomp()[i]),
                "stiffness": m.jnt_stiffness()[i],
                "springref": if nqpos == 1 { json!(spring[0]) } else { json!(spring) },
                "margin": m.jnt_margin()[i], "solref": m.jnt_solref()[i],
                "solimp": m.jnt_solimp()[i], "group": m.jnt_group()[i],
            })
        })
        .collect();

    let dofs: Vec<Value> = (0..count(m.nv()))
        .map(|i| {
            json!({
                "id": i, "jntid": m.dof_jntid()[i], "bodyid": m.dof_bodyid()[i],
                "parentid": m.dof_parentid()[i], "damping": m.dof_damping()[i],
                "armature": m.dof_armature()[i], "frictionloss": m.dof_frictionloss()[i],
                "solref": m.dof_solref()[i], "solimp": m.dof_solimp()[i],
                "invweight0": m.dof_invweight0()[i], "M0": m.dof_m0()[i],
            })
        })
        .collect();

    let geoms: Vec<Value> = (0..count(m.ngeom()))
        .map(|i| {
            json!({
                "id": i, "name": name(m, MjtObjBase::mjOBJ_GEOM, i),
                "type": m.geom_type()[i] as i32, "bodyid": m.geom_bodyid()[i],
                "size": m.geom_size()[i], "pos": m.geom_pos()[i], "quat": m.geom_quat()[i],
                "friction": m.geom_friction()[i], "condim": m.geom_condim()[i],
                "contype": m.geom_contype()[i], "conaffinity": m.geom_conaffinity()[i],
                "solref": m.geom_solref()[i], "solimp": m.geom_solimp()[i],
                "margin": m.geom_margin()[i], "gap": m.geom_gap()[i],
                "priority": m.geom_priority()[i], "solmix": m.geom_solmix()[i],
                "group": m.geom_group()[i], "rbound": m.geom_rbound()[i],
                "fluid": m.geom_fluid()[i].to_vec(),
            })
        })
        .collect();

    let actuators: Vec<Value> = (0..count(m.nu()))
        .map(|i| {
            let trntype = m.actuator_trntype()[i] as i32;
            let trnid = m.actuator_trnid()[i];
            let target = match trntype {
                0 | 1 => Some(MjtObjBase::mjOBJ_JOINT),
                2 => Some(MjtObjBase::mjOBJ_TENDON),
                3 => Some(MjtObjBase::mjOBJ_SITE),
                4 => Some(MjtObjBase::mjOBJ_BODY),
                _ => None,
            };
            let target_name = match (target, usize::try_from(trnid[0])) {
                (Some(obj), Ok(id)) => name(m, obj, id),
                _ => Value::Null,
            };
            json!({
                "id": i, "name": name(m, MjtObjBase::mjOBJ_ACTUATOR, i), "trntype": trntype,
                "trnid": trnid, "trn_target_name": target_name, "gear": m.actuator_gear()[i],
                "ctrlrange": m.actuator_ctrlrange()[i],
                "ctrllimited": i32::from(m.actuator_ctrllimited()[i]),
                "forcerange": m.actuator_forcerange()[i],
                "forcelimited": i32::from(m.actuator_forcelimited()[i]),
                "actrange": m.actuator_actrange()[i],
                "actlimited": i32::from(m.actuator_actlimited()[i]),
                "dyntype": m.actuator_dyntype()[i] as i32,
                "gaintype": m.actuator_gaintype()[i] as i32,
                "biastype": m.actuator_biastype()[i] as i32,
                "dynprm": m.actuator_dynprm()[i].to_vec(),
                "gainprm": m.actuator_gainprm()[i].to_vec(),
                "biasprm": m.actuator_biasprm()[i].to_vec(),
                "actearly": i32::from(m.actuator_actearly()[i]),
                "cranklength": m.actuator_cranklength()[i], "group": m.actuator_group()[i],
                "length0": m.actuator_length0()[i],
                "lengthrange": m.actuator_lengthrange()[i], "acc0": m.actuator_acc0()[i],
            })
        })
        .collect();

    // None of our five tasks has sites, pairs, excludes, sensors or keyframes: listing only their
    // ids makes any facts entry with fields fail as "not compared" below.
    let ids = |n: usize| -> Vec<Value> { (0..n).map(|i| json!({ "id": i })).collect() };
    json!({
        "opt": opt, "sizes": sizes, "stat": stat, "qpos0": m.qpos0(),
        "qpos_spring": m.qpos_spring(), "bodies": bodies, "joints": joints, "dofs": dofs,
        "geoms": geoms, "actuators": actuators, "sites": ids(count(m.nsite())),
        "pairs": ids(count(m.npair())), "excludes": ids(count(m.nexclude())),
        "sensors": ids(count(m.nsensor())), "keyframes": ids(count(m.nkey())),
    })
}

/// Whether a facts field only restates an enum already compared as a number.
fn is_label(key: &str) -> bool {
    (key.ends_with("_name") || key.ends_with("_names")) && key != "trn_target_name"
}

/// The outcome of comparing facts with our compiled values.
#[derive(Default)]
struct Report {
    /// Largest absolute error over all numbers compared.
    worst: f64,
    /// How many numbers were compared.
    numbers: usize,
    /// One line per mismatch: element, field, both values.
    bad: Vec<String>,
}

/// Compares `want` (facts) with `got` (ours) leaf by leaf into `r`.
fn compare(want: &Value, got: Option<&Value>, path: &str, r: &mut Report) {
    let Some(got) = got else {
        r.bad.push(format!(
            "{path}: facts {want}, not compared (no such compiled field)"
        ));
        return;
    };
    match (want, got) {
        (Value::Object(w), Value::Object(g)) => {
            for (k, v) in w {
                if !is_label(k) {
                    compare(v, g.get(k), &format!("{path}.{k}"), r);
                }
            }
        }
        (Value::Array(w), Value::Array(g)) => {
            if w.len() != g.len() {
                r.bad.push(format!(
                    "{path}: facts length {}, ours {}",
                    w.len(),
                    g.len()
                ));
                return;
            }
            for (i, (a, b)) in w.iter().zip(g).enumerate() {
                let label = match a.get("name").and_then(Value::as_str) {
                    Some(n) => format!("{path}[{i}:{n}]"),
                    None => format!("{path}[{i}]"),
                };
                compare(a, Some(b), &label, r);
            }
        }
        (Value::Number(w), Value::Number(g)) => {
            let (w, g) = (
                w.as_f64().unwrap_or(f64::NAN),
                g.as_f64().unwrap_or(f64::NAN),
            );
            let err = if w == g { 0.0 } else { (w - g).abs() };
            r.numbers += 1;
            if err.is_nan() || err > TOL {
                r.bad
                    .push(format!("{path}: facts {w:?}, ours {g:?} (error {err:e})"));
            }
            if !err.is_nan() {
                r.worst = r.worst.max(err);
            }
        }
        (w, g) => {
            if w != g {
                r.bad.push(format!("{path}: facts {w}, ours {g}"));
            }
        }
    }
}

/// Checks one model file against its facts; panics naming every mismatching element and field.
fn check_model(env_id: &str) {
    let (facts, model) = load(env_id);
    let got = extract(&model);
    let Value::Object(top) = &facts else {
        panic!("{env_id}: facts file is not a JSON object");
    };
    let mut r = Report::default();
    for (key, want) in top {
        match key.as_str() {
            k if PROVENANCE.contains(&k) => {}
            "frame_skip" => {}
            "dt" => {
                let frame_skip = facts["frame_skip"].as_f64().expect("frame_skip");
                let ours = json!(model.opt().timestep * frame_skip);
                compare(want, Some(&ours), "dt", &mut r);
            }
            "env_initial_state" => {
                // Gymnasium's init_qpos/init_qvel are the model's qpos0 and zero velocities.
                let init = json!({
                    "init_qpos": model.qpos0(),
                    "init_qvel": vec![0.0; count(model.nv())],
                });
                for k in ["init_qpos", "init_qvel"] {
                    let path = format!("env_initial_state.{k}");
                    compare(&want[k], init.get(k), &path, &mut r);
                }
            }
            "sizes" => {
                let mut sizes = want.clone();
                if let Value::Object(map) = &mut sizes {
                    map.retain(|k, _| !FREE_SIZES.contains(&k.as_str()));
                }
                compare(&sizes, got.get("sizes"), "sizes", &mut r);
            }
            k => compare(want, got.get(k), k, &mut r),
        }
    }
    assert!(
        r.bad.is_empty(),
        "{env_id}: {} compiled values differ from the facts (worst {:e}):\n  {}",
        r.bad.len(),
        r.worst,
        r.bad.join("\n  ")
    );
    assert!(
        r.numbers >= 400,
        "{env_id}: only {} numbers compared",
        r.numbers
    );
    eprintln!(
        "{env_id}: {} numbers compared, worst error {:e}",
        r.numbers, r.worst
    );
}

#[test]
fn hopper_model_matches_facts() {
    check_model("Hopper-v5");
}

#[test]
fn half_cheetah_model_matches_facts() {
    check_model("HalfCheetah-v5");
}

#[test]
fn ant_model_matches_facts() {
    check_model("Ant-v5");
}

#[test]
fn walker2d_model_matches_facts() {
    check_model("Walker2d-v5");
}

#[test]
fn inverted_pendulum_model_matches_facts() {
    check_model("InvertedPendulum-v5");
}

/// The comparison itself can fail: a perturbed copy of the facts is reported with the element,
/// the field and both values.
#[test]
fn perturbed_facts_are_reported() {
    let (mut facts, model) = load("Hopper-v5");
    facts["bodies"][2]["mass"] = json!(facts["bodies"][2]["mass"].as_f64().unwrap() + 1e-9);
    facts["joints"][3]["limited"] = json!(0);
    let got = extract(&model);
    let mut r = Report::default();
    compare(&facts["bodies"], got.get("bodies"), "bodies", &mut r);
    compare(&facts["joints"], got.get("joints"), "joints", &mut r);
    assert_eq!(r.bad.len(), 2, "{:?}", r.bad);
    assert!(
        r.bad[0].starts_with("bodies[2:thigh].mass: facts "),
        "{}",
        r.bad[0]
    );
    assert!(r.bad[0].contains("ours 4.057890510886818"), "{}", r.bad[0]);
    assert_eq!(
        r.bad[1],
        "joints[3:thigh_joint].limited: facts 0.0, ours 1.0 (error 1e0)"
    );
}
