#!/usr/bin/env python3
"""Generates reference.safetensors (and the state dicts PyTorch itself saves: seq2seq, nn.GRU,
nn.Sequential) for excavo-nn's tests.

Every case stores its inputs, the module's state_dict (under `<case>.w.`), outputs and gradients
(under `<case>.g.`) of the loss `sum(y * W)` with a stored random `W`. The Rust test
(tests/pytorch.rs) loads the weights into the excavo layer and compares. Architectures mirror
excavo's exactly, with the same state_dict names. Pinned versions: requirements.txt.

    python gen_reference.py   # writes the fixtures next to this file
"""
import os

import torch
import torch.nn as nn
import torch.nn.functional as F
from safetensors.torch import save_file

torch.set_default_dtype(torch.float32)
OUT = {}
HERE = os.path.dirname(os.path.abspath(__file__))


def put(name, t):
    OUT[name] = t.detach().contiguous().clone()


def put_module(case, module):
    for k, v in module.state_dict().items():
        put(f"{case}.w.{k}", v)


def put_grads(case, module):
    for k, p in module.named_parameters():
        put(f"{case}.g.{k}", p.grad)


def weighted(case, y):
    w = torch.randn_like(y)
    put(f"{case}.loss_w", w)
    return (y * w).sum()


class Dense(nn.Module):
    def __init__(self, d_in, d_out, bn=True, act="leaky"):
        super().__init__()
        self.linear = nn.Linear(d_in, d_out)
        self.bn = nn.BatchNorm1d(d_out) if bn else None
        self.act = act

    def forward(self, x):
        y = self.linear(x)
        if self.bn is not None:
            y = self.bn(y)
        return {"leaky": F.leaky_relu, "relu": F.relu, "tanh": torch.tanh}[self.act](y)


class Mlp(nn.Module):
    def __init__(self, d_in, hidden, d_out, bn, act):
        super().__init__()
        dims = [d_in] + hidden
        self.layers = nn.ModuleList([Dense(a, b, bn, act) for a, b in zip(dims, dims[1:])])
        self.out = nn.Linear(dims[-1], d_out)

    def forward(self, x):
        for layer in self.layers:
            x = layer(x)
        return self.out(x)


class ImageEncoder(nn.Module):
    def __init__(self, convs, flat, feature):
        super().__init__()
        self.convs = nn.ModuleList([nn.Conv2d(c, o, k, stride=s, padding=p) for c, o, k, s, p in convs])
        self.fc = Dense(flat, feature)

    def forward(self, x):
        for conv in self.convs:
            x = F.max_pool2d(F.leaky_relu(conv(x)), 2)
        return self.fc(x.flatten(1))


class Attention(nn.Module):
    def __init__(self, enc, query, attn):
        super().__init__()
        self.w_enc = nn.Linear(enc, attn, bias=False)
        self.w_query = nn.Linear(query, attn)
        self.v = nn.Linear(attn, 1, bias=False)

    def forward(self, enc, s):
        u = torch.tanh(self.w_enc(enc) + self.w_query(s)[:, None, :])
        alpha = torch.softmax(self.v(u).squeeze(-1), dim=1)
        return (alpha[..., None] * enc).sum(1)


class Frame(nn.Module):
    def __init__(self, image, pose, wrench, latent):
        super().__init__()
        self.image = image
        self.pose = Dense(4, pose)
        self.wrench = Dense(3, wrench)
        self.fuse = Dense(image.fc.linear.out_features + pose + wrench, latent)

    def forward(self, images, poses, wrenches):
        return self.fuse(torch.cat([self.image(images), self.pose(poses), self.wrench(wrenches)], 1))


class Seq2Seq(nn.Module):
    def __init__(self, l, k, frame, hidden, action, attn, head):
        super().__init__()
        self.l, self.k = l, k
        self.frame = frame
        latent = frame.fuse.linear.out_features
        self.encoder = nn.GRUCell(latent, hidden)
        self.action = Dense(10, action)
        self.attention = Attention(hidden, hidden, attn)
        self.decoder = nn.GRUCell(action + hidden, hidden)
        self.pose_head = Mlp(hidden, [head], 4, True, "leaky")
        self.force_head = Mlp(hidden, [head], 3, True, "leaky")

    def forward(self, images, poses, wrenches, actions):
        b = poses.shape[0] // self.l
        z = self.frame(images, poses, wrenches).view(b, self.l, -1)
        h = torch.zeros(b, self.encoder.hidden_size)
        enc = []
        for t in range(self.l):
            h = self.encoder(z[:, t], h)
            enc.append(h)
        enc = torch.stack(enc, 1)
        a = self.action(F.one_hot(actions, 10).float()).view(b, self.k, -1)
        s, dec = h, []
        for j in range(self.k):
            ctx = self.attention(enc, s)
            s = self.decoder(torch.cat([a[:, j], ctx], 1), s)
            dec.append(s)
        dec = torch.stack(dec, 1).reshape(b * self.k, -1)
        return torch.cat([self.pose_head(dec), self.force_head(dec)], 1)


class FeedForward(nn.Module):
    def __init__(self, l, k, frame, action, unit):
        super().__init__()
        self.l, self.k = l, k
        self.frame = frame
        self.action = Dense(10, action)
        latent = frame.fuse.linear.out_features
        widths = [(l + k) * unit, 2 * (l + k) * unit, (l + k) * unit, k * unit, max(k * unit // 8, 1)]
        self.mlp = Mlp(l * latent + k * action, widths, k * 7, True, "leaky")

    def forward(self, images, poses, wrenches, actions):
        b = poses.shape[0] // self.l
        z = self.frame(images, poses, wrenches).reshape(b, -1)
        a = self.action(F.one_hot(actions, 10).float()).reshape(b, -1)
        return self.mlp(torch.cat([z, a], 1)).reshape(b * self.k, 7)


def randomise_bn(module):
    """Non-trivial affine parameters, so that a wrong BatchNorm backward shows."""
    for m in module.modules():
        if isinstance(m, nn.BatchNorm1d):
            with torch.no_grad():
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.5, 0.5)


def case_linear():
    m = nn.Linear(5, 3)
    x = torch.randn(4, 5, requires_grad=True)
    put_module("linear", m)
    put("linear.x", x)
    y = m(x)
    put("linear.y", y)
    weighted("linear", y).backward()
    put_grads("linear", m)
    put("linear.dx", x.grad)


def case_batch_norm():
    m = nn.BatchNorm1d(4)
    randomise_bn(m)
    put_module("bn", m)
    x = (torch.randn(6, 4) * 2 + 1).requires_grad_()
    put("bn.x", x)
    y = m(x)
    put("bn.y", y)
    weighted("bn", y).backward()
    put_grads("bn", m)
    put("bn.dx", x.grad)
    put("bn.running_mean_after", m.running_mean)
    put("bn.running_var_after", m.running_var)
    m.eval()
    put("bn.y_eval", m(x))


def case_activations():
    x = torch.randn(40, requires_grad=True)
    put("act.x", x)
    for name, f in [("leaky", F.leaky_relu), ("relu", F.relu), ("tanh", torch.tanh), ("sigmoid", torch.sigmoid)]:
        x.grad = None
        y = f(x)
        put(f"act.{name}.y", y)
        weighted(f"act.{name}", y).backward()
        put(f"act.{name}.dx", x.grad)


def case_gru():
    m = nn.GRUCell(3, 4)
    put_module("gru", m)
    x = torch.randn(2, 3, requires_grad=True)
    h = torch.randn(2, 4, requires_grad=True)
    put("gru.x", x)
    put("gru.h", h)
    y = m(x, h)
    put("gru.y", y)
    weighted("gru", y).backward()
    put_grads("gru", m)
    put("gru.dx", x.grad)
    put("gru.dh", h.grad)


def case_attention():
    m = Attention(4, 3, 5)
    put_module("attention", m)
    enc = torch.randn(2, 3, 4, requires_grad=True)
    s = torch.randn(2, 3, requires_grad=True)
    put("attention.enc", enc)
    put("attention.s", s)
    y = m(enc, s)
    put("attention.y", y)
    weighted("attention", y).backward()
    put_grads("attention", m)
    put("attention.denc", enc.grad)
    put("attention.ds", s.grad)


def case_image():
    m = ImageEncoder([(3, 4, 5, 2, 2), (4, 6, 3, 1, 1)], 6 * 4 * 4, 5)
    randomise_bn(m)
    put_module("image", m)
    x = torch.randn(3, 3, 32, 32, requires_grad=True)
    put("image.x", x)
    y = m(x)
    put("image.y", y)
    weighted("image", y).backward()
    put_grads("image", m)
    put("image.dx", x.grad)


def case_mlp():
    m = Mlp(6, [8, 8], 3, False, "relu")
    put_module("mlp", m)
    x = torch.randn(5, 6)
    put("mlp.x", x)
    y = m(x)
    put("mlp.y", y)
    weighted("mlp", y).backward()
    put_grads("mlp", m)


def dynamics_inputs(case, b, l, k):
    images = torch.randn(b * l, 3, 16, 16)
    poses = torch.randn(b * l, 4)
    wrenches = torch.randn(b * l, 3)
    actions = torch.randint(0, 10, (b * k,))
    put(f"{case}.images", images)
    put(f"{case}.poses", poses)
    put(f"{case}.wrenches", wrenches)
    put(f"{case}.actions", actions.float())
    return images, poses, wrenches, actions


def small_frame():
    return Frame(ImageEncoder([(3, 4, 5, 2, 2), (4, 4, 3, 1, 1)], 4 * 2 * 2, 6), 5, 4, 8)


def case_seq2seq():
    m = Seq2Seq(3, 2, small_frame(), 6, 4, 5, 5)
    randomise_bn(m)
    put_module("seq2seq", m)
    save_file({k: v.contiguous() for k, v in m.state_dict().items()}, os.path.join(HERE, "seq2seq_state_dict.safetensors"))
    inputs = dynamics_inputs("seq2seq", 4, 3, 2)
    y = m(*inputs)
    put("seq2seq.y", y)
    weighted("seq2seq", y).backward()
    put_grads("seq2seq", m)
    for k, v in m.state_dict().items():
        if "running" in k:
            put(f"seq2seq.after.{k}", v)
    m.eval()
    with torch.no_grad():
        put("seq2seq.y_eval", m(*inputs))
        # The state_dict file holds the weights before the training step: its eval outputs.
        fresh = Seq2Seq(3, 2, small_frame(), 6, 4, 5, 5)
        from safetensors.torch import load_file
        fresh.load_state_dict(load_file(os.path.join(HERE, "seq2seq_state_dict.safetensors")))
        fresh.eval()
        put("seq2seq.y_eval_file", fresh(*inputs))


def case_feed_forward():
    m = FeedForward(2, 2, small_frame(), 3, 4)
    randomise_bn(m)
    put_module("ff", m)
    inputs = dynamics_inputs("ff", 5, 2, 2)
    y = m(*inputs)
    put("ff.y", y)
    weighted("ff", y).backward()
    put_grads("ff", m)


def case_losses():
    p = torch.randn(4, 7, requires_grad=True)
    t = torch.randn(4, 7)
    w = torch.tensor([10.0, 10, 10, 10, 1, 1, 1])
    put("loss.pred", p)
    put("loss.target", t)
    for name, f in [
        ("mse", lambda: F.mse_loss(p, t)),
        ("wmse", lambda: (w * (p - t) ** 2).mean()),
        ("huber", lambda: F.huber_loss(p, t, delta=0.5)),
    ]:
        p.grad = None
        v = f()
        v.backward()
        put(f"loss.{name}", v.reshape(1))
        put(f"loss.{name}.grad", p.grad)


def case_adam():
    m = nn.Linear(4, 3)
    put_module("adam", m)
    opt = torch.optim.Adam(m.parameters(), lr=1e-2, weight_decay=0.1)
    for step in range(3):
        opt.zero_grad()
        x = torch.randn(5, 4)
        put(f"adam.x{step}", x)
        (m(x) ** 2).sum().backward()
        norm = torch.nn.utils.clip_grad_norm_(m.parameters(), 1.0)
        put(f"adam.norm{step}", norm.reshape(1))
        opt.step()
        for k, v in m.state_dict().items():
            put(f"adam.after{step}.{k}", v)


def case_leaky_at_zero():
    """The derivative at exactly +-0: PyTorch's leaky_relu backward is grad * (x > 0 ? 1 : slope)."""
    x = torch.tensor([0.0, -0.0, 1.0, -1.0, 0.0, 2.0], requires_grad=True)
    put("leaky0.x", x)
    y = F.leaky_relu(x)
    put("leaky0.y", y)
    weighted("leaky0", y).backward()
    put("leaky0.dx", x.grad)


def case_batch_norm_eval():
    """Backward through BatchNorm1d in eval mode (frozen running statistics)."""
    m = nn.BatchNorm1d(4)
    randomise_bn(m)
    with torch.no_grad():
        for _ in range(3):
            m(torch.randn(8, 4) * 1.5 + 0.5)
    m.eval()
    put_module("bn_eval", m)
    x = torch.randn(6, 4, requires_grad=True)
    put("bn_eval.x", x)
    y = m(x)
    put("bn_eval.y", y)
    weighted("bn_eval", y).backward()
    put_grads("bn_eval", m)
    put("bn_eval.dx", x.grad)


def case_gru_sequence():
    """nn.GRU (one layer, batch_first), its state_dict saved by PyTorch itself."""
    m = nn.GRU(3, 4, batch_first=True)
    save_file({k: v.contiguous() for k, v in m.state_dict().items()}, os.path.join(HERE, "gru_state_dict.safetensors"))
    x = torch.randn(2, 5, 3, requires_grad=True)
    h0 = torch.randn(1, 2, 4, requires_grad=True)
    put("gru_seq.x", x)
    put("gru_seq.h0", h0[0])
    out, h_n = m(x, h0)
    put("gru_seq.out", out)
    put("gru_seq.h_n", h_n[0])
    (weighted("gru_seq.out", out) + weighted("gru_seq.h_n", h_n[0])).backward()
    put_grads("gru_seq", m)
    put("gru_seq.dx", x.grad)
    put("gru_seq.dh0", h0.grad[0])


def case_sequential_mlp():
    """An nn.Sequential MLP (Linear, BatchNorm1d, LeakyReLU, ...), its state_dict saved by PyTorch."""
    m = nn.Sequential(nn.Linear(6, 8), nn.BatchNorm1d(8), nn.LeakyReLU(), nn.Linear(8, 8), nn.BatchNorm1d(8),
                      nn.LeakyReLU(), nn.Linear(8, 3))
    randomise_bn(m)
    with torch.no_grad():
        for _ in range(3):
            m(torch.randn(10, 6))
    m.eval()
    save_file({k: v.contiguous() for k, v in m.state_dict().items()}, os.path.join(HERE, "sequential_state_dict.safetensors"))
    x = torch.randn(5, 6)
    put("sequential.x", x)
    with torch.no_grad():
        put("sequential.y_eval", m(x))


def case_adam_moments():
    """Adam's second moments after several steps, to the last bit PyTorch keeps."""
    m = nn.Linear(6, 5)
    put_module("adam_moments", m)
    opt = torch.optim.Adam(m.parameters(), lr=1e-3)
    for step in range(20):
        opt.zero_grad()
        x = torch.randn(7, 6)
        put(f"adam_moments.x{step}", x)
        (m(x) ** 2).sum().backward()
        opt.step()
    for name, p in m.named_parameters():
        put(f"adam_moments.exp_avg.{name}", opt.state[p]["exp_avg"])
        put(f"adam_moments.exp_avg_sq.{name}", opt.state[p]["exp_avg_sq"])
        put(f"adam_moments.after.{name}", p)


def main():
    torch.manual_seed(0)
    # New cases go at the end, so the random draws of the earlier ones stay as they were.
    for case in [case_linear, case_batch_norm, case_activations, case_gru, case_attention, case_image,
                 case_mlp, case_seq2seq, case_feed_forward, case_losses, case_adam, case_leaky_at_zero,
                 case_batch_norm_eval, case_gru_sequence, case_sequential_mlp, case_adam_moments]:
        case()
    meta = {"torch": torch.__version__, "generator": "gen_reference.py"}
    save_file(OUT, os.path.join(HERE, "reference.safetensors"), metadata=meta)
    print(f"wrote {len(OUT)} tensors")


if __name__ == "__main__":
    main()
