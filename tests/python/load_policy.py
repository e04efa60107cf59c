"""Loads an `oac2 export` safetensors file with NumPy only and prints the deterministic
action for each observation, as JSON on stdout.

    python3 load_policy.py POLICY.safetensors OBS.json

OBS.json holds a list of observations (lists of numbers). The forward pass follows the
file's own metadata: for each layer i, h = act_i(h @ W_i.T + b_i) with W_i of shape
[out, in] (PyTorch nn.Linear); the last layer gives [mean | log_std]; the action is
tanh(mean), scaled to [action_low, action_high] when the bounds are recorded. Arithmetic is
float32 up to the mean (like PyTorch and like oac2), then float64.
"""

import json
import sys

import numpy as np
from safetensors import safe_open
from safetensors.numpy import load_file

ACTIVATIONS = {
    "identity": lambda x: x,
    "relu": lambda x: np.maximum(x, np.float32(0)),
    "tanh": np.tanh,
    "elu": lambda x: np.where(x > 0, x, np.expm1(x)),
    "silu": lambda x: x / (np.float32(1) + np.exp(-x)),
    "softplus": lambda x: np.logaddexp(np.float32(0), x),
}


def main():
    path, obs_path = sys.argv[1], sys.argv[2]
    tensors = load_file(path)
    with safe_open(path, framework="numpy") as f:
        meta = json.loads(f.metadata()["oac2"])
    sizes, acts = meta["sizes"], meta["activations"]
    layers = len(sizes) - 1
    expected = {f"policy.layer{i}.{p}" for i in range(layers) for p in ("weight", "bias")}
    if set(tensors) != expected:
        sys.exit(f"tensor names {sorted(tensors)} != {sorted(expected)}")
    with open(obs_path) as f:
        obs = np.asarray(json.load(f), dtype=np.float64)
    h = obs.astype(np.float32)
    for i in range(layers):
        w, b = tensors[f"policy.layer{i}.weight"], tensors[f"policy.layer{i}.bias"]
        if w.dtype != np.float32 or w.shape != (sizes[i + 1], sizes[i]) or b.shape != (sizes[i + 1],):
            sys.exit(f"layer {i}: weight {w.dtype} {w.shape}, bias {b.shape}, sizes {sizes}")
        h = ACTIVATIONS[acts[i]](h @ w.T + b)
    d = meta["act_dim"]
    mean = h[:, :d].astype(np.float64)
    action = np.tanh(mean)
    if meta["action_low"] is not None:
        low = np.asarray(meta["action_low"], dtype=np.float64)
        high = np.asarray(meta["action_high"], dtype=np.float64)
        action = low + 0.5 * (action + 1.0) * (high - low)
    json.dump({"action": action.tolist(), "meta": meta}, sys.stdout)


if __name__ == "__main__":
    main()
