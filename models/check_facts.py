#!/usr/bin/env python3
"""Dev tool: compile our MJCF files with the `mujoco` Python package and compare them with facts.

Usage: python3 models/check_facts.py FACTS_DIR [MODELS_DIR]   (needs `pip install mujoco==3.17.0`)

Every number in the facts that affects physics or observations is compared (opt, sizes, stat,
qpos0, qpos_spring, bodies, joints, dofs, geoms, actuators, sites, pairs, excludes, sensors,
keyframes). Rendering-only sizes (cameras, lights, materials, textures, custom data) are free.
Prints the worst absolute error per model and every mismatch above the tolerance; exits 1 on any.
"""

import json
import math
import sys
from pathlib import Path

import mujoco

TOL = 1e-12
FREE_SIZES = {"ncam", "nlight", "nmat", "ntex", "nnumeric", "ntext", "ntuple", "nuser_geom"}
# Fields of the facts that are labels or provenance, not numbers of the compiled model.
SKIP_TOP = {"env_id", "mujoco_version", "gymnasium_version", "model_xml", "model_xml_sha256",
            "frame_skip", "dt", "env_initial_state"}


def name(m, objtype, i):
    n = mujoco.mj_id2name(m, objtype, i)
    return n if n else None


def vec(a):
    return [float(x) for x in a]


def extract(m):
    """The compiled model in the layout of the facts files."""
    o = m.opt
    f = {}
    f["opt"] = {
        "ccd_iterations": o.ccd_iterations, "ccd_tolerance": o.ccd_tolerance, "cone": o.cone,
        "density": o.density, "disableactuator": o.disableactuator,
        "disableflags": o.disableflags, "enableflags": o.enableflags,
        "gravity": vec(o.gravity), "impratio": o.impratio, "integrator": o.integrator,
        "iterations": o.iterations, "jacobian": o.jacobian, "ls_iterations": o.ls_iterations,
        "ls_tolerance": o.ls_tolerance, "magnetic": vec(o.magnetic),
        "noslip_iterations": o.noslip_iterations, "noslip_tolerance": o.noslip_tolerance,
        "o_friction": vec(o.o_friction), "o_margin": o.o_margin, "o_solimp": vec(o.o_solimp),
        "o_solref": vec(o.o_solref), "sdf_initpoints": o.sdf_initpoints,
        "sdf_iterations": o.sdf_iterations, "sleep_tolerance": o.sleep_tolerance,
        "solver": o.solver, "timestep": o.timestep, "tolerance": o.tolerance,
        "viscosity": o.viscosity, "wind": vec(o.wind),
        "integrator_name": "mjINT_" + mujoco.mjtIntegrator(o.integrator).name[6:],
        "cone_name": "mjCONE_" + mujoco.mjtCone(o.cone).name[7:],
        "jacobian_name": "mjJAC_" + mujoco.mjtJacobian(o.jacobian).name[6:],
        "solver_name": "mjSOL_" + mujoco.mjtSolver(o.solver).name[6:],
    }
    f["opt"]["disableflags_names"] = [e.name for e in mujoco.mjtDisableBit.__members__.values()
                                      if o.disableflags & int(e)]
    f["opt"]["enableflags_names"] = [e.name for e in mujoco.mjtEnableBit.__members__.values()
                                     if o.enableflags & int(e)]
    f["sizes"] = {k: getattr(m, k) for k in [
        "nq", "nv", "nu", "na", "nbody", "njnt", "ngeom", "nsite", "nsensor", "nsensordata",
        "ntendon", "nwrap", "neq", "npair", "nexclude", "nmocap", "nkey", "nmesh", "nhfield",
        "nflex", "nskin", "ncam", "nlight", "nmat", "ntex", "nnumeric", "ntext", "ntuple",
        "nplugin", "nuserdata", "ntree", "ngravcomp", "nM", "nD", "nB", "nuser_body",
        "nuser_jnt", "nuser_geom", "nuser_site", "nuser_actuator", "nuser_sensor"]}
    f["sizes"]["nconmax"] = getattr(m, "nconmax", -1)
    f["sizes"]["njmax"] = getattr(m, "njmax", -1)
    s = m.stat
    f["stat"] = {"meaninertia": s.meaninertia, "meanmass": s.meanmass,
                 "meansize": s.meansize, "extent": s.extent, "center": vec(s.center)}
    f["qpos0"] = vec(m.qpos0)
    f["qpos_spring"] = vec(m.qpos_spring)
    J = mujoco.mjtObj
    f["bodies"] = [{
        "id": i, "name": name(m, J.mjOBJ_BODY, i) if i else "world",
        "parentid": int(m.body_parentid[i]), "rootid": int(m.body_rootid[i]),
        "weldid": int(m.body_weldid[i]), "jntadr": int(m.body_jntadr[i]),
        "jntnum": int(m.body_jntnum[i]), "dofadr": int(m.body_dofadr[i]),
        "dofnum": int(m.body_dofnum[i]), "geomadr": int(m.body_geomadr[i]),
        "geomnum": int(m.body_geomnum[i]), "pos": vec(m.body_pos[i]),
        "quat": vec(m.body_quat[i]), "ipos": vec(m.body_ipos[i]),
        "iquat": vec(m.body_iquat[i]), "mass": float(m.body_mass[i]),
        "inertia": vec(m.body_inertia[i]), "subtreemass": float(m.body_subtreemass[i]),
        "gravcomp": float(m.body_gravcomp[i]), "mocapid": int(m.body_mocapid[i]),
        "invweight0": vec(m.body_invweight0[i]),
    } for i in range(m.nbody)]
    jt = {0: 7, 1: 4, 2: 1, 3: 1}
    f["joints"] = []
    for i in range(m.njnt):
        t = int(m.jnt_type[i])
        adr = int(m.jnt_qposadr[i])
        spring = vec(m.qpos_spring[adr:adr + jt[t]])
        f["joints"].append({
            "id": i, "name": name(m, J.mjOBJ_JOINT, i), "type": t,
            "type_name": "mjJNT_" + mujoco.mjtJoint(t).name[6:],
            "bodyid": int(m.jnt_bodyid[i]), "qposadr": adr, "dofadr": int(m.jnt_dofadr[i]),
            "pos": vec(m.jnt_pos[i]), "axis": vec(m.jnt_axis[i]), "range": vec(m.jnt_range[i]),
            "limited": int(m.jnt_limited[i]), "actfrclimited": int(m.jnt_actfrclimited[i]),
            "actfrcrange": vec(m.jnt_actfrcrange[i]), "actgravcomp": int(m.jnt_actgravcomp[i]),
            "stiffness": float(m.jnt_stiffness[i]),
            "springref": spring[0] if len(spring) == 1 else spring,
            "margin": float(m.jnt_margin[i]), "solref": vec(m.jnt_solref[i]),
            "solimp": vec(m.jnt_solimp[i]), "group": int(m.jnt_group[i]),
        })
    f["dofs"] = [{
        "id": i, "jntid": int(m.dof_jntid[i]), "bodyid": int(m.dof_bodyid[i]),
        "parentid": int(m.dof_parentid[i]), "damping": float(m.dof_damping[i]),
        "armature": float(m.dof_armature[i]), "frictionloss": float(m.dof_frictionloss[i]),
        "solref": vec(m.dof_solref[i]), "solimp": vec(m.dof_solimp[i]),
        "invweight0": float(m.dof_invweight0[i]), "M0": float(m.dof_M0[i]),
    } for i in range(m.nv)]
    f["geoms"] = [{
        "id": i, "name": name(m, J.mjOBJ_GEOM, i), "type": int(m.geom_type[i]),
        "type_name": "mjGEOM_" + mujoco.mjtGeom(int(m.geom_type[i])).name[7:],
        "bodyid": int(m.geom_bodyid[i]), "size": vec(m.geom_size[i]),
        "pos": vec(m.geom_pos[i]), "quat": vec(m.geom_quat[i]),
        "friction": vec(m.geom_friction[i]), "condim": int(m.geom_condim[i]),
        "contype": int(m.geom_contype[i]), "conaffinity": int(m.geom_conaffinity[i]),
        "solref": vec(m.geom_solref[i]), "solimp": vec(m.geom_solimp[i]),
        "margin": float(m.geom_margin[i]), "gap": float(m.geom_gap[i]),
        "priority": int(m.geom_priority[i]), "solmix": float(m.geom_solmix[i]),
        "group": int(m.geom_group[i]), "rbound": float(m.geom_rbound[i]),
        "fluid": vec(m.geom_fluid[i]),
    } for i in range(m.ngeom)]
    f["actuators"] = []
    for i in range(m.nu):
        tt = int(m.actuator_trntype[i])
        trn = [int(x) for x in m.actuator_trnid[i]]
        target = {0: J.mjOBJ_JOINT, 1: J.mjOBJ_JOINT, 2: J.mjOBJ_TENDON, 3: J.mjOBJ_SITE,
                  4: J.mjOBJ_BODY}.get(tt)
        f["actuators"].append({
            "id": i, "name": name(m, J.mjOBJ_ACTUATOR, i), "trntype": tt,
            "trntype_name": "mjTRN_" + mujoco.mjtTrn(tt).name[6:], "trnid": trn,
            "trn_target_name": name(m, target, trn[0]) if target is not None else None,
            "gear": vec(m.actuator_gear[i]), "ctrlrange": vec(m.actuator_ctrlrange[i]),
            "ctrllimited": int(m.actuator_ctrllimited[i]),
            "forcerange": vec(m.actuator_forcerange[i]),
            "forcelimited": int(m.actuator_forcelimited[i]),
            "actrange": vec(m.actuator_actrange[i]),
            "actlimited": int(m.actuator_actlimited[i]),
            "dyntype": int(m.actuator_dyntype[i]),
            "dyntype_name": "mjDYN_" + mujoco.mjtDyn(int(m.actuator_dyntype[i])).name[6:],
            "gaintype": int(m.actuator_gaintype[i]),
            "gaintype_name": "mjGAIN_" + mujoco.mjtGain(int(m.actuator_gaintype[i])).name[7:],
            "biastype": int(m.actuator_biastype[i]),
            "biastype_name": "mjBIAS_" + mujoco.mjtBias(int(m.actuator_biastype[i])).name[7:],
            "dynprm": vec(m.actuator_dynprm[i]), "gainprm": vec(m.actuator_gainprm[i]),
            "biasprm": vec(m.actuator_biasprm[i]), "actearly": int(m.actuator_actearly[i]),
            "cranklength": float(m.actuator_cranklength[i]),
            "group": int(m.actuator_group[i]), "length0": float(m.actuator_length0[i]),
            "lengthrange": vec(m.actuator_lengthrange[i]), "acc0": float(m.actuator_acc0[i]),
        })
    # Our models have none of these; a facts file with entries fails the count check below.
    f["sites"] = [{"id": i} for i in range(m.nsite)]
    f["pairs"] = [{"id": i} for i in range(m.npair)]
    f["excludes"] = [{"id": i} for i in range(m.nexclude)]
    f["sensors"] = [{"id": i} for i in range(m.nsensor)]
    f["keyframes"] = [{"id": i} for i in range(m.nkey)]
    return f


def compare(want, got, path, out):
    """Append (abs error, path, want, got) for every leaf; non-numeric mismatch = inf."""
    if isinstance(want, dict):
        if not isinstance(got, dict):
            out.append((math.inf, path, want, got))
            return
        for k, v in want.items():
            if k not in got:
                out.append((math.inf, f"{path}.{k} (not extracted)", v, None))
            else:
                compare(v, got[k], f"{path}.{k}", out)
    elif isinstance(want, list):
        if not isinstance(got, list) or len(want) != len(got):
            out.append((math.inf, f"{path} (length)", len(want),
                        len(got) if isinstance(got, list) else got))
            return
        for i, (a, b) in enumerate(zip(want, got)):
            label = f"{path}[{i}]"
            if isinstance(a, dict) and a.get("name"):
                label = f"{path}[{i}:{a['name']}]"
            compare(a, b, label, out)
    elif isinstance(want, bool) or want is None or isinstance(want, str):
        out.append((0.0 if want == got else math.inf, path, want, got))
    else:
        w = float(want)
        g = float(got)
        if w == g or (math.isnan(w) and math.isnan(g)):
            err = 0.0
        else:
            err = abs(w - g)
        out.append((err, path, want, got))


def check(facts, model):
    got = extract(model)
    out = []
    for k, v in facts.items():
        if k in SKIP_TOP:
            continue
        if k == "sizes":
            v = {kk: vv for kk, vv in v.items() if kk not in FREE_SIZES}
        compare(v, got.get(k), k, out)
    return out


def main():
    if len(sys.argv) < 2:
        raise SystemExit(__doc__)
    src = Path(sys.argv[1])
    models = Path(sys.argv[2]) if len(sys.argv) > 2 else Path(__file__).resolve().parent
    bad = 0
    for p in sorted(src.glob("*.facts.json")):
        facts = json.loads(p.read_text())
        env = facts["env_id"]
        model = mujoco.MjModel.from_xml_path(str(models / f"{env}.xml"))
        out = check(facts, model)
        worst = max(out, key=lambda r: r[0])
        nonzero = sum(1 for r in out if r[0] > 0)
        print(f"{env}: {len(out)} values, {nonzero} not bit-exact, worst {worst[0]:.3g} at "
              f"{worst[1]} (facts {worst[2]!r}, ours {worst[3]!r})")
        for err, path, w, g in out:
            if err > TOL:
                bad += 1
                print(f"   MISMATCH {path}: facts {w!r}, ours {g!r} (err {err:.3g})")
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
