#!/usr/bin/env python3
"""Dev tool: replay golden Gymnasium v5 episodes on our model files with the `mujoco` package.

Usage: python3 models/replay_golden.py GOLDEN.json... [--models DIR]

Replays the way Gymnasium v5 steps (reset: mj_resetData, set qpos/qvel from the episode's
initial state, mj_forward; step: ctrl = action once, mj_step frame_skip times, then
mj_rnePostConstraint), rebuilds observation, reward terms and termination as v5 defines them, and
prints the worst absolute error per file for obs / qpos / qvel / reward / info terms, plus any flag
mismatch. Exits 1 when anything exceeds 1e-9 or a flag differs.
"""

import json
import math
import sys
from pathlib import Path

import mujoco
import numpy as np

TOL = 1e-9


def fnum(x):
    if isinstance(x, str):
        return float(x)  # 'inf', '-inf', 'nan'
    return x


def arr(v):
    return np.array([fnum(x) for x in v], dtype=np.float64)


class Task:
    """Gymnasium v5 observation, rewards and termination for one of our five tasks."""

    def __init__(self, golden, model):
        self.env = golden["env_id"]
        self.kw = {k: ([fnum(x) for x in v] if isinstance(v, list) else v)
                   for k, v in golden["make_kwargs"].items()}
        self.obs_struct = golden["observation_structure"]
        self.frame_skip = golden["frame_skip"]
        self.m = model
        self.dt = model.opt.timestep * self.frame_skip

    def obs(self, d):
        s = self.obs_struct
        parts = [d.qpos[s.get("skipped_qpos", 0):].copy(), d.qvel.copy()]
        if self.env in ("Hopper-v5", "Walker2d-v5"):
            parts[1] = np.clip(parts[1], -10.0, 10.0)
        if "cfrc_ext" in s:
            lo, hi = self.kw["contact_force_range"]
            parts.append(np.clip(d.cfrc_ext[1:], lo, hi).ravel())
        return np.concatenate(parts)

    def healthy(self, d, obs):
        kw = self.kw
        if self.env == "Hopper-v5":
            z, angle = d.qpos[1:3]
            state = np.concatenate([d.qpos, d.qvel])[2:]
            lo, hi = kw["healthy_state_range"]
            zlo, zhi = kw["healthy_z_range"]
            alo, ahi = kw["healthy_angle_range"]
            return bool(np.all((lo < state) & (state < hi)) and zlo < z < zhi and alo < angle < ahi)
        if self.env == "Walker2d-v5":
            z, angle = d.qpos[1:3]
            zlo, zhi = kw["healthy_z_range"]
            alo, ahi = kw["healthy_angle_range"]
            return bool(zlo < z < zhi and alo < angle < ahi)
        if self.env == "Ant-v5":
            state = np.concatenate([d.qpos, d.qvel])
            zlo, zhi = kw["healthy_z_range"]
            return bool(np.isfinite(state).all() and zlo <= d.qpos[2] <= zhi)
        if self.env == "InvertedPendulum-v5":
            return bool(np.isfinite(obs).all() and abs(obs[1]) <= 0.2)
        return True

    def step(self, d, action):
        kw = self.kw
        main = 1
        xy_before = d.xpos[main][:2].copy() if self.env == "Ant-v5" else d.qpos[:1].copy()
        d.ctrl[:] = action
        for _ in range(self.frame_skip):
            mujoco.mj_step(self.m, d)
        mujoco.mj_rnePostConstraint(self.m, d)
        obs = self.obs(d)
        info = {}
        if self.env == "InvertedPendulum-v5":
            term = not self.healthy(d, obs)
            reward = float(not term)
            info["reward_survive"] = reward
            return obs, reward, term, info
        xy_after = d.xpos[main][:2].copy() if self.env == "Ant-v5" else d.qpos[:1].copy()
        vel = (xy_after - xy_before) / self.dt
        ctrl_cost = kw["ctrl_cost_weight"] * float(np.sum(np.square(action)))
        forward = kw["forward_reward_weight"] * vel[0]
        # Positions in info come from qpos (velocities from xpos for Ant); "origin" is the
        # model's initial qpos (before reset noise).
        info["x_position"] = d.qpos[0]
        if self.env == "Ant-v5":
            info["y_position"] = d.qpos[1]
            info["distance_from_origin"] = float(np.linalg.norm(d.qpos[0:2] - self.init_qpos[0:2]))
            info["x_velocity"], info["y_velocity"] = vel[0], vel[1]
        elif self.env in ("Hopper-v5", "Walker2d-v5"):
            info["z_distance_from_origin"] = d.qpos[1] - self.init_qpos[1]
            info["x_velocity"] = vel[0]
        else:
            info["x_velocity"] = vel[0]
        info["reward_forward"] = forward
        info["reward_ctrl"] = -ctrl_cost
        term = False
        if self.env == "HalfCheetah-v5":
            reward = forward - ctrl_cost
        else:
            # v5 sums rewards and costs separately: (forward + survive) - (ctrl + contact).
            h = self.healthy(d, obs)
            survive = float(h) * kw["healthy_reward"]
            costs = ctrl_cost
            if self.env == "Ant-v5":
                lo, hi = kw["contact_force_range"]
                contact = kw["contact_cost_weight"] * float(
                    np.sum(np.square(np.clip(d.cfrc_ext, lo, hi))))
                info["reward_contact"] = -contact
                costs = ctrl_cost + contact
            info["reward_survive"] = survive
            reward = (forward + survive) - costs
            term = (not h) and kw["terminate_when_unhealthy"]
        return obs, reward, term, info


def replay(path, models):
    g = json.loads(Path(path).read_text())
    model = mujoco.MjModel.from_xml_path(str(Path(models) / f"{g['env_id']}.xml"))
    task = Task(g, model)
    d = mujoco.MjData(model)
    worst = {}
    flags = []

    def err(key, want, got):
        e = float(np.max(np.abs(arr(np.atleast_1d(want)) - np.atleast_1d(got)))) \
            if np.size(got) else 0.0
        if math.isnan(e):
            e = math.inf
        if e > worst.get(key, (-1.0,))[0]:
            worst[key] = (e, where)

    for ei, ep in enumerate(g["episodes"]):
        mujoco.mj_resetData(model, d)
        d.qpos[:] = arr(ep["init_qpos"])
        d.qvel[:] = arr(ep["init_qvel"])
        mujoco.mj_forward(model, d)
        task.init_qpos = model.qpos0.copy()
        where = (ei, -1)
        err("obs", ep["obs0"], task.obs(d))
        for si, st in enumerate(ep["steps"]):
            where = (ei, si)
            action = arr(st["action"])
            obs, reward, term, info = task.step(d, action)
            err("obs", st["obs"], obs)
            err("qpos", st["qpos"], d.qpos)
            err("qvel", st["qvel"], d.qvel)
            err("reward", [st["reward"]], [reward])
            for k, v in st["info"].items():
                if k not in info:
                    flags.append(f"episode {ei} step {si}: info {k} not computed")
                else:
                    err(f"info.{k}", [v], [info[k]])
            truncated = si + 1 >= g["max_episode_steps"]
            if bool(st["terminated"]) != term or bool(st["truncated"]) != truncated:
                flags.append(f"episode {ei} step {si}: terminated {st['terminated']}/{term}, "
                             f"truncated {st['truncated']}/{truncated}")
    return worst, flags


def main():
    args = sys.argv[1:]
    models = Path(__file__).resolve().parent
    if "--models" in args:
        i = args.index("--models")
        models = Path(args[i + 1])
        del args[i:i + 2]
    if not args:
        raise SystemExit(__doc__)
    bad = False
    for p in args:
        worst, flags = replay(p, models)
        top = max(v[0] for v in worst.values())
        bad |= top > TOL or bool(flags)
        print(f"{Path(p).name}: worst abs error {top:.3g}")
        for k, (e, w) in sorted(worst.items()):
            print(f"   {k:28s} {e:.3g}  (episode {w[0]}, step {w[1]})")
        for f in sorted(set(flags))[:10]:
            print("   FLAG", f)
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
