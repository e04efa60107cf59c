#!/usr/bin/env python3
"""Dev tool: write our MJCF model files from the compiled-model facts.

Usage: python3 models/author_mjcf.py FACTS_DIR [OUT_DIR]

For every `<EnvId>.facts.json` in FACTS_DIR this writes `OUT_DIR/<EnvId>.xml` (OUT_DIR defaults
to the folder of this script). The facts describe a *compiled* MuJoCo model, so the files state
every compiled value directly instead of letting the compiler derive it:

- bodies carry an explicit `<inertial>` (pos, quat, mass, diaginertia) and the compiler is told
  `inertiafromgeom="false"`, so geoms never contribute mass;
- geoms carry explicit type/size/pos/quat (no `fromto`), angles are in radians;
- hinge/slide joints carry `ref` = qpos0 and `springref` = qpos_spring; a free joint's qpos0 is
  the pose of its body;
- numbers are written with Python's shortest round-trip repr, so MuJoCo parses the exact doubles.

Values shared by most joints/geoms go into the top-level `<default>`; each element lists only
what differs. Textures, materials, the light and the camera are rendering only (free) and are
our own choice. This script needs no MuJoCo; `check_facts.py` verifies its output.
"""

import json
import math
import sys
from collections import Counter
from pathlib import Path

# MuJoCo 3.17 built-in defaults for the attributes we write (anything equal is omitted).
JOINT_BUILTIN = {
    "type": "hinge",
    "pos": (0.0, 0.0, 0.0),
    "axis": (0.0, 0.0, 1.0),
    "limited": None,
    "range": (0.0, 0.0),
    "stiffness": 0.0,
    "margin": 0.0,
    "solreflimit": (0.02, 1.0),
    "solimplimit": (0.9, 0.95, 0.001, 0.5, 2.0),
    "damping": 0.0,
    "armature": 0.0,
    "frictionloss": 0.0,
    "solreffriction": (0.02, 1.0),
    "solimpfriction": (0.9, 0.95, 0.001, 0.5, 2.0),
    "actuatorfrclimited": None,
    "actuatorfrcrange": (0.0, 0.0),
    "actuatorgravcomp": "false",
    "group": 0,
    "ref": 0.0,
    "springref": 0.0,
}
GEOM_BUILTIN = {
    "type": "sphere",
    "size": (0.0, 0.0, 0.0),
    "pos": (0.0, 0.0, 0.0),
    "quat": (1.0, 0.0, 0.0, 0.0),
    "friction": (1.0, 0.005, 0.0001),
    "condim": 3,
    "contype": 1,
    "conaffinity": 1,
    "solref": (0.02, 1.0),
    "solimp": (0.9, 0.95, 0.001, 0.5, 2.0),
    "margin": 0.0,
    "gap": 0.0,
    "priority": 0,
    "solmix": 1.0,
    "group": 0,
}
# Attributes that may go into the shared <default> (per-element ones such as pos never do).
JOINT_DEFAULTABLE = [
    "stiffness", "margin", "solreflimit", "solimplimit", "damping", "armature",
    "frictionloss", "solreffriction", "solimpfriction", "group",
]
GEOM_DEFAULTABLE = [
    "friction", "condim", "contype", "conaffinity", "solref", "solimp", "margin", "gap",
    "priority", "solmix", "group",
]
JNT_TYPE = {0: "free", 1: "ball", 2: "slide", 3: "hinge"}
GEOM_TYPE = {0: "plane", 2: "sphere", 3: "capsule", 4: "ellipsoid", 5: "cylinder", 6: "box"}
GEOM_NSIZE = {"plane": 3, "sphere": 1, "capsule": 2, "ellipsoid": 3, "cylinder": 2, "box": 3}
INTEGRATOR = {0: "Euler", 1: "RK4", 2: "implicit", 3: "implicitfast"}
CONE = {0: "pyramidal", 1: "elliptic"}
JACOBIAN = {0: "dense", 1: "sparse", 2: "auto"}
SOLVER = {0: "PGS", 1: "CG", 2: "Newton"}
# mjOption defaults of MuJoCo 3.17 (an empty model); only differing options are written.
OPTION_BUILTIN = {
    "timestep": 0.002, "impratio": 1.0, "tolerance": 1e-8, "ls_tolerance": 0.01,
    "noslip_tolerance": 1e-6, "ccd_tolerance": 1e-6, "sleep_tolerance": 1e-3,
    "gravity": (0.0, 0.0, -9.81), "wind": (0.0, 0.0, 0.0), "magnetic": (0.0, -0.5, 0.0),
    "density": 0.0, "viscosity": 0.0, "o_margin": 0.0, "o_solref": (0.02, 1.0),
    "o_solimp": (0.9, 0.95, 0.001, 0.5, 2.0), "o_friction": (1.0, 1.0, 0.005, 0.0001, 0.0001),
    "integrator": 0, "cone": 0, "jacobian": 2, "solver": 2, "iterations": 100,
    "ls_iterations": 50, "noslip_iterations": 0, "ccd_iterations": 35, "sdf_iterations": 10,
    "sdf_initpoints": 40, "disableflags": 0, "enableflags": 0, "disableactuator": 0,
}


def num(x):
    """Shortest decimal that parses back to the same double."""
    x = float(x)
    if x == 0.0:
        return "-0" if math.copysign(1.0, x) < 0 else "0"  # keep the sign of zero
    if x == int(x) and abs(x) < 1e15:
        return str(int(x))
    return repr(x)


def fmt(v):
    if isinstance(v, str):
        return v
    if isinstance(v, (tuple, list)):
        return " ".join(num(x) for x in v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    return num(v)


def same(a, b):
    if isinstance(a, (tuple, list)) and isinstance(b, (tuple, list)):
        return len(a) == len(b) and all(float(x) == float(y) for x, y in zip(a, b))
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return float(a) == float(b)
    return a == b


def attrs(d):
    return "".join(f' {k}="{fmt(v)}"' for k, v in d.items())


def joint_attrs(f, j):
    """All MJCF attributes of joint j (and its dofs) as compiled values."""
    dof = f["dofs"][j["dofadr"]]
    jtype = JNT_TYPE[j["type"]]
    a = {
        "type": jtype,
        "pos": tuple(j["pos"]),
        "axis": tuple(j["axis"]),
        "limited": "true" if j["limited"] else "false",
        "range": tuple(j["range"]),
        "stiffness": j["stiffness"],
        "margin": j["margin"],
        "solreflimit": tuple(j["solref"]),
        "solimplimit": tuple(j["solimp"]),
        "damping": dof["damping"],
        "armature": dof["armature"],
        "frictionloss": dof["frictionloss"],
        "solreffriction": tuple(dof["solref"]),
        "solimpfriction": tuple(dof["solimp"]),
        "actuatorfrclimited": "true" if j["actfrclimited"] else "false",
        "actuatorfrcrange": tuple(j["actfrcrange"]),
        "actuatorgravcomp": "true" if j["actgravcomp"] else "false",
        "group": j["group"],
    }
    ndof = {"free": 6, "ball": 3}.get(jtype, 1)
    for k in range(ndof):
        d = f["dofs"][j["dofadr"] + k]
        for key, name in [("damping", "damping"), ("armature", "armature"),
                          ("frictionloss", "frictionloss")]:
            if d[key] != dof[key]:
                raise SystemExit(f"joint {j['name']}: dof {k} {name} differs within one joint")
    if jtype in ("slide", "hinge"):
        a["ref"] = f["qpos0"][j["qposadr"]]
        a["springref"] = f["qpos_spring"][j["qposadr"]]
    if bool(j["limited"]) == (a["range"] != (0.0, 0.0)):
        a["limited"] = None  # autolimits infers the flag from the range
    if not j["actfrclimited"] and a["actuatorfrcrange"] == (0.0, 0.0):
        a["actuatorfrclimited"] = None
    return a


def geom_attrs(g):
    gtype = GEOM_TYPE[g["type"]]
    if any(g["fluid"]):
        raise SystemExit(f"geom {g['name']}: fluid interaction is not supported by this writer")
    return {
        "type": gtype,
        "size": tuple(g["size"][: GEOM_NSIZE[gtype]]),
        "pos": tuple(g["pos"]),
        "quat": tuple(g["quat"]),
        "friction": tuple(g["friction"]),
        "condim": g["condim"],
        "contype": g["contype"],
        "conaffinity": g["conaffinity"],
        "solref": tuple(g["solref"]),
        "solimp": tuple(g["solimp"]),
        "margin": g["margin"],
        "gap": g["gap"],
        "priority": g["priority"],
        "solmix": g["solmix"],
        "group": g["group"],
    }


def modal_defaults(items, keys, builtin):
    """The most common value of each defaultable attribute, if it differs from MuJoCo's."""
    out = {}
    for k in keys:
        values = [it[k] for it in items if it.get(k) is not None]
        if not values:
            continue
        counts = Counter(fmt(v) for v in values)
        best, _ = counts.most_common(1)[0]
        value = next(v for v in values if fmt(v) == best)
        if not same(value, builtin[k]):
            out[k] = value
    return out


def diff(a, default, builtin, order):
    out = {}
    for k in order:
        if k not in a or a[k] is None:
            continue
        ref = default.get(k, builtin.get(k))
        if not same(a[k], ref):
            out[k] = a[k]
    return out


def author(f):
    env = f["env_id"]
    s = f["sizes"]
    for key in ["nsite", "npair", "nexclude", "nsensor", "ntendon", "neq", "nkey", "nmocap"]:
        if s[key]:
            raise SystemExit(f"{env}: {key}={s[key]} is not supported by this writer")
    bodies, joints, geoms = f["bodies"], f["joints"], f["geoms"]
    jattrs = [joint_attrs(f, j) for j in joints]
    gattrs = [geom_attrs(g) for g in geoms]
    jdef = modal_defaults(jattrs, JOINT_DEFAULTABLE, JOINT_BUILTIN)
    gdef = modal_defaults(gattrs, GEOM_DEFAULTABLE, GEOM_BUILTIN)
    jorder = ["type", "pos", "axis", "limited", "range", "ref", "springref", "stiffness",
              "damping", "armature", "frictionloss", "margin", "solreflimit", "solimplimit",
              "solreffriction", "solimpfriction", "actuatorfrclimited", "actuatorfrcrange",
              "actuatorgravcomp", "group"]
    gorder = ["type", "size", "pos", "quat", "friction", "condim", "contype", "conaffinity",
              "solref", "solimp", "margin", "gap", "priority", "solmix", "group"]
    render = s["nmat"] > 0  # rendering assets mirror the facts' counts; they are free choices

    out = []
    w = out.append
    w(f"<!-- {env}: authored for oac2 from the compiled-model facts ({env}.facts.json,")
    w(f"     MuJoCo {f['mujoco_version']}). Every physics number is the compiled value;")
    w("     see models/author_mjcf.py and models/check_facts.py. -->")
    w(f'<mujoco model="{env}">')
    w('  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>')
    opt = {}
    o = f["opt"]
    for k, builtin in OPTION_BUILTIN.items():
        if not same(o[k], builtin):
            if k in ("disableflags", "enableflags", "disableactuator"):
                raise SystemExit(f"{env}: option {k}={o[k]} is not supported by this writer")
            v = o[k]
            v = {"integrator": INTEGRATOR, "cone": CONE, "jacobian": JACOBIAN,
                 "solver": SOLVER}.get(k, {}).get(v, v)
            opt[k] = tuple(v) if isinstance(v, list) else v
    w(f"  <option{attrs(opt)}/>")
    if s["nuser_geom"]:
        w(f'  <size nuser_geom="{s["nuser_geom"]}"/>')
    w("  <default>")
    if jdef:
        w(f"    <joint{attrs(jdef)}/>")
    body_mat = ' material="body"' if render else ""
    w(f"    <geom{attrs(gdef)}{body_mat}/>")
    w("  </default>")
    if render:
        w("  <asset>")
        w('    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.4 0.6 0.8"'
          ' rgb2="0 0 0" width="64" height="64"/>')
        w('    <texture name="grid" type="2d" builtin="checker" rgb1="0.1 0.2 0.3"'
          ' rgb2="0.2 0.3 0.4" width="64" height="64"/>')
        w('    <texture name="skin" type="cube" builtin="flat" rgb1="0.8 0.6 0.4"'
          ' width="16" height="16"/>')
        w('    <material name="floor" texture="grid" texrepeat="20 20" reflectance="0.1"/>')
        w('    <material name="body" texture="skin"/>')
        w("  </asset>")

    children = {b["id"]: [] for b in bodies}
    for b in bodies[1:]:
        children[b["parentid"]].append(b["id"])

    def emit_contents(bid, ind):
        b = bodies[bid]
        pad = "  " * ind
        if bid > 0:
            iquat = "" if same(b["iquat"], (1, 0, 0, 0)) else f' quat="{fmt(b["iquat"])}"'
            w(f'{pad}<inertial pos="{fmt(b["ipos"])}"{iquat}'
              f' mass="{num(b["mass"])}" diaginertia="{fmt(b["inertia"])}"/>')
            if b["gravcomp"]:
                raise SystemExit(f"{env}: gravcomp is not supported by this writer")
        for jid in range(b["jntadr"], b["jntadr"] + b["jntnum"]):
            j = joints[jid]
            a = diff(jattrs[jid], jdef, JOINT_BUILTIN, jorder)
            w(f'{pad}<joint name="{j["name"]}"{attrs(a)}/>')
        for gid in range(b["geomadr"], b["geomadr"] + b["geomnum"]):
            g = geoms[gid]
            a = diff(gattrs[gid], gdef, GEOM_BUILTIN, gorder)
            name = f' name="{g["name"]}"' if g["name"] else ""
            mat = ' material="floor"' if render and g["type"] == 0 else ""
            w(f"{pad}<geom{name}{attrs(a)}{mat}/>")
        if bid == 0 and s["nlight"]:
            w(f'{pad}<light name="sun" pos="0 0 4" dir="0 0 -1" directional="true"/>')
        if bid == 1 and s["ncam"]:
            w(f'{pad}<camera name="track" mode="trackcom" pos="0 -4 0.5" xyaxes="1 0 0 0 0 1"/>')
        for cid in children[bid]:
            c = bodies[cid]
            name = f' name="{c["name"]}"' if c["name"] else ""
            quat = "" if same(c["quat"], (1, 0, 0, 0)) else f' quat="{fmt(c["quat"])}"'
            w(f'{pad}<body{name} pos="{fmt(c["pos"])}"{quat}>')
            emit_contents(cid, ind + 1)
            w(f"{pad}</body>")

    w("  <worldbody>")
    emit_contents(0, 2)
    w("  </worldbody>")
    w("  <actuator>")
    for a in f["actuators"]:
        if (a["trntype"], a["dyntype"], a["gaintype"], a["biastype"]) != (0, 0, 0, 0):
            raise SystemExit(f"{env}: only joint motors are supported by this writer")
        if a["gainprm"] != [1.0] + [0.0] * 9 or any(a["biasprm"]) or \
                a["dynprm"] != [1.0] + [0.0] * 9:
            raise SystemExit(f"{env}: motor with non-default prm")
        d = {"joint": a["trn_target_name"], "gear": tuple(a["gear"])}
        while len(d["gear"]) > 1 and d["gear"][-1] == 0.0:
            d["gear"] = d["gear"][:-1]
        d["ctrllimited"] = "true" if a["ctrllimited"] else "false"
        if a["ctrllimited"] or any(a["ctrlrange"]):
            d["ctrlrange"] = tuple(a["ctrlrange"])
        if a["forcelimited"] or any(a["forcerange"]):
            d["forcelimited"] = "true" if a["forcelimited"] else "false"
            d["forcerange"] = tuple(a["forcerange"])
        if a["actlimited"] or any(a["actrange"]):
            raise SystemExit(f"{env}: actuator activation range not supported")
        if a["actearly"] or a["cranklength"] or a["group"]:
            raise SystemExit(f"{env}: actuator field not supported")
        name = f' name="{a["name"]}"' if a["name"] else ""
        w(f"    <motor{name}{attrs(d)}/>")
    w("  </actuator>")
    w("</mujoco>")
    return "\n".join(out) + "\n"


def main():
    if len(sys.argv) < 2:
        raise SystemExit(__doc__)
    src = Path(sys.argv[1])
    dst = Path(sys.argv[2]) if len(sys.argv) > 2 else Path(__file__).resolve().parent
    for p in sorted(src.glob("*.facts.json")):
        f = json.loads(p.read_text())
        (dst / f"{f['env_id']}.xml").write_text(author(f))
        print(f"wrote {dst / (f['env_id'] + '.xml')}")


if __name__ == "__main__":
    main()
