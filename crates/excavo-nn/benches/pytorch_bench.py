#!/usr/bin/env python3
"""The PyTorch side of `cargo xtask bench nn`: the scenarios of examples/nn_bench.rs, same shapes.

Prints one JSON line {"impl": "pytorch", "scenario", "threads", "seconds", "median_s"}.
Set up with tests/pytorch/requirements.txt. Usage: pytorch_bench.py SCENARIO [--threads N] [--reps R]
"""
import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "pytorch"))

import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402

from gen_reference import Dense, Frame, ImageEncoder, Mlp, Seq2Seq  # noqa: E402


def seq2seq(k, images):
    # The zhu-rocks camera's 96 x 48 frames: three conv + 2x2 pool stages leave 32 x 3 x 6.
    image = ImageEncoder([(3, 16, 5, 2, 2), (16, 32, 3, 1, 1), (32, 32, 3, 1, 1)], 32 * 3 * 6, 64)
    frame = Frame(image, 32, 32, 128)
    if not images:
        frame.image = None
        frame.fuse = Dense(64, 128)

        def fwd(images_, poses, wrenches, f=frame):
            return f.fuse(torch.cat([f.pose(poses), f.wrench(wrenches)], 1))

        frame.forward = fwd
    return Seq2Seq(7, k, frame, 128, 32, 64, 64)


def planner(reps, k=5, actions=None):
    """Evaluates action sequences `[n, k]` (default: all 9^5) as one batch from one history."""
    m = seq2seq(k, False).eval()
    poses, wrenches = torch.randn(7, 4), torch.randn(7, 3)
    if actions is None:
        actions = torch.cartesian_prod(*[torch.arange(9)] * k)  # [9^k, k]
    n = actions.shape[0]
    out = []
    with torch.no_grad():
        for _ in range(reps):
            t = time.perf_counter()
            z = m.frame(None, poses, wrenches).view(1, 7, -1)
            h = torch.zeros(1, 128)
            enc = []
            for i in range(7):
                h = m.encoder(z[:, i], h)
                enc.append(h)
            enc = torch.stack(enc, 1).expand(n, 7, 128)
            a = m.action(F.one_hot(actions.reshape(-1), 10).float()).view(n, k, -1)
            s = h.expand(n, 128)
            preds = []
            for j in range(k):
                ctx = m.attention(enc, s)
                s = m.decoder(torch.cat([a[:, j], ctx], 1), s)
                preds.append(torch.cat([m.pose_head(s), m.force_head(s)], 1))
            out.append(time.perf_counter() - t)
    return out


def train_epoch(reps):
    n_traj, T, l, k = 300, 60, 7, 7
    images = torch.rand(n_traj * T, 3, 48, 96) * 2 - 1
    poses, wrenches = torch.randn(n_traj * T, 4), torch.randn(n_traj * T, 3)
    actions = torch.randint(0, 9, (n_traj * T,))
    windows = [(tr, s) for tr in range(n_traj) for s in range(T - k)]
    w = torch.tensor([10.0, 10, 10, 10, 1, 1, 1])
    out = []
    for _ in range(reps):
        m = seq2seq(k, True).train()
        opt = torch.optim.Adam(m.parameters(), lr=1e-4)
        t = time.perf_counter()
        order = torch.randperm(len(windows)).tolist()
        for b0 in range(0, len(order), 16):
            idx = order[b0:b0 + 16]
            hist = torch.tensor([tr * T + max(s + i - (l - 1), 0) for tr, s in (windows[j] for j in idx) for i in range(l)])
            fut = torch.tensor([tr * T + s + 1 + j for tr, s in (windows[i] for i in idx) for j in range(k)])
            pred = m(images[hist], poses[hist], wrenches[hist], actions[fut])
            target = torch.cat([poses[fut], wrenches[fut]], 1)
            loss = (w * (pred - target) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(m.parameters(), 1.0)
            opt.step()
        out.append(time.perf_counter() - t)
    return out


def actuator_step(reps):
    x, y = torch.rand(720_000, 186) * 2 - 1, torch.rand(720_000, 4) * 2 - 1
    m = Mlp(186, [128, 128, 128], 4, False, "relu")
    opt = torch.optim.Adam(m.parameters(), lr=1e-3)
    out = []
    for _ in range(reps):
        t = time.perf_counter()
        opt.zero_grad()
        F.mse_loss(m(x), y).backward()
        opt.step()
        out.append(time.perf_counter() - t)
    return out


def main():
    p = argparse.ArgumentParser()
    p.add_argument("scenario")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--reps", type=int, default=None)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    fn, reps = {
        "planner": (planner, 5),
        # Random shooting / MCTS scale: 20,000 sequences of length 7 as one batch.
        "planner-k7": (lambda r: planner(r, 7, torch.randint(0, 9, (20_000, 7))), 5),
        "train-epoch": (train_epoch, 1),
        "actuator-step": (actuator_step, 3),
    }[a.scenario]
    seconds = fn(a.reps or reps)
    print(json.dumps({"impl": "pytorch", "scenario": a.scenario, "threads": a.threads, "seconds": seconds,
                      "median_s": sorted(seconds)[len(seconds) // 2]}))


if __name__ == "__main__":
    main()
