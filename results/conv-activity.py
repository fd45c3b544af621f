"""How alive is a checkpoint's conv stack? For each conv layer, the share of its ReLU outputs above
zero over Pong screens, and how much the latent features (pre's outputs) vary from screen to screen.

    python3 results/conv-activity.py tests/data/pipeline/pong_obs.npy runs/pong-c1/checkpoints/step-*/model.safetensors

The screens are the 301 observations of the Gymnasium reference episode (random play, made by
independent tools); every 10th step's 4-frame stack is used. The forward pass is written here in
numpy from the checkpoint's tensors (NHWC, valid padding, as `crates/qrl-core/src/layers.rs`), not
with the project's code, so it also checks what the trainer logs as `features_active`.
"""
import json
import struct
import sys

import numpy as np


def load_safetensors(path):
    data = open(path, "rb").read()
    (header_len,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8 : 8 + header_len])
    base = 8 + header_len
    tensors = {}
    for name, entry in header.items():
        if name == "__metadata__":
            continue
        assert entry["dtype"] == "F32", (name, entry["dtype"])
        start, end = entry["data_offsets"]
        tensors[name] = np.frombuffer(data[base + start : base + end], dtype="<f4").reshape(entry["shape"])
    return tensors


def conv_relu(x, kernel, bias, stride):
    """x [n, h, w, c], kernel [k, k, c, out]: valid convolution, then ReLU."""
    k = kernel.shape[0]
    n, h, w, _ = x.shape
    out_h, out_w = (h - k) // stride + 1, (w - k) // stride + 1
    flat = kernel.reshape(-1, kernel.shape[3])
    out = np.empty((n, out_h, out_w, kernel.shape[3]), np.float32)
    for i in range(out_h):
        for j in range(out_w):
            patch = x[:, i * stride : i * stride + k, j * stride : j * stride + k, :].reshape(n, -1)
            out[:, i, j, :] = patch @ flat + bias
    return np.maximum(out, 0)


frames = np.load(sys.argv[1]).astype(np.float32) / 255
stacks = np.stack([np.stack(frames[t - 3 : t + 1], axis=-1) for t in range(3, len(frames), 10)])
print("checkpoint | conv1 active | conv2 active | conv3 active (features_active) | latent spread over screens")
for path in sys.argv[2:]:
    weights = load_safetensors(path)
    x, active = stacks, []
    for layer, stride in [("conv1", 4), ("conv2", 2), ("conv3", 1)]:
        x = conv_relu(x, weights[f"{layer}.weight"], weights[f"{layer}.bias"], stride)
        active.append(f"{100 * (x > 0).mean():.2f}%")
    spread = "no bottleneck"
    if "pre.weight" in weights:
        latent = x.reshape(len(x), -1) @ weights["pre.weight"] + weights["pre.bias"]
        spread = f"{latent.std(axis=0).mean():.2g}"
    print(f"{path} | {' | '.join(active)} | {spread}")
